"""The stack engine's shape-based blend (geometry/stack.py: ``_Stack._blend`` and the
neighbours ``_Stack._chained`` gives it), against independent oracles.

The oracle of a gap (planes ``g``, ``g + 1``) is written out here: signed distances from
scipy's ``distance_transform_edt`` (``sampling`` = the grid's spacing, negative inside, as
``interpolate.signed_distance``), a cubic Hermite in the planes' *positions* (scipy's
``CubicHermiteSpline``) whose tangent at a drawn plane is the slope there of the parabola
through that plane and its two drawn neighbours (``np.polyfit``; uneven positions), or the
secant where the chain ends (a structure's end, a plane drawn empty, a neighbouring gap more
than ``CHAIN_RATIO`` = 2 times as long or as short); clipped to the two planes' range when a
neighbour is there (what both planes have stays, what neither has stays out); zero level.
With no neighbour (order 1) it is the linear blend ``(1 - t) d0 + t d1 < 0``.

On a local grid (contours, ``grid=None``) each group of regions stands alone and its
neighbours are the regions of the neighbouring planes that overlap it (shapely), not the
whole planes.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import shapely
from scipy import ndimage
from scipy.interpolate import CubicHermiteSpline

from rotflow_cli.geometry.contours import Region
from rotflow_cli.geometry.correspondence import Correspondence
from rotflow_cli.geometry.interpolate import Method
from rotflow_cli.geometry.stack import Grid, Plane, StackReport, _Stack, interpolate_stack

STEP = 0.5  # interpolate_stack's default: the pixel of local grids
RATIO = 2.0  # CHAIN_RATIO as documented
TS = (0.25, 0.6)


def _ellipse(cx, cy, rx, ry=None, angle=0.0, n=90):
    ry = rx if ry is None else ry
    p = np.linspace(0, 2 * np.pi, n, endpoint=False)
    x, y = rx * np.cos(p), ry * np.sin(p)
    c, s = np.cos(angle), np.sin(angle)
    return Region(np.column_stack([cx + c * x - s * y, cy + s * x + c * y]))


def _sdf(mask, spacing):
    m = np.asarray(mask, dtype=bool)
    assert m.any() and not m.all()
    return ndimage.distance_transform_edt(~m, sampling=spacing) - ndimage.distance_transform_edt(m, sampling=spacing)


def _slope(zs, ds, at):
    """Slope at ``at`` of the parabola through three (position, value) pairs, per pixel."""
    coef = np.polyfit(np.asarray(zs, dtype=float) - at, np.stack([d.ravel() for d in ds]), 2)
    return coef[1].reshape(ds[0].shape)


def _reference(z0, z1, d0, d1, ts, prev=None, nxt=None, clip=True):
    """The oracle blend at ``ts``: ``prev`` = (position, sdf) of the plane before, ``nxt`` the
    one after (None: the chain ends there)."""
    sec = (d1 - d0) / (z1 - z0)
    m0 = sec if prev is None else _slope([prev[0], z0, z1], [prev[1], d0, d1], z0)
    m1 = sec if nxt is None else _slope([z0, z1, nxt[0]], [d0, d1, nxt[1]], z1)
    spline = CubicHermiteSpline([z0, z1], np.stack([d0, d1]), np.stack([m0, m1]))
    out = []
    for t in ts:
        v = spline(z0 + t * (z1 - z0))
        if clip and (prev is not None or nxt is not None):
            v = np.clip(v, np.minimum(d0, d1), np.maximum(d0, d1))
        out.append(v)
    return out


def _assert_level(mask, ref, tol=1e-9):
    """``mask`` is ``ref < 0`` wherever ``ref`` is not within rounding of 0."""
    sure = np.abs(ref) > tol
    assert sure.mean() > 0.99
    bad = (mask != (ref < 0)) & sure
    assert not bad.any(), f"{int(bad.sum())} pixels differ from the oracle"


def _comparable(z, g, other):
    if other < 0 or other + 1 >= len(z):
        return False
    r = (z[other + 1] - z[other]) / (z[g + 1] - z[g])
    return 1 / RATIO <= r <= RATIO


# Uneven positions, not starting at 0: gaps 3, 4.5, 3.5, 1.5, 3, 2.5. The gap of 1.5 is
# more than 2 times shorter than the one before (no chain there) and exactly 2 times
# shorter than the one after (chained); the last plane is drawn empty.
Z = [10.0, 13.0, 17.5, 21.0, 22.5, 25.5, 28.0]


def _regions(k):
    if k == len(Z) - 1:
        return []
    return [_ellipse(22 + 2.5 * k, 24 + 0.4 * k * k, 7 + 1.4 * k, 4.5 + 0.2 * k * k, 0.3 * k * k)]


def _targets(z, skip=()):
    return [[] if g in skip else [z[g] + t * (z[g + 1] - z[g]) for t in TS] for g in range(len(z) - 1)]


# ----------------------------------------------------------------- fixed grid, whole planes
@pytest.mark.parametrize("order", [1, 3])
def test_whole_plane_blend_matches_the_hermite_oracle(order):
    """Label images: each gap's blend of the whole planes on the fixed (anisotropic) grid
    is the oracle's, neighbours taken where the chain goes on."""
    grid = Grid(np.zeros(2), np.array([0.8, 1.1]), (62, 60))
    planes = [Plane(z, _regions(k), grid.rasterize(_regions(k))) for k, z in enumerate(Z)]
    fills = interpolate_stack(planes, _targets(Z, skip={len(Z) - 2}), method=Method.SDF, grid=grid, order=order)
    d = [_sdf(p.mask, grid.spacing) if p.mask.any() else None for p in planes]
    cubic_moved = 0
    for g in range(len(Z) - 2):
        prev = nxt = None
        if order == 3 and _comparable(Z, g, g - 1) and d[g - 1] is not None:
            prev = (Z[g - 1], d[g - 1])
        if order == 3 and _comparable(Z, g, g + 1) and d[g + 2] is not None:
            nxt = (Z[g + 2], d[g + 2])
        refs = _reference(Z[g], Z[g + 1], d[g], d[g + 1], TS, prev, nxt)
        lin = _reference(Z[g], Z[g + 1], d[g], d[g + 1], TS)
        for fill, ref, ln in zip(fills[g], refs, lin):
            ((gr, m),) = fill.shaped
            assert gr is grid and not fill.flowed
            _assert_level(m, ref)
            cubic_moved += int(((ref < 0) != (ln < 0)).sum())
    assert (cubic_moved > 50) == (order == 3)  # the stack terms do move the zero level


def test_a_plane_empty_on_the_grid_leaves_nothing_between():
    """Whole-plane blend with a plane whose regions lie off the fixed grid (drawn, so not a
    vanishing end, but empty there): nothing in between, at either end and either order,
    and without numpy's invalid-value warnings (a full plane against an empty one is
    inf - inf)."""
    grid = Grid(np.zeros(2), np.array([1.0, 1.0]), (30, 30))
    disc, off = [_ellipse(15, 15, 6)], [_ellipse(200, 200, 5)]
    full = [Region(np.array([[-5.0, -5.0], [40.0, -5.0], [40.0, 40.0], [-5.0, 40.0]]))]
    assert grid.rasterize(full).all()
    for regs in ([off, disc, disc, disc], [disc, disc, off, disc], [full, off], [off, full]):
        planes = [Plane(3.0 * k + 1.0, r) for k, r in enumerate(regs)]
        for order in (1, 3):
            with warnings.catch_warnings():
                warnings.simplefilter("error", RuntimeWarning)
                fills = interpolate_stack(planes, _targets([p.position for p in planes]),
                                          method=Method.SDF, grid=grid, order=order)
            empty_gaps = [g for g in range(len(regs) - 1) if regs[g] is off or regs[g + 1] is off]
            for g in empty_gaps:
                for fill in fills[g]:
                    ((_, m),) = fill.shaped
                    assert not m.any()
            for other in [g for g in range(len(regs) - 1) if g not in empty_gaps]:
                assert fills[other][0].shaped[0][1].sum() > 50  # between two drawn discs: filled


# ---------------------------------------------------------------- local grids (contours)
def _groups(r0, r1):
    """Overlap groups of two planes' regions (index lists), both sides non-empty."""
    p0 = [shapely.Polygon(r.outer) for r in r0]
    p1 = [shapely.Polygon(r.outer) for r in r1]
    parent = list(range(len(p0) + len(p1)))

    def find(a):
        while parent[a] != a:
            a = parent[a]
        return a

    for i, a in enumerate(p0):
        for j, b in enumerate(p1):
            if a.intersection(b).area > 0:
                parent[find(i)] = find(len(p0) + j)
    out = {}
    for i in range(len(p0) + len(p1)):
        out.setdefault(find(i), ([], []))[i >= len(p0)].append(i if i < len(p0) else i - len(p0))
    return [grp for grp in out.values() if grp[0] and grp[1]]


def _touching(regs, mine):
    """The regions of ``regs`` overlapping any of ``mine``."""
    return [r for r in regs if any(shapely.Polygon(r.outer).intersection(shapely.Polygon(m.outer)).area > 0 for m in mine)]


def _check_local(stack, z, fills, gaps, order):
    """Every two-sided group of each gap in ``gaps``: its shaped mask on its local grid is
    the oracle's, with the overlapping regions of the neighbouring planes as neighbours."""
    moved = 0
    for g in gaps:
        groups = _groups(stack[g], stack[g + 1])
        assert len(fills[g][0].shaped) >= len(groups)
        for first, second in groups:
            a, b = [stack[g][i] for i in first], [stack[g + 1][j] for j in second]
            want = Grid.around(a + b, STEP, margin=4 * STEP + 2.0)
            (k,) = [k for k, (gr, _) in enumerate(fills[g][0].shaped)
                    if gr.shape == want.shape and np.allclose(gr.origin, want.origin)]
            local = fills[g][0].shaped[k][0]
            assert np.allclose(local.spacing, STEP)
            d0, d1 = _sdf(local.rasterize(a), local.spacing), _sdf(local.rasterize(b), local.spacing)
            ends = []
            for other, near, plane in ((g - 1, a, g - 1), (g + 1, b, g + 2)):
                nb = None
                if order == 3 and _comparable(z, g, other) and stack[plane]:
                    m = local.rasterize(_touching(stack[plane], near))
                    nb = (z[plane], _sdf(m, local.spacing)) if m.any() else None
                ends.append(nb)
            refs = _reference(z[g], z[g + 1], d0, d1, TS, *ends)
            lin = _reference(z[g], z[g + 1], d0, d1, TS)
            for fill, ref, ln in zip(fills[g], refs, lin):
                _assert_level(fill.shaped[k][1], ref)
                moved += int(((ref < 0) != (ln < 0)).sum())
    return moved


@pytest.mark.parametrize("order", [1, 3])
def test_local_blend_of_single_regions_matches_the_oracle(order):
    """Contours: one region per plane, each gap blended on its own local grid (0.5 mm
    pixels), neighbours as on the fixed grid."""
    stack = [_regions(k) for k in range(len(Z))]
    planes = [Plane(z, r) for z, r in zip(Z, stack)]
    fills = interpolate_stack(planes, _targets(Z, skip={len(Z) - 2}), method=Method.SDF, order=order)
    moved = _check_local(stack, Z, fills, range(len(Z) - 2), order)
    assert (moved > 100) == (order == 3)


def _disc(cx, cy, r):
    return _ellipse(cx, cy, r)


# A merge before the gap (1, 2), a split after it, and a region that ends after plane 0
# inside the ring between the gap's two planes (it is no neighbour of the group).
MERGE_SPLIT = [
    [_disc(35, 40, 4), _disc(47, 40, 4), _disc(41, 49.5, 1.5)],
    [_ellipse(41, 40, 7, 6.5)],
    [_disc(43, 41, 11)],
    [_disc(37, 41, 5), _disc(49, 41, 5)],
]
# Two regions that merge in the gap (1, 2), each continuing one region of plane 0; and a
# region born on plane 1 that ends after plane 2 (no neighbour at either end).
BRANCHES = [
    [_disc(35, 41, 4), _disc(49, 39, 4)],
    [_disc(36, 40, 5), _disc(48, 40, 5), _disc(70, 40, 4)],
    [_ellipse(42, 40, 11, 9), _disc(72, 42, 5)],
    [_disc(42, 41, 9)],
]


@pytest.mark.parametrize("stack", [MERGE_SPLIT, BRANCHES], ids=["merge_split", "branches"])
@pytest.mark.parametrize("order", [1, 3])
def test_local_blend_takes_the_regions_chained_with_the_group(stack, order):
    z = [10.0, 13.0, 17.5, 21.0]
    planes = [Plane(p, r) for p, r in zip(z, stack)]
    fills = interpolate_stack(planes, [[], [z[1] + t * 4.5 for t in TS], []], method=Method.SDF, order=order)
    moved = _check_local(stack, z, fills, [1], order)
    assert (moved > 20) == (order == 3)


# ------------------------------------------------------------------------------ the clip
@pytest.mark.parametrize("fixed", [True, False])
@pytest.mark.parametrize("grow", [True, False])
@pytest.mark.parametrize("end", ["prev", "next"])
def test_what_both_planes_have_stays_and_what_neither_has_stays_out(fixed, grow, end):
    """A structure that grows fast (or shrinks fast) and then stays: the gap between two
    equal drawn planes is that plane, whatever the neighbour on one side says (unclipped,
    its tangent would carry the growth on past the plane by about 3 mm)."""
    small, big = [_disc(30, 30, 3 if grow else 12)], [_disc(30, 30, 20 if grow else 5)]
    stack, z, g = [small, big, big], [0.0, 3.0, 9.0], 1
    if end == "next":
        stack, z, g = stack[::-1], [0.0, 6.0, 9.0], 0
    grid = Grid(np.zeros(2), np.array([1.0, 1.0]), (60, 60)) if fixed else None
    planes = [Plane(p, r, None if grid is None else grid.rasterize(r)) for p, r in zip(z, stack)]
    ts = [1 / 3, 0.5, 2 / 3]
    targets = [[], []]
    targets[g] = [z[g] + t * (z[g + 1] - z[g]) for t in ts]
    fills = interpolate_stack(planes, targets, method=Method.SDF, grid=grid)
    for fill in fills[g]:
        ((gr, m),) = fill.shaped
        assert np.array_equal(m, gr.rasterize(big))
    # the neighbour does pull: without the clip the oracle's zero level moves
    gr = fills[g][0].shaped[0][0]
    d = [_sdf(gr.rasterize(r), gr.spacing) for r in stack]
    nb = dict(prev=(z[0], d[0])) if end == "prev" else dict(nxt=(z[2], d[2]))
    t = 1 / 3 if end == "prev" else 2 / 3  # where the end's Hermite weight is largest
    unclipped = _reference(z[g], z[g + 1], d[g], d[g + 1], [t], clip=False, **nb)[0] < 0
    assert (unclipped ^ gr.rasterize(big)).sum() > 20


# ------------------------------------------------------------------------ the sdf cache
def test_sdf_cache_is_dropped_behind_the_sweep_without_changing_results():
    grid = Grid(np.zeros(2), np.array([0.8, 1.1]), (62, 60))
    planes = [Plane(z, _regions(k), grid.rasterize(_regions(k))) for k, z in enumerate(Z)]
    ts = [list(TS) for _ in range(len(Z) - 1)]

    def engine(sweep):
        return _Stack(planes, list(range(len(planes))), ts, Method.SDF, Correspondence.SHIFT, STEP, grid, 3,
                      StackReport(), sweep=sweep)

    swept, kept = engine(True), engine(False)
    for g in range(len(Z) - 1):
        a, b = swept.fill_gap(g), kept.fill_gap(g)
        fresh = engine(True).fill_gap(g)
        for fa, fb, fc in zip(a, b, fresh):
            ma, mb, mc = (np.logical_or.reduce([m for _, m in f.shaped]) for f in (fa, fb, fc))
            assert np.array_equal(ma, mb) and np.array_equal(ma, mc)
        assert all(k >= g for k in swept._sdf)  # the planes behind the sweep are gone
        if g < len(Z) - 2:
            assert g in swept._sdf  # and the gap's own first plane is kept
    assert set(kept._sdf) == set(range(len(Z) - 1))


# ------------------------------------------------------------------- order 1 stands alone
def test_order1_never_makes_the_neighbouring_planes_regions():
    """Order 1 fills a gap from its two planes alone: the regions of the planes around it
    (given as functions, made the first time the engine needs them) are never made."""
    made = []

    def lazy(k):
        def make():
            made.append(k)
            return _regions(k)
        return make

    planes = [Plane(z, lazy(k)) for k, z in enumerate(Z[:4])]
    targets = [[], [Z[1] + t * (Z[2] - Z[1]) for t in TS], []]
    for method in (Method.SDF, Method.ROTATIONAL):
        made.clear()
        fill, _ = interpolate_stack(planes, targets, method=method, order=1)[1]
        assert fill.shaped or fill.flowed
        assert set(made) <= {1, 2}
    # order 3 does look at them (the check above is not vacuous)
    planes = [Plane(z, lazy(k)) for k, z in enumerate(Z[:4])]
    made.clear()
    interpolate_stack(planes, targets, method=Method.SDF, order=3)
    assert {0, 3} <= set(made)


def test_candidate_orders_are_1_or_3():
    """As ``order``: a self-check candidate of order 2 was taken as cubic in some places
    (``order > 1``) and not in others; it is refused."""
    planes = [Plane(3.0 * k, _regions(k)) for k in range(3)]
    with pytest.raises(ValueError, match="candidate orders"):
        interpolate_stack(planes, [[1.0], [4.0]], check="gap", candidates=[(Method.SDF, 2)])
    ok = interpolate_stack(planes, [[1.0], [4.0]], check="gap", candidates=[(Method.SDF, 1), (Method.SDF, 3)])
    assert all(f.shaped for gap in ok for f in gap)
