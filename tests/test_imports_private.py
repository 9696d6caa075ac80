"""No module uses another module's private name (issue 22, item 3).

The rule: a name that starts with "_" (a function, class or constant) belongs to the module that
defines it; another module in ``src/dipfit`` or ``studies/`` may neither import it
(``from dipfit.metrics import _step_columns``) nor reach it as an attribute
(``metrics._step_columns``, ``dipfit.metrics._step_columns``). What is shared is public: named
without the underscore and documented. A private *module* (``dipfit._forking``,
``dipfit.io._atomic``) may be imported by its name: the underscore there says "not part of the
user's API", and the names it exports are the package's own. Dunder names (``__version__``)
are not private.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"


def _is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _is_module(dotted: str) -> bool:
    """Whether ``dotted`` (``dipfit.io._atomic``) names a module or package of the source tree."""
    path = SRC.joinpath(*dotted.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def _module_name(path: Path) -> str:
    base = SRC if path.is_relative_to(SRC) else ROOT
    parts = list(path.relative_to(base).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _absolute(node: ast.ImportFrom, here: str, is_package: bool) -> str | None:
    if not node.level:
        return node.module
    package = here.split(".") if is_package else here.split(".")[:-1]
    package = package[: len(package) - (node.level - 1)]
    return ".".join(package + ([node.module] if node.module else []))


def private_uses(path: Path) -> list[str]:
    """``path:line: what`` for each use of another dipfit module's private name in ``path``."""
    return uses_in(path.read_text(encoding="utf-8"), _module_name(path), path.name == "__init__.py",
                   str(path.relative_to(ROOT)))


def uses_in(text: str, here: str, is_package: bool, label: str) -> list[str]:
    """``label:line: what`` for each use of another dipfit module's private name in the source
    ``text`` of the module ``here``."""
    tree = ast.parse(text, filename=label)
    found, modules = [], {}  # local name -> the dipfit module it is bound to
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "dipfit":
                    if alias.asname:
                        modules[alias.asname] = alias.name
                    else:
                        modules["dipfit"] = "dipfit"
        elif isinstance(node, ast.ImportFrom):
            source = _absolute(node, here, is_package)
            if not source or source.split(".")[0] != "dipfit":
                continue
            for alias in node.names:
                full = f"{source}.{alias.name}"
                if _is_module(full):
                    modules[alias.asname or alias.name] = full
                elif _is_private(alias.name) and source != here:
                    found.append(f"{label}:{node.lineno}: from {source} import {alias.name}")
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Attribute) and _is_private(node.attr)):
            continue
        chain, value = [], node.value
        while isinstance(value, ast.Attribute):
            chain.insert(0, value.attr)
            value = value.value
        if isinstance(value, ast.Name) and value.id in modules:
            owner = ".".join([modules[value.id], *chain])
            if _is_module(owner) and not _is_module(f"{owner}.{node.attr}") and owner != here:
                found.append(f"{label}:{node.lineno}: {owner}.{node.attr}")
    return found


def _sources() -> list[Path]:
    return sorted([*(SRC / "dipfit").rglob("*.py"), *(ROOT / "studies").rglob("*.py")])


def test_no_module_uses_another_modules_private_name():
    found = [use for path in _sources() for use in private_uses(path)]
    assert len(_sources()) > 50  # the walk found the package, not an empty folder
    assert not found, "private names used across modules (make them public, or move them):\n" + "\n".join(found)


def test_the_checker_catches_each_form():
    source = ("from dipfit.metrics import _step_rows\n"
              "from . import forceplate\n"
              "from .forceplate import _param\n"
              "import dipfit.metrics as m\n"
              "import dipfit\n"
              "from dipfit import _forking\n"
              "m._first_appearance\n"
              "forceplate._per_plate\n"
              "dipfit.metrics._step_rows\n"
              "_forking.fork\n"                  # a private module's public name: allowed
              "dipfit.__version__\n"             # a dunder: allowed
              "from dipfit.io.probe import _own\n")  # its own private name: allowed
    found = uses_in(source, "dipfit.io.probe", False, "probe.py")
    whats = [f.split(": ", 1)[1] for f in found]
    assert whats == ["from dipfit.metrics import _step_rows", "from dipfit.io.forceplate import _param",
                     "dipfit.metrics._first_appearance", "dipfit.io.forceplate._per_plate",
                     "dipfit.metrics._step_rows"], whats
