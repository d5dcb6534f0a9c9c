"""Image grids through SimpleITK: compare two grids, resample onto a grid, read a CT on one.

Used by ``rotflow qa``: the metrics need two masks on one voxel grid, and the report
draws contours over the CT, which may come as a file or a DICOM series folder.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rotflow_cli.errors import InputError
from rotflow_cli.io.images import LabelImage, quiet_itk
from rotflow_cli.io.lazy import lazy_module

sitk = lazy_module("SimpleITK")

__all__ = [
    "GRID_SPACING_TOL_MM",
    "GRID_ORIGIN_TOL_MM",
    "GRID_DIRECTION_TOL",
    "grid_difference",
    "check_same_grid",
    "resample_like",
    "read_ct",
    "read_ct_on_grid",
    "read_ct_array",
]

#: Two grids are the same when their sizes are equal and spacing, origin (mm) and
#: direction cosines agree within these tolerances.
GRID_SPACING_TOL_MM = 1e-3
GRID_ORIGIN_TOL_MM = 1e-2
GRID_DIRECTION_TOL = 1e-4


def _fmt(values, digits: int = 3) -> str:
    return "(" + ", ".join(f"{float(v):.{digits}g}" for v in values) + ")"


def grid_difference(a: sitk.Image, b: sitk.Image) -> str | None:
    """A short description of how the grids of ``a`` and ``b`` differ, or None if they match."""
    if a.GetSize() != b.GetSize():
        return f"size {'x'.join(map(str, a.GetSize()))} vs {'x'.join(map(str, b.GetSize()))}"
    if np.max(np.abs(np.subtract(a.GetSpacing(), b.GetSpacing()))) > GRID_SPACING_TOL_MM:
        return f"spacing {_fmt(a.GetSpacing())} vs {_fmt(b.GetSpacing())} mm"
    if np.max(np.abs(np.subtract(a.GetOrigin(), b.GetOrigin()))) > GRID_ORIGIN_TOL_MM:
        return f"origin {_fmt(a.GetOrigin(), 5)} vs {_fmt(b.GetOrigin(), 5)} mm"
    if np.max(np.abs(np.subtract(a.GetDirection(), b.GetDirection()))) > GRID_DIRECTION_TOL:
        return f"direction {_fmt(a.GetDirection(), 2)} vs {_fmt(b.GetDirection(), 2)}"
    return None


def check_same_grid(reference: LabelImage, test: LabelImage, *, hint: str = "") -> None:
    """Raise :class:`InputError` naming both files when their voxel grids differ."""
    diff = grid_difference(reference.image, test.image)
    if diff is not None:
        raise InputError(
            f"{reference.path}, {test.path}: the images are not on the same grid ({diff})"
            + (f"; {hint}" if hint else "")
        )


def resample_like(image: LabelImage, like: LabelImage) -> LabelImage:
    """``image`` resampled onto the grid of ``like`` by nearest neighbour, in patient space.

    Voxels of the new grid outside ``image`` get label 0. The pixel type is kept.
    """
    out = sitk.Resample(
        image.image, like.image, sitk.Transform(), sitk.sitkNearestNeighbor, 0,
        image.image.GetPixelID(),
    )
    return LabelImage(
        array=sitk.GetArrayFromImage(out), spacing=like.spacing.copy(), image=out, path=image.path
    )


def read_ct(path: Path | str) -> sitk.Image:
    """Read a CT: an image file SimpleITK reads, or a folder holding one DICOM series."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    try:
        with quiet_itk():
            image = _read_ct_image(path)
    except RuntimeError as exc:
        line = str(exc).strip().splitlines()[-1][:160] if str(exc).strip() else ""
        raise InputError(f"{path}: cannot be read as a CT image{': ' + line if line else ''}") from exc
    if image.GetDimension() != 3 or image.GetNumberOfComponentsPerPixel() != 1:
        raise InputError(f"{path}: a CT must be a 3-D single-component image")
    return image


def _read_ct_image(path: Path) -> sitk.Image:
    if not path.is_dir():
        return sitk.ReadImage(str(path))
    reader = sitk.ImageSeriesReader()
    ids = reader.GetGDCMSeriesIDs(str(path))
    if not ids:
        raise InputError(f"{path}: no DICOM image series in this folder")
    if len(ids) > 1:
        raise InputError(f"{path}: holds {len(ids)} DICOM series; point --ct at one")
    reader.SetFileNames(reader.GetGDCMSeriesFileNames(str(path), ids[0]))
    return reader.Execute()


def read_ct_on_grid(path: Path | str, like: sitk.Image) -> np.ndarray:
    """The CT at ``path`` resampled (linear, in patient space) onto the grid of ``like``.

    Returns
    -------
    ct : ndarray of float32, shape (Z, Y, X) of ``like``
        Hounsfield units; -1000 outside the CT.
    """
    ct = sitk.Cast(read_ct(path), sitk.sitkFloat32)
    if grid_difference(ct, like) is not None:
        ct = sitk.Resample(ct, like, sitk.Transform(), sitk.sitkLinear, -1000.0, sitk.sitkFloat32)
    return sitk.GetArrayFromImage(ct)


def read_ct_array(path: Path | str) -> np.ndarray:
    """The voxels of the CT at ``path`` as float32 ``(Z, Y, X)``, slices in series order."""
    return sitk.GetArrayFromImage(sitk.Cast(read_ct(path), sitk.sitkFloat32))
