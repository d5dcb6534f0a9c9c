"""A fill says, per structure, what it filled or why it filled nothing (issue 24, item 5):
a partial fill is never silent, and ``-v`` lists every structure."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import SimpleITK as sitk
from click.testing import CliRunner

from rotflow_cli.cli import main

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from rt_scoring import sparsify  # noqa: E402


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def test_rtstruct_fill_names_the_rois_it_did_not_fill(data_dir, tmp_path):
    """The real prostate RTSTRUCT: 6 of its 16 ROIs have contours; the other 10 are named."""
    thin = tmp_path / "thin.dcm"
    sparsify(data_dir / "dicom" / "rtstruct" / "slicerrt_prostate_phantom_RS.dcm", thin, 3)
    res = run("fill", thin, "-o", tmp_path / "filled.dcm")
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    unfilled = [ln for ln in lines if "none filled" in ln]
    assert len(unfilled) == 10 and any("(CTV): none filled (no closed contour)" in ln for ln in unfilled)
    assert not [ln for ln in lines if "plane(s) filled between" in ln]  # filled ones only with -v
    res = run("-v", "fill", thin, "-o", tmp_path / "filled.dcm", "--force")
    lines = res.output.splitlines()
    filled = [ln for ln in lines if "plane(s) filled between" in ln]
    assert len(filled) == 6 and any("(Bladder): " in ln for ln in filled)
    assert len([ln for ln in lines if "none filled" in ln]) == 10


def test_label_fill_names_a_label_drawn_once(data_dir, tmp_path):
    img = sitk.ReadImage(str(data_dir / "volumes" / "openkbp__pt_21__Larynx.nii.gz"))
    arr = sitk.GetArrayFromImage(img).astype(np.uint8)
    zs = np.flatnonzero(arr.reshape(arr.shape[0], -1).any(1))
    keep = np.zeros(arr.shape[0], bool)
    keep[zs[::3]] = True
    keep[zs[-1]] = True
    arr[~keep] = 0
    arr[zs[0], 10:14, 10:14] = 2  # a second label drawn on one slice
    out = sitk.GetImageFromArray(arr)
    out.CopyInformation(img)
    sitk.WriteImage(out, str(tmp_path / "two.nii.gz"))
    (tmp_path / "two.labels.json").write_text('{"1": "Larynx", "2": "Marker"}')
    res = run("fill", tmp_path / "two.nii.gz", "-o", tmp_path / "f.nii.gz")
    assert res.exit_code == 0, res.output
    assert "label 2 (Marker): none filled (drawn on one slice)" in res.output
    assert "label 1 (Larynx)" not in res.output
    res = run("-v", "fill", tmp_path / "two.nii.gz", "-o", tmp_path / "f.nii.gz", "--force")
    assert "label 1 (Larynx): " in res.output and "slice(s) filled between" in res.output
