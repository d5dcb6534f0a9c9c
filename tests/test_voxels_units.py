"""Units of rotflow_cli.geometry.voxels against brute force (issue 15: its mutation survivors).

The references share no code with the module: surface voxels by looking at the face
neighbours of every voxel one by one, distances by ``scipy.spatial.distance.cdist`` on voxel
index times spacing, bounding boxes from the voxel coordinates.
"""

from __future__ import annotations

import itertools

import brute
import numpy as np
import pytest

from rotflow_cli.geometry import voxels as V

# --------------------------------------------------------------------------- brute force
bf_surface = brute.surface
bf_directed = brute.directed


def bf_bbox(mask: np.ndarray, pad: int):
    pts = np.argwhere(mask)
    if len(pts) == 0:
        return None
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    return tuple(slice(max(int(lo[i]) - pad, 0), min(int(hi[i]) + pad + 1, n)) for i, n in enumerate(mask.shape))


def random_masks(rng, shape, n):
    """``n`` random masks of ``shape``, sparse to dense; many touch the array border."""
    for _ in range(n):
        yield rng.random(shape) < rng.uniform(0.05, 0.6)


# --------------------------------------------------------------------------- bbox
def test_bbox_default_pad_is_one_voxel():
    m = np.zeros((6, 7), bool)
    m[2, 3] = True
    assert V.bbox(m) == (slice(1, 4), slice(2, 5))
    assert V.bbox(m, pad=0) == (slice(2, 3), slice(3, 4))
    assert m[V.bbox(m, pad=0)].shape == (1, 1)


def test_bbox_pad_is_clipped_at_the_array_border():
    m = np.zeros((5, 7, 4), bool)
    m[0, 6, 2] = True
    m[1, 5, 2] = True
    assert V.bbox(m, pad=0) == (slice(0, 2), slice(5, 7), slice(2, 3))
    assert V.bbox(m, pad=2) == (slice(0, 4), slice(3, 7), slice(0, 4))
    assert V.bbox(m, pad=9) == (slice(0, 5), slice(0, 7), slice(0, 4))
    assert V.bbox(np.zeros((3, 3), bool)) is None


@pytest.mark.parametrize("shape", [(9,), (6, 8), (4, 5, 7)])
def test_bbox_matches_voxel_coordinates(shape):
    rng = np.random.default_rng(len(shape))
    for pad in (0, 1, 2, 3):
        for _ in range(15):
            m = np.zeros(shape, bool)
            for _ in range(rng.integers(1, 4)):
                m[tuple(rng.integers(0, n) for n in shape)] = True
            assert V.bbox(m, pad=pad) == bf_bbox(m, pad)
            assert m[V.bbox(m, pad=pad)].sum() == m.sum()


# --------------------------------------------------------------------------- surface
@pytest.mark.parametrize("shape", [(11,), (7, 9), (5, 6, 4)])
def test_surface_is_the_face_neighbour_definition(shape):
    """1-D, 2-D and 3-D random masks, many touching the array border."""
    rng = np.random.default_rng(sum(shape))
    for m in random_masks(rng, shape, 12):
        got = V.surface(m)
        assert got.dtype == bool and got.shape == m.shape
        np.testing.assert_array_equal(got, bf_surface(m))


def test_surface_1d():
    m = np.array([0, 1, 1, 1, 0, 1, 1], bool)
    assert V.surface(m).tolist() == [False, True, False, True, False, True, True]


def test_surface_of_a_label_valued_mask_is_that_of_its_nonzero_voxels():
    """A label map's values (2, 3, ...) count as inside; the result is bool."""
    rng = np.random.default_rng(5)
    for m in random_masks(rng, (5, 6, 5), 6):
        lab = np.where(m, rng.integers(2, 5, m.shape), 0).astype(np.int16)
        got = V.surface(lab)
        assert got.dtype == bool
        np.testing.assert_array_equal(got, bf_surface(m))
    lab = np.zeros((4, 4), np.uint8)
    lab[1:3, 1:3] = 2
    np.testing.assert_array_equal(V.surface(lab), lab == 2)


@pytest.mark.parametrize("shape", [(0,), (4,), (3, 4), (2, 3, 4), (0, 3)])
def test_surface_of_an_empty_mask_is_bool_and_empty(shape):
    got = V.surface(np.zeros(shape, bool))
    assert got.dtype == bool and got.shape == shape and not got.any()


def test_surface_of_a_0d_mask_is_a_0d_bool_array_without_surface():
    for value in (True, False):
        got = V.surface(np.array(value))
        assert isinstance(got, np.ndarray) and got.shape == () and got.dtype == bool
        assert not got


# --------------------------------------------------------------------------- distances
SPACINGS = [(1, 1, 1), (2, 1, 3), (2.5, 0.7, 1.3), (0.5, 3.0, 1.1)]


@pytest.mark.parametrize("sp", SPACINGS)
def test_surface_voxel_distances_are_all_pairs_minima(sp):
    """3-D random pairs (int and float, anisotropic spacing) against cdist, C order."""
    rng = np.random.default_rng(int(10 * sum(sp)))
    shape = (6, 8, 5)
    for a, b in zip(random_masks(rng, shape, 8), random_masks(rng, shape, 8)):
        dab, dba = V.surface_voxel_distances(a, b, np.asarray(sp))
        np.testing.assert_allclose(dab, bf_directed(bf_surface(a), bf_surface(b), sp), rtol=1e-12)
        np.testing.assert_allclose(dba, bf_directed(bf_surface(b), bf_surface(a), sp), rtol=1e-12)


@pytest.mark.parametrize("sp", [(3.0, 0.5), (1, 2)])
def test_surface_voxel_distances_2d(sp):
    rng = np.random.default_rng(3)
    for a, b in zip(random_masks(rng, (9, 7), 8), random_masks(rng, (9, 7), 8)):
        dab, dba = V.surface_voxel_distances(a, b, np.asarray(sp))
        np.testing.assert_allclose(dab, bf_directed(bf_surface(a), bf_surface(b), sp), rtol=1e-12)
        np.testing.assert_allclose(dba, bf_directed(bf_surface(b), bf_surface(a), sp), rtol=1e-12)


@pytest.mark.parametrize("as_int", [False, True])
@pytest.mark.parametrize("sp", [(2.5, 0.7, 1.3), (1, 3, 2)])
def test_on_keeps_the_surface_voxels_of_those_slices_with_distances_to_the_whole_surface(sp, as_int):
    """``on`` along axis 0 (as bool or as 0/1 ints), masks whose boxes differ per axis."""
    rng = np.random.default_rng(7 + as_int)
    shape = (9, 6, 5)
    for _ in range(10):
        a = np.zeros(shape, bool)
        b = np.zeros(shape, bool)
        # Different extents along axes 0 and 1, so that the axis-0 part of the box is its own.
        a[1:8, 0:3] = rng.random((7, 3, 5)) < 0.6
        b[3:9, 2:6] = rng.random((6, 4, 5)) < 0.6
        on = rng.random(shape[0]) < 0.5
        sel = on.astype(int) if as_int else on
        dab, dba = V.surface_voxel_distances(a, b, np.asarray(sp), on=sel)
        sa, sb = bf_surface(a), bf_surface(b)
        keep = on[:, None, None]
        np.testing.assert_allclose(dab, bf_directed(sa & keep, sb, sp), rtol=1e-12)
        np.testing.assert_allclose(dba, bf_directed(sb & keep, sa, sp), rtol=1e-12)


def test_on_with_one_mask_empty():
    b = np.zeros((4, 5, 5), bool)
    b[1:3, 1:4, 1:4] = True
    a = np.zeros_like(b)
    on = np.array([True, False, True, True])
    dab, dba = V.surface_voxel_distances(a, b, np.array([2.0, 1.0, 1.0]), on=on)
    assert dab.shape == (0,)
    assert dba.shape == (int((bf_surface(b) & on[:, None, None]).sum()),) and np.isinf(dba).all()
    dab, dba = V.surface_voxel_distances(b, a, np.array([2.0, 1.0, 1.0]), on=on)
    assert np.isinf(dab).all() and dab.size == 9 and dba.shape == (0,)


def test_empty_masks_have_no_distances():
    z = np.zeros((3, 4, 5), bool)
    dab, dba = V.surface_voxel_distances(z, z, np.array([1.0, 1.0, 1.0]))
    assert dab.shape == (0,) and dba.shape == (0,)
    one = z.copy()
    one[0, 3, 4] = True  # one voxel in a corner: all surface
    dab, dba = V.surface_voxel_distances(one, z, np.array([1.0, 2.0, 3.0]))
    assert dab.tolist() == [np.inf] and dba.shape == (0,)
    dab, dba = V.surface_voxel_distances(z, one, np.array([1.0, 2.0, 3.0]))
    assert dab.shape == (0,) and dba.tolist() == [np.inf]


def test_one_voxel_each_at_opposite_corners():
    a = np.zeros((3, 4, 5), bool)
    b = np.zeros_like(a)
    a[0, 0, 0] = True
    b[2, 3, 4] = True
    sp = np.array([3.0, 0.5, 2.0])
    want = np.sqrt((2 * 3.0) ** 2 + (3 * 0.5) ** 2 + (4 * 2.0) ** 2)
    for d in V.surface_voxel_distances(a, b, sp):
        np.testing.assert_allclose(d, [want], rtol=1e-12)


# --------------------------------------------------------------------------- distance_map
@pytest.mark.parametrize("sp", [(2.5, 0.7, 1.3), (1, 2, 3)])
def test_distance_map_is_the_distance_to_the_nearest_true_voxel(sp):
    rng = np.random.default_rng(11)
    shape = (4, 5, 6)
    every = np.ones(shape, bool)
    for m in random_masks(rng, shape, 5):
        got = V.distance_map(shape, m, np.asarray(sp))
        np.testing.assert_allclose(got.ravel(), bf_directed(every, m, sp), rtol=1e-12)
    np.testing.assert_array_equal(V.distance_map(shape, np.zeros(shape, bool), np.asarray(sp)), np.full(shape, np.inf))


# --------------------------------------------------------------------------- edge_length
def test_edge_length_is_the_crack_length_per_pixel():
    rng = np.random.default_rng(13)
    sp2 = np.array([3.0, 0.5])  # row spacing 3 mm (pixel height), column spacing 0.5 mm (width)
    for m in random_masks(rng, (6, 7), 10):
        want = np.zeros(m.shape)
        for r, c in itertools.product(range(6), range(7)):
            if not m[r, c]:
                continue
            for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                rr, cc = r + dr, c + dc
                if not (0 <= rr < 6 and 0 <= cc < 7) or not m[rr, cc]:
                    want[r, c] += sp2[1] if dr else sp2[0]
        got = V.edge_length(m, sp2)
        assert got.dtype == float
        np.testing.assert_allclose(got, want, rtol=1e-12)
