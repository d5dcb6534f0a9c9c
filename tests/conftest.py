"""Shared fixtures: where the real data of ../shared/data lives."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# The tests share the benchmarks' case builders and scoring (cases, scoring, rt_scoring).
sys.path.insert(0, str(ROOT / "benchmarks"))


def shared_data() -> Path:
    env = os.environ.get("ROTFLOW_SHARED_DATA")
    path = Path(env) if env else ROOT.parent / "shared" / "data"
    if not path.is_dir():
        # Never skip: the real-data tests are the hard cases.
        raise RuntimeError(
            f"real test data not found at {path}; set ROTFLOW_SHARED_DATA to the shared/data folder"
        )
    return path


@pytest.fixture(scope="session")
def data_dir() -> Path:
    return shared_data()


@pytest.fixture(scope="session")
def sample_dir() -> Path:
    return ROOT / "sample_data"
