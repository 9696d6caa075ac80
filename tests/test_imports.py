"""The modules form stages with no import cycle: a lower stage never imports a higher one.

The graph is read from the source with ``ast``, not from ``sys.modules``, so that it counts every
import Python could run: module-level ones, those inside functions and methods, and those under
``if TYPE_CHECKING:`` (a cycle a type checker follows is a cycle a reader follows). Nodes are
modules; a package's ``__init__`` is the package. ``from .x import y`` is resolved against the
importing module, and ``from pkg import name`` is followed to the sub-module ``pkg.name`` when there
is one, or, for a lazy namespace (``dipfit`` and ``dipfit.io`` keep a literal ``_NAMES`` dict of
public name -> module), to the module that defines the name. The lazy namespaces themselves import
by string when a name is first used, which this graph does not count as their edges: they sit
above everything, as a table of contents.
"""

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = "dipfit"


def module_files(src: Path = SRC, package: str = PACKAGE) -> dict[str, Path]:
    """Dotted module name -> its file, for every module of the package."""
    modules = {}
    for path in sorted((src / package).rglob("*.py")):
        parts = list(path.relative_to(src).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        modules[".".join(parts)] = path
    return modules


def lazy_names(tree: ast.Module) -> dict[str, str]:
    """A lazy namespace's literal ``_NAMES = {"Name": "dipfit.module", ...}``, or {}."""
    for node in tree.body:
        target = node.targets[0] if isinstance(node, ast.Assign) and len(node.targets) == 1 else (
            node.target if isinstance(node, ast.AnnAssign) else None)
        if isinstance(target, ast.Name) and target.id == "_NAMES" and isinstance(node.value, ast.Dict):
            try:
                return dict(ast.literal_eval(node.value))
            except ValueError:
                return {}
    return {}


def import_graph(src: Path = SRC, package: str = PACKAGE) -> dict[str, set[str]]:
    """Module -> the modules of the package it imports, anywhere in its text."""
    files = module_files(src, package)
    trees = {name: ast.parse(path.read_text(encoding="utf-8"), filename=str(path)) for name, path in files.items()}
    lazy = {name: lazy_names(tree) for name, tree in trees.items()}

    def owner(dotted: str) -> str | None:
        """The longest prefix of ``dotted`` that is a module of the package."""
        parts = dotted.split(".")
        while parts:
            candidate = ".".join(parts)
            if candidate in files:
                return candidate
            parts.pop()
        return None

    graph: dict[str, set[str]] = {name: set() for name in files}
    for name, tree in trees.items():
        is_package = files[name].name == "__init__.py"
        for node in ast.walk(tree):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    # The package a relative import starts from: the module's own package, or
                    # the package itself for its __init__; one level up per extra dot.
                    base = name.split(".") if is_package else name.split(".")[:-1]
                    base = base[: len(base) - (node.level - 1)]
                    origin = ".".join(base + ([node.module] if node.module else []))
                else:
                    origin = node.module or ""
                for alias in node.names:
                    sub = f"{origin}.{alias.name}"
                    if sub in files:
                        targets.append(sub)
                    elif alias.name in lazy.get(origin, {}):
                        targets.append(lazy[origin][alias.name])
                    else:
                        targets.append(origin)
            for target in targets:
                resolved = owner(target) if target.split(".")[0] == package else None
                if resolved is not None and resolved != name:
                    graph[name].add(resolved)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []
    counter = 0

    for root in sorted(graph):
        if root in index:
            continue
        # Iterative depth-first search: (node, iterator over its successors).
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, successors = work[-1]
            advanced = False
            for nxt in successors:
                if nxt not in index:
                    index[nxt] = low[nxt] = counter
                    counter += 1
                    stack.append(nxt)
                    on_stack.add(nxt)
                    work.append((nxt, iter(sorted(graph.get(nxt, ())))))
                    advanced = True
                    break
                if nxt in on_stack:
                    low[node] = min(low[node], index[nxt])
            if advanced:
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    components.append(sorted(component))
    return sorted(components)


def a_cycle(graph: dict[str, set[str]], component: list[str]) -> list[str]:
    """One closed path inside a component (a -> b -> ... -> a), to show in the failure."""
    members = set(component)
    start = component[0]
    path, seen = [start], {start}
    # Breadth-first search back to the start, inside the component.
    frontier = [[start]]
    while frontier:
        next_frontier = []
        for trail in frontier:
            for nxt in sorted(graph[trail[-1]] & members):
                if nxt == start:
                    return [*trail, start]
                if nxt not in seen:
                    seen.add(nxt)
                    next_frontier.append([*trail, nxt])
        frontier = next_frontier
    return path


def describe(graph: dict[str, set[str]]) -> str:
    lines = []
    for component in cycles(graph):
        lines.append(f"cycle among {', '.join(component)}:")
        lines.append("    " + " -> ".join(a_cycle(graph, component)))
        for module in component:
            inside = sorted(graph[module] & set(component))
            lines.append(f"    {module} imports {', '.join(inside)}")
    return "\n".join(lines)


def test_graph_reads_every_kind_of_import(tmp_path):
    """The reader counts function-level, TYPE_CHECKING and relative imports (a cycle it misses
    would pass silently)."""
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text('_NAMES = {"Thing": "pkg.c"}\n')
    (pkg / "a.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg.b import X\n")
    (pkg / "b.py").write_text("def f():\n    from . import a\n    from .sub import deep\n")
    (pkg / "c.py").write_text("from pkg import Thing\n")
    (pkg / "d.py").write_text("from pkg import Thing\n")
    (pkg / "sub" / "__init__.py").write_text("from .. import d\n")
    (pkg / "sub" / "deep.py").write_text("import pkg.sub\nfrom ..a import X\n")
    graph = import_graph(tmp_path, "pkg")
    assert graph == {
        "pkg": set(), "pkg.a": {"pkg.b"}, "pkg.b": {"pkg.a", "pkg.sub.deep"}, "pkg.c": set(),
        "pkg.d": {"pkg.c"}, "pkg.sub": {"pkg.d"}, "pkg.sub.deep": {"pkg.sub", "pkg.a"},
    }
    assert cycles(graph) == [["pkg.a", "pkg.b", "pkg.sub.deep"]]
    assert a_cycle(graph, ["pkg.a", "pkg.b", "pkg.sub.deep"]) == ["pkg.a", "pkg.b", "pkg.a"]


def test_no_import_cycles():
    graph = import_graph()
    assert len(graph) > 20, "the package's modules were not found"
    found = describe(graph)
    assert not found, "import cycles (a lower stage imports a higher one):\n" + found


#: The stages, low to high (issue 22's order; a package stands for its sub-modules). Modules not
#: named (private helpers such as ``dipfit._compile``, ``progress``, ``limits``, ``datasets``) are
#: not ranked; the cycle test above still covers them.
STAGES = (
    ("dipfit.errors", "dipfit._names"),
    ("dipfit.anthropometrics",),
    ("dipfit.model",),
    ("dipfit.controller",),
    ("dipfit.protocols",),
    # Forks, figure workers and task runners: below everything that runs work side by side; a
    # figure worker decodes a result's protocol (and imports plots, which anyone may).
    ("dipfit.parallel",),
    ("dipfit.integrate",),
    ("dipfit.simulation",),
    ("dipfit.metrics",),
    ("dipfit.analysis",),
    ("dipfit.records", "dipfit.io"),
    ("dipfit.fitting",),
    # Predicted standard errors and optimal protocols: the fit's sensitivities on a simulated twin.
    ("dipfit.design",),
    ("dipfit.studies",),
    # The report reads fit folders and cohorts (files), analyses a trial again and draws with plots.
    ("dipfit.report",),
    ("dipfit.plots", "dipfit.cli", "dipfit.jobs", "dipfit.__main__"),
)

#: The imports that may point up the stages: a result drawing itself (``.plot()`` calls
#: ``plots``, which takes arrays or a result's fields, never the class), and
#: ``SimulationResult.steps()`` / ``.plot()`` computing the per-step table with the analysis and
#: the metrics, which read a run's fields (``analysis.SteppedRun``), never the class; and
#: ``SimulationResult.save()`` writing through the edge's file writers (the output folder and the
#: CSV writer), which take paths and plain tables, never the class; and ``GainTable.report()``
#: writing its page through the report, which reads the folder ``GainTable.save()`` wrote (files),
#: never the class.
UPWARD_ALLOWED = {
    ("dipfit.fitting.results", "dipfit.report"),
    ("dipfit.simulation", "dipfit.analysis"),
    ("dipfit.simulation", "dipfit.metrics"),
    ("dipfit.simulation", "dipfit.io.outputs"),
    ("dipfit.simulation", "dipfit.io.files"),
}


def stage_of(module: str) -> int | None:
    """The rank of the most specific stage that names ``module`` or one of its packages."""
    best = None
    for rank, names in enumerate(STAGES):
        for name in names:
            if (module == name or module.startswith(name + ".")) and (best is None or len(name) > best[1]):
                best = (rank, len(name))
    return None if best is None else best[0]


def test_lower_stages_never_import_higher_ones():
    graph = import_graph()
    upward = sorted(
        f"{a} -> {b}" for a, targets in graph.items() for b in targets
        if stage_of(a) is not None and stage_of(b) is not None and stage_of(b) > stage_of(a)
        and b != "dipfit.plots" and (a, b) not in UPWARD_ALLOWED
    )
    assert not upward, "a lower stage imports a higher one (move the code down, or take a protocol):\n" + "\n".join(
        upward)
