"""Unit tests of geometry/topology.py on hand-built regions, with the expected groups
written out (issue 15: every surviving mutant killed or argued equivalent).

Regions are in ``(x, y)``; a group is compared as ``(first, second)`` index tuples, in
any order of the groups.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from rotflow_cli import tolerances as tol
from rotflow_cli.geometry.contours import Region
from rotflow_cli.geometry.topology import Group, match_regions, to_polygon


def _box(x0, y0, x1, y1) -> np.ndarray:
    """Counter-clockwise rectangle."""
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def _sq(cx, cy, side=1.0) -> Region:
    h = side / 2
    return Region(_box(cx - h, cy - h, cx + h, cy + h))


def _groups(r0, r1) -> set[tuple[tuple[int, ...], tuple[int, ...]]]:
    gs = match_regions(r0, r1)
    seen0 = sorted(i for g in gs for i in g.first)
    seen1 = sorted(j for g in gs for j in g.second)
    assert seen0 == list(range(len(r0))) and seen1 == list(range(len(r1)))  # each exactly once
    return {(tuple(sorted(g.first)), tuple(sorted(g.second))) for g in gs}


def _ring(outer=(0, 0, 10, 10), hole=(3, 3, 7, 7)) -> Region:
    return Region(_box(*outer), [_box(*hole)[::-1]])  # hole clockwise


# --- to_polygon -------------------------------------------------------------------------


def test_to_polygon_keeps_the_holes():
    poly = to_polygon(_ring())
    assert poly.is_valid
    assert poly.area == pytest.approx(100 - 16)
    assert len(poly.interiors) == 1
    assert not poly.contains(shapely.Point(5, 5)) and poly.contains(shapely.Point(1, 1))


@pytest.mark.parametrize(
    "outer, area",
    [
        # Two squares traced as one ring that touches itself at (2, 2): "Ring Self-intersection".
        ([(0, 0), (2, 0), (2, 2), (4, 2), (4, 4), (2, 4), (2, 2), (0, 2)], 8.0),
        # A bow tie: its shoelace area is 0, the valid form is two triangles of area 1.
        ([(0, 0), (2, 2), (2, 0), (0, 2)], 2.0),
    ],
)
def test_to_polygon_makes_invalid_rings_valid(outer, area):
    raw = shapely.Polygon(outer)
    assert not raw.is_valid  # the case is one make_valid is there for
    poly = to_polygon(Region(np.array(outer, dtype=float)))
    assert poly is not None and poly.is_valid
    assert poly.area == pytest.approx(area)
    assert poly.equals(shapely.make_valid(raw))


def test_to_polygon_leaves_a_valid_polygon_as_it_is():
    reg = _ring()
    poly = to_polygon(reg)
    assert poly.equals(shapely.Polygon(reg.outer, reg.holes))


# --- overlap ------------------------------------------------------------------------------


def test_bow_tie_region_is_matched_by_the_lobe_it_overlaps():
    # Slice 0: a bow tie (lobes left and right of (1, 1)) and a far square; slice 1: a
    # square over the right lobe only. Without make_valid, the overlap test raises.
    bow = Region(np.array([(0, 0), (2, 2), (2, 0), (0, 2)], dtype=float))
    r0 = [bow, _sq(50, 50)]
    r1 = [Region(_box(1.5, 0.5, 2.5, 1.5))]
    assert _groups(r0, r1) == {((0,), (0,)), ((1,), ())}


def test_self_touching_region_overlaps_through_either_square():
    pinched = Region(np.array([(0, 0), (2, 0), (2, 2), (4, 2), (4, 4), (2, 4), (2, 2), (0, 2)], float))
    r0 = [pinched]
    r1 = [_sq(3, 3), _sq(1, 1), _sq(40, 40)]
    assert _groups(r0, r1) == {((0,), (0, 1)), ((), (2,))}


def test_overlap_with_the_hole_area_only_is_no_overlap():
    # B lies in A's hole, C overlaps A's ring. B is lone; slice 0 has no lone region left.
    r0 = [_ring()]
    r1 = [Region(_box(4, 4, 6, 6)), Region(_box(8, 1, 12, 3))]
    assert _groups(r0, r1) == {((0,), (1,)), ((), (0,))}


def test_touching_along_an_edge_is_no_overlap():
    # B overlaps C and only touches A along x = 10: A is not linked to B, and with no
    # lone region on slice 1 it stays alone.
    r0 = [Region(_box(0, 0, 10, 1)), Region(_box(10, 2, 20, 6))]
    r1 = [Region(_box(10, 0, 20, 5))]
    assert _groups(r0, r1) == {((1,), (0,)), ((0,), ())}


def test_an_overlap_smaller_than_one_pixel_links():
    # A and B share a 0.5 x 0.5 corner (area 0.25); B also overlaps C by much more.
    r0 = [Region(_box(0, 0, 4, 4)), Region(_box(4.2, 3, 8, 7))]
    r1 = [Region(_box(3.5, 3.5, 8, 8))]
    assert shapely.box(0, 0, 4, 4).intersection(shapely.box(3.5, 3.5, 8, 8)).area == 0.25
    assert _groups(r0, r1) == {((0, 1), (0,))}


def test_union_find_chains_across_several_regions():
    # Alternating overlaps A0-B0-A1-B1-A2 make one group; a far pair on each side is
    # paired by distance; everything else is alone.
    r0 = [Region(_box(0, 0, 3, 1)), Region(_box(4, 0, 7, 1)), Region(_box(8, 0, 11, 1)), _sq(100, 0)]
    r1 = [Region(_box(2, 0, 5, 1)), Region(_box(6, 0, 9, 1)), _sq(100.5, 1.0), _sq(-100, 0)]
    assert _groups(r0, r1) == {((0, 1, 2), (0, 1)), ((3,), (2,)), ((), (3,))}
    # The same with the slice-1 regions listed in reverse (indices into the tree differ).
    assert _groups(r0, r1[::-1]) == {((0, 1, 2), (2, 3)), ((3,), (1,)), ((), (0,))}


# --- lone regions: linked flags -----------------------------------------------------------


def test_regions_linked_by_overlap_are_not_paired_by_distance():
    # A (long) overlaps B (long) at their ends: centroids 9 apart. D and E are small and
    # lone, 9 apart (beyond 4 x their radii), but each is 2.5 from the centroid of A or B.
    # Were A and B taken as lone too, the assignment would pair A-E and D-B.
    r0 = [Region(_box(0, 0, 10, 1)), _sq(14, 3)]
    r1 = [Region(_box(9, 0, 19, 1)), _sq(5, 3)]
    assert _groups(r0, r1) == {((0,), (0,)), ((1,), ()), ((), (1,))}


def test_lone_flags_of_the_second_slice_use_its_own_indices():
    # Slice 1 lists E before B, so B is index 1 (n0 + 1 in the union-find). A overlaps B;
    # D and E are lone and 5 apart (within 4 x their radii): paired. D is 4.1 from B.
    r0 = [Region(_box(0, 0, 4, 4)), Region(_box(7, 0, 9, 2))]
    r1 = [Region(_box(10, 4, 12, 6)), Region(_box(2, 0, 6, 4))]
    assert _groups(r0, r1) == {((0,), (1,)), ((1,), (0,))}


def test_several_lone_regions_on_both_sides_optimal_assignment():
    # Unit squares at x = 0, 3 (slice 0) and 1, -2 (slice 1), none overlapping. Greedy
    # nearest-first would pair a0-b0 (1 apart) and leave a1-b1 5 apart (beyond the
    # threshold 4.51 of unit squares); the optimal assignment (total 4, not 6) pairs
    # a0-b1 and a1-b0, 2 apart each.
    r0 = [_sq(0, 0), _sq(3, 0)]
    r1 = [_sq(1, 0), _sq(-2, 0)]
    assert _threshold(1, 1) < 5
    assert _groups(r0, r1) == {((0,), (1,)), ((1,), (0,))}
    # A third lone region on each side, too far from everything: alone.
    r0b, r1b = [*r0, _sq(200, 0)], [*r1, _sq(0, 200)]
    assert _groups(r0b, r1b) == {((0,), (1,)), ((1,), (0,)), ((2,), ()), ((), (2,))}


# --- lone regions: distance threshold -----------------------------------------------------


def _threshold(a0: float, a1: float) -> float:
    return tol.MATCH_DISTANCE_FACTOR * (math.sqrt(a0 / math.pi) + math.sqrt(a1 / math.pi))


@pytest.mark.parametrize("side", [0.5, 1.0, 3.0])
@pytest.mark.parametrize("frac, paired", [(0.9, True), (1.1, False)])
def test_lone_pair_threshold_is_factor_times_sum_of_equivalent_radii(side, frac, paired):
    # Slice 0: one square; slice 1: a square of twice the area at frac x the threshold and
    # a far one (so the single-region shortcut does not apply).
    a0, a1 = side**2, 2 * side**2
    d = frac * _threshold(a0, a1)
    r0 = [_sq(0, 0, side)]
    r1 = [_sq(d * 0.6, d * 0.8, side * math.sqrt(2)), _sq(1e4, 0)]
    want = {((0,), (0,)), ((), (1,))} if paired else {((0,), ()), ((), (0,)), ((), (1,))}
    assert _groups(r0, r1) == want


def test_lone_pair_exactly_at_the_threshold_is_paired():
    # Distance == MATCH_DISTANCE_FACTOR x (r0 + r1) to the last bit: accepted (at most).
    a = _sq(0, 0)
    p0 = to_polygon(a)
    assert p0.centroid.coords[0] == (0.0, 0.0)
    r = math.sqrt(p0.area / math.pi)
    target = tol.MATCH_DISTANCE_FACTOR * (r + r)
    y = target
    for _ in range(200):  # the first offset whose computed centroid distance is the threshold
        b = _sq(0, y)
        pb = to_polygon(b)
        lim = tol.MATCH_DISTANCE_FACTOR * (math.sqrt(p0.area / math.pi) + math.sqrt(pb.area / math.pi))
        dist = float(np.hypot(*(np.array(p0.centroid.coords[0]) - np.array(pb.centroid.coords[0]))))
        if dist == lim:
            break
        y = np.nextafter(y, np.inf if dist < lim else -np.inf)
    else:
        pytest.fail("no exact tie found")
    far = _sq(1e4, 0)
    assert _groups([a], [b, far]) == {((0,), (0,)), ((), (1,))}
    # A few ulps farther: not paired.
    b2 = _sq(0, target * (1 + 1e-12))
    assert _groups([a], [b2, far]) == {((0,), ()), ((), (0,)), ((), (1,))}


# --- edge cases ---------------------------------------------------------------------------


def test_single_region_each_side_is_one_group_whatever_the_distance():
    gs = match_regions([_sq(0, 0)], [_sq(1000, 1000)])
    assert len(gs) == 1 and gs[0].first == [0] and gs[0].second == [0] and gs[0].one_to_one


@pytest.mark.parametrize("n0, n1", [(0, 0), (0, 1), (0, 3), (2, 0), (1, 0)])
def test_an_empty_side_gives_one_sided_groups(n0, n1):
    r0 = [_sq(5 * i, 0) for i in range(n0)]
    r1 = [_sq(5 * j, 0) for j in range(n1)]
    assert _groups(r0, r1) == {((i,), ()) for i in range(n0)} | {((), (j,)) for j in range(n1)}


def test_group_one_to_one():
    assert Group([0], [1]).one_to_one
    assert not Group([0, 1], [1]).one_to_one and not Group([0], []).one_to_one
