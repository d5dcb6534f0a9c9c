"""Unit tests of geometry/interpolate.py against independent references (issue 15).

Brute-force signed distances and erosion orders, the circular Gaussian written out with
wrap-around, the chapter's similarity property of the flows (METHOD.md, Theorems 1 and 3),
shapely distances for "the points lie on that contour", and the fill pipeline for
``interpolate_pair`` (the QA check predicts a drawn slice with it: it must be what
``rotflow fill`` would have drawn).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import shapely
from skimage import measure

from rotflow_cli import tolerances as tol
from rotflow_cli.geometry.contours import Region, extract_regions, signed_area
from rotflow_cli.geometry.correspondence import Correspondence, correspond
from rotflow_cli.geometry.flows import as_complex, rotation_angle
from rotflow_cli.geometry.interpolate import (
    Method,
    contour_arc,
    flow_contour,
    flow_region,
    region_arcs,
    regions_mm,
    regularise_angles,
    sdf_interpolate,
    signed_distance,
    vanish,
)
from rotflow_cli.geometry.stack import interpolate_pair
from rotflow_cli.pipeline.fill import fill_volume

# Spacings exactly representable in binary: brute-force distances then equal scipy's bit for bit
# where the sums of squares are equal, so ties order the same way.
ANISO = [(0.5, 1.25), (2.0, 1.0), (1.0, 2.5)]


# ----------------------------------------------------------------- references
def _bf_nearest(mask: np.ndarray, target: np.ndarray, spacing) -> np.ndarray:
    """Per pixel, the distance (mm) from its centre to the nearest pixel centre of ``target``
    (inf when ``target`` is empty); integer offsets times the spacing, as a ruler would."""
    rr, cc = np.indices(mask.shape)
    tr, tc = rr[target], cc[target]
    if tr.size == 0:
        return np.full(mask.shape, np.inf)
    dr = (rr.ravel()[:, None] - tr[None, :]) * spacing[0]
    dc = (cc.ravel()[:, None] - tc[None, :]) * spacing[1]
    return np.sqrt(dr**2 + dc**2).min(axis=1).reshape(mask.shape)


def _bf_signed_distance(mask: np.ndarray, spacing) -> np.ndarray:
    """Inside: minus the distance to the nearest outside pixel; outside: plus the distance
    to the nearest inside pixel."""
    mask = mask.astype(bool)
    return np.where(mask, -_bf_nearest(mask, ~mask, spacing), _bf_nearest(mask, mask, spacing))


def _bf_vanish(mask: np.ndarray, t: float, spacing) -> np.ndarray:
    """vanish() written out: each 4-connected region (skimage's labelling) keeps the
    round((1 - t) n) of its n pixels deepest inside it (brute-force distance to the nearest
    background pixel), ties by position."""
    lab = measure.label(mask, connectivity=1)
    depth = _bf_nearest(mask, ~mask, spacing).ravel()
    out = np.zeros(mask.size, bool)
    for k in range(1, lab.max() + 1):
        idx = np.flatnonzero(lab.ravel() == k)
        order = sorted(idx, key=lambda i: (-depth[i], i))
        out[order[: int(round(max(0.0, 1.0 - t) * len(idx)))]] = True
    return out.reshape(mask.shape)


def _bf_regularise(theta: np.ndarray, step: float) -> np.ndarray:
    """The circular Gaussian of ``exp(i theta)`` along a closed contour, written out: sigma =
    THETA_SMOOTH_MM / step points, kernel truncated at 4 sigma (scipy's), indices wrapped
    round the contour; the mean direction's angle, or theta where the mean is ~0."""
    sigma = tol.THETA_SMOOTH_MM / step
    radius = int(4.0 * sigma + 0.5)
    k = np.arange(-radius, radius + 1)
    g = np.exp(-0.5 * (k / sigma) ** 2)
    g /= g.sum()
    n = len(theta)
    w = np.exp(1j * np.asarray(theta))
    m = np.array([np.sum(g * w[(i + k) % n]) for i in range(n)])
    return np.where(np.abs(m) > 1e-12, np.angle(m), theta)


def _ellipse_pts(n=160, a=9.0, b=4.0, cx=20.0, cy=15.0, bump=0.0):
    """A counter-clockwise ellipse (optionally with a three-lobed bump), ``(x, y)`` mm."""
    s = np.linspace(0, 2 * np.pi, n, endpoint=False)
    r = 1.0 + bump * np.cos(3 * s)
    return np.c_[cx + a * r * np.cos(s), cy + b * r * np.sin(s)]


def _square(x0, y0, side, cw=False):
    sq = np.array([[x0, y0], [x0 + side, y0], [x0 + side, y0 + side], [x0, y0 + side]], float)
    return sq[::-1] if cw else sq


def _similar(points: np.ndarray, a: complex, b: complex) -> np.ndarray:
    z = a * as_complex(points) + b
    return np.c_[z.real, z.imag]


def _fit_similarity(src: np.ndarray, dst: np.ndarray):
    """Least-squares complex similarity dst ~ A src + B; returns A, B and the worst residual."""
    z0, z1 = as_complex(src), as_complex(dst)
    M = np.c_[z0, np.ones_like(z0)]
    (A, B), *_ = np.linalg.lstsq(M, z1, rcond=None)
    return A, B, float(np.abs(M @ np.array([A, B]) - z1).max())


def _dist_to_ring(points: np.ndarray, ring: np.ndarray) -> float:
    """Largest distance (mm) from ``points`` to the closed polygon ``ring`` (shapely)."""
    line = shapely.LinearRing(ring)
    return max(line.distance(shapely.Point(p)) for p in points)


def _disc(shape, cy, cx, r):
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    return (yy - cy) ** 2 + (xx - cx) ** 2 <= r * r


# ------------------------------------------------------------ signed_distance
@pytest.mark.parametrize("spacing", ANISO)
def test_signed_distance_matches_brute_force(spacing):
    m = _disc((13, 17), 6, 7, 4.2)
    m[2:5, 12:16] = True  # a second piece
    m[6, 7] = False  # a one-pixel hole
    got = signed_distance(m, spacing)
    want = _bf_signed_distance(m, spacing)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert (got[m] < 0).all() and (got[~m] > 0).all()  # inside negative, outside positive


def test_signed_distance_takes_any_binary_dtype():
    """0/1 integers and a label's non-zero voxels are the same mask as booleans (``~`` of
    an integer array is no complement: the mask must be made boolean first)."""
    m = _disc((9, 11), 4, 5, 3)
    want = signed_distance(m, (1.0, 2.5))
    np.testing.assert_array_equal(signed_distance(m.astype(np.uint8), (1.0, 2.5)), want)
    np.testing.assert_array_equal(signed_distance(np.where(m, 7, 0), (1.0, 2.5)), want)
    np.testing.assert_array_equal(signed_distance(m.astype(float), (1.0, 2.5)), want)


def test_signed_distance_of_empty_and_full_slices():
    empty = np.zeros((4, 6), bool)
    d = signed_distance(empty, (1.0, 2.0))
    assert d.shape == (4, 6) and d.dtype == float and np.all(d == np.inf)
    d = signed_distance(~empty, (1.0, 2.0))
    assert d.shape == (4, 6) and d.dtype == float and np.all(d == -np.inf)


# ----------------------------------------------------------------------- vanish
@pytest.mark.parametrize("spacing", ANISO + [(1.0, 1.0)])
def test_vanish_matches_brute_force_region_by_region(spacing):
    """Two regions of different sizes and shapes: each keeps its own (1 - t) share, the
    deepest pixels in mm first."""
    m = _disc((24, 30), 8, 8, 5.5)
    m[14:18, 12:27] = True  # a bar, 4 x 15, apart from the disc
    assert measure.label(m, connectivity=1).max() == 2
    ts = [0.0, 0.2, 1 / 3, 0.5, 0.9, 1.0]
    got = vanish(m, ts, spacing=spacing)
    assert len(got) == len(ts)
    for t, g in zip(ts, got):
        assert g.dtype == bool and g.shape == m.shape
        np.testing.assert_array_equal(g, _bf_vanish(m, t, spacing), err_msg=f"t={t} spacing={spacing}")


def test_vanish_keeps_each_regions_share_and_its_middle():
    """Counts per region are round((1 - t) n_region), whatever the other regions hold; what is
    kept lies inside what is kept earlier (the shape erodes) and holds the middle."""
    m = np.zeros((20, 40), bool)
    m[3:8, 3:8] = True  # 25 pixels
    m[10:17, 12:38] = True  # 182 pixels
    lab = measure.label(m, connectivity=1)
    ts = [0.1, 0.4, 0.75]
    out = vanish(m, ts, spacing=(1.0, 1.0))
    for t, g in zip(ts, out):
        for k in (1, 2):
            n = int((lab == k).sum())
            assert int((g & (lab == k)).sum()) == int(round((1 - t) * n)), (t, k)
        assert not (g & ~m).any()
    assert (out[2] <= out[1]).all() and (out[1] <= out[0]).all()
    assert out[2][5, 5] and out[2][13, 25]  # the centres of the square and of the bar
    assert not out[2][3, 3] and not out[2][10, 12]  # the rims go first


def test_vanish_of_an_empty_slice():
    got = vanish(np.zeros((3, 5), bool), [0.25, 0.5], spacing=(1.0, 2.0))
    assert len(got) == 2
    for g in got:
        assert g.dtype == bool and g.shape == (3, 5) and not g.any()


# --------------------------------------------------------------- sdf_interpolate
def test_sdf_interpolate_gives_the_drawn_slices_back_at_the_ends():
    a = _disc((20, 24), 9, 8, 5)
    b = _disc((20, 24), 11, 14, 6.5)
    for spacing in [(0.5, 1.25), (2.0, 1.0)]:
        m0, m1 = sdf_interpolate(a, b, [0.0, 1.0], spacing=spacing)
        np.testing.assert_array_equal(m0, a)
        np.testing.assert_array_equal(m1, b)


@pytest.mark.parametrize("spacing", ANISO)
def test_sdf_interpolate_is_the_zero_level_of_the_brute_force_blend(spacing):
    a = _disc((22, 26), 9, 8, 5.5)
    b = np.zeros_like(a)
    b[8:18, 12:22] = True
    b[12:14, 15:19] = False  # a hole
    d0, d1 = _bf_signed_distance(a, spacing), _bf_signed_distance(b, spacing)
    ts = [0.2, 0.5, 0.7]
    got = sdf_interpolate(a, b, ts, spacing=spacing)
    assert len(got) == 3
    for t, g in zip(ts, got):
        blend = (1 - t) * d0 + t * d1
        sure = np.abs(blend) > 1e-9  # off the zero level itself
        assert g.dtype == bool and g.shape == a.shape
        np.testing.assert_array_equal(g[sure], (blend < 0)[sure], err_msg=f"t={t}")
        assert 0 < g.sum() < a.size


def test_sdf_interpolate_zero_level_is_outside():
    """Half-way between a bar and the bar moved by one pixel, the pixels at -1 mm on one side
    and +1 mm on the other are the zero level: outside, as in the engine's shape-based blend
    (the overlap of the two, not their union)."""
    a = np.zeros((5, 12), bool)
    a[1:4, 2:7] = True
    b = np.roll(a, 1, axis=1)
    (half,) = sdf_interpolate(a, b, [0.5], spacing=(1.0, 1.0))
    np.testing.assert_array_equal(half, a & b)


def test_sdf_interpolate_one_sided_and_full_slices_quietly_empty():
    """A shape drawn on one slice only never appears in between (the docstring); a full slice
    against an empty one (-inf + inf) gives nothing either, without a floating-point warning."""
    a = _disc((10, 10), 5, 5, 3)
    empty, full = np.zeros_like(a), np.ones_like(a)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for g in sdf_interpolate(a, empty, [0.25, 0.5, 0.75], spacing=(1.0, 1.0)):
            assert not g.any()
        for g in sdf_interpolate(full, empty, [0.5], spacing=(1.0, 1.0)):
            assert not g.any()


def test_sdf_interpolate_is_the_engines_shape_based_fill():
    """``interpolate_pair(..., method=SDF)`` (the stack engine, two planes) is this blend."""
    a = _disc((30, 34), 12, 11, 7)
    b = _disc((30, 34), 16, 20, 8)
    b[14:18, 18:22] = False
    for spacing in [(1.0, 1.0), (0.5, 1.25)]:
        ts = [0.25, 0.5, 0.8]
        want = sdf_interpolate(a, b, ts, spacing=spacing)
        got = interpolate_pair(a, b, ts, spacing=spacing, method=Method.SDF)
        for g, w in zip(got, want):
            np.testing.assert_array_equal(g, w)


# ------------------------------------------------------------- regularise_angles
@pytest.mark.parametrize("step", [0.25, 0.5, 2.0, 4.0])
def test_regularise_angles_is_the_wrapped_circular_gaussian(step):
    """sigma = THETA_SMOOTH_MM / step points (0.75 at step 4: still smoothed), wrapped round
    the closed contour (the first and last points are neighbours)."""
    rng = np.random.default_rng(3)
    theta = np.clip(0.3 + 0.8 * rng.standard_normal(50), -np.pi + 1e-6, np.pi)
    got = regularise_angles(theta, step=step)
    np.testing.assert_allclose(got, _bf_regularise(theta, step), rtol=0, atol=1e-12)
    assert np.abs(got - theta).max() > 0.05  # it did smooth


def test_regularise_angles_wraps_round_the_contour():
    """A ramp is not periodic: the wrapped filter pulls its two ends towards each other."""
    theta = np.linspace(-1.0, 1.0, 40)
    got = regularise_angles(theta, step=0.5)
    np.testing.assert_allclose(got, _bf_regularise(theta, 0.5), rtol=0, atol=1e-12)
    assert got[0] > theta[0] + 0.2 and got[-1] < theta[-1] - 0.2


def test_regularise_angles_near_pi_averages_on_the_circle():
    """Angles just either side of +-pi are one direction: their mean is +-pi, not the 0 of a
    naive average of the numbers."""
    theta = np.where(np.arange(32) % 2 == 0, np.pi - 0.05, -np.pi + 0.05)
    got = regularise_angles(theta, step=0.5)
    assert (np.abs(got) > np.pi - 0.051).all()
    np.testing.assert_allclose(np.exp(1j * got), np.exp(1j * _bf_regularise(theta, 0.5)), atol=1e-12)


def test_regularise_angles_keeps_constant_angles():
    """Between similar curves every angle is the rotation: nothing changes."""
    theta = np.full(30, 2.5)
    np.testing.assert_allclose(regularise_angles(theta, step=0.5), theta, rtol=0, atol=1e-12)


def test_regularise_angles_short_contours():
    """Fewer than 4 points are left as they are; from 4 on they are smoothed."""
    for n in (1, 2, 3):
        theta = np.array([0.1, 1.5, -2.0][:n])
        np.testing.assert_array_equal(regularise_angles(theta, step=0.5), theta)
    theta = np.array([0.1, 1.5, -2.0, 0.7])
    got = regularise_angles(theta, step=0.5)
    np.testing.assert_allclose(got, _bf_regularise(theta, 0.5), rtol=0, atol=1e-12)
    assert np.abs(got - theta).max() > 0.1


def test_regularise_angles_off_when_the_smoothing_length_is_zero(monkeypatch):
    monkeypatch.setattr(tol, "THETA_SMOOTH_MM", 0.0)
    theta = np.linspace(-1.0, 1.0, 12)
    np.testing.assert_array_equal(regularise_angles(theta, step=0.5), theta)


# ------------------------------------------------------- contour_arc, flow_contour
def _two_contours():
    p0 = _ellipse_pts(120, 9.0, 4.0, 20.0, 15.0)
    p1 = _ellipse_pts(90, 7.0, 6.0, 23.0, 17.0, bump=0.25)
    return p0, p1


def test_contour_arc_uses_the_given_correspondence_and_step():
    p0, p1 = _two_contours()
    for method in Correspondence:
        for step in (0.5, 1.0):
            arc = contour_arc(p0, p1, correspondence=method, step=step)
            m = correspond(p0, p1, method=method, step=step)
            assert arc.key == ("outer",)
            np.testing.assert_array_equal(arc.x0, m.x0)
            np.testing.assert_array_equal(arc.x1, m.x1)
            np.testing.assert_allclose(arc.theta, regularise_angles(rotation_angle(m.e0, m.e1), step=step))
    # the choices matter here: DP pairs differently, a longer step gives fewer points
    shift = contour_arc(p0, p1, correspondence=Correspondence.SHIFT, step=0.5)
    dp = contour_arc(p0, p1, correspondence=Correspondence.DP, step=0.5)
    coarse = contour_arc(p0, p1, correspondence=Correspondence.SHIFT, step=1.0)
    assert shift.x1.shape != dp.x1.shape or not np.allclose(shift.x1, dp.x1)
    assert len(coarse.x0) < len(shift.x0)


@pytest.mark.parametrize("method", list(Correspondence))
def test_flow_contour_starts_and_ends_on_the_drawn_contours(method):
    p0, p1 = _two_contours()
    f0, fh, f1 = flow_contour(p0, p1, [0.0, 0.5, 1.0], correspondence=method, step=0.5)
    arc = contour_arc(p0, p1, correspondence=method, step=0.5)
    np.testing.assert_allclose(f0, arc.x0, atol=1e-9)
    np.testing.assert_allclose(f1, arc.x1, atol=1e-9)
    assert _dist_to_ring(f0, p0) < 1e-9 and _dist_to_ring(f1, p1) < 1e-9
    assert fh.shape == f0.shape and np.isfinite(fh).all()
    assert _dist_to_ring(fh, p0) > 0.5 and _dist_to_ring(fh, p1) > 0.5  # in between


@pytest.mark.parametrize("deg, sigma", [(10.0, 1.0), (-20.0, 1.0), (20.0, 1.2), (-10.0, 0.8), (0.0, 1.3)])
def test_flow_contour_of_similar_contours_is_a_similarity(deg, sigma):
    """Theorems 1 and 3: p1 = a p0 + b, and the contours are paired point to point by that
    similarity (a long ellipse and turns up to 20 degrees, where the correspondence's
    rotation penalty does not move the pairing). Every point turns by the same angle, so
    the contour at t is A(t) x0 + B(t) with A(t) = 1 + k(t) (a - 1),
    k(t) = sin(t phi/2)/sin(phi/2) e^{i(t-1)phi/2}: the shape is kept, and for sigma = 1 it
    is a rotation (|A| = 1)."""
    phi = np.deg2rad(deg)
    a, b = sigma * np.exp(1j * phi), complex(6.0, -4.0)
    p0 = _ellipse_pts(240, 14.0, 2.0, 0.0, 0.0)
    p1 = _similar(p0, a, b)
    ts = [0.25, 0.5, 0.8]
    arc = contour_arc(p0, p1, correspondence=Correspondence.SHIFT, step=0.5)
    assert np.abs(as_complex(arc.x1) - (a * as_complex(arc.x0) + b)).max() < 1e-9  # paired by the similarity
    for t, ft in zip(ts, flow_contour(p0, p1, ts, correspondence=Correspondence.SHIFT, step=0.5)):
        A, _, resid = _fit_similarity(arc.x0, ft)
        assert resid < 1e-9
        k = t if deg == 0 else np.sin(t * phi / 2) / np.sin(phi / 2) * np.exp(0.5j * (t - 1) * phi)
        assert abs(A - (1 + k * (a - 1))) < 1e-9
        if sigma == 1.0:
            assert abs(abs(A) - 1.0) < 1e-9


# ----------------------------------------------------------------- region_arcs
def _ring_region(cx, cy, holes):
    """A 40 mm square (counter-clockwise) with the given 4-vertex square holes (clockwise)."""
    return Region(_square(cx - 20, cy - 20, 40.0), [_square(x, y, s, cw=True) for x, y, s in holes])


def test_region_arcs_pairs_holes_one_to_one_with_their_indices():
    """Holes listed in another order on the second slice are paired by overlap: the keys
    say which hole of each region ("hole", i, j), and each arc runs from that hole to that
    hole, clockwise as the holes are."""
    r0 = _ring_region(0, 0, [(-12, -12, 6), (5, 4, 7)])
    r1 = _ring_region(1, 1, [(6, 5, 7), (-11, -11, 6)])  # the same holes moved by 1 mm, swapped
    arcs = region_arcs(r0, r1)
    assert [a.key for a in arcs] == [("outer",), ("hole", 0, 1), ("hole", 1, 0)]
    assert _dist_to_ring(arcs[0].x0, r0.outer) < 1e-9 and _dist_to_ring(arcs[0].x1, r1.outer) < 1e-9
    for arc in arcs[1:]:
        _, i, j = arc.key
        assert _dist_to_ring(arc.x0, r0.holes[i]) < 1e-9
        assert _dist_to_ring(arc.x1, r1.holes[j]) < 1e-9
        assert signed_area(arc.x0) < 0 and signed_area(arc.x1) < 0


def test_region_arcs_single_holes_and_default_step():
    r0 = _ring_region(0, 0, [(-4, -4, 8)])
    r1 = _ring_region(2, 0, [(-1, -3, 7)])
    arcs = region_arcs(r0, r1)
    assert [a.key for a in arcs] == [("outer",), ("hole", 0, 0)]
    half = region_arcs(r0, r1, step=0.5)
    for a, h in zip(arcs, half):
        np.testing.assert_array_equal(a.x0, h.x0)
        np.testing.assert_array_equal(a.theta, h.theta)
    assert len(region_arcs(r0, r1, step=1.5)[0].x0) < len(arcs[0].x0)


def test_region_arcs_hole_on_one_side_only_is_dropped():
    r0 = _ring_region(0, 0, [(-4, -4, 8)])
    r1 = _ring_region(1, 0, [])
    for a, b in ((r0, r1), (r1, r0)):
        arcs = region_arcs(a, b)
        assert arcs is not None and [x.key for x in arcs] == [("outer",)]


def test_region_arcs_branching_holes_are_not_flowed():
    r0 = _ring_region(0, 0, [(-10, -5, 6), (4, -5, 6)])
    r1 = _ring_region(0, 0, [(-12, -7, 24)])  # one hole over both
    assert region_arcs(r0, r1) is None
    assert region_arcs(r1, r0) is None
    assert flow_region(r0, r1, [0.5]) is None


# ------------------------------------------------------------------ flow_region
def test_flow_region_ends_on_the_drawn_boundaries():
    r0 = _ring_region(0, 0, [(-12, -12, 6), (5, 4, 7)])
    r1 = _ring_region(1, 1, [(6, 5, 7), (-11, -11, 6)])
    out = flow_region(r0, r1, [0.0, 0.5, 1.0])
    assert len(out) == 3 and all(len(b) == 3 for b in out)
    (o0, h00, h01), mid, (o1, h10, h11) = out
    assert _dist_to_ring(o0, r0.outer) < 1e-9 and _dist_to_ring(o1, r1.outer) < 1e-9
    assert _dist_to_ring(h00, r0.holes[0]) < 1e-9 and _dist_to_ring(h10, r1.holes[1]) < 1e-9
    assert _dist_to_ring(h01, r0.holes[1]) < 1e-9 and _dist_to_ring(h11, r1.holes[0]) < 1e-9
    assert all(np.isfinite(b).all() for b in mid)


@pytest.mark.parametrize("deg, sigma", [(0.0, 1.2), (10.0, 1.0), (-10.0, 1.0), (-5.0, 1.1), (8.0, 0.9)])
def test_flow_region_of_similar_regions_moves_holes_with_the_outline(deg, sigma):
    """Theorem 3 for a region with a hole: the similarity fitted on the outer boundary at t
    carries the hole too (one motion for the whole region)."""
    phi = np.deg2rad(deg)
    a, b = sigma * np.exp(1j * phi), complex(3.0, 2.0)
    outer = _ellipse_pts(240, 14.0, 4.0, 0.0, 0.0)
    hole = _ellipse_pts(120, 6.0, 1.0, 1.0, 0.5)[::-1]  # clockwise
    r0 = Region(outer, [hole])
    r1 = Region(_similar(outer, a, b), [_similar(hole, a, b)])
    arcs = region_arcs(r0, r1)
    assert [x.key for x in arcs] == [("outer",), ("hole", 0, 0)]
    for arc in arcs:  # each boundary paired with its image by the similarity
        assert np.abs(as_complex(arc.x1) - (a * as_complex(arc.x0) + b)).max() < 1e-9
    for t, (o, h) in zip([0.3, 0.6], flow_region(r0, r1, [0.3, 0.6])):
        A, B, resid = _fit_similarity(arcs[0].x0, o)
        assert resid < 1e-9
        k = t if deg == 0 else np.sin(t * phi / 2) / np.sin(phi / 2) * np.exp(0.5j * (t - 1) * phi)
        assert abs(A - (1 + k * (a - 1))) < 1e-9
        np.testing.assert_allclose(as_complex(h), A * as_complex(arcs[1].x0) + B, rtol=0, atol=1e-9)


def test_flow_region_passes_its_correspondence_and_step_on():
    r0 = Region(_ellipse_pts(120, 9.0, 4.0, 20.0, 15.0))
    r1 = Region(_ellipse_pts(90, 7.0, 6.0, 23.0, 17.0, bump=0.25))
    ts = [0.3, 0.7]
    for kw in ({}, {"step": 0.5}, {"step": 1.0}, {"correspondence": Correspondence.DP},
               {"correspondence": Correspondence.DP, "step": 1.0}):
        want = [[arc.at(t) for arc in region_arcs(r0, r1, **kw)] for t in ts]
        got = flow_region(r0, r1, ts, **kw)
        for g, w in zip(got, want):
            np.testing.assert_array_equal(g[0], w[0])
    default = flow_region(r0, r1, ts)
    assert len(flow_region(r0, r1, ts, step=1.5)[0][0]) < len(default[0][0])
    dp = flow_region(r0, r1, ts, correspondence=Correspondence.DP)
    assert dp[0][0].shape != default[0][0].shape or not np.allclose(dp[0][0], default[0][0])


# ------------------------------------------------------------------- regions_mm
@pytest.mark.parametrize("spacing", [(2.0, 0.5), (0.5, 2.0), (1.0, 1.0), (3, 1)])
def test_regions_mm_scales_x_by_columns_and_y_by_rows(spacing):
    row_mm, col_mm = spacing
    m = np.zeros((10, 14), bool)
    m[2:6, 3:11] = True  # 4 rows x 8 columns
    m[3, 5] = False  # a one-pixel hole
    (r,) = regions_mm(m, spacing)
    (px,) = extract_regions(m)
    np.testing.assert_allclose(r.outer, px.outer * [col_mm, row_mm])
    x, y = r.outer[:, 0], r.outer[:, 1]
    assert np.isclose(x.min(), 2.5 * col_mm) and np.isclose(x.max(), 10.5 * col_mm)
    assert np.isclose(y.min(), 1.5 * row_mm) and np.isclose(y.max(), 5.5 * row_mm)
    # marching squares cut the 4 corners (1/8 pixel each) and the hole is a 1/2-pixel diamond
    assert np.isclose(r.area, (32 - 0.5 - 0.5) * row_mm * col_mm)


# ------------------------------------------------------------- interpolate_pair
def _ell(shape, cy, cx, a, b, ang):
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    u = (xx - cx) * np.cos(ang) + (yy - cy) * np.sin(ang)
    v = -(xx - cx) * np.sin(ang) + (yy - cy) * np.cos(ang)
    return (u / a) ** 2 + (v / b) ** 2 <= 1


@pytest.mark.parametrize("spacing", [(0.8, 1.3), (2.0, 0.5), (1.0, 1.0)])
@pytest.mark.parametrize("method", list(Correspondence))
def test_interpolate_pair_is_what_the_fill_draws(spacing, method):
    """The QA check predicts a drawn slice with interpolate_pair: it must be the slice
    ``rotflow fill`` gives from the same two neighbours (same correspondence, same contour
    step of half the smaller pixel side)."""
    shape = (48, 40)
    m0 = _ell(shape, 20, 18, 12, 5, 0.2)
    m1 = _ell(shape, 26, 22, 10, 6, 1.0)
    vol = np.zeros((5, *shape), np.uint8)
    vol[0], vol[4] = m0, m1
    filled, _ = fill_volume(vol, (1.0, *spacing), axis=0, correspondence=method)
    got = interpolate_pair(m0, m1, [0.25, 0.5, 0.75], spacing=spacing, correspondence=method)
    for k, g in enumerate(got, start=1):
        assert g.dtype == bool and g.shape == shape
        np.testing.assert_array_equal(g, filled[k] == 1, err_msg=f"slice {k}")
