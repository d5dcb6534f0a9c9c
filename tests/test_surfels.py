"""The surfel metrics against DeepMind's reference implementation (PyPI ctg-surface-distance).

``surface_distance`` is DeepMind's code as published (Apache-2.0), a test dependency only;
rotflow's own code shares nothing with it. Every case compares rotflow's surface Dice, HD95,
HD and MSD with the reference's (the ``deepmind`` fixture of conftest.py); the targets are
0.005 and 0.05 mm, and the values agree to rounding (1e-9) since the model is the same.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import SimpleITK as sitk
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage
from surface_distance import lookup_tables

from rotflow_cli.geometry import metrics as M
from rotflow_cli.geometry import surfels as S

SF = {"surface": "surfels"}

#: rotflow's 2 mm default, and one that falls between the grid distances of the spacings.
TOLERANCES = (2.0, 1.3)
SPACINGS = [(2.5, 0.7, 1.1), (0.6, 3.0, 1.4), (1.3, 0.9, 2.7)]


def assert_matches(deepmind, a, b, spacing, tol):
    want = deepmind.metrics(a, b, spacing, tol)
    got = M.surface_metrics(a, b, spacing, tol, **SF)
    assert abs(got["surface_dice"] - want["surface_dice"]) <= 0.005, (got, want)
    for key in ("hd95_mm", "hd_mm", "msd_mm"):
        if math.isinf(want[key]):
            assert math.isinf(got[key]), (key, got, want)
        else:
            assert abs(got[key] - want[key]) <= 0.05, (key, got, want)
    # The model is the same, so the agreement is to rounding, not merely to the targets.
    for key in want:
        if not math.isinf(want[key]):
            assert got[key] == pytest.approx(want[key], rel=1e-9, abs=1e-9), (key, got, want)
    # The single-metric functions give the same numbers.
    assert M.hd95(a, b, spacing, **SF) == got["hd95_mm"] and M.hausdorff(a, b, spacing, **SF) == got["hd_mm"]
    assert M.surface_dice(a, b, spacing, tol, **SF) == got["surface_dice"]
    assert M.mean_surface_distance(a, b, spacing, **SF) == pytest.approx(got["msd_mm"], rel=1e-12)
    return got


def ball(shape, centre_mm, radius_mm, spacing):
    idx = np.indices(shape).astype(float)
    r2 = sum(((idx[i] * spacing[i]) - centre_mm[i]) ** 2 for i in range(3))
    return r2 <= radius_mm**2


# ------------------------------------------------------------------------- the model itself
@pytest.mark.parametrize("spacing", SPACINGS + [(1.0, 1.0, 1.0)])
def test_surfel_areas_are_the_reference_table(spacing):
    """The 256 surfel areas equal the reference's, code for code, on anisotropic voxels."""
    offsets = list(itertools.product((0, 1), repeat=3))
    kernel = lookup_tables.ENCODE_NEIGHBOURHOOD_3D_KERNEL  # bit weight of each cube voxel
    as_reference = [sum(int(kernel[k]) for bit, k in enumerate(offsets) if code >> bit & 1) for code in range(256)]
    want = lookup_tables.create_table_neighbour_code_to_surface_area(spacing)[as_reference]
    np.testing.assert_allclose(S.element_table(spacing), want, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("spacing", [(1.0, 1.0), (0.7, 2.5), (3.0, 0.4)])
def test_contour_lengths_are_the_reference_table(spacing):
    offsets = list(itertools.product((0, 1), repeat=2))
    kernel = lookup_tables.ENCODE_NEIGHBOURHOOD_2D_KERNEL
    as_reference = [sum(int(kernel[k]) for bit, k in enumerate(offsets) if code >> bit & 1) for code in range(16)]
    want = lookup_tables.create_table_neighbour_code_to_contour_length(spacing)[as_reference]
    np.testing.assert_allclose(S.element_table(spacing), want, rtol=1e-12, atol=1e-12)


def test_a_unit_cube_has_the_area_of_its_marching_cubes_surface():
    """One voxel: 8 corner triangles (a closed octahedron), area 8·sqrt(3)/8 scaled per axis."""
    border, area = S.surfels(np.ones((1, 1, 1), bool), (1.0, 1.0, 1.0))
    assert border.sum() == 8 and area.sum() == pytest.approx(math.sqrt(3))
    # A 2x3x4 mm box of 1 mm voxels: its surfels cover less than the box (the corners are
    # cut off) and more than the box shrunk by half a voxel each way.
    border, area = S.surfels(np.ones((2, 3, 4), bool), (1.0, 1.0, 1.0))
    assert 2 * (1 * 2 + 1 * 3 + 2 * 3) < area.sum() < 2 * (2 * 3 + 2 * 4 + 3 * 4)


# ------------------------------------------------------------------ synthetic cases vs reference
@pytest.mark.parametrize("spacing", SPACINGS)
@pytest.mark.parametrize("tol", TOLERANCES)
def test_shifted_balls(deepmind, spacing, tol):
    """Ball of 12 mm shifted 6 mm along each axis in turn, and 2.6 mm obliquely."""
    shape = tuple(int(math.ceil(44 / s)) for s in spacing)
    centre = np.array([22.0, 22.0, 22.0])
    a = ball(shape, centre, 12.0, spacing)
    for shift in ([6.0, 0, 0], [0, 6.0, 0], [0, 0, 6.0], [1.5, -1.5, 1.5]):
        b = ball(shape, centre + np.array(shift), 12.0, spacing)
        assert_matches(deepmind, a, b, spacing, tol)


@pytest.mark.parametrize("spacing", SPACINGS)
def test_grown_and_shrunk(deepmind, spacing):
    shape = tuple(int(math.ceil(40 / s)) for s in spacing)
    a = ball(shape, (20.0, 20.0, 20.0), 10.0, spacing)
    assert_matches(deepmind, a, ball(shape, (20.0, 20.0, 20.0), 13.0, spacing), spacing, 2.0)
    assert_matches(deepmind, a, ndimage.binary_dilation(a, iterations=2), spacing, 2.0)
    assert_matches(deepmind, ndimage.binary_erosion(a, iterations=2), a, spacing, 1.3)


@pytest.mark.parametrize("spacing", SPACINGS)
def test_one_voxel_structures(deepmind, spacing):
    a = np.zeros((7, 8, 9), bool)
    a[3, 4, 4] = True
    b = np.zeros_like(a)
    b[4, 2, 5] = True
    assert_matches(deepmind, a, a, spacing, 2.0)
    assert_matches(deepmind, a, b, spacing, 2.0)
    c = np.zeros_like(a)
    c[2:5, 2:7, 3:7] = True
    assert_matches(deepmind, a, c, spacing, 1.3)


def test_structures_on_the_array_border(deepmind):
    """Cropping to the bounding box keeps the border rule: off the array is outside."""
    sp = (2.5, 0.7, 1.1)
    a = np.zeros((6, 9, 8), bool)
    a[0:4, 2:9, 0:5] = True
    b = np.zeros_like(a)
    b[1:6, 0:7, 3:8] = True
    assert_matches(deepmind, a, b, sp, 2.0)


def test_empty_structures(deepmind):
    sp = (2.5, 0.7, 1.1)
    z = np.zeros((5, 6, 7), bool)
    o = z.copy()
    o[1:3, 2:5, 2:4] = True
    for a, b in ((o, z), (z, o)):
        got = assert_matches(deepmind, a, b, sp, 2.0)
        assert got["surface_dice"] == 0.0 and math.isinf(got["hd95_mm"])
    # Both empty: the reference has no value (0/0); rotflow calls the agreement perfect.
    assert M.surface_metrics(z, z, sp, 2.0, **SF) == {"hd_mm": 0.0, "hd95_mm": 0.0, "msd_mm": 0.0, "surface_dice": 1.0}


@st.composite
def small_pairs(draw):
    shape = tuple(draw(st.integers(1, 6)) for _ in range(3))
    n = int(np.prod(shape))
    a = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)), bool).reshape(shape)
    if draw(st.booleans()):
        b = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)), bool).reshape(shape)
    else:
        b = np.roll(a, tuple(draw(st.integers(-2, 2)) for _ in range(3)), axis=(0, 1, 2))
    spacing = tuple(draw(st.floats(0.3, 4.0)) for _ in range(3))
    return a, b, spacing


@settings(max_examples=150, deadline=None)
@given(small_pairs(), st.floats(0.0, 5.0))
def test_random_masks_match_the_reference(deepmind, pair, tol):
    a, b, spacing = pair
    if not a.any() and not b.any():
        return  # both empty: the reference has no value (test_empty_structures)
    assert_matches(deepmind, a, b, spacing, tol)


@settings(max_examples=60, deadline=None)
@given(small_pairs())
def test_2d_contour_distances_match_the_reference(deepmind, pair):
    a, b, spacing = pair
    a, b, sp = a[0], b[0], spacing[1:]
    if not a.any() or not b.any():
        return
    want = deepmind.sd.compute_surface_distances(a, b, sp)
    got = S.surfel_distances(a, b, sp)
    order = np.lexsort((got.area_a, got.d_ab))
    np.testing.assert_allclose(got.d_ab[order], want["distances_gt_to_pred"], rtol=1e-12)
    np.testing.assert_allclose(got.area_a[order], want["surfel_areas_gt"], rtol=1e-12)


# ------------------------------------------------------------------------- added path length
@pytest.mark.parametrize("spacing", SPACINGS)
def test_added_path_length_on_reference_contours(deepmind, spacing):
    shape = tuple(int(math.ceil(40 / s)) for s in spacing)
    a = ball(shape, (20.0, 20.0, 20.0), 11.0, spacing)
    for b in (
        ball(shape, (20.0, 23.0, 20.0), 11.0, spacing),  # shifted in-plane
        ball(shape, (24.0, 20.0, 20.0), 11.0, spacing),  # shifted across slices: whole slices missing
        ndimage.binary_erosion(a, iterations=2),
        np.zeros_like(a),
    ):
        for tol in TOLERANCES:
            got = M.added_path_length(a, b, spacing, tol, **SF)
            assert got == pytest.approx(deepmind.apl(a, b, spacing, tol), rel=1e-9, abs=1e-9)
    assert M.added_path_length(a, a, spacing, 0.0, **SF) == 0.0


def test_added_path_length_of_a_square_is_its_perimeter():
    """A 10 x 6 pixel rectangle missed entirely: marching squares cut its 4 corners."""
    ref = np.zeros((1, 12, 14), bool)
    ref[0, 3:9, 2:12] = True
    sp = (3.0, 0.5, 2.0)
    corner = 0.5 * math.hypot(0.5, 2.0)
    # top and bottom runs: 9 pixel gaps of 2 mm each; sides: 5 gaps of 0.5 mm; 4 cut corners
    want = 2 * 9 * 2.0 + 2 * 5 * 0.5 + 4 * corner
    assert M.added_path_length(ref, np.zeros_like(ref), sp, 1.0, **SF) == pytest.approx(want)


# ------------------------------------------------------------------------------- real data
def _read(path):
    img = sitk.ReadImage(str(path))
    return sitk.GetArrayFromImage(img), tuple(reversed(img.GetSpacing()))  # (z, y, x) order


@pytest.mark.parametrize("patient", ["pt_21", "pt_24"])
def test_real_nested_targets(deepmind, data_dir, patient):
    """Clinical PTV70 inside PTV56 (OpenKBP, 3.9 × 3.9 × 2.5–3 mm voxels)."""
    v = data_dir / "volumes"
    p70, sp = _read(v / f"openkbp__{patient}__PTV70.nii.gz")
    p56, sp56 = _read(v / f"openkbp__{patient}__PTV56.nii.gz")
    assert sp == sp56
    for tol in TOLERANCES:
        assert_matches(deepmind, p70 > 0, p56 > 0, sp, tol)
        got = M.added_path_length(p56 > 0, p70 > 0, sp, tol, **SF)
        assert got == pytest.approx(deepmind.apl(p56 > 0, p70 > 0, sp, tol), rel=1e-9)


def test_real_ct_structures_against_their_fill(deepmind, data_dir):
    """The 31-label TotalSegmentator CT (0.98 × 0.98 × 2 mm): the three largest labels
    against rotflow's fill of every third slice."""
    from rotflow_cli.pipeline.fill import fill_volume

    arr, sp = _read(data_dir / "dicom" / "ts_ct_seg.nii.gz")
    labels = np.argsort(np.bincount(arr.ravel())[1:])[::-1][:3] + 1
    thinned = np.where((np.arange(arr.shape[0]) % 3 == 0)[:, None, None], arr, 0)
    filled, _ = fill_volume(thinned, sp, axis=0, labels=[int(x) for x in labels])
    for lab in labels:
        r, t = arr == lab, filled == lab
        got = assert_matches(deepmind, r, t, sp, 2.0)
        assert 0.5 < got["surface_dice"] < 1.0
        assert M.added_path_length(r, t, sp, 2.0, **SF) == pytest.approx(deepmind.apl(r, t, sp, 2.0), rel=1e-9)


# ----------------------------------------------------------------------- slices and options
def test_selected_slices_weight_the_surfels_between_them():
    a = np.zeros((6, 6, 6), bool)
    a[1:5, 1:5, 1:5] = True
    sp = (2.0, 1.0, 1.0)
    full = S.surfel_distances(a, a, sp)
    every = S.surfel_distances(a, a, sp, on=np.ones(6, bool))
    np.testing.assert_array_equal(np.sort(full.area_a), np.sort(every.area_a))
    # Slice 2 alone: its two corner planes (2 and 3) at half weight each.
    one = S.surfel_distances(a, a, sp, on=np.array([0, 0, 1, 0, 0, 0], bool))
    border, area = S.surfels(a, sp)
    assert one.area_a.sum() == pytest.approx(0.5 * area[2:4].sum())
    b = np.roll(a, 1, axis=2)
    m = M.surface_metrics(a, b, sp, 0.5, on=np.array([0, 0, 1, 0, 0, 0], bool), **SF)
    assert m["hd_mm"] == 1.0 and 0.0 < m["surface_dice"] < 1.0


def test_surface_model_is_an_enum_with_a_clear_error():
    a = np.zeros((3, 3, 3), bool)
    a[1, 1, 1] = True
    assert M.hd95(a, a, (1, 1, 1), surface=M.Surface.VOXELS) == 0.0
    with pytest.raises(ValueError, match="surface must be one of surfels, voxels"):
        M.hd95(a, a, (1, 1, 1), surface="mesh")
    with pytest.raises(ValueError, match="tolerance_mm"):
        M.surface_dice(a, a, (1, 1, 1), -1.0, **SF)


@settings(max_examples=60, deadline=None)
@given(small_pairs(), st.lists(st.booleans(), min_size=6, max_size=6))
def test_selected_slices_share_each_surfel_between_its_two_slices(pair, pick):
    """Scoring complementary sets of slices splits every surfel's area between them: areas
    and area-weighted distances of the two add up to those of the whole surface."""
    a, b, spacing = pair
    if not a.any() or not b.any():
        return
    on = np.array(pick[: a.shape[0]], bool)
    full = S.surfel_distances(a, b, spacing)
    parts = [S.surfel_distances(a, b, spacing, on=m) for m in (on, ~on)]
    for d, w in (("d_ab", "area_a"), ("d_ba", "area_b")):
        whole = getattr(full, w)
        assert sum(getattr(p, w).sum() for p in parts) == pytest.approx(whole.sum(), rel=1e-12)
        assert sum(np.dot(getattr(p, w), getattr(p, d)) for p in parts) == pytest.approx(
            np.dot(whole, getattr(full, d)), rel=1e-12, abs=1e-12)


def test_inplane_metrics_pool_deepmind_per_slice_distances(deepmind):
    """``inplane_surface_metrics`` (qa compare --drawn): DeepMind's 2-D surface distances of
    each selected slice, concatenated, through DeepMind's own HD95, surface Dice and mean;
    anisotropic pixels, a slice where the test is empty makes HD and MSD infinite."""
    rng = np.random.default_rng(3)
    sp = (2.5, 0.7, 1.3)
    a = ndimage.binary_opening(rng.random((6, 24, 20)) > 0.45, iterations=1)
    b = np.roll(a, (1, 2), axis=(1, 2)) | ndimage.binary_dilation(a, iterations=1) & (rng.random(a.shape) > 0.7)
    on = np.array([0, 1, 1, 0, 1, 1], bool)
    parts = {k: [] for k in ("distances_gt_to_pred", "distances_pred_to_gt", "surfel_areas_gt", "surfel_areas_pred")}
    for k in np.flatnonzero(on):
        d = deepmind._distances(a[k], b[k], sp[1:])
        for key in parts:
            parts[key].append(d[key])
    pooled = {key: np.concatenate(v) for key, v in parts.items()}
    order_g, order_p = np.argsort(pooled["distances_gt_to_pred"]), np.argsort(pooled["distances_pred_to_gt"])
    pooled = {"distances_gt_to_pred": pooled["distances_gt_to_pred"][order_g],
              "surfel_areas_gt": pooled["surfel_areas_gt"][order_g],
              "distances_pred_to_gt": pooled["distances_pred_to_gt"][order_p],
              "surfel_areas_pred": pooled["surfel_areas_pred"][order_p]}
    with deepmind._numpy1():
        want_hd95 = deepmind.sd.compute_robust_hausdorff(pooled, 95)
        want_sd = deepmind.sd.compute_surface_dice_at_tolerance(pooled, 1.5)
    w = np.concatenate([pooled["surfel_areas_gt"], pooled["surfel_areas_pred"]])
    d = np.concatenate([pooled["distances_gt_to_pred"], pooled["distances_pred_to_gt"]])
    got = M.inplane_surface_metrics(a, b, sp, 1.5, on=on)
    assert got["hd95_mm"] == pytest.approx(want_hd95, rel=1e-9)
    assert got["surface_dice"] == pytest.approx(want_sd, rel=1e-9)
    assert got["msd_mm"] == pytest.approx(float(np.dot(w, d) / w.sum()), rel=1e-9)
    assert got["hd_mm"] == pytest.approx(float(d.max()), rel=1e-9)
    gone = b.copy()
    gone[4] = False
    miss = M.inplane_surface_metrics(a, gone, sp, 1.5, on=on)
    assert math.isinf(miss["hd95_mm"]) and math.isinf(miss["msd_mm"]) and miss["surface_dice"] < got["surface_dice"]
