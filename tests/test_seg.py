"""DICOM SEG in and out: label map <-> SEG <-> RTSTRUCT on the real CT series, fill of a
thinned SEG against the label-image fill of the same data, geometry from the frames'
positions (not their order), overlapping and FRACTIONAL segments, refusals."""

from __future__ import annotations

import gc
import json

import highdicom as hd
import numpy as np
import pydicom
import pytest
import SimpleITK as sitk
from cases import sparsify
from click.testing import CliRunner
from pydicom.sr.codedict import codes
from seg_helpers import assert_valid_seg
from test_dicom_helpers import assert_valid_rtstruct

from rotflow_cli.cli import main
from rotflow_cli.errors import InputError
from rotflow_cli.io.dicom_ct import align_to_ct, read_ct_series, write_volume_on_ct
from rotflow_cli.io.images import read_label_image
from rotflow_cli.io.rtstruct import NewContour, NewROI, read_rtstruct, write_new_rtstruct
from rotflow_cli.io.seg import ct_datasets, place_on_ct, read_seg, write_seg


def run(*args):
    res = CliRunner().invoke(main, [str(a) for a in args])
    return res


@pytest.fixture(scope="module")
def ts(data_dir, tmp_path_factory):
    """The 31-label TotalSegmentator map -> SEG on its CT (CLI)."""
    d = data_dir / "dicom"
    tmp = tmp_path_factory.mktemp("seg")
    ct = read_ct_series(d / "ts_ct_series")
    img = read_label_image(d / "ts_ct_seg.nii.gz")
    vol = align_to_ct(img.array, img.affine, ct)
    seg = tmp / "ts.dcm"
    res = run("convert", d / "ts_ct_seg.nii.gz", "--ct", d / "ts_ct_series", "-o", seg, "--format", "seg")
    assert res.exit_code == 0, res.output
    return {"nifti": d / "ts_ct_seg.nii.gz", "ct_dir": d / "ts_ct_series", "ct": ct, "vol": vol, "seg": seg, "tmp": tmp}


def _expected(vol):
    values = [int(v) for v in np.unique(vol) if v]
    return {i: vol == v for i, v in enumerate(values, start=1)}, values


def test_a_truncated_seg_says_truncated(ts, tmp_path):
    """The SEG of the TotalSegmentator map cut short (a copy that stopped), inside the frames'
    descriptions and inside the Pixel Data: each said something else ("'Dataset' object has
    no attribute 'FrameContentSequence'", "cannot reshape array of size 0"); now, as an
    RTSTRUCT cut short, 'file is truncated' naming the element, exit 3, in every command."""
    data = ts["seg"].read_bytes()
    for cut, element in ((200_000, "(5200,9230)"), (len(data) // 3, "(7FE0,0010)")):
        cut_seg = tmp_path / f"cut{cut}.dcm"
        cut_seg.write_bytes(data[:cut])
        for args in (["fill", cut_seg, "-o", tmp_path / "o.dcm"], ["convert", cut_seg, "-o", tmp_path / "o.nii.gz"],
                     ["qa", "check", cut_seg]):
            res = run(*args)
            assert res.exit_code == 3, (args, res.output)
            assert res.stderr == (f"rotflow: error: {cut_seg}: cannot be read as DICOM: file is truncated (element "
                                  f"{element} has ") + res.stderr.split(" has ", 1)[1], res.stderr
        assert sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith("cut")) == []


def test_label_map_to_seg_is_valid_and_read_by_highdicom_and_dcmqi(ts):
    expected, values = _expected(ts["vol"])
    seg = assert_valid_seg(ts["seg"], expected, ts["ct"], ts["tmp"])
    assert seg.SegmentationType == "BINARY" and seg.SegmentsOverlap == "NO"
    assert seg.FrameOfReferenceUID == ts["ct"].frame_of_reference_uid
    assert seg.StudyInstanceUID == ts["ct"].study_uid
    # every frame references the CT slice at its position
    uids = ts["ct"].sop_instance_uids
    for item in seg.PerFrameFunctionalGroupsSequence:
        pos = np.array(item.PlanePositionSequence[0].ImagePositionPatient, float)
        k = int(np.argmin(np.linalg.norm(ts["ct"].origins - pos, axis=1)))
        src = item.DerivationImageSequence[0].SourceImageSequence[0]
        assert src.ReferencedSOPInstanceUID == uids[k]
    assert [seg.get_segment_description(i).segment_label for i in expected] == [f"label_{v}" for v in values]


def test_label_map_seg_label_map_identical_in_patient_space(ts):
    tmp = ts["tmp"]
    # on the CT grid (--ct), and on the SEG's own grid
    res = run("convert", ts["seg"], "--ct", ts["ct_dir"], "-o", tmp / "back_ct.nii.gz")
    assert res.exit_code == 0, res.output
    res = run("convert", ts["seg"], "-o", tmp / "back.nii.gz")
    assert res.exit_code == 0, res.output
    orig = read_label_image(ts["nifti"])
    for name in ("back_ct.nii.gz", "back.nii.gz"):
        back = read_label_image(tmp / name)
        on_ct = align_to_ct(back.array, back.affine, ts["ct"])
        # the NIfTI is stored with y flipped: equal through patient mm, not array indices
        assert np.array_equal(on_ct, ts["vol"]), name
        assert not np.array_equal(back.array, orig.array)
        names = json.loads((tmp / name.replace(".nii.gz", ".labels.json")).read_text())
        assert names == {str(v): f"label_{v}" for v in np.unique(ts["vol"]) if v}


def test_frames_are_placed_by_their_positions_not_their_order(ts, tmp_path):
    ds = pydicom.dcmread(ts["seg"])
    frames = ds.pixel_array.copy()
    order = np.random.default_rng(0).permutation(frames.shape[0])
    ds.PerFrameFunctionalGroupsSequence = pydicom.Sequence([ds.PerFrameFunctionalGroupsSequence[i] for i in order])
    ds.PixelData = pydicom.pixels.pack_bits(frames[order])
    ds.save_as(tmp_path / "shuffled.dcm")
    a = place_on_ct(read_seg(ts["seg"]), ts["ct"])
    b = place_on_ct(read_seg(tmp_path / "shuffled.dcm"), ts["ct"])
    assert not np.array_equal(order, np.arange(order.size))
    assert np.array_equal(a.labels, b.labels) and a.labels.any()


@pytest.fixture(scope="module")
def thinned(ts):
    """Every 3rd slice of each label kept; the same data as a NIfTI and as a SEG."""
    tmp = ts["tmp"]
    thin, dropped = sparsify(ts["vol"], 3)
    write_volume_on_ct(tmp / "thin.nii.gz", thin, ts["ct"], force=True)
    res = run("convert", tmp / "thin.nii.gz", "--ct", ts["ct_dir"], "-o", tmp / "thin.dcm", "--format", "seg")
    assert res.exit_code == 0, res.output
    for args in (("thin.nii.gz", "thin_f.nii.gz"), ("thin.dcm", "thin_f.dcm"), ("thin.dcm", "thin_fct.dcm", "--ct", ts["ct_dir"])):
        res = run("fill", tmp / args[0], "-o", tmp / args[1], *args[2:])
        assert res.exit_code == 0, res.output
    return {"thin": thin, "dropped": dropped}


def _dropped_dice(vol, filled, dropped):
    out = {}
    for lab, z in dropped.items():
        if z.size:
            g, m = vol[z] == lab, filled[z] == lab
            out[lab] = 2 * (g & m).sum() / (g.sum() + m.sum())
    return out


def test_thinned_seg_fill_equals_label_image_fill(ts, thinned):
    tmp, vol = ts["tmp"], ts["vol"]
    label = read_label_image(tmp / "thin_f.nii.gz")
    ref = _dropped_dice(vol, align_to_ct(label.array, label.affine, ts["ct"]), thinned["dropped"])
    assert np.mean(list(ref.values())) > 0.8  # the fill did fill
    for name in ("thin_f.dcm", "thin_fct.dcm"):
        res = run("convert", tmp / name, "--ct", ts["ct_dir"], "-o", tmp / f"{name}.nii.gz")
        assert res.exit_code == 0, res.output
        back = read_label_image(tmp / f"{name}.nii.gz")
        got = _dropped_dice(vol, align_to_ct(back.array, back.affine, ts["ct"]), thinned["dropped"])
        assert got.keys() == ref.keys()
        assert max(abs(got[k] - ref[k]) for k in ref) <= 0.001, name
        assert abs(np.mean(list(got.values())) - np.mean(list(ref.values()))) <= 0.001


def test_filled_seg_keeps_the_segments_and_marks_the_fill(ts, thinned):
    tmp = ts["tmp"]
    src = hd.seg.segread(tmp / "thin.dcm")
    label = read_label_image(tmp / "thin_f.nii.gz")
    expected, _ = _expected(align_to_ct(label.array, label.affine, ts["ct"]))
    for name in ("thin_f.dcm", "thin_fct.dcm"):
        out = assert_valid_seg(tmp / name, expected, ts["ct"], tmp)
        assert out.StudyInstanceUID == src.StudyInstanceUID
        assert out.FrameOfReferenceUID == src.FrameOfReferenceUID
        assert out.SeriesInstanceUID != src.SeriesInstanceUID and out.SOPInstanceUID != src.SOPInstanceUID
        for n in src.segment_numbers:
            a, b = src.get_segment_description(n), out.get_segment_description(n)
            assert (a.segment_label, a.tracking_id, a.tracking_uid) == (b.segment_label, b.tracking_id, b.tracking_uid)
            assert a.segmented_property_type == b.segmented_property_type
            assert a.segmented_property_category == b.segmented_property_category
            assert b.SegmentAlgorithmName == "rotflow convert + rotflow"
            assert b.algorithm_identification[0].AlgorithmName == "rotflow convert + rotflow"
            assert "method=rotational" in b.algorithm_identification[0].AlgorithmParameters
        refs = {r.ReferencedSOPInstanceUID for s in out.ReferencedSeriesSequence for r in s.ReferencedInstanceSequence}
        assert refs == set(ts["ct"].sop_instance_uids)  # as the input (which referenced the whole CT)


def test_labelmap_seg_is_filled_into_a_binary_seg(ts, thinned):
    """A Label Map Segmentation (one frame per plane, written here by highdicom) is read as
    a label map and filled; the output is a BINARY Segmentation (dciodvfy and dcmqi know
    that IOD) equal to the label-image fill voxel for voxel, with and without --ct."""
    ct, tmp = ts["ct"], ts["tmp"]
    values = [int(v) for v in np.unique(thinned["thin"]) if v]
    labels = np.zeros(ct.shape, np.uint8)
    descs = []
    for n, v in enumerate(values, start=1):
        labels[thinned["thin"] == v] = n
        descs.append(hd.seg.SegmentDescription(
            segment_number=n, segment_label=f"label {v}", segmented_property_category=codes.SCT.Tissue,
            segmented_property_type=codes.SCT.Tissue, algorithm_type="MANUAL",
        ))
    lm = hd.seg.Segmentation(ct_datasets(ct), labels, "LABELMAP", descs, hd.UID(), 7, hd.UID(), 1, "x", "x", "1", "1")
    assert lm.SOPClassUID == "1.2.840.10008.5.1.4.1.1.66.7" and lm.NumberOfFrames <= ct.shape[0]
    lm.save_as(tmp / "lm.dcm")
    label = read_label_image(tmp / "thin_f.nii.gz")
    expected, _ = _expected(align_to_ct(label.array, label.affine, ct))
    for name, extra in (("lm_f.dcm", ()), ("lm_fct.dcm", ("--ct", ts["ct_dir"]))):
        res = run("fill", tmp / "lm.dcm", "-o", tmp / name, *extra)
        assert res.exit_code == 0, res.output
        out = assert_valid_seg(tmp / name, expected, ct, tmp)
        assert (out.SOPClassUID, out.SegmentationType) == ("1.2.840.10008.5.1.4.1.1.66.4", "BINARY")
        assert [out.get_segment_description(n).segment_label for n in out.segment_numbers] == [d.segment_label for d in descs]
        assert out.get_segment_description(1).SegmentAlgorithmType == "SEMIAUTOMATIC"


def test_fill_labels_by_segment_number_or_label(ts, thinned, tmp_path):
    """--labels takes Segment Labels as a label image's --labels takes sidecar names (a name
    was refused as 'no segment numbered ...'); both fill the same segment, the others stay."""
    src = ts["tmp"] / "thin.dcm"
    seg = hd.seg.segread(src)
    name = seg.get_segment_description(2).segment_label
    by_number, by_name = tmp_path / "n.dcm", tmp_path / "l.dcm"
    # a number is the label value the segment was made from (issue 22: the same number as in
    # the label image and the RTSTRUCT), recorded as TrackingID 'label N'
    value = seg.get_segment_description(2).tracking_id.split()[1]
    assert run("fill", src, "-o", by_number, "--labels", value).exit_code == 0
    res = run("fill", src, "-o", by_name, "--labels", name.upper())
    assert res.exit_code == 0, res.output
    a, b = (hd.seg.segread(p).get_volume(combine_segments=True).array for p in (by_number, by_name))
    thin = seg.get_volume(combine_segments=True).array
    assert np.array_equal(a, b) and (a == 2).sum() > (thin == 2).sum()
    assert a.shape == thin.shape and np.array_equal(np.where(a == 2, 0, a), np.where(thin == 2, 0, thin))
    res = run("fill", src, "-o", tmp_path / "x.dcm", "--labels", "No Such Organ")
    assert res.exit_code == 3 and "no segment named 'No Such Organ'" in res.stderr and name in res.stderr, res.output


def test_fill_marks_manual_segments_semiautomatic(ts, tmp_path):
    ct = ts["ct"]
    mask = np.zeros(ct.shape, np.uint8)
    mask[4, 200:260, 200:260] = 1
    mask[8, 210:280, 205:270] = 1
    desc = hd.seg.SegmentDescription(
        segment_number=1, segment_label="Lesion", segmented_property_category=codes.SCT.MorphologicallyAbnormalStructure,
        segmented_property_type=codes.SCT.Lesion, algorithm_type="MANUAL",
        display_color=hd.color.CIELabColor(60.0, 20.0, -10.0),
    )
    seg = hd.seg.Segmentation(
        ct_datasets(ct), mask, "BINARY", [desc], hd.UID(), 5, hd.UID(), 1, "someone", "viewer", "1", "1",
    )
    seg.save_as(tmp_path / "manual.dcm")
    res = run("fill", tmp_path / "manual.dcm", "-o", tmp_path / "filled.dcm")
    assert res.exit_code == 0, res.output
    assert "filled 3 frames of 1 segment(s)" in res.output
    out = hd.seg.segread(tmp_path / "filled.dcm")
    d = out.get_segment_description(1)
    assert d.algorithm_type.value == "SEMIAUTOMATIC" and d.SegmentAlgorithmName == "rotflow"
    assert d.RecommendedDisplayCIELabValue == desc.RecommendedDisplayCIELabValue
    assert d.segmented_property_type == desc.segmented_property_type
    filled = place_on_ct(read_seg(tmp_path / "filled.dcm"), ct).mask(1)
    assert [int(filled[k].any()) for k in range(3, 10)] == [0, 1, 1, 1, 1, 1, 0]


@pytest.fixture(scope="module")
def overlapping(ts):
    """An RTSTRUCT of two overlapping squares drawn on slices 3 and 7, as a SEG."""
    ct, tmp = ts["ct"], ts["tmp"]
    sq = lambda a, b: np.array([[a, a], [a, b], [b, b], [b, a]], float)  # noqa: E731
    rois = [
        NewROI(4, "A", [NewContour(ct.index_to_patient(sq(100.5, 200.5), k), k) for k in (3, 7)]),
        NewROI(9, "B", [NewContour(ct.index_to_patient(sq(150.5, 250.5), k), k) for k in (3, 7)]),
    ]
    rs = write_new_rtstruct(tmp / "ov_rs.dcm", ct, rois)
    res = run("convert", rs, "--ct", ts["ct_dir"], "-o", tmp / "ov.dcm")
    assert res.exit_code == 0, res.output
    return {"rs": rs, "seg": tmp / "ov.dcm"}


def test_rtstruct_to_seg_with_overlapping_rois(ts, overlapping):
    ct, tmp = ts["ct"], ts["tmp"]
    a = np.zeros(ct.shape, bool)
    a[[3, 7], 101:201, 101:201] = True
    b = np.zeros(ct.shape, bool)
    b[[3, 7], 151:251, 151:251] = True
    seg = assert_valid_seg(overlapping["seg"], {1: a, 2: b}, ct, tmp)
    assert seg.SegmentsOverlap == "YES"
    assert [seg.get_segment_description(n).tracking_id for n in (1, 2)] == ["label 4", "label 9"]
    res = run("convert", overlapping["seg"], "-o", tmp / "ov.nii.gz")
    assert res.exit_code == 3 and "several segments" in res.output and "one file per segment" in res.output
    res = run("convert", overlapping["seg"], "--ct", ts["ct_dir"], "-o", f"{tmp / 'ovdir'}/")
    assert res.exit_code == 0, res.output
    got = sitk.GetArrayFromImage(sitk.ReadImage(str(tmp / "ovdir" / "B.nii.gz"))) > 0
    assert np.array_equal(got, b)


def test_fill_overlapping_segments_each_on_its_own(ts, overlapping):
    ct, tmp = ts["ct"], ts["tmp"]
    res = run("fill", overlapping["seg"], "-o", tmp / "ov_f.dcm", "--ct", ts["ct_dir"])
    assert res.exit_code == 0, res.output
    out = place_on_ct(read_seg(tmp / "ov_f.dcm"), ct)
    assert out.stack is not None
    for n, (r0, r1) in ((1, (101, 201)), (2, (151, 251))):
        m = out.mask(n)
        assert [k for k in range(ct.shape[0]) if m[k].any()] == [3, 4, 5, 6, 7]
        assert m[5, r0:r1, r0:r1].all() and m[5].sum() == 100 * 100  # a square stays the square
    assert (out.mask(1) & out.mask(2))[5].sum() == 50 * 50


def test_seg_rtstruct_seg_round_trip(ts):
    tmp = ts["tmp"]
    res = run("convert", ts["seg"], "--ct", ts["ct_dir"], "-o", tmp / "rs.dcm")
    assert res.exit_code == 0, res.output
    assert_valid_rtstruct(tmp / "rs.dcm")
    rs = read_rtstruct(tmp / "rs.dcm")
    values = [int(v) for v in np.unique(ts["vol"]) if v]
    assert [r.number for r in rs.rois] == values  # ROI Numbers are the label values
    res = run("convert", tmp / "rs.dcm", "--ct", ts["ct_dir"], "-o", tmp / "rs_seg.dcm")
    assert res.exit_code == 0, res.output
    back = place_on_ct(read_seg(tmp / "rs_seg.dcm"), ts["ct"])
    for s in back.segments:
        g, m = ts["vol"] == s.value, back.mask(s.number)
        assert 2 * (g & m).sum() / (g.sum() + m.sum()) >= 0.99, s.label


def test_fractional_seg_is_thresholded_at_one_half(ts, tmp_path, caplog):
    ct = ts["ct"]
    prob = np.zeros(ct.shape, np.float32)
    prob[5, 100:150, 100:150] = 0.3
    prob[5, 120:140, 120:140] = 0.7
    desc = hd.seg.SegmentDescription(
        segment_number=1, segment_label="p", segmented_property_category=codes.SCT.Tissue,
        segmented_property_type=codes.SCT.Tissue, algorithm_type="AUTOMATIC",
        algorithm_identification=hd.AlgorithmIdentificationSequence("model", codes.cid7162.ArtificialIntelligence, "1"),
    )
    seg = hd.seg.Segmentation(
        ct_datasets(ct), prob[..., None], "FRACTIONAL", [desc], hd.UID(), 5, hd.UID(), 1, "x", "x", "1", "1",
    )
    seg.save_as(tmp_path / "frac.dcm")
    image = place_on_ct(read_seg(tmp_path / "frac.dcm"), ct)
    assert "thresholded at 0.5" in caplog.text
    m = image.mask(1)
    assert m.sum() == 20 * 20 and m[5, 120:140, 120:140].all()


def test_refusals(ts, tmp_path):
    ct_file = sorted(ts["ct_dir"].iterdir())[0]
    with pytest.raises(InputError, match="not a DICOM Segmentation"):
        read_seg(ct_file)
    res = run("fill", ts["seg"], "-o", tmp_path / "x.png")
    assert res.exit_code == 4 and ".dcm" in res.output and not (tmp_path / "x.png").exists()
    res = run("fill", ts["seg"], "-o", tmp_path / "x.dcm", "--axis", "x")
    assert res.exit_code == 3 and "--axis" in res.output
    res = run("fill", ts["seg"], "-o", tmp_path / "x.dcm", "--roi", "A")
    assert res.exit_code == 3 and "--roi" in res.output
    res = run("convert", ts["seg"], "-o", tmp_path / "x.dcm")
    assert res.exit_code == 3 and "--ct is required" in res.output
    res = run("convert", ts["seg"], "-o", tmp_path / "x.nii.gz", "--format", "seg")
    assert res.exit_code == 3 and "--format" in res.output
    res = run("convert", ts["nifti"], "-o", tmp_path / "x.dcm", "--format", "seg")
    assert res.exit_code == 3 and "--ct is required" in res.output
    other = read_ct_series(ts["ct_dir"])
    other.frame_of_reference_uid = "1.2.3"
    with pytest.raises(InputError, match="Frame of Reference"):
        place_on_ct(read_seg(ts["seg"]), other)


def test_collector_paused_while_highdicom_works_and_resumed_as_it_was(ts, tmp_path):
    """No cyclic collection runs while a SEG is read or written (highdicom's objects are
    frozen out after the first); afterwards the collector runs as it did, after an error
    too, and stays off where it was off."""
    collections = []

    def count(phase, info):
        if phase == "start":
            collections.append(info["generation"])

    gc.enable()
    gc.callbacks.append(count)
    try:
        hd.seg.segread(ts["seg"]).get_volume()  # highdicom unpaused: many collections
        assert len(collections) > 20
        collections.clear()
        image = read_seg(ts["seg"])
        assert len(collections) <= 1  # at most the one that the first allocation after it starts
        write_seg(tmp_path / "again.dcm", segments=image.segments, labels=image.labels, like=image,
                  affine=image.affine)
        assert len(collections) <= 2
        assert gc.isenabled() and gc.get_freeze_count() > 0
        with pytest.raises(InputError, match="not a DICOM Segmentation"):
            read_seg(sorted(ts["ct_dir"].iterdir())[0])
        assert gc.isenabled()
        gc.disable()
        read_seg(tmp_path / "again.dcm")
        assert not gc.isenabled()
    finally:
        gc.callbacks.remove(count)
        gc.enable()


def _qa(*args, out):
    res = run("qa", *args, "--json", out)
    assert res.exit_code in (0, 6), res.output
    return json.loads(out.read_text())


def test_qa_compare_seg_as_the_label_images(ts, thinned):
    """qa compare of SEGs (own grid, and on --ct) gives the numbers of the same label images."""
    tmp = ts["tmp"]
    full_nii = tmp / "full_on_ct.nii.gz"
    write_volume_on_ct(full_nii, ts["vol"], ts["ct"], force=True)
    ref = _qa("compare", full_nii, tmp / "thin_f.nii.gz", "--drawn", tmp / "thin.nii.gz", out=tmp / "qa_nii.json")
    for extra in ((), ("--ct", ts["ct_dir"])):
        got = _qa("compare", ts["seg"], tmp / "thin_fct.dcm", "--drawn", tmp / "thin.dcm", *extra,
                  out=tmp / f"qa_seg{len(extra)}.json")
        a = {s["label"]: s for s in ref["structures"]}
        b = {s["label"]: s for s in got["structures"]}
        assert a.keys() == b.keys() and len(a) == 31  # labels: the recorded label values
        for k in a:
            assert b[k]["name"] == a[k]["name"]
            assert b[k]["scored_slices"] == a[k]["scored_slices"]
            assert b[k]["dice"] == pytest.approx(a[k]["dice"], abs=1e-9)
            assert b[k]["hd95_mm"] == pytest.approx(a[k]["hd95_mm"], abs=1e-6)
    # A SEG against a label image: on the CT (issue 12's mixed compare), refused without it.
    res = run("qa", "compare", ts["seg"], tmp / "thin_f.nii.gz")
    assert res.exit_code == 3 and "needs --ct" in res.output
    mixed = _qa("compare", ts["seg"], tmp / "thin_f.nii.gz", "--ct", ts["ct_dir"], out=tmp / "qa_mixed.json")
    assert len(mixed["structures"]) == 31
    assert all(0.5 < s["dice"] <= 1.0 for s in mixed["structures"])


def test_qa_check_seg_as_the_label_image(ts):
    tmp = ts["tmp"]
    full_nii = tmp / "full_on_ct2.nii.gz"
    write_volume_on_ct(full_nii, ts["vol"], ts["ct"], force=True)
    a = _qa("check", full_nii, out=tmp / "chk_nii.json")
    b = _qa("check", ts["seg"], out=tmp / "chk_seg.json")
    key = lambda r: sorted((s["label"], len(s["findings"])) for s in r["structures"])  # noqa: E731
    assert key(a) == key(b) and len(key(b)) == 31


def test_batch_manifest_with_a_seg_row(ts, thinned, tmp_path):
    tmp = ts["tmp"]
    (tmp_path / "m.csv").write_text(
        "input,output,ct\n"
        f"{tmp / 'thin.dcm'},seg_filled.dcm,\n"
        f"{tmp / 'thin.dcm'},seg_filled_ct.dcm,{ts['ct_dir']}\n"
        f"{tmp / 'thin.nii.gz'},nii_filled.nii.gz,\n"
    )
    res = run("batch", tmp_path / "m.csv", "-o", tmp_path / "out", "--jobs", "1")
    assert res.exit_code == 0, res.output
    want = place_on_ct(read_seg(tmp / "thin_fct.dcm"), ts["ct"]).labels
    for name in ("seg_filled.dcm", "seg_filled_ct.dcm"):
        got = place_on_ct(read_seg(tmp_path / "out" / name), ts["ct"]).labels
        assert np.array_equal(got, want), name
    rows = json.loads((tmp_path / "out" / "batch_summary.json").read_text())["cases"]
    assert {r["status"] for r in rows} == {"done"} and all(r["filled_slices"] > 0 for r in rows)


def test_the_slab_overlap_check_agrees_with_highdicoms():
    """rotflow's Segmentation decides Segments Overlap a few slices at a time; on stacks with
    and without a shared voxel (in the first slab, in the last) and on a non-binary one it
    says what highdicom's own check says."""
    from rotflow_cli.io.seg_overlap import segmentation_class

    ours, theirs = segmentation_class(), hd.seg.Segmentation
    numbers = np.array([1, 2, 3])
    rng = np.random.default_rng(0)
    for z in (None, 0, 19):
        stack = np.zeros((20, 8, 8, 3), np.uint8)
        stack[:, :3, :, 0] = 1
        stack[:, 3:6, :, 1] = 1
        stack[:, 6:, :, 2] = 1
        if z is not None:
            stack[z, 5, 5, 0] = 1  # segment 1 also on a voxel of segment 2
        want = theirs._check_and_cast_pixel_array(stack, numbers, "BINARY", np.uint8)[1]
        got = ours._check_and_cast_pixel_array(stack, numbers, "BINARY", np.uint8)[1]
        assert got == want == (hd.seg.SegmentsOverlapValues.NO if z is None else hd.seg.SegmentsOverlapValues.YES)
    bad = rng.integers(0, 2, (20, 8, 8, 3)).astype(np.uint8)
    bad[17, 0, 0, 1] = 2
    for cls in (ours, theirs):
        with pytest.raises(ValueError, match="must be binary"):
            cls._check_and_cast_pixel_array(bad, numbers, "BINARY", np.uint8)
