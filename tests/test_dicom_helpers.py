"""Shared helpers of the DICOM tests (validation by dciodvfy and an independent reader,
thinning and scoring RTSTRUCTs), and the tests of those helpers themselves."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pydicom
import pydicom.dicomio

# dicompyler-core 0.5 imports pydicom 2's ``read_file``, which pydicom 3 renamed
# ``dcmread``; alias it so the independent reader runs (test-side shim only).
if not hasattr(pydicom.dicomio, "read_file"):
    pydicom.dicomio.read_file = pydicom.dcmread
from dicompylercore import dicomparser  # noqa: E402

# Thinning and exact scoring live with the DICOM benchmark (on sys.path by conftest).
from rt_scoring import dropped_plane_dice, sparsify  # noqa: E402,F401

from rotflow_cli.io.rtstruct import read_rtstruct


def dciodvfy_errors(path: Path) -> list[str]:
    """The "Error" lines dciodvfy prints for ``path`` (fails the test if dciodvfy is missing)."""
    exe = shutil.which("dciodvfy")
    assert exe, "dciodvfy (Debian package dicom3tools) is required by the DICOM tests"
    proc = subprocess.run([exe, str(path)], capture_output=True, text=True, timeout=120)
    lines = (proc.stdout + proc.stderr).splitlines()
    return [ln for ln in lines if ln.startswith("Error")]


def assert_valid_rtstruct(path: Path) -> None:
    """dciodvfy reports no Error, dicompyler-core reads the same ROIs and contours back,
    and every DS value is at most 16 characters."""
    errors = dciodvfy_errors(path)
    assert not errors, f"dciodvfy on {path}: {errors}"
    ours = read_rtstruct(path)
    parser = dicomparser.DicomParser(str(path))
    theirs = parser.GetStructures()
    assert sorted((s["id"], s["name"]) for s in theirs.values()) == sorted((r.number, r.name) for r in ours.rois)
    for roi in ours.rois:
        coords = parser.GetStructureCoordinates(roi.number)
        n_theirs = sum(len(v) for v in coords.values())
        assert n_theirs == len(roi.contours), roi.name
        pts_theirs = sorted(np.asarray(c["data"], float).sum() for v in coords.values() for c in v)
        pts_ours = sorted(c.points.sum() for c in roi.contours)
        np.testing.assert_allclose(pts_theirs, pts_ours, rtol=1e-9, atol=1e-6)
    ds = pydicom.dcmread(path)
    for rc in ds.get("ROIContourSequence", []):
        for c in rc.get("ContourSequence", []):
            raw = c.get_item("ContourData").value
            assert max(len(v.strip()) for v in raw.split(b"\\")) <= 16


def test_dciodvfy_is_installed_and_finds_errors(data_dir):
    # The real input lacks Type 1/2 attributes: the validator must say so, or it proves nothing.
    errors = dciodvfy_errors(data_dir / "dicom" / "rtstruct" / "slicerrt_prostate_phantom_RS.dcm")
    assert any("FrameOfReferenceUID" in e for e in errors)
    assert any("OperatorsName" in e for e in errors)
