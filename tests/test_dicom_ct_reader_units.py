"""read_ct_series on modified copies of the real CT series (tests/data/dicom/ts_ct_series,
anonymised: empty Study/Series Instance UID and SOP Class UID in the datasets): every field
it returns, checked against pydicom, and the series it refuses."""

from __future__ import annotations

import hashlib
import shutil
import tracemalloc
from pathlib import Path

import numpy as np
import pydicom
import pytest

from rotflow_cli.errors import InputError
from rotflow_cli.io.dicom_ct import derived_uid, read_ct_series

SRC = Path(__file__).parent / "data" / "dicom" / "ts_ct_series"
FILES = sorted(SRC.iterdir())


def _copy(tmp_path, edit=None, keep=None):
    out = tmp_path / "ct"
    out.mkdir()
    for i, f in enumerate(FILES):
        if keep is not None and i not in keep:
            continue
        if edit is None:
            shutil.copy(f, out / f.name)
            continue
        ds = pydicom.dcmread(f)
        if edit(i, ds) is not False:
            ds.save_as(out / f.name)
    return out


def _read_or_refused(folder, refusal):
    """The whole series is read (``refusal`` None), or refused with a message matching it."""
    if refusal is None:
        assert read_ct_series(folder).shape[0] == len(FILES)
    else:
        with pytest.raises(InputError, match=refusal):
            read_ct_series(folder)


def test_every_field_of_the_real_series():
    ct = read_ct_series(SRC)
    dss = [pydicom.dcmread(f, stop_before_pixels=True) for f in FILES]
    dss.sort(key=lambda d: float(d.ImagePositionPatient[2]))
    sops = [str(d.file_meta.MediaStorageSOPInstanceUID) for d in dss]
    assert ct.sop_instance_uids == sops
    assert ct.sop_class_uids == [str(d.file_meta.MediaStorageSOPClassUID) for d in dss] == ["1.2.840.10008.5.1.4.1.1.2"] * 20
    assert ct.instance_numbers == [int(d.InstanceNumber) for d in dss]
    assert ct.source == SRC
    assert ct.derived_uids == ("Study", "Series")
    fo = str(dss[0].FrameOfReferenceUID)
    assert ct.frame_of_reference_uid == fo
    for what, uid in (("study", ct.study_uid), ("series", ct.series_uid)):
        digest = hashlib.sha256("\\".join([what, fo, *sops]).encode()).hexdigest()
        assert uid == pydicom.uid.PYDICOM_ROOT_UID + str(int(digest[:30], 16))[:30] == derived_uid(what, fo, *sops)
    assert ct.patient == {k: dss[0][k].value for k in ("PatientName", "PatientID", "StudyDate", "PatientSex", "PatientAge") if k in dss[0]} | {
        k: dss[0][k].value for k in ct.patient}
    assert ct.patient["PatientID"] == dss[0].PatientID
    assert ct.shape == (20, 512, 512)
    np.testing.assert_allclose(ct.origins, [[float(v) for v in d.ImagePositionPatient] for d in dss])


def test_uids_given_and_dataset_values_before_file_meta(tmp_path):
    def edit(i, ds):
        ds.StudyInstanceUID, ds.SeriesInstanceUID = "1.2.3.4", "1.2.3.5"
        ds.SOPClassUID = "1.2.840.10008.5.1.4.1.1.2.1"
        if i == 3:
            ds.SOPInstanceUID = "1.2.3.99"
    ct = read_ct_series(_copy(tmp_path, edit))
    assert (ct.study_uid, ct.series_uid, ct.derived_uids) == ("1.2.3.4", "1.2.3.5", ())
    assert ct.sop_class_uids == ["1.2.840.10008.5.1.4.1.1.2.1"] * 20
    assert "1.2.3.99" in ct.sop_instance_uids


def test_no_sop_uids_anywhere(tmp_path):
    def edit(i, ds):
        if i == 2:
            del ds.SOPInstanceUID
            del ds.file_meta.MediaStorageSOPInstanceUID
    with pytest.raises(InputError, match="no SOP Instance UID"):
        read_ct_series(_copy(tmp_path, edit))


def test_no_sop_class_anywhere_is_empty(tmp_path):
    def edit(i, ds):
        del ds.file_meta.MediaStorageSOPClassUID
    ct = read_ct_series(_copy(tmp_path, edit))
    assert ct.sop_class_uids == [""] * 20


def test_other_files_are_skipped_wherever_they_sort(tmp_path):
    out = _copy(tmp_path)
    (out / "0_notes.txt").write_text("not DICOM")
    ds = pydicom.dcmread(FILES[0])
    del ds.ImageOrientationPatient
    ds.SOPInstanceUID = "1.2.3.7"
    ds.save_as(out / "0_no_orientation.dcm")
    ds = pydicom.dcmread(FILES[0])
    del ds.ImagePositionPatient, ds.ImageOrientationPatient
    ds.save_as(out / "00_no_plane.dcm")
    ds = pydicom.dcmread(FILES[1])
    (out / FILES[1].name).unlink()
    ds.preamble = None
    ds.save_as(out / "000_raw", enforce_file_format=False)
    ct = read_ct_series(out)
    assert ct.shape[0] == 20


def test_slice_without_rows(tmp_path):
    def edit(i, ds):
        if i == 5:
            del ds.Rows
    with pytest.raises(InputError, match="without Rows"):
        read_ct_series(_copy(tmp_path, edit))


@pytest.mark.parametrize("for_too", [False, True])
def test_two_series(tmp_path, for_too):
    def edit(i, ds):
        if i < 7:
            if for_too:
                ds.FrameOfReferenceUID = "1.2.3.8"
            else:
                ds.SeriesInstanceUID = "1.2.3.9"
    with pytest.raises(InputError) as e:
        read_ct_series(_copy(tmp_path, edit))
    want = "series (no UID) (7 files); series (no UID) (13 files)" if for_too else "series (no UID) (13 files); series 1.2.3.9 (7 files)"
    assert f"holds several image series ({want}); give one" in str(e.value)


@pytest.mark.parametrize("frames,ok", [(2, False), (1, True), (None, True)])
def test_multi_frame(tmp_path, frames, ok):
    def edit(i, ds):
        if i == 4:
            ds.NumberOfFrames = frames
    _read_or_refused(_copy(tmp_path, edit), None if ok else "multi-frame")


def test_orientation_within_tolerance_and_taken_from_the_first_file(tmp_path):
    def edit(i, ds):
        if i == 1:
            ds.ImageOrientationPatient = [1, 0.0001, 0, 0.0001, 1, 0]
        if i == 2:
            ds.ImageOrientationPatient = [1, -0.00006, 0, 0, 1, 0]
    ct = read_ct_series(_copy(tmp_path, edit))
    np.testing.assert_array_equal(ct.row_dir, [1, 0, 0])
    np.testing.assert_array_equal(ct.col_dir, [0, 1, 0])


@pytest.mark.parametrize("iop", [[1.01, 0, 0, 0, 1, 0], [1, 0, 0, 0, 1.01, 0], [1, 0, 0, 0.01, 1, 0], [1, 0, 0, 0.001, 1, 0]])
def test_orientation_not_orthonormal(tmp_path, iop):
    def edit(i, ds):
        ds.ImageOrientationPatient = iop
    at_tolerance = iop[3] == 0.001  # exactly at the tolerance: accepted
    _read_or_refused(_copy(tmp_path, edit), None if at_tolerance else "orthogonal unit")


def test_orientation_normalised(tmp_path):
    def edit(i, ds):
        ds.ImageOrientationPatient = [1.0005, 0, 0, 0, 1.0005, 0]
    ct = read_ct_series(_copy(tmp_path, edit))
    np.testing.assert_allclose(ct.row_dir, [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(ct.col_dir, [0, 1, 0], atol=1e-12)


@pytest.mark.parametrize("spacing,ok", [(["0.98", "0.98"], False), (["0.9765624", "0.9765624"], True)])
def test_pixel_spacing(tmp_path, spacing, ok):
    def edit(i, ds):
        ds.PixelSpacing = spacing if i == 6 else ["0.976562", "0.976562"]
    _read_or_refused(_copy(tmp_path, edit), None if ok else "different sizes or pixel spacings")


def test_duplicate_uid_named(tmp_path):
    def edit(i, ds):
        if i == 9:
            ds.SOPInstanceUID = pydicom.dcmread(FILES[8]).file_meta.MediaStorageSOPInstanceUID
    uid = str(pydicom.dcmread(FILES[8]).file_meta.MediaStorageSOPInstanceUID)
    with pytest.raises(InputError, match=f"SOP Instance UID {uid} appears twice"):
        read_ct_series(_copy(tmp_path, edit))


def test_duplicate_position_named(tmp_path):
    def edit(i, ds):
        if i == 9:
            ds.ImagePositionPatient = pydicom.dcmread(FILES[8]).ImagePositionPatient
    with pytest.raises(InputError, match=f"{FILES[8].name} and {FILES[9].name}|{FILES[9].name} and {FILES[8].name}"):
        read_ct_series(_copy(tmp_path, edit))


def test_one_slice_and_two_tilted(tmp_path):
    ct = read_ct_series(_copy(tmp_path / "a" if (tmp_path / "a").mkdir() is None else None, keep={3}))
    assert ct.shape[0] == 1 and ct.instance_numbers == [int(pydicom.dcmread(FILES[3]).InstanceNumber)]

    def edit(i, ds):
        if i == 4:
            ds.ImagePositionPatient = [float(ds.ImagePositionPatient[0]) + 1, *ds.ImagePositionPatient[1:]]
        if i == 5:
            ds.InstanceNumber = 900
    (tmp_path / "b").mkdir()
    with pytest.raises(InputError, match="gantry tilt"):
        read_ct_series(_copy(tmp_path / "b", edit, keep={3, 4}))
    (tmp_path / "c").mkdir()
    assert read_ct_series(_copy(tmp_path / "c", edit, keep={3, 5})).shape[0] == 2  # numbers jump: 2 slices not checked


def test_small_in_plane_steps_below_the_tilt_tolerance(tmp_path):
    def edit(i, ds):
        ds.ImagePositionPatient = [float(ds.ImagePositionPatient[0]) + 0.03 * i, *ds.ImagePositionPatient[1:]]
    assert read_ct_series(_copy(tmp_path, edit)).shape[0] == 20


def test_missing_slice_by_instance_numbers(tmp_path):
    nums = [int(pydicom.dcmread(f).InstanceNumber) for f in FILES]
    with pytest.raises(InputError, match=f"jump from ({nums[9]} to {nums[11]}|{nums[11]} to {nums[9]}) "):
        read_ct_series(_copy(tmp_path, keep=set(range(20)) - {10}))
    (tmp_path / "three").mkdir()
    with pytest.raises(InputError, match="missing slice"):
        read_ct_series(_copy(tmp_path / "three", keep={0, 1, 3}))


def test_empty_instance_number_skips_the_check(tmp_path):
    def edit(i, ds):
        if i == 0:
            ds.InstanceNumber = ""
    ct = read_ct_series(_copy(tmp_path, edit, keep=set(range(20)) - {10}))
    assert ct.instance_numbers.count(None) == 1 and len(ct.instance_numbers) == 19


def test_empty_text_values_read_as_none_still_count_as_missing(monkeypatch):
    # pydicom's option to read empty text values (the series' empty Study/Series Instance UID
    # and SOP Class UID) as None instead of "": the reader takes them as missing all the same.
    monkeypatch.setattr(pydicom.config, "use_none_as_empty_text_VR_value", True)
    assert pydicom.dcmread(FILES[0], stop_before_pixels=True).SeriesInstanceUID is None
    ct = read_ct_series(SRC)
    assert ct.derived_uids == ("Study", "Series")
    sops = ct.sop_instance_uids
    assert ct.study_uid == derived_uid("study", ct.frame_of_reference_uid, *sops)
    assert ct.series_uid == derived_uid("series", ct.frame_of_reference_uid, *sops)
    assert ct.sop_class_uids == ["1.2.840.10008.5.1.4.1.1.2"] * 20


def test_a_headerless_data_set_not_opening_like_dicom_is_not_forced(tmp_path):
    # A data set with no preamble, no file meta and nothing below the Patient group 0010 (no
    # group 0008) is not recognised as DICOM by its first element: skipped, not force-read.
    out = _copy(tmp_path)
    ds = pydicom.dcmread(FILES[0])
    del ds.file_meta
    for elem in list(ds):
        if elem.tag.group < 0x0010:
            del ds[elem.tag]
    ds.ImagePositionPatient = [0, 0, 500]
    ds.preamble = None
    ds.save_as(out / "000_headerless", enforce_file_format=False)
    assert (out / "000_headerless").read_bytes()[:2] == b"\x10\x00"
    assert read_ct_series(out).shape[0] == 20


def test_only_headers_are_held_not_the_pixel_data(tmp_path):
    # 20 slices of uncompressed 512 x 512 x 16-bit pixel data (10 MB in all): the reader reads
    # each file up to its pixel data only, so it never holds more than a fraction of that.
    def edit(i, ds):
        ds.file_meta.TransferSyntaxUID = pydicom.uid.ExplicitVRLittleEndian
        ds.PixelData = bytes(int(ds.Rows) * int(ds.Columns) * 2)
    folder = _copy(tmp_path, edit)
    pixel_bytes = 20 * 512 * 512 * 2
    tracemalloc.start()
    try:
        ct = read_ct_series(folder)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert ct.shape == (20, 512, 512)
    assert peak < pixel_bytes / 4, peak


def test_zero_frames_counts_as_one(tmp_path):
    def edit(i, ds):
        ds.NumberOfFrames = 0
    assert read_ct_series(_copy(tmp_path, edit)).shape[0] == 20


@pytest.mark.parametrize("z,refusal", [("0.01", None), ("0.0099", "duplicate slice")])
def test_duplicate_tolerance_at_its_boundary(tmp_path, z, refusal):
    # Two slices exactly DUPLICATE_TOL_MM (0.01 mm) apart are distinct slices; closer, duplicates.
    def edit(i, ds):
        ds.ImagePositionPatient = [*ds.ImagePositionPatient[:2], "0" if i == 8 else z]
    folder = _copy(tmp_path, edit, keep={8, 9})
    if refusal is None:
        assert read_ct_series(folder).positions.tolist() == [0.0, 0.01]
    else:
        with pytest.raises(InputError, match=refusal):
            read_ct_series(folder)


@pytest.mark.parametrize("x,refusal", [("0.05", None), ("0.0501", "gantry tilt")])
def test_tilt_tolerance_at_its_boundary(tmp_path, x, refusal):
    # Consecutive origins exactly TILT_TOL_MM (0.05 mm) apart in the plane are one stack.
    def edit(i, ds):
        ds.ImagePositionPatient = ["0" if i == 3 else x, *ds.ImagePositionPatient[1:]]
    folder = _copy(tmp_path, edit, keep={3, 4})
    if refusal is None:
        assert read_ct_series(folder).shape[0] == 2
    else:
        with pytest.raises(InputError, match=refusal):
            read_ct_series(folder)


def test_duplicate_position_names_the_files_in_folder_order(tmp_path):
    # Slice 17 moved onto slice 19: the two tie along the normal, and the message names them in
    # the folder's (file name) order whatever the sort does with ties (a stable sort).
    z19 = pydicom.dcmread(FILES[19], stop_before_pixels=True).ImagePositionPatient

    def edit(i, ds):
        if i == 17:
            ds.ImagePositionPatient = z19
    with pytest.raises(InputError, match=f"{FILES[17].name} and {FILES[19].name} are both at"):
        read_ct_series(_copy(tmp_path, edit))


@pytest.mark.parametrize("increasing", [False, True])
def test_missing_slice_whichever_way_the_numbers_run(tmp_path, increasing):
    # In the real series Instance Numbers fall as the position along the normal rises;
    # renumbered, they rise with it. A missing slice is found either way.
    def edit(i, ds):
        if increasing:
            ds.InstanceNumber = 100 - i
    with pytest.raises(InputError, match=f"jump from {89 if increasing else 278} to {91 if increasing else 276} "):
        read_ct_series(_copy(tmp_path, edit, keep=set(range(20)) - {10}))


def test_empty_instance_number_with_a_text_vr(tmp_path):
    # Written with a wrong, text VR (LO), an empty Instance Number reads as "" (not None): it
    # counts as missing as well (no check for missing slices, None in instance_numbers).
    def edit(i, ds):
        if i == 0:
            ds[0x00200013] = pydicom.DataElement(0x00200013, "LO", "")
    ct = read_ct_series(_copy(tmp_path, edit, keep=set(range(20)) - {10}))
    assert ct.instance_numbers[-1] is None and ct.instance_numbers.count(None) == 1



def _with_raw_value(path, tag, vr, raw):
    """The file at ``path`` with the value of its element ``tag`` (explicit VR, 2-byte length)
    replaced by the bytes ``raw`` as they are, unchecked: a damaged header value."""
    data = path.read_bytes()
    head = (tag >> 16).to_bytes(2, "little") + (tag & 0xFFFF).to_bytes(2, "little") + vr.encode()
    assert data.count(head) == 1
    at = data.index(head)
    length = int.from_bytes(data[at + 6 : at + 8], "little")
    path.write_bytes(data[: at + 6] + len(raw).to_bytes(2, "little") + raw + data[at + 8 + length :])


@pytest.mark.parametrize(
    "tag,vr,raw,why",
    [
        (0x00200013, "IS", b"ab c", "invalid literal"),  # Instance Number
        (0x00280008, "IS", b"x1", "x1"),  # Number of Frames
        (0x00200032, "DS", b"1\\2\\xy", "xy"),  # Image Position (Patient)
        (0x00200032, "DS", b"1\\2 ", "ImagePositionPatient has 2 values, not 3"),
        (0x00200037, "DS", b"1\\0\\0\\0\\1 ", "ImageOrientationPatient has 5 values, not 6"),
        (0x00280030, "DS", b"0.5 ", "PixelSpacing has 1 values, not 2"),
        (0x00280030, "DS", b"", "NoneType"),  # empty Pixel Spacing
        (0x00280010, "US", b"", "NoneType"),  # empty Rows
        (0x00280011, "US", b"", "NoneType"),  # empty Columns
    ],
)
def test_a_damaged_number_is_refused_naming_its_file(tmp_path, tag, vr, raw, why):
    # Before, these ended in a ValueError or TypeError: "internal error", exit 1, no file named.
    def edit(i, ds):
        if i == 4 and tag == 0x00280008:
            ds.NumberOfFrames = 1

    folder = _copy(tmp_path, edit)
    _with_raw_value(folder / FILES[4].name, tag, vr, raw)
    with pytest.raises(InputError, match=f"{FILES[4].name}: CT slice with a damaged header value: .*{why}"):
        read_ct_series(folder)


def test_a_damaged_ct_is_a_bad_input_for_the_cli(tmp_path):
    from click.testing import CliRunner

    from rotflow_cli.cli import main

    folder = _copy(tmp_path)
    _with_raw_value(folder / FILES[4].name, 0x00200013, "IS", b"ab c")
    seg = Path(__file__).parent / "data" / "dicom" / "ts_ct_seg.nii.gz"
    res = CliRunner().invoke(main, ["convert", str(seg), "--ct", str(folder), "-o", str(tmp_path / "rs.dcm")])
    assert res.exit_code == 3 and f"{FILES[4].name}: CT slice with a damaged header value" in res.output
