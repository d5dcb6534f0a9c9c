"""The Examples of the public API and the Python examples of the docs, run as doctests.

Examples that read the project's test data name it relative to the project's root, so
each runs from there.
"""

from __future__ import annotations

import doctest
import importlib
import pkgutil
import re
from pathlib import Path

import pytest

import rotflow_cli

ROOT = Path(__file__).resolve().parents[1]
FLAGS = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE
MODULES = sorted(
    m.name
    for m in pkgutil.walk_packages(rotflow_cli.__path__, prefix="rotflow_cli.")
    if not m.name.endswith("__main__")
)
#: the public API: each must have an Examples section that runs
API = ["fill_labels", "fill_rtstruct_file", "compare_masks"]
#: pages with Python examples (fenced ```python blocks of ``>>>`` lines)
PAGES = sorted(p.relative_to(ROOT).as_posix() for p in (ROOT / "docs").glob("*.md")
               if ">>>" in p.read_text(encoding="utf-8"))


@pytest.mark.parametrize("name", ["rotflow_cli", *MODULES])
def test_doctests(name, monkeypatch):
    monkeypatch.chdir(ROOT)
    mod = importlib.import_module(name)
    result = doctest.testmod(mod, optionflags=FLAGS)
    assert result.failed == 0, f"{result.failed} doctest(s) failed in {name}"


def test_doctests_exist():
    total = sum(
        doctest.DocTestFinder().find(importlib.import_module(n)).__len__() for n in MODULES
    )
    assert total > 10


@pytest.mark.parametrize("name", API)
def test_public_api_has_examples(name):
    func = getattr(rotflow_cli, name)
    assert name in rotflow_cli.__all__
    (test,) = doctest.DocTestFinder().find(func, name)
    assert len(test.examples) >= 3, f"{name}: its docstring has no Examples to run"
    assert "Parameters\n" in func.__doc__ and "Returns\n" in func.__doc__


def _page_blocks(text: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)


def test_the_api_page_has_examples():
    assert "docs/python-api.md" in PAGES
    text = (ROOT / "docs/python-api.md").read_text(encoding="utf-8")
    for name in API:
        assert f"{name}(" in text, f"docs/python-api.md does not show {name}"


@pytest.mark.parametrize("page", PAGES)
def test_docs_examples(page, monkeypatch):
    """Every ```python block of the page, one after the other in one namespace."""
    monkeypatch.chdir(ROOT)
    blocks = _page_blocks((ROOT / page).read_text(encoding="utf-8"))
    assert blocks, f"{page}: '>>>' outside a ```python block"
    parser, runner = doctest.DocTestParser(), doctest.DocTestRunner(optionflags=FLAGS)
    globs: dict = {}
    for k, block in enumerate(blocks):
        test = parser.get_doctest(block, globs, f"{page}[{k}]", page, 0)
        runner.run(test, clear_globs=False)
        globs = test.globs  # DocTest copies the namespace: carry it to the next block
    summary = runner.summarize(verbose=False)
    assert summary.failed == 0, f"an example of {page} failed (see stdout)"
    assert summary.attempted >= len(blocks)
