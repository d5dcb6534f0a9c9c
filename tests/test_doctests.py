"""The Examples sections of the public API, run against the installed package."""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

import rotflow_cli

MODULES = sorted(
    m.name
    for m in pkgutil.walk_packages(rotflow_cli.__path__, prefix="rotflow_cli.")
    if not m.name.endswith("__main__")
)


@pytest.mark.parametrize("name", MODULES)
def test_doctests(name):
    mod = importlib.import_module(name)
    result = doctest.testmod(mod, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0, f"{result.failed} doctest(s) failed in {name}"


def test_doctests_exist():
    total = sum(
        doctest.DocTestFinder().find(importlib.import_module(n)).__len__() for n in MODULES
    )
    assert total > 10
