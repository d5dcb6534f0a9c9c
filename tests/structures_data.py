"""A small structure set in every format, from the project's real data: three labels of
tests/data/dicom/ts_ct_seg.nii.gz on a 144 x 144 crop of its CT series (tests/data/dicom/
ts_ct_series), drawn on every other slice, as a label image with a sidecar (names and
colours), an RTSTRUCT and a SEG made by ``rotflow convert``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pydicom
import SimpleITK as sitk
from click.testing import CliRunner

from rotflow_cli.cli import main

#: label value -> (name, colour) of the three structures kept
STRUCTURES = {6: ("Stomach", [255, 128, 0]), 52: ("Aorta", [220, 20, 60]), 63: ("Iliac_L", [30, 144, 255])}
ROWS, COLS = slice(184, 328), slice(196, 340)


def crop_ct(src: Path, dst: Path) -> Path:
    """The CT series ``src`` cropped to ROWS x COLS (Image Position moved to the new first voxel)."""
    dst.mkdir(parents=True, exist_ok=True)
    for f in sorted(src.iterdir()):
        ds = pydicom.dcmread(f)
        arr = ds.pixel_array[ROWS, COLS].copy()
        iop = np.asarray(ds.ImageOrientationPatient, float)
        sp = np.asarray(ds.PixelSpacing, float)  # (row spacing, column spacing)
        ipp = np.asarray(ds.ImagePositionPatient, float) + COLS.start * sp[1] * iop[:3] + ROWS.start * sp[0] * iop[3:]
        ds.ImagePositionPatient = [f"{v:.6f}" for v in ipp]
        ds.Rows, ds.Columns = arr.shape
        ds.PixelData = arr.tobytes()
        ds.file_meta.TransferSyntaxUID = pydicom.uid.ExplicitVRLittleEndian
        ds.save_as(dst / f.name, enforce_file_format=True)
    return dst


def build(data_dir: Path, tmp: Path) -> dict:
    """``{"ct", "labels", "labels_full", "rtstruct", "seg", ...}`` paths in ``tmp``."""
    d = data_dir / "dicom"
    ct = crop_ct(d / "ts_ct_series", tmp / "ct")
    img = sitk.ReadImage(str(d / "ts_ct_seg.nii.gz"))
    sub = img[COLS.start:COLS.stop, ROWS.start:ROWS.stop, :]  # SimpleITK indexes (x, y, z)
    arr = sitk.GetArrayFromImage(sub)
    arr = np.where(np.isin(arr, list(STRUCTURES)), arr, 0).astype(np.uint8)
    sparse = arr.copy()
    sparse[1::2] = 0  # drawn on every other slice
    out = {"ct": ct}
    side = {str(v): {"name": n, "color": c} for v, (n, c) in STRUCTURES.items()}
    for key, a in (("labels_full", arr), ("labels", sparse)):
        o = sitk.GetImageFromArray(a)
        o.CopyInformation(sub)
        path = tmp / f"{key}.nii.gz"
        sitk.WriteImage(o, str(path), True)
        (tmp / f"{key}.labels.json").write_text(json.dumps(side))
        out[key] = path
    run = CliRunner()
    for key, extra in (("rtstruct", []), ("seg", ["--format", "seg"]), ("rtstruct_full", []), ("seg_full", ["--format", "seg"])):
        src = out["labels_full" if key.endswith("_full") else "labels"]
        res = run.invoke(main, ["convert", str(src), "--ct", str(ct), "-o", str(tmp / f"{key}.dcm"), *extra])
        assert res.exit_code == 0, res.output
        out[key] = tmp / f"{key}.dcm"
    return out
