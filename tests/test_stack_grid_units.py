"""Units of geometry/stack.py: the Grid (local grids, pixels, rasterisation, regions,
boxes), Plane, PlaneFill, the vanishing and the one-sided shape-based fallback, and the
partners of arcs across gaps, each against an independent oracle (shapely point tests
and areas, raster.rasterize with the pixel formula written out, distance_transform_edt
with sampling, brute-force depths)."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from scipy import ndimage
from scipy.spatial.distance import cdist

from rotflow_cli.geometry.contours import Region
from rotflow_cli.geometry.correspondence import Correspondence
from rotflow_cli.geometry.interpolate import Method, region_arcs
from rotflow_cli.geometry.planes import LOCAL_MAX_PX, Grid, PlaneFill
from rotflow_cli.geometry.raster import rasterize
from rotflow_cli.geometry.stack import Plane, _shape_based, interpolate_stack
from rotflow_cli.geometry.tangents import partner


def _ring(cx, cy, r, n=48, cw=False):
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    pts = np.column_stack([cx + r * np.cos(a), cy + r * np.sin(a)])
    return pts[::-1] if cw else pts


def _disc(cx, cy, r, n=48):
    return Region(_ring(cx, cy, r, n))


def _rect(x0, y0, x1, y1, cw=False):
    pts = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)
    return pts[::-1] if cw else pts


def _centres_mm(grid):
    """Pixel centres of ``grid`` in mm ``(x, y)``, as the Grid docstring places them."""
    r, c = np.mgrid[: grid.shape[0], : grid.shape[1]]
    return grid.origin[0] + c * grid.spacing[1], grid.origin[1] + r * grid.spacing[0]


def _shapely_mask(grid, regions):
    """Pixel centres inside the regions (shapely point tests, even-odd over regions)."""
    x, y = _centres_mm(grid)
    out = np.zeros(grid.shape, dtype=bool)
    for reg in regions:
        out ^= shapely.contains_xy(shapely.Polygon(reg.outer, reg.holes), x, y)
    return out


def _on_boundary(grid, regions, tol=1e-7):
    """Pixel centres on a boundary, where the half-open raster rule and shapely differ."""
    x, y = _centres_mm(grid)
    pts = shapely.points(x, y)
    out = np.zeros(grid.shape, dtype=bool)
    for reg in regions:
        for ring in [reg.outer, *reg.holes]:
            out |= shapely.distance(shapely.LinearRing(ring), pts) <= tol
    return out


def _same_as_shapely(mask, grid, regions):
    """``mask`` is the pixel centres inside ``regions``, wherever that is unambiguous."""
    on = _on_boundary(grid, regions)
    assert on.sum() <= 0.05 * max(mask.sum(), 1)
    return mask.shape == grid.shape and np.array_equal(mask & ~on, _shapely_mask(grid, regions) & ~on)


def _sd(mask, spacing):
    """Signed distance in mm (negative inside), straight from distance_transform_edt."""
    return ndimage.distance_transform_edt(~mask, sampling=spacing) - ndimage.distance_transform_edt(
        mask, sampling=spacing
    )


# ------------------------------------------------------------------ Grid.around


@pytest.mark.parametrize(
    "regions, step, margin",
    [
        ([_disc(1003.2, -245.0, 6.1), Region(_rect(1010.0, -251.3, 1017.9, -249.0))], 0.3, 1.7),
        ([Region(_rect(-80.4, 3.3, -61.0, 40.25))], 0.5, 3.0),  # taller than wide
        ([Region(_rect(7.1, 2000.0, 31.9, 2004.5)), _disc(20.0, 2010.0, 2.0)], 0.7, 0.0),
    ],
)
def test_around_covers_the_regions_with_the_margin_by_the_smallest_grid(regions, step, margin):
    g = Grid.around(regions, step, margin)
    pts = np.concatenate([r.outer for r in regions])
    lo, hi = pts.min(axis=0) - margin, pts.max(axis=0) + margin
    assert np.array_equal(g.spacing, [step, step])
    # pixel (0, 0) has its centre at the margin's corner; every boundary point lies on
    # the grid at least `margin` from its edges
    np.testing.assert_allclose(g.origin, lo, atol=1e-12)
    x, y = _centres_mm(g)
    px = g.to_pixels(pts)
    assert (px >= margin / step - 1e-9).all()
    assert (px[:, 0] <= g.shape[0] - 1 - margin / step + 1e-9).all()
    assert (px[:, 1] <= g.shape[1] - 1 - margin / step + 1e-9).all()
    assert x.max() >= hi[0] - 1e-9 and y.max() >= hi[1] - 1e-9
    # ... and no larger than that: one pixel fewer on either axis would not reach hi
    assert lo[0] + (g.shape[1] - 2) * step < hi[0] - 1e-9
    assert lo[1] + (g.shape[0] - 2) * step < hi[1] - 1e-9


def test_around_coarsens_a_grid_that_would_exceed_the_largest_side():
    regs = [Region(_rect(-500.0, 10.0, 1500.0, 400.0))]
    step, margin = 0.5, 2.0
    g = Grid.around(regs, step, margin)
    h = (2000.0 + 2 * margin) / LOCAL_MAX_PX
    np.testing.assert_allclose(g.spacing, [h, h])
    assert g.shape[1] == LOCAL_MAX_PX + 1  # the long side: 1500 pixels of h, both ends
    assert g.shape[0] == int(np.ceil((390.0 + 2 * margin) / h)) + 1
    x, y = _centres_mm(g)
    assert x.max() >= 1500.0 + margin - 1e-6 and y.max() >= 400.0 + margin - 1e-6


# ------------------------------------------------------------------ pixels, rasterize, regions


def test_to_pixels_is_row_col_of_the_documented_centres():
    g = Grid(np.array([-3.0, 7.5]), np.array([2.0, 0.5]), (9, 11))
    rng = np.random.default_rng(0)
    pts = rng.uniform(-20, 20, size=(25, 2))
    px = g.to_pixels(pts)
    assert px.shape == (25, 2)
    np.testing.assert_allclose(px[:, 0], (pts[:, 1] - 7.5) / 2.0)
    np.testing.assert_allclose(px[:, 1], (pts[:, 0] + 3.0) / 0.5)
    x, y = _centres_mm(g)
    back = g.to_pixels(np.column_stack([x.ravel(), y.ravel()]))
    r, c = np.mgrid[:9, :11]
    np.testing.assert_allclose(back, np.column_stack([r.ravel(), c.ravel()]), atol=1e-12)


def _holed():
    outer = _ring(12.3, 9.1, 7.7, 60)
    return [Region(outer, [_ring(12.9, 8.6, 3.1, 40, cw=True)]), Region(_rect(22.2, 1.3, 27.9, 17.05))]


def test_rasterize_is_the_pixel_centres_inside_the_regions():
    g = Grid(np.array([1.1, -0.35]), np.array([0.7, 0.45]), (45, 43))
    regs = _holed()
    m = g.rasterize(regs)
    assert m.dtype == bool
    assert _same_as_shapely(m, g, regs)
    # the same as raster.rasterize on the boundaries written in (row, col) by hand
    polys = [p for r in regs for p in [r.outer, *r.holes]]
    by_hand = [np.column_stack([(p[:, 1] + 0.35) / 0.7, (p[:, 0] - 1.1) / 0.45]) for p in polys]
    assert np.array_equal(m, rasterize(by_hand, g.shape))
    assert m.any() and not m.all()


def test_rasterize_of_no_regions_is_an_empty_boolean_mask():
    g = Grid(np.zeros(2), np.array([1.0, 2.0]), (4, 6))
    for regs in ([], ()):
        m = g.rasterize(regs)
        assert m.shape == (4, 6) and m.dtype == bool and not m.any()
        assert (~m).all()


@pytest.mark.parametrize("spacing", [(0.7, 1.3), (1.0, 1.0), (2.5, 0.4)])
def test_regions_round_trip_and_areas(spacing):
    g = Grid(np.array([5.5, -2.25]), np.array(spacing), (30, 34))
    r, c = np.mgrid[:30, :34]
    ring = ((r - 12) ** 2 + (c - 12) ** 2 <= 81) & ((r - 12) ** 2 + (c - 13) ** 2 > 12)
    block = (r >= 4) & (r <= 20) & (c >= 25) & (c <= 30)
    mask = ring | block
    regs = g.regions(mask)
    assert len(regs) == 2 and sum(len(x.holes) for x in regs) == 1
    # every pixel centre of the mask is inside the regions (mm), every other one outside
    assert np.array_equal(_shapely_mask(g, regs), mask)
    assert np.array_equal(g.rasterize(regs), mask)
    # area: the pixels' area less the corners the level-0.5 contours cut (<= 1/2 pixel
    # per boundary pixel), never more than the pixels' area
    area = sum(shapely.Polygon(x.outer, x.holes).area for x in regs)
    px_area = float(np.prod(spacing))
    edge = (mask & ~ndimage.binary_erosion(mask, border_value=0)).sum()
    assert mask.sum() * px_area - 0.5 * edge * px_area <= area <= mask.sum() * px_area
    # the regions lie inside the grid's extent (half a pixel round the centres at most)
    pts = np.concatenate([p for x in regs for p in [x.outer, *x.holes]])
    x, y = _centres_mm(g)
    assert pts[:, 0].min() >= x.min() - spacing[1] and pts[:, 0].max() <= x.max() + spacing[1]
    assert pts[:, 1].min() >= y.min() - spacing[0] and pts[:, 1].max() <= y.max() + spacing[0]


def test_regions_of_an_empty_mask():
    g = Grid(np.zeros(2), np.ones(2), (5, 5))
    assert g.regions(np.zeros((5, 5), bool)) == []


# ------------------------------------------------------------------ Grid.box


def _box_brute(grid, regions, m):
    """Pixel (r, c) is in the zone when some region's outer boundary, in pixels, spans
    rows [floor(min), ceil(max)] and columns likewise that, grown by m, hold it."""
    zone = np.zeros(grid.shape, dtype=bool)
    for reg in regions:
        px = grid.to_pixels(reg.outer)
        lo, hi = np.floor(px.min(axis=0)) - m, np.ceil(px.max(axis=0)) + m
        for r in range(grid.shape[0]):
            for c in range(grid.shape[1]):
                if lo[0] <= r <= hi[0] and lo[1] <= c <= hi[1]:
                    zone[r, c] = True
    return zone


_BOX_GRID = Grid(np.array([10.0, -5.0]), np.array([0.5, 2.0]), (40, 20))
_BOX_CASES = [
    [Region(_rect(20.3, 4.2, 24.9, 6.6))],  # inside
    [Region(_rect(11.3, -4.3, 15.1, -1.0))],  # near row 0 and column 0: clipped there
    [Region(_rect(44.0, 12.0, 60.0, 30.0))],  # past the last row and column
    [Region(_rect(0.0, 2.0, 8.0, 6.0))],  # left of the grid, ends before column 0
    [Region(_rect(20.0, -15.0, 24.0, -12.0))],  # above the grid, ends before row 0
    [Region(_rect(20.0, -15.0, 24.0, -12.0)), _disc(30.0, 5.0, 2.2), Region(_rect(0.0, 2.0, 8.0, 6.0))],
]


@pytest.mark.parametrize("case", range(len(_BOX_CASES)))
@pytest.mark.parametrize("m", [None, 0, 1, 3])
def test_box_is_the_grown_bounding_box_clipped_at_the_grid(case, m):
    regs = _BOX_CASES[case]
    got = _BOX_GRID.box(regs) if m is None else _BOX_GRID.box(regs, margin_px=m)
    assert got.shape == _BOX_GRID.shape and got.dtype == bool
    assert np.array_equal(got, _box_brute(_BOX_GRID, regs, 3 if m is None else m))


def test_box_holds_the_rasterised_regions():
    regs = [_disc(25.0, 10.0, 3.0), _disc(14.0, 40.0, 4.0)]
    g = Grid(np.array([10.0, -5.0]), np.array([0.5, 0.5]), (120, 80))
    assert not (g.rasterize(regs) & ~g.box(regs, margin_px=0)).any()


# ------------------------------------------------------------------ Plane


def test_plane_attributes_and_lazy_regions():
    calls = []
    regs = [_disc(5, 5, 2)]

    def make():
        calls.append(1)
        return regs

    m = np.zeros((4, 4), bool)
    m[1, 1] = True
    p = Plane(3, make, m)
    assert p.position == 3.0 and isinstance(p.position, float)
    assert p.mask is m
    assert not p.empty and not calls  # emptiness of a plane with a mask: from the mask
    assert p.regions is regs and p.regions is regs and len(calls) == 1
    q = Plane(np.float32(1.5), regs)
    assert q.position == 1.5 and type(q.position) is float and q.mask is None and q.regions is regs
    assert not q.empty and Plane(0, []).empty and Plane(0, [_disc(0, 0, 1)], np.zeros((3, 3), bool)).empty


def test_plane_raster_own_mask_only_on_the_fixed_grid():
    regs = [_disc(6.0, 4.0, 2.5)]
    fixed = Grid(np.zeros(2), np.array([1.0, 1.0]), (10, 12))
    other = Grid(np.array([1.0, 0.5]), np.array([0.25, 0.25]), (36, 44))
    own = np.zeros((10, 12), bool)
    own[2:7, 3:9] = True  # the plane's own mask (a label image), not its regions' raster
    p = Plane(0.0, regs, own)
    assert p.raster(fixed, True) is own
    # not the fixed grid: the regions on that grid
    assert _same_as_shapely(p.raster(other, False), other, regs)
    # the fixed grid without a mask: the regions rasterised
    assert _same_as_shapely(Plane(0.0, regs).raster(fixed, True), fixed, regs)
    assert _same_as_shapely(Plane(0.0, regs).raster(other, False), other, regs)


# ------------------------------------------------------------------ PlaneFill


def test_to_mask_unites_flows_by_positive_winding_shapes_and_common():
    g = Grid(np.array([0.0, 0.0]), np.array([0.5, 0.5]), (60, 60))
    twice = np.concatenate([_rect(2.2, 2.2, 8.3, 8.3)] * 2)  # a square traversed twice
    holed = [_rect(15.1, 2.1, 27.2, 12.3), _rect(18.2, 5.2, 22.1, 9.1, cw=True)]
    s1 = np.zeros(g.shape, bool)
    s1[40:45, 5:9] = True
    s2 = np.zeros(g.shape, bool)
    s2[50:52, 40:55] = True
    pm = np.zeros(g.shape, bool)
    pm[20:35, 20:40] = True
    qm = np.zeros(g.shape, bool)
    qm[25:38, 10:30] = True
    p, q = Plane(0.0, [], pm), Plane(1.0, [], qm)
    fill = PlaneFill(flowed=[[twice], holed], shaped=[(g, s1), (g, s2)], common=(p, q))
    want = (
        _shapely_mask(g, [Region(_rect(2.2, 2.2, 8.3, 8.3))])
        | _shapely_mask(g, [Region(holed[0], [holed[1]])])
        | s1
        | s2
        | (pm & qm)
    )
    got = fill.to_mask(g)
    assert got.dtype == bool and got.shape == g.shape
    assert np.array_equal(got, want)
    assert np.array_equal(PlaneFill().to_mask(g), np.zeros(g.shape, bool))
    assert PlaneFill().to_mask(g).dtype == bool
    # without common, only what was flowed and shaped
    assert np.array_equal(PlaneFill(flowed=[[twice]], shaped=[(g, s1)]).to_mask(g),
                          _shapely_mask(g, [Region(_rect(2.2, 2.2, 8.3, 8.3))]) | s1)


def test_common_mask_of_masks_on_their_grid_and_of_regions_elsewhere():
    fixed = Grid(np.array([0.0, 0.0]), np.array([1.0, 1.0]), (30, 30))
    r, c = np.mgrid[:30, :30]
    pm = (r - 12) ** 2 + (c - 12) ** 2 <= 49
    qm = (r - 15) ** 2 + (c - 17) ** 2 <= 64
    calls = []

    def lazy(m):
        def make():
            calls.append(1)
            return fixed.regions(m)
        return make

    p, q = Plane(0.0, lazy(pm), pm), Plane(2.0, lazy(qm), qm)
    fill = PlaneFill(common=(p, q))
    got = fill.common_mask(fixed)
    assert np.array_equal(got, pm & qm) and (pm & ~qm).any() and (qm & ~pm).any()
    assert not calls  # their own masks: no regions extracted
    # on another grid: the regions there
    other = Grid(np.array([-1.13, 2.07]), np.array([0.45, 0.55]), (70, 64))
    pr, qr = fixed.regions(pm), fixed.regions(qm)
    want = _shapely_mask(other, pr) & _shapely_mask(other, qr)
    on = _on_boundary(other, pr + qr)
    assert want.any() and on.sum() < 0.1 * want.sum()
    got = fill.common_mask(other)
    assert got.shape == other.shape and np.array_equal(got & ~on, want & ~on)
    # one plane without a mask, and neither with one
    for a, b in ((Plane(0.0, pr, pm), Plane(2.0, qr)), (Plane(0.0, pr), Plane(2.0, qr, qm)),
                 (Plane(0.0, pr), Plane(2.0, qr))):
        assert np.array_equal(PlaneFill(common=(a, b)).common_mask(fixed), pm & qm)
        assert np.array_equal(PlaneFill(common=(a, b)).to_mask(fixed), pm & qm)


# ------------------------------------------------------------------ a fixed grid without masks


def test_fixed_grid_planes_without_masks_are_rasterised():
    grid = Grid(np.zeros(2), np.array([0.8, 1.1]), (60, 50))
    regs = [[_disc(20, 22, 7)], [_disc(25, 26, 9)], [_disc(27, 24, 6)]]
    bare = [Plane(3.0 * k, r) for k, r in enumerate(regs)]
    masked = [Plane(3.0 * k, r, grid.rasterize(r)) for k, r in enumerate(regs)]
    targets = [[1.0, 2.0], [4.0, 5.0]]
    for order in (1, 3):
        a = interpolate_stack(bare, targets, method=Method.SDF, grid=grid, order=order)
        b = interpolate_stack(masked, targets, method=Method.SDF, grid=grid, order=order)
        for fa, fb in zip(sum(a, []), sum(b, [])):
            assert np.array_equal(fa.to_mask(grid), fb.to_mask(grid)) and fa.to_mask(grid).any()


def test_a_neighbour_with_nothing_on_the_grid_gives_no_tangent():
    # plane 0 has a region that covers no pixel centre of the grid (not drawn empty, but
    # nothing on the grid): the gap (1, 2) has no neighbour then and is the linear blend
    grid = Grid(np.zeros(2), np.array([1.0, 1.0]), (50, 50))
    tiny = Region(_rect(20.2, 20.2, 20.8, 20.8))
    assert not grid.rasterize([tiny]).any()
    regs = [[tiny], [_disc(22, 23, 8)], [_disc(26, 25, 5)]]
    planes = [Plane(2.0 * k, r) for k, r in enumerate(regs)]
    ts = [0.25, 0.5, 0.75]
    fills = interpolate_stack(planes, [[1.0], [2.0 + 2 * t for t in ts]], method=Method.SDF, grid=grid, order=3)
    d1, d2 = (_sd(grid.rasterize(r), (1.0, 1.0)) for r in regs[1:])
    for fill, t in zip(fills[1], ts):
        assert np.array_equal(fill.to_mask(grid), (1 - t) * d1 + t * d2 < 0)


# ------------------------------------------------------------------ vanishing


def _check_deepest(mask, kept, spacing, t):
    """``kept`` is, in each connected region of ``mask``, the round((1 - t) n) of its n
    pixels that lie deepest (brute-force distance in mm from each pixel centre to the
    nearest pixel centre outside)."""
    assert not (kept & ~mask).any()
    # the nearest pixel outside is next to the mask (a step towards the pixel is nearer)
    outside = np.argwhere(ndimage.binary_dilation(mask) & ~mask) * np.asarray(spacing)
    lab, n = ndimage.label(mask)
    assert n >= 1
    for k in range(1, n + 1):
        reg = lab == k
        depth = cdist(np.argwhere(reg) * np.asarray(spacing), outside).min(axis=1)
        keep = kept[reg]
        assert keep.sum() == int(round((1 - t) * reg.sum()))
        if keep.any() and not keep.all():
            assert depth[keep].min() >= depth[~keep].max() - 1e-9


def test_vanish_on_a_fixed_anisotropic_grid_keeps_the_deepest_pixels_in_mm():
    spacing = (1.0, 3.0)  # rows 1 mm, columns 3 mm: 30 x 10 pixels are a 30 mm square
    grid = Grid(np.zeros(2), np.array(spacing), (40, 16))
    mask = np.zeros(grid.shape, bool)
    mask[5:35, 3:13] = True
    calls = []

    def lazy():
        calls.append(1)
        return grid.regions(mask)

    ts = [0.2, 0.5, 0.8]
    for planes, tt in (
        ([Plane(0.0, lazy, mask), Plane(5.0, [], np.zeros(grid.shape, bool))], ts),
        ([Plane(0.0, [], np.zeros(grid.shape, bool)), Plane(5.0, lazy, mask)], [1 - t for t in ts]),
    ):
        (fills,) = interpolate_stack(planes, [[5.0 * t for t in ts]], grid=grid)
        for fill, t in zip(fills, tt):
            assert len(fill.shaped) == 1 and not fill.flowed
            g, m = fill.shaped[0]
            assert g is grid and m.shape == grid.shape
            _check_deepest(mask, m, spacing, t)
    assert not calls  # a label image's plane: its mask, its regions never extracted


@pytest.mark.parametrize("step", [0.25, 0.3, 0.5])
def test_vanish_of_contours_loses_area_linearly(step):
    disc = _disc(40.0, -12.0, 5.0, 90)
    blob = Region(_rect(50.3, -20.1, 53.9, -6.2))
    area = sum(shapely.Polygon(r.outer).area for r in (disc, blob))
    ts = [0.25, 0.5, 0.75]
    for planes, tt in (
        ([Plane(0.0, [disc, blob]), Plane(4.0, [])], ts),
        ([Plane(0.0, []), Plane(4.0, [disc, blob])], [1 - t for t in ts]),
    ):
        (fills,) = interpolate_stack(planes, [[4.0 * t for t in ts]], step=step)
        for fill, t in zip(fills, tt):
            (g, m), = fill.shaped
            assert np.array_equal(g.spacing, [step, step])
            full = g.rasterize([disc, blob])
            # the local grid holds the whole drawn plane
            assert _same_as_shapely(full, g, [disc, blob])
            assert abs(full.sum() * step**2 - area) <= 0.02 * area
            assert not (m & ~full).any()
            assert abs(m.sum() * step**2 - (1 - t) * area) <= 0.02 * area + step**2 * 2
            _check_deepest(full, m, (step, step), t)


# ------------------------------------------------------------------ one-sided groups, _shape_based


def _blend_oracle(m0, m1, t, spacing):
    d0 = _sd(m0, spacing) if m0.any() else None
    d1 = _sd(m1, spacing) if m1.any() else None
    if d0 is None:
        d0 = d1 - d1.min()  # one side only: shrink towards the medial axis
    if d1 is None:
        d1 = d0 - d0.min()
    return (1 - t) * d0 + t * d1 < 0


def _masks(shape):
    r, c = np.mgrid[: shape[0], : shape[1]]
    m0 = ((r - 14) / 9.0) ** 2 + ((c - 15) / 6.0) ** 2 <= 1
    m1 = (r >= 8) & (r <= 26) & (c >= 14) & (c <= 27)
    return m0, m1


@pytest.mark.parametrize("spacing", [(0.5, 1.5), (1.0, 1.0), (0.4, 0.4)])
def test_shape_based_is_the_signed_distance_blend(spacing):
    g = Grid(np.zeros(2), np.array(spacing), (32, 36))
    m0, m1 = _masks(g.shape)
    ts = [0.0, 0.2, 0.5, 0.7, 1.0]
    for a, b in ((m0, m1), (m0, np.zeros_like(m0)), (np.zeros_like(m1), m1)):
        out = _shape_based(a, b, ts, g)
        assert len(out) == len(ts)
        for m, t in zip(out, ts):
            assert m.dtype == bool and m.shape == g.shape
            assert np.array_equal(m, _blend_oracle(a, b, t, spacing))
    # both sides drawn: the drawn masks at the ends
    out = _shape_based(m0, m1, [0.0, 1.0], g)
    assert np.array_equal(out[0], m0) and np.array_equal(out[1], m1)


def test_shape_based_one_side_shrinks_and_vanishes_at_the_other_plane():
    g = Grid(np.zeros(2), np.array([0.5, 0.5]), (40, 40))
    m0, _ = _masks(g.shape)
    empty = np.zeros_like(m0)
    ts = [0.0, 0.25, 0.5, 0.75, 1.0]
    grow = _shape_based(m0, empty, ts, g)
    back = _shape_based(empty, m0, ts[::-1], g)
    sizes = [int(m.sum()) for m in grow]
    assert np.array_equal(grow[0], m0) and sizes[-1] == 0
    assert all(a > b for a, b in zip(sizes, sizes[1:-1]))  # strictly shrinking on the way
    for k in range(len(ts) - 1):
        assert not (grow[k + 1] & ~grow[k]).any()  # nested
    for a, b in zip(grow, back):
        assert np.array_equal(a, b)


def test_shape_based_of_nothing_is_empty_boolean_masks():
    g = Grid(np.zeros(2), np.array([1.0, 2.0]), (6, 7))
    out = _shape_based(np.zeros(g.shape, bool), np.zeros(g.shape, bool), [0.3, 0.6], g)
    assert len(out) == 2
    for m in out:
        assert m.shape == g.shape and m.dtype == bool and not m.any()


def test_a_group_drawn_on_one_side_only_shrinks_on_contours():
    # b is drawn on one plane only: on its own local grid it shrinks towards its medial
    # axis, vanishing at the other plane; a flows onto itself
    a, b = _disc(10.0, 10.0, 4.0), _disc(40.0, 12.0, 5.0, 80)
    ts = [0.25, 0.5, 0.75]
    for first in (True, False):
        planes = [Plane(0.0, [a, b]), Plane(2.0, [a])] if first else [Plane(0.0, [a]), Plane(2.0, [a, b])]
        (fills,) = interpolate_stack(planes, [[2.0 * t for t in ts]], step=0.5)
        sizes = []
        for fill, t in zip(fills, ts):
            assert len(fill.flowed) == 1
            (g, m), = fill.shaped
            assert np.array_equal(g.spacing, [0.5, 0.5])
            drawn = g.rasterize([b])
            assert _same_as_shapely(drawn, g, [b])
            none = np.zeros_like(drawn)
            want = _blend_oracle(drawn, none, t, (0.5, 0.5)) if first else _blend_oracle(none, drawn, t, (0.5, 0.5))
            assert np.array_equal(m, want)
            assert m.any() and not (m & ~drawn).any()
            sizes.append(int(m.sum()))
        assert sizes == sorted(sizes, reverse=first) and len(set(sizes)) == 3


# ------------------------------------------------------------------ partners of arcs


def _three_holed():
    """One region on planes 0, 1, 2 with two holes, listed in the other order on plane 1
    (hole i of plane 0 is hole 1 - i of plane 1, hole j of plane 1 is hole 1 - j of 2)."""
    outer = _rect(0.0, 0.0, 40.0, 20.0)
    left = _rect(6.0, 6.0, 14.0, 14.0, cw=True)
    right = _ring(30.0, 10.0, 4.0, 40, cw=True)
    shift = np.array([0.6, 0.3])
    r0 = Region(outer, [left, right])
    r1 = Region(outer + shift, [right + shift, left + shift])
    r2 = Region(outer + 2 * shift, [left + 2 * shift, right + 2 * shift])
    return r0, r1, r2


def test_partner_continues_the_outer_boundary_and_each_hole():
    r0, r1, r2 = _three_holed()
    before = region_arcs(r0, r1, correspondence=Correspondence.SHIFT, step=0.5)
    after = region_arcs(r1, r2, correspondence=Correspondence.SHIFT, step=0.5)
    assert [a.key for a in before] == [("outer",), ("hole", 0, 1), ("hole", 1, 0)]
    assert [a.key for a in after] == [("outer",), ("hole", 0, 1), ("hole", 1, 0)]

    def same_contour(p, q):  # points of one boundary of plane 1: the same centroid
        return np.allclose(p.mean(axis=0), q.mean(axis=0), atol=0.3)

    for arc in after:  # the gap before: its arc ending where this one starts
        pa = partner(before, arc.key, 1)
        assert pa is not None and pa.key[0] == arc.key[0]
        assert same_contour(pa.x1, arc.x0)
    for arc in before:  # the gap after: its arc starting where this one ends
        na = partner(after, arc.key, 0)
        assert na is not None and na.key[0] == arc.key[0]
        assert same_contour(na.x0, arc.x1)
    # a neighbouring gap without the hole (it closed there): no partner
    outer_only = [before[0]]
    for arc in after[1:]:
        assert partner(outer_only, arc.key, 1) is None
        assert partner(outer_only, arc.key, 0) is None
    assert partner(before[1:], ("outer",), 1) is None
    assert partner([], ("outer",), 0) is None
