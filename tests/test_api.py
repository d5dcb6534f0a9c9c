"""The Python API (``rotflow_cli.fill_labels``, ``fill_rtstruct_file``, ``compare_masks``):
the same results as the command line on real data, and rotflow's own errors."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pydicom
import pytest
import SimpleITK as sitk
from click.testing import CliRunner

import rotflow_cli
from rotflow_cli import InputError, OutputError, compare_masks, fill_labels, fill_rtstruct_file
from rotflow_cli.cli import main
from rotflow_cli.errors import AxisError, ExitCode


def _read(path):
    img = sitk.ReadImage(str(path))
    return sitk.GetArrayFromImage(img), img.GetSpacing()[::-1]


def _sparse_openkbp(data_dir, tmp_path, name="openkbp__pt_21__PTV56", keep=3):
    """A real structure drawn on every ``keep``-th slice (and its last), as a file and an array."""
    img = sitk.ReadImage(str(data_dir / "volumes" / f"{name}.nii.gz"))
    full = sitk.GetArrayFromImage(img)
    zs = np.flatnonzero(full.any(axis=(1, 2)))
    drawn = set(range(zs[0], zs[-1] + 1, keep)) | {zs[-1]}
    sparse = full.copy()
    sparse[[k for k in range(full.shape[0]) if k not in drawn]] = 0
    out = sitk.GetImageFromArray(sparse)
    out.CopyInformation(img)
    path = tmp_path / "sparse.nii.gz"
    sitk.WriteImage(out, str(path))
    return full, sparse, img.GetSpacing()[::-1], path


@pytest.mark.parametrize("args", [[], ["--method", "sdf"], ["--every", "3"], ["--correspondence", "dp"]])
def test_fill_labels_is_what_fill_writes(data_dir, tmp_path, args):
    full, sparse, spacing, path = _sparse_openkbp(data_dir, tmp_path)
    out = tmp_path / "filled.nii.gz"
    res = CliRunner().invoke(main, ["fill", str(path), "-o", str(out), *args])
    assert res.exit_code == 0, res.output
    kwargs = {a.lstrip("-"): (int(v) if v.isdigit() else v) for a, v in zip(args[::2], args[1::2])}
    filled, report = fill_labels(sparse, spacing, **kwargs)
    assert report.axis == 0 and report.filled_slices > 10
    written, _ = _read(out)
    np.testing.assert_array_equal(filled, written)
    assert filled.dtype == sparse.dtype and not np.shares_memory(filled, sparse)


def test_fill_labels_on_another_axis_and_bool(data_dir, tmp_path):
    """The slice axis is an array axis: the same structure, transposed, fills the same."""
    _, sparse, spacing, _ = _sparse_openkbp(data_dir, tmp_path)
    filled, _ = fill_labels(sparse, spacing)
    moved, report = fill_labels(np.moveaxis(sparse, 0, 2), (spacing[1], spacing[2], spacing[0]))
    assert report.axis == 2
    np.testing.assert_array_equal(np.moveaxis(moved, 2, 0), filled)
    as_bool, _ = fill_labels(sparse > 0, spacing, axis=0)
    assert as_bool.dtype == bool
    np.testing.assert_array_equal(as_bool, filled > 0)


def test_compare_masks_is_what_qa_compare_reports(data_dir, tmp_path):
    full, sparse, spacing, path = _sparse_openkbp(data_dir, tmp_path)
    ref = tmp_path / "ref.nii.gz"
    ref_img = sitk.GetImageFromArray(full)
    ref_img.CopyInformation(sitk.ReadImage(str(path)))
    sitk.WriteImage(ref_img, str(ref))
    filled_path = tmp_path / "filled.nii.gz"
    assert CliRunner().invoke(main, ["fill", str(path), "-o", str(filled_path)]).exit_code == 0
    report = tmp_path / "qa.json"
    res = CliRunner().invoke(main, ["qa", "compare", str(ref), str(filled_path), "--drawn", str(path),
                                    "--json", str(report)])
    assert res.exit_code == 0, res.output
    filled, _ = _read(filled_path)
    result = compare_masks(full, filled, spacing, drawn=sparse)
    cli = json.loads(report.read_text())
    assert result.to_dict()["structures"] == cli["structures"]
    s = result.structures[0]
    assert s.scored_slices and 0.7 < s.dice < 1.0 and s.hd95_mm < 10
    # without --drawn every slice counts: the drawn ones agree exactly, so Dice is higher
    assert compare_masks(full, filled, spacing).structures[0].dice > s.dice


def test_fill_rtstruct_file_is_what_fill_writes(data_dir, tmp_path):
    ds = pydicom.dcmread(data_dir / "dicom" / "rtstruct" / "slicerrt_prostate_phantom_RS.dcm")
    number = next(r.ROINumber for r in ds.StructureSetROISequence if r.ROIName == "Rectum")
    rectum = next(r for r in ds.ROIContourSequence if r.ReferencedROINumber == number)
    rectum.ContourSequence = sorted(rectum.ContourSequence, key=lambda c: float(c.ContourData[2]))[::4]
    sparse = tmp_path / "sparse.dcm"
    ds.save_as(sparse)
    cli_out, api_out = tmp_path / "cli.dcm", tmp_path / "api.dcm"
    res = CliRunner().invoke(main, ["fill", str(sparse), "-o", str(cli_out), "--roi", "Rectum"])
    assert res.exit_code == 0, res.output
    result = fill_rtstruct_file(sparse, api_out, rois="Rectum")  # one name, as a string
    assert result.output == api_out and result.filled_planes > 10

    def contours(path):
        d = pydicom.dcmread(path)
        return [[list(map(float, c.ContourData)) for c in r.ContourSequence]
                for r in d.ROIContourSequence if "ContourSequence" in r]

    assert contours(api_out) == contours(cli_out)
    with pytest.raises(OutputError, match="exists"):
        fill_rtstruct_file(sparse, api_out, rois=["Rectum"])
    with pytest.raises(InputError, match="holes"):
        fill_rtstruct_file(sparse, tmp_path / "x.dcm", holes="bridge")
    with pytest.raises(InputError, match="no ROI named 'Liver'"):
        fill_rtstruct_file(sparse, tmp_path / "x.dcm", rois=["Liver"])


def test_bad_parameters_raise_input_errors_that_name_them():
    vol = np.zeros((4, 8, 8), np.uint8)
    vol[0, 2:6, 2:6] = vol[3, 2:6, 2:6] = 1
    sp = (2.0, 1.0, 1.0)
    cases = [
        (lambda: fill_labels(vol, sp, method="linear"), "method must be one of 'rotational', 'sdf'"),
        (lambda: fill_labels(vol, sp, correspondence="nearest"), "correspondence must be one of"),
        (lambda: fill_labels(vol, (1.0, 1.0)), "spacing must be 3 positive"),
        (lambda: fill_labels(vol, (1.0, -1.0, 1.0)), "spacing must be 3 positive"),
        (lambda: fill_labels(vol, "abc"), "spacing must be 3 numbers"),
        (lambda: fill_labels(vol[0], sp), "volume must be a 3-D array"),
        (lambda: fill_labels(vol.astype(float), sp), "volume must be an integer or bool array"),
        (lambda: fill_labels(vol, sp, axis=3), "axis must be 0, 1, 2 or None"),
        (lambda: fill_labels(vol, sp, labels=[0]), "labels must be positive"),
        (lambda: fill_labels(vol, sp, every=1), "every must be an integer >= 2"),
        (lambda: fill_labels(vol, sp, positions=[0, 1, 1, 2]), "slice positions must increase"),
        (lambda: compare_masks(vol, vol[:3], sp), r"test has shape \(3, 8, 8\)"),
        (lambda: compare_masks(vol, vol, sp, tolerance_mm=-1), "tolerance_mm must be a non-negative"),
        (lambda: compare_masks(vol, vol, sp, every=3), "every applies with drawn"),
        (lambda: compare_masks(vol, vol, sp, labels=[2]), "no label numbered 2"),
        (lambda: compare_masks(vol * 0, vol * 0, sp), "no structure"),
        (lambda: compare_masks(vol, vol, sp, axis=-1), "axis must be 0, 1 or 2"),
    ]
    for call, message in cases:
        with pytest.raises(InputError, match=message) as info:
            call()
        assert info.value.exit_code == ExitCode.BAD_INPUT
    with pytest.raises(InputError, match="labels: 2 not in the volume"):
        fill_labels(vol, sp, labels=[1, 2])
    gaps = np.zeros((5, 5, 5), np.uint8)
    gaps[0, 0, 0] = gaps[0, 0, 4] = gaps[4, 0, 0] = 1  # as many gaps along z as along x
    with pytest.raises(AxisError, match="cannot tell the slice axis"):
        fill_labels(gaps, (1.0, 1.0, 1.0))  # isotropic: no acquisition axis to go by
    assert fill_labels(gaps, (1.0, 1.0, 1.3))[1].axis == 2  # the coarse axis is the slice axis


def test_import_is_light_and_names_are_public():
    code = ("import sys, rotflow_cli; heavy = {'numpy', 'scipy', 'shapely', 'SimpleITK', 'pydicom'}; "
            "print(sorted(heavy & set(sys.modules))); rotflow_cli.fill_labels; "
            "print('numpy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split("\n")[:2] == ["[]", "True"]
    for name in ("fill_labels", "fill_rtstruct_file", "compare_masks", "InputError", "Comparison"):
        assert name in rotflow_cli.__all__ and name in dir(rotflow_cli)
    with pytest.raises(AttributeError, match="no attribute 'fill'"):
        rotflow_cli.fill  # noqa: B018
