"""Shared fixtures: where the project's real test data lives (tests/data, see its README)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# The tests share the benchmarks' case builders and scoring (cases, scoring, rt_scoring).
sys.path.insert(0, str(ROOT / "benchmarks"))


def shared_data() -> Path:
    """The real data the tests and benchmarks use, carried in the project (tests/data)."""
    path = ROOT / "tests" / "data"
    if not path.is_dir():
        # Never skip: the real-data tests are the hard cases.
        raise RuntimeError(f"real test data not found at {path}")
    return path


@pytest.fixture(scope="session")
def data_dir() -> Path:
    return shared_data()


@pytest.fixture(scope="session")
def sample_dir() -> Path:
    return ROOT / "sample_data"
