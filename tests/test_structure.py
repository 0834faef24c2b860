"""The package's layering, read from its source: which modules import which at import time."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "srmt"


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path, import_time: bool) -> set[str]:
    """The srmt modules that ``path`` imports: all of them, or (``import_time``) only those imported
    when it is imported: statements at module level, not inside functions (which import on demand)
    nor under ``if TYPE_CHECKING``."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    tree = ast.parse(path.read_text())
    if import_time:
        nodes = []
        for node in tree.body:
            if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
                continue
            nodes.extend(node.body if isinstance(node, ast.Try) else [node])
    else:
        nodes = list(ast.walk(tree))
    found: set[str] = set()
    for stmt in nodes:
        if isinstance(stmt, ast.Import):
            found.update(a.name for a in stmt.names if a.name.startswith("srmt"))
        elif isinstance(stmt, ast.ImportFrom):
            if stmt.level:
                base = package.split(".")[: len(package.split(".")) - stmt.level + 1]
                target = ".".join([*base, stmt.module] if stmt.module else base)
            else:
                target = stmt.module or ""
            if target.startswith("srmt"):
                found.add(target)
    return found


def import_graph(import_time: bool = True) -> dict[str, set[str]]:
    return {module_name(p): imports(p, import_time) for p in PACKAGE.rglob("*.py")}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """A cycle of the directed graph as a list of nodes (first == last), or None."""
    state: dict[str, int] = {}  # 1 on the current path, 2 done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt) :] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_the_cycle_finder_finds_a_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


def test_no_import_cycles():
    # a package's __init__ importing its own submodules is not a cycle of the layering
    graph = {m: {t for t in deps if not t.startswith(m + ".")} for m, deps in import_graph().items()}
    assert find_cycle(graph) is None


@pytest.mark.parametrize(
    "below, above",
    [
        ("srmt.qplex", "srmt.ppo"),  # the learners are siblings on srmt.loop
        ("srmt.mamba", "srmt.ppo"),
        ("srmt.ppo", "srmt.qplex"),
        ("srmt.ppo", "srmt.mamba"),
        ("srmt.envs", "srmt.models"),  # the engine knows nothing of the networks
        ("srmt.envs", "srmt.ppo"),
        ("srmt.models", "srmt.ppo"),
        ("srmt.native", "srmt.models"),
    ],
)
def test_layering(below, above):
    for module, deps in import_graph(import_time=False).items():
        if module == below or module.startswith(below + "."):
            wrong = sorted(d for d in deps if d == above or d.startswith(above + "."))
            assert not wrong, f"{module} imports {wrong}"


def test_the_layering_check_sees_imports():
    graph, lazy = import_graph(), import_graph(import_time=False)
    assert "srmt.loop" in graph["srmt.ppo.learner"] and "srmt.loop" in graph["srmt.qplex.learner"]
    assert "srmt.envs.grid" in graph["srmt.episodes"]
    assert "srmt.ppo.learner" in lazy["srmt.training"] and "srmt.ppo.learner" not in graph["srmt.training"]
