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
