"""Unit tests of the geometry core on tiny hand-written arrays."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from rotflow_cli.geometry.contours import (
    extract_contours,
    extract_regions,
    keyhole,
    region_polygons,
    region_rings,
    signed_area,
)
from rotflow_cli.geometry.correspondence import Correspondence, correspond, resample_closed
from rotflow_cli.geometry.interpolate import Method, signed_distance
from rotflow_cli.geometry.raster import rasterize
from rotflow_cli.geometry.stack import interpolate_pair
from rotflow_cli.geometry.topology import match_regions
from rotflow_cli.pipeline.fill import fill_volume


def _disc(shape, cy, cx, r):
    yy, xx = np.mgrid[0 : shape[0], 0 : shape[1]]
    return (yy - cy) ** 2 + (xx - cx) ** 2 <= r * r


def _dice(a, b):
    return 2 * (a & b).sum() / max(a.sum() + b.sum(), 1)


def test_single_pixel_contour_and_back():
    m = np.zeros((3, 3), bool)
    m[1, 1] = True
    (c,) = extract_contours(m)
    assert len(c) == 4 and signed_area(c[:, ::-1]) == pytest.approx(0.5)
    assert (rasterize([c], m.shape) == m).all()


def test_hole_is_a_hole():
    m = np.zeros((7, 7), bool)
    m[1:6, 1:6] = True
    m[3, 3] = False
    (reg,) = extract_regions(m)
    assert len(reg.holes) == 1
    assert signed_area(reg.outer) > 0 > signed_area(reg.holes[0])
    for rule in ("evenodd", "positive"):
        back = rasterize([p[:, ::-1] for p in region_polygons([reg])], m.shape, rule=rule)
        assert (back == m).all()


def test_island_in_hole_and_border():
    m = np.zeros((9, 9), bool)
    m[:, :] = True  # touches every border
    m[2:7, 2:7] = False
    m[4, 4] = True
    regs = extract_regions(m)
    assert sorted(len(r.holes) for r in regs) == [0, 1]
    back = rasterize([p[:, ::-1] for p in region_polygons(regs)], m.shape, rule="positive")
    assert (back == m).all()


@settings(max_examples=60, deadline=None)
@given(arrays(bool, (12, 10)))
def test_extract_then_rasterize_round_trip(m):
    back = rasterize([p[:, ::-1] for p in region_polygons(extract_regions(m))], m.shape, rule="positive")
    # Marching squares resolves diagonal saddles as connected or not; apart from that
    # the pixel set comes back.
    assert _dice(back, m) >= 0.9 or m.sum() < 4


def test_rasterize_rejects_bad_rule():
    with pytest.raises(ValueError, match="rule"):
        rasterize([np.array([[0, 0], [0, 1.0], [1.0, 1.0]])], (2, 2), rule="nonzero")


def test_resample_closed_equal_steps():
    sq = np.array([[0, 0], [4, 0], [4, 4], [0, 4]], float)
    r = resample_closed(sq, 16)
    steps = np.hypot(*np.diff(np.vstack([r, r[:1]]), axis=0).T)
    assert np.allclose(steps, 1.0)


@pytest.mark.parametrize("method", list(Correspondence))
def test_correspondence_recovers_rotation(method):
    t = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    p0 = np.stack([20 * np.cos(t), 6 * np.sin(t)], axis=1)
    rot = np.deg2rad(40)
    R = np.array([[np.cos(rot), -np.sin(rot)], [np.sin(rot), np.cos(rot)]])
    p1 = p0 @ R.T + [3.0, 1.0]
    m = correspond(p0, p1, method=method, step=0.5)
    # each matched pair is (nearly) the same material point: x1 = R x0 + shift. The
    # rotation penalty of the shift search biases the start point by a few degrees
    # (about 1.5 mm on this 20 mm ellipse); a wrong match would be off by > 10 mm.
    err = np.abs(m.x0 @ R.T + [3.0, 1.0] - m.x1).max()
    assert err < 2.0
    c0 = m.x0 - m.x0.mean(axis=0)
    c1 = m.x1 - m.x1.mean(axis=0)
    ang = np.angle(np.vdot(c0[:, 0] + 1j * c0[:, 1], c1[:, 0] + 1j * c1[:, 1]))
    assert abs(np.degrees(ang) - 40) < 6


def _best_monotone_cost(cost):
    """Least total cost of a path (0, 0) -> (n-1, m-1) with steps (1, 0), (0, 1), (1, 1),
    by the textbook recurrence, one cell at a time."""
    n, m = cost.shape
    acc = np.full((n, m), np.inf)
    for i in range(n):
        for j in range(m):
            prev = [acc[i - 1, j] if i else np.inf, acc[i, j - 1] if j else np.inf, acc[i - 1, j - 1] if i and j else np.inf]
            acc[i, j] = cost[i, j] + (0.0 if i == j == 0 else min(prev))
    return acc[-1, -1]


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 7), st.integers(1, 7), st.integers(0, 2**32 - 1))
def test_dp_path_is_a_least_cost_monotone_path(n, m, seed):
    from rotflow_cli.geometry.correspondence import _dp_path

    cost = np.random.default_rng(seed).random((n, m))
    path = _dp_path(cost)
    assert tuple(path[0]) == (0, 0) and tuple(path[-1]) == (n - 1, m - 1)
    steps = {tuple(s) for s in np.diff(path, axis=0)}
    assert steps <= {(1, 0), (0, 1), (1, 1)}
    assert cost[path[:, 0], path[:, 1]].sum() == pytest.approx(_best_monotone_cost(cost), rel=1e-12)


def _egg(n=200):
    """A closed contour with no symmetry (counter-clockwise), ``(n, 2)`` in mm."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    r = 20 + 4 * np.cos(t) + 3 * np.sin(2 * t)
    return np.stack([r * np.cos(t), 0.6 * r * np.sin(t)], axis=1)


@pytest.mark.parametrize("method", list(Correspondence))
@pytest.mark.parametrize("roll", [37, 143])
def test_correspondence_finds_a_known_nonzero_shift(method, roll):
    # The second contour is the first scaled by 1.2, moved, and listed from another start
    # point (rolled by ``roll`` of its 200 points): each matched pair must still be one
    # material point, x1 = 1.2 x0 + d (within the half resampling step of the start point).
    # A shift of the wrong sign pairs points 2 * roll / 200 of the way round apart.
    # No rotation: the shift search's rotation penalty would bias the start (by ~4 mm at 25
    # degrees here), which test_correspondence_recovers_rotation bounds.
    p0 = _egg()
    d = np.array([4.0, -2.0])
    p1 = np.roll(1.2 * p0 + d, -roll, axis=0)
    m = correspond(p0, p1, method=method, step=0.5)
    err = np.hypot(*(1.2 * m.x0 + d - m.x1).T)
    assert err.max() < 0.5, err.max()  # measured 0.014 (roll 37) and 0.149 (roll 143)
    # the start point of p0 pairs with the point that p1 lists at index 200 - roll
    assert np.hypot(*(m.x1[0] - p1[200 - roll])) < 0.5
    # matched points have the same tangent
    ang = np.angle((m.e1[:, 0] + 1j * m.e1[:, 1]) / (m.e0[:, 0] + 1j * m.e0[:, 1]))
    assert np.abs(np.degrees(ang)).max() < 5


def test_topology_groups():
    a = np.zeros((40, 40), bool)
    a |= _disc(a.shape, 10, 10, 4)
    a |= _disc(a.shape, 30, 30, 4)
    b = np.zeros_like(a)
    b |= _disc(a.shape, 11, 11, 4)  # overlaps the first
    b |= _disc(a.shape, 30, 22, 3)  # moved away from the second, no overlap
    b |= _disc(a.shape, 10, 34, 2)  # new, far from anything on a? paired if near enough
    groups = match_regions(extract_regions(a), extract_regions(b))
    sizes = sorted((len(g.first), len(g.second)) for g in groups)
    assert (1, 1) in sizes and sum(f for f, _ in sizes) == 2 and sum(s for _, s in sizes) == 3


def test_two_thin_tubes_on_one_slice_each_keep_their_partner():
    # Two tubes (radius 3 px) on each slice, each moving 10 px (more than its width, so
    # nothing overlaps), and a region far from everything that ends: the tubes pair with
    # their own partners by centroid distance, the far one is alone.
    shape = (80, 80)
    a = _disc(shape, 10, 10, 3) | _disc(shape, 30, 12, 3) | _disc(shape, 70, 70, 3)
    b = _disc(shape, 10, 20, 3) | _disc(shape, 30, 22, 3)
    ra, rb = extract_regions(a), extract_regions(b)

    def where(regions, i):
        return tuple(int(v) for v in np.round(regions[i].outer.mean(axis=0)))  # (x, y)

    groups = {
        (tuple(where(ra, i) for i in g.first), tuple(where(rb, j) for j in g.second))
        for g in match_regions(ra, rb)
    }
    assert groups == {
        (((10, 10),), ((20, 10),)),
        (((12, 30),), ((22, 30),)),
        (((70, 70),), ()),
    }, groups
    # The same through the fill: each tube is carried across, none vanishes midway.
    vol = np.zeros((5, *shape), np.uint8)
    vol[0], vol[4] = a, b
    out, _ = fill_volume(vol, (2.0, 1.0, 1.0), axis=0)
    for cy, cx0 in ((10, 10), (30, 12)):
        for k in (1, 2, 3):
            truth = _disc(shape, cy, cx0 + 2.5 * k, 3)
            got = out[k].astype(bool) & _disc(shape, cy, cx0 + 2.5 * k, 8)
            assert _dice(got, truth) > 0.85, (cy, k, _dice(got, truth))


def test_signed_distance_sign_and_units():
    m = np.zeros((5, 5), bool)
    m[2, 2] = True
    d = signed_distance(m, (2.0, 1.0))
    assert d[2, 2] < 0 and d[0, 2] == pytest.approx(4.0) and d[2, 0] == pytest.approx(2.0)


def test_thin_tube_moving_more_than_its_width():
    a = _disc((40, 60), 20, 10, 3)
    b = _disc((40, 60), 20, 40, 3)
    truth = _disc((40, 60), 20, 25, 3)
    (rot,) = interpolate_pair(a, b, [0.5], spacing=(1.0, 1.0))
    (sdf,) = interpolate_pair(a, b, [0.5], spacing=(1.0, 1.0), method=Method.SDF)
    assert _dice(rot, truth) > 0.95
    assert sdf.sum() == 0  # shape-based interpolation loses it: why flows matter


def test_branching_is_at_least_shape_based():
    a = _disc((40, 60), 20, 30, 6)
    b = _disc((40, 60), 20, 20, 5) | _disc((40, 60), 20, 40, 5)
    (rot,) = interpolate_pair(a, b, [0.5], spacing=(1.0, 1.0))
    (sdf,) = interpolate_pair(a, b, [0.5], spacing=(1.0, 1.0), method=Method.SDF)
    # the branching group keeps the shape-based blend and adds each part's flow to it
    assert not (sdf & ~rot).any() and rot.sum() > sdf.sum()


def test_geometry_imports_no_io_libraries():
    code = (
        "import sys; import rotflow_cli.geometry.interpolate, rotflow_cli.geometry.flows;"
        "bad = [m for m in ('SimpleITK', 'pydicom', 'click', 'itk') if m in sys.modules];"
        "print(bad); sys.exit(1 if bad else 0)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


@settings(max_examples=30, deadline=None)
@given(st.floats(0.05, 0.95), st.floats(-60, 60), st.floats(0.6, 1.6))
@example(0.5, 45.0, 1.0)
@example(0.275, 0.0, 0.65)  # the worst shrink measured
@example(0.3125, 0.0, 0.6875)  # found by hypothesis: -0.026 against 0.025 before
def test_similar_ellipses_interpolate_to_a_rotated_scaled_ellipse(t, deg, sigma):
    """Theorem 3 through the whole slice path: contours, correspondence, flow, raster."""
    yy, xx = np.mgrid[0:120, 0:120].astype(float)

    def ell(ang, s):
        u = (xx - 60) * np.cos(ang) + (yy - 60) * np.sin(ang)
        v = -(xx - 60) * np.sin(ang) + (yy - 60) * np.cos(ang)
        return (u / (24 * s)) ** 2 + (v / (8 * s)) ** 2 <= 1

    phi = np.deg2rad(deg)
    a, b = ell(0, 1.0), ell(phi, sigma)
    (got,) = interpolate_pair(a, b, [t], spacing=(1.0, 1.0))
    (sdf,) = interpolate_pair(a, b, [t], spacing=(1.0, 1.0), method=Method.SDF)
    scale = 1 + t * (sigma - 1)  # the flows' scale is not linear in t, but close to it
    truth = ell(t * phi, scale)
    rot_dice, sdf_dice = _dice(got, truth), _dice(sdf, truth)
    assert rot_dice > 0.9
    # Against shape-based on the same input (which passes 0.9 too, except at large turns):
    # at most 0.04 behind. The worst is a pure shrink (measured -0.032 at t = 0.275, no turn,
    # scale 0.65, on a 5 x 31 x 73 grid of turns <= 8 degrees, scales 0.6-0.9 and t): the
    # truth here scales linearly in t, the flows geometrically (0.65 ** t), which is part
    # of it (against a 0.65 ** t truth the gap there is -0.018). Ahead once the turn is large (measured +0.021 to +0.195 for
    # |turn| >= 30 degrees and t in [0.2, 0.8]).
    assert rot_dice >= sdf_dice - 0.04, (rot_dice, sdf_dice)
    if abs(deg) >= 30 and 0.2 <= t <= 0.8:
        assert rot_dice >= sdf_dice + 0.015, (rot_dice, sdf_dice)


@pytest.mark.parametrize(
    "name",
    ["slicerrt_prostate_phantom__BODY", "openkbp__pt_21__Mandible", "ts_ct_total_3mm", "ts_ct_pulmonary_artery_1.5mm"],
)
def test_round_trip_on_real_shapes(data_dir, name):
    """Extract-then-rasterise gives every drawn slice back (Dice >= 0.99; measured 1.0)."""
    import SimpleITK as sitk

    arr = sitk.GetArrayFromImage(sitk.ReadImage(str(data_dir / "volumes" / f"{name}.nii.gz")))
    worst, n = 1.0, 0
    for lab in np.unique(arr)[1:][:15]:
        m = arr == lab
        for z in np.flatnonzero(m.any(axis=(1, 2)))[::2]:
            s = m[z]
            back = rasterize([p[:, ::-1] for p in region_polygons(extract_regions(s))], s.shape, rule="positive")
            worst = min(worst, _dice(back, s))
            n += 1
    assert n > 10 and worst >= 0.99, (n, worst)


def _union_fill(rings, shape):
    """What a reader that fills every contour of a plane and ORs them (no XOR) draws."""
    out = np.zeros(shape, bool)
    for r in rings:
        out |= rasterize([r[:, ::-1]], shape, rule="evenodd")
    return out


def _holey_mask():
    m = _disc((80, 90), 40, 45, 34)
    m &= ~_disc((80, 90), 30, 30, 8) & ~_disc((80, 90), 50, 60, 9) & ~_disc((80, 90), 40, 47, 4)
    m[15:25, 40:50] = False  # a square hole
    m |= _disc((80, 90), 50, 60, 3)  # an island inside a hole
    return m


def test_keyhole_rings_keep_holes_for_readers_that_do_not_xor():
    m = _holey_mask()
    regs = extract_regions(m)
    assert sum(len(r.holes) for r in regs) == 4
    xor, key = region_rings(regs, holes="xor"), region_rings(regs, holes="keyhole")
    assert len(key) == len(regs) < len(xor)  # every hole got a channel
    for rings in (xor, key):  # both are the mask under the even-odd rule
        assert (rasterize([r[:, ::-1] for r in rings], m.shape, rule="evenodd") == m).all()
    assert (_union_fill(key, m.shape) == m).all()
    assert _union_fill(xor, m.shape).sum() > m.sum() + 300  # a union reader fills XOR holes
    with pytest.raises(ValueError, match="xor"):
        region_rings(regs, holes="both")


def test_keyhole_channel_never_crosses_the_region_boundary():
    import shapely

    # A C-shaped outer boundary: the nearest vertex pair to the hole lies across the gap.
    c = np.zeros((60, 60), bool)
    c[5:55, 5:55] = True
    c[25:35, 30:55] = False
    c[10:20, 40:50] = False  # hole next to the slot
    (reg,) = extract_regions(c)
    ring, left = keyhole(reg.outer, reg.holes)
    assert left == []
    poly = shapely.make_valid(shapely.Polygon(ring))
    assert abs(poly.area - reg.area) < 1e-9
    assert (_union_fill([ring], c.shape) == c).all()


def test_keyhole_on_real_holes(data_dir):
    """Liver and vertebra slices of the TotalSegmentator CT: holes survive a union fill."""
    import SimpleITK as sitk

    arr = sitk.GetArrayFromImage(sitk.ReadImage(str(data_dir / "dicom" / "ts_ct_seg.nii.gz")))
    n_holes = 0
    for lab in (5, 32):
        for z in np.flatnonzero((arr == lab).any(axis=(1, 2))):
            s = arr[z] == lab
            regs = extract_regions(s)
            n_holes += sum(len(r.holes) for r in regs)
            rings = region_rings(regs, holes="keyhole")
            assert (_union_fill(rings, s.shape) == s).all(), (lab, z)
    assert n_holes > 10


def _check_keyhole(outer, holes):
    import shapely

    from rotflow_cli.pipeline.qa.polygons import polygon_problems

    ring, left = keyhole(outer, holes)
    region = shapely.Polygon(outer, holes)
    assert left == []
    assert abs(shapely.make_valid(shapely.Polygon(ring)).area - region.area) < 1e-9
    assert polygon_problems([ring]) == []  # a keyhole is not a drawing error
    return ring


def test_keyhole_holes_touching_each_other_or_blocked_vertex_pairs():
    sq = lambda x0, y0, x1, y1: np.array([[x0, y0], [x0, y1], [x1, y1], [x1, y0]], float)  # noqa: E731
    # two holes sharing a corner: the second is entered where it touches (no channel)
    _check_keyhole(sq(0, 0, 30, 30)[::-1], [sq(10.2, 10.2, 15.2, 15.2), sq(15.2, 15.2, 20.2, 20.2)])
    # a U whose right arm's inner wall is dense and its left arm sparse, the hole in the
    # left arm: every one of the nearest vertex pairs crosses the notch; the channel goes
    # to the nearest point of the left wall instead
    wall = np.c_[np.full(900, 20.0), np.linspace(100, 10, 900)]
    u = np.vstack([[[0, 0], [30, 0], [30, 100]], wall, [[10, 10], [10, 100], [0, 100]]]).astype(float)
    hole = np.array([[3, 50], [3, 55], [7, 55], [7, 50]], float)
    ring = _check_keyhole(u, [hole])
    shape = (110, 40)
    ref = rasterize([u[:, ::-1], hole[:, ::-1]], shape, rule="evenodd")
    assert (_union_fill([ring], shape) == ref).all()
