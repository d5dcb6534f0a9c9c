"""The peers rotflow is measured against, run in-process on ``(z, y, x)`` arrays."""

from __future__ import annotations

import numpy as np

from rotflow_cli.geometry.interpolate import Method
from rotflow_cli.pipeline.fill import fill_volume


def rotflow_rotational(arr, spacing, correspondence="shift", order=3):
    return fill_volume(arr, spacing, axis=0, method=Method.ROTATIONAL, correspondence=correspondence, order=order)[0]


def rotflow_check(arr, spacing):
    """rotflow with the engine's per-gap self-check (not the default: see RESULTS.md)."""
    return fill_volume(arr, spacing, axis=0, method=Method.ROTATIONAL, check="gap")[0]


def rotflow_order1(arr, spacing):
    """rotflow with ``--order 1``: every gap from its two drawn slices alone."""
    return rotflow_rotational(arr, spacing, order=1)


def rotflow_rotational_dp(arr, spacing):
    return rotflow_rotational(arr, spacing, correspondence="dp")


def rotflow_sdf(arr, spacing):
    """Shape-based interpolation (the linear blend of signed distances, ``--method sdf
    --order 1``): the classic peer."""
    return fill_volume(arr, spacing, axis=0, method=Method.SDF, order=1)[0]


def rotflow_sdf3(arr, spacing):
    """Shape-based with the cubic Hermite blend through the drawn stack (``--method sdf``)."""
    return fill_volume(arr, spacing, axis=0, method=Method.SDF, order=3)[0]


def rotflow_every(arr, spacing, every):
    """rotflow told the drawing step (``--every k``): empty drawn slices end structures."""
    return fill_volume(arr, spacing, axis=0, method=Method.ROTATIONAL, every=every)[0]


def rotflow_sdf_every(arr, spacing, every):
    """The shape-based baseline with the same knowledge, for a like-for-like comparison."""
    return fill_volume(arr, spacing, axis=0, method=Method.SDF, every=every, order=1)[0]


def itk_mci(arr, spacing):
    """ITK MorphologicalContourInterpolator (3D Slicer's "Fill between slices").

    Run in its own process (``itk_fill.py``): the ``itk`` and ``SimpleITK`` wheels each
    carry their own ITK, and loading both into one process corrupted the heap at exit
    ("malloc(): unaligned fastbin chunk detected") in our first runs.
    """
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    import SimpleITK as sitk

    with tempfile.TemporaryDirectory() as tmp:
        src, dst = Path(tmp) / "in.nii", Path(tmp) / "out.nii"
        img = sitk.GetImageFromArray(np.ascontiguousarray(arr))
        img.SetSpacing([float(s) for s in spacing[::-1]])
        sitk.WriteImage(img, str(src))
        done = subprocess.run(
            [sys.executable, str(Path(__file__).with_name("itk_fill.py")), str(src), str(dst)],
            capture_output=True, text=True,
        )
        if done.returncode != 0:
            last = (done.stderr.strip().splitlines() or ["no output"])[-1]
            hint = " (install the bench extra: pip install -e '.[bench]')" if "No module named 'itk'" in last else ""
            raise SystemExit(f"itk-mci peer failed: {last}{hint}")
        out = sitk.GetArrayFromImage(sitk.ReadImage(str(dst)))
    return np.where(arr != 0, arr, out).astype(arr.dtype)


def nearest_copy(arr, spacing):
    """Floor: each empty slice inside a label's extent copies the nearest drawn slice."""
    out = arr.copy()
    for lab in np.unique(arr)[1:]:
        m = arr == lab
        drawn = np.flatnonzero(m.any(axis=(1, 2)))
        for i, j in zip(drawn[:-1], drawn[1:]):
            for k in range(i + 1, j):
                src = i if (k - i) <= (j - k) else j
                sel = m[src] & (out[k] == 0)
                out[k][sel] = lab
    return out


METHODS = {
    "rotflow": rotflow_rotational,
    "rotflow-dp": rotflow_rotational_dp,
    "rotflow-o1": rotflow_order1,
    "rotflow-check": rotflow_check,
    "rotflow-sdf": rotflow_sdf,
    "rotflow-sdf3": rotflow_sdf3,
    "itk-mci": itk_mci,
    "nearest": nearest_copy,
    "rotflow-every": rotflow_every,
    "rotflow-sdf-every": rotflow_sdf_every,
}
#: Methods told the drawing step k (called with ``every=k``); the others are not.
KNOWS_K = {"rotflow-every", "rotflow-sdf-every"}
