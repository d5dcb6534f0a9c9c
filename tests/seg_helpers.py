"""Validation of the SEGs rotflow writes: dciodvfy, highdicom and dcmqi (an independent
C++ reader, ``segimage2itkimage``) must all read the same masks, in patient space."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import highdicom as hd
import numpy as np
import SimpleITK as sitk
from test_dicom_helpers import dciodvfy_errors

from rotflow_cli.io.dicom_ct import SliceGeometry


def ct_reference(ct: SliceGeometry) -> sitk.Image:
    """An empty image on the CT grid (to resample other readers' output onto it)."""
    img = sitk.Image(int(ct.shape[2]), int(ct.shape[1]), int(ct.shape[0]), sitk.sitkUInt8)
    gaps = np.diff(ct.positions)
    img.SetSpacing((float(ct.spacing[1]), float(ct.spacing[0]), float(gaps.mean())))
    img.SetOrigin(tuple(float(v) for v in ct.origins[0]))
    img.SetDirection(tuple(float(v) for v in np.stack([ct.row_dir, ct.col_dir, ct.normal], axis=1).ravel()))
    return img


def segimage2itkimage() -> str:
    """The dcmqi converter installed with the test extra (beside the venv's python)."""
    exe = shutil.which("segimage2itkimage") or str(Path(sys.executable).with_name("segimage2itkimage"))
    assert Path(exe).exists(), "dcmqi (PyPI dcmqi, in the test extra) is required by the SEG tests"
    return exe


def dcmqi_masks(path: Path, ct: SliceGeometry, tmp: Path) -> dict[int, np.ndarray]:
    """Segment number -> mask on the CT grid, as dcmqi reads the SEG."""
    out = tmp / f"dcmqi_{path.stem}"
    out.mkdir(exist_ok=True)
    proc = subprocess.run(
        [segimage2itkimage(), "--inputDICOM", str(path), "--outputDirectory", str(out), "-t", "nii"],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    meta = json.loads((out / "meta.json").read_text())
    ref = ct_reference(ct)
    masks = {}
    for group in meta["segmentAttributes"]:
        for attr in group:
            n = int(attr["labelID"])
            img = sitk.ReadImage(str(out / f"{n}.nii.gz"))
            on = sitk.Resample(img, ref, sitk.Transform(), sitk.sitkNearestNeighbor, 0, sitk.sitkUInt8)
            masks[n] = sitk.GetArrayFromImage(on) > 0
    return masks


def assert_valid_seg(path: Path, expected: dict[int, np.ndarray], ct: SliceGeometry, tmp: Path) -> hd.seg.Segmentation:
    """No dciodvfy Error line; highdicom and dcmqi read the masks ``expected`` (segment
    number -> mask on the CT grid) exactly; no empty frame is stored."""
    errors = dciodvfy_errors(path)
    assert not errors, f"dciodvfy on {path}: {errors}"
    seg = hd.seg.segread(path)
    assert sorted(seg.segment_numbers) == sorted(expected)
    # highdicom, frame by frame through the source CT instances (the frames reference them)
    vol = seg.get_volume(combine_segments=False, dtype=np.uint8)
    theirs = dcmqi_masks(path, ct, tmp)
    assert sorted(theirs) == sorted(expected)
    ref = ct_reference(ct)
    for i, n in enumerate(seg.segment_numbers):
        arr = vol.array[..., i]
        img = sitk.GetImageFromArray(arr)
        # highdicom's volume: index (slice, row, col) -> LPS by its affine
        a = vol.affine
        img.SetOrigin(tuple(float(v) for v in a[:3, 3]))
        steps = a[:3, :3][:, ::-1]  # columns: col, row, slice steps (ITK x, y, z)
        sp = np.linalg.norm(steps, axis=0)
        img.SetSpacing(tuple(float(v) for v in sp))
        img.SetDirection(tuple(float(v) for v in (steps / sp).ravel()))
        on = sitk.GetArrayFromImage(sitk.Resample(img, ref, sitk.Transform(), sitk.sitkNearestNeighbor, 0)) > 0
        assert np.array_equal(on, expected[n]), f"highdicom, segment {n}"
        assert np.array_equal(theirs[n], expected[n]), f"dcmqi, segment {n}"
    frames = seg.pixel_array.reshape(int(seg.NumberOfFrames), -1)
    assert frames.any(axis=1).all(), "an empty frame is stored"
    return seg
