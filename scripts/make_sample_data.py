"""Make ``sample_data/``: a small label volume drawn on every 4th slice.

Two structures that show where the method matters: a thin tube (label 1) that moves
more than its own width between drawn slices, and an elongated structure (label 2)
that twists by 15 degrees per slice. The full volume is written beside the sparse one
so that a newcomer can score the fill. Deterministic; run from the project root:

    python scripts/make_sample_data.py
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import SimpleITK as sitk

SHAPE = (41, 96, 96)  # (z, y, x)
SPACING = (0.9, 0.9, 2.5)  # x, y, z in mm
EVERY = 4


def make_full() -> np.ndarray:
    z, y, x = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1], 0 : SHAPE[2]].astype(float)
    vol = np.zeros(SHAPE, np.uint8)
    # Label 1: a thin tube (radius 2.5 px) moving 1.5 px per slice along a curve.
    cx = 20 + 1.5 * z[:, 0, 0]
    cy = 30 + 8 * np.sin(z[:, 0, 0] / 8.0)
    tube = (x - cx[:, None, None]) ** 2 + (y - cy[:, None, None]) ** 2 <= 2.5**2
    # Label 2: an ellipse (22 x 7 px) turning 15 degrees per slice.
    ang = np.deg2rad(15.0) * z[:, 0, 0][:, None, None]
    u = (x - 60) * np.cos(ang) + (y - 62) * np.sin(ang)
    v = -(x - 60) * np.sin(ang) + (y - 62) * np.cos(ang)
    twist = (u / 22.0) ** 2 + (v / 7.0) ** 2 <= 1
    vol[tube & (z >= 2) & (z <= 38)] = 1
    vol[twist & (z >= 4) & (z <= 36)] = 2
    return vol


def sparsify(vol: np.ndarray, every: int) -> np.ndarray:
    """Keep every ``every``-th slice of each label's extent, and its last slice."""
    out = np.zeros_like(vol)
    for lab in np.unique(vol)[1:]:
        zs = np.flatnonzero((vol == lab).any(axis=(1, 2)))
        keep = set(range(zs[0], zs[-1] + 1, every)) | {int(zs[-1])}
        for k in keep:
            out[k][vol[k] == lab] = lab
    return out


def to_image(arr: np.ndarray) -> sitk.Image:
    img = sitk.GetImageFromArray(arr)
    img.SetSpacing(SPACING)
    img.SetOrigin((-43.2, -43.2, -50.0))
    return img


def main(out_dir: Path = Path("sample_data")) -> None:
    out_dir.mkdir(exist_ok=True)
    full = make_full()
    sitk.WriteImage(to_image(full), str(out_dir / "twist_tube_full.nii.gz"), useCompression=True)
    sitk.WriteImage(
        to_image(sparsify(full, EVERY)), str(out_dir / "twist_tube_sparse.nii.gz"), useCompression=True
    )
    labels = {"1": "moving_tube", "2": "twisting_ellipse"}
    for stem in ("twist_tube_full", "twist_tube_sparse"):
        (out_dir / f"{stem}.labels.json").write_text(json.dumps(labels, indent=1) + "\n")


if __name__ == "__main__":
    main()
