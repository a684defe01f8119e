"""No import cycles in ``pipeline/`` or ``rig/``, ``rig/`` never imports ``pipeline/``, and the
controllers (``rig/controllers/``) never import the twin (``rig/twin/``): plants live in the twin,
and a controller gets the one it runs on from its caller.

The graph has an edge for every import a module runs: at module level and inside functions
(a lazy import is still a run-time dependency); imports under ``if TYPE_CHECKING:`` are left
out, since they never run. ``from package import name`` is an edge to ``package.name`` when that
is a module, else to ``package``.
"""

from __future__ import annotations

import ast
import functools
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("pipeline", "rig")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


@functools.cache
def _tree(path: Path) -> ast.Module:
    """A module's syntax tree, parsed once for every test here."""
    return ast.parse(path.read_text(), str(path))


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


class _Imports(ast.NodeVisitor):
    def __init__(self, module: str, is_package: bool) -> None:
        self.package = module if is_package else module.rpartition(".")[0]
        self.found: list[tuple[str, list[str]]] = []

    def visit_If(self, node: ast.If) -> None:
        if "TYPE_CHECKING" in ast.unparse(node.test):
            for child in node.orelse:
                self.visit(child)
            return
        self.generic_visit(node)

    def visit_Import(self, node: ast.Import) -> None:
        for alias in node.names:
            self.found.append((alias.name, []))

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        base = node.module or ""
        if node.level:
            anchor = self.package.split(".")[: len(self.package.split(".")) - node.level + 1]
            base = ".".join([*anchor, base] if base else anchor)
        self.found.append((base, [a.name for a in node.names]))


@functools.cache
def import_graph() -> dict[str, set[str]]:
    """Module -> the project modules it imports."""
    modules = _modules()
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        visitor = _Imports(name, path.name == "__init__.py")
        visitor.visit(_tree(path))
        edges = set()
        for base, names in visitor.found:
            targets = [f"{base}.{n}" for n in names if f"{base}.{n}" in modules]
            if len(targets) < len(names) or not names:
                targets.append(base)
            edges.update(t for t in targets if t in modules and t != name)
        graph[name] = edges
    return graph


def crossings(graph: dict[str, set[str]], src: str, dst: str) -> dict[str, list[str]]:
    """Modules of package ``src`` (it and everything under it) that import from package ``dst``."""

    def inside(module: str, package: str) -> bool:
        return module == package or module.startswith(package + ".")

    out = {m: sorted(e for e in edges if inside(e, dst)) for m, edges in graph.items()}
    return {m: e for m, e in out.items() if inside(m, src) and e}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a list of modules (first repeated at the end), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return [*stack[stack.index(nxt) :], nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_the_graph_sees_the_project() -> None:
    graph = import_graph()
    assert "pipeline.align.rows" in graph["pipeline.align"]
    assert "rig.interfaces" in graph["pipeline.recording.records"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycles() -> None:
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def test_rig_never_imports_pipeline() -> None:
    graph = import_graph()
    wrong = {m: sorted(e for e in graph[m] if e.startswith("pipeline")) for m in graph}
    assert not {m: e for m, e in wrong.items() if m.startswith("rig") and e}


def test_every_module_sets_its_exports_once() -> None:
    """A second ``__all__ = [...]`` silently replaces the first: each module states one."""
    twice = []
    for name, path in _modules().items():
        tree = _tree(path)
        sets = [
            n
            for n in tree.body
            if isinstance(n, ast.Assign | ast.AnnAssign)
            and "__all__" in ast.unparse(n.targets[0] if isinstance(n, ast.Assign) else n.target)
        ]
        if len(sets) > 1:
            twice.append(name)
    assert twice == []


def test_the_package_rule_sees_a_lazy_import_inside_a_function() -> None:
    # A synthetic controller that builds a twin itself, the way the rule must catch.
    source = "def run():\n    from rig.twin import make_twin_rig\n    return make_twin_rig\n"
    visitor = _Imports("rig.controllers.fake", is_package=False)
    visitor.visit(ast.parse(source))
    assert ("rig.twin", ["make_twin_rig"]) in visitor.found
    graph = {"rig.controllers.fake": {"rig.twin"}, "rig.twinkle": {"rig.twin.world"}}
    assert crossings(graph, "rig.controllers", "rig.twin") == {"rig.controllers.fake": ["rig.twin"]}
    assert crossings({"rig.controllers.x": {"rig.twinkle"}}, "rig.controllers", "rig.twin") == {}


def test_controllers_never_import_the_twin() -> None:
    graph = import_graph()
    assert any(m.startswith("rig.controllers.") for m in graph)  # the rule has modules to check
    assert crossings(graph, "rig.controllers", "rig.twin") == {}
