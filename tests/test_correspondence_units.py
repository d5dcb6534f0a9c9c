"""geometry/correspondence.py function by function: perimeter, equal-arc-length resampling,
smoothed tangents, the point count, the best cyclic shift and its similarity, and what
``correspond`` returns for each method, against values computed here by other means
(by hand, the circular Gaussian written out, least squares, the textbook least-cost recurrence).

Written for the mutants of these functions that survived the slice-level tests (mutmut,
scripts/mutation.py); the contours are real ones, a slice of a real structure from tests/data.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import SimpleITK as sitk

from rotflow_cli import tolerances as tol
from rotflow_cli.geometry.contours import extract_contours, signed_area
from rotflow_cli.geometry.correspondence import (
    Correspondence,
    best_shift,
    correspond,
    perimeter,
    point_count,
    resample_closed,
    tangents,
)


@pytest.fixture(scope="module")
def real_contours(data_dir):
    """The outer contours of two slices of a real structure, (x, y) in mm, counter-clockwise:
    marching-squares outlines of a pixel mask, so their raw tangents are noisy."""
    img = sitk.ReadImage(str(data_dir / "volumes" / "openkbp__pt_21__PTV70.nii.gz"))
    arr = sitk.GetArrayFromImage(img) > 0
    zs = np.flatnonzero(arr.any(axis=(1, 2)))
    sx, sy = img.GetSpacing()[:2]
    out = []
    for z in (zs[len(zs) // 3], zs[len(zs) // 3 + 2]):
        c = max(extract_contours(arr[z]), key=len)
        xy = np.stack([c[:, 1] * sx, c[:, 0] * sy], axis=1)
        assert signed_area(xy) > 0
        out.append(xy)
    return out


def test_perimeter_by_hand():
    assert perimeter(np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]])) == pytest.approx(16.0)
    assert perimeter(np.array([[1.0, 1.0], [4.0, 1.0], [1.0, 5.0]])) == pytest.approx(12.0)  # 3-4-5
    # an irregular pentagon, each side by hand
    p = np.array([[0.0, 0.0], [5.0, 1.0], [6.0, 4.0], [2.0, 6.0], [-1.0, 3.0]])
    sides = [np.hypot(5, 1), np.hypot(1, 3), np.hypot(4, 2), np.hypot(3, 3), np.hypot(1, 3)]
    assert perimeter(p) == pytest.approx(sum(sides))


def test_resample_closed_degenerate_tiny_and_repeated_points():
    # all points one: n copies of it, as (n, 2)
    r = resample_closed(np.array([[3.0, 4.0]] * 3), 5)
    assert r.shape == (5, 2)
    np.testing.assert_array_equal(r, [[3.0, 4.0]] * 5)
    np.testing.assert_array_equal(resample_closed(np.array([[3.0, 4.0]]), 4), [[3.0, 4.0]] * 4)
    # a contour whose first point is listed twice is not degenerate
    sq = np.array([[0.0, 0.0], [0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]])
    r = resample_closed(sq, 16)
    np.testing.assert_allclose(np.hypot(*np.diff(np.vstack([r, r[:1]]), axis=0).T), 1.0)
    # a 0.2 mm square (perimeter 0.8 mm) is resampled, not collapsed to a point
    r = resample_closed(0.05 * sq, 16)
    np.testing.assert_allclose(np.hypot(*np.diff(np.vstack([r, r[:1]]), axis=0).T), 0.05)


def test_resample_closed_computes_in_double_precision(real_contours):
    p = real_contours[0]
    np.testing.assert_allclose(resample_closed(p.astype(np.float32), 200), resample_closed(p.astype(np.float32).astype(float), 200), rtol=0, atol=1e-12)


def _gauss_tangents(points, sigma):
    """Central difference of the coordinates smoothed by a circular Gaussian of ``sigma``
    samples, truncated at 4 sigma and normalised, written out term by term."""
    pts = np.asarray(points, float)
    if sigma > 0:
        rad = int(4 * sigma + 0.5)
        ks = np.arange(-rad, rad + 1)
        w = np.exp(-0.5 * (ks / sigma) ** 2)
        w /= w.sum()
        pts = sum(wk * np.roll(pts, -k, axis=0) for k, wk in zip(ks, w))
    d = np.roll(pts, -1, axis=0) - np.roll(pts, 1, axis=0)
    return d / np.hypot(d[:, 0], d[:, 1])[:, None]


@pytest.mark.parametrize("smooth", [0.0, 1.0, 2.5])
def test_tangents_are_the_smoothed_central_difference(real_contours, smooth):
    r = resample_closed(real_contours[0], 300)
    e = tangents(r, smooth=smooth)
    np.testing.assert_allclose(np.hypot(e[:, 0], e[:, 1]), 1.0)
    np.testing.assert_allclose(e, _gauss_tangents(r, smooth), atol=1e-9)


def test_tangents_of_integer_points_and_of_a_point():
    sq = np.array([[x, 0] for x in range(5)] + [[4, y] for y in range(1, 5)] + [[x, 4] for x in range(3, -1, -1)] + [[0, y] for y in range(3, 0, -1)])
    np.testing.assert_allclose(tangents(sq, smooth=1.3), tangents(sq.astype(float), smooth=1.3), atol=1e-12)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no direction at all: zero tangents, no division by zero
        np.testing.assert_array_equal(tangents(np.array([[2.0, 5.0]] * 6), smooth=1.0), np.zeros((6, 2)))


def test_point_count_by_hand():
    sq = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    assert point_count(sq, 0.5 * sq, 0.5) == 80  # 40 mm at 0.5 mm
    assert point_count(0.5 * sq, sq, 0.25) == 160
    assert point_count(0.01 * sq, 0.01 * sq, 0.5) == tol.RESAMPLE_MIN_POINTS
    assert point_count(100 * sq, sq, 0.5) == tol.RESAMPLE_MAX_POINTS


def _z(p):
    return p[:, 0] + 1j * p[:, 1]


@pytest.mark.parametrize("size", [1.0, 0.001])  # 0.001: sums of squares below 1 mm^2
@pytest.mark.parametrize("turn", [0.0, 0.3])
def test_best_shift_finds_the_roll_and_the_similarity(real_contours, size, turn):
    z0 = size * _z(resample_closed(real_contours[0], 240))
    a_true = 1.2 * np.exp(1j * turn)
    z1 = np.roll(a_true * z0 + (3 - 2j), -17)  # z1[i] = a z0[i + 17] + d: z0[i] pairs with z1[i - 17]
    s, a = best_shift(z0, z1)
    if turn == 0:
        assert s == 240 - 17
        assert a == pytest.approx(a_true, abs=1e-9)
    else:  # the rotation penalty moves the start a few samples back towards no turn
        assert 0 < 240 - 17 - s < 12
    # the similarity is least squares at that shift: z1[i + s] - m1 ~ a (z0[i] - m0)
    c0, c1 = z0 - z0.mean(), np.roll(z1, -s) - z1.mean()
    ls = np.linalg.lstsq(c0[:, None], c1, rcond=None)[0][0]
    assert a == pytest.approx(ls, abs=1e-9)


def test_best_shift_of_a_point_is_no_shift_and_no_similarity(real_contours):
    z = _z(resample_closed(real_contours[0], 100))
    point = np.full(100, 2.0 + 1.0j)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no 0/0 in the residual
        for z0, z1 in [(point, z), (z, point), (point, point)]:
            s, a = best_shift(z0, z1)
            assert s == 0 and a == 1.0 and isinstance(a, complex)


def test_correspond_shift_returns_the_resampled_contours_and_their_tangents(real_contours):
    p0, p1 = real_contours
    p1 = np.roll(p1, 11, axis=0)
    for step in (None, 1.0):
        m = correspond(p0, p1, method="shift") if step is None else correspond(p0, p1, method="shift", step=step)
        n = int(np.ceil(max(perimeter(p0), perimeter(p1)) / (step or 0.5)))  # the default step is 0.5 mm
        assert len(m.x0) == n
        np.testing.assert_array_equal(m.x0, resample_closed(p0, n))
        s, _ = best_shift(_z(m.x0), _z(resample_closed(p1, n)))
        np.testing.assert_array_equal(m.x1, np.roll(resample_closed(p1, n), -s, axis=0))
        # tangents smoothed over TANGENT_SMOOTH_MM of contour, at least one sample
        sigma = max(tol.TANGENT_SMOOTH_MM / (max(perimeter(p0), perimeter(p1)) / n), 1.0)
        np.testing.assert_allclose(m.e0, _gauss_tangents(m.x0, sigma), atol=1e-9)
        np.testing.assert_allclose(m.e1, _gauss_tangents(m.x1, sigma), atol=1e-9)


def _least_cost(cost):
    n, m = cost.shape
    acc = np.full((n, m), np.inf)
    for i in range(n):
        for j in range(m):
            prev = min(acc[i - 1, j] if i else np.inf, acc[i, j - 1] if j else np.inf, acc[i - 1, j - 1] if i and j else np.inf)
            acc[i, j] = cost[i, j] + (0.0 if i == j == 0 else prev)
    return acc[-1, -1]


@pytest.mark.parametrize("scale, turn, size", [(0.8, 1.0, 1.0), (1.3, -0.4, 1.0), (1.1, 0.2, 0.02)])
def test_correspond_dp_is_a_least_cost_path_on_its_documented_cost(real_contours, scale, turn, size):
    # DP: the shift method's resampled, rolled contours, paired along a monotone path of
    # least total cost, where a pair costs its squared distance after the least-squares
    # similarity (over the second contour's mean radius squared) plus DP_TANGENT_WEIGHT
    # times (1 - cos) of the angle between the turned first tangent and the second.
    p0 = size * real_contours[0]
    p1 = scale * (size * real_contours[1]) @ np.array([[np.cos(turn), -np.sin(turn)], [np.sin(turn), np.cos(turn)]]).T + size * np.array([2.0, -1.0])
    step = 0.5 * size
    sm = correspond(p0, p1, method=Correspondence.SHIFT, step=step)
    dp = correspond(p0, p1, method=Correspondence.DP, step=step)
    n = len(sm.x0)
    # which resampled point each DP pair is
    i = np.array([np.flatnonzero((sm.x0 == x).all(axis=1))[0] for x in dp.x0])
    j = np.array([np.flatnonzero((sm.x1 == x).all(axis=1))[0] for x in dp.x1])
    np.testing.assert_array_equal(dp.e0, sm.e0[i])
    np.testing.assert_array_equal(dp.e1, sm.e1[j])
    assert (i[0], j[0]) == (0, 0) and (i[-1], j[-1]) == (n - 1, n - 1)
    assert {tuple(d) for d in np.diff(np.stack([i, j], 1), axis=0)} <= {(1, 0), (0, 1), (1, 1)}
    assert len(i) > n  # not the shift's own pairing
    z0, z1 = _z(sm.x0), _z(sm.x1)
    c0, c1 = z0 - z0.mean(), z1 - z1.mean()
    a = np.linalg.lstsq(c0[:, None], c1, rcond=None)[0][0]
    radius = np.mean(np.abs(c1))
    cost = np.empty((n, n))
    for u in range(n):
        for v in range(n):
            d = abs(a * c0[u] + z1.mean() - z1[v]) / radius
            t0 = (a / abs(a)) * (sm.e0[u, 0] + 1j * sm.e0[u, 1])
            t1 = sm.e1[v, 0] + 1j * sm.e1[v, 1]
            cos = (t0.real * t1.real + t0.imag * t1.imag) / (abs(t0) * abs(t1))
            cost[u, v] = d**2 + tol.DP_TANGENT_WEIGHT * (1 - cos)
    assert cost[i, j].sum() == pytest.approx(_least_cost(cost), rel=1e-9)
    assert cost[i, j].sum() < cost[np.arange(n), np.arange(n)].sum()  # better than the shift's
