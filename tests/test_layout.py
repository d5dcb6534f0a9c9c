"""The layout (issue 22, STYLE.md): modules of one concern, none over 600 lines, and imports
that run one way: no module of rotflow_cli imports, at the top or inside a function, a module
that imports it back, directly or through others."""

from __future__ import annotations

import ast
from pathlib import Path

from import_graph import find_cycle

PACKAGE = Path(__file__).resolve().parents[1] / "rotflow_cli"
MAX_LINES = 600


def _modules() -> dict[str, Path]:
    out = {}
    for p in sorted(PACKAGE.rglob("*.py")):
        parts = p.relative_to(PACKAGE.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            continue  # a package's re-exports are not a module of its own
        out[".".join(parts)] = p
    return out


def _imports(path: Path, modules: set[str]) -> set[str]:
    """The rotflow_cli modules ``path`` imports anywhere in it (``from pkg import mod`` too)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module in modules:
                out.add(node.module)
            out |= {f"{node.module}.{a.name}" for a in node.names if f"{node.module}.{a.name}" in modules}
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name in modules}
    return out


def test_no_module_is_over_600_lines():
    long = {name: n for name, p in _modules().items() if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not long, long


def test_no_import_cycle_in_the_package():
    modules = _modules()
    graph = {m: _imports(p, set(modules)) - {m} for m, p in modules.items()}
    assert find_cycle(graph) is None, " -> ".join(find_cycle(graph))

