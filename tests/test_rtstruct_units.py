"""io/rtstruct.py function by function on the real TotalSegmentator CT series: the ROI list
of messages, which contours count as drawn, one contour item, the long-contour test at its
limit, DS repair, and what write_filled_rtstruct writes (numbers, references, the marks of
generated contours, the source left as it was).

Fast enough for the mutation run of the module (scripts/mutation.py); the slice-level and
validator checks are in test_dicom_convert.py, test_dicom_fill.py and test_dicom_io.py.
"""

from __future__ import annotations

import copy
import datetime
import re

import numpy as np
import pydicom
import pytest
from pydicom.dataset import Dataset
from pydicom.sequence import Sequence as DicomSequence

from rotflow_cli import __version__
from rotflow_cli.io import rtstruct as rt
from rotflow_cli.io.dicom_ct import read_ct_series
from rotflow_cli.io.rtstruct import (
    GENERATED_CONTOUR_BASE,
    ROI,
    Contour,
    NewContour,
    NewROI,
    read_rtstruct,
    write_filled_rtstruct,
    write_new_rtstruct,
)


@pytest.fixture(scope="module")
def ct(data_dir):
    return read_ct_series(data_dir / "dicom" / "ts_ct_series")


def _square(ct, k, a, b):
    sq = np.array([[a, a], [a, b], [b, b], [b, a]], float)
    return ct.index_to_patient(sq, k)


def test_name_list():
    assert rt.name_list(["A"]) == "1 ROI: 'A'"
    assert rt.name_list([]) == "0 ROIs: "
    assert rt.name_list(["A", "B"]) == "2 ROIs: 'A', 'B'"
    names = [f"R{i}" for i in range(10)]
    assert rt.name_list(names) == "10 ROIs: " + ", ".join(repr(n) for n in names[:8]) + " and 2 more"
    assert rt.name_list(names[:8]) == "8 ROIs: " + ", ".join(repr(n) for n in names[:8])
    assert rt.name_list(names, limit=3) == "10 ROIs: 'R0', 'R1', 'R2' and 7 more"


def test_roi_drawn_and_lookup():
    pts = np.zeros((3, 3))
    drawn_only = ROI(1, "A", "1.2")
    assert drawn_only.drawn(Contour(pts, "CLOSED_PLANAR", number=200000))
    filled = ROI(1, "A", "1.2", generated_from=100001)
    assert filled.drawn(Contour(pts, "CLOSED_PLANAR", number=None))  # no number: drawn
    assert filled.drawn(Contour(pts, "CLOSED_PLANAR", number=100000))
    assert not filled.drawn(Contour(pts, "CLOSED_PLANAR", number=100001))  # the base itself
    assert not filled.drawn(Contour(pts, "CLOSED_PLANAR", number=100005))
    s = rt.RTStructure(path=None, rois=[ROI(1, "A", ""), ROI(2, "B", "")], frame_of_reference_uid="", study_uid="", dataset=Dataset())
    assert s.roi("B").number == 2
    with pytest.raises(KeyError):
        s.roi("C")


def test_contour_item_by_hand():
    pts = np.array([[1.25, -2.0, 30.0], [4.0, 5.123456789, 30.0], [0.0, 7.0, 30.0]])
    c = rt._contour_item(pts, 7, ("1.2.840.10008.5.1.4.1.1.2", "1.2.3.4"))
    assert c.ContourGeometricType == "CLOSED_PLANAR"
    assert c.NumberOfContourPoints == 3 and c.ContourNumber == 7
    assert list(c.ContourData) == ["1.25", "-2", "30", "4", "5.123457", "30", "0", "7", "30"]
    (img,) = c.ContourImageSequence
    assert (img.ReferencedSOPClassUID, img.ReferencedSOPInstanceUID) == ("1.2.840.10008.5.1.4.1.1.2", "1.2.3.4")
    flat = rt._contour_item(pts.ravel(), 8, None)  # a flat list of x\y\z
    assert flat.NumberOfContourPoints == 3 and "ContourImageSequence" not in flat


def test_contour_items_and_the_long_contour_limit():
    ds = Dataset()
    assert list(rt._contour_items(ds)) == [] and not rt._has_long_contour(ds)
    roi = Dataset()
    ds.ROIContourSequence = DicomSequence([roi])
    assert list(rt._contour_items(ds)) == []  # an ROI without contours
    c = Dataset()
    roi.ContourSequence = DicomSequence([c, Dataset()])  # the second has no Contour Data
    # DS text with backslashes between values: n values of 9 characters take 10 n - 1
    n = (0xFFFE + 1) // 10
    c.ContourData = ["1.2345678"] * n  # 10 n - 1 = 65529 characters
    assert list(rt._contour_items(ds)) == [c]
    assert not rt._has_long_contour(ds)
    c.ContourData = ["1.2345678"] * n + ["1.234"]  # 65535: one over
    assert rt._has_long_contour(ds)
    c.ContourData = ["1.2345678"] * n + ["1.23"]  # 65534: exactly the limit
    assert not rt._has_long_contour(ds)
    c.ContourData = "1" * 0xFFFE  # one value
    assert not rt._has_long_contour(ds)
    c.ContourData = "1" * 0xFFFF
    assert rt._has_long_contour(ds)


def test_fix_contour_ds_reformats_values_over_16_characters():
    ds = Dataset()
    c = Dataset()
    c.add_new("ContourData", "DS", ["1.0", "2.0", "3.0"])
    ds.ROIContourSequence = DicomSequence([Dataset()])
    ds.ROIContourSequence[0].ContourSequence = DicomSequence([c])
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # pydicom warns about the invalid value it is given
        c.ContourData = ["1.00000000000000001", "-2.5", "3.123456789012345678"]
    rt._fix_contour_ds(ds)
    assert [str(v) for v in c.ContourData] == ["1", "-2.5", "3.123457"]
    assert c.NumberOfContourPoints == 1


def test_written_dates_are_today(ct, tmp_path):
    out = write_new_rtstruct(tmp_path / "n.dcm", ct, [NewROI(1, "A", [NewContour(_square(ct, 4, 100.0, 140.0), 4)])])
    ds = pydicom.dcmread(out)
    for date, time in [(ds.StructureSetDate, ds.StructureSetTime), (ds.InstanceCreationDate, ds.InstanceCreationTime)]:
        when = datetime.datetime.strptime(date + time, "%Y%m%d%H%M%S")
        assert abs((datetime.datetime.now() - when).total_seconds()) < 3600


@pytest.fixture
def source(ct, tmp_path):
    """A new RTSTRUCT on the CT: ROI 1 drawn on slices 2 and 8 (Contour Numbers 1, 2),
    ROI 2 drawn on slice 5, ROI 3 with no contours at all (no Contour Sequence)."""
    rois = [
        NewROI(1, "Liver", [NewContour(_square(ct, 2, 100.0, 160.0), 2), NewContour(_square(ct, 8, 110.0, 170.0), 8)]),
        NewROI(2, "Spleen", [NewContour(_square(ct, 5, 300.0, 340.0), 5)]),
        NewROI(3, "Empty", []),
    ]
    path = write_new_rtstruct(tmp_path / "src.dcm", ct, rois)
    return read_rtstruct(path)


def test_write_filled_rtstruct_numbers_references_and_marks(source, ct, tmp_path):
    gen = {
        2: [],  # nothing generated for Spleen: left as drawn
        1: [NewContour(_square(ct, k, 100.0 + k, 160.0 + k), k) for k in (4, 6)],
        3: [NewContour(_square(ct, 3, 200.0, 220.0), None)],  # no slice: no image reference
    }
    # ROI 1's drawn contours already reach the base: generated numbers start above them
    source.dataset.ROIContourSequence[0].ContourSequence[1].ContourNumber = GENERATED_CONTOUR_BASE + 4
    before = copy.deepcopy(source.dataset)
    out = write_filled_rtstruct(source, tmp_path / "filled.dcm", gen, ct=ct, description="ignored here")
    assert source.dataset == before  # the source is not modified
    ds = pydicom.dcmread(out)
    assert ds.SOPInstanceUID != before.SOPInstanceUID and ds.SeriesInstanceUID != before.SeriesInstanceUID
    assert ds.FrameOfReferenceUID == source.frame_of_reference_uid
    assert ds.StructureSetDescription == (
        f"Copy of structure set {before.SOPInstanceUID} with 3 contours interpolated by rotflow "
        f"{__version__} (Contour Number >= {GENERATED_CONTOUR_BASE})"
    )
    by_roi = {int(rc.ReferencedROINumber): rc for rc in ds.ROIContourSequence}
    numbers = [int(c.ContourNumber) for c in by_roi[1].ContourSequence]
    assert numbers == [1, GENERATED_CONTOUR_BASE + 4, GENERATED_CONTOUR_BASE + 5, GENERATED_CONTOUR_BASE + 6]
    for c, k in zip(by_roi[1].ContourSequence[2:], (4, 6)):
        (img,) = c.ContourImageSequence
        assert img.ReferencedSOPInstanceUID == ct.sop_instance_uids[k]
        assert img.ReferencedSOPClassUID == (ct.sop_class_uids[k] or rt.CT_IMAGE_SOP_CLASS)
        np.testing.assert_allclose(np.array(c.ContourData, float).reshape(-1, 3), _square(ct, k, 100.0 + k, 160.0 + k), atol=1e-5)
    assert [int(c.ContourNumber) for c in by_roi[2].ContourSequence] == [1]
    (new,) = by_roi[3].ContourSequence  # ROI 3 had no Contour Sequence: one added
    assert int(new.ContourNumber) == GENERATED_CONTOUR_BASE and "ContourImageSequence" not in new
    ss = {int(s.ROINumber): s for s in ds.StructureSetROISequence}
    obs = {int(o.ReferencedROINumber): o for o in ds.RTROIObservationsSequence}
    for num, base, n in ((1, GENERATED_CONTOUR_BASE + 5, 2), (3, GENERATED_CONTOUR_BASE, 1)):
        assert ss[num].ROIGenerationAlgorithm == "SEMIAUTOMATIC"
        assert ss[num].ROIGenerationDescription == "drawn + rotflow rotational-flow interpolation"
        assert obs[num].ROIObservationDescription == (
            f"rotflow {__version__}: {n} contours interpolated by rotational flows between drawn "
            f"planes; they have Contour Number >= {base}"
        )
    assert ss[2].ROIGenerationAlgorithm == "AUTOMATIC" and "ROIObservationDescription" not in obs[2]
    # read back: which contours were generated
    back = read_rtstruct(out)
    liver = back.roi("Liver")
    assert liver.generated_from == GENERATED_CONTOUR_BASE + 5
    assert [liver.drawn(c) for c in liver.contours] == [True, True, False, False]
    assert back.roi("Spleen").generated_from is None
    assert [c.referenced_sop_uids for c in back.roi("Empty").contours] == [()]


def test_write_filled_rtstruct_without_ct_and_for_a_new_roi_number(source, tmp_path):
    # an ROI number with no ROI Contour item at all gets one; without a CT no contour
    # references an image, even with a slice index
    del source.dataset.ROIContourSequence[2]
    gen = {3: [NewContour(source.rois[0].contours[0].points + [0, 0, 0], 4)]}
    out = write_filled_rtstruct(source, tmp_path / "f.dcm", gen)
    ds = pydicom.dcmread(out)
    rc = [r for r in ds.ROIContourSequence if int(r.ReferencedROINumber) == 3]
    assert len(rc) == 1 and len(rc[0].ContourSequence) == 1
    # appended: the other ROIs keep their items and contours
    assert [(int(r.ReferencedROINumber), len(r.ContourSequence)) for r in ds.ROIContourSequence] == [(1, 2), (2, 1), (3, 1)]
    assert "ContourImageSequence" not in rc[0].ContourSequence[0]
    assert int(rc[0].ContourSequence[0].ContourNumber) == GENERATED_CONTOUR_BASE
    assert re.search(r"they have Contour Number >= 100001$", ds.RTROIObservationsSequence[2].ROIObservationDescription)


def test_write_filled_rtstruct_of_a_sparse_source(source, ct, tmp_path, caplog):
    # A source with no ROI Contour Sequence, no RT ROI Observations, no Frame of Reference UID
    # of its own or on an ROI, no SOP Instance UID, an empty Contour Number, a label too long
    # for its VR and a contour referencing an image not in the CT: the copy still numbers,
    # marks and references, and the warnings name the source file.
    ds = source.dataset
    keep = copy.deepcopy(ds.ROIContourSequence)
    for kw in ("ROIContourSequence", "RTROIObservationsSequence", "FrameOfReferenceUID", "SOPInstanceUID"):
        delattr(ds, kw)
    del ds.StructureSetROISequence[1].ReferencedFrameOfReferenceUID
    gen = {1: [NewContour(_square(ct, 4, 100.0, 160.0), 4)]}
    out = write_filled_rtstruct(source, tmp_path / "a.dcm", gen, ct=ct)
    back = pydicom.dcmread(out)
    assert [int(rc.ReferencedROINumber) for rc in back.ROIContourSequence] == [1]
    assert int(back.ROIContourSequence[0].ContourSequence[0].ContourNumber) == GENERATED_CONTOUR_BASE
    assert back.FrameOfReferenceUID == source.frame_of_reference_uid
    assert back.StructureSetROISequence[1].ReferencedFrameOfReferenceUID == source.frame_of_reference_uid
    assert back.StructureSetDescription.startswith("Copy of structure set  with 1 contours")
    # the drawn contours back, one with an empty Contour Number and one pointing elsewhere
    ds.ROIContourSequence = keep
    ds.ROIContourSequence[0].ContourSequence[0].ContourNumber = ""
    ds.ROIContourSequence[1].ContourSequence[0].ContourImageSequence[0].ReferencedSOPInstanceUID = "1.2.3.999"
    ds.StructureSetLabel = "a label longer than sixteen"
    caplog.clear()
    out = write_filled_rtstruct(source, tmp_path / "b.dcm", gen, ct=ct)
    back = pydicom.dcmread(out)
    liver = back.ROIContourSequence[0].ContourSequence
    assert [None if c.ContourNumber in (None, "") else int(c.ContourNumber) for c in liver] == [None, 2, GENERATED_CONTOUR_BASE]
    spleen = back.ROIContourSequence[1].ContourSequence[0]
    assert spleen.ContourImageSequence[0].ReferencedSOPInstanceUID == ct.sop_instance_uids[5]
    warned = [r.getMessage() for r in caplog.records]
    assert any(m.startswith(f"{source.path}: references images that are not in the CT series") for m in warned), warned
    assert any(m.startswith(f"{source.path}: Structure Set Label") for m in warned), warned


def test_write_filled_rtstruct_references_the_slices_own_sop_class(source, ct, tmp_path):
    import dataclasses

    mr = "1.2.840.10008.5.1.4.1.1.4"
    for classes, want in (([mr] * len(ct.sop_class_uids), mr), ([""] * len(ct.sop_class_uids), rt.CT_IMAGE_SOP_CLASS)):
        other = dataclasses.replace(ct, sop_class_uids=classes)
        out = write_filled_rtstruct(source, tmp_path / f"c{len(want)}.dcm", {1: [NewContour(_square(ct, 4, 100.0, 160.0), 4)]}, ct=other)
        c = pydicom.dcmread(out).ROIContourSequence[0].ContourSequence[-1]
        assert c.ContourImageSequence[0].ReferencedSOPClassUID == want


def test_finalize_makes_a_new_instance_with_every_type_1_and_2_attribute(ct, tmp_path):
    out = write_new_rtstruct(tmp_path / "n.dcm", ct, [NewROI(1, "A", [NewContour(_square(ct, 4, 100.0, 140.0), 4)])])
    ds = pydicom.dcmread(out)
    assert ds.preamble == b"\0" * 128
    assert ds.SOPClassUID == rt.RTSTRUCT_SOP_CLASS and ds.Modality == "RTSTRUCT"
    assert ds.SOPInstanceUID != ds.SeriesInstanceUID
    assert ds.SeriesDate == ds.StructureSetDate == ds.InstanceCreationDate
    assert ds.SeriesTime == ds.StructureSetTime == ds.InstanceCreationTime
    assert (ds.SeriesNumber, ds.InstanceNumber) == (999, 1)
    assert (ds.SeriesDescription, ds.Manufacturer, ds.SoftwareVersions) == ("rotflow", "rotflow", f"rotflow {__version__}")
    assert ds.StructureSetDescription == f"created by rotflow {__version__} convert"
    assert ds.StructureSetLabel == "rotflow"
    assert ds.FrameOfReferenceUID == ct.frame_of_reference_uid
    m = ds.file_meta
    assert (m.MediaStorageSOPClassUID, m.MediaStorageSOPInstanceUID) == (ds.SOPClassUID, ds.SOPInstanceUID)
    assert m.TransferSyntaxUID == pydicom.uid.ExplicitVRLittleEndian
    assert m.ImplementationClassUID == pydicom.uid.PYDICOM_IMPLEMENTATION_UID
    assert m.ImplementationVersionName == f"ROTFLOW_{__version__}"[:16]


def test_finalize_fills_what_a_bare_set_lacks(caplog):
    ds = Dataset()
    s, o = Dataset(), Dataset()
    ds.StructureSetROISequence = DicomSequence([s])
    ds.RTROIObservationsSequence = DicomSequence([o])
    with caplog.at_level("WARNING"):
        rt._finalize(ds, for_uid="1.2.3", description="x" * 1100, where="here")
    assert "no Study Instance UID" in caplog.text and ds.StudyInstanceUID
    assert ds.StructureSetDescription == "x" * 1024 and ds.StructureSetLabel == "rotflow"
    for kw in ("PatientName", "PatientID", "PatientBirthDate", "PatientSex", "StudyDate", "StudyTime", "ReferringPhysicianName",
               "StudyID", "AccessionNumber", "OperatorsName", "PositionReferenceIndicator"):
        assert kw in ds and ds[kw].value is not None and str(ds[kw].value) == "", kw
    assert (s.ROIGenerationAlgorithm, s.ROIName, s.ReferencedFrameOfReferenceUID) == ("", "", "1.2.3")
    assert (o.RTROIInterpretedType, o.ROIInterpreter) == ("", "")
    kept = Dataset()
    kept.StructureSetLabel, kept.StudyInstanceUID, kept.PatientID = "Mine", "1.9", "P7"
    rt._finalize(kept, for_uid="", description="", where="here")
    assert (kept.StructureSetLabel, kept.StudyInstanceUID, kept.PatientID) == ("Mine", "1.9", "P7") and "FrameOfReferenceUID" not in kept


# --------------------------------------------------------------------------- fourth pass
# (the survivors of the complete mutmut run of io/rtstruct.py, benchmarks/RESULTS.md)


def test_format_ds_signs_and_the_16_character_limit():
    assert [rt.format_ds(v) for v in (-0.0000001, -0.0, 0.0, -2.5, 10.0, 0.125)] == ["0", "0", "0", "-2.5", "10", "0.125"]
    # 16 characters is a valid DS: kept exact (pydicom's formatting would round it to
    # 1.2345678901e+15, 23456 off)
    assert rt.format_ds(1234567890123456.0) == "1234567890123456"
    assert rt.format_ds(-123456789012345.0) == "-123456789012345"
    # 17 and more: pydicom's formatting, at most 16
    for v, want in ((1234567890.123456, "1234567890.12346"), (-1.5e20, "-1.5e+20"), (-123456789012345.67, "-1.234567890e+14"), (1e16, "1e+16")):
        assert rt.format_ds(v) == want == pydicom.valuerep.format_number_as_ds(v) and len(want) <= 16


def test_ints_of_one_value_and_of_several():
    assert rt._ints("255") == (255,)  # one value stored with a text VR: one number, not its digits
    assert rt._ints(pydicom.valuerep.IS("7")) == (7,)
    assert rt._ints(["1", "2.0", "3"]) == (1, 2, 3)
    assert rt._ints("") == () and rt._ints(None) == () and rt._ints(["1", "x"]) == ()


def _raw_contour(value: bytes) -> Dataset:
    """A contour item as pydicom reads it from a file: Contour Data not yet parsed."""
    from pydicom.dataelem import RawDataElement
    from pydicom.tag import Tag

    c = Dataset()
    c[0x30060050] = RawDataElement(Tag(0x30060050), "DS", len(value), value, 0, False, True)
    return c


def test_contour_floats_of_raw_missing_and_empty_contour_data():
    assert rt._contour_floats(Dataset()).shape == (0,)  # no Contour Data
    for raw, want in ((b"1\\-2.5\\3 ", [1, -2.5, 3]), (b"1\\2\\3\0", [1, 2, 3]), (b" 4\\5\\6", [4, 5, 6])):
        np.testing.assert_array_equal(rt._contour_floats(_raw_contour(raw)), want)
    for empty in (b"", b"  ", b"\0\0", b" \0"):  # no points (null padding too)
        assert rt._contour_floats(_raw_contour(empty)).shape == (0,), empty
    for bad in (b"X", b"1\\2\\abc", b"1\\\\3"):
        with pytest.raises(ValueError):
            rt._contour_floats(_raw_contour(bad))


def test_contour_items_without_points_are_skipped_when_read(source, tmp_path, caplog):
    ds = source.dataset
    missing, empty = Dataset(), Dataset()
    missing.ContourGeometricType = empty.ContourGeometricType = "CLOSED_PLANAR"
    empty.ContourData = []
    ds.ROIContourSequence[1].ContourSequence.extend([missing, empty])
    ds.save_as(tmp_path / "holes.dcm")
    with caplog.at_level("WARNING"):
        back = read_rtstruct(tmp_path / "holes.dcm")
    assert len(back.roi("Spleen").contours) == 1
    assert "ROI 2: 2 contour(s) with no points (empty Contour Data) skipped" in caplog.text


def test_fix_contour_ds_at_16_characters_and_the_number_of_points():
    import warnings

    def fixed(values, n=None):
        c = Dataset()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # pydicom warns about invalid values it is given
            c.add_new("ContourData", "DS", values)
        if n is not None:
            c.NumberOfContourPoints = n
        ds = Dataset()
        ds.ROIContourSequence = DicomSequence([Dataset()])
        ds.ROIContourSequence[0].ContourSequence = DicomSequence([c])
        rt._fix_contour_ds(ds)
        values = c.ContourData if isinstance(c.ContourData, pydicom.multival.MultiValue) else [c.ContourData]
        return [str(v) for v in values], c.NumberOfContourPoints

    assert fixed(["1.23456789012345", "2", "3"]) == (["1.23456789012345", "2", "3"], 1)  # 16: valid, kept
    assert fixed(["1.000000000000001", "2", "3"]) == (["1", "2", "3"], 1)  # 17: re-formatted
    nine = [str(v) for v in range(9)]
    for n in (3, "3"):
        assert fixed(nine, n) == (nine, 3)
    for wrong in (27, 5, 1):  # 3 x 9, and neither 9 / 3 nor 9 / 4
        assert fixed(nine, wrong) == (nine, 3), wrong
    assert fixed([str(v) for v in range(12)], 3)[1] == 4  # 12 values: 4 points, not 12 / 4
    assert fixed(nine, "") == (nine, 3)  # empty (invalid; int("") raised before)


def test_write_filled_rtstruct_keeps_or_sets_the_number_of_contour_points(source, ct, tmp_path):
    # Drawn contours are copied unchanged: a valid "+4" stays as written; an empty Number of
    # Contour Points (invalid; it crashed the copy) and a wrong one are set to the count.
    liver = source.dataset.ROIContourSequence[0].ContourSequence
    spleen = source.dataset.ROIContourSequence[1].ContourSequence
    liver[0].NumberOfContourPoints, liver[1].NumberOfContourPoints, spleen[0].NumberOfContourPoints = "+4", None, 7
    source.dataset.save_as(tmp_path / "src2.dcm")
    src = read_rtstruct(tmp_path / "src2.dcm")
    out = write_filled_rtstruct(src, tmp_path / "f.dcm", {1: [NewContour(_square(ct, 4, 100.0, 160.0), 4)]}, ct=ct)
    back = pydicom.dcmread(out)
    written = [c["NumberOfContourPoints"].value for rc in back.ROIContourSequence for c in rc.get("ContourSequence", [])]
    assert written == [4, 4, 4, 4]
    assert b"+4" in out.read_bytes()


def test_finalize_keeps_an_roi_own_frame_of_reference():
    ds = Dataset()
    own, bare = Dataset(), Dataset()
    own.ReferencedFrameOfReferenceUID = "1.2.9"
    ds.StructureSetROISequence = DicomSequence([own, bare])
    rt._finalize(ds, for_uid="1.2.3", description="", where="here")
    assert (own.ReferencedFrameOfReferenceUID, bare.ReferencedFrameOfReferenceUID) == ("1.2.9", "1.2.3")
    ds = Dataset()
    bare = Dataset()
    ds.StructureSetROISequence = DicomSequence([bare])
    rt._finalize(ds, for_uid="", description="", where="here")  # no frame to give
    assert "ReferencedFrameOfReferenceUID" not in bare


def test_finalize_cuts_the_implementation_version_name_to_16(monkeypatch):
    monkeypatch.setattr(rt, "__version__", "10.20.30.dev20261215")
    ds = Dataset()
    rt._finalize(ds, for_uid="", description="", where="here")
    assert ds.file_meta.ImplementationVersionName == "ROTFLOW_10.20.30"


def test_check_rtstruct_output_message(tmp_path):
    from rotflow_cli.errors import OutputError

    rt.check_rtstruct_output(tmp_path / "a.dcm")
    rt.check_rtstruct_output(tmp_path / "a.DCM")
    for name, suffix, hint in (("m.nii.gz", "'.nii.gz'", " (for masks of an RTSTRUCT, use rotflow convert)"), ("m", "'(none)'", "")):
        with pytest.raises(OutputError) as err:
            if hint:
                rt.check_rtstruct_output(tmp_path / name)
            else:
                rt.check_rtstruct_output(tmp_path / name, hint="")
        assert str(err.value) == f"{tmp_path / name}: unknown extension {suffix} for an RTSTRUCT output; use .dcm{hint}"


def _one_roi(ct):
    return [NewROI(1, "A", [NewContour(_square(ct, 4, 100.0, 140.0), 4)])]


def test_derived_uids_are_warned_once_per_ct_folder(ct, tmp_path, caplog):
    import dataclasses

    a = dataclasses.replace(ct, source=tmp_path / "a", derived_uids=("Study", "Series"))
    b = dataclasses.replace(ct, source=tmp_path / "b", derived_uids=("Series",))
    given = dataclasses.replace(ct, source=tmp_path / "c", derived_uids=())
    with caplog.at_level("WARNING"):
        for k, one in enumerate((a, a, b, given, b)):
            write_new_rtstruct(tmp_path / f"{k}.dcm", one, _one_roi(ct))
    warned = [r.getMessage() for r in caplog.records if "CT has no" in r.getMessage()]
    tail = "Instance UID; the RTSTRUCT references UIDs derived from its slices"
    assert warned == [f"{tmp_path / 'a'}: CT has no Study or Series {tail}", f"{tmp_path / 'b'}: CT has no Series {tail}"]


def test_write_new_rtstruct_specific_character_set(ct, tmp_path):
    import dataclasses

    assert ct.patient["SpecificCharacterSet"] == "ISO_IR 100"
    without = {k: v for k, v in ct.patient.items() if k != "SpecificCharacterSet"}
    for patient, want in ((ct.patient, "ISO_IR 100"), (without, "ISO_IR 192"), ({**ct.patient, "SpecificCharacterSet": ""}, "ISO_IR 192")):
        other = dataclasses.replace(ct, patient=patient)
        out = write_new_rtstruct(tmp_path / "cs.dcm", other, _one_roi(ct))
        assert pydicom.dcmread(out).SpecificCharacterSet == want


def test_write_new_rtstruct_copies_the_ct_and_writes_each_roi(ct, tmp_path, caplog):
    import dataclasses

    mr = "1.2.840.10008.5.1.4.1.1.4"
    n = len(ct.sop_instance_uids)
    other = dataclasses.replace(ct, source=tmp_path / "ct", sop_class_uids=[mr] * n,
                                patient={**ct.patient, "StudyID": "S" * 17})  # one value too long: repaired
    label = "StructureSetLabel" * 5  # 85 characters
    rois = [
        NewROI(4, "N" * 70, [NewContour(_square(ct, 4, 100.0, 140.0), 4), NewContour(_square(ct, 6, 100.0, 140.0), None)],
               color=(1, 2, 3), interpreted_type="ORGAN", generation_algorithm="MANUAL", generation_description="d" * 70),
        NewROI(9, "B", [NewContour(_square(ct, 5, 300.0, 340.0), 5)]),
    ]
    caplog.clear()
    with caplog.at_level("WARNING"):
        out = write_new_rtstruct(tmp_path / "new.dcm", other, rois, label=label)
    ds = pydicom.dcmread(out)
    for k, v in ct.patient.items():
        if k not in ("SpecificCharacterSet", "StudyID"):
            assert ds[k].value == v, k
    assert ds.StudyID == "S" * 16 and ds.StudyInstanceUID == ct.study_uid
    # the repair's warning names the CT; nothing else was cut (rotflow cuts to the VR itself)
    warned = [r.getMessage() for r in caplog.records if "allows" in r.getMessage()]
    assert len(warned) == 1 and warned[0].startswith(f"{tmp_path / 'ct'}: Study ID"), warned
    assert (ds.StructureSetLabel, ds.StructureSetName) == (label[:16], label[:64])
    (fr,) = ds.ReferencedFrameOfReferenceSequence
    (st,) = fr.RTReferencedStudySequence
    assert fr.FrameOfReferenceUID == ct.frame_of_reference_uid
    assert (st.ReferencedSOPClassUID, st.ReferencedSOPInstanceUID) == ("1.2.840.10008.3.1.2.3.1", ct.study_uid)
    (series,) = st.RTReferencedSeriesSequence
    assert series.SeriesInstanceUID == ct.series_uid
    assert [(i.ReferencedSOPClassUID, i.ReferencedSOPInstanceUID) for i in series.ContourImageSequence] == [(mr, u) for u in ct.sop_instance_uids]
    ss = [(int(s.ROINumber), s.ReferencedFrameOfReferenceUID, s.ROIName, s.ROIGenerationAlgorithm, s.get("ROIGenerationDescription"))
          for s in ds.StructureSetROISequence]
    assert ss == [(4, ct.frame_of_reference_uid, "N" * 64, "MANUAL", "d" * 64), (9, ct.frame_of_reference_uid, "B", "AUTOMATIC", None)]
    rc = ds.ROIContourSequence
    assert [(int(r.ReferencedROINumber), list(r.ROIDisplayColor)) for r in rc] == [(4, [1, 2, 3]), (9, list(rt._DEFAULT_COLORS[1]))]
    first, second = rc[0].ContourSequence
    assert (int(first.ContourNumber), int(second.ContourNumber)) == (1, 2)
    (img,) = first.ContourImageSequence
    assert (img.ReferencedSOPClassUID, img.ReferencedSOPInstanceUID) == (mr, ct.sop_instance_uids[4])
    assert "ContourImageSequence" not in second  # no slice given
    obs = [(int(o.ObservationNumber), int(o.ReferencedROINumber), o.RTROIInterpretedType, str(o.ROIInterpreter))
           for o in ds.RTROIObservationsSequence]
    assert obs == [(4, 4, "ORGAN", ""), (9, 9, "", "")]


def test_contour_floats_of_parsed_contour_data():
    # Contour Data already parsed (accessed, or set in memory; pydicom refuses a non-numeric DS
    # then): the same floats as from the raw bytes
    c = Dataset()
    for value, want in ((["1", "-2.5", "3"], [1, -2.5, 3]), ("5", [5]), ([], []), ("", []), (None, [])):
        c.ContourData = value
        got = rt._contour_floats(c)
        assert got.dtype == float and got.shape == (len(want),) and list(got) == want, value


def test_read_rtstruct_of_a_folder_and_of_a_file_cut_in_its_last_value(source, tmp_path):
    from rotflow_cli.errors import InputError

    with pytest.raises(InputError) as err:
        read_rtstruct(tmp_path)
    assert str(err.value) == f"{tmp_path}: is a folder; an RTSTRUCT file is expected"
    # pydicom reads a file cut inside its last (top-level) value without complaint
    ds = source.dataset
    ds.ReviewerName = "R" * 40  # (300E,0008), after every RT sequence
    whole = tmp_path / "whole.dcm"
    ds.save_as(whole)
    assert read_rtstruct(whole).dataset.ReviewerName == "R" * 40
    cut = tmp_path / "cut.dcm"
    cut.write_bytes(whole.read_bytes()[:-10])
    with pytest.raises(InputError) as err:
        read_rtstruct(cut)
    assert str(err.value) == f"{cut}: cannot be read as DICOM: file is truncated (element (300E,0008) has 30 of 40 bytes)"


def _saved(ds, path, *, bare=False):
    if bare:  # no preamble, no file meta: as older systems write
        ds = copy.deepcopy(ds)
        ds.file_meta = pydicom.dataset.FileMetaDataset()
        pydicom.dcmwrite(path, ds, enforce_file_format=False, implicit_vr=True, little_endian=True)
        data = path.read_bytes()
        path.write_bytes(data[132:] if data[128:132] == b"DICM" else data)
    else:
        ds.save_as(path)
    return path


def test_read_rtstruct_what_it_takes_for_an_rtstruct(source, ct, tmp_path):
    from rotflow_cli.errors import InputError

    ds = source.dataset
    names = [r.name for r in source.rois]
    bare = _saved(ds, tmp_path / "bare.dcm", bare=True)
    assert bare.read_bytes()[128:132] != b"DICM"
    assert [r.name for r in read_rtstruct(bare).rois] == names
    text = tmp_path / "text.dcm"
    text.write_bytes(b"not a DICOM file, only some text\n" * 8)
    with pytest.raises(InputError) as err:
        read_rtstruct(text)
    assert str(err.value).startswith(f"{text}: cannot be read as DICOM: ")
    # a data set without preamble is read only when it starts like DICOM (group 0002 or 0008)
    odd = copy.deepcopy(ds)
    for tag in [t for t in odd.keys() if t.group == 0x0008]:
        del odd[tag]
    odd = _saved(odd, tmp_path / "odd.dcm", bare=True)
    with pytest.raises(InputError) as err:
        read_rtstruct(odd)
    assert str(err.value).startswith(f"{odd}: cannot be read as DICOM: "), str(err.value)
    slice0 = sorted(ct.source.iterdir())[0]
    with pytest.raises(InputError) as err:
        read_rtstruct(slice0)
    assert str(err.value) == f"{slice0}: is a CT object (CT Image Storage), not an RTSTRUCT"
    # the SOP class (of the data set or its file meta) or the modality says RTSTRUCT: enough
    for drop in (["Modality"], ["SOPClassUID"], ["SOPClassUID", "Modality"]):
        one = copy.deepcopy(ds)
        for kw in drop:
            delattr(one, kw)
        assert [r.name for r in read_rtstruct(_saved(one, tmp_path / "one.dcm")).rois] == names, drop
    one = copy.deepcopy(ds)
    one.Modality, one.SOPClassUID = "CT", rt.CT_IMAGE_SOP_CLASS
    one.file_meta.MediaStorageSOPClassUID = rt.RTSTRUCT_SOP_CLASS
    with pytest.raises(InputError, match=r"is a CT object \(CT Image Storage\), not an RTSTRUCT"):
        read_rtstruct(_saved(one, tmp_path / "ct.dcm"))
    one = copy.deepcopy(ds)
    del one.StructureSetROISequence
    with pytest.raises(InputError) as err:
        read_rtstruct(_saved(one, tmp_path / "noroi.dcm"))
    assert str(err.value) == f"{tmp_path / 'noroi.dcm'}: RTSTRUCT has no Structure Set ROI Sequence"


def test_read_rtstruct_fields_and_their_fallbacks(source, tmp_path):
    ds = source.dataset
    for_uid = source.frame_of_reference_uid
    assert for_uid == ds.ReferencedFrameOfReferenceSequence[0].FrameOfReferenceUID and source.study_uid == ds.StudyInstanceUID
    ss, rc, obs = ds.StructureSetROISequence, ds.ROIContourSequence, ds.RTROIObservationsSequence
    del ss[1].ROIName
    ss[2].ROIName = ""
    ss[0].ReferencedFrameOfReferenceUID = "1.2.77"
    del ss[1].ReferencedFrameOfReferenceUID
    rc[0].ROIDisplayColor = [10, 20, 30]
    rc[1].ROIDisplayColor = [10, 20]  # not a colour
    del rc[2].ROIDisplayColor
    obs[0].RTROIInterpretedType = "ORGAN"
    obs[0].ROIObservationDescription = "rotflow 0.0.9: 3 contours interpolated ...; they have Contour Number >= 100007"
    obs[1].ROIObservationDescription = "drawn by hand; Contour Number >= 5"  # not rotflow's
    first, second = rc[0].ContourSequence
    first.ContourGeometricType, first.ContourNumber = "closed_planar", ""
    del second.ContourNumber
    second.add_new(0x30060048, "LO", "")  # empty, written with a text VR: read as "", not None
    del second.ContourImageSequence
    back = read_rtstruct(_saved(ds, tmp_path / "f.dcm"))
    assert back.study_uid == ds.StudyInstanceUID and back.frame_of_reference_uid == for_uid
    got = [(r.number, r.name, r.frame_of_reference_uid, r.color, r.interpreted_type, r.generated_from) for r in back.rois]
    assert got == [(1, "Liver", "1.2.77", (10, 20, 30), "ORGAN", 100007), (2, "ROI 2", for_uid, None, "", None),
                   (3, "ROI 3", for_uid, None, "", None)]
    a, b = back.rois[0].contours
    assert (a.geometric_type, a.number, b.number) == ("CLOSED_PLANAR", None, None)
    assert a.referenced_sop_uids == (str(first.ContourImageSequence[0].ReferencedSOPInstanceUID),) and b.referenced_sop_uids == ()
    np.testing.assert_allclose(a.points, np.array(first.ContourData, float).reshape(-1, 3))
    assert back.rois[1].contours[0].number == 1 and back.rois[2].contours == []
    # the Frame of Reference: the first referenced frame that has one, else the data set's own
    del ds.ReferencedFrameOfReferenceSequence[0].FrameOfReferenceUID
    extra = Dataset()
    extra.FrameOfReferenceUID = "1.2.88"
    ds.ReferencedFrameOfReferenceSequence.append(extra)
    assert read_rtstruct(_saved(ds, tmp_path / "g.dcm")).frame_of_reference_uid == "1.2.88"
    del ds.ReferencedFrameOfReferenceSequence
    ds.FrameOfReferenceUID = "1.2.99"
    back = read_rtstruct(_saved(ds, tmp_path / "h.dcm"))
    assert back.frame_of_reference_uid == "1.2.99" and back.rois[1].frame_of_reference_uid == "1.2.99"


def test_read_rtstruct_refuses_contour_data_that_is_not_triplets_of_numbers(source, tmp_path):
    from rotflow_cli.errors import InputError

    ds = source.dataset
    c = ds.ROIContourSequence[0].ContourSequence[1]
    c.ContourData = ["1", "2", "3", "4"]
    with pytest.raises(InputError) as err:
        read_rtstruct(_saved(ds, tmp_path / "four.dcm"))
    assert str(err.value) == f"{tmp_path / 'four.dcm'}: ROI 1 contour 2: Contour Data is not a list of x\\y\\z triplets"
    del c.ContourData
    c.add_new(0x30060050, "LO", ["1", "2", "abc"])  # written with a text VR: read as text
    with pytest.raises(InputError) as err:
        read_rtstruct(_saved(ds, tmp_path / "text.dcm"))
    assert str(err.value) == f"{tmp_path / 'text.dcm'}: ROI 1 contour 2: Contour Data is not numeric"


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf"])
def test_read_rtstruct_refuses_contour_data_that_is_not_finite(source, tmp_path, bad):
    # A NaN vertex went through to the rasteriser, which dropped its two edges and filled a
    # stray stretch of a row (found by the raster mutants' review, sixth session).
    from rotflow_cli.errors import InputError

    ds = source.dataset
    c = ds.ROIContourSequence[0].ContourSequence[1]
    values = [str(v) for v in c.ContourData]
    values[4] = bad
    del c.ContourData
    c.add_new(0x30060050, "DS", values)
    path = _saved(ds, tmp_path / "nan.dcm")
    with pytest.raises(InputError) as err:
        read_rtstruct(path)
    assert str(err.value) == f"{path}: ROI 1 contour 2: Contour Data holds a value that is not a finite number"


def test_read_rtstruct_of_a_sparse_set(source, tmp_path):
    from rotflow_cli.errors import InputError

    ds = source.dataset
    rc, obs = ds.ROIContourSequence, ds.RTROIObservationsSequence
    del obs[0].RTROIInterpretedType
    del obs[2]  # ROI 3: no observation
    del rc[1]  # ROI 2: no ROI Contour item
    first = rc[0].ContourSequence[0]
    del first.ContourGeometricType
    del first.ContourImageSequence[0].ReferencedSOPInstanceUID
    path = _saved(ds, tmp_path / "s.dcm")
    back = read_rtstruct(path)
    assert back.path == path
    assert [(r.number, r.interpreted_type, len(r.contours)) for r in back.rois] == [(1, "", 2), (2, "", 0), (3, "", 0)]
    a = back.rois[0].contours[0]
    assert (a.geometric_type, a.referenced_sop_uids) == ("", ("",))
    # no frame of reference, study, ROI contours or observations at all
    for kw in ("ReferencedFrameOfReferenceSequence", "FrameOfReferenceUID", "StudyInstanceUID", "ROIContourSequence", "RTROIObservationsSequence"):
        if kw in ds:
            delattr(ds, kw)
    for s in ds.StructureSetROISequence:
        del s.ReferencedFrameOfReferenceUID
    back = read_rtstruct(_saved(ds, tmp_path / "t.dcm"))
    assert (back.frame_of_reference_uid, back.study_uid) == ("", "")
    assert [(r.frame_of_reference_uid, r.interpreted_type, r.contours, r.color) for r in back.rois] == [("", "", [], None)] * 3
    # no SOP class and no file meta: the Modality alone says RTSTRUCT; without it, not known as one
    del ds.SOPClassUID
    assert len(read_rtstruct(_saved(ds, tmp_path / "m.dcm", bare=True)).rois) == 3
    del ds.Modality
    bare = _saved(ds, tmp_path / "u.dcm", bare=True)
    with pytest.raises(InputError) as err:
        read_rtstruct(bare)
    assert str(err.value) == f"{bare}: is a ? object (unknown SOP class), not an RTSTRUCT"
