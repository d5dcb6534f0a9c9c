"""Messages a user can act on (issue 24, item 6): each names what happened and what to do,
on the real CT series and contours of tests/data."""

from __future__ import annotations

import logging

import numpy as np
import pydicom
import pytest
from click.testing import CliRunner

from rotflow_cli.cli import main
from rotflow_cli.io.dicom_ct import read_ct_series
from rotflow_cli.pipeline.rtstruct.convert import labels_to_rtstruct


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


@pytest.fixture(scope="module")
def case(data_dir, tmp_path_factory):
    d = data_dir / "dicom"
    tmp = tmp_path_factory.mktemp("messages")
    rs = tmp / "rs.dcm"
    labels_to_rtstruct(d / "ts_ct_seg.nii.gz", d / "ts_ct_series", rs)
    return {"tmp": tmp, "rs": rs, "ct": d / "ts_ct_series", "labels": d / "ts_ct_seg.nii.gz"}


def _moved(case, name: str, dz: float):
    """A copy of the RTSTRUCT with the first contour of the first ROI moved by ``dz`` mm."""
    ds = pydicom.dcmread(case["rs"])
    c = ds.ROIContourSequence[0].ContourSequence[0]
    pts = np.asarray([float(v) for v in c.ContourData]).reshape(-1, 3)
    pts[:, 2] += dz
    c.ContourData = [f"{v:.3f}" for v in pts.ravel()]
    if "ContourImageSequence" in c:
        del c.ContourImageSequence
    out = case["tmp"] / name
    ds.save_as(out)
    return out, float(pts[0, 2])


def test_a_contour_outside_the_series_says_outside_and_the_range(case):
    ct = read_ct_series(case["ct"])
    lo, hi = sorted((float(ct.positions[0]), float(ct.positions[-1])))
    rs, z = _moved(case, "outside.dcm", 100.0)
    res = run("convert", rs, "--ct", case["ct"], "-o", case["tmp"] / "outside.nii.gz")
    assert res.exit_code == 3
    assert f"at {z:.2f} mm lies outside the CT series (its 20 slices span {lo:.2f} to {hi:.2f} mm)" in res.output
    assert "between" not in res.output


def test_a_contour_between_slices_names_the_two(case):
    rs, z = _moved(case, "between.dcm", 0.7)  # the slices are 2 mm apart
    res = run("convert", rs, "--ct", case["ct"], "-o", case["tmp"] / "between.nii.gz")
    assert res.exit_code == 3
    assert f"at {z:.2f} mm lies between CT slices" in res.output and "outside" not in res.output


def test_fill_on_a_ct_names_a_plane_outside_it(case):
    rs, z = _moved(case, "outside_fill.dcm", 100.0)
    res = run("fill", rs, "--ct", case["ct"], "-o", case["tmp"] / "outside_filled.dcm")
    assert res.exit_code == 3
    assert "lies outside the CT series" in res.output and "nearest" not in res.output


def test_ct_folder_above_the_series_names_the_subfolder(case, tmp_path):
    patient = tmp_path / "lung1"
    patient.mkdir()
    (patient / "ct").symlink_to(case["ct"], target_is_directory=True)
    (patient / "notes.txt").write_text("not DICOM")
    res = run("convert", case["labels"], "--ct", patient, "-o", tmp_path / "rs.dcm")
    assert res.exit_code == 3
    assert f"a subfolder holds image slices: {patient / 'ct'}" in res.output
    assert f"(give --ct {patient / 'ct'})" in res.output
    assert not (tmp_path / "rs.dcm").exists()


def test_batch_does_not_list_sidecars_as_skipped(data_dir, tmp_path, caplog):
    import shutil

    cases = tmp_path / "cases"
    cases.mkdir()
    for stem in ("openkbp__pt_21__Larynx", "openkbp__pt_22__Larynx"):
        for ext in (".nii.gz", ".labels.json"):
            shutil.copy(data_dir / "volumes" / f"{stem}{ext}", cases / f"{stem}{ext}")
    (cases / "notes.txt").write_text("a file that is not a label image")
    from rotflow_cli.pipeline.batch.cases import discover_cases

    with caplog.at_level(logging.WARNING):
        found = discover_cases(cases, tmp_path / "out")
    assert len(found) == 2
    text = caplog.text
    assert "skipped 1 file(s) that are not label images: notes.txt" in text
    assert ".labels.json" not in text


def test_nothing_to_fill_says_why_without_an_empty_phrase(data_dir, tmp_path):
    """The real RTSTRUCT cut to one contour of one ROI: nothing to fill, said plainly."""
    ds = pydicom.dcmread(data_dir / "dicom" / "rtstruct" / "slicerrt_prostate_phantom_RS.dcm")
    first = next(r for r in ds.ROIContourSequence if r.get("ContourSequence"))
    first.ContourSequence = pydicom.sequence.Sequence([first.ContourSequence[0]])
    for r in ds.ROIContourSequence:
        if r is not first and "ContourSequence" in r:
            del r.ContourSequence
    cut = tmp_path / "one_plane.dcm"
    ds.save_as(cut)
    res = run("fill", cut, "-o", tmp_path / "one_plane_filled.dcm")
    assert res.exit_code == 0, res.output
    assert "nothing to fill (" in res.output and "drawn on one plane:" in res.output
    assert "no inferred planes" not in res.output and "on the drawn planes alone" in res.output


def test_qa_compare_takes_the_axis_from_drawn_after_a_fill_along_x(data_dir, tmp_path):
    """A CT-grid label map (2 mm slices: z is the acquisition axis) drawn along x, every 3rd
    column, filled with --axis x: qa compare --drawn scores along x, as docs/qa.md says."""
    import SimpleITK as sitk

    img = sitk.ReadImage(str(data_dir / "volumes" / "ts_ct_total_1mm_dicomgrid.nii.gz"))
    arr = sitk.GetArrayFromImage(img)
    values, counts = np.unique(arr[arr > 0], return_counts=True)
    lab = int(values[np.argsort(counts)[len(counts) // 2]])  # a middle-sized structure
    full = (arr == lab).astype(np.uint8)
    xs = np.flatnonzero(full.any(axis=(0, 1)))
    keep = np.zeros(full.shape[2], bool)
    keep[xs[::3]] = True
    keep[xs[-1]] = True
    sparse = full.copy()
    sparse[:, :, ~keep] = 0
    paths = {}
    for name, a in (("full", full), ("sparse", sparse)):
        out = sitk.GetImageFromArray(a)
        out.CopyInformation(img)
        paths[name] = tmp_path / f"{name}.nii.gz"
        sitk.WriteImage(out, str(paths[name]))
    filled = tmp_path / "filled.nii.gz"
    res = run("fill", paths["sparse"], "-o", filled, "--axis", "x")
    assert res.exit_code == 0, res.output
    res = run("qa", "compare", paths["full"], filled, "--drawn", paths["sparse"], "--json", "-")
    assert res.exit_code == 0, res.output
    import json

    got = json.loads(res.stdout[res.stdout.index("{"):])
    (s,) = got["structures"]
    assert s["scored_slices"] == int((~keep[xs[0]: xs[-1] + 1]).sum()) and s["dice"] > 0.7


def test_fill_of_an_image_with_no_structure_says_so(case, tmp_path):
    """The TotalSegmentator segmentation with every voxel cleared (an empty mask, as a
    contouring tool exports one): fill said 'no structure has an empty slice inside its
    extent', as of a complete segmentation; now it says the image has no labelled voxels, as
    convert and qa check do (they refuse it, exit 3; fill still writes the copy, exit 0)."""
    import SimpleITK as sitk

    img = sitk.ReadImage(str(case["labels"]))
    empty = sitk.GetImageFromArray(np.zeros(sitk.GetArrayFromImage(img).shape, np.uint8))
    empty.CopyInformation(img)
    src = tmp_path / "empty.nii.gz"
    sitk.WriteImage(empty, str(src))
    res = run("fill", src, "-o", tmp_path / "out.nii.gz")
    assert res.exit_code == 0, res.output
    assert "the image has no labelled voxels" in res.stderr and "inside its extent" not in res.stderr, res.stderr
    assert (tmp_path / "out.nii.gz").exists()
    for args in (["convert", src, "--ct", case["ct"], "-o", tmp_path / "o.dcm"], ["qa", "check", src]):
        res = run(*args)
        assert res.exit_code == 3 and ("no labelled voxels" in res.stderr or "no structure" in res.stderr), res.output
