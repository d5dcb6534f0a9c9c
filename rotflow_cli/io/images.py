"""Label images through SimpleITK: read, validate, write atomically.

Arrays are ``(z, y, x)`` = ``(slice, row, col)`` as SimpleITK gives them; voxel axis
names x, y, z are the image's first, second and third axes, i.e. array axes 2, 1, 0.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import SimpleITK as sitk

from rotflow_cli.errors import InputError, OutputError, TooLargeError
from rotflow_cli.io.atomic import atomic_path, check_input_file, check_output, compound_suffix

__all__ = [
    "LabelImage",
    "read_label_image",
    "write_label_image",
    "READ_SUFFIXES",
    "WRITE_SUFFIXES",
    "AXIS_NAMES",
    "DEFAULT_MAX_MEMORY",
    "FILL_MEMORY_FACTOR",
    "max_memory",
    "fill_memory_bytes",
    "check_memory",
]

READ_SUFFIXES = (".nii", ".nii.gz", ".nrrd", ".nhdr", ".mha", ".mhd")
WRITE_SUFFIXES = (".nii", ".nii.gz", ".nrrd", ".mha")
#: voxel axis name -> numpy array axis
AXIS_NAMES = {"x": 2, "y": 1, "z": 0}

_INTEGER_KINDS = "ui"


@dataclass
class LabelImage:
    """A label volume and its geometry.

    Attributes
    ----------
    array : ndarray of shape (Z, Y, X)
        Labels, unsigned or non-negative integer.
    spacing : ndarray of shape (3,)
        Voxel size in mm per *array* axis ``(z, y, x)``.
    image : SimpleITK.Image
        The image as read, for its origin, direction and metadata.
    path : Path
    """

    array: np.ndarray
    spacing: np.ndarray
    image: sitk.Image
    path: Path

    @property
    def affine(self) -> np.ndarray:
        """4x4 map from array index ``(z, y, x, 1)`` to LPS patient mm."""
        d = np.array(self.image.GetDirection()).reshape(3, 3)
        sp = np.array(self.image.GetSpacing())
        m = np.eye(4)
        # columns of (d * sp) are the mm steps of voxel axes x, y, z; reorder to z, y, x
        m[:3, :3] = (d * sp)[:, ::-1]
        m[:3, 3] = self.image.GetOrigin()
        return m


def estimated_bytes(path: Path) -> int:
    """Bytes the voxels of ``path`` take in memory, from its header alone."""
    reader = sitk.ImageFileReader()
    reader.SetFileName(str(path))
    reader.ReadImageInformation()
    n = int(np.prod(reader.GetSize(), dtype=object)) * reader.GetNumberOfComponents()
    size = sitk.GetPixelIDValueAsString(reader.GetPixelID())
    per = 8 if "64" in size else 4 if ("32" in size or "float" in size) else 2 if "16" in size else 1
    return n * per


#: Memory limit (bytes) of one fill when ``ROTFLOW_MAX_MEMORY`` is not set: 8 GiB.
DEFAULT_MAX_MEMORY = 8 * 1024**3
#: A fill holds about this many copies of the voxels at once: the image as SimpleITK
#: read it, its numpy array, the filled copy and the image written from it.
FILL_MEMORY_FACTOR = 4

_SIZE_UNITS = {"": 1, "K": 1024, "M": 1024**2, "G": 1024**3, "T": 1024**4}


def max_memory() -> int:
    """The memory limit in bytes: ``ROTFLOW_MAX_MEMORY``, else :data:`DEFAULT_MAX_MEMORY`.

    The variable holds bytes, or a number with a binary suffix K, M, G or T
    (``512M``, ``1.5G``, ``8GiB``; case-insensitive).

    Examples
    --------
    >>> os.environ["ROTFLOW_MAX_MEMORY"] = "512M"; max_memory()
    536870912
    >>> del os.environ["ROTFLOW_MAX_MEMORY"]; max_memory() == DEFAULT_MAX_MEMORY
    True
    """
    raw = os.environ.get("ROTFLOW_MAX_MEMORY", "").strip()
    if not raw:
        return DEFAULT_MAX_MEMORY
    m = re.fullmatch(r"(\d+(?:\.\d*)?|\.\d+)\s*([KMGT]?)(?:I?B)?", raw.upper())
    if not m or float(m.group(1)) <= 0:
        raise InputError(
            f"ROTFLOW_MAX_MEMORY={raw!r}: expected a number of bytes or a size such as 512M or 8G"
        )
    return int(float(m.group(1)) * _SIZE_UNITS[m.group(2)])


def fill_memory_bytes(voxel_bytes: int, n_voxels: int) -> int:
    """Memory a fill needs: :data:`FILL_MEMORY_FACTOR` x the voxel bytes plus one bool volume."""
    return FILL_MEMORY_FACTOR * voxel_bytes + n_voxels


def _gib(n: float) -> str:
    return f"{n / 1024**3:.2f} GiB" if n >= 1024**3 else f"{n / 1024**2:.1f} MiB"


def check_memory(path: Path) -> None:
    """Raise :class:`TooLargeError` when filling ``path`` would exceed :func:`max_memory`.

    Only the header is read. A file whose header cannot be read is left to the reader,
    which reports it.
    """
    limit = max_memory()
    try:
        reader = sitk.ImageFileReader()
        reader.SetFileName(str(path))
        reader.ReadImageInformation()
        n_voxels = int(np.prod(reader.GetSize(), dtype=object))
        voxel_bytes = estimated_bytes(path)
    except RuntimeError:
        return
    need = fill_memory_bytes(voxel_bytes, n_voxels)
    if need > limit:
        size = "x".join(map(str, reader.GetSize()))
        raise TooLargeError(
            f"{path}: too large: {size} voxels ({_gib(voxel_bytes)}) need about {_gib(need)} to "
            f"fill, over the memory limit of {_gib(limit)} (set ROTFLOW_MAX_MEMORY to raise it)"
        )


def _check_nifti_complete(path: Path, image: sitk.Image, dtype: np.dtype) -> None:
    """ITK reads an uncompressed ``.nii`` cut short without complaint; check its length.

    The voxel data start at ``vox_offset`` (header bytes 108-111, a float32 in the
    file's byte order, which ``sizeof_hdr`` = 348 at bytes 0-3 tells).
    """
    if not path.name.lower().endswith(".nii"):
        return
    with open(path, "rb") as fh:
        head = fh.read(112)
    if len(head) < 112:
        raise InputError(f"{path}: truncated NIfTI header")
    order = "<" if np.frombuffer(head[:4], "<i4")[0] == 348 else ">"
    offset = int(np.frombuffer(head[108:112], f"{order}f4")[0])
    need = offset + int(np.prod(image.GetSize())) * dtype.itemsize
    have = path.stat().st_size
    if have < need:
        raise InputError(f"{path}: cannot be read: file is truncated ({have} of {need} bytes)")


def read_label_image(path: Path | str) -> LabelImage:
    """Read and validate a 3-D integer label image.

    Raises
    ------
    InputError
        The file is missing or unreadable, or is not a 3-D, single-component image of
        non-negative integers.
    TooLargeError
        Filling it would need more memory than :func:`max_memory` (checked from the
        header, before any voxel is read).
    """
    path = Path(path)
    check_input_file(path)
    check_memory(path)
    try:
        image = sitk.ReadImage(str(path))
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()
        hint = next((ln for ln in first if "ERROR" in ln or "rror" in ln), "")
        raise InputError(
            f"{path}: cannot be read as an image (NIfTI, NRRD, MHA/MHD){': ' + hint.strip()[:160] if hint else ''}"
        ) from exc
    if image.GetNumberOfComponentsPerPixel() != 1:
        raise InputError(
            f"{path}: has {image.GetNumberOfComponentsPerPixel()} components per voxel; "
            "a label image has one"
        )
    if image.GetDimension() != 3:
        raise InputError(f"{path}: is {image.GetDimension()}-D; a 3-D label volume is needed")
    if any(s < 1 for s in image.GetSize()):
        raise InputError(f"{path}: is empty")
    array = sitk.GetArrayFromImage(image)
    if array.dtype.kind not in _INTEGER_KINDS:
        raise InputError(
            f"{path}: voxels are {image.GetPixelIDTypeAsString()}; a label image has "
            "integer voxels (uint8 or uint16)"
        )
    _check_nifti_complete(path, image, array.dtype)
    if array.dtype.kind == "i" and array.size and array.min() < 0:
        raise InputError(f"{path}: has negative values ({array.min()}); labels are >= 0")
    spacing = np.array(image.GetSpacing(), dtype=float)[::-1]
    return LabelImage(array=array, spacing=spacing, image=image, path=path)


def check_write_suffix(path: Path) -> None:
    suffix = compound_suffix(Path(path))
    if suffix not in WRITE_SUFFIXES:
        raise OutputError(
            f"{path}: unknown output extension {suffix or '(none)'!r}; use one of "
            + ", ".join(WRITE_SUFFIXES)
        )


def write_label_image(
    path: Path | str, array: np.ndarray, like: LabelImage, *, force: bool = False
) -> None:
    """Write ``array`` with the geometry and pixel type of ``like``, atomically."""
    path = Path(path)
    check_output(path, [like.path], force=force)
    check_write_suffix(path)
    out = sitk.GetImageFromArray(np.ascontiguousarray(array.astype(like.array.dtype, copy=False)))
    out.CopyInformation(like.image)
    try:
        with atomic_path(path) as tmp:
            sitk.WriteImage(out, str(tmp), useCompression=compound_suffix(path) != ".nii")
    except RuntimeError as exc:
        raise OutputError(f"{path}: cannot be written: {str(exc).strip().splitlines()[-1][:160]}") from exc
