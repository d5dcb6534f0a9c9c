"""Metrics of rotflow_cli.geometry.metrics against brute force on point sets.

The brute-force versions below share no code with the module: surface voxels are found
by looking at the face neighbours of every voxel one by one, distances by
``scipy.spatial.distance.cdist`` on voxel index times spacing.
"""

from __future__ import annotations

import math

import brute
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.distance import cdist

from rotflow_cli.geometry import metrics as M

#: The tests in this file check the voxel-count model against brute force; the surfel model
#: is checked against the reference implementation in test_surfels.py.
V = "voxels"

SPACINGS = [(2.5, 0.7, 1.3), (0.5, 3.0, 1.1), (1.7, 1.0, 0.4)]


# --------------------------------------------------------------------------- brute force
def bf_surface_points(mask: np.ndarray) -> np.ndarray:
    return np.argwhere(brute.surface(mask))


def bf_directed(a, b, spacing):
    return brute.directed(brute.surface(a), brute.surface(b), spacing)


def bf_all(a, b, spacing, tol):
    if not a.any() and not b.any():
        return dict(dice=1.0, hd95=0.0, msd=0.0, sd=1.0, hd=0.0)
    if not a.any() or not b.any():
        return dict(dice=0.0, hd95=math.inf, msd=math.inf, sd=0.0, hd=math.inf)
    dab, dba = bf_directed(a, b, spacing), bf_directed(b, a, spacing)
    both = np.concatenate([dab, dba])
    return dict(
        dice=2 * np.sum(a & b) / (a.sum() + b.sum()),
        hd95=max(np.percentile(dab, 95), np.percentile(dba, 95)),
        hd=max(dab.max(), dba.max()),
        msd=both.mean(),
        sd=np.mean(both <= tol + M.DISTANCE_EPS_MM),
    )


def bf_apl(ref, test, spacing, tol, axis):
    ref = np.moveaxis(ref, axis, 0)
    test = np.moveaxis(test, axis, 0)
    sp2 = np.delete(np.asarray(spacing, float), axis)
    total = 0.0
    for k in range(ref.shape[0]):
        r, t = ref[k], test[k]
        pr = bf_surface_points(r)
        pt = np.array(bf_surface_points(t), float).reshape(-1, 2) * sp2
        for p in pr:
            if len(pt):
                d = cdist(np.array([p], float) * sp2, pt).min()
                if d <= tol + M.DISTANCE_EPS_MM:
                    continue
            i, j = p
            for di, dj, length in ((-1, 0, sp2[1]), (1, 0, sp2[1]), (0, -1, sp2[0]), (0, 1, sp2[0])):
                ii, jj = i + di, j + dj
                inside = 0 <= ii < r.shape[0] and 0 <= jj < r.shape[1] and r[ii, jj]
                if not inside:
                    total += length
    return total


# --------------------------------------------------------------------------- strategies
@st.composite
def mask_pairs(draw):
    shape = tuple(draw(st.integers(1, 7)) for _ in range(3))
    n = int(np.prod(shape))
    bits_a = draw(st.lists(st.booleans(), min_size=n, max_size=n))
    mode = draw(st.sampled_from(["random", "shifted", "blob"]))
    a = np.array(bits_a, bool).reshape(shape)
    if mode == "random":
        b = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)), bool).reshape(shape)
    elif mode == "shifted":
        shift = tuple(draw(st.integers(-2, 2)) for _ in range(3))
        b = np.roll(a, shift, axis=(0, 1, 2))
    else:  # boxes: solid shapes with real interiors
        a = np.zeros(shape, bool)
        b = np.zeros(shape, bool)
        for m in (a, b):
            lo = [draw(st.integers(0, s - 1)) for s in shape]
            hi = [draw(st.integers(lo_i, s - 1)) for lo_i, s in zip(lo, shape)]
            m[lo[0] : hi[0] + 1, lo[1] : hi[1] + 1, lo[2] : hi[2] + 1] = True
    spacing = tuple(draw(st.floats(0.3, 4.0)) for _ in range(3))
    return a, b, spacing


def _close(x, y):
    if math.isinf(y):
        return math.isinf(x)
    return x == pytest.approx(y, rel=1e-9, abs=1e-9)


@settings(max_examples=120, deadline=None)
@given(mask_pairs(), st.floats(0.0, 5.0))
def test_metrics_match_brute_force(pair, tol):
    a, b, spacing = pair
    want = bf_all(a, b, spacing, tol)
    assert _close(M.dice(a, b), want["dice"])
    assert _close(M.hd95(a, b, spacing, surface=V), want["hd95"])
    assert _close(M.hausdorff(a, b, spacing, surface=V), want["hd"])
    assert _close(M.mean_surface_distance(a, b, spacing, surface=V), want["msd"])
    assert _close(M.surface_dice(a, b, spacing, tol, surface=V), want["sd"])
    together = M.surface_metrics(a, b, spacing, tol, surface=V)
    assert _close(together["hd95_mm"], want["hd95"]) and _close(together["hd_mm"], want["hd"])
    assert _close(together["msd_mm"], want["msd"]) and _close(together["surface_dice"], want["sd"])


@settings(max_examples=80, deadline=None)
@given(mask_pairs())
def test_directed_distances_match_brute_force(pair):
    a, b, spacing = pair
    got = np.sort(M.surface_distances(a, b, spacing, surface=V))
    want = np.sort(bf_directed(a, b, spacing))
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


@settings(max_examples=80, deadline=None)
@given(mask_pairs(), st.floats(0.0, 5.0), st.integers(0, 2))
def test_added_path_length_matches_brute_force(pair, tol, axis):
    ref, test, spacing = pair
    got = M.added_path_length(ref, test, spacing, tol, axis=axis, surface=V)
    assert got == pytest.approx(bf_apl(ref, test, spacing, tol, axis), rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("spacing", SPACINGS)
def test_surface_inside_larger_volume_is_cropped_correctly(spacing):
    """The cropped computation equals brute force when masks touch the array border."""
    rng = np.random.default_rng(3)
    a = np.zeros((6, 9, 8), bool)
    b = np.zeros_like(a)
    a[0:4, 2:9, 1:5] = True  # touches two borders
    b[1:6, 0:7, 3:8] = rng.random((5, 7, 5)) > 0.3
    want = bf_all(a, b, np.array(spacing), 2.0)
    assert _close(M.hd95(a, b, spacing, surface=V), want["hd95"])
    assert _close(M.mean_surface_distance(a, b, spacing, surface=V), want["msd"])
    assert _close(M.surface_dice(a, b, spacing, 2.0, surface=V), want["sd"])


def test_surface_definition_on_a_cube():
    m = np.zeros((5, 5, 5), bool)
    m[1:4, 1:4, 1:4] = True
    s = M.surface(m)
    assert s.sum() == 26 and not s[2, 2, 2]
    full = np.ones((3, 3, 3), bool)  # the array border counts as outside
    assert M.surface(full).sum() == 26


def test_known_values_with_anisotropic_spacing():
    a = np.zeros((4, 10, 10), bool)
    a[1:3, 2:5, 2:5] = True
    b = np.roll(a, 2, axis=2)  # shifted 2 columns
    sp = (3.0, 0.5, 1.5)
    assert M.dice(a, b) == pytest.approx(2 * 2 * 3 * 1 / (2 * 18))
    # every surface voxel moves by exactly 2 columns = 3 mm, or finds a closer one
    assert M.hausdorff(a, b, sp, surface=V) == pytest.approx(3.0)
    assert M.surface_dice(a, b, sp, 3.0, surface=V) == 1.0
    assert M.volume_ml(a, sp) == pytest.approx(18 * 2.25 / 1000)


def test_empty_conventions():
    z = np.zeros((3, 3, 3), bool)
    o = z.copy()
    o[1, 1, 1] = True
    sp = (1.0, 2.0, 3.0)
    assert M.dice(z, z) == 1.0 and M.dice(z, o) == 0.0
    assert M.hd95(z, z, sp, surface=V) == 0.0 and math.isinf(M.hd95(z, o, sp, surface=V))
    assert M.mean_surface_distance(z, z, sp, surface=V) == 0.0 and math.isinf(M.mean_surface_distance(o, z, sp, surface=V))
    assert M.surface_dice(z, z, sp, 2.0, surface=V) == 1.0 and M.surface_dice(o, z, sp, 2.0, surface=V) == 0.0
    assert M.added_path_length(z, o, sp, 2.0, surface=V) == 0.0
    assert M.added_path_length(o, z, sp, 2.0, surface=V) == pytest.approx(2 * 2.0 + 2 * 3.0)
    assert M.surface_distances(z, o, sp, surface=V).size == 0


def test_bad_arguments():
    a = np.zeros((3, 3, 3), bool)
    with pytest.raises(ValueError, match="same shape"):
        M.hd95(a, np.zeros((3, 3, 4), bool), (1, 1, 1), surface=V)
    with pytest.raises(ValueError, match="spacing"):
        M.hd95(a, a, (1, 1), surface=V)
    with pytest.raises(ValueError, match="spacing"):
        M.hd95(a, a, (1, 0, 1), surface=V)
    with pytest.raises(ValueError, match="tolerance_mm"):
        M.surface_dice(a, a, (1, 1, 1), -1.0, surface=V)


def test_geometry_metrics_do_not_import_io():
    import subprocess
    import sys

    code = (
        "import sys, rotflow_cli.geometry.metrics; "
        "bad = [m for m in ('SimpleITK', 'pydicom', 'click') if m in sys.modules]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_surface_metrics_on_selected_slices_edge_cases():
    a = np.zeros((5, 6, 6), bool)
    a[1:4, 1:5, 1:5] = True
    b = a.copy()
    on = np.array([0, 0, 1, 0, 0], bool)
    # identical masks: every distance 0 on the selected slice
    assert M.surface_metrics(a, b, (2.0, 1.0, 1.0), 1.0, on=on, surface=V) == {
        "hd_mm": 0.0, "hd95_mm": 0.0, "msd_mm": 0.0, "surface_dice": 1.0}
    # nothing of either mask on the selected slices -> perfect by definition
    off = np.array([0, 0, 0, 0, 1], bool)
    assert M.surface_metrics(a, b, (2.0, 1.0, 1.0), 1.0, on=off, surface=V)["msd_mm"] == 0.0
    # only the reference has surface there: its distances to the other's whole surface
    c = np.zeros_like(a)
    c[3, 1:5, 1:5] = True
    m = M.surface_metrics(a, c, (2.0, 1.0, 1.0), 1.0, on=on, surface=V)  # 12 ring voxels, each 2 mm below c
    assert m["hd_mm"] == m["msd_mm"] == 2.0 and m["surface_dice"] == 0.0
    # APL counts the selected slices only
    assert M.added_path_length(a, c, (2.0, 1.0, 1.0), 0.0, on=on, surface=V) == 16.0
