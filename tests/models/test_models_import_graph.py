"""The `vtt` package's import graph has no circle, counting the imports inside functions too
(an import inside a function hides a circle from Python, not from the reader)."""

from __future__ import annotations

import ast
from pathlib import Path

VTT = Path(__file__).resolve().parents[2] / "vtt"


def _module(path: Path, root: Path) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph(packages: tuple[str, ...] = ("vtt",), root: Path = VTT.parent
                 ) -> dict[str, set[str]]:
    """module -> the modules of `packages` it imports (anywhere in its file)."""
    modules = {_module(p, root): p for package in packages for p in (root / package).rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        edges = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                # `from vtt.models import x` may name a submodule x or an attribute of vtt.models
                targets = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            else:
                continue
            edges |= {t for t in targets if t in modules and t != name}
        graph[name] = edges
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}  # 1: on the path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)):
            return found
    return None


def test_the_vtt_package_has_no_import_circle():
    graph = import_graph()
    assert "vtt.models.tokens" in graph and "vtt.models.fusion" in graph["vtt.models.tokens"]
    cycle = find_cycle(graph)
    assert cycle is None, " -> ".join(cycle)


def test_the_cycle_finder_finds_one():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_the_vtt_package_imports_no_service_code_and_no_zenoh():
    """The layout's rule: `vtt/` is a plain library; only services/ wire it to Zenoh."""
    bad = []
    for path in VTT.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            else:
                continue
            bad += [f"{_module(path)} imports {n}" for n in names
                    if n.split(".")[0] in ("services", "zenoh", "bench")]
    assert not bad, bad
