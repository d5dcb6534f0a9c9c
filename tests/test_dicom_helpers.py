"""Shared helpers of the DICOM tests (validation by dciodvfy and an independent reader,
thinning and scoring RTSTRUCTs), and the tests of those helpers themselves."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pydicom
import pydicom.dicomio
import shapely

# dicompyler-core 0.5 imports pydicom 2's ``read_file``, which pydicom 3 renamed
# ``dcmread``; alias it so the independent reader runs (test-side shim only).
if not hasattr(pydicom.dicomio, "read_file"):
    pydicom.dicomio.read_file = pydicom.dcmread
from dicompylercore import dicomparser  # noqa: E402

from rotflow_cli.io.rtstruct import read_rtstruct
from rotflow_cli.pipeline.rtfill import PlaneFrame, plane_geometries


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


def sparsify(src: Path, dst: Path, k: int = 3) -> dict[int, set[float]]:
    """Keep every k-th plane of each ROI (and its last one); return the kept z per ROI number."""
    ds = pydicom.dcmread(src)
    kept = {}
    for rc in ds.ROIContourSequence:
        cs = list(rc.get("ContourSequence", []))
        if not cs:
            continue
        zs = sorted({round(float(c.ContourData[2]), 2) for c in cs})
        keep = set(zs[::k]) | {zs[-1]}
        rc.ContourSequence = [c for c in cs if round(float(c.ContourData[2]), 2) in keep]
        kept[int(rc.ReferencedROINumber)] = keep
    ds.save_as(dst)
    return kept


def dropped_plane_dice(full: Path, filled: Path, kept: dict[int, set[float]]) -> dict:
    """Dice of the filled contours against the full ones on the dropped (axial) planes, exactly
    (shapely areas of the XOR-combined contours of each plane).

    Returns ``per_roi`` (Dice over all dropped planes of an ROI), ``per_plane`` (list),
    ``pooled`` (all ROIs and planes together).
    """
    frame = PlaneFrame.from_normal(np.array([0.0, 0.0, 1.0]))
    a, b = read_rtstruct(full), read_rtstruct(filled)
    per_plane, per_roi = [], {}
    inter_all = total_all = 0.0
    for ra in a.rois:
        if ra.number not in kept:
            continue
        rb = next(r for r in b.rois if r.number == ra.number)
        ga = plane_geometries([(c.points, c.geometric_type) for c in ra.contours], frame)
        gb = plane_geometries([(c.points, c.geometric_type) for c in rb.contours], frame)
        inter = total = 0.0
        for s, g in ga.items():
            if round(s, 2) in kept[ra.number]:
                continue
            h = next((gb[t] for t in gb if abs(t - s) < 0.05), shapely.Polygon())
            i = g.intersection(h).area
            per_plane.append(2 * i / (g.area + h.area))
            inter += i
            total += g.area + h.area
        if total:
            per_roi[ra.name] = 2 * inter / total
        inter_all += inter
        total_all += total
    return {"per_roi": per_roi, "per_plane": per_plane, "pooled": 2 * inter_all / total_all}


def test_dciodvfy_is_installed_and_finds_errors(data_dir):
    # The real input lacks Type 1/2 attributes: the validator must say so, or it proves nothing.
    errors = dciodvfy_errors(data_dir / "dicom" / "rtstruct" / "slicerrt_prostate_phantom_RS.dcm")
    assert any("FrameOfReferenceUID" in e for e in errors)
    assert any("OperatorsName" in e for e in errors)
