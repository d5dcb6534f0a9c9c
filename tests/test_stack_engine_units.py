"""The stack engine's driver (geometry/stack.py: interpolate_stack, _Stack.fill_gap,
_between, gap_flows, PlaneFill.to_mask/common_mask) against its documented contracts:
StackReport counts on stacks whose groups are known, t from uneven plane positions,
structures that end at a plane drawn empty, order 1 as every gap alone, the fixed-grid
and the polygon paths agreeing up to rasterisation, the caches swept behind the sweep.
Oracles: shapely (areas, centroids, unions), scipy (distance transforms), brute force."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from scipy import ndimage

from rotflow_cli.geometry import stack as stack_mod
from rotflow_cli.geometry.contours import Region
from rotflow_cli.geometry.correspondence import Correspondence
from rotflow_cli.geometry.interpolate import Method
from rotflow_cli.geometry.raster import rasterize
from rotflow_cli.geometry.stack import (
    Grid,
    Plane,
    PlaneFill,
    StackReport,
    _Stack,
    interpolate_stack,
)


def _disc(cx, cy, r, n=96):
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return Region(np.c_[cx + r * np.cos(a), cy + r * np.sin(a)])


def _poly(reg: Region):
    return shapely.Polygon(reg.outer, [h for h in reg.holes])


def _fill_geometry(fill: PlaneFill):
    """The fill in mm as one shapely geometry: flowed outers (holes subtracted) and shaped
    masks as unions of their pixel squares."""
    parts = []
    for polys in fill.flowed:
        parts.append(shapely.Polygon(polys[0]).buffer(0))
        for h in polys[1:]:
            parts[-1] = parts[-1].difference(shapely.Polygon(h).buffer(0))
    for g, m in fill.shaped:
        rr, cc = np.nonzero(m)
        hx, hy = g.spacing[1] / 2, g.spacing[0] / 2
        x = g.origin[0] + cc * g.spacing[1]
        y = g.origin[1] + rr * g.spacing[0]
        parts.append(shapely.union_all(shapely.box(x - hx, y - hy, x + hx, y + hy)))
    return shapely.union_all(parts) if parts else shapely.Polygon()


GRID = Grid(np.array([-20.0, -20.0]), np.array([0.5, 0.5]), (121, 141))  # x -20..50, y -20..40


@pytest.fixture
def blend_merges(monkeypatch):
    """Splits and merges to the shape-based fallback, as before issue 25.2's merge flows
    (:mod:`rotflow_cli.geometry.merge`): the tests below use a split to reach the blend."""
    from rotflow_cli.geometry import merge

    monkeypatch.setattr(merge, "FLOWS", False)


def _on_grid(position, regions, grid=GRID):
    return Plane(position, regions, grid.rasterize(regions))


def _same(fa: PlaneFill, fb: PlaneFill):
    """Two fills equal: the same flowed boundaries and the same shaped masks on equal grids."""
    assert len(fa.flowed) == len(fb.flowed) and len(fa.shaped) == len(fb.shaped)
    for pa, pb in zip(fa.flowed, fb.flowed):
        assert len(pa) == len(pb) and all(np.array_equal(x, y) for x, y in zip(pa, pb))
    for (ga, ma), (gb, mb) in zip(fa.shaped, fb.shaped):
        assert np.array_equal(ga.origin, gb.origin) and ga.shape == gb.shape and np.array_equal(ma, mb)


def _dice(a, b):
    return 2.0 * (a & b).sum() / (a.sum() + b.sum())


# ------------------------------------------------------------------ arguments
def test_targets_need_one_entry_per_gap_and_order_is_1_or_3():
    sq = [_disc(0, 0, 3)]
    planes = [Plane(0.0, sq), Plane(2.0, sq), Plane(4.0, sq)]
    for bad in ([], [[1.0]], [[1.0], [3.0], [5.0]]):
        with pytest.raises(ValueError, match="one entry per gap"):
            interpolate_stack(planes, bad)
    assert interpolate_stack([], []) == []
    assert interpolate_stack(planes[:1], []) == []
    with pytest.raises(ValueError, match="one entry per gap"):
        interpolate_stack([], [[]])
    for order in (0, 2, 4):
        with pytest.raises(ValueError, match="order must be 1 or 3"):
            interpolate_stack(planes, [[1.0], [3.0]], order=order)
    for order in (1, 3):
        assert [len(f) for f in interpolate_stack(planes, [[1.0], [3.0, 3.5]], order=order)] == [1, 2]


def test_defaults_are_the_documented_ones(blend_merges):
    """step 0.5 (the local grids' pixel), order 3, rotational, SHIFT correspondence."""
    a = [_disc(0, 0, 4)]
    b = [_disc(-3, 0, 3), _disc(5, 1, 3)]  # a split: shape-based on a local grid
    planes = [Plane(0.0, a), Plane(3.0, b), Plane(6.0, a)]
    tg = [[1.0, 2.0], [4.5]]
    dflt = interpolate_stack(planes, tg)
    expl = interpolate_stack(planes, tg, method=Method.ROTATIONAL, correspondence=Correspondence.SHIFT,
                             step=0.5, order=3, grid=None)
    for fa, fb in zip(sum(dflt, []), sum(expl, [])):
        assert len(fa.shaped) == len(fb.shaped) == 1
        (ga, ma), (gb, mb) = fa.shaped[0], fb.shaped[0]
        assert np.array_equal(ga.spacing, [0.5, 0.5]) and np.array_equal(ga.origin, gb.origin)
        assert np.array_equal(ma, mb)


# ------------------------------------------------------------------ reports
def test_report_counts_gaps_flow_and_fallback_groups_on_a_known_stack(blend_merges):
    """Gap 0: two discs, each flows (2 flow groups). Gap 1: the left disc splits in two
    (1 fallback group), the right one flows (1 flow group). Gap 2: the structure ends at a
    plane drawn empty (a gap, no groups). Gap 3: empty to empty (nothing). Gap 4: no
    targets (nothing)."""
    left, right = _disc(0, 0, 4), _disc(20, 0, 4)
    split = [_disc(-3, 0, 2.5), _disc(4, 0, 2.5)]
    for regs1 in ([left, right], [right, left]):  # the fallback group first, then last
        planes = [Plane(0.0, [left, right]), Plane(2.0, regs1), Plane(4.0, split + [_disc(21, 0, 4)]),
                  Plane(6.0, []), Plane(8.0, []), Plane(9.0, [left])]
        for order in (1, 3):
            rep = StackReport()
            fills = interpolate_stack(planes, [[0.5, 1.0, 1.5], [3.0], [5.0], [7.0], []], order=order, report=rep)
            assert (rep.gaps, rep.flow_groups, rep.fallback_groups) == (3, 3, 1)
            assert [len(f) for f in fills] == [3, 1, 1, 1, 0]
            assert all(len(f.flowed) == 2 and not f.shaped for f in fills[0])
            assert len(fills[1][0].flowed) == 1 and len(fills[1][0].shaped) == 1
            assert not fills[3][0].flowed and not fills[3][0].shaped
    # the report given is the one counted into, and it accumulates
    interpolate_stack(planes[:2], [[1.0]], report=rep)
    assert (rep.gaps, rep.flow_groups, rep.fallback_groups) == (4, 5, 1)


@pytest.mark.parametrize("fixed", [False, True])
def test_report_counts_by_method(fixed):
    """Rotational: one-to-one groups flow. SDF: on a fixed grid one blend of the whole
    planes (no groups counted), on polygons each group shape-based."""
    a = [_disc(0, 0, 4), _disc(20, 0, 3)]
    b = [_disc(1, 0, 4), _disc(21, 1, 3)]
    planes = [(_on_grid if fixed else Plane)(z, r) for z, r in ((0.0, a), (2.0, b), (4.0, a))]
    grid = GRID if fixed else None
    rep = StackReport()
    fills = interpolate_stack(planes, [[1.0], [3.0]], grid=grid, report=rep)
    assert (rep.gaps, rep.flow_groups, rep.fallback_groups) == (2, 4, 0)
    assert all(len(f.flowed) == 2 and not f.shaped for f in sum(fills, []))
    assert all(f.common == (planes[g], planes[g + 1]) for g in range(2) for f in fills[g])
    rep = StackReport()
    fills = interpolate_stack(planes, [[1.0], [3.0]], grid=grid, method=Method.SDF, report=rep)
    assert all(not f.flowed and f.common is None for f in sum(fills, []))
    if fixed:
        assert (rep.gaps, rep.flow_groups, rep.fallback_groups) == (2, 0, 0)
        assert all(len(f.shaped) == 1 and f.shaped[0][0] is GRID for f in sum(fills, []))
    else:
        assert (rep.gaps, rep.flow_groups, rep.fallback_groups) == (2, 0, 4)
        assert all(len(f.shaped) == 2 for f in sum(fills, []))


def test_implausible_flow_falls_back_to_shape_based():
    """A correspondence that wrecks the area (a star paired with a disc turned by half a
    turn is still plausible; a region against a tiny one far off is judged by areas): the
    flowed area at some t outside AREA_RANGE of the linear blend -> fallback."""
    big, tiny = _disc(0, 0, 8), _disc(0.5, 0, 0.8)
    rep = StackReport()
    (fills,) = interpolate_stack([Plane(0.0, [big]), Plane(4.0, [tiny])], [[1.0, 2.0, 3.0]], order=1, report=rep)
    # the rotational flow of concentric discs scales the radius linearly: area (1-t)r0+t r1
    # squared, far below the linear blend of the areas in the middle -> implausible
    r = [(1 - t) * 8 + t * 0.8 for t in (0.25, 0.5, 0.75)]
    ref = [(1 - t) * big.area + t * tiny.area for t in (0.25, 0.5, 0.75)]
    assert min(np.pi * x * x / y for x, y in zip(r, ref)) < stack_mod.AREA_RANGE[0]
    assert (rep.flow_groups, rep.fallback_groups) == (0, 1)
    assert all(len(f.shaped) == 1 and not f.flowed and f.common is None for f in fills)
    # and a plausible one flows
    rep = StackReport()
    interpolate_stack([Plane(0.0, [big]), Plane(4.0, [_disc(0.5, 0, 6)])], [[1.0, 2.0, 3.0]], order=1, report=rep)
    assert (rep.flow_groups, rep.fallback_groups) == (1, 0)


# ------------------------------------------------------------------ positions
@pytest.mark.parametrize("order", [1, 3])
def test_t_comes_from_uneven_plane_positions(order):
    """A disc translating along x with the plane position (x = 2 z - 8) over uneven gaps
    (4, 8 and 3 mm): a pure translation flows straight, each fill's centroid lies at
    x = 2 s - 8, whichever gap and whatever the order (the path is a straight line)."""
    zs = [4.0, 8.0, 16.0, 19.0]
    planes = [Plane(z, [_disc(2 * z - 8, 1.0, 3)]) for z in zs]
    targets = [[5.0, 7.0], [9.0, 12.0, 15.5], [17.0, 18.5]]
    fills = interpolate_stack(planes, targets, order=order)
    for tg, fs in zip(targets, fills):
        for s, f in zip(tg, fs):
            assert len(f.flowed) == 1
            c = shapely.Polygon(f.flowed[0][0]).centroid
            assert abs(c.x - (2 * s - 8)) < 1e-6 and abs(c.y - 1.0) < 1e-6


@pytest.mark.parametrize("fixed", [False, True])
def test_order_1_fills_every_gap_from_its_two_planes_alone(fixed):
    """order 1: each gap as if its two planes were the whole stack; order 3 differs on a
    course that bends (the chain's velocity)."""
    regs = [[_disc(0, 0, 4)], [_disc(4, 0, 4.5)], [_disc(6, 5, 4)], [_disc(5, 10, 3.5)]]
    mk = _on_grid if fixed else Plane
    planes = [mk(z, r) for z, r in zip((0.0, 2.0, 4.0, 6.0), regs)]
    grid = GRID if fixed else None
    targets = [[0.5, 1.0], [3.0], [4.5, 5.5]]
    for method in (Method.ROTATIONAL, Method.SDF):
        whole = interpolate_stack(planes, targets, order=1, grid=grid, method=method)
        alone = [interpolate_stack(planes[g : g + 2], [targets[g]], order=1, grid=grid, method=method)[0]
                 for g in range(3)]
        cubic = interpolate_stack(planes, targets, order=3, grid=grid, method=method)
        differs = False
        for g in range(3):
            for fw, fa, fc in zip(whole[g], alone[g], cubic[g]):
                _same(fw, fa)
                try:
                    _same(fw, fc)
                except AssertionError:
                    differs = True
        assert differs


def test_a_neighbouring_gap_without_targets_still_chains():
    """Gap 1 (adjacent drawn planes, nothing to fill) is checked half-way for its flow's
    plausibility, and its flow carries gap 0's chain: gap 0 at order 3 is not the
    two-slice flow. (Checked at t = 1.5 instead, the shrinking disc would be judged
    implausible and the chain would end.)"""
    planes = [Plane(0.0, [_disc(0, 0, 8)]), Plane(4.0, [_disc(0, 0, 10)]), Plane(6.0, [_disc(0, 0, 4)])]
    f3 = interpolate_stack(planes, [[1.0, 2.0, 3.0], []], order=3)
    f1 = interpolate_stack(planes, [[1.0, 2.0, 3.0], []], order=1)
    assert f3[1] == [] and f1[1] == []
    assert any(not np.allclose(a.flowed[0][0], b.flowed[0][0]) for a, b in zip(f3[0], f1[0]))


# ------------------------------------------------------------------ vanishing
@pytest.mark.parametrize("fixed", [False, True])
def test_a_structure_that_ends_at_a_plane_drawn_empty_vanishes_linearly(fixed):
    """Drawn empty after (or before) its last (first) plane: the area at t is (1 - t)
    (t) times the drawn one, on the fixed grid when there is one, else on a local grid of
    pixel ``step``."""
    d = [_disc(10, 5, 8)]
    mk = _on_grid if fixed else Plane
    empty = Plane(0.0, [], np.zeros(GRID.shape, bool)) if fixed else Plane(0.0, [])
    ts = [0.25, 0.5, 0.75]
    for step in (0.5, 0.4):
        for planes, expect in (([mk(0.0, d), Plane(4.0, [], empty.mask)], [1 - t for t in ts]),
                               ([Plane(0.0, [], empty.mask), mk(4.0, d)], ts)):
            rep = StackReport()
            (fills,) = interpolate_stack(planes, [[4 * t for t in ts]], grid=GRID if fixed else None, step=step,
                                         report=rep)
            assert (rep.gaps, rep.flow_groups, rep.fallback_groups) == (1, 0, 0)
            drawn = next(p for p in planes if not p.empty)
            for f, share in zip(fills, expect):
                assert not f.flowed and len(f.shaped) == 1
                g, m = f.shaped[0]
                if fixed:
                    assert g is GRID
                    n0 = drawn.mask.sum()
                else:
                    assert np.allclose(g.spacing, [step, step])
                    n0 = g.rasterize(d).sum()
                assert abs(m.sum() - share * n0) <= 1
                assert not (m & ~g.rasterize(d)).any()


def test_gaps_between_planes_drawn_empty_are_empty():
    d = [_disc(0, 0, 3)]
    rep = StackReport()
    fills = interpolate_stack([Plane(0.0, d), Plane(2.0, []), Plane(4.0, []), Plane(6.0, d)],
                              [[1.0], [3.0], [5.0]], report=rep)
    assert not fills[1][0].flowed and not fills[1][0].shaped and fills[1][0].common is None
    assert rep.gaps == 2 and fills[0][0].shaped and fills[2][0].shaped


# ------------------------------------------------------------------ paths agree
@pytest.mark.parametrize("order", [1, 3])
def test_fixed_grid_and_polygon_paths_agree_up_to_rasterisation(order):
    """A flowing disc, a disc that splits (shape-based) and one more far off: the fixed grid
    (label image) and the polygon path (RTSTRUCT) give the same planes up to
    rasterisation (Dice on the fixed grid against the polygon fill's shapely geometry)."""
    stacks = [
        [[_disc(0, 0, 5), _disc(30, 20, 4)], [_disc(-4, 0, 3), _disc(5, 1, 3), _disc(32, 20, 4)],
         [_disc(0, 2, 5), _disc(33, 22, 4)]],
    ]
    for regs in stacks:
        zs = [0.0, 3.0, 6.0]
        targets = [[1.0, 2.0], [4.0, 5.0]]
        poly = interpolate_stack([Plane(z, r) for z, r in zip(zs, regs)], targets, order=order)
        fixed = interpolate_stack([_on_grid(z, r) for z, r in zip(zs, regs)], targets, grid=GRID, order=order)
        yy, xx = np.mgrid[: GRID.shape[0], : GRID.shape[1]]
        pts = shapely.points(GRID.origin[0] + xx * 0.5, GRID.origin[1] + yy * 0.5)
        for fp, ff in zip(sum(poly, []), sum(fixed, [])):
            assert all(g is GRID for g, _ in ff.shaped)
            ref = shapely.contains_xy(_fill_geometry(fp), shapely.get_x(pts), shapely.get_y(pts))
            got = ff.to_mask(GRID)
            assert _dice(ref, got) > 0.93
            # per structure part: the split group and the far disc are each there
            for box in ((slice(None), slice(None, 90)), (slice(None), slice(90, None))):
                assert _dice(ref[box], got[box]) > 0.9


def test_fixed_grid_fallback_is_the_whole_planes_blend_inside_the_groups_boxes(blend_merges):
    """Two shape-based groups on a fixed grid: each fill is the whole planes' SDF blend
    (scipy distance transforms as the oracle, order 1), kept inside the boxes round each
    group's regions; a flowing group beside them adds its flow."""
    p0 = [_disc(0, 0, 5), _disc(30, 0, 5), _disc(15, 25, 4)]
    p1 = [_disc(-3, 0, 3), _disc(4, 0, 3), _disc(26, 0, 3), _disc(33, 1, 3), _disc(16, 25, 4)]
    planes = [_on_grid(0.0, p0), _on_grid(4.0, p1)]
    rep = StackReport()
    (fills,) = interpolate_stack(planes, [[1.0, 2.0, 3.0]], grid=GRID, order=1, report=rep)
    assert (rep.flow_groups, rep.fallback_groups) == (1, 2)

    def sdf(m):
        return (ndimage.distance_transform_edt(~m, sampling=0.5) - ndimage.distance_transform_edt(m, sampling=0.5))

    d0, d1 = sdf(planes[0].mask), sdf(planes[1].mask)
    zone = np.zeros(GRID.shape, bool)
    zone[:70, :] = True  # rows below y = 15 mm: the two split groups
    for f, t in zip(fills, (0.25, 0.5, 0.75)):
        assert len(f.shaped) == 1 and f.shaped[0][0] is GRID and len(f.flowed) == 1
        blend = (1 - t) * d0 + t * d1 < 0
        m = f.shaped[0][1]
        # the oracle's blend in the split groups' rows, where the two SDFs agree with
        # the engine's up to the sign convention at the boundary
        assert _dice(m[zone], blend[zone]) > 0.97
        assert not m[~zone].any()
        for cx in (0, 30):  # each group: what its box holds
            c = int((cx + 20) / 0.5)
            sub = (slice(20, 60), slice(c - 20, c + 20))
            assert _dice(m[sub], blend[sub]) > 0.95
        # the flowed disc is not in the shaped mask (outside the fallback groups' boxes)
        assert not m[80:, 60:] .any()


# ------------------------------------------------------------------ to_mask / common
def test_to_mask_ors_flowed_shaped_and_common():
    """to_mask: every flowed region (positive winding: a self-overlapping outer stays
    filled), every shaped mask, and the common part of the drawn pair, ORed."""
    g = Grid(np.array([0.0, 0.0]), np.array([1.0, 1.0]), (20, 30))
    a = np.array([[1.0, 1.0], [6.0, 1.0], [6.0, 6.0], [1.0, 6.0]]) - 0.5
    b = np.array([[10.0, 1.0], [15.0, 1.0], [15.0, 6.0], [10.0, 6.0]]) - 0.5
    hole = np.array([[12.0, 3.0], [12.0, 5.0], [14.0, 5.0], [14.0, 3.0]]) - 0.5
    loop = np.vstack([a + [0, 10], a + [0, 10]])  # an outer that winds twice
    shaped = np.zeros(g.shape, bool)
    shaped[15:18, 20:25] = True
    p = Plane(0.0, [Region(np.array([[20.0, 1.0], [26.0, 1.0], [26.0, 8.0], [20.0, 8.0]]))])
    q = Plane(1.0, [Region(np.array([[23.0, 4.0], [29.0, 4.0], [29.0, 9.0], [23.0, 9.0]]))])
    fill = PlaneFill(flowed=[[a], [b, hole], [loop]], shaped=[(g, shaped)], common=(p, q))
    m = fill.to_mask(g)
    ref = np.zeros(g.shape, bool)
    for polys, rule in (([a], "evenodd"), ([b, hole], "evenodd")):
        ref |= rasterize([g.to_pixels(x) for x in polys], g.shape, rule=rule)
    ref |= rasterize([g.to_pixels(a + [0, 10])], g.shape)
    ref |= shaped
    both = g.rasterize(p.regions) & g.rasterize(q.regions)
    ref |= both
    assert m.dtype == bool and m.shape == g.shape and np.array_equal(m, ref)
    # brute-force cross-checks of the pieces: inside a, inside b, in b's hole, in the
    # twice-wound loop, in the shaped box, in the common part, in p only, in q only
    assert m[3, 3] and m[2, 11] and not m[3, 12] and m[13, 3] and m[16, 22] and m[6, 25]
    assert not m[2, 21] and not m[8, 28]
    # nothing of an empty fill, and without common only flowed + shaped
    assert not PlaneFill().to_mask(g).any()
    fill.common = None
    assert not fill.to_mask(g)[6, 25] and fill.to_mask(g)[16, 22]


def test_to_mask_hole_and_common_pixels():
    g = Grid(np.array([0.0, 0.0]), np.array([1.0, 1.0]), (10, 20))
    b = np.array([[1.0, 1.0], [9.0, 1.0], [9.0, 9.0], [1.0, 9.0]]) - 0.5
    hole = np.array([[3.0, 3.0], [3.0, 7.0], [7.0, 7.0], [7.0, 3.0]]) - 0.5
    m = PlaneFill(flowed=[[b, hole]]).to_mask(g)
    assert m[2, 2] and not m[4, 4] and m.sum() == 8 * 8 - 4 * 4
    twice = np.vstack([b, b])
    assert PlaneFill(flowed=[[twice]]).to_mask(g).sum() == 64  # even-odd would empty it


def test_common_mask_uses_the_planes_own_masks_on_their_fixed_grid():
    """On the planes' fixed grid their own masks (their regions are not even made); on any
    other grid, or when either has no mask, their regions rasterised."""
    g = Grid(np.array([0.0, 0.0]), np.array([1.0, 1.0]), (12, 12))
    m0 = np.zeros(g.shape, bool)
    m0[2:8, 2:8] = True
    m1 = np.zeros(g.shape, bool)
    m1[5:10, 4:11] = True

    def never():
        raise AssertionError("regions made although the masks are on this grid")

    p, q = Plane(0.0, never, m0), Plane(1.0, never, m1)
    assert np.array_equal(PlaneFill(common=(p, q)).common_mask(g), m0 & m1)
    assert np.array_equal(PlaneFill(common=(p, q)).to_mask(g), m0 & m1)
    # a different grid: the regions, rasterised there
    r0 = Region(np.array([[2.0, 2.0], [7.0, 2.0], [7.0, 7.0], [2.0, 7.0]]))
    r1 = Region(np.array([[4.0, 5.0], [10.0, 5.0], [10.0, 9.0], [4.0, 9.0]]))
    h = Grid(np.array([0.0, 0.0]), np.array([0.5, 0.5]), (24, 24))
    for pm, qm in ((m0, m1), (None, m1), (m0, None), (None, None)):
        p, q = Plane(0.0, [r0], pm), Plane(1.0, [r1], qm)
        exp = h.rasterize([r0]) & h.rasterize([r1])
        assert exp.sum() == (2 * 3 + 1) * (2 * 2 + 1) or exp.any()
        assert np.array_equal(PlaneFill(common=(p, q)).common_mask(h), exp)
        if pm is None or qm is None:  # and on g itself: rasterised regions, not a mask
            exp_g = g.rasterize([r0]) & g.rasterize([r1])
            assert np.array_equal(PlaneFill(common=(p, q)).common_mask(g), exp_g)
    # brute force: the rasterised common part is the pixel centres inside both squares
    yy, xx = np.mgrid[:24, :24] * 0.5
    inside = (xx > 4) & (xx < 7) & (yy > 5) & (yy < 7)
    assert np.array_equal(PlaneFill(common=(Plane(0, [r0]), Plane(1, [r1]))).common_mask(h)[inside], inside[inside])


def test_drawn_planes_masks_are_left_unchanged():
    a, b = [_disc(0, 0, 5), _disc(25, 0, 4)], [_disc(3, 1, 5), _disc(22, -3, 3), _disc(30, 3, 3)]
    planes = [_on_grid(0.0, a), _on_grid(4.0, b), _on_grid(8.0, a)]
    before = [p.mask.copy() for p in planes]
    for method in (Method.ROTATIONAL, Method.SDF):
        fills = interpolate_stack(planes, [[2.0], [6.0]], grid=GRID, method=method)
        for f in sum(fills, []):
            f.to_mask(GRID)
    assert all(np.array_equal(p.mask, m) for p, m in zip(planes, before))


# ------------------------------------------------------------------ caches
def _engine(planes, targets, grid=None, method=Method.ROTATIONAL, order=3):
    z = [p.position for p in planes]
    ts = [[(s - z[g]) / (z[g + 1] - z[g]) for s in pos] for g, pos in enumerate(targets)]
    return _Stack(planes, list(range(len(planes))), ts, method, Correspondence.SHIFT, 0.5, grid, order,
                  StackReport())


def test_caches_are_swept_behind_the_sweep_and_each_distance_is_computed_once(monkeypatch):
    """Fixed grid, SDF: after gap g only planes g, g + 1 (and g + 2, order 3) keep their
    signed distance; each plane's is computed once. Rotational: after gap g the flows of
    gaps g and g + 1 are kept (order 3: the next gap's was needed for the chain), each computed once."""
    calls = []
    real = stack_mod.signed_distance

    def counting(m, spacing):
        calls.append(m.sum())
        return real(m, spacing)

    monkeypatch.setattr(stack_mod, "signed_distance", counting)
    regs = [[_disc(0, 0, 4 + (k % 3))] for k in range(6)]
    planes = [_on_grid(2.0 * k, r) for k, r in enumerate(regs)]
    targets = [[2.0 * k + 1] for k in range(5)]
    for order in (1, 3):
        calls.clear()
        e = _engine(planes, targets, GRID, Method.SDF, order)
        assert e.sweep is True and e.checker is None and e.parent is None
        for g in range(5):
            e.fill_gap(g)
            want = {g, g + 1} | ({g + 2} if order == 3 and g + 2 < 6 else set()) | ({g - 1} if order == 3 and g else set())
            assert set(e._sdf) == want - {g - 1}
        assert len(calls) == 6
    calls.clear()
    flows = []
    real_regions = stack_mod.region_arcs

    def counting_arcs(a, b, **kw):
        flows.append(1)
        return real_regions(a, b, **kw)

    monkeypatch.setattr(stack_mod, "region_arcs", counting_arcs)
    planes = [Plane(2.0 * k, [_disc(k, 0, 4 + (k % 3))]) for k in range(6)]
    e = _engine(planes, targets)
    for g in range(5):
        e.fill_gap(g)
        assert set(e._flows) == {(k, k + 1) for k in ((g, g + 1) if g + 1 < 5 else (g - 1, g))}
        assert all(v is not None for v in e._flows.values())
    assert len(flows) == 5


# ------------------------------------------------------------------ self-check
def _ellipse(cx, cy, a, b, phi, n=96):
    s = np.linspace(0, 2 * np.pi, n, endpoint=False)
    x, y = a * np.cos(s), b * np.sin(s)
    c, d = np.cos(phi), np.sin(phi)
    return Region(np.c_[cx + c * x - d * y, cy + d * x + c * y])


def _checked_stack(fixed):
    g = Grid(np.zeros(2), np.array([1.0, 1.0]), (90, 90))
    regs = [[_ellipse(40 + 3 * k, 45 - 2 * k, 9 + k, 4 + 0.3 * k, 0.25 * k)] for k in range(6)]
    regs[3] = [_disc(45, 40, 9), _disc(45, 55, 4)]  # a plane where flows and blends disagree
    planes = [Plane(3.0 * k, r, g.rasterize(r) if fixed else None) for k, r in enumerate(regs)]
    return g, planes, [[3.0 * k + 1.0, 3.0 * k + 2.0] for k in range(5)]


def _masks(fills, g):
    return [[f.to_mask(g) if all(h is g for h, _ in f.shaped) else _fill_mask(f, g) for f in fs] for fs in fills]


def _fill_mask(f, g):
    yy, xx = np.mgrid[: g.shape[0], : g.shape[1]]
    geom = _fill_geometry(f)
    return shapely.contains_xy(geom, g.origin[0] + xx * g.spacing[1], g.origin[1] + yy * g.spacing[0])


def test_self_check_chooses_with_the_documented_margin_and_floor_and_only_at_order_3():
    g, planes, targets = _checked_stack(True)
    plain = _masks(interpolate_stack(planes, targets, grid=g), g)
    dflt = _masks(interpolate_stack(planes, targets, grid=g, check="gap"), g)
    expl = _masks(interpolate_stack(planes, targets, grid=g, check="gap", margin=0.0, floor=0.7,
                                    candidates=[(Method.ROTATIONAL, 3), (Method.ROTATIONAL, 1), (Method.SDF, 3)]), g)
    eq = lambda a, b: all(np.array_equal(x, y) for xs, ys in zip(a, b) for x, y in zip(xs, ys))  # noqa: E731
    assert eq(dflt, expl) and not eq(dflt, plain)  # it chose another candidate somewhere
    # a margin no candidate can beat, or a floor no plane reaches: the first candidate
    assert eq(_masks(interpolate_stack(planes, targets, grid=g, check="gap", margin=1.0), g), plain)
    assert eq(_masks(interpolate_stack(planes, targets, grid=g, check="gap", floor=1.01), g), plain)
    # order 1: no self-check
    o1 = _masks(interpolate_stack(planes, targets, grid=g, order=1), g)
    assert eq(_masks(interpolate_stack(planes, targets, grid=g, order=1, check="gap"), g), o1)
    assert eq(_masks(interpolate_stack(planes, targets, grid=g, order=1, check="gap", candidates=[(Method.SDF, 3)]),
                     g), o1)
    assert not eq(_masks(interpolate_stack(planes, targets, grid=g, check="gap", candidates=[(Method.SDF, 3)]), g),
                  plain)
    with pytest.raises(ValueError, match="check must be"):
        interpolate_stack(planes, targets, grid=g, check="plane")


@pytest.mark.parametrize("per", ["gap", "structure"])
@pytest.mark.parametrize("fixed", [True, False])
def test_self_check_with_one_candidate_is_that_candidates_plain_fill(per, fixed):
    """One candidate: the checked fill is the candidate's own fill, exactly (the
    sub-stacks of the check share the caches of the whole stack and must not leave
    anything in them that the fill would use otherwise: their coarser contour step)."""
    g, planes, targets = _checked_stack(fixed)
    grid = g if fixed else None
    for (m, o) in [(Method.ROTATIONAL, 3), (Method.SDF, 3)]:
        plain = interpolate_stack(planes, targets, grid=grid, method=m, order=o)
        rep = StackReport()
        checked = interpolate_stack(planes, targets, grid=grid, method=m, order=o, check=per, candidates=[(m, o)],
                                    report=rep)
        for a, b in zip(sum(plain, []), sum(checked, [])):
            _same(a, b)
        assert rep.gaps == 5  # the sub-stacks report elsewhere


def test_self_check_computes_each_distance_and_each_flow_once(monkeypatch):
    """Fixed grid, check per gap: the six planes' signed distances once each, the flows of
    the 5 gaps and of the 4 gaps bridging a left-out plane once each (the caches are
    shared with the sub-stacks and swept only behind what the check still needs)."""
    calls, arcs = [], []
    real_sd, real_ra = stack_mod.signed_distance, stack_mod.region_arcs
    monkeypatch.setattr(stack_mod, "signed_distance", lambda m, s: calls.append(1) or real_sd(m, s))
    monkeypatch.setattr(stack_mod, "region_arcs", lambda a, b, **kw: arcs.append(1) or real_ra(a, b, **kw))
    g, planes, targets = _checked_stack(True)
    interpolate_stack(planes, targets, grid=g, check="gap")
    assert (len(calls), len(arcs)) == (6, 9)
    # the sweep: after gap g the check needs planes from g - 1 on (the next gap scores plane
    # g + 1 from g - 1 .. g + 3), the caches keep from g - 2 (distances) and from the gaps
    # starting at g - 3 (flows) on, nothing behind
    from rotflow_cli.geometry.selfcheck import SelfCheck

    for fixed in (True, False):
        calls.clear()
        arcs.clear()
        g, planes, targets = _checked_stack(fixed)
        e = _engine(planes, targets, g if fixed else None)
        e.checker = SelfCheck(e, "gap", None, 0.0, 0.7)
        for k in range(5):
            e.fill_gap(k)
            assert all(j >= k - 2 for j in e._sdf) and all(j[0] >= k - 3 for j in e._flows)
            assert all(v is not None for v in e._flows.values())
        assert len(arcs) == 9 and (len(calls) == 6 or not fixed)  # local grids: no cache


# ------------------------------------------------------------------ one-sided groups
@pytest.mark.parametrize("order", [1, 3])
def test_a_region_that_starts_or_ends_between_the_planes_grows_from_its_medial_axis(order):
    """A disc B drawn on one plane only, far from the structure's other region (a group
    with an empty side, on its own local grid): it shrinks towards its centre and vanishes
    at the other plane: at t its pixels are those deeper than (1 - t) (or t) times its
    depth (scipy's distance transform as the oracle), growing with t, inside B."""
    a, b = _disc(0, 0, 5), _disc(40, 0, 6)
    for regs0, regs1, grows in (([a], [a, b], True), ([a, b], [a], False)):
        rep = StackReport()
        ts = [0.2, 0.5, 0.8]
        (fills,) = interpolate_stack([Plane(0.0, regs0), Plane(5.0, regs1)], [[5 * t for t in ts]], order=order,
                                     report=rep)
        assert (rep.flow_groups, rep.fallback_groups) == (1, 1)
        sizes = []
        for f, t in zip(fills, ts):
            assert len(f.flowed) == 1 and len(f.shaped) == 1
            g, m = f.shaped[0]
            mb = g.rasterize([b])
            depth = ndimage.distance_transform_edt(mb, sampling=g.spacing)
            share = t if grows else 1 - t
            # d1 - (1 - t) max depth < 0, with d1 = outside - inside distance
            d1 = ndimage.distance_transform_edt(~mb, sampling=g.spacing) - depth
            ref = d1 + (1 - share) * depth.max() < 0
            assert np.array_equal(m, ref) and m.any() and not (m & ~mb).any()
            sizes.append(m.sum())
        assert sizes == sorted(sizes, reverse=not grows) and sizes[0] != sizes[-1]


@pytest.mark.parametrize("order", [1, 3])
def test_a_shape_based_group_takes_nothing_from_a_region_beside_it(order, blend_merges):
    """A structure that splits and merges again (shape-based on its local grid) 3 mm from
    a disc that flows: the group's blend lies within its own regions on the two planes (a
    linear signed-distance blend, and the cubic one limited to the two planes' range,
    stays in their union), not the neighbour's; and on its local grid the group stands
    alone: without the disc (also on the neighbouring drawn planes, whose regions chained
    with the group give the cubic terms) its fill is the same, pixel for pixel."""
    regs = [[_disc(0, 0, 1.5)], [_disc(-2.5, 0, 2.2), _disc(2.5, 0, 2.2)], [_disc(0, 0, 4)]]
    near = [_disc(8, 0, 2.5), _disc(8, 0.5, 2.5), _disc(8, 1, 2.5)]
    targets = [[0.5, 1.0, 1.5], [2.5, 3.0, 3.5]]
    rep = StackReport()
    fills = interpolate_stack([Plane(2.0 * k, r + [n]) for k, (r, n) in enumerate(zip(regs, near))], targets,
                              order=order, report=rep)
    assert (rep.flow_groups, rep.fallback_groups) == (2, 2)
    alone = interpolate_stack([Plane(2.0 * k, r) for k, r in enumerate(regs)], targets, order=order)
    for gap, (fs, fa) in enumerate(zip(fills, alone)):
        for f, f_alone in zip(fs, fa):
            (g, m), = f.shaped
            allowed = g.rasterize(regs[gap]) | g.rasterize(regs[gap + 1])
            assert m.any() and not (m & ~allowed).any()
            assert not (m & g.rasterize([_disc(8, 0.5, 3.1)])).any()
            (ga, ma), = f_alone.shaped
            assert np.array_equal(ga.origin, g.origin) and np.array_equal(ma, m)


def _rect(x0, y0, x1, y1):
    return Region(np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float))


@pytest.mark.parametrize("shapes", ["rects", "discs"])
def test_local_grid_fallback_is_the_fixed_grids_on_the_same_lattice(shapes, blend_merges):
    """A split (shape-based) structure whose region corners lie on the fixed grid's
    lattice: the polygon path's local grid (pixel ``step``, a margin round the group) has
    the same pixel centres, and its blend is the label path's, pixel for pixel (the
    local grid leaves room round the regions: their distances are those of the whole
    plane). Edges through pixel centres included."""
    if shapes == "rects":
        p0, p1 = [_rect(0, 0, 10, 6)], [_rect(-2, 1, 3.5, 5), _rect(6, 0.5, 12, 7)]
    else:
        p0, p1 = [_disc(4, 3, 5)], [_disc(0, 3, 2.5), _disc(8, 3, 3)]
    ts = [0.25, 0.5, 0.75]
    for order in (1, 3):
        (pf,) = interpolate_stack([Plane(0.0, p0), Plane(4.0, p1)], [[4 * t for t in ts]], order=order)
        (ff,) = interpolate_stack([_on_grid(0.0, p0), _on_grid(4.0, p1)], [[4 * t for t in ts]], grid=GRID,
                                  order=order)
        for a, b in zip(pf, ff):
            (g, m), = a.shaped
            (h, n), = b.shaped
            off = (g.origin - h.origin)[::-1] / 0.5
            assert np.array_equal(off, np.round(off)) and np.array_equal(g.spacing, h.spacing)
            r0, c0 = off.astype(int)
            sub = n[r0 : r0 + m.shape[0], c0 : c0 + m.shape[1]]
            assert sub.shape == m.shape and n.sum() == sub.sum() and m.any()
            assert np.array_equal(sub, m)


def test_flows_use_the_given_correspondence_and_step():
    """Two planes, order 1: each fill's flowed boundaries are the arcs of
    ``region_arcs(a, b, correspondence, step)`` at the fill's t, whichever correspondence
    and contour step are given (the settings give different flows)."""
    from rotflow_cli.geometry.interpolate import region_arcs

    a = _ellipse(0, 0, 9, 4, 0.0)
    b = Region(np.array([[-6, -5], [7, -4], [9, 3], [0, 6], [-5, 4]], float))
    ts = [0.25, 0.5]
    seen = []
    for corr in (Correspondence.SHIFT, Correspondence.DP):
        for step in (0.5, 1.25):
            (fills,) = interpolate_stack([Plane(0.0, [a]), Plane(4.0, [b])], [[4 * t for t in ts]], order=1,
                                         correspondence=corr, step=step)
            arcs = region_arcs(a, b, correspondence=corr, step=step)
            for f, t in zip(fills, ts):
                (polys,) = f.flowed
                assert len(polys) == len(arcs) and all(np.array_equal(p, arc.at(t)) for p, arc in zip(polys, arcs))
            seen.append(fills[0].flowed[0][0])
    # (SHIFT, 0.5), (SHIFT, 1.25) and (DP, 0.5) give three different flows
    same = [[x.shape == y.shape and np.allclose(x, y) for y in seen[:3]] for x in seen[:3]]
    assert same == [[True, False, False], [False, True, False], [False, False, True]]


def test_the_cubic_terms_of_a_group_come_from_the_regions_chained_with_it(blend_merges):
    """Order 3, local grids: a disc that splits (gap 1) after a plane where a small disc R
    ends, beside the disc's predecessor (gap 0), R's projection under the split's right
    part. The split's cubic term at plane 1 comes from the region matched with it on
    plane 0, not from R: its fill is the same with R and without it."""
    a = _disc(0, 0, 3)
    split = [_disc(-3, 0, 2.5), _disc(4, 0, 2.5)]
    r = _disc(6.5, 0, 1.5)
    targets = [[0.5, 1.0, 1.5], [2.5, 3.0, 3.5]]
    with_r = interpolate_stack([Plane(0.0, [a, r]), Plane(2.0, [a]), Plane(4.0, split)], targets, order=3)
    without = interpolate_stack([Plane(0.0, [a]), Plane(2.0, [a]), Plane(4.0, split)], targets, order=3)
    for f, h in zip(with_r[1], without[1]):
        (gf, mf), = f.shaped
        (gh, mh), = h.shaped
        assert np.array_equal(gf.origin, gh.origin) and mf.any() and np.array_equal(mf, mh)
    # and the cubic term is there: order 1 differs
    o1 = interpolate_stack([Plane(0.0, [a]), Plane(2.0, [a]), Plane(4.0, split)], targets, order=1)
    assert any(not np.array_equal(f.shaped[0][1], h.shaped[0][1]) for f, h in zip(o1[1], without[1]))


def test_merge_times_retime_only_groups_that_merge_or_split(monkeypatch):
    """``MERGE_POWER`` (issue 25.2, off: it did not gain, RESULTS.md): a group whose one side
    has one region and the other several has its blend's t run faster towards the one."""
    from rotflow_cli.geometry.topology import Group

    ts = [0.25, 0.5]
    merge, split, pair = Group([0, 1], [0]), Group([0], [0, 1]), Group([0], [0])
    assert stack_mod.MERGE_POWER is None
    assert stack_mod._merge_times(merge, ts) == ts
    monkeypatch.setattr(stack_mod, "MERGE_POWER", 0.5)
    assert stack_mod._merge_times(merge, ts) == pytest.approx([0.5, 0.5**0.5])
    assert stack_mod._merge_times(split, ts) == pytest.approx([1 - 0.75**0.5, 1 - 0.5**0.5])
    assert stack_mod._merge_times(pair, ts) == ts
    assert stack_mod._merge_times(Group([0, 1], [0, 1]), ts) == ts
    assert stack_mod._merge_times(Group([0], []), ts) == ts
