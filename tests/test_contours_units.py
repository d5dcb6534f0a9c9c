"""Unit tests of geometry/contours.py against its documented contracts (issue 15: the
mutants of contours.py that the other test files let survive).

Oracles: the even-odd rasterisation of ``raster.py`` (extract_contours' level-0.5
contours give the mask back exactly), the signs of the areas, shapely (areas, validity,
containment) and brute-force segment checks on keyhole rings: a channel may touch the
rest of the ring only at its end points, and its length is the documented one (nearest
pair first).
"""

from __future__ import annotations

import logging
from itertools import product

import numpy as np
import pytest
import shapely

from rotflow_cli.geometry.contours import (
    Region,
    extract_contours,
    extract_contours_stack,
    extract_regions,
    extract_regions_stack,
    keyhole,
    region_polygons,
    region_rings,
    signed_area,
)
from rotflow_cli.geometry.raster import rasterize
from rotflow_cli.pipeline.qa.polygons import polygon_problems


def sq(x0, y0, x1, y1):
    """Axis-aligned rectangle, counter-clockwise in (x, y)."""
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)


def hole_sq(x0, y0, x1, y1):
    """The same rectangle clockwise (a hole)."""
    return sq(x0, y0, x1, y1)[::-1].copy()


def perimeter(ring):
    return float(np.hypot(*np.diff(np.vstack([ring, ring[:1]]), axis=0).T).sum())


def channel_length(ring, outer, holes):
    """Total length of the keyhole channels of ``ring`` (each is traversed twice)."""
    return (perimeter(ring) - perimeter(outer) - sum(perimeter(h) for h in holes)) / 2


def bad_touches(ring, eps=1e-9):
    """Pairs of edges of the closed ring that cross, or where an end of one lies inside
    the other (a keyhole ring's channels are traversed twice, edge on edge, and touch the
    rest only where they start and end). Brute force over all pairs of edges."""
    p = np.asarray(ring, float)
    q = np.roll(p, -1, axis=0)
    keep = np.hypot(*(q - p).T) > eps
    p, q = p[keep], q[keep]
    e = q - p
    length = np.hypot(*e.T)

    def side(pts):  # [k, m]: cross product of edge k with (pts[m] - p[k])
        r = pts[None, :, :] - p[:, None, :]
        return e[:, None, 0] * r[..., 1] - e[:, None, 1] * r[..., 0]

    def inside(pts, s):  # [k, m]: pts[m] strictly inside edge k
        t = ((pts[None, :, :] - p[:, None, :]) * e[:, None, :]).sum(-1) / length[:, None] ** 2
        return (np.abs(s) <= eps * length[:, None]) & (t > eps) & (t < 1 - eps)

    d1, d2 = side(p), side(q)
    tol = eps * length[:, None] * length[None, :]
    cross = (d1 * d2 < -tol) & (d1.T * d2.T < -tol)
    touch = inside(p, d1) | inside(q, d2)
    bad = np.triu(cross | touch | touch.T, 1)
    return [tuple(x) for x in np.argwhere(bad)]


def check_keyhole(outer, holes, ring, left=()):
    """``ring`` (with the holes ``left`` out) is the region: area, validity, no crossing."""
    region = shapely.Polygon(outer, [h for h in holes if not any(h is x for x in left)])
    drawn = shapely.make_valid(shapely.Polygon(ring))
    assert abs(drawn.area - region.area) < 1e-9
    assert drawn.symmetric_difference(region).area < 1e-9
    assert polygon_problems([ring]) == []
    assert bad_touches(ring) == []
    assert np.hypot(*np.diff(np.vstack([ring, ring[:1]]), axis=0).T).min() > 0  # no repeated point


def mask_of(shape, *boxes):
    """A mask with the ``(r0, r1, c0, c1, value)`` boxes painted in order."""
    m = np.zeros(shape, bool)
    for r0, r1, c0, c1, v in boxes:
        m[r0:r1, c0:c1] = v
    return m


# --- Region ------------------------------------------------------------------------


def test_scaled_multiplies_outer_and_holes_per_column():
    r = Region(sq(0, 0, 4, 4), [hole_sq(1, 1, 2, 3)])
    s = r.scaled(np.array([2.0, 3.0]))
    assert np.array_equal(s.outer, r.outer * [2, 3])
    assert len(s.holes) == 1 and np.array_equal(s.holes[0], r.holes[0] * [2, 3])
    assert s.area == pytest.approx(6 * (16 - 2))


# --- extract_contours ---------------------------------------------------------------


def test_every_3x3_mask_comes_back_from_its_contours():
    """Exhaustive: closed rings without the repeated end point, of at least four vertices
    and 0.5 px, outer boundaries positive and holes negative in (col, row) with areas
    adding up to the area of the outers less the holes (shapely), and the even-odd fill
    of the contours is the mask."""
    for bits in range(1 << 9):
        m = np.array([(bits >> k) & 1 for k in range(9)], bool).reshape(3, 3)
        cs = extract_contours(m)
        assert (rasterize(cs, m.shape) == m).all(), m
        xy = [c[:, ::-1] for c in cs]
        for c in xy:
            assert len(c) >= 4 and not np.allclose(c[0], c[-1])
            assert abs(signed_area(c)) >= 0.5
        ref = shapely.union_all([shapely.Polygon(c) for c in xy if signed_area(c) > 0])
        for c in xy:
            if signed_area(c) < 0:
                ref = ref.difference(shapely.Polygon(c))
        assert sum(signed_area(c) for c in xy) == pytest.approx(ref.area)


def test_contours_of_one_pixel_and_of_a_mask_filling_the_image():
    m = np.zeros((1, 1), bool)
    assert extract_contours(m) == []
    m[0, 0] = True
    (c,) = extract_contours(m)  # padded: the border pixel gets a closed diamond
    assert sorted(map(tuple, c)) == [(-0.5, 0.0), (0.0, -0.5), (0.0, 0.5), (0.5, 0.0)]
    assert signed_area(c[:, ::-1]) == 0.5
    full = np.ones((4, 5), bool)
    (c,) = extract_contours(full)
    assert (c.min(axis=0) == [-0.5, -0.5]).all() and (c.max(axis=0) == [3.5, 4.5]).all()
    assert (rasterize([c], full.shape) == full).all()


def test_a_non_boolean_mask_is_read_as_mask_nonzero():
    """Label values (7) and small weights (0.3) are inside, as ``mask != 0``: the contours
    are those of the boolean mask, half-way between inside and outside pixel centres."""
    m = mask_of((6, 7), (1, 4, 1, 5, True), (2, 3, 2, 3, False))
    ref = extract_contours(m)
    for other in (m.astype(np.uint8) * 7, m * 0.3, m.astype(np.int64) - 2 * m):
        got = extract_contours(other)
        assert len(got) == len(ref) == 2
        for a, b in zip(got, ref):
            assert np.array_equal(a, b)


# --- extract_regions -----------------------------------------------------------------


def _check_regions(m, regions):
    """Each region (outer with its holes) fills only mask pixels, the regions do not
    overlap and together they are the mask; outer positive, holes negative."""
    total = np.zeros(m.shape, int)
    for r in regions:
        assert signed_area(r.outer) > 0 and all(signed_area(h) < 0 for h in r.holes)
        poly = shapely.Polygon(r.outer, r.holes)
        assert poly.is_valid
        own = rasterize([p[:, ::-1] for p in [r.outer, *r.holes]], m.shape)
        assert not (own & ~m).any()
        total += own
    assert (total == m).all()


@pytest.mark.parametrize("at", [(0, 0), (3, 9), (9, 2)])
def test_holes_go_to_the_smallest_outer_around_them(at):
    """Nested: square ring > hole > island > hole in the island > island in that hole."""
    r, c = at
    m = np.zeros((32, 32), bool)
    for k, v in enumerate([True, False, True, False, True]):
        m[r + 2 * k : r + 21 - 2 * k, c + 2 * k : c + 21 - 2 * k] = v
    regions = extract_regions(m)
    assert sorted(len(x.holes) for x in regions) == [0, 1, 1]
    _check_regions(m, regions)


def test_regions_of_touching_diagonals_holes_and_the_border():
    m = mask_of(
        (9, 10), (0, 9, 0, 10, True), (0, 3, 0, 3, False), (4, 7, 4, 7, False), (5, 6, 5, 6, True)
    )
    m[0, 0] = True  # a pixel touching the rest diagonally only
    m[8, 9] = False  # a notch in the corner
    regions = extract_regions(m)
    _check_regions(m, regions)
    assert sum(len(r.holes) for r in regions) >= 1
    assert extract_regions(np.zeros((3, 3), bool)) == []
    (one,) = extract_regions(mask_of((3, 3), (1, 2, 1, 2, True)))
    assert one.holes == [] and one.area == 0.5


def test_random_masks_regions_and_keyhole_rings_give_the_mask_back():
    """Random 14x14 masks (blobs with holes and islands, touching the border and each other
    diagonally): the regions partition the mask, and under both hole modes the rings'
    even-odd fill is the mask (keyhole rings each drawn alone, too, as a reader that ORs
    the contours of a plane would)."""
    rng = np.random.default_rng(15)
    for _ in range(40):
        m = rng.random((14, 14)) < rng.uniform(0.3, 0.8)
        regions = extract_regions(m)
        _check_regions(m, regions)
        for mode in ("xor", "keyhole"):
            rings = region_rings(regions, holes=mode)
            assert (rasterize([r[:, ::-1] for r in rings], m.shape) == m).all()
        union = np.zeros(m.shape, bool)
        for r in region_rings(regions, holes="keyhole"):
            union |= rasterize([r[:, ::-1]], m.shape)
            assert polygon_problems([r]) == []
        assert (union == m).all()


# --- keyhole --------------------------------------------------------------------------


def test_keyhole_takes_the_nearest_valid_vertex_pair():
    """Square outer (corners only), a hole near the middle of the bottom edge: the nearest
    vertex pairs are corner (0, 0) - (4, 1) and corner (10, 0) - (6, 1), length sqrt(17);
    the hole's first vertex (6, 3) sees no corner without crossing the hole."""
    outer = sq(0, 0, 10, 10)
    hole = np.array([[6, 3], [6, 1], [4, 1], [4, 3]], float)  # clockwise, from (6, 3)
    ring, left = keyhole(outer, [hole])
    assert left == []
    check_keyhole(outer, [hole], ring)
    assert len(ring) == 4 + 4 + 2
    assert channel_length(ring, outer, [hole]) == pytest.approx(np.sqrt(17))


def test_keyhole_channel_to_the_far_corner():
    """The hole near corner (10, 10): the channel is (10, 10) - (9, 9), not one from (0, 0)."""
    outer = sq(0, 0, 10, 10)
    hole = hole_sq(8, 8, 9, 9)
    ring, left = keyhole(outer, [hole])
    assert left == []
    check_keyhole(outer, [hole], ring)
    assert channel_length(ring, outer, [hole]) == pytest.approx(np.sqrt(2))
    assert {(10.0, 10.0), (9.0, 9.0)} <= set(map(tuple, ring))


@pytest.mark.parametrize("order", [(0, 1), (1, 0)])
def test_keyhole_joins_the_holes_nearest_the_outer_boundary_first(order):
    """N (5 from the bottom edge) is joined first, from corner (0, 0) to (45, 5); F (20
    from it) then joins N by the short channel (45, 20) - (45, 10). In the other order F
    would go to the corner (49.2) and N to F: 59.2 in all, not 55.3."""
    outer = sq(0, 0, 100, 100)
    holes = [hole_sq(45, 5, 55, 10), hole_sq(45, 20, 55, 25)]
    holes = [holes[k] for k in order]
    ring, left = keyhole(outer, holes)
    assert left == []
    check_keyhole(outer, holes, ring)
    assert channel_length(ring, outer, holes) == pytest.approx(10 + np.hypot(45, 5))


def test_keyhole_channel_does_not_pass_through_a_hole_joined_later():
    """A long slot A (joined first, from corner (0, 0)); B, 28 from the outer boundary,
    whose nearest vertex pair (70, 30) - (60, 48) to A crosses C, 33 from it (so joined
    after B): B's channel must go round C."""
    outer = sq(0, 0, 100, 100)
    holes = [hole_sq(5, 48, 60, 50), hole_sq(70, 28, 72, 30), hole_sq(63, 37, 67, 41)]
    ring, left = keyhole(outer, holes)
    assert left == []
    check_keyhole(outer, holes, ring)
    for h in holes:  # every hole's boundary is in the ring once, in its own direction
        assert shapely.LinearRing(ring).buffer(1e-9).covers(shapely.LinearRing(h))


def test_keyhole_hole_touching_the_ring_is_entered_where_it_touches():
    """A hole sharing a vertex with the outer boundary (or within 1e-9 of one: squared
    distance 1e-18) is spliced in there with no channel: len(ring) = len(outer) +
    len(hole), whichever vertices of either ring the touching point is."""
    base = np.array([[-5, -5], [5, -5], [5, 5], [0, 5], [0, 0], [-5, 0]], float)  # an L
    tri = np.array([[0, 0], [2, 2], [3, -1]], float)  # clockwise, touching the L's reflex corner
    for ro, rh, off in product(range(len(base)), range(3), (0.0, 1e-9)):
        outer, hole = np.roll(base, ro, axis=0), np.roll(tri, rh, axis=0)
        hole[(hole == 0).all(axis=1), 0] += off  # (1e-9 - 0) ** 2 == 1e-18
        ring, left = keyhole(outer, [hole])
        assert left == []
        assert len(ring) == len(outer) + len(hole), (ro, rh, off)
        if off == 0:
            check_keyhole(outer, [hole], ring)
            assert channel_length(ring, outer, [hole]) == pytest.approx(0)
        else:
            drawn = shapely.make_valid(shapely.Polygon(ring))
            assert abs(drawn.area - shapely.Polygon(outer, [hole]).area) < 1e-6


def test_keyhole_of_holes_one_pixel_from_the_border_and_from_each_other():
    """Masks: holes whose boundary vertex is exactly 1 from the outer boundary's (and from
    the other hole's) get channels of length 1; the ring's fill is the mask."""
    m = np.ones((7, 9), bool)
    m[1, 2] = m[1, 4] = m[3, 4:6] = m[5, 1] = False
    (reg,) = extract_regions(m)
    assert len(reg.holes) == 4
    ring, left = keyhole(reg.outer, reg.holes)
    assert left == []
    check_keyhole(reg.outer, reg.holes, ring)
    assert channel_length(ring, reg.outer, reg.holes) == pytest.approx(4.0)
    for rule in ("evenodd", "positive"):
        assert (rasterize([ring[:, ::-1]], m.shape, rule=rule) == m).all()


def test_keyhole_gives_back_a_hole_it_cannot_join():
    outer = sq(0, 0, 10, 10)
    inside, outside = hole_sq(4, 4, 6, 6), hole_sq(20, 20, 22, 22)
    ring, left = keyhole(outer, [outside, inside])
    assert len(left) == 1 and left[0] is not None and np.array_equal(left[0], outside)
    assert len(ring) == 4 + 4 + 2


def _u(scale=1.0, hole=((3, 50), (3, 55), (7, 55), (7, 50)), roll=0, dtype=float):
    """A U whose right arm's inner wall is dense and its left arm sparse (every vertex
    pair of a hole in the left arm crosses the notch), the hole in the left arm."""
    wall = np.c_[np.full(900, 20.0), np.linspace(100, 10, 900)]
    u = np.vstack([[[0, 0], [30, 0], [30, 100]], wall, [[10, 10], [10, 100], [0, 100]]]) * scale
    return np.roll(u, roll, axis=0).astype(dtype), np.array(hole, float) * scale


@pytest.mark.parametrize("roll", [0, 1, 2, 3])
def test_keyhole_channel_to_the_nearest_point_of_an_edge(roll):
    """No vertex pair is usable: the channel runs from the hole vertex nearest to the ring
    to the nearest point of the ring (a new vertex on the notch's left wall), whichever
    edge of the ring that is (first, last, closing)."""
    outer, hole = _u(roll=roll, hole=((4, 50), (4, 55), (7, 55), (7, 50)))
    ring, left = keyhole(outer, [hole])
    assert left == []
    check_keyhole(outer, [hole], ring)
    assert len(ring) == len(outer) + 1 + len(hole) + 2
    assert channel_length(ring, outer, [hole]) == pytest.approx(3.0)


def test_keyhole_new_vertex_of_an_integer_outer_boundary_is_not_rounded():
    """The U ten times larger with integer coordinates (its dense wall a vertex every 1):
    the channel's foot (100, 500.5) on the notch's left wall keeps its half."""
    wall = [[200, y] for y in range(1000, 99, -1)]
    outer = np.array(
        [[0, 0], [300, 0], [300, 1000], *wall, [100, 100], [100, 1000], [0, 1000]], np.int64
    )
    hole = np.array([[40, 500.5], [40, 552.5], [70, 552.5], [70, 500.5]])
    ring, left = keyhole(outer, [hole])
    assert left == []
    check_keyhole(outer.astype(float), [hole], ring)
    assert channel_length(ring, outer.astype(float), [hole]) == pytest.approx(30.0)


def _plateau(angle=0.0, roll=0, hole=((84, 10.2), (100, 10.5), (117, 10.2))):
    """A box whose bottom edge rises to a dense plateau (a vertex every 0.02 from (90, 10)
    to (110, 10)), rotated by ``angle`` and its vertices rolled by ``roll``; the hole a flat
    triangle just over the plateau. Every one of the 400 nearest vertex pairs joins the
    plateau to the triangle's apex through the triangle; the apex's own foot is behind the
    triangle's base too; the left end of the base is 6 from the plateau's reflex corner
    (90, 10), which is the nearest point of the ring to it (the bottom edge is 10.2 away)."""
    plateau = np.c_[np.linspace(90, 110, 1001), np.full(1001, 10.0)]
    outer = np.vstack([[[0, 0], [90, 0]], plateau, [[110, 0], [200, 0], [200, 100], [0, 100]]])
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    return np.roll(outer @ rot.T, roll, axis=0), np.array(hole, float) @ rot.T


# Rotations and rolls for which the foot found by shapely is the corner itself or (by
# rounding) an arc length just short of it, or (the last ones) the very end of the ring's
# closing edge, arc length = the ring's length: each takes another branch of the step
# that maps the foot to a vertex (measured with shapely 2 / GEOS 3.1x).
PLATEAU_CASES = [(0.0, 0), (0.1, 724), (3.416, 735), (5.214, 418), (0.395, 391), (4.451, 303)]
CLOSING_END_CASES = [1.115, 1.663, 1.789, 4.501, 0.0]


@pytest.mark.parametrize("angle, roll", PLATEAU_CASES)
def test_keyhole_channel_from_the_ring_vertex_nearest_to_a_hole_vertex(angle, roll):
    outer, hole = _plateau(angle, roll)
    ring, left = keyhole(outer, [hole])
    assert left == []
    check_keyhole(outer, [hole], ring)
    assert len(ring) == len(outer) + len(hole) + 2  # from the corner: no vertex inserted
    assert channel_length(ring, outer, [hole]) == pytest.approx(np.hypot(6, 0.2), rel=1e-9)


@pytest.mark.parametrize("angle", CLOSING_END_CASES)
def test_keyhole_foot_at_the_end_of_the_closing_edge(angle):
    """The ring starts at the corner (90, 10), so the wall below it is the closing edge;
    the hole's vertex is 1e-13 below the corner's level: its foot is the end of that edge."""
    outer, hole = _plateau(angle, -2, hole=((84, 10 - 1e-13), (100, 10.5), (117, 10.2)))
    ring, left = keyhole(outer, [hole])
    assert left == []
    check_keyhole(outer, [hole], ring)
    assert len(ring) == len(outer) + len(hole) + 2
    assert channel_length(ring, outer, [hole]) == pytest.approx(6.0, rel=1e-9)


# --- region_rings ---------------------------------------------------------------------


def test_region_rings_default_is_xor():
    m = mask_of((8, 8), (1, 7, 1, 7, True), (3, 5, 3, 5, False))
    regs = extract_regions(m)
    rings = region_rings(regs)
    assert len(rings) == 2 and all(a is b for a, b in zip(rings, region_polygons(regs)))


def test_region_rings_keyhole_leaves_regions_without_holes_as_they_are():
    """Without holes both modes write the very same rings, whatever the outer's dtype,
    even a degenerate one (two points) that no polygon can be made of."""
    regs = [
        Region(sq(0, 0, 4, 4)),
        Region(sq(0, 0, 4, 4).astype(np.int64)),
        Region(np.array([[0.0, 0.0], [1.0, 1.0]])),
    ]
    key, xor = region_rings(regs, holes="keyhole"), region_rings(regs, holes="xor")
    assert len(key) == len(xor) == 3 and all(a is b for a, b in zip(key, xor))


def test_region_rings_counts_the_holes_left_unjoined(caplog):
    regs = [  # two regions each with a hole outside it (no channel can reach it), one without
        Region(sq(0, 0, 10, 10), [hole_sq(20, 20, 22, 22)]),
        Region(sq(30, 0, 40, 10), [hole_sq(50, 20, 52, 22)]),
        Region(sq(60, 0, 70, 10)),
    ]
    with caplog.at_level(logging.WARNING, logger="rotflow_cli.geometry.contours"):
        rings = region_rings(regs, holes="keyhole")
    assert len(rings) == 5
    assert [r.getMessage() for r in caplog.records] == [
        "2 hole(s) could not be joined by a keyhole channel; written as contours of their own"
    ]
    caplog.clear()
    ok = [Region(sq(0, 0, 10, 10), [hole_sq(4, 4, 6, 6)]), Region(sq(30, 0, 40, 10))]
    with caplog.at_level(logging.WARNING, logger="rotflow_cli.geometry.contours"):
        rings = region_rings(ok, holes="keyhole")
    assert len(rings) == 2 and caplog.records == []


# --- a stack of slices in one pass (issue 25.3) -------------------------------------------
def _same_regions(a, b):
    assert len(a) == len(b)
    for r, s in zip(a, b):
        np.testing.assert_array_equal(r.outer, s.outer)
        assert len(r.holes) == len(s.holes)
        for h, g in zip(r.holes, s.holes):
            np.testing.assert_array_equal(h, g)


def test_regions_of_a_real_stack_in_one_pass_are_each_slices_own(data_dir, monkeypatch):
    """extract_regions_stack (the fill's: a label's drawn slices at once) gives what
    extract_regions gives slice by slice, which searches each slice's own bounding box;
    also when the stack is worked in several chunks."""
    import SimpleITK as sitk

    from rotflow_cli.geometry import contours

    vol = sitk.GetArrayFromImage(sitk.ReadImage(str(data_dir / "volumes" / "ts_ct_total_3mm.nii.gz")))
    for chunk in (contours.STACK_CHUNK_PX, 1):
        monkeypatch.setattr(contours, "STACK_CHUNK_PX", chunk)
        for lab in np.unique(vol)[1::5]:
            stack = vol == lab
            got = extract_regions_stack(stack)
            assert len(got) == len(stack)
            for k, regs in enumerate(got):
                _same_regions(regs, extract_regions(stack[k]))
                assert [c.tolist() for c in extract_contours(stack[k])] == [
                    c.tolist() for c in extract_contours_stack(stack[k : k + 1])[0]]
