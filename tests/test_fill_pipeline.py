"""The fill pipeline on small volumes, and a regression test on real volumes."""

from __future__ import annotations

import numpy as np
import pytest
import SimpleITK as sitk

from rotflow_cli.errors import AxisError, InputError
from rotflow_cli.pipeline.fill import detect_axis, fill_volume


def _vol():
    a = np.zeros((9, 20, 20), np.uint8)
    a[0, 5:10, 5:10] = 1
    a[4, 6:11, 6:11] = 1
    a[8, 7:12, 7:12] = 1
    a[2, 14:18, 14:18] = 2
    a[6, 14:18, 12:16] = 2
    return a


def test_fills_gaps_and_keeps_drawn_voxels():
    a = _vol()
    out, rep = fill_volume(a, (2.0, 1.0, 1.0), axis=0)
    assert out.dtype == a.dtype
    assert (out[a != 0] == a[a != 0]).all()
    for z in range(9):
        assert (out[z] == 1).any()
    assert not (out[:2] == 2).any() and not (out[7:] == 2).any()  # no extrapolation
    assert all((out[z] == 2).any() for z in range(2, 7))
    assert set(np.unique(out)) <= {0, 1, 2}
    assert rep.filled_slices == 6 + 3


def test_only_selected_labels():
    a = _vol()
    out, _ = fill_volume(a, (2.0, 1.0, 1.0), axis=0, labels=[2])
    assert ((out == 1) == (a == 1)).all()
    assert (out[3] == 2).any()


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_any_axis(axis):
    a = np.moveaxis(_vol(), 0, axis).copy()
    spacing = np.roll((2.0, 1.0, 1.0), axis)
    assert detect_axis(a) == axis
    out, _ = fill_volume(a, spacing, axis=axis)
    ref, _ = fill_volume(_vol(), (2.0, 1.0, 1.0), axis=0)
    assert (np.moveaxis(out, axis, 0) == ref).all()


def test_uneven_positions_set_t():
    a = np.zeros((3, 30, 30), np.uint8)
    a[0, 10:14, 2:6] = 1
    a[2, 10:14, 22:26] = 1
    near, _ = fill_volume(a, (1, 1, 1), axis=0, positions=[0.0, 1.0, 4.0])  # t = 1/4
    cols = np.flatnonzero(near[1].any(axis=0))
    assert abs(cols.mean() - (3.5 + 0.25 * 20)) <= 1.0
    with pytest.raises(InputError, match="increase"):
        fill_volume(a, (1, 1, 1), axis=0, positions=[0.0, 2.0, 1.0])


def test_conflict_rule_is_deterministic_and_documented():
    a = np.zeros((3, 20, 20), np.uint8)
    a[0, 2:12, 2:12] = 1
    a[2, 2:12, 2:12] = 1
    a[0, 5:9, 5:9] = 2  # drawn inside label 1 (label 1 has a hole there)
    a[2, 4:10, 4:10] = 2
    out1, _ = fill_volume(a, (1, 1, 1), axis=0)
    out2, _ = fill_volume(a, (1, 1, 1), axis=0)
    assert (out1 == out2).all()
    # the smaller structure stays on top inside the larger one
    assert (out1[1, 6:8, 6:8] == 2).all()


def _discs(n, drawn):
    """Label 1, a small disc drawn on slices ``drawn[1]`` at y = 12, crossing from x = 10 to 50;
    label 2, a larger disc at x = 30 drawn on slices ``drawn[2]``."""
    yy, xx = np.mgrid[0:40, 0:60]
    a = np.zeros((n, 40, 60), np.uint8)
    for z in drawn[2]:
        a[z][(yy - 20) ** 2 + (xx - 30) ** 2 <= 8**2] = 2
    for z in drawn[1]:
        a[z][((yy - 12) ** 2 + (xx - 10 - 40 * z / (n - 1)) ** 2 <= 5**2) & (a[z] == 0)] = 1
    return a


def test_contested_voxels_go_to_the_shorter_gap_then_to_the_smaller_structure():
    """Label 1 bridged across 16 mm (drawn on slices 0 and 8 only) and label 2 filled
    across 8 mm claim the same voxels on slices 3 and 5: the shorter gap (label 2) wins.
    Drawn on the same slices, the smaller structure (label 1) wins them, as before."""
    sp = (2.0, 1.0, 1.0)
    bridged = _discs(9, {1: [0, 8], 2: [0, 4, 8]})
    same = _discs(9, {1: [0, 4, 8], 2: [0, 4, 8]})
    for arr, winner in ((bridged, 2), (same, 1)):
        out, rep = fill_volume(arr, sp, axis=0, order=1)
        one = fill_volume(np.where(arr == 1, 1, 0).astype(np.uint8), sp, axis=0, order=1)[0] == 1
        two = fill_volume(np.where(arr == 2, 2, 0).astype(np.uint8), sp, axis=0, order=1)[0] == 2
        both = one & two & (arr == 0)
        assert both[3].any() and both[5].any() and rep.conflicts > 0
        assert np.all(out[both] == winner), winner


def test_axis_ambiguity_is_an_error():
    a = np.zeros((5, 5, 5), np.uint8)
    a[0, 0, 0] = a[0, 0, 2] = 1  # one gap slice along x, label 1
    a[2, 2, 0] = a[2, 4, 0] = 2  # one gap slice along y, label 2
    with pytest.raises(AxisError, match="--axis"):
        detect_axis(a)


def test_rejects_bad_axis():
    with pytest.raises(AxisError):
        fill_volume(np.zeros((3, 3, 3), np.uint8), (1, 1, 1), axis=3)


def _dice(a, b):
    return 2 * (a & b).sum() / max(a.sum() + b.sum(), 1)


@pytest.mark.parametrize(
    "name,label,k,threshold",
    [  # thresholds about 0.01 below what was measured (rotational / sdf):
        ("slicerrt_prostate_phantom__Bladder", 1, 3, 0.95),  # 0.962 / 0.962
        ("slicerrt_prostate_phantom__Rectum", 1, 5, 0.875),  # 0.888 / 0.882
        ("openkbp__pt_21__SpinalCord", 1, 3, 0.875),  # 0.890 / 0.833
        ("openkbp__pt_22__Mandible", 1, 3, 0.87),  # 0.883 / 0.866
        ("ts_ct_total_3mm", None, 3, 0.875),  # 0.890 / 0.860 (first 12 labels)
    ],
)
def test_regression_on_real_volumes(data_dir, name, label, k, threshold):
    """Drop slices of real structures, fill them back, and score only the dropped ones;
    rotational flows must reach the threshold and be no worse than shape-based."""
    img = sitk.ReadImage(str(data_dir / "volumes" / f"{name}.nii.gz"))
    full = sitk.GetArrayFromImage(img)
    spacing = img.GetSpacing()[::-1]
    labels = [label] if label else [int(v) for v in np.unique(full)[1:]][:12]
    sparse = np.zeros_like(full)
    dropped = {}
    for lab in labels:
        m = full == lab
        zs = np.flatnonzero(m.any(axis=(1, 2)))
        keep = np.zeros(full.shape[0], bool)
        keep[np.arange(zs[0], zs[-1] + 1, k)] = True
        keep[zs[-1]] = True
        sparse[keep[:, None, None] & m] = lab
        dropped[lab] = np.setdiff1d(np.arange(zs[0], zs[-1] + 1), np.flatnonzero(keep))
    means = {}
    for method in ("rotational", "sdf"):
        out, _ = fill_volume(sparse, spacing, axis=0, method=method)
        scores = [_dice(full[d] == lab, out[d] == lab) for lab, d in dropped.items() if d.size]
        means[method] = np.mean(scores)
    assert means["rotational"] >= threshold, means
    assert means["rotational"] >= means["sdf"] - 0.002, means


def test_every_keeps_drawn_empty_slices_empty():
    a = np.zeros((7, 24, 24), np.uint8)
    a[0, 4:16, 4:16] = 1  # drawn on 0, 3, 6; slice 3 drawn empty (the structure restarts)
    a[6, 6:18, 6:18] = 1
    bridged, _ = fill_volume(a, (2.0, 1.0, 1.0), axis=0)
    assert bridged[3].any()
    out, rep = fill_volume(a, (2.0, 1.0, 1.0), axis=0, every=3)
    assert not out[3].any() and (out[a != 0] == a[a != 0]).all()
    areas = [int((out[z] == 1).sum()) for z in range(7)]
    assert areas[0] > areas[1] > areas[2] > 0 and 0 < areas[4] < areas[5] < areas[6]
    # the area falls about linearly to zero at the empty drawn slice (t = 1/3, 2/3)
    assert abs(areas[1] / areas[0] - 2 / 3) < 0.02 and abs(areas[2] / areas[0] - 1 / 3) < 0.02
    # gaps between two drawn non-empty slices are filled as without --every
    b = np.zeros((7, 24, 24), np.uint8)
    b[0, 4:16, 4:16] = b[3, 5:17, 5:17] = b[6, 6:18, 6:18] = 1
    assert np.array_equal(fill_volume(b, (2.0, 1.0, 1.0), axis=0, every=3)[0], fill_volume(b, (2.0, 1.0, 1.0), axis=0)[0])
    with pytest.raises(InputError, match="every"):
        fill_volume(a, (2.0, 1.0, 1.0), axis=0, every=1)


def test_every_on_real_vertebrae(data_dir):
    """ts_ct_vertebrae_body_3mm at k=3: label 2 (the discs) ends and restarts between drawn
    slices, label 1 (the bodies) runs through. Told the drawing step, rotflow keeps the
    discs' empty drawn slices empty (bodies 0.853, discs 0.551 measured). Not told, the
    discs are bridged across the slices where they are absent, but the bridged fills lose
    the voxels they contest to the bodies' fills across shorter gaps (bodies 0.874, discs
    0.613; 0.710 / 0.454 when the smaller structure won every contested voxel)."""
    from cases import sparsify

    img = sitk.ReadImage(str(data_dir / "volumes" / "ts_ct_vertebrae_body_3mm.nii.gz"))
    full = sitk.GetArrayFromImage(img)
    sparse, dropped = sparsify(full, 3)
    dice, outs = {}, {}
    for every in (None, 3):
        outs[every], _ = fill_volume(sparse, img.GetSpacing()[::-1], axis=0, every=every)
        dice[every] = {lab: _dice(full[d] == lab, outs[every][d] == lab) for lab, d in dropped.items()}
    assert dice[3][1] >= 0.845 and dice[3][2] >= 0.54, dice
    assert dice[None][1] >= 0.865 and dice[None][2] >= 0.60, dice
    zs = np.flatnonzero((sparse == 2).any(axis=(1, 2)))
    series = np.arange(zs[0], zs[-1] + 1, 3)
    empty = [z for z in series if not (sparse[z] == 2).any()]
    assert empty and not (outs[3][empty] == 2).any()  # drawn empty, kept empty
    assert (outs[None][empty] == 2).any()  # bridged when not told


#: The structures that lost to shape-based by more than 0.02 Dice (benchmarks/RESULTS.md,
#: "Per structure, against the best peer"), at k = 3 and 5: (case, label, k, rotflow, sdf),
#: first measured with `python benchmarks/bench_accuracy.py --k 3 5 --methods rotflow rotflow-sdf
#: nearest --only real --cases ts_mr_total_3mm ts_ct_vertebrae_body_3mm ts_ct_total_1mm_dicomgrid`.
#: Why they lose is in RESULTS.md (planes repeated in pairs; structures that end and restart
#: between drawn slices). Where issue 11 (--order 3, the shorter-gap rule where labels meet)
#: improved both a structure's Dice and its margin, the pin holds the new measured numbers
#: (`... --methods rotflow rotflow-sdf ...` as in "Through the stack"; old ones in comments).
LOSSES = [
    ("ts_ct_total_1mm_dicomgrid", 8, 5, 0.8477, 0.8460),  # was 0.8136, 0.8460
    ("ts_ct_total_1mm_dicomgrid", 63, 5, 0.9262, 0.9472),
    ("ts_ct_total_1mm_dicomgrid", 70, 5, 0.9264, 0.9467),  # was 0.9239
    ("ts_ct_total_1mm_dicomgrid", 98, 3, 0.8551, 0.8665),  # was 0.8436
    ("ts_ct_total_1mm_dicomgrid", 101, 3, 0.8107, 0.8260),  # was 0.8037
    ("ts_ct_total_1mm_dicomgrid", 102, 3, 0.7636, 0.8488),
    ("ts_ct_total_1mm_dicomgrid", 103, 3, 0.7222, 0.8438),
    ("ts_ct_total_1mm_dicomgrid", 103, 5, 0.7222, 0.8438),
    ("ts_ct_total_1mm_dicomgrid", 110, 3, 0.8017, 0.8698),  # was 0.8004
    ("ts_ct_total_1mm_dicomgrid", 110, 5, 0.7884, 0.8230),  # was 0.7857
    ("ts_ct_total_1mm_dicomgrid", 113, 3, 0.7718, 0.8582),  # was 0.7696
    ("ts_ct_total_1mm_dicomgrid", 113, 5, 0.7888, 0.8004),  # was 0.7773
    ("ts_ct_vertebrae_body_3mm", 1, 3, 0.8758, 0.8673),  # was 0.7101, 0.7758
    ("ts_ct_vertebrae_body_3mm", 1, 5, 0.7700, 0.7782),  # was 0.6222, 0.6591
    ("ts_mr_total_3mm", 19, 3, 0.8568, 0.8400),  # was 0.7275, 0.7563
    ("ts_mr_total_3mm", 20, 3, 0.3015, 0.3309),  # was 0.2160, 0.2654
    ("ts_mr_total_3mm", 20, 5, 0.3501, 0.3501),  # was 0.2986, 0.3255
]


@pytest.mark.parametrize("case,k", sorted({(c, k) for c, _, k, _, _ in LOSSES}))
def test_losses_to_shape_based_do_not_grow(data_dir, case, k):
    """Each structure that loses to shape-based today keeps at least today's Dice and today's
    margin to shape-based on the same input (within 0.01): a change may close the gap, not widen it."""
    from cases import sparsify as drop_slices

    img = sitk.ReadImage(str(data_dir / "volumes" / f"{case}.nii.gz"))
    full = sitk.GetArrayFromImage(img)
    spacing = img.GetSpacing()[::-1]
    sparse, dropped = drop_slices(full, k)
    # shape-based as the peer it was measured as: the linear blend (--order 1)
    out = {m: fill_volume(sparse, spacing, axis=0, method=m, order=1 if m == "sdf" else 3)[0] for m in ("rotational", "sdf")}
    for c, lab, kk, rot_then, sdf_then in LOSSES:
        if (c, kk) != (case, k):
            continue
        d = dropped[lab]
        rot, sdf = (_dice(full[d] == lab, out[m][d] == lab) for m in ("rotational", "sdf"))
        assert rot >= rot_then - 0.01, (lab, rot, rot_then)
        assert rot - sdf >= (rot_then - sdf_then) - 0.01, (lab, rot, sdf, rot_then - sdf_then)
