"""The geometry package's imports run one way (STYLE.md): no module of it imports, at the
top or inside a function, a module that imports it back, directly or through others."""

import ast
from pathlib import Path

from import_graph import find_cycle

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


def test_the_cycle_finder_finds_a_cycle_through_three_modules():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None


def test_geometry_modules_import_one_way():
    graph = {p.stem: _imports(p) for p in GEOMETRY.glob("*.py") if p.stem != "__init__"}
    assert {"stack", "selfcheck", "interpolate", "planes"} <= set(graph)
    assert find_cycle(graph) is None, f"import cycle: {' -> '.join(find_cycle(graph))}"
