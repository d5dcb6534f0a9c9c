"""``rotflow qa check``: mis-drawn slices and other drawing errors on real structures."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
import SimpleITK as sitk
from click.testing import CliRunner
from scipy import ndimage

from rotflow_cli.cli import main
from rotflow_cli.errors import ExitCode
from rotflow_cli.pipeline.qa.check import FindingKind, check_structure
from rotflow_cli.pipeline.qa.polygons import polygon_problems
from rotflow_cli.pipeline.qa.structures import Structure

PHANTOM = "volumes/slicerrt_prostate_phantom__{}.nii.gz"  # 1 x 1 x 2.5 mm
BLADDER, RECTUM = 1, 2


def _write(array, like, path):
    img = sitk.GetImageFromArray(np.ascontiguousarray(array.astype(np.uint8)))
    img.CopyInformation(like)
    sitk.WriteImage(img, str(path))


@pytest.fixture(scope="module")
def phantom(data_dir, tmp_path_factory):
    """Bladder and rectum of a real planning-system contour set, in one label image."""
    tmp = tmp_path_factory.mktemp("qa_check")
    img = sitk.ReadImage(str(data_dir / PHANTOM.format("Bladder")))
    bladder = sitk.GetArrayFromImage(img) > 0
    rectum = sitk.GetArrayFromImage(sitk.ReadImage(str(data_dir / PHANTOM.format("Rectum")))) > 0
    labels = np.zeros(bladder.shape, np.uint8)
    labels[rectum] = RECTUM
    labels[bladder & ~rectum] = BLADDER
    clean = tmp / "clean.nii.gz"
    _write(labels, img, clean)
    (tmp / "clean.labels.json").write_text(json.dumps({"1": "Bladder", "2": "Rectum"}))
    zs = np.flatnonzero(bladder.any(axis=(1, 2)))
    k = int(zs[len(zs) // 2])
    assert img.GetSpacing()[0] == pytest.approx(1.0)
    shifted = labels.copy()
    sl = shifted[k]
    moved = np.roll(sl == BLADDER, 10, axis=1)  # 10 columns = 10 mm along x
    sl[sl == BLADDER] = 0
    sl[moved & (sl == 0)] = BLADDER
    bad = tmp / "misdrawn.nii.gz"
    _write(shifted, img, bad)
    (tmp / "misdrawn.labels.json").write_text(json.dumps({"1": "Bladder", "2": "Rectum"}))
    return dict(dir=tmp, clean=clean, bad=bad, slice=k, labels=labels, image=img)


def _check(path, *extra):
    return CliRunner().invoke(main, ["qa", "check", str(path), *extra], catch_exceptions=False)


def test_clean_real_structures_pass(phantom):
    out = phantom["dir"] / "clean.json"
    res = _check(phantom["clean"], "--json", str(out), "--fail-on", "warning")
    assert res.exit_code == 0, res.output
    data = json.loads(out.read_text())
    assert data["errors"] == 0 and data["warnings"] == 0
    names = {s["label"]: s["name"] for s in data["structures"]}
    assert names == {BLADDER: "Bladder", RECTUM: "Rectum"}
    # every inner drawn slice was predicted from its neighbours
    bladder = next(s for s in data["structures"] if s["label"] == BLADDER)
    assert len(bladder["consistency"]) == bladder["drawn_slices"] - 2
    assert max(c["msd_mm"] for c in bladder["consistency"]) < 3.0


def test_check_files_reports_progress_per_structure(phantom):
    from rotflow_cli.pipeline.qa.check import check_files

    calls = []
    res = check_files(phantom["clean"], progress=lambda done, total: calls.append((done, total)))
    assert calls == [(0, 2), (1, 2), (2, 2)] and len(res.structures) == 2


def test_misdrawn_slice_is_flagged_and_gates(phantom):
    out = phantom["dir"] / "bad.json"
    res = _check(phantom["bad"], "--json", str(out))
    assert res.exit_code == ExitCode.FINDINGS, res.output
    data = json.loads(out.read_text())
    by_label = {s["label"]: s for s in data["structures"]}
    errors = [f for f in by_label[BLADDER]["findings"] if f["severity"] == "error"]
    assert [(f["kind"], f["slices"]) for f in errors] == [("inconsistent_slice", [phantom["slice"]])]
    assert errors[0]["value"] > 5.0  # mean surface distance to the prediction, mm
    assert by_label[RECTUM]["findings"] == []
    assert f"slice {phantom['slice']}" in res.output and "Bladder" in res.output
    # the slices beside the mis-drawn one are not blamed for it
    flagged = {f["slices"][0] for f in errors}
    assert phantom["slice"] - 1 not in flagged and phantom["slice"] + 1 not in flagged


def test_fail_on_levels(phantom, tmp_path):
    labels = phantom["labels"].copy()
    zs = np.flatnonzero((labels == RECTUM).any(axis=(1, 2)))
    gap = int(zs[len(zs) // 2])
    labels[gap][labels[gap] == RECTUM] = 0  # a slice left out where the rectum goes on: an error
    path = tmp_path / "gap.nii.gz"
    _write(labels, phantom["image"], path)
    res = _check(path)
    assert res.exit_code == ExitCode.FINDINGS, res.output
    assert "error" in res.output and "where the structure goes on" in res.output and str(gap) in res.output
    labels = phantom["labels"].copy()
    k = int(zs[len(zs) // 2])
    rr, cc = np.nonzero(labels[k] == RECTUM)
    labels[k, rr.min() - 12: rr.min() - 10, cc.min(): cc.min() + 2] = RECTUM  # 4 mm² beside: a warning
    path = tmp_path / "speck.nii.gz"
    _write(labels, phantom["image"], path)
    res = _check(path)
    assert res.exit_code == 0, res.output
    assert "warning" in res.output and "mm²" in res.output
    res = _check(path, "--fail-on", "warning")
    assert res.exit_code == ExitCode.FINDINGS


def test_gap_between_parts_that_do_not_overlap_is_a_warning():
    """Vertebrae: separate parts with an empty slice between them are not a left-out slice."""
    m = np.zeros((12, 30, 30), bool)
    m[0:5, 5:12, 5:12] = True
    m[6:12, 18:25, 18:25] = True
    found = check_structure(Structure(1, "v"), m, (2.0, 1.0, 1.0)).findings
    assert [(f.kind, f.slices) for f in found if f.kind in (FindingKind.GAP, FindingKind.SKIPPED_SLICES)] \
        == [(FindingKind.SKIPPED_SLICES, [5])]
    m[6:12] = np.roll(m[6:12], -13, axis=(1, 2))  # now the parts overlap across the empty slice
    found = check_structure(Structure(1, "v"), m, (2.0, 1.0, 1.0)).findings
    assert [(f.kind, f.slices) for f in found if f.kind in (FindingKind.GAP, FindingKind.SKIPPED_SLICES)] \
        == [(FindingKind.GAP, [5])]


def test_stray_piece_with_nothing_near_it_is_an_error():
    m = _blob_volume()
    m[10, 40:46, 2:8] = True  # 36 px = 54 mm², far from the tube on slices 9 and 11
    found = check_structure(Structure(1, "tube"), m, (2.0, 1.0, 1.5)).findings
    assert [(f.kind, f.slices) for f in found if f.severity.value == "error"] == [(FindingKind.ISOLATED_PIECE, [10])]


def _blob_volume():
    """A smooth tube drifting slowly: nothing wrong with it."""
    z, y, x = np.mgrid[0:24, 0:48, 0:48]
    cy = 20 + 0.3 * z
    cx = 22 + 0.2 * z
    return ((y - cy) ** 2 / 64 + (x - cx) ** 2 / 49) <= 1.0


def test_check_structure_unit_cases():
    s = Structure(1, "tube")
    sp = (2.0, 1.0, 1.5)
    m = _blob_volume()
    assert check_structure(s, m, sp).findings == []

    frag = m.copy()
    frag[10, 2:4, 40:42] = True  # 4 px = 6 mm² beside the tube
    kinds = {f.kind for f in check_structure(s, frag, sp).findings}
    assert FindingKind.TINY_FRAGMENT in kinds

    jump = m.copy()
    from scipy import ndimage

    jump[12] = ndimage.binary_dilation(m[12], iterations=6)
    found = check_structure(s, jump, sp).findings
    assert any(f.kind is FindingKind.AREA_JUMP and f.slices == [11, 12] for f in found)

    moved = m.copy()
    moved[12] = np.roll(m[12], 12, axis=0)  # 12 rows = 12 mm
    found = check_structure(s, moved, sp).findings
    assert any(f.kind is FindingKind.CENTROID_JUMP for f in found)
    assert [f.slices for f in found if f.kind is FindingKind.INCONSISTENT_SLICE] == [[12]]

    assert check_structure(s, np.zeros_like(m), sp).findings == []


def test_uneven_slice_positions_set_t():
    """A tube drawn on unevenly spaced slices is consistent when t follows the positions."""
    z = np.array([0, 1, 2, 4, 5, 8, 9, 10, 13], float) * 2.0
    y, x = np.mgrid[0:40, 0:40]
    m = np.stack([((y - 8 - 0.8 * zz) ** 2 + (x - 20) ** 2) <= 25 for zz in z])
    s = Structure(1, "tube")
    res = check_structure(s, m, (2.0, 1.0, 1.0), positions=z)
    assert not [f for f in res.findings if f.kind is FindingKind.INCONSISTENT_SLICE]
    assert max(sc.msd_mm for sc in res.scores) < 1.0


def test_polygon_problems():
    bowtie = np.array([[0, 0], [2, 2], [2, 0], [0, 2]], float)
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    assert polygon_problems([square]) == []
    (why,) = polygon_problems([bowtie])
    assert "Self-intersection" in why
    assert "fewer than 3" in polygon_problems([square[:2]])[0]


def test_check_errors(phantom, tmp_path):
    res = CliRunner().invoke(main, ["qa", "check", str(tmp_path / "none.nii.gz")])
    assert res.exit_code == ExitCode.BAD_INPUT and "none.nii.gz" in res.output
    res = CliRunner().invoke(main, ["qa", "check", str(phantom["clean"]), "--ct", str(tmp_path)])
    assert res.exit_code == ExitCode.BAD_INPUT and "--ct" in res.output
    res = CliRunner().invoke(main, ["qa", "check", str(phantom["clean"]), "--fail-on", "info"])
    assert res.exit_code == ExitCode.USAGE


def test_keyholes_are_not_drawing_errors_but_crossings_are():
    from rotflow_cli.geometry.contours import extract_regions, region_rings

    m = np.zeros((60, 60), bool)
    m[5:55, 5:55] = True
    m[15:25, 15:25] = m[30:40, 30:45] = False
    m[33:37, 35:40] = True  # an island in a hole
    rings = region_rings(extract_regions(m), holes="keyhole")
    assert polygon_problems(rings) == []
    bad = {
        "bow-tie": [[0, 0], [2, 2], [2, 0], [0, 2]],
        # an outer lobe twisted once plus an inner curl of the same area: the shoelace area
        # equals the covered one, but the contour crosses itself
        "twisted lobe": [[0, 0], [10, 0], [10, 4], [12, 6], [12, 4], [10, 6], [10, 10], [0, 10],
                         [0, 6], [2, 4], [2, 6], [0, 4]],
        "drawn twice": [[0, 0], [4, 0], [4, 4], [0, 4], [0, 0], [4, 0], [4, 4], [0, 4]],
        # the last edge crosses the first: a lobe of 2.5e-7 mm2 on a 10000 mm2 contour
        "tiny closing lobe": [[0, 0], [100, 0], [100, 100], [0, 100], [0.001, -0.0005]],
    }
    for name, pts in bad.items():
        assert polygon_problems([np.array(pts, float)]), name


def test_contour_copied_onto_its_neighbour_is_a_duplicate(phantom):
    """Two identical consecutive slices of a real bladder are an error; a structure that
    repeats slices throughout (resampled along z) is not."""
    bladder = phantom["labels"] == BLADDER
    sp = (2.5, 1.0, 1.0)
    zs = np.flatnonzero(bladder.any(axis=(1, 2)))
    # a slice unlike both its neighbours' neighbours (slices 32 and 34 of this bladder are
    # identical: a copy of 32 onto 33 makes a run of three, reported as one)
    k = next(int(z) for z in zs[2:-2] if not np.array_equal(bladder[z], bladder[z + 2])
             and not np.array_equal(bladder[z - 1], bladder[z]))
    copied = bladder.copy()
    copied[k + 1] = bladder[k]
    found = check_structure(Structure(1, "Bladder"), copied, sp).findings
    dup = [f for f in found if f.kind is FindingKind.DUPLICATE_SLICE]
    assert [(f.slices, f.severity.value) for f in dup] == [([k, k + 1], "error")]
    assert "identical" in dup[0].message
    copied[33] = bladder[32]  # 32 = 34 already: 32-34 identical, one run
    copied[k + 1] = bladder[k + 1]
    dup = [f for f in check_structure(Structure(1, "Bladder"), copied, sp).findings
           if f.kind is FindingKind.DUPLICATE_SLICE]
    assert [f.slices for f in dup] == [[32, 33, 34]]
    assert not [f for f in check_structure(Structure(1, "Bladder"), bladder, sp).findings
                if f.kind is FindingKind.DUPLICATE_SLICE]
    doubled = np.repeat(bladder[zs[0]: zs[-1] + 1], 2, axis=0)  # every slice twice
    assert not [f for f in check_structure(Structure(1, "Bladder"), doubled, (1.25, 1.0, 1.0)).findings
                if f.kind is FindingKind.DUPLICATE_SLICE]


def test_contour_copied_from_a_slice_further_away_is_a_duplicate(phantom):
    """A rectum slice replaced by the one 4 slices away: the two are identical while the
    slices between differ."""
    rectum = phantom["labels"] == RECTUM
    zs = np.flatnonzero(rectum.any(axis=(1, 2)))
    k = int(zs[len(zs) // 2])
    copied = rectum.copy()
    copied[k] = rectum[k + 4]
    found = check_structure(Structure(2, "Rectum"), copied, (2.5, 1.0, 1.0)).findings
    assert [(f.slices, f.severity.value) for f in found if f.kind is FindingKind.DUPLICATE_SLICE] \
        == [([k, k + 4], "error")]
    assert not [f for f in check_structure(Structure(2, "Rectum"), rectum, (2.5, 1.0, 1.0)).findings
                if f.kind is FindingKind.DUPLICATE_SLICE]


def _duplicates(mask, sp, thresholds_kw=None, **kw):
    from rotflow_cli.pipeline.qa.check import CheckThresholds

    th = CheckThresholds(min_predicted=10**6, **(thresholds_kw or {}))  # the duplicate rules alone
    return [f.slices for f in check_structure(Structure(1, "s"), mask, sp, thresholds=th, **kw).findings
            if f.kind is FindingKind.DUPLICATE_SLICE]


def test_small_contour_copied_onto_its_neighbour_or_from_further_is_a_duplicate(data_dir):
    """A real CT structure of 14 voxels a slice (TotalSegmentator at 3 mm), whose slices never
    come within 2 voxels of each other: a slice copied onto its neighbour (the step after it
    doubles) and a slice replaced by the one 4 slices away are copies, not chance; the
    structure as it is has neither."""
    m, sp = _label(data_dir, "ts_ct_total_3mm.nii.gz", 9)
    assert int(m[100].sum()) < 30  # under the size a copy needs in any structure
    assert _duplicates(m, sp) == []
    copied = m.copy()
    copied[101] = m[100]
    assert _duplicates(copied, sp) == [[100, 101]]
    replaced = m.copy()
    replaced[100] = m[104]
    assert _duplicates(replaced, sp) == [[100, 104]]
    # a spinal cord of 4-11 voxels a slice repeats slices by chance throughout: never a copy
    cord, csp = _label(data_dir, "openkbp__pt_21__SpinalCord.nii.gz", 1)
    assert _duplicates(cord, csp) == []


def test_three_identical_slices_where_the_structure_hardly_changes_are_not_a_copy(data_dir):
    """A real MR structure (TotalSegmentator, 40 voxels a slice) has slices 16-18 identical, and
    a quarter of its other consecutive slices differ by at most 2 voxels: a plateau, not a copy
    (three identical slices of the phantom bladder, whose slices differ by tens of voxels, are
    one: test_contour_copied_onto_its_neighbour_is_a_duplicate)."""
    m, sp = _label(data_dir, "ts_mr_total_3mm.nii.gz", 23)
    assert all(np.array_equal(m[16], m[z]) for z in (17, 18)) and int(m[16].sum()) >= 30
    assert _duplicates(m, sp) == []


def test_a_copy_that_breaks_a_resampled_images_pattern_of_repeats_is_a_duplicate(data_dir, tmp_path):
    """TotalSegmentator resampled to a CT's slices repeats every structure's slices 1-2, 4-5,
    6-7, ... (the image's pattern): no structure is flagged for them. Label 1's slice 11 copied
    onto 12 moves its repeat of 12-13 to 11-12: a copy, found from the image's pattern; so is
    slice 8 replaced by slice 12."""
    from rotflow_cli.pipeline.qa.check import check_files
    from rotflow_cli.pipeline.qa.duplicates import label_repeats, pair_repeats, repeated_pairs

    img = sitk.ReadImage(str(data_dir / "volumes" / "ts_ct_total_1mm_dicomgrid.nii.gz"))
    a = sitk.GetArrayFromImage(img)
    repeats = label_repeats(a)
    assert sorted(repeats) == [1, 4, 6, 9, 12, 14, 17]
    assert repeats == repeated_pairs(pair_repeats(a == v) for v in np.unique(a)[1:])
    sp = img.GetSpacing()[::-1]
    for v in np.unique(a)[1:]:  # the clean image: no structure has a copy
        assert _duplicates(a == v, sp, repeats=repeats) == [], v
    m = a == 1
    copied = m.copy()
    copied[12] = m[11]
    assert _duplicates(copied, sp) == []  # without the pattern, the repeats are the structure's own
    assert _duplicates(copied, sp, repeats=repeats) == [[11, 12]]
    replaced = m.copy()  # slice 8 replaced by 12 (= 13 by the pattern): one copy, not two
    replaced[8] = m[12]
    assert _duplicates(replaced, sp) == []
    assert _duplicates(replaced, sp, repeats=repeats) == [[8, 12]]
    edited = a.copy()
    edited[12][m[12] & ~m[11]] = 0
    edited[12][m[11]] = 1
    _write(edited, img, tmp_path / "edited.nii.gz")
    found = check_files(tmp_path / "edited.nii.gz", labels=[1]).structures[0].findings
    assert [(f.slices, f.severity.value) for f in found if f.kind is FindingKind.DUPLICATE_SLICE] \
        == [([11, 12], "error")]


def _label(data_dir, file, value):
    img = sitk.ReadImage(str(data_dir / "volumes" / file))
    return sitk.GetArrayFromImage(img) == value, img.GetSpacing()[::-1]


def _inconsistent(mask, sp, **th):
    from rotflow_cli.pipeline.qa.check import CheckThresholds

    found = check_structure(Structure(1, "s"), mask, sp, thresholds=CheckThresholds(**th)).findings
    return [f.slices for f in found if f.kind is FindingKind.INCONSISTENT_SLICE]


def test_a_lobe_the_flows_add_is_not_held_against_the_slice(data_dir):
    """Slice 1 of a real CT organ (TotalSegmentator on the 0.98 mm grid) is as its neighbours
    are, but the flows between them add a lobe neither has (MSD 2.3 mm against 0.9 mm between
    the neighbours): the slice is judged against the prediction within a pixel of them. The
    same slice grown by 5 mm or shrunk by 4 mm is still an error."""
    m, sp = _label(data_dir, "ts_ct_total_1mm_dicomgrid.nii.gz", 5)
    assert _inconsistent(m, sp) == []
    assert _inconsistent(m, sp, prediction_clip_px=0) == [[1]]  # the flows' prediction alone
    grown, shrunk = m.copy(), m.copy()
    grown[1] = ndimage.distance_transform_edt(~m[1], sampling=sp[1:]) <= 5.5
    shrunk[1] = ndimage.distance_transform_edt(m[1], sampling=sp[1:]) > 4.5
    assert _inconsistent(grown, sp) == [[1]] and _inconsistent(shrunk, sp) == [[1]]


def test_too_few_predicted_slices_are_not_judged(data_dir):
    """A real MR structure drawn in three parts (slices 0-2, 9-12, 18-19): three predicted
    slices, too few to know how much its slices disagree; slice 10 (1.7x its neighbours'
    area) was an error from a limit set by three values."""
    m, sp = _label(data_dir, "ts_mr_total_3mm.nii.gz", 20)
    assert _inconsistent(m, sp) == []
    assert _inconsistent(m, sp, min_predicted=3) == [[10]]
    whole = m.copy()
    whole[3:9] = whole[2]  # one part: 18 predicted slices; slice 10 grown by 5 mm is found
    whole[13:18] = whole[12]
    whole[10] = ndimage.distance_transform_edt(~m[10], sampling=sp[1:]) <= 6.5
    assert [10] in _inconsistent(whole, sp)



def _inconsistent_levels(mask, sp, **th):
    from rotflow_cli.pipeline.qa.check import CheckThresholds

    found = check_structure(Structure(1, "s"), mask, sp, thresholds=CheckThresholds(**th)).findings
    return [(f.slices, f.severity.value) for f in found if f.kind is FindingKind.INCONSISTENT_SLICE]


def test_a_slice_only_just_past_its_limit_is_a_warning(data_dir):
    """Slice 61 of a real spinal cord (OpenKBP, 3.9 mm pixels) is 14 voxels between neighbours
    of 8: its equivalent radius is 0.06 mm past its limit, far under a pixel: a warning, not an
    error. The same slice grown by 5 mm is an error."""
    m, sp = _label(data_dir, "openkbp__pt_29__SpinalCord.nii.gz", 1)
    assert _inconsistent_levels(m, sp) == [([61], "warning")]
    assert _inconsistent_levels(m, sp, error_margin_px=0.0) == [([61], "error")]
    grown = m.copy()
    grown[61] = ndimage.distance_transform_edt(~m[61], sampling=sp[1:]) <= 5.0 + 0.5 * sp[1]
    assert ([61], "error") in _inconsistent_levels(grown, sp)


def _shrunk(m, sp, k, mm=4.0):
    out = m.copy()  # the contour half a pixel beyond the edge pixels' centres, as the benchmark
    out[k] = ndimage.distance_transform_edt(m[k], sampling=sp[1:]) > mm + 0.5 * min(sp[1:])
    return out


def test_a_slice_drawn_smaller_all_around_is_an_error(data_dir):
    """A real parotid (OpenKBP, 4.7 mm pixels) with slice 39 drawn 4 mm smaller: its distance and
    size terms stay just under their limits (its neighbours differ by 2-3 mm), but it lies all
    inside its prediction while both its neighbours' predictions, made with it, lie all inside
    them: a slice drawn too small, an error. Without that rule it is not found; the structure as
    drawn has no inconsistent slice. (3.5 mm smaller all around, limit max(2 mm, 0.5 pixel).)"""
    m, sp = _label(data_dir, "openkbp__pt_24__LeftParotid.nii.gz", 1)
    assert _inconsistent_levels(m, sp) == []
    shrunk = _shrunk(m, sp, 39)
    assert _inconsistent_levels(shrunk, sp) == [([39], "error")]
    assert _inconsistent_levels(shrunk, sp, uniform_mm=1e9, uniform_alone_mm=1e9) == []
    found = check_structure(Structure(1, "s"), shrunk, sp).findings
    assert "smaller all around" in next(f.message for f in found if f.kind is FindingKind.INCONSISTENT_SLICE)
    grown = m.copy()
    grown[39] = ndimage.distance_transform_edt(~m[39], sampling=sp[1:]) <= 5.0 + 0.5 * sp[1]
    assert _inconsistent_levels(grown, sp) == [([39], "error")]


def test_a_second_inconsistent_slice_beside_a_worse_one_is_a_warning(data_dir):
    """A real clinical PTV (OpenKBP) has slices 76 and 78 past their limits, 77 between them: a
    stretch of irregular slices, where 76 is the worse (9.4 mm from its prediction): 76 is the
    error, 78 a warning."""
    m, sp = _label(data_dir, "openkbp__pt_28__PTV63.nii.gz", 1)
    assert _inconsistent_levels(m, sp) == [([76], "error"), ([78], "warning")]
    assert _inconsistent_levels(m, sp, error_window=1) == [([76], "error"), ([78], "error")]


def test_a_copy_that_leaves_a_doubled_step_beside_it_is_a_duplicate(data_dir):
    """A real larynx (OpenKBP, 24 voxels a slice) with slice 66 copied onto 67: the structure's
    only identical pair, in a structure whose slices come within 2 voxels of each other in 14 % of
    its pairs (too many for the small-copy rule), but the step after the copy is twice the step
    before it: a copy. The larynx as drawn has no identical slices flagged."""
    m, sp = _label(data_dir, "openkbp__pt_22__Larynx.nii.gz", 1)
    assert _duplicates(m, sp) == []
    copied = m.copy()
    copied[67] = m[66]
    assert _duplicates(copied, sp) == [[66, 67]]
    # (the step test of the larger small masks, duplicate_plain_px, finds it as well)
    assert _duplicates(copied, sp, thresholds_kw=dict(duplicate_step_ratio=1e9, duplicate_plain_px=30)) == []


def test_a_slice_drawn_in_the_wrong_place_is_an_error(data_dir):
    """A real brainstem (OpenKBP, 3.9 mm pixels) with slice 24 shifted by 10 mm: its centroid is
    11.6 mm from where its neighbours' put it while theirs are 5.3 mm apart (limit 8 mm): a
    displaced slice, an error (before, two centroid-jump warnings only). The brainstem as drawn has none."""
    m, sp = _label(data_dir, "openkbp__pt_28__Brainstem.nii.gz", 1)
    kinds = lambda mask: [(f.kind, f.slices, f.severity.value)  # noqa: E731
                          for f in check_structure(Structure(1, "s"), mask, sp).findings]
    assert not [k for k in kinds(m) if k[0] is FindingKind.DISPLACED_SLICE]
    shifted = m.copy()
    shifted[24] = np.roll(m[24], int(np.ceil(10.0 / sp[2])), axis=1)
    assert (FindingKind.DISPLACED_SLICE, [24], "error") in kinds(shifted)


def test_a_small_structure_left_out_of_one_slice_is_a_gap(data_dir):
    """A real CT structure of 3 voxels a slice (TotalSegmentator at 3 mm) with slice 94 deleted:
    its neighbours do not overlap (it moves by a pixel) but touch within one: a gap, an error
    (before, separate parts, a warning). A real MR structure whose one empty slice lies between
    parts 18 mm apart (within a pixel they share 4 of 46 voxels) keeps its warning."""
    m, sp = _label(data_dir, "ts_ct_total_3mm.nii.gz", 115)
    deleted = m.copy()
    deleted[94] = False
    found = check_structure(Structure(1, "s"), deleted, sp).findings
    assert [(f.kind, f.slices, f.severity.value) for f in found
            if f.kind in (FindingKind.GAP, FindingKind.SKIPPED_SLICES)] == [(FindingKind.GAP, [94], "error")]
    mr, msp = _label(data_dir, "ts_mr_total_3mm.nii.gz", 19)
    assert [(f.kind, f.slices) for f in check_structure(Structure(1, "s"), mr, msp).findings
            if f.kind in (FindingKind.GAP, FindingKind.SKIPPED_SLICES)] == [(FindingKind.SKIPPED_SLICES, [10])]


def test_auto_axis_judges_a_complete_isotropic_segmentation_on_its_axial_planes(data_dir, tmp_path):
    """TotalSegmentator at 3 mm isotropic, every slice drawn: label 117 has 28 empty slices along x
    (its anatomy: two parts side by side) and none along z. ``--axis auto`` judged it along x, by
    fill's rule (the axis with the most empty slices), and reported an error there; a physicist
    checks it on the axial planes (z here, identity direction), where it has none. The same
    structure thinned to every 3rd slice along z, or along x, is sparsely drawn: checked along
    that axis."""
    src = data_dir / "volumes" / "ts_ct_total_3mm.nii.gz"
    img = sitk.ReadImage(str(src))
    arr = sitk.GetArrayFromImage(img)
    one = np.where(arr == 117, 117, 0)
    full = tmp_path / "full.nii.gz"
    _write(one, img, full)
    res = _check(full, "--json", str(tmp_path / "full.json"))
    assert res.exit_code == 0, res.output
    assert " 0 error(s), " in res.output and "warning(s), along z (the axial planes" in res.output
    assert json.loads((tmp_path / "full.json").read_text())["slice_axis"] == "z"
    for ax, name in ((0, "z"), (2, "x")):
        thin = one.copy()
        drop = [slice(None)] * 3
        drop[ax] = np.arange(one.shape[ax]) % 3 != 0
        thin[tuple(drop)] = 0
        path = tmp_path / f"thin_{name}.nii.gz"
        _write(thin, img, path)
        res = _check(path, "--json", "-", "--fail-on", "warning")
        assert json.loads(res.stdout)["slice_axis"] == name
        assert f"warning(s), along {name} (sparsely drawn along it" in res.output
    res = _check(full, "--axis", "x")  # asked for: along x, as before
    assert "warning(s), along x (--axis x)" in res.output and res.exit_code == int(ExitCode.FINDINGS)


def test_auto_axis_follows_the_direction_cosines(data_dir, tmp_path):
    """The same complete structure stored with its voxel axes permuted (array axis 1 running
    superior-inferior): auto judges it along that axis, the axial planes again."""
    from rotflow_cli.io.images import read_label_image
    from rotflow_cli.pipeline.axis import axial_axis, check_axis

    img = read_label_image(data_dir / "volumes" / "ts_ct_total_3mm.nii.gz")
    one = np.where(img.array == 117, 117, 0).astype(np.uint8)
    assert check_axis(one, img.spacing, img.affine).axis == 0
    perm = np.ascontiguousarray(np.transpose(one, (1, 0, 2)))  # array (y, z, x)
    affine = img.affine[:, [1, 0, 2, 3]]
    assert axial_axis(affine) == 1
    choice = check_axis(perm, img.spacing[[1, 0, 2]], affine)
    assert choice.axis == 1 and "axial planes" in choice.reason


def test_a_gap_does_not_depend_on_which_neighbour_comes_first(data_dir):
    """A real clinical PTV (OpenKBP, 3.9 mm pixels) with slice 57 deleted: 31 % of the smaller
    neighbour (13 voxels) lies within a pixel of the larger (32 voxels): a gap, an error, in the
    image as stored and flipped along z. The overlap was the larger neighbour's voxels near the
    smaller over the smaller's size: 0.31 one way and 0.23 the other (a warning, separate parts),
    and above 100 % wherever the larger hugs the smaller (2111 of the 5556 single deletions on
    the label images of tests/data)."""
    m, sp = _label(data_dir, "openkbp__pt_28__PTV56.nii.gz", 1)
    deleted = m.copy()
    deleted[57] = False
    for mask, k in ((deleted, 57), (deleted[::-1], m.shape[0] - 1 - 57)):
        found = [f for f in check_structure(Structure(1, "s"), mask, sp).findings
                 if f.kind in (FindingKind.GAP, FindingKind.SKIPPED_SLICES)]
        assert [(f.kind, f.slices, f.severity.value) for f in found] == [(FindingKind.GAP, [k], "error")]
        assert "overlap by 31%" in found[0].message


def test_a_slice_across_a_disc_does_not_outrank_one_on_this_side(data_dir):
    """TotalSegmentator's vertebral bodies (one label, 3 mm) are separate parts across the empty
    slices of a disc (66-69). Slice 64 drawn 5 mm too large is an error; so it stays when slice 70,
    the next body's, is drawn 8 mm too large: no slice is predicted across the disc, and a worse
    slice there is no stretch of irregular slices with 64 (it was demoted to a warning by it)."""
    m, sp = _label(data_dir, "ts_ct_vertebrae_body_3mm.nii.gz", 1)
    grown = m.copy()
    for k, mm in ((64, 5.0), (70, 8.0)):
        grown[k] = ndimage.distance_transform_edt(~m[k], sampling=sp[1:]) <= mm + 0.5 * sp[1]
    assert _inconsistent_levels(grown, sp) == [([64], "error"), ([70], "error")]


def _cover(masks):
    return sum(np.asarray(m, np.uint8) for m in masks)


def test_a_copy_that_runs_into_the_structures_beside_it_is_a_duplicate(data_dir):
    """A real CT structure of 37 voxels a slice (TotalSegmentator at 3 mm, label 63) with slice
    105 copied onto 106: the copy overlaps the structures beside it by 6 voxels on slice 106,
    where its neighbours overlap none (the structures moved on; the copy kept its old place). Its
    slices often repeat by chance (5 identical pairs), so the mask alone cannot tell the copy;
    with the other structures as separate masks (an RTSTRUCT's ROIs), the overlap does. The clean
    structure, and a spinal cord whose first slice (identical to the next) runs into the
    brainstem above it (OpenKBP patient 24), are not flagged."""
    img = sitk.ReadImage(str(data_dir / "volumes" / "ts_ct_total_3mm.nii.gz"))
    a, sp = sitk.GetArrayFromImage(img), img.GetSpacing()[::-1]
    masks = {int(v): a == v for v in np.unique(a)[1:]}
    m = masks[63]
    copied = m.copy()
    copied[106] = m[105]
    cover = _cover(masks.values())
    edited = cover - m + copied
    assert int((copied[106] & (edited[106] >= 2)).sum()) == 6
    assert _duplicates(m, sp, cover=cover) == []
    assert _duplicates(copied, sp) == []  # the mask alone: one more repeat among chance ones
    assert _duplicates(copied, sp, cover=edited) == [[105, 106]]
    assert _duplicates(copied, sp, cover=edited, thresholds_kw=dict(copy_overlap_px=7)) == []

    kbp = {f.name.split("__")[-1][: -len(".nii.gz")]: sitk.GetArrayFromImage(sitk.ReadImage(str(f))) > 0
           for f in sorted((data_dir / "volumes").glob("openkbp__pt_24__*.nii.gz"))}
    cord = kbp["SpinalCord"]
    first = int(np.flatnonzero(cord.any(axis=(1, 2)))[0])
    cover = _cover(kbp.values())
    assert np.array_equal(cord[first], cord[first + 1]) and int((cord[first] & (cover[first] >= 2)).sum()) > 0
    assert _duplicates(cord, (2.5, 3.9, 3.9), cover=cover) == []


def _copied_rtstruct(data_dir, tmp_path):
    """The RTSTRUCT of the 31 TotalSegmentator ROIs on their CT as converted, and as edited:
    label_32's contours of slice 7 put on slice 8 in place of its own."""
    import pydicom

    from rotflow_cli.pipeline.rtstruct.convert import labels_to_rtstruct

    d = data_dir / "dicom"
    clean = tmp_path / "clean.dcm"
    labels_to_rtstruct(d / "ts_ct_seg.nii.gz", d / "ts_ct_series", clean)
    img = sitk.ReadImage(str(d / "ts_ct_seg.nii.gz"))
    z_from, z_to = (img.TransformIndexToPhysicalPoint((0, 0, k))[2] for k in (7, 8))
    ds = pydicom.dcmread(str(clean))
    number = next(r.ROINumber for r in ds.StructureSetROISequence if r.ROIName == "label_32")
    roi = next(r for r in ds.ROIContourSequence if r.ReferencedROINumber == number)
    on = lambda c, z: abs(float(c.ContourData[2]) - z) < 0.01  # noqa: E731
    kept = [c for c in roi.ContourSequence if not on(c, z_to)]
    for c in [c for c in roi.ContourSequence if on(c, z_from)]:
        new = copy.deepcopy(c)
        xyz = np.asarray(new.ContourData, float).reshape(-1, 3)
        xyz[:, 2] = z_to
        new.ContourData = [f"{v:.6g}" for v in xyz.ravel()]
        kept.append(new)
    roi.ContourSequence = pydicom.Sequence(kept)
    edited = tmp_path / "edited.dcm"
    ds.save_as(str(edited))
    return clean, edited


def _copies(path, **kw):
    from rotflow_cli.pipeline.qa.check import check_files

    res = check_files(path, **kw)
    return [(s.name, f.slices, f.severity.value) for s in res.structures for f in s.findings
            if f.kind is FindingKind.DUPLICATE_SLICE]


def test_a_contour_copied_onto_its_neighbour_in_an_rtstruct_runs_into_other_rois(data_dir, tmp_path):
    """An RTSTRUCT of the 31 TotalSegmentator ROIs on their CT, label_32's contours of slice 7
    put on slice 8 in place of its own (the planning system's copy to the next slice; the image's
    resampling repeats slices 6-7 and 9-10, and this copy keeps both): ``qa check`` with the CT
    finds the copy from its overlap with the other ROIs on slice 8; the RTSTRUCT as converted
    has no copy."""
    clean, edited = _copied_rtstruct(data_dir, tmp_path)
    ct = data_dir / "dicom" / "ts_ct_series"
    assert _copies(clean, ct=ct) == []
    assert _copies(edited, ct=ct) == [("label_32", [7, 8], "error")]


def test_a_selected_roi_is_judged_against_every_other_roi(data_dir, tmp_path):
    """``--labels``/``--roi`` chooses what is checked, not the evidence: the copy of label_32 onto
    its neighbour (above) runs into the other ROIs, which are there whether or not they are
    selected, so ``qa check --roi label_32`` finds what the whole check finds (it found nothing:
    only the selected ROI was read, and one structure has nothing to run into); so does the SEG
    made of the edited RTSTRUCT."""
    from rotflow_cli.pipeline.seg.convert import rtstruct_to_seg

    _, edited = _copied_rtstruct(data_dir, tmp_path)
    ct = data_dir / "dicom" / "ts_ct_series"
    assert _copies(edited, ct=ct, labels=["label_32"]) == [("label_32", [7, 8], "error")]
    assert _copies(edited, ct=ct, labels=["label_32", "label_6"]) == [("label_32", [7, 8], "error")]
    seg = tmp_path / "edited_seg.dcm"
    rtstruct_to_seg(edited, ct, seg)
    assert _copies(seg) == [("label_32", [7, 8], "error")]
    assert _copies(seg, labels=["label_32"]) == [("label_32", [7, 8], "error")]


def test_the_only_identical_pair_of_a_larger_small_mask_with_a_step_beside_it_is_a_copy(data_dir):
    """A real larynx (OpenKBP patient 24, 29 voxels a slice at 3.9 mm pixels) with slice 73
    copied onto 74: the structure's only identical pair, though a quarter of its slices come
    within 2 voxels of each other (too many for the chance test of smaller masks), and the slice
    beside the copy differs by 13 voxels against a median of 4: a copy. The larynx as drawn has
    no identical pair flagged, and a clean CT structure of 17 voxels (TotalSegmentator at 3 mm,
    label 67) whose only identical pair steps less than usual beside it is not flagged."""
    m, sp = _label(data_dir, "openkbp__pt_24__Larynx.nii.gz", 1)
    assert _duplicates(m, sp) == []
    copied = m.copy()
    copied[74] = m[73]
    assert _duplicates(copied, sp) == [[73, 74]]
    assert _duplicates(copied, sp, thresholds_kw=dict(duplicate_plain_px=30)) == []
    m67, sp67 = _label(data_dir, "ts_ct_total_3mm.nii.gz", 67)
    assert np.array_equal(m67[5], m67[6]) and int(m67[5].sum()) == 17
    assert _duplicates(m67, sp67) == []
