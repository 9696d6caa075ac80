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
