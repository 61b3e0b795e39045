"""The import graph of ``retarget/``, ``mcm_ldm_core/`` and ``addon/``: no cycles, and one direction only.

The modules are parsed with :mod:`ast`, never imported: every ``import`` and ``from ... import`` statement counts,
at module level or inside a function (or an ``if TYPE_CHECKING:`` block) alike. ``from . import x`` is an import of
the submodule ``x`` when there is one (else of the package), ``from .mod import name`` an import of ``mod``;
relative imports are resolved against the importing module's package.

The allowed direction is addon -> mcm_ldm_core -> retarget: ``retarget`` imports neither of the others, and
``mcm_ldm_core`` never imports ``addon``. Subpackages (``mcm_ldm_core.training``, ``mcm_ldm_core.evaluation``, ...)
taken as one node each have no cycle either: two of them never depend on each other both ways.
"""

from __future__ import annotations

import ast
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
LAYERS = ("retarget", "mcm_ldm_core", "addon")  # each may import only the ones before it (and itself)


def module_files(root: Path, packages: tuple[str, ...] = LAYERS) -> dict[str, Path]:
    """Dotted module name -> source file, for every module of ``packages`` under ``root``."""
    modules: dict[str, Path] = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            if "__pycache__" in parts:
                continue
            if parts[-1] == "__init__":
                parts = parts[:-1]
            modules[".".join(parts)] = path
    return modules


def _resolve(name: str, modules: dict[str, Path]) -> str | None:
    """The module ``name`` refers to: itself, or its longest prefix that is one of ``modules`` (None: external)."""
    parts = name.split(".")
    while parts:
        candidate = ".".join(parts)
        if candidate in modules:
            return candidate
        parts.pop()
    return None


def imports_of(module: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The modules among ``modules`` that ``module`` (source at ``path``) imports, anywhere in its code."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = package.split(".") if package else []
                if node.level - 1 > len(anchor):
                    raise AssertionError(f"{module}: relative import beyond the top-level package")
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join(anchor + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            # ``from base import x``: the submodule base.x when there is one, else base itself.
            targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base for alias in node.names]
        else:
            continue
        for target in targets:
            resolved = _resolve(target, modules)
            if resolved is not None and resolved != module:
                found.add(resolved)
    return found


def import_graph(root: Path = REPO_ROOT) -> dict[str, set[str]]:
    """Module -> the modules it imports, for every module of ``LAYERS`` under ``root``."""
    modules = module_files(root)
    return {module: imports_of(module, path, modules) for module, path in modules.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import cycles of ``graph``: one list of modules per strongly connected component of two or more."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def visit(node: str) -> None:  # Tarjan's algorithm (the graph is small: recursion is fine)
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for successor in sorted(graph.get(node, ())):
            if successor not in index:
                visit(successor)
                low[node] = min(low[node], low[successor])
            elif successor in on_stack:
                low[node] = min(low[node], index[successor])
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

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return sorted(components)


def _cycle_path(component: list[str], graph: dict[str, set[str]]) -> list[str]:
    """One closed path through the first module of ``component`` (for the failure message)."""
    members = set(component)
    start = component[0]
    # Breadth-first search back to ``start`` inside the component.
    parents: dict[str, str] = {}
    frontier = [start]
    while frontier:
        following = []
        for node in frontier:
            for successor in sorted(graph[node] & members):
                if successor == start:
                    path = [node]
                    while path[-1] != start:
                        path.append(parents[path[-1]])
                    return [start, *reversed(path[:-1]), start] if len(path) > 1 else [start, node, start]
                if successor not in parents:
                    parents[successor] = node
                    following.append(successor)
        frontier = following
    return component


def subpackage_graph(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """``graph`` with the modules of each subpackage (``a.b.*`` where ``a.b`` is a package below a top-level one)
    merged into one node ``a.b``; a top-level package's own modules stay nodes of their own."""
    packages = {module for module in graph if module.count(".") == 1 and any(m.startswith(module + ".") for m in graph)}

    def node(module: str) -> str:
        head = ".".join(module.split(".")[:2])
        return head if head in packages else module

    merged: dict[str, set[str]] = {}
    for module, targets in graph.items():
        merged.setdefault(node(module), set()).update(node(t) for t in targets)
    for name, targets in merged.items():
        targets.discard(name)
    return merged


def direction_violations(graph: dict[str, set[str]]) -> list[str]:
    """``importer -> imported`` for every import against the direction addon -> mcm_ldm_core -> retarget."""
    layer = {name: rank for rank, name in enumerate(LAYERS)}
    return [
        f"{module} -> {target}"
        for module, targets in sorted(graph.items())
        for target in sorted(targets)
        if layer[target.split(".")[0]] > layer[module.split(".")[0]]
    ]


def test_graph_covers_every_package():
    graph = import_graph()
    for package in LAYERS:
        assert package in graph
    assert any(graph.values()), "no import between the packages' modules was found: the parser is broken"


def test_no_import_cycles():
    graph = import_graph()
    found = cycles(graph)
    assert not found, "import cycles:\n" + "\n".join(
        f"  {', '.join(component)}  (e.g. {' -> '.join(_cycle_path(component, graph))})" for component in found
    )


def test_no_cycles_between_subpackages():
    graph = subpackage_graph(import_graph())
    found = cycles(graph)
    assert not found, "cycles between subpackages:\n" + "\n".join(
        f"  {', '.join(component)}  (e.g. {' -> '.join(_cycle_path(component, graph))})" for component in found
    )


def test_imports_follow_addon_core_retarget():
    violations = direction_violations(import_graph())
    assert not violations, "imports against addon -> mcm_ldm_core -> retarget:\n  " + "\n  ".join(violations)


def test_checks_can_fail():
    """The checks themselves, on made-up graphs: a cycle and an upward import are reported."""
    graph = {"retarget.a": {"retarget.b"}, "retarget.b": {"retarget.c"}, "retarget.c": {"retarget.a"},
             "mcm_ldm_core.x": {"retarget.a", "addon.y"}, "addon.y": {"mcm_ldm_core.x"}}  # fmt: skip
    assert cycles(graph) == [["addon.y", "mcm_ldm_core.x"], ["retarget.a", "retarget.b", "retarget.c"]]
    assert _cycle_path(["retarget.a", "retarget.b", "retarget.c"], graph) == [
        "retarget.a", "retarget.b", "retarget.c", "retarget.a"]  # fmt: skip
    assert direction_violations(graph) == ["mcm_ldm_core.x -> addon.y"]
    packages = {"mcm_ldm_core.p": set(), "mcm_ldm_core.p.a": {"mcm_ldm_core.q.b"}, "mcm_ldm_core.q": set(),
                "mcm_ldm_core.q.b": {"mcm_ldm_core.top"}, "mcm_ldm_core.q.c": {"mcm_ldm_core.p"},
                "mcm_ldm_core.top": set()}  # fmt: skip
    assert subpackage_graph(packages) == {"mcm_ldm_core.p": {"mcm_ldm_core.q"},
                                          "mcm_ldm_core.q": {"mcm_ldm_core.top", "mcm_ldm_core.p"},
                                          "mcm_ldm_core.top": set()}  # fmt: skip
    assert cycles(subpackage_graph(packages)) == [["mcm_ldm_core.p", "mcm_ldm_core.q"]]


def test_relative_imports_resolve(tmp_path):
    """``from . import x`` is the submodule x, ``from .mod import name`` is mod, ``..`` climbs a package."""
    files = {
        "retarget/__init__.py": "from .bvh import read\n",
        "retarget/bvh.py": "import numpy\n",
        "mcm_ldm_core/__init__.py": "",
        "mcm_ldm_core/runtime/__init__.py": "from . import backend\n",
        "mcm_ldm_core/runtime/backend.py": "def f():\n    from ..options import X\n    import retarget.bvh\n",
        "mcm_ldm_core/options.py": "from retarget import read\n",
        "addon/__init__.py": "",
    }
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    graph = import_graph(tmp_path)
    assert graph["retarget"] == {"retarget.bvh"}
    assert graph["mcm_ldm_core.runtime"] == {"mcm_ldm_core.runtime.backend"}
    assert graph["mcm_ldm_core.runtime.backend"] == {"mcm_ldm_core.options", "retarget.bvh"}
    assert graph["mcm_ldm_core.options"] == {"retarget"}
