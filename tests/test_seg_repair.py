"""Every SEG rotflow writes goes through the repair the RTSTRUCT writer uses, and says what it
fixed once, in its own words (issue 24, items 1 and 2).

The case: the real CT series of tests/data as de-identified data often comes (mirp's
LUNG1-001 is one): Patient Identity Removed YES, no De-identification Method, and the
patient's ID as a one-component Patient Name. A SEG copies the patient module from its
source images, so without the repair it lacks a Type 1C attribute (dciodvfy: Error), and
highdicom warns about the name with a Python warning and a source line.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pydicom
import pytest
import SimpleITK as sitk
from test_dicom_helpers import dciodvfy_errors

LABELS = (1, 2, 5)  # a few of the 31, to keep the case small


ROOT = Path(__file__).resolve().parents[1]


def rotflow(*args, cwd: Path) -> subprocess.CompletedProcess:
    """The command as a user runs it (its own process: warnings reach stderr as they would),
    from this checkout's code."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([sys.executable, "-m", "rotflow_cli", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, timeout=600, env=env)


@pytest.fixture(scope="module")
def case(data_dir, tmp_path_factory) -> dict:
    tmp = tmp_path_factory.mktemp("deid")
    ct = tmp / "ct"
    ct.mkdir()
    for p in sorted((data_dir / "dicom" / "ts_ct_series").iterdir()):
        ds = pydicom.dcmread(p)
        ds.PatientName = ds.PatientID = "LUNG1-001"
        ds.PatientIdentityRemoved = "YES"
        for kw in ("DeidentificationMethod", "DeidentificationMethodCodeSequence"):
            if kw in ds:
                delattr(ds, kw)
        ds.save_as(ct / p.name)
    img = sitk.ReadImage(str(data_dir / "dicom" / "ts_ct_seg.nii.gz"))
    arr = sitk.GetArrayFromImage(img)
    arr[~np.isin(arr, LABELS)] = 0
    few = sitk.GetImageFromArray(arr)
    few.CopyInformation(img)
    sitk.WriteImage(few, str(tmp / "few.nii.gz"))
    # every 3rd slice of those drawn, the rest to fill
    keep = np.zeros(arr.shape[0], bool)
    keep[::3] = True
    keep[-1] = True
    arr[~keep] = 0
    thin = sitk.GetImageFromArray(arr)
    thin.CopyInformation(img)
    sitk.WriteImage(thin, str(tmp / "thin.nii.gz"))
    return {"tmp": tmp, "ct": ct, "labels": tmp / "few.nii.gz"}


def _assert_said_once_in_rotflows_words(stderr: str) -> None:
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert all(ln.startswith("rotflow: ") for ln in lines), lines  # no Python warning, no source line
    assert "UserWarning" not in stderr and ".py:" not in stderr
    deid = [ln for ln in lines if "De-identification Method is missing" in ln]
    assert len(deid) == 1, lines
    name = [ln for ln in lines if "Patient Name 'LUNG1-001'" in ln]
    assert len(name) == 1, lines


def _assert_valid_and_repaired(path: Path) -> None:
    assert dciodvfy_errors(path) == []
    ds = pydicom.dcmread(path)
    assert ds.PatientIdentityRemoved == "YES" and ds.DeidentificationMethod
    assert str(ds.PatientName) == "LUNG1-001"  # copied as it is, and said so


def test_the_source_is_what_the_issue_describes(case):
    ds = pydicom.dcmread(next(case["ct"].iterdir()))
    assert ds.PatientIdentityRemoved == "YES" and "DeidentificationMethod" not in ds


def test_label_map_to_seg(case):
    out = case["tmp"] / "labels_seg.dcm"
    proc = rotflow("convert", case["labels"], "--ct", case["ct"], "-o", out, "--format", "seg", cwd=case["tmp"])
    assert proc.returncode == 0, proc.stderr
    _assert_said_once_in_rotflows_words(proc.stderr)
    _assert_valid_and_repaired(out)


def test_rtstruct_to_seg(case):
    rs = case["tmp"] / "rs.dcm"
    made = rotflow("convert", case["labels"], "--ct", case["ct"], "-o", rs, cwd=case["tmp"])
    assert made.returncode == 0, made.stderr
    out = case["tmp"] / "rs_seg.dcm"
    proc = rotflow("convert", rs, "--ct", case["ct"], "-o", out, cwd=case["tmp"])
    assert proc.returncode == 0, proc.stderr
    _assert_said_once_in_rotflows_words(proc.stderr)
    _assert_valid_and_repaired(out)


def test_fill_of_a_seg_that_lacks_the_method(case):
    """A SEG written by another tool from such a series (the attribute stripped from ours):
    its fill, without the CT, copies the patient module from it, and is repaired."""
    seg = case["tmp"] / "thin_seg.dcm"
    made = rotflow("convert", case["tmp"] / "thin.nii.gz", "--ct", case["ct"], "-o", seg, "--format", "seg", cwd=case["tmp"])
    assert made.returncode == 0, made.stderr
    ds = pydicom.dcmread(seg)
    del ds.DeidentificationMethod
    other = case["tmp"] / "other_seg.dcm"
    ds.save_as(other)
    assert dciodvfy_errors(other)  # the input is invalid as the issue's are
    out = case["tmp"] / "filled_seg.dcm"
    proc = rotflow("fill", other, "-o", out, cwd=case["tmp"])
    assert proc.returncode == 0, proc.stderr
    assert [ln for ln in proc.stderr.splitlines() if "De-identification Method is missing" in ln]
    assert "UserWarning" not in proc.stderr and ".py:" not in proc.stderr
    _assert_valid_and_repaired(out)
    before = pydicom.dcmread(other)
    assert "DeidentificationMethod" not in before  # the input is not modified
