"""Every public callable documents its parameters and returns (numpydoc), and the docstrings use
the site's cross-references, not Sphinx roles that would print literally (issue 13).

Public: every function and class named in a public module's ``__all__`` (no path part starting
with "_"), and the public methods of those classes. A callable with parameters (besides self/cls)
needs a "Parameters" section, one whose return annotation is not None a "Returns" (or "Yields")
section, and every callable a return annotation so that the rule can be checked. A class with its
own ``__init__`` documents the constructor's parameters in the class docstring; a dataclass's
fields are documented by attribute docstrings.
"""

import dataclasses
import importlib
import inspect
import pkgutil
import re
from pathlib import Path

import dipfit

SRC = Path(dipfit.__file__).parent


def public_modules():
    mods = ["dipfit"] + [m.name for m in pkgutil.walk_packages(dipfit.__path__, "dipfit.")
                         if not any(p.startswith("_") for p in m.name.split(".")[1:])]
    return [m for m in mods if m not in ("dipfit.__main__",)]

def problems_of(obj, is_init=False):
    try:
        sig = inspect.signature(obj)
    except (TypeError, ValueError):
        return ""
    params = [p for p in sig.parameters.values() if p.name not in ("self", "cls")]
    doc = inspect.getdoc(obj) or ""
    out = ""
    if params and "Parameters\n----------" not in doc:
        out += "P"
    if not is_init:
        ann = sig.return_annotation
        if ann is inspect.Signature.empty:
            out += "A"
        elif ann not in (None, "None") and "Returns\n-------" not in doc and "Yields\n------" not in doc:
            out += "R"
    return out

def missing(prefixes=()):
    seen, found, total = set(), [], 0
    for name in public_modules():
        module = importlib.import_module(name)
        for n in getattr(module, "__all__", ()):
            obj = getattr(module, n, None)
            if obj is None or id(obj) in seen or not (inspect.isfunction(obj) or inspect.isclass(obj)):
                continue
            if not getattr(obj, "__module__", "").startswith("dipfit"):
                continue
            seen.add(id(obj))
            qual = f"{obj.__module__}.{obj.__qualname__}"
            if prefixes and not qual.startswith(tuple(prefixes)):
                continue
            if inspect.isclass(obj):
                if issubclass(obj, BaseException):
                    continue
                if "__init__" in vars(obj) and not dataclasses.is_dataclass(obj):
                    total += 1
                    init = vars(obj)["__init__"]
                    sig_params = [p for p in inspect.signature(init).parameters if p not in ("self",)]
                    if sig_params and "Parameters\n----------" not in (inspect.getdoc(obj) or ""):
                        found.append((qual, "P"))
                for mn, meth in vars(obj).items():
                    if mn.startswith("_"):
                        continue
                    if isinstance(meth, (staticmethod, classmethod)):
                        meth = meth.__func__
                    if inspect.isfunction(meth):
                        total += 1
                        p = problems_of(meth)
                        if p:
                            found.append((f"{qual}.{mn}", p))
            else:
                total += 1
                p = problems_of(obj)
                if p:
                    found.append((qual, p))
    return total, found



def test_every_public_callable_has_numpydoc_sections():
    total, found = missing()
    assert total > 150  # the walk found the API, not an empty list
    assert not found, "\n".join(f"{p} {q}" for q, p in found)


def test_the_checker_catches_a_missing_section():
    def undocumented(x: int) -> int:
        """Twice x."""
        return 2 * x

    def documented(x: int) -> int:
        """Twice x.

        Parameters
        ----------
        x : int
            A number.

        Returns
        -------
        int
            2 x.
        """
        return 2 * x

    assert problems_of(undocumented) == "PR"
    assert problems_of(documented) == ""
    assert problems_of(lambda x: x) == "PA"


def test_no_sphinx_roles_left_in_docstrings():
    roles = re.compile(r":(func|meth|class|mod|attr|data|obj):`")
    hits = [f"{path.relative_to(SRC)}:{n}" for path in SRC.rglob("*.py")
            for n, line in enumerate(path.read_text().splitlines(), 1) if roles.search(line)]
    assert not hits, hits


# A mkdocs cross-reference, ``[text][dipfit.path]`` or ``[dipfit.path][]``: its target path.
_REFERENCE = re.compile(r"\]\[\s*(dipfit\.[\w.]+)\s*\]|\[`?(dipfit\.[\w.]+)`?\]\[\]")


def private_references(text):
    """(line, target) of every cross-reference in text whose target has a private part."""
    found = []
    for m in _REFERENCE.finditer(text):
        target = m.group(1) or m.group(2)
        if any(part.startswith("_") for part in target.split(".")):
            found.append((text.count("\n", 0, m.start()) + 1, target))
    return found


def test_no_docstring_links_a_private_name():
    # The API reference documents no private name, so a link to one stops the strict docs build.
    hits = [f"{path.relative_to(SRC)}:{line} {target}" for path in sorted(SRC.rglob("*.py"))
            for line, target in private_references(path.read_text())]
    assert not hits, "link these as plain ``text``, not a cross-reference:\n" + "\n".join(hits)


def test_the_private_reference_checker_catches_each_form():
    text = ("see [`dipfit._drawing`][dipfit._drawing] and [f][dipfit.fitting.api._profile_checked]\n"
            "or [dipfit._forking.fork_map][], not [`dipfit.fit`][dipfit.fit] nor ``dipfit._drawing``")
    assert private_references(text) == [(1, "dipfit._drawing"), (1, "dipfit.fitting.api._profile_checked"),
                                         (2, "dipfit._forking.fork_map")]


# --- The words users read: README.md, docs/*.md, every --help and every error message ----------

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"

_MONTH = (r"(?:Jan(?:uary)?|Feb(?:ruary)?|Mar(?:ch)?|Apr(?:il)?|May|June?|July?|Aug(?:ust)?|"
          r"Sep(?:t(?:ember)?)?|Oct(?:ober)?|Nov(?:ember)?|Dec(?:ember)?)\b\.?")
#: Words of the project's own bookkeeping, not of the user's: its tracker, its specification, and
#: when something was done (dates and the parts of a working day).
HOUSEKEEPING = re.compile(r"\bissues?\b|\bcontract(?:s|ed)?\b", re.IGNORECASE)
SESSION = re.compile(r"\b(?:afternoon|morning|today|yesterday|tonight|this session)\b", re.IGNORECASE)
DATE = re.compile(rf"\b{_MONTH}\s+\d{{1,4}}\b|\b\d{{1,2}}(?:st|nd|rd|th)?\s+{_MONTH}|\b20\d\d-\d\d-\d\d\b")
#: History by nature: its measurements keep their dates (the other rules still hold there).
DATED = {"performance.md"}


def housekeeping_words(text, dates=True):
    """(line, word) of every word of the project's bookkeeping in text."""
    patterns = (HOUSEKEEPING, SESSION) + ((DATE,) if dates else ())
    return [(n, m.group(0)) for n, line in enumerate(text.splitlines(), 1)
            for pattern in patterns for m in pattern.finditer(line)]


def help_texts():
    """(command, --help text) of ``dipfit`` and of every subcommand, nested ones included."""
    import argparse

    from dipfit.cli import build_parser

    def walk(parser, name):
        yield name, parser.format_help()
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for sub, subparser in action.choices.items():
                    yield from walk(subparser, f"{name} {sub}")

    return list(walk(build_parser(), "dipfit"))


def message_strings():
    """(file:line, text) of the string parts of every raise, warning and print of src/dipfit."""
    import ast

    found = []
    for path in sorted(SRC.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Raise):
                roots = [node.exc]
            elif (isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", None))
                  in ("warn", "print", "error", "exit", "CommandError", "DataError", "FitError")):
                roots = node.args
            else:
                continue
            for root in roots:
                for sub in ast.walk(root) if root is not None else ():
                    if isinstance(sub, ast.Constant) and isinstance(sub.value, str):
                        found.append((f"{path.relative_to(SRC)}:{sub.lineno}", sub.value))
    return found


def test_the_readme_and_the_docs_speak_to_users():
    pages = [ROOT / "README.md"] + sorted(DOCS.glob("*.md"))
    hits = [f"{page.relative_to(ROOT)}:{n}: {word}" for page in pages
            for n, word in housekeeping_words(page.read_text(), dates=page.name not in DATED)]
    assert not hits, "reword for users (no tracker, specification, dates or session words):\n" + "\n".join(hits)


def test_every_help_text_speaks_to_users():
    texts = help_texts()
    assert {"dipfit", "dipfit fit", "dipfit simulate", "dipfit study"} <= {name for name, _ in texts}
    hits = [f"{name} --help: {word}" for name, text in texts for _, word in housekeeping_words(text)]
    assert not hits, "\n".join(hits)


def test_every_error_message_speaks_to_users():
    strings = message_strings()
    assert len(strings) > 100  # the walk found the messages
    hits = [f"{where}: {word}" for where, text in strings for _, word in housekeeping_words(text)]
    assert not hits, "\n".join(hits)


def test_the_housekeeping_checker_catches_each_form():
    text = ("as issue 10 asked\nthe contracts' names\n35 s on 15 December\nDecember 15, 2026\n"
            "15 Dec. 14:55\nthis afternoon\nthe morning's code\nnot today\nissues\nthe contracted ones")
    assert [n for n, _ in housekeeping_words(text)] == list(range(1, 11))
    clean = "Winter (2009), 0.2 Hz, 5 deg, a mayor, the 90th percentile, issued, contractions"
    assert housekeeping_words(clean) == []
    assert housekeeping_words("on 15 December", dates=False) == []


# --- The docs name what the code has ----------------------------------------------------------

_DOTTED = re.compile(r"`(dipfit(?:\.\w+)+)(?=[`(\[])")
_FILE = re.compile(r"`([\w<>{}*.-]+\.(?:csv|json|png))`")


def unresolved(name):
    """None if the dotted name ``dipfit.a.b`` imports or is an attribute, else why not."""
    parts = name.split(".")
    for k in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:k]))
        except ImportError:
            continue
        for part in parts[k:]:
            if not hasattr(obj, part):
                return f"{'.'.join(parts[:k])} has no {part!r}"
            obj = getattr(obj, part)
        return None
    return "no such module"


def test_every_dotted_name_in_the_docs_resolves():
    names = {(page.name, m.group(1)) for page in sorted(DOCS.glob("*.md"))
             for m in _DOTTED.finditer(page.read_text())}
    assert len(names) > 20
    bad = [f"{page}: `{name}`: {why}" for page, name in sorted(names) if (why := unresolved(name))]
    assert not bad, "\n".join(bad)


def fit_writes():
    """The names of the files ``dipfit fit`` writes, from the code: its declared products and the
    names ``write_fit_files`` writes (a formatted field as a pattern)."""
    import fnmatch

    from dipfit.cli import PRODUCES
    from dipfit.fitting.results import write_fit_files

    source = inspect.getsource(write_fit_files)
    names = set(PRODUCES["fit"]) | set(re.findall(r'out / f?"([^"]+)"', source))
    patterns = [re.sub(r"\{[^}]*\}", "*", name) for name in names]
    return names, lambda file: any(fnmatch.fnmatch(file, p) for p in patterns)


def test_the_files_the_fit_page_names_are_the_fit_s():
    names, written = fit_writes()
    assert {"gains.csv", "correlations.csv", "summary.json", "gains.png"} <= names
    assert written("fit_0.65hz.png") and not written("fit_report.json")
    named = set(_FILE.findall((DOCS / "fit.md").read_text()))
    assert {"gains.csv", "summary.json"} <= named
    assert not [file for file in named if not written(file)], sorted(file for file in named if not written(file))


def test_the_readme_cites_the_version_of_the_package():
    version = re.search(r'^version = "([^"]+)"', (ROOT / "pyproject.toml").read_text(), re.M).group(1)
    assert f"dipfit {version}" in (ROOT / "README.md").read_text()


def test_every_docstring_speaks_to_users():
    # The API reference prints the docstrings and the ``#:`` attribute comments of src/dipfit.
    import ast

    hits = []
    for path in sorted(SRC.rglob("*.py")):
        source = path.read_text()
        texts = [(n, line) for n, line in enumerate(source.splitlines(), 1) if line.lstrip().startswith("#:")]
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
                doc = ast.get_docstring(node, clean=False)
                if doc:
                    texts.append((getattr(node, "lineno", 1), doc))
        hits += [f"{path.relative_to(SRC)}:{n}: {word}" for n, text in texts for _, word in housekeeping_words(text)]
    assert not hits, "\n".join(hits)
