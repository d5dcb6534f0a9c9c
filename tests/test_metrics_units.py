"""Unit checks of rotflow_cli.geometry.metrics that the mutation run of metrics.py asked for.

Oracles: hand-computed Dice, contour lengths and volumes, and surfel corners found by
brute force (every corner of the pixel grid whose 2x2 neighbourhood holds pixels both in
and out of the mask) with distances by ``scipy.spatial.distance.cdist``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.distance import cdist

from rotflow_cli.geometry import metrics as M
from rotflow_cli.geometry import surfels as S


# --------------------------------------------------------------------------- dice
def test_dice_of_label_masks_counts_voxels_not_label_values():
    # Any nonzero label is "in": |A| = 2, |B| = 2, |A n B| = 1 -> 0.5, whatever the values.
    a = np.array([2, 2, 0, 0])
    b = np.array([0, 3, 3, 0])
    assert M.dice(a, b) == 0.5
    assert M.dice(a, np.array([0, 1, 1, 0], bool)) == 0.5
    assert M.dice(np.array([1, 1, 0, 0], bool), b) == 0.5
    assert M.dice(np.array([5, 0, 7]), np.array([1, 0, 1])) == 1.0


# --------------------------------------------------------------------------- surface_distances
def bf_corners(mask: np.ndarray, sp) -> np.ndarray:
    """Surfel corners of a 2-D mask (mm): corners whose four pixels are neither all in nor all out."""
    h, w = mask.shape
    pts = []
    for i in range(h + 1):
        for j in range(w + 1):
            vals = [
                bool(mask[r, c]) if 0 <= r < h and 0 <= c < w else False
                for r in (i - 1, i)
                for c in (j - 1, j)
            ]
            if any(vals) and not all(vals):
                pts.append((i * sp[0], j * sp[1]))
    return np.array(pts, float)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_surface_distances_default_model_is_surfels_corner_to_corner(seed):
    rng = np.random.default_rng(seed)
    a = rng.random((6, 7)) < 0.4
    b = rng.random((6, 7)) < 0.4
    a[2, 3] = b[4, 1] = True
    sp = (1.3, 0.6)
    expected = np.sort(cdist(bf_corners(a, sp), bf_corners(b, sp)).min(axis=1))
    got = M.surface_distances(a, b, sp)  # no surface given: the default, surfels
    np.testing.assert_allclose(np.sort(got), expected, rtol=0, atol=1e-9)
    np.testing.assert_allclose(
        np.sort(M.surface_distances(a, b, sp, surface="surfels")), expected, atol=1e-9
    )


def test_surface_distances_docstring_pair_default_surfels():
    a = np.zeros((1, 6), bool)
    a[0, 0] = True
    b = np.zeros((1, 6), bool)
    b[0, 3:5] = True
    assert sorted(M.surface_distances(a, b, (1.0, 2.0)).tolist()) == [4.0, 4.0, 6.0, 6.0]


# --------------------------------------------------------------------------- added path length
#: One 2x2 square per slice, in-plane spacing (1, 2) (rows 1 mm, columns 2 mm).
SP = (3.0, 1.0, 2.0)
#: Crack length of the square: 2 x 2 edges of 2 mm along the rows + 2 x 2 edges of 1 mm.
L_VOX = 12.0
#: Marching-squares contour: 4 corner cuts sqrt(0.5^2 + 1^2) + 2 sides of 2 mm + 2 of 1 mm.
L_SURF = 4 * math.sqrt(0.25 + 1.0) + 2 * 2.0 + 2 * 1.0


def squares(slices, n=5) -> np.ndarray:
    m = np.zeros((n, 4, 4), bool)
    for k in slices:
        m[k, 1:3, 1:3] = True
    return m


@pytest.mark.parametrize("surface,per_slice", [("surfels", L_SURF), ("voxels", L_VOX)])
def test_apl_against_empty_test_is_the_full_contour_length(surface, per_slice):
    ref = squares([1, 2, 3])
    got = M.added_path_length(ref, np.zeros_like(ref), SP, 0.0, surface=surface)
    assert got == pytest.approx(3 * per_slice, abs=1e-9)


@pytest.mark.parametrize("surface,per_slice", [("surfels", L_SURF), ("voxels", L_VOX)])
def test_apl_on_sums_only_the_selected_slices(surface, per_slice):
    ref = squares([1, 2, 3])
    test = np.zeros_like(ref)
    on = np.array([True, True, False, True, False])  # of the ref slices 1, 2, 3: 1 and 3
    got = M.added_path_length(ref, test, SP, 0.0, on=on, surface=surface)
    assert got == pytest.approx(2 * per_slice, abs=1e-9)
    on2 = np.array([False, False, True, False, True])  # only slice 2
    got2 = M.added_path_length(ref, test, SP, 0.0, on=on2, surface=surface)
    assert got2 == pytest.approx(per_slice, abs=1e-9)
    # The test drawn on slice 2 only: 1 and 3 are to be added, 2 not.
    test[2] = ref[2]
    assert M.added_path_length(ref, test, SP, 0.0, surface=surface) == pytest.approx(
        2 * per_slice, abs=1e-9
    )


@pytest.mark.parametrize("surface", ["surfels", "voxels"])
def test_apl_empty_reference_adds_nothing(surface):
    ref = np.zeros((3, 4, 4), bool)
    test = squares([0, 1], n=3)
    assert M.added_path_length(ref, test, SP, 0.0, surface=surface) == 0.0
    assert M.added_path_length(ref, ref, SP, 0.0, surface=surface) == 0.0


@pytest.mark.parametrize("surface", ["surfels", "voxels"])
def test_apl_negative_axis_is_the_same_axis(surface):
    rng = np.random.default_rng(5)
    ref = rng.random((4, 5, 6)) < 0.5
    test = rng.random((4, 5, 6)) < 0.5
    sp = (0.8, 1.1, 2.3)
    for neg, pos in ((-1, 2), (-2, 1), (-3, 0)):
        a = M.added_path_length(ref, test, sp, 0.5, axis=neg, surface=surface)
        b = M.added_path_length(ref, test, sp, 0.5, axis=pos, surface=surface)
        assert a == b
    # axis 2 is axis 0 of the arrays with that axis moved first (spacing moved along).
    c = M.added_path_length(
        np.moveaxis(ref, 2, 0),
        np.moveaxis(test, 2, 0),
        (2.3, 0.8, 1.1),
        0.5,
        axis=0,
        surface=surface,
    )
    assert M.added_path_length(ref, test, sp, 0.5, axis=-1, surface=surface) == pytest.approx(
        c, abs=1e-9
    )


def one_pixel_pair():
    ref = np.zeros((1, 5, 6), bool)
    ref[0, 2, 2] = True
    test = np.zeros((1, 5, 6), bool)
    test[0, 2, 3] = True  # one column (1 mm) over
    return ref, test


def test_apl_surfels_distance_equal_to_tolerance_counts_as_within():
    # Ref corners at 1 mm from the test's nearest corner: the two left ones, each a corner
    # cut of length sqrt(0.5^2 + 0.5^2); the two right ones are shared (0 mm).
    ref, test = one_pixel_pair()
    sp = (1.0, 1.0, 1.0)
    cut = math.sqrt(0.5)
    assert M.added_path_length(ref, test, sp, 0.5) == pytest.approx(2 * cut)
    assert M.added_path_length(ref, test, sp, 1.0 - 1e-6) == pytest.approx(2 * cut)
    # 1 mm is within 1e-9 of the tolerance 1 - 1e-9: within it (DISTANCE_EPS_MM).
    assert M.added_path_length(ref, test, sp, 1.0 - 1e-9) == 0.0
    assert M.added_path_length(ref, test, sp, 1.0) == 0.0


def test_apl_voxels_distance_equal_to_tolerance_counts_as_within():
    ref, test = one_pixel_pair()
    sp = (1.0, 1.0, 1.0)
    # The ref pixel is 1 mm from the test pixel; its crack length is 4 edges of 1 mm.
    assert M.added_path_length(ref, test, sp, 1.0 - 1e-6, surface="voxels") == 4.0
    assert M.added_path_length(ref, test, sp, 1.0 - 1e-9, surface="voxels") == 0.0
    assert M.added_path_length(ref, test, sp, 1.0, surface="voxels") == 0.0


# --------------------------------------------------------------------------- volume
def test_volume_ml_converts_spacing_as_the_other_metrics_do():
    # _check_pair takes whatever np.asarray(spacing, float) takes (e.g. header strings).
    m = np.ones((2, 2, 2), bool)
    assert M.volume_ml(m, ("0.5", "0.5", "2.0")) == pytest.approx(8 * 0.5 / 1000.0)
    assert M.hausdorff(m, m, ("0.5", "0.5", "2.0")) == 0.0
    assert M.volume_ml(m, (1, 1, 2)) == pytest.approx(0.016)


# --------------------------------------------------------------------------- surface_metrics
def bf_corner_codes(mask: np.ndarray) -> dict[tuple[int, int], int]:
    """Code of every border corner: bit 2*k0 + k1 set when pixel (i - 1 + k0, j - 1 + k1) is in."""
    h, w = mask.shape
    out = {}
    for i in range(h + 1):
        for j in range(w + 1):
            code = 0
            for k0 in (0, 1):
                for k1 in (0, 1):
                    r, c = i - 1 + k0, j - 1 + k1
                    if 0 <= r < h and 0 <= c < w and mask[r, c]:
                        code |= 1 << (2 * k0 + k1)
            if code not in (0, 15):
                out[(i, j)] = code
    return out


def bf_metrics_surfels_2d(a, b, sp, tol):
    table = S.element_table(sp)  # lengths of the 16 marching-squares codes (tested in test_surfels)
    ca, cb = bf_corner_codes(a), bf_corner_codes(b)
    pa = np.array([(i * sp[0], j * sp[1]) for i, j in ca], float)
    pb = np.array([(i * sp[0], j * sp[1]) for i, j in cb], float)
    wa = np.array([table[c] for c in ca.values()])
    wb = np.array([table[c] for c in cb.values()])
    dab = cdist(pa, pb).min(axis=1)
    dba = cdist(pb, pa).min(axis=1)

    def p95(d, w):
        order = sorted(range(d.size), key=lambda i: (d[i], w[i]))
        cum = 0.0
        for i in order:
            cum += w[i]
            if cum / w.sum() >= 0.95 - 1e-12:
                return d[i]
        return d[order[-1]]

    d = np.concatenate([dab, dba])
    w = np.concatenate([wa, wb])
    return {
        "hd_mm": d.max(),
        "hd95_mm": max(p95(dab, wa), p95(dba, wb)),
        "msd_mm": float((w * d).sum() / w.sum()),
        "surface_dice": float(w[d <= tol + 1e-9].sum() / w.sum()),
    }


@pytest.mark.parametrize("seed", [3, 4, 5, 6])
def test_surface_metrics_surfels_2d_against_brute_force(seed):
    rng = np.random.default_rng(seed)
    a = np.zeros((9, 10), bool)
    b = np.zeros((9, 10), bool)
    a[1:6, 2:7] = rng.random((5, 5)) < 0.7
    b[3:8, 1:5] = rng.random((5, 4)) < 0.7  # different sizes: the two directions differ
    a[2, 3] = b[5, 2] = True
    sp = (0.9, 1.7)
    tol = 1.5
    got = M.surface_metrics(a, b, sp, tol)
    exp = bf_metrics_surfels_2d(a, b, sp, tol)
    assert set(got) == set(exp)
    for k in exp:
        assert got[k] == pytest.approx(exp[k], abs=1e-9), k
    assert M.hausdorff(a, b, sp) == pytest.approx(exp["hd_mm"], abs=1e-9)
    assert M.hd95(a, b, sp) == pytest.approx(exp["hd95_mm"], abs=1e-9)
    assert M.mean_surface_distance(a, b, sp) == pytest.approx(exp["msd_mm"], abs=1e-9)
    assert M.surface_dice(a, b, sp, tol) == pytest.approx(exp["surface_dice"], abs=1e-9)


@pytest.mark.parametrize("surface", ["surfels", "voxels"])
def test_surface_metrics_on_slices_without_surface_is_perfect(surface):
    a = np.zeros((7, 6, 6), bool)
    b = np.zeros((7, 6, 6), bool)
    a[3, 1:4, 1:4] = True
    b[3, 2:5, 2:4] = True
    on = np.array([True, False, False, False, False, False, True])
    got = M.surface_metrics(a, b, (2.0, 1.0, 0.5), 0.5, on=on, surface=surface)
    assert got == {"hd_mm": 0.0, "hd95_mm": 0.0, "msd_mm": 0.0, "surface_dice": 1.0}
    # The same masks scored on slice 3 are not perfect.
    on3 = np.zeros(7, bool)
    on3[3] = True
    assert M.surface_metrics(a, b, (2.0, 1.0, 0.5), 0.5, on=on3, surface=surface)["hd_mm"] > 0


def test_surface_metrics_voxels_on_one_side_only_against_brute_force():
    # a on slices 1-2, b on slices 1-4; scored on slice 4 only: b's surface voxels there
    # against a's whole surface (a has no surface on slice 4).
    a = np.zeros((6, 5, 5), bool)
    b = np.zeros((6, 5, 5), bool)
    a[1:3, 1:4, 1:4] = True
    b[1:5, 1:3, 1:4] = True
    sp = np.array([1.5, 0.7, 1.2])
    on = np.zeros(6, bool)
    on[4] = True
    sa = [p for p in np.argwhere(a) if any(not _in(a, p + o) for o in _FACES)]
    sb4 = [p for p in np.argwhere(b) if p[0] == 4 and any(not _in(b, p + o) for o in _FACES)]
    d = cdist(np.array(sb4) * sp, np.array(sa) * sp).min(axis=1)
    got = M.surface_metrics(a, b, sp, 1.6, on=on, surface="voxels")
    assert got["hd_mm"] == pytest.approx(d.max())
    assert got["msd_mm"] == pytest.approx(d.mean())
    assert got["hd95_mm"] == pytest.approx(np.percentile(d, 95))
    assert got["surface_dice"] == pytest.approx(np.mean(d <= 1.6))


_FACES = [
    np.array(o) for o in [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]
]


def _in(m, p):
    return all(0 <= p[i] < m.shape[i] for i in range(m.ndim)) and bool(m[tuple(p)])


@pytest.mark.parametrize("surface", ["surfels", "voxels"])
def test_surface_metrics_empty_masks(surface):
    e = np.zeros((3, 4, 4), bool)
    m = e.copy()
    m[1, 1:3, 1:3] = True
    sp = (1.0, 1.0, 1.0)
    both = {"hd_mm": 0.0, "hd95_mm": 0.0, "msd_mm": 0.0, "surface_dice": 1.0}
    one = {"hd_mm": math.inf, "hd95_mm": math.inf, "msd_mm": math.inf, "surface_dice": 0.0}
    assert M.surface_metrics(e, e, sp, 1.0, surface=surface) == both
    assert M.surface_metrics(m, e, sp, 1.0, surface=surface) == one
    assert M.surface_metrics(e, m, sp, 1.0, surface=surface) == one
    assert M.hausdorff(e, e, sp, surface=surface) == 0.0
    assert M.hausdorff(e, m, sp, surface=surface) == math.inf
    assert M.hd95(m, e, sp, surface=surface) == math.inf


def test_argument_checks():
    a = np.zeros((3, 4), bool)
    with pytest.raises(ValueError, match="same shape"):
        M.hausdorff(a, np.zeros((3, 5), bool), (1.0, 1.0))
    with pytest.raises(ValueError, match="one value per axis"):
        M.hausdorff(a, a, (1.0, 1.0, 1.0))
    for bad in [(0.0, 1.0), (-1.0, 1.0), (math.inf, 1.0), (math.nan, 1.0)]:
        with pytest.raises(ValueError, match="positive and finite"):
            M.hausdorff(a, a, bad)
    for bad in [-0.1, math.nan, math.inf]:
        with pytest.raises(ValueError, match="tolerance_mm must be >= 0"):
            M.surface_dice(a, a, (1.0, 1.0), bad)
    assert M.surface_dice(a, a, (1.0, 1.0), 0.0) == 1.0
    with pytest.raises(ValueError, match="surface must be one of surfels, voxels, got 'mesh'"):
        M.surface_metrics(a, a, (1.0, 1.0), 0.0, surface="mesh")
    m = a.copy()
    m[1, 1] = True
    with pytest.raises(ValueError, match="surface must be one of"):
        M.hausdorff(m, m, (1.0, 1.0), surface="mesh")
    assert M.Surface.coerce(M.Surface.VOXELS) is M.Surface.VOXELS
    assert M.Surface.coerce("surfels") is M.Surface.SURFELS


@pytest.mark.parametrize("surface", ["surfels", "voxels"])
def test_float_and_label_masks_score_as_their_bool_masks(surface):
    # Masks read as float 0/1 (or labels 1 and 2 side by side) are masks of their nonzero voxels.
    rng = np.random.default_rng(9)
    ref = rng.random((3, 6, 6)) < 0.5
    test = rng.random((3, 6, 6)) < 0.5
    sp = (2.0, 0.8, 1.1)
    want = M.added_path_length(ref, test, sp, 0.9, surface=surface)
    assert want > 0
    assert M.added_path_length(ref.astype(float), test, sp, 0.9, surface=surface) == want
    assert M.added_path_length(ref, test.astype(float), sp, 0.9, surface=surface) == want
    labels = ref.astype(np.int64) * rng.integers(1, 3, ref.shape)
    assert set(np.unique(labels)) == {0, 1, 2}
    assert M.added_path_length(labels, test, sp, 0.9, surface=surface) == want
    fa = M.surface_metrics(ref.astype(float), test.astype(float), sp, 0.9, surface=surface)
    assert fa == M.surface_metrics(ref, test, sp, 0.9, surface=surface)


@pytest.mark.parametrize("surface", ["surfels", "voxels"])
def test_spacing_as_a_column_array(surface):
    rng = np.random.default_rng(11)
    ref = rng.random((3, 5, 6)) < 0.5
    test = rng.random((3, 5, 6)) < 0.5
    col = np.array([[2.0], [0.8], [1.1]])
    for axis in (0, 1, 2):
        want = M.added_path_length(ref, test, (2.0, 0.8, 1.1), 0.9, axis=axis, surface=surface)
        assert M.added_path_length(ref, test, col, 0.9, axis=axis, surface=surface) == want
    assert M.surface_metrics(ref, test, col, 0.9, surface=surface) == M.surface_metrics(
        ref, test, (2.0, 0.8, 1.1), 0.9, surface=surface
    )


def one_pixel_pair_2d():
    a = np.zeros((5, 6), bool)
    a[2, 2] = True
    b = np.zeros((5, 6), bool)
    b[2, 3] = True  # one column (1 mm) over
    return a, b


def test_surface_dice_distance_equal_to_tolerance_counts_as_within():
    a, b = one_pixel_pair_2d()
    sp = (1.0, 1.0)
    # voxels: d(a->b) = d(b->a) = [1]; surfels: each pixel's two far corners at 1, near ones at 0.
    for surface, below in (("voxels", 0.0), ("surfels", 0.5)):
        assert M.surface_dice(a, b, sp, 1.0, surface=surface) == 1.0
        assert M.surface_dice(a, b, sp, 1.0 - 1e-9, surface=surface) == 1.0  # within eps
        assert M.surface_dice(a, b, sp, 1.0 - 1e-6, surface=surface) == pytest.approx(below)


@pytest.mark.parametrize("seed", [24, 22])
def test_surface_metrics_voxels_hd95_against_brute_force(seed):
    rng = np.random.default_rng(seed)
    a = np.zeros((4, 9, 9), bool)
    b = np.zeros((4, 9, 9), bool)
    a[0:3, 1:7, 1:6] = rng.random((3, 6, 5)) < 0.8
    b[1:4, 2:9, 3:9] = rng.random((3, 7, 6)) < 0.8
    sp = np.array([2.2, 0.7, 1.3])

    def surf(m):
        return [p for p in np.argwhere(m) if any(not _in(m, p + o) for o in _FACES)]

    pa, pb = np.array(surf(a)) * sp, np.array(surf(b)) * sp
    dab, dba = cdist(pa, pb).min(axis=1), cdist(pb, pa).min(axis=1)
    exp = max(np.percentile(dab, 95), np.percentile(dba, 95))
    assert exp != max(np.percentile(dab, 96), np.percentile(dba, 96))
    got = M.surface_metrics(a, b, sp, 1.0, surface="voxels")
    assert got["hd95_mm"] == pytest.approx(exp, abs=1e-9)
    assert M.hd95(a, b, sp, surface="voxels") == pytest.approx(exp, abs=1e-9)
    assert got["hd_mm"] == pytest.approx(max(dab.max(), dba.max()), abs=1e-9)
    d = np.concatenate([dab, dba])
    assert got["msd_mm"] == pytest.approx(d.mean(), abs=1e-9)
    assert got["surface_dice"] == pytest.approx(np.mean(d <= 1.0 + 1e-9), abs=1e-12)
