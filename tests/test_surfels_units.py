"""Unit tests of geometry/surfels.py written against mutmut survivors (issue 15).

Oracles: brute-force corner codes / element lengths, hand-computed lengths with anisotropic
spacing, empty masks, one voxel, 2-D and 3-D.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from rotflow_cli.geometry.surfels import (
    corner_codes,
    element_table,
    surfel_distances,
    surfels,
    weighted_percentile,
)


def _brute_border(mask: np.ndarray) -> np.ndarray:
    """Corners (shape + 1) whose 2^d neighbouring voxels are neither all in nor all out."""
    shape = tuple(n + 1 for n in mask.shape)
    out = np.zeros(shape, bool)
    for c in itertools.product(*(range(n) for n in shape)):
        vals = []
        for k in itertools.product((0, 1), repeat=mask.ndim):
            v = tuple(ci - 1 + ki for ci, ki in zip(c, k))
            inside = all(0 <= vi < n for vi, n in zip(v, mask.shape)) and bool(mask[v])
            vals.append(inside)
        out[c] = any(vals) and not all(vals)
    return out


@pytest.mark.parametrize("ndim", [2, 3])
def test_both_masks_empty_gives_four_empty_float_arrays(ndim):
    z = np.zeros((3,) * ndim, bool)
    sd = surfel_distances(z, z, (1.0,) * ndim)
    for arr in (sd.d_ab, sd.area_a, sd.d_ba, sd.area_b):
        assert isinstance(arr, np.ndarray)
        assert arr.shape == (0,)
    assert float(np.sum(sd.area_a)) == 0.0


@pytest.mark.parametrize("ndim", [2, 3])
def test_one_side_empty_distances_are_inf_one_per_surfel(ndim):
    a = np.zeros((4,) * ndim, bool)
    a[(1,) * ndim] = True
    z = np.zeros_like(a)
    n = int(_brute_border(a).sum())
    assert n == 2**ndim
    sd = surfel_distances(a, z, (1.0, 2.0, 3.0)[:ndim])
    assert sd.d_ab.dtype == float and sd.d_ab.shape == (n,)
    assert np.isposinf(sd.d_ab).all()
    assert sd.d_ba.shape == (0,) and sd.area_b.shape == (0,)
    sd2 = surfel_distances(z, a, (1.0, 2.0, 3.0)[:ndim])
    assert sd2.d_ba.dtype == float and sd2.d_ba.shape == (n,) and np.isposinf(sd2.d_ba).all()
    assert sd2.d_ab.shape == (0,) and sd2.area_a.shape == (0,)


def test_float_and_label_masks_are_read_as_bool():
    a = np.zeros((5, 6), bool)
    a[1:3, 2:5] = True
    b = np.zeros((5, 6), bool)
    b[2:4, 1:3] = True
    ref = surfel_distances(a, b, (0.5, 2.0))
    for aa, bb in [(a.astype(float), b), (a, b.astype(float)), (a * 0.5, b * 2.5)]:
        sd = surfel_distances(aa, bb, (0.5, 2.0))
        for x, y in zip((ref.d_ab, ref.area_a, ref.d_ba, ref.area_b),
                        (sd.d_ab, sd.area_a, sd.d_ba, sd.area_b)):
            np.testing.assert_allclose(x, y)


def _on_reference(mask, on, spacing):
    """Brute force: corner plane i weighs 0.5*(on[i-1] + on[i]) with the array ends clamped."""
    border, area = surfels(mask, spacing)
    n0 = mask.shape[0]
    w = np.array([0.5 * (on[min(max(i - 1, 0), n0 - 1)] + on[min(i, n0 - 1)]) for i in range(n0 + 1)],
                 float)
    w = w.reshape((-1,) + (1,) * (mask.ndim - 1))
    keep = border & (w > 0)
    return (area * w)[keep]


@pytest.mark.parametrize("sl", [(slice(2, 4), slice(1, 3)), (slice(0, 5), slice(0, 2)),
                                (slice(1, 6), slice(2, 5))])
@pytest.mark.parametrize("on_idx", [[2], [0], [5], [1, 2], [3, 4, 5]])
def test_on_weights_match_brute_force(sl, on_idx):
    a = np.zeros((6, 5), bool)
    a[sl] = True
    on = np.zeros(6, bool)
    on[on_idx] = True
    sd = surfel_distances(a, a, (2.0, 1.0), on=on)
    ref = _on_reference(a, on.astype(float), (2.0, 1.0))
    np.testing.assert_allclose(sd.area_a, ref)
    np.testing.assert_allclose(sd.area_b, ref)
    assert sd.d_ab.shape == ref.shape and sd.d_ba.shape == ref.shape
    assert (sd.area_a > 0).all() and (sd.area_b > 0).all()


def test_on_given_as_uint8_0_255_weights_like_bool():
    a = np.zeros((6, 5), bool)
    a[1:5, 1:4] = True
    on = np.array([0, 255, 255, 0, 0, 0], np.uint8)
    sd = surfel_distances(a, a, (2.0, 1.0), on=on)
    ref = surfel_distances(a, a, (2.0, 1.0), on=on.astype(bool))
    np.testing.assert_allclose(sd.area_a, ref.area_a)
    np.testing.assert_allclose(sd.area_b, ref.area_b)
    # hand count, spacing (2, 1): corner plane 1 (weight 1/2) has two cut corners (half the
    # diagonal each) and two row halves (1 mm); planes 2 (weight 1) and 3 (weight 1/2) have
    # two column halves (2 mm) each.
    assert float(sd.area_a.sum()) == pytest.approx(
        0.5 * (2 * np.hypot(2, 1) / 2 + 2 * 1.0) + 1.0 * (2 * 2.0) + 0.5 * (2 * 2.0))


def test_on_drops_zero_weight_surfels_on_both_sides():
    a = np.zeros((6, 5), bool)
    a[1:5, 1:4] = True
    b = np.zeros((6, 5), bool)
    b[0:3, 0:2] = True
    on = np.array([0, 0, 1, 0, 0, 0], bool)
    sd = surfel_distances(a, b, (1.0, 1.0), on=on)
    assert (sd.area_a > 0).all() and (sd.area_b > 0).all()
    assert sd.d_ab.shape == sd.area_a.shape and sd.d_ba.shape == sd.area_b.shape
    np.testing.assert_allclose(sd.area_a, _on_reference(a, on.astype(float), (1.0, 1.0)))
    np.testing.assert_allclose(sd.area_b, _on_reference(b, on.astype(float), (1.0, 1.0)))


@pytest.mark.parametrize("d", [0.0, 2.5, 7.0])
@pytest.mark.parametrize("q", [0, 50, 95, 100])
def test_weighted_percentile_of_one_element_is_that_element(d, q):
    assert weighted_percentile(np.array([d]), np.array([0.3]), q) == d


def test_weighted_percentile_of_nothing_is_inf():
    assert weighted_percentile(np.zeros(0), np.zeros(0), 95) == float("inf")


def test_weighted_percentile_100_when_rounding_leaves_shares_below_one():
    w = np.full(10, 0.1)
    assert (np.cumsum(w) / np.sum(w))[-1] < 1.0  # the rounding case of the docstring
    d = np.arange(10, dtype=float)[::-1]
    assert weighted_percentile(d, w, 100) == 9.0


def test_element_table_2d_hand_values_anisotropic():
    t = element_table((3.0, 4.0))
    assert t[0] == 0 and t[15] == 0
    for code in (1, 2, 4, 8, 14, 13, 11, 7):
        assert t[code] == pytest.approx(2.5)
    assert t[3] == 4.0 and t[12] == 4.0  # a row pair: along axis 1
    assert t[5] == 3.0 and t[10] == 3.0  # a column pair: along axis 0
    assert t[6] == pytest.approx(5.0) and t[9] == pytest.approx(5.0)


@pytest.mark.parametrize("ndim", [2, 3])
def test_surfels_border_matches_brute_force(ndim):
    rng = np.random.default_rng(ndim)
    for _ in range(3):
        m = rng.random((4,) * ndim) < 0.4
        border, area = surfels(m, (1.0, 2.0, 0.5)[:ndim])
        np.testing.assert_array_equal(border, _brute_border(m))
        assert (area[border] > 0).all() and (area[~border] == 0).all()


@pytest.mark.parametrize("ndim", [2, 3])
def test_corner_codes_of_float_and_label_masks_equal_bool(ndim):
    rng = np.random.default_rng(10 + ndim)
    m = rng.random((3, 4, 5)[:ndim]) < 0.5
    ref = corner_codes(m)
    assert ref.shape == tuple(n + 1 for n in m.shape) and ref.dtype == np.uint8
    for mm in (m.astype(float), m.astype(np.int64) * 3, m.astype(np.uint8) * 255):
        np.testing.assert_array_equal(corner_codes(mm), ref)
