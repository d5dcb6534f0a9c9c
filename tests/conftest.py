"""Shared fixtures: where the project's real test data lives (tests/data, see its README)."""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path

import numpy as np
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


class DeepMindReference:
    """DeepMind's ``surface-distance`` (PyPI ctg-surface-distance, a test dependency): the
    reference the surfel metrics are checked against, through its own public functions.

    ``metrics`` gives surface Dice (``compute_surface_dice_at_tolerance``), HD95 and HD
    (``compute_robust_hausdorff`` at 95 and 100) and MSD: the two
    ``compute_average_surface_distance`` values averaged with the surface areas as weights.
    ``apl`` is Vaassen's added path length on its 2-D contour elements: per slice, the length
    of the reference's elements farther than the tolerance from the test's.
    """

    def __init__(self):
        import surface_distance

        self.sd = surface_distance

    @staticmethod
    @contextlib.contextmanager
    def _numpy1():
        # Written for numpy 1: with one mask empty it reaches for np.Inf (gone in numpy 2).
        had = hasattr(np, "Inf")
        if not had:
            np.Inf = np.inf
        try:
            with np.errstate(invalid="ignore", divide="ignore"):  # its 0/0 of an empty side
                yield
        finally:
            if not had:
                del np.Inf

    def _distances(self, a, b, spacing):
        with self._numpy1():
            return self.sd.compute_surface_distances(a, b, tuple(spacing))

    def metrics(self, a, b, spacing, tol) -> dict[str, float]:
        with self._numpy1():
            sd = self.sd.compute_surface_distances(a, b, tuple(spacing))
            asd = self.sd.compute_average_surface_distance(sd)
            out = {
                "surface_dice": float(self.sd.compute_surface_dice_at_tolerance(sd, tol)),
                "hd95_mm": float(self.sd.compute_robust_hausdorff(sd, 95)),
                "hd_mm": float(self.sd.compute_robust_hausdorff(sd, 100)),
            }
        areas = (sd["surfel_areas_gt"].sum(), sd["surfel_areas_pred"].sum())
        sides = [(m, w) for m, w in zip(asd, areas) if w > 0]  # an empty side's mean is 0/0
        out["msd_mm"] = float(sum(m * w for m, w in sides) / sum(w for _, w in sides))
        return out

    def apl(self, ref, test, spacing, tol) -> float:
        total = 0.0
        for k in range(ref.shape[0]):
            if ref[k].any():
                sd = self._distances(ref[k], test[k], spacing[1:])
                total += float(sd["surfel_areas_gt"][sd["distances_gt_to_pred"] > tol].sum())
        return total


@pytest.fixture(scope="session")
def deepmind() -> DeepMindReference:
    return DeepMindReference()


@pytest.fixture(scope="session")
def structure_sets(tmp_path_factory):
    """Three real structures in every format on a crop of the project's CT (tests/structures_data.py)."""
    from structures_data import build

    return build(shared_data(), tmp_path_factory.mktemp("structure_sets"))
