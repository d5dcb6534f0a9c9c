"""Issue 12: nothing silently wrong. Each test builds its bad input from the real files of
tests/data (or pydicom's own RTSTRUCT test file) and runs the command as a user would."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pydicom
import pytest
import SimpleITK as sitk
from click.testing import CliRunner
from pydicom.data import get_testdata_file

from rotflow_cli.cli import main


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def _cut(src: Path, dst: Path, fraction: float = 0.5) -> Path:
    data = src.read_bytes()
    dst.write_bytes(data[: int(len(data) * fraction)])
    return dst


def _array(path: Path) -> np.ndarray:
    return sitk.GetArrayFromImage(sitk.ReadImage(str(path)))


@pytest.fixture(scope="module")
def seg(data_dir) -> Path:
    """The real complete 31-label segmentation (0.98 x 0.98 x 2 mm, complete along z)."""
    return data_dir / "dicom" / "ts_ct_seg.nii.gz"


@pytest.fixture(scope="module")
def pydicom_rs(tmp_path_factory) -> Path:
    """pydicom's rtstruct.dcm: no 128-byte preamble, ROIs drawn every 10 mm, same phase."""
    out = tmp_path_factory.mktemp("pyd") / "rtstruct.dcm"
    shutil.copy(get_testdata_file("rtstruct.dcm"), out)
    return out


# ------------------------------------------------------------------ 1. truncated compressed


@pytest.mark.parametrize("suffix", [".nii.gz", ".nrrd", ".mha"])
def test_truncated_compressed_input_is_an_input_error(seg, tmp_path, suffix):
    full = tmp_path / f"full{suffix}"
    if suffix == ".nii.gz":
        shutil.copy(seg, full)
    else:
        sitk.WriteImage(sitk.ReadImage(str(seg)), str(full), useCompression=True)
    cut = _cut(full, tmp_path / f"cut{suffix}")
    r = run("fill", cut, "-o", tmp_path / "o.nii.gz")
    assert r.exit_code == 3, r.output
    assert f"cut{suffix}" in r.stderr and not (tmp_path / "o.nii.gz").exists()
    assert run("fill", full, "-o", tmp_path / "o.nii.gz", "--axis", "x").exit_code == 0


def test_itk_own_stderr_lines_do_not_leak(seg, tmp_path):
    """MetaIO prints "data not read completely" itself; ITK's writer warns about NIfTI
    metadata it cannot put in an .mha. Only rotflow's one line reaches stderr."""
    full = tmp_path / "full.mha"
    sitk.WriteImage(sitk.ReadImage(str(seg)), str(full), useCompression=True)
    cut = _cut(full, tmp_path / "cut.mha")
    cmd = [sys.executable, "-m", "rotflow_cli"]
    p = subprocess.run([*cmd, "fill", str(cut), "-o", str(tmp_path / "o.nii.gz")], capture_output=True, text=True)
    assert p.returncode == 3 and p.stderr.count("\n") == 1 and "M_ReadElementsData" not in p.stderr, p.stderr
    p = subprocess.run([*cmd, "fill", str(seg), "-o", str(tmp_path / "o.mha"), "--axis", "x"], capture_output=True, text=True)
    assert p.returncode == 0 and "WARNING" not in p.stderr and p.stderr.count("\n") == 1, p.stderr


# ------------------------------------------------------------------ 2. --axis auto, complete


def test_auto_axis_leaves_a_complete_segmentation_unchanged(seg, tmp_path):
    out = tmp_path / "o.nii.gz"
    r = run("fill", seg, "-o", out)
    assert r.exit_code == 0, r.output
    assert "nothing to fill along z" in r.stderr and "acquisition axis" in r.stderr and "--axis" in r.stderr
    assert np.array_equal(_array(out), _array(seg))
    # asked for explicitly, the other axis is used: two structures there have runs of 59 and
    # 91 empty x-slices between parts apart in-plane, on a cadence of one slice; they were
    # bridged before issue 25 and are taken as drawn empty now
    r = run("fill", seg, "-o", tmp_path / "x.nii.gz", "--axis", "x")
    assert r.exit_code == 0 and "nothing to fill along x" in r.stderr and "taken as drawn empty" in r.stderr, r.stderr
    assert np.array_equal(_array(tmp_path / "x.nii.gz"), _array(seg))


def test_batch_leaves_complete_cases_unchanged(seg, tmp_path):
    cases = tmp_path / "cases"
    cases.mkdir()
    shutil.copy(seg, cases / "a.nii.gz")
    r = run("batch", cases, "-o", tmp_path / "out", "--jobs", "1")
    assert r.exit_code == 0, r.output
    assert np.array_equal(_array(tmp_path / "out" / "a.nii.gz"), _array(seg))


def test_auto_axis_still_fills_a_sparse_segmentation_along_z(data_dir, tmp_path):
    from cases import sparsify

    img = sitk.ReadImage(str(data_dir / "volumes" / "ts_ct_total_1mm_dicomgrid.nii.gz"))
    sparse, _ = sparsify(sitk.GetArrayFromImage(img), 3)
    src = tmp_path / "sparse.nii.gz"
    out = sitk.GetImageFromArray(sparse)
    out.CopyInformation(img)
    sitk.WriteImage(out, str(src))
    r = run("fill", src, "-o", tmp_path / "o.nii.gz")
    assert r.exit_code == 0 and "along z" in r.stderr and "filled" in r.stderr, r.output


def test_auto_axis_leaves_a_complete_isotropic_segmentation_unchanged(data_dir, tmp_path):
    """On an isotropic grid no spacing marks the acquisition axis; fill took the axis with the
    most empty slices (x, where paired and branching structures leave anatomy's gaps) and
    changed 66 voxels of the complete 3 mm TotalSegmentator image (labels 7, 64, 117). A complete
    segmentation (no axis sparsely drawn) is filled along its axial planes: unchanged."""
    src = data_dir / "volumes" / "ts_ct_total_3mm.nii.gz"
    r = run("fill", src, "-o", tmp_path / "o.nii.gz")
    assert r.exit_code == 0, r.output
    assert "nothing to fill along z (the axial planes" in r.stderr and "sparsely drawn" in r.stderr, r.stderr
    assert np.array_equal(_array(tmp_path / "o.nii.gz"), _array(src))
    # an OpenKBP PTV (3.9 x 3.9 x 2.5 mm: no larger spacing) with one empty slice along x and
    # one along y was refused ("cannot tell the slice axis"); complete along z, it is unchanged
    ptv = data_dir / "volumes" / "openkbp__pt_24__PTV56.nii.gz"
    r = run("fill", ptv, "-o", tmp_path / "p.nii.gz")
    assert r.exit_code == 0 and "nothing to fill along z" in r.stderr, r.output
    assert np.array_equal(_array(tmp_path / "p.nii.gz"), _array(ptv))


def test_auto_axis_fills_an_isotropic_segmentation_along_its_sparse_axis(data_dir, tmp_path):
    """The same isotropic image drawn on every 3rd slice along x is filled along x."""
    from cases import sparsify

    img = sitk.ReadImage(str(data_dir / "volumes" / "ts_ct_total_3mm.nii.gz"))
    arr = sitk.GetArrayFromImage(img)
    sparse, _ = sparsify(np.ascontiguousarray(np.moveaxis(arr, 2, 0)), 3)
    out = sitk.GetImageFromArray(np.ascontiguousarray(np.moveaxis(sparse, 0, 2)))
    out.CopyInformation(img)
    src = tmp_path / "sparse_x.nii.gz"
    sitk.WriteImage(out, str(src))
    r = run("fill", src, "-o", tmp_path / "o.nii.gz")
    assert r.exit_code == 0 and "along x" in r.stderr and "filled" in r.stderr, r.output


# ------------------------------------------------------------------ 3. fills that fill nothing


def test_rtstruct_planes_that_cannot_be_inferred(pydicom_rs, tmp_path):
    r = run("fill", pydicom_rs, "-o", tmp_path / "o.dcm")
    assert r.exit_code == 3, r.output
    assert "--ct" in r.stderr and "--spacing MM" in r.stderr and "10 mm" in r.stderr
    assert not (tmp_path / "o.dcm").exists()
    r = run("fill", pydicom_rs, "-o", tmp_path / "o.dcm", "--spacing", "2.5")
    assert r.exit_code == 0 and "every 2.5 mm (given)" in r.stderr, r.output
    src, out = pydicom.dcmread(pydicom_rs, force=True), pydicom.dcmread(tmp_path / "o.dcm")
    n_in = sum(len(i.get("ContourSequence", [])) for i in src.ROIContourSequence)
    n_out = sum(len(i.get("ContourSequence", [])) for i in out.ROIContourSequence)
    assert n_out > n_in
    z = {round(float(c.ContourData[2]), 2) for i in out.ROIContourSequence for c in i.get("ContourSequence", [])}
    assert {-197.5, -195.0, -192.5} <= z, sorted(z)
    # a spacing the drawn planes do not fit is refused, --spacing with --ct too
    assert run("fill", pydicom_rs, "-o", tmp_path / "p.dcm", "--spacing", "3").exit_code == 3
    r = run("fill", pydicom_rs, "-o", tmp_path / "p.dcm", "--spacing", "2.5", "--ct", tmp_path)
    assert r.exit_code == 3 and "--spacing" in r.stderr


def test_rtstruct_nothing_to_fill_says_why_per_roi(data_dir, tmp_path):
    ct = data_dir / "dicom" / "ts_ct_series"
    rs = tmp_path / "complete.dcm"
    assert run("convert", data_dir / "dicom" / "ts_ct_seg.nii.gz", "--ct", ct, "-o", rs).exit_code == 0
    r = run("fill", rs, "--ct", ct, "-o", tmp_path / "o.dcm")
    assert r.exit_code == 0 and "nothing to fill" in r.stderr and "consecutive CT slices" in r.stderr, r.output


def test_label_image_nothing_to_fill_says_why(sample_dir, tmp_path):
    full = sample_dir / "twist_tube_full.nii.gz"
    r = run("fill", full, "-o", tmp_path / "o.nii.gz", "--axis", "z")
    assert r.exit_code == 0 and "nothing to fill along z" in r.stderr and "no empty slice" in r.stderr, r.output
    assert "moving_tube" in r.stderr


# ------------------------------------------------------------------ 4. --labels


def test_labels_not_in_the_image_is_an_error(sample_dir, tmp_path):
    r = run("fill", sample_dir / "twist_tube_sparse.nii.gz", "-o", tmp_path / "o.nii.gz", "--labels", "999")
    assert r.exit_code == 3 and "no label numbered 999" in r.stderr, r.output
    assert not (tmp_path / "o.nii.gz").exists()
    r = run("fill", sample_dir / "twist_tube_sparse.nii.gz", "-o", tmp_path / "o.nii.gz", "--labels", "Liver")
    assert r.exit_code == 3 and "'Liver'" in r.stderr and "twisting_ellipse" in r.stderr, r.output


def test_labels_by_name_from_the_sidecar(sample_dir, tmp_path):
    src = sample_dir / "twist_tube_sparse.nii.gz"
    by_value, by_name = tmp_path / "v.nii.gz", tmp_path / "n.nii.gz"
    assert run("fill", src, "-o", by_value, "--labels", "2").exit_code == 0
    r = run("fill", src, "-o", by_name, "--labels", "Twisting_Ellipse")
    assert r.exit_code == 0, r.output
    assert np.array_equal(_array(by_value), _array(by_name))
    both = tmp_path / "b.nii.gz"
    assert run("fill", src, "-o", both, "--labels", "twisting_ellipse,1").exit_code == 0
    assert np.array_equal(_array(both), _array(tmp_path / "v.nii.gz")) is False


def test_rtstruct_takes_labels_as_roi_numbers_and_names_and_refuses_axis(slicer_sparse, tmp_path):
    """--labels selects ROIs of an RTSTRUCT by ROI Number or name, as --roi does (issue 22: it
    was refused); an explicit --axis is still refused (an RTSTRUCT is filled between its planes)."""
    import pydicom

    rs = slicer_sparse
    by_number, by_name, by_roi = tmp_path / "n.dcm", tmp_path / "l.dcm", tmp_path / "r.dcm"
    assert run("fill", rs, "-o", by_number, "--labels", "4").exit_code == 0  # ROI Number 4: Rectum
    assert run("fill", rs, "-o", by_name, "--labels", "rectum").exit_code == 0
    assert run("fill", rs, "-o", by_roi, "--roi", "RECTUM").exit_code == 0

    def counts(p):
        d = pydicom.dcmread(p)
        return {int(r.ReferencedROINumber): len(getattr(r, "ContourSequence", [])) for r in d.ROIContourSequence}

    src = counts(rs)
    a, b, c = counts(by_number), counts(by_name), counts(by_roi)
    assert a == b == c and a[4] > src[4] and all(a[k] == src[k] for k in src if k != 4)
    out = tmp_path / "o.dcm"
    r = run("fill", rs, "-o", out, "--axis", "z", "--labels", "Rectum")
    assert r.exit_code == 3 and "--axis applies" in r.stderr and not out.exists(), r.output


def test_batch_labels_by_name_as_fill(sample_dir, tmp_path):
    """batch --labels takes sidecar names as fill does (its help said so; it refused them)."""
    cases = tmp_path / "cases"
    cases.mkdir()
    for name in ("twist_tube_sparse.nii.gz", "twist_tube_sparse.labels.json"):
        shutil.copy(sample_dir / name, cases / name)
    r = run("batch", cases, "-o", tmp_path / "out", "--jobs", "1", "--labels", "Twisting_Ellipse")
    assert r.exit_code == 0, r.output
    single = tmp_path / "single.nii.gz"
    assert run("fill", sample_dir / "twist_tube_sparse.nii.gz", "-o", single, "--labels", "2").exit_code == 0
    batch_out = _array(tmp_path / "out" / "twist_tube_sparse.nii.gz")
    assert np.array_equal(batch_out, _array(single))
    assert not np.array_equal(batch_out, _array(sample_dir / "twist_tube_sparse.nii.gz"))
    r = run("batch", cases, "-o", tmp_path / "out2", "--jobs", "1", "--labels", "Liver")
    assert r.exit_code == 5 and "'Liver'" in r.stderr, r.output


# ------------------------------------------------------------------ 6. DICOM without preamble


def test_dicom_without_preamble_is_recognised(pydicom_rs, data_dir, tmp_path):
    assert pydicom_rs.read_bytes()[128:132] != b"DICM"
    r = run("qa", "check", pydicom_rs)  # an RTSTRUCT, not "an image": checked on its planes (issue 22)
    assert r.exit_code in (0, 6) and "qa check:" in r.stderr and "structure(s)" in r.stderr, r.output
    # the real RTSTRUCT with its preamble and file meta stripped, as old systems wrote them
    ds = pydicom.dcmread(data_dir / "dicom" / "rtstruct" / "slicerrt_prostate_phantom_RS.dcm")
    bare = tmp_path / "bare.dcm"
    pydicom.dcmwrite(bare, ds, enforce_file_format=False, implicit_vr=True, little_endian=True)
    bare.write_bytes(bare.read_bytes()[132:] if bare.read_bytes()[128:132] == b"DICM" else bare.read_bytes())
    assert bare.read_bytes()[128:132] != b"DICM"
    r = run("fill", bare, "-o", tmp_path / "o.dcm", "--spacing", "2.5")  # complete: drawn every 2.5 mm
    assert r.exit_code == 0 and "nothing to fill" in r.stderr, r.output
    assert len(pydicom.dcmread(tmp_path / "o.dcm").StructureSetROISequence) == len(ds.StructureSetROISequence)


def test_truncated_rtstruct_is_an_input_error(data_dir, tmp_path):
    rs = data_dir / "dicom" / "rtstruct" / "slicerrt_prostate_phantom_RS.dcm"
    for n in (100, 5000):
        cut = tmp_path / f"cut{n}.dcm"
        cut.write_bytes(rs.read_bytes()[:n])
        r = run("fill", cut, "-o", tmp_path / "o.dcm")
        assert r.exit_code == 3 and f"cut{n}.dcm" in r.stderr and "extension" not in r.stderr, r.output


# ------------------------------------------------------------------ 10. inputs first


def test_inputs_are_judged_before_options_and_outputs(sample_dir, data_dir, tmp_path):
    keep = tmp_path / "existing.nii.gz"
    keep.write_bytes(b"keep")
    png = tmp_path / "r.png"
    sitk.WriteImage(sitk.Image([8, 8], sitk.sitkUInt8), str(png))
    cases = [
        (["fill", tmp_path / "nothere.nii.gz", "--ct", data_dir, "-o", tmp_path / "o.nii.gz"], "no such file"),
        (["fill", tmp_path / "nothere.nii.gz", "--roi", "A", "-o", tmp_path / "o.nii.gz"], "no such file"),
        (["convert", tmp_path / "nothere.dcm", "--ct", data_dir, "-o", tmp_path / "a.nii.gz"], "no such file"),
        (["fill", png, "-o", keep], "2-D"),
    ]
    for args, words in cases:
        r = run(*args)
        assert r.exit_code == 3 and words in r.stderr, (args, r.output)
    assert keep.read_bytes() == b"keep"


def test_convert_hint_does_not_send_convert_to_itself(data_dir, tmp_path):
    r = run("convert", data_dir / "dicom" / "ts_ct_seg.nii.gz", "--ct", data_dir / "dicom" / "ts_ct_series", "-o", tmp_path / "a.nii.gz")
    # a label image converts to another image format on its own grid (hconv): --ct does not apply
    assert r.exit_code == 3 and "--ct applies to" in r.stderr and "use rotflow convert" not in r.stderr, r.output
    assert not (tmp_path / "a.nii.gz").exists()


# ------------------------------------------------------------------ 5, 7. invalid in, valid out


@pytest.fixture(scope="module")
def slicer_sparse(data_dir, tmp_path_factory) -> Path:
    from test_dicom_helpers import sparsify

    out = tmp_path_factory.mktemp("slicer") / "sparse.dcm"
    sparsify(data_dir / "dicom" / "rtstruct" / "slicerrt_prostate_phantom_RS.dcm", out)
    return out


def test_invalid_rtstruct_input_gives_a_valid_output(slicer_sparse, tmp_path, caplog):
    """A 17-character Study ID, no Contour Image Sequence anywhere, an empty Contour Data
    and an ROI with an empty Contour Sequence: dciodvfy finds Errors in the input, none in
    what rotflow writes from it; the empty contour is skipped with a warning."""
    from test_dicom_helpers import assert_valid_rtstruct, dciodvfy_errors

    ds = pydicom.dcmread(slicer_sparse)
    ds.StudyID = "12345678901234567"
    for fr in ds.ReferencedFrameOfReferenceSequence:
        for st in fr.RTReferencedStudySequence:
            for se in st.RTReferencedSeriesSequence:
                del se.ContourImageSequence
    for roi in ds.ROIContourSequence:
        for c in roi.get("ContourSequence", []):
            if "ContourImageSequence" in c:
                del c.ContourImageSequence
    ds.ROIContourSequence[0].ContourSequence[0].ContourData = []
    ds.ROIContourSequence[0].ContourSequence[0].NumberOfContourPoints = 0
    ds.ROIContourSequence[1].ContourSequence = pydicom.sequence.Sequence([])
    bad = tmp_path / "bad.dcm"
    ds.save_as(bad)
    errors = " ".join(dciodvfy_errors(bad))
    assert "Study ID" in errors and "ContourImageSequence" in errors and "ContourData" in errors
    out = tmp_path / "out.dcm"
    r = run("fill", bad, "-o", out)
    assert r.exit_code == 0, r.output
    assert "no points" in caplog.text and "Study ID" in caplog.text and "lists no images" in caplog.text
    assert caplog.text.count("Study ID") == 1  # one warning per fix
    assert_valid_rtstruct(out)
    assert pydicom.dcmread(out).StudyID == "1234567890123456"


def test_convert_from_an_invalid_ct_is_valid(data_dir, tmp_path, caplog):
    """The CT says Patient Identity Removed = YES without a De-identification Method (Type 1C)
    and has a 17-character Study ID; convert copies the Patient and Study attributes."""
    from test_dicom_helpers import assert_valid_rtstruct

    ct = tmp_path / "ct"
    ct.mkdir()
    for f in sorted((data_dir / "dicom" / "ts_ct_series").iterdir()):
        ds = pydicom.dcmread(f)
        ds.PatientIdentityRemoved = "YES"
        ds.StudyID = "12345678901234567"
        ds.save_as(ct / f.name)
    assert "DeidentificationMethod" not in pydicom.dcmread(next(ct.iterdir()))
    out = tmp_path / "rs.dcm"
    r = run("convert", data_dir / "dicom" / "ts_ct_seg.nii.gz", "--ct", ct, "-o", out)
    assert r.exit_code == 0, r.output
    assert "De-identification Method" in caplog.text and "Study ID" in caplog.text
    assert_valid_rtstruct(out)
    assert pydicom.dcmread(out).PatientIdentityRemoved == "YES"


def test_empty_contour_is_skipped_by_qa_check(data_dir, tmp_path, caplog):
    ct = data_dir / "dicom" / "ts_ct_series"
    rs = tmp_path / "rs.dcm"
    assert run("convert", data_dir / "dicom" / "ts_ct_seg.nii.gz", "--ct", ct, "-o", rs).exit_code == 0
    ds = pydicom.dcmread(rs)
    ds.ROIContourSequence[0].ContourSequence[0].ContourData = []
    ds.save_as(rs)
    r = run("qa", "check", rs, "--ct", ct)
    assert r.exit_code in (0, 6) and "structure(s)" in r.stderr, r.output  # it stopped: exit 3
    assert "no points" in caplog.text


# ------------------------------------------------------------------ 8. stale image references


def test_stale_image_references_are_warned_and_not_listed(data_dir, tmp_path, caplog):
    from test_dicom_helpers import assert_valid_rtstruct, sparsify

    ct = data_dir / "dicom" / "ts_ct_series"
    full, sparse = tmp_path / "full.dcm", tmp_path / "sparse.dcm"
    assert run("convert", data_dir / "dicom" / "ts_ct_seg.nii.gz", "--ct", ct, "-o", full).exit_code == 0
    sparsify(full, sparse)
    ds = pydicom.dcmread(sparse)
    stale = {}  # the drawn contours reference the images of an older series of the same CT
    for roi in ds.ROIContourSequence:
        for c in roi.get("ContourSequence", []):
            ref = c.ContourImageSequence[0]
            ref.ReferencedSOPInstanceUID = stale.setdefault(str(ref.ReferencedSOPInstanceUID), pydicom.uid.generate_uid())
    series = ds.ReferencedFrameOfReferenceSequence[0].RTReferencedStudySequence[0].RTReferencedSeriesSequence
    old = pydicom.Dataset()
    old.SeriesInstanceUID = pydicom.uid.generate_uid()
    old.ContourImageSequence = pydicom.sequence.Sequence()
    for uid in stale.values():
        item = pydicom.Dataset()
        item.ReferencedSOPClassUID, item.ReferencedSOPInstanceUID = "1.2.840.10008.5.1.4.1.1.2", uid
        old.ContourImageSequence.append(item)
    series[0] = old
    ds.save_as(sparse)
    out = tmp_path / "out.dcm"
    r = run("fill", sparse, "--ct", ct, "-o", out)
    assert r.exit_code == 0, r.output
    assert "not in the CT series" in caplog.text and "reference the CT slice they lie on" in caplog.text
    o = pydicom.dcmread(out)
    listed = o.ReferencedFrameOfReferenceSequence[0].RTReferencedStudySequence[0].RTReferencedSeriesSequence
    uids = {str(s.ReferencedSOPInstanceUID) for s in pydicom.dcmread(full).ReferencedFrameOfReferenceSequence[0]
            .RTReferencedStudySequence[0].RTReferencedSeriesSequence[0].ContourImageSequence}
    assert len(listed) == 1 and {str(i.ReferencedSOPInstanceUID) for i in listed[0].ContourImageSequence} == uids
    for roi in o.ROIContourSequence:  # every contour references the CT image of its plane
        for c in roi.ContourSequence:
            assert str(c.ContourImageSequence[0].ReferencedSOPInstanceUID) in uids
    assert_valid_rtstruct(out)


# ------------------------------------------------------------------ 11. --json - / --csv -


def test_json_and_csv_to_standard_output(sample_dir, tmp_path):
    import csv
    import io
    import json

    ref, test = sample_dir / "twist_tube_full.nii.gz", sample_dir / "twist_tube_sparse.nii.gz"
    r = run("qa", "compare", ref, test, "--json", "-")
    assert r.exit_code == 0, r.output
    data = json.loads(r.stdout)  # stdout is the JSON alone; the table went to stderr
    assert [s["name"] for s in data["structures"]] == ["moving_tube", "twisting_ellipse"]
    assert "Dice" in r.stderr and not (tmp_path / "-").exists() and not Path("-").exists()
    r = run("qa", "compare", ref, test, "--csv", "-")
    rows = list(csv.DictReader(io.StringIO(r.stdout)))
    assert r.exit_code == 0 and len(rows) == 2 and "Dice" in r.stderr
    assert run("qa", "compare", ref, test, "--csv", "-", "--json", "-").exit_code == 2
    r = run("qa", "check", test, "--json", "-")
    assert r.exit_code in (0, 6) and json.loads(r.stdout)["structures"]
    # /dev/stdout too (an existing character device: written as it is, no --force needed)
    p = subprocess.run([sys.executable, "-m", "rotflow_cli", "qa", "compare", str(ref), str(test), "--json", "/dev/stdout"],
                       capture_output=True, text=True)
    assert p.returncode == 0 and json.loads(p.stdout)["structures"], p.stderr


def test_report_says_where_the_other_structures_are(data_dir, tmp_path):
    from rotflow_cli.pipeline.qa.compare import compare_files
    from rotflow_cli.pipeline.report import render_comparison

    vol = data_dir / "volumes" / "ts_ct_total_3mm.nii.gz"
    comp = compare_files(vol, vol)

    def title(**kw):
        fig = render_comparison(comp, **kw)
        return fig.axes[0].get_title()

    assert "more in the JSON" in title(more_in=["JSON"])
    assert "--json or --csv" in title() and "in the JSON/CSV" not in title()


# ------------------------------------------------------------------ 9, 14. qa check of RTSTRUCTs


@pytest.fixture(scope="module")
def ts_filled(data_dir, tmp_path_factory):
    """The real TS CT RTSTRUCT, every 3rd plane kept, filled by rotflow with --ct."""
    from test_dicom_helpers import sparsify

    tmp = tmp_path_factory.mktemp("ts_filled")
    ct = data_dir / "dicom" / "ts_ct_series"
    full, sparse, filled = tmp / "full.dcm", tmp / "sparse.dcm", tmp / "filled.dcm"
    assert run("convert", data_dir / "dicom" / "ts_ct_seg.nii.gz", "--ct", ct, "-o", full).exit_code == 0
    sparsify(full, sparse)
    assert run("fill", sparse, "--ct", ct, "-o", filled).exit_code == 0
    return {"ct": ct, "sparse": sparse, "filled": filled}


def test_qa_check_of_a_filled_rtstruct_checks_drawn_planes_only(ts_filled):
    """rotflow's own fill must not make findings that the drawn contours did not have:
    consistency is judged on drawn planes (not predicted from filled neighbours), and
    pieces on filled planes alone are not fragments."""
    from rotflow_cli.pipeline.qa.check import FindingKind, check_files

    drawn = check_files(ts_filled["sparse"], ct=ts_filled["ct"], every=3)
    filled = check_files(ts_filled["filled"], ct=ts_filled["ct"], every=3)

    planes = {s.name: set(s.drawn_slices) for s in drawn.structures}

    def flagged(res, kind):  # ROI -> the drawn planes its findings of this kind name
        out: dict[str, set[int]] = {}
        for f in res.findings:
            if f.kind is kind:
                out.setdefault(f.name, set()).update(set(f.slices) & planes[f.name])
        return out

    for kind in (FindingKind.INCONSISTENT_SLICE, FindingKind.TINY_FRAGMENT, FindingKind.AREA_JUMP):
        before = flagged(drawn, kind)
        for name, ks in flagged(filled, kind).items():
            assert ks <= before.get(name, set()), (kind, name, ks, before.get(name))
    by_name = {s.name: s for s in filled.structures}
    for s in drawn.structures:  # the drawn planes are found again among the filled ones
        assert by_name[s.name].drawn_slices == s.drawn_slices


def test_rtstruct_findings_name_planes_in_mm_and_ct_images(data_dir, tmp_path):
    """A contour that crosses itself: the finding gives the plane in mm, the CT's Instance
    Number and the crossing in patient mm, not array indices."""
    from rotflow_cli.io.dicom_ct import read_ct_series
    from rotflow_cli.io.rtstruct import NewContour, NewROI, write_new_rtstruct

    ct_dir = data_dir / "dicom" / "ts_ct_series"
    ct = read_ct_series(ct_dir)
    square = np.array([[200, 200], [200, 300], [300, 300], [300, 200]], float)
    bowtie = np.array([[200, 200], [300, 300], [300, 200], [200, 300]], float)  # crosses at (250, 250)
    contours = [NewContour(ct.index_to_patient(bowtie if k == 5 else square, k), k) for k in range(2, 9)]
    rs = write_new_rtstruct(tmp_path / "rs.dcm", ct, [NewROI(1, "GTV", contours)])
    r = run("qa", "check", rs, "--ct", ct_dir)
    line = next(ln for ln in r.stdout.splitlines() if "invalid polygon" in ln)
    x, y, z = ct.index_to_patient(np.array([[250.0, 250.0]]), 5)[0]
    assert f"plane {ct.positions[5]:.2f} mm" in line and f"CT image {ct.instance_numbers[5]}" in line, line
    assert f"({x:.1f}, {y:.1f}, {z:.1f}) mm" in line, line
    assert "slice 5" not in line


# ------------------------------------------------------------------ 12. qa check --every


def test_qa_check_every_does_not_warn_about_intended_gaps(sample_dir, tmp_path):
    sparse = sample_dir / "twist_tube_sparse.nii.gz"  # drawn on every 4th slice
    plain = run("qa", "check", sparse, "--json", tmp_path / "a.json")
    assert "empty slice(s) inside its extent" in plain.stdout
    every = run("qa", "check", sparse, "--every", "4")
    assert "skipped" not in every.stdout and "empty slice" not in every.stdout, every.stdout
    # a slice of the series left empty is still found
    a = _array(sparse)
    drawn = np.flatnonzero(a.any(axis=(1, 2)))
    a[drawn[2]] = 0
    src = tmp_path / "gap.nii.gz"
    img = sitk.GetImageFromArray(a)
    img.CopyInformation(sitk.ReadImage(str(sparse)))
    sitk.WriteImage(img, str(src))
    r = run("qa", "check", src, "--every", "4")
    assert "every-4 series" in r.stdout and f"slice(s) {drawn[2]}" in r.stdout, r.stdout


# ------------------------------------------------------------------ 13. label image vs RTSTRUCT


def test_qa_compare_label_image_with_rtstruct_either_order(data_dir, tmp_path):
    import json

    seg = data_dir / "dicom" / "ts_ct_seg.nii.gz"
    ct = data_dir / "dicom" / "ts_ct_series"
    rs = tmp_path / "rs.dcm"
    assert run("convert", seg, "--ct", ct, "-o", rs).exit_code == 0
    for a, b in ((seg, rs), (rs, seg)):
        r = run("qa", "compare", a, b, "--ct", ct, "--json", tmp_path / "m.json", "--force")
        assert r.exit_code == 0, r.output
        data = json.loads((tmp_path / "m.json").read_text())
        assert len(data["structures"]) == 31
        assert min(s["dice"] for s in data["structures"]) == 1.0  # convert round trip is exact
    r = run("qa", "compare", seg, rs)
    assert r.exit_code == 3 and "--ct" in r.stderr


# ------------------------------------------------------------------ 15. the small ones


def test_qa_check_says_a_prediction_is_empty_not_inf(data_dir):
    from rotflow_cli.pipeline.qa.check import CheckThresholds, SliceNames, _consistency

    m = np.zeros((9, 20, 20), bool)
    for k in range(9):
        m[k, 5:15, 5:15] = True
    m[4] = False
    m[4, 1:3, 1:3] = True  # a speck far from both neighbours; its neighbours predict a square
    m[3, :, :] = False
    m[5, :, :] = False
    m[3, 5:15, 5:15] = m[5, 5:15, 5:15] = True
    lines = []
    _consistency(m, list(range(9)), np.arange(9) * 2.0, np.array([1.0, 1.0]), CheckThresholds(),
                 lambda kind, ks, msg, v=None, level=None: lines.append(msg), SliceNames())
    assert lines and all("inf mm" not in ln for ln in lines)


def test_resample_of_images_that_do_not_overlap_warns(sample_dir, tmp_path, caplog):
    ref = sample_dir / "twist_tube_full.nii.gz"
    img = sitk.ReadImage(str(ref))
    img.SetOrigin(tuple(o + 1000.0 for o in img.GetOrigin()))  # 1 m away
    far = tmp_path / "far.nii.gz"
    sitk.WriteImage(img, str(far))
    r = run("qa", "compare", ref, far, "--resample")
    assert "do not overlap" in caplog.text, r.output


def test_qa_compare_axis_defaults_as_fill(sample_dir):
    from rotflow_cli.pipeline.qa.compare import compare_files

    full, sparse = sample_dir / "twist_tube_full.nii.gz", sample_dir / "twist_tube_sparse.nii.gz"
    assert compare_files(full, full, axis=None, drawn=sparse).axis == 0
    r = run("qa", "compare", "--help")
    assert "[default: auto]" in " ".join(r.output.split())


def test_batch_lists_the_files_it_skipped(sample_dir, data_dir, tmp_path, caplog):
    cases = tmp_path / "cases"
    cases.mkdir()
    shutil.copy(sample_dir / "twist_tube_sparse.nii.gz", cases / "a.nii.gz")
    shutil.copy(data_dir / "dicom" / "rtstruct" / "slicerrt_prostate_phantom_RS.dcm", cases / "RS.dcm")
    (cases / "notes.txt").write_text("x")
    r = run("batch", cases, "-o", tmp_path / "out", "--jobs", "1")
    assert r.exit_code == 0, r.output
    assert "RS.dcm" in caplog.text and "notes.txt" in caplog.text and "manifest" in caplog.text
