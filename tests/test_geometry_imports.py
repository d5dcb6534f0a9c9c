"""The geometry package's imports run one way (STYLE.md): no module of it imports, at the
top or inside a function, a module that imports it back, directly or through others."""

import ast
from pathlib import Path

GEOMETRY = Path(__file__).resolve().parents[1] / "rotflow_cli" / "geometry"


def _imports(path: Path) -> set[str]:
    """The geometry modules ``path`` imports, anywhere in it."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module.startswith("rotflow_cli.geometry."):
                out.add(node.module.split(".")[2])
            elif node.module == "rotflow_cli.geometry":
                out |= {a.name for a in node.names}
        elif isinstance(node, ast.Import):
            out |= {a.name.split(".")[2] for a in node.names if a.name.startswith("rotflow_cli.geometry.")}
    return out - {path.stem}


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle of ``graph`` (module -> modules it imports), or None."""
    state: dict[str, int] = {}

    def visit(m, path):
        state[m] = 1
        for d in sorted(graph.get(m, ())):
            if state.get(d) == 1:
                return path[path.index(d):] + [d] if d in path else [m, d]
            if d not in state:
                found = visit(d, path + [d])
                if found:
                    return found
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state:
            found = visit(m, [m])
            if found:
                return found
    return None


def test_the_cycle_finder_finds_a_cycle_through_three_modules():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None


def test_geometry_modules_import_one_way():
    graph = {p.stem: _imports(p) for p in GEOMETRY.glob("*.py") if p.stem != "__init__"}
    assert {"stack", "selfcheck", "interpolate", "planes"} <= set(graph)
    assert _cycle(graph) is None, f"import cycle: {' -> '.join(_cycle(graph))}"
