"""Unit tests of geometry/raster.py against two references (issue 15: every surviving
mutant killed or argued equivalent).

* ``_brute``: the documented rule, pixel by pixel: an edge crosses the row of pixel
  centre ``r`` when ``ylo <= r < yhi`` (half-open), at ``x`` on the edge; the crossing
  counts for the pixel centres strictly to its right (``x < c``). Even-odd takes the
  parity of the count, "positive" the sum of +1 (edges running towards smaller row)
  and -1 (the others). No clipping, no running sums: every pixel of the grid on its own.
* ``_winding``: the winding number of each pixel centre by summing the angles the
  polygon's edges subtend (an independent algorithm), valid away from the boundary:
  even-odd is an odd total, "positive" a positive one.

Polygons are drawn at random and adversarially: vertices on pixel centres, horizontal
and vertical edges, edges outside the grid on every side, holes, rings that wind twice,
grids of one row or column and of none.
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from rotflow_cli.geometry.raster import rasterize, rasterize_layers

RULES = ("evenodd", "positive")


def _brute(polygons, shape, rule):
    rows, cols = shape
    rr, cc = np.mgrid[0:rows, 0:cols].astype(float)
    count = np.zeros(shape, dtype=np.int64)
    for poly in polygons:
        poly = np.asarray(poly, dtype=float)
        if len(poly) < 3:
            continue
        for k in range(len(poly)):
            (y0, x0), (y1, x1) = poly[k], poly[(k + 1) % len(poly)]
            if y0 == y1:
                continue
            on_row = (min(y0, y1) <= rr) & (rr < max(y0, y1))
            with np.errstate(all="ignore"):
                x = x0 + (rr - y0) * (x1 - x0) / (y1 - y0)
            hit = on_row & (x < cc)
            if rule == "evenodd":
                count += hit
            else:
                count += np.where(hit, 1 if y1 < y0 else -1, 0)
    return (count % 2 == 1) if rule == "evenodd" else (count > 0)


def _winding(polygons, shape):
    """Total winding number of each pixel centre, in (x, y) = (col, row); and a mask of
    the centres farther than 1e-9 from every edge (where it is well defined)."""
    rows, cols = shape
    rr, cc = np.mgrid[0:rows, 0:cols].astype(float)
    total = np.zeros(shape)
    clear = np.ones(shape, dtype=bool)
    pts = shapely.points(cc.ravel(), rr.ravel())
    for poly in polygons:
        poly = np.asarray(poly, dtype=float)
        if len(poly) < 3:
            continue
        dx = poly[:, 1][:, None, None] - cc
        dy = poly[:, 0][:, None, None] - rr
        ex, ey = np.roll(dx, -1, axis=0), np.roll(dy, -1, axis=0)
        total += np.arctan2(dx * ey - dy * ex, dx * ex + dy * ey).sum(axis=0) / (2 * np.pi)
        ring = shapely.LineString(np.vstack([poly[:, ::-1], poly[:1, ::-1]]))
        clear &= (shapely.distance(ring, pts) > 1e-9).reshape(shape)
    return np.rint(total).astype(int), clear


def _check(polygons, shape):
    for rule in RULES:
        got = rasterize(polygons, shape, rule=rule)
        assert got.shape == tuple(shape) and got.dtype == bool
        want = _brute(polygons, shape, rule)
        assert (got == want).all(), (rule, np.argwhere(got != want)[:5].tolist())
        if shape[0] and shape[1]:
            w, clear = _winding(polygons, shape)
            ref = (w % 2 == 1) if rule == "evenodd" else (w > 0)
            assert (got[clear] == ref[clear]).all(), (rule, np.argwhere((got != ref) & clear)[:5].tolist())


def _random_polys(rng, shape, *, grid_step=None):
    rows, cols = shape
    polys = []
    for _ in range(rng.integers(1, 4)):
        k = int(rng.integers(3, 9))
        if grid_step is None:
            ys = rng.uniform(-3, rows + 3, k)
            xs = rng.uniform(-3, cols + 3, k)
        else:  # on pixel centres (and half-way between them): ties everywhere
            ys = rng.integers(-2 * 2, 2 * (rows + 2), k) * grid_step
            xs = rng.integers(-2 * 2, 2 * (cols + 2), k) * grid_step
        polys.append(np.c_[ys, xs])
    return polys


@pytest.mark.parametrize("seed", range(4))
def test_random_polygons_inside_and_outside_the_grid(seed):
    rng = np.random.default_rng(seed)
    for _ in range(60):
        shape = (int(rng.integers(1, 10)), int(rng.integers(1, 10)))
        _check(_random_polys(rng, shape), shape)


@pytest.mark.parametrize("step", [1.0, 0.5])
def test_vertices_on_pixel_centres_and_half_way(step):
    rng = np.random.default_rng(17 + int(2 * step))
    for _ in range(200):
        shape = (int(rng.integers(1, 8)), int(rng.integers(1, 8)))
        _check(_random_polys(rng, shape, grid_step=step), shape)


def _box(r0, c0, r1, c1):
    """Counter-clockwise in (x, y) = (col, row)."""
    return np.array([[r0, c0], [r0, c1], [r1, c1], [r1, c0]], dtype=float)


def test_box_conventions_exact():
    # Rows 0.5..2.5 and cols 0.5..2.5 hold pixel centres 1, 2. A box from 1 to 3 in both:
    # rows 1 <= r < 3 (half-open), columns strictly right of the crossing at 1 and not
    # strictly right of the one at 3, so 1 < c <= 3.
    want = np.zeros((4, 4), bool)
    want[1:3, 1:3] = True
    assert (rasterize([_box(0.5, 0.5, 2.5, 2.5)], (4, 4)) == want).all()
    want = np.zeros((4, 4), bool)
    want[1:3, 2:4] = True
    assert (rasterize([_box(1, 1, 3, 3)], (4, 4)) == want).all()


@pytest.mark.parametrize("rule", RULES)
def test_polygons_reaching_out_of_the_grid_on_each_side(rule):
    shape = (5, 6)
    cases = {
        "above": (_box(-4.5, 1.5, 2.5, 3.5), (slice(0, 3), slice(2, 4))),
        "below": (_box(2.5, 1.5, 9.5, 3.5), (slice(3, 5), slice(2, 4))),
        "left": (_box(1.5, -7.5, 3.5, 2.5), (slice(2, 4), slice(0, 3))),
        "right": (_box(1.5, 3.5, 3.5, 12.5), (slice(2, 4), slice(4, 6))),
        "around": (_box(-3.2, -3.7, 8.1, 9.9), (slice(0, 5), slice(0, 6))),
    }
    for name, (poly, (rs, cs)) in cases.items():
        want = np.zeros(shape, bool)
        want[rs, cs] = True
        for p in (poly, poly[::-1]) if rule == "evenodd" else (poly,):
            assert (rasterize([p], shape, rule=rule) == want).all(), name


@pytest.mark.parametrize("rule", RULES)
def test_polygons_wholly_outside_the_grid_fill_nothing(rule):
    shape = (5, 6)
    for poly in (
        _box(-6.5, 1.5, -0.5, 3.5),  # above
        _box(-6.5, 1.5, -2.0, 3.5),  # above, edges ending at row <= -1
        _box(-3.0, 1.5, 0.0, 3.5),  # above, the last edge ending on row 0 (half-open: not in)
        _box(5.5, 1.5, 9.5, 3.5),  # below
        _box(1.5, -9.5, 3.5, -0.5),  # left
        _box(1.5, 6.5, 3.5, 9.5),  # right
        np.array([[-5.0, 0.0], [-1.0, 3.0], [-3.0, 5.0]]),  # triangle above
    ):
        assert not rasterize([poly], shape, rule=rule).any()
        _check([poly], shape)


@pytest.mark.parametrize("shape", [(1, 5), (5, 1), (1, 1), (2, 1), (1, 2)])
def test_grids_of_one_row_or_one_column(shape):
    poly = _box(-0.5, -0.5, shape[0] - 0.5, shape[1] - 0.5)
    for rule in RULES:
        assert rasterize([poly], shape, rule=rule).all()
    _check([poly, _box(-0.2, 0.3, 0.7, 4.1)], shape)


@pytest.mark.parametrize("shape", [(0, 5), (5, 0), (0, 0)])
def test_empty_grids(shape):
    for rule in RULES:
        out = rasterize([_box(-1, -1, 6, 6)], shape, rule=rule)
        assert out.shape == shape and out.dtype == bool


@pytest.mark.parametrize("rule", RULES)
def test_no_polygon_or_degenerate_ones_fill_nothing(rule):
    shape = (4, 4)
    for polys in (
        [],
        [np.zeros((0, 2))],
        [np.array([[1.0, 1.0], [2.0, 2.0]])],  # two vertices: not a polygon
        [np.array([[0.5, 0.5], [1.5, 1.5], [2.5, 2.5]])],  # collinear, zero area
        [np.array([[1.0, 0.5], [1.0, 2.5], [1.0, 3.5]])],  # horizontal only
        [np.array([[0.5, 1.0], [2.5, 1.0], [3.5, 1.0]])],  # vertical only, through centres
    ):
        out = rasterize(polys, shape, rule=rule)
        assert out.shape == shape and not out.any()


def test_hole_and_island_in_the_hole():
    outer = _box(-0.5, -0.5, 8.5, 8.5)
    hole = _box(1.5, 1.5, 6.5, 6.5)[::-1]  # clockwise
    island = _box(3.5, 3.5, 4.5, 4.5)
    want = np.ones((9, 9), bool)
    want[2:7, 2:7] = False
    want[4, 4] = True
    for rule in RULES:
        assert (rasterize([outer, hole, island], (9, 9), rule=rule) == want).all()
    _check([outer, hole, island], (9, 9))


def test_self_overlap_stays_filled_under_the_positive_rule():
    # A ring that goes round the same square twice: winding 2, even.
    ring = np.vstack([_box(0.5, 0.5, 3.5, 3.5)] * 2)
    want = np.zeros((5, 5), bool)
    want[1:4, 1:4] = True
    assert (rasterize([ring], (5, 5), rule="positive") == want).all()
    assert not rasterize([ring], (5, 5), rule="evenodd").any()
    # Two overlapping counter-clockwise squares: the overlap is 2 (positive) or 0 (even-odd).
    a, b = _box(0.5, 0.5, 3.5, 3.5), _box(1.5, 1.5, 4.5, 4.5)
    pos = rasterize([a, b], (6, 6), rule="positive")
    eo = rasterize([a, b], (6, 6), rule="evenodd")
    assert pos[2, 2] and pos[3, 3] and not eo[2, 2] and not eo[3, 3]
    assert pos.sum() == 9 + 9 - 4 and eo.sum() == 9 + 9 - 8
    # A clockwise square alone (winding -1) is nothing under "positive".
    assert not rasterize([a[::-1]], (6, 6), rule="positive").any()
    _check([ring], (5, 5))
    _check([a, b, a[::-1]], (6, 6))


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.int16, np.int64, np.float32])
def test_vertex_dtype_does_not_matter(dtype):
    # Integer vertices lie on pixel centres; unsigned ones must not wrap in differences.
    rng = np.random.default_rng(3)
    for _ in range(30):
        shape = (9, 11)
        polys = [rng.integers(0, 12, size=(int(rng.integers(3, 8)), 2)) for _ in range(2)]
        for rule in RULES:
            want = rasterize([p.astype(float) for p in polys], shape, rule=rule)
            got = rasterize([p.astype(dtype) for p in polys], shape, rule=rule)
            assert (got == want).all(), (dtype, rule)
            assert (got == _brute(polys, shape, rule)).all()
    lists = [[[1, 1], [1, 6], [5, 6], [5, 1]]]
    assert (rasterize(lists, (7, 8)) == rasterize([np.array(lists[0], float)], (7, 8))).all()


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.lists(arrays(np.float64, st.tuples(st.integers(1, 8), st.just(2)), elements=st.floats(-3, 20)), max_size=3),
        min_size=1, max_size=5,
    ),
    st.integers(0, 17), st.integers(0, 17), st.sampled_from(["evenodd", "positive"]),
)
def test_rasterize_layers_is_rasterize_of_each_layer(layers, rows, cols, rule):
    masks = rasterize_layers(layers, (rows, cols), rule=rule)
    assert masks.shape == (len(layers), rows, cols)
    for layer, mask in zip(layers, masks):
        np.testing.assert_array_equal(mask, rasterize(layer, (rows, cols), rule=rule))


def test_rasterize_layers_in_chunks(monkeypatch):
    import rotflow_cli.geometry.raster as raster

    layers = [[np.array([[0.5, 0.5], [0.5, 1.5 + k], [1.5 + k, 1.5 + k], [1.5 + k, 0.5]])] for k in range(7)]
    whole = rasterize_layers(layers, (9, 9))
    assert [int(m.sum()) for m in whole] == [(k + 1) ** 2 for k in range(7)]  # a square of side k + 1 each
    monkeypatch.setattr(raster, "LAYER_CHUNK_PX", 2 * 9 * 10)  # two layers at a time
    np.testing.assert_array_equal(rasterize_layers(layers, (9, 9)), whole)
