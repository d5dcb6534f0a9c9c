"""Label images through SimpleITK: read, validate, write atomically.

Arrays are ``(z, y, x)`` = ``(slice, row, col)`` as SimpleITK gives them; voxel axis
names x, y, z are the image's first, second and third axes, i.e. array axes 2, 1, 0.
"""

from __future__ import annotations

import contextlib
import gzip
import logging
import os
import tempfile
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rotflow_cli.errors import InputError, OutputError
from rotflow_cli.io.atomic import atomic_path, check_input_file, check_output, compound_suffix
from rotflow_cli.io.lazy import lazy_module
from rotflow_cli.io.memory import DEFAULT_MAX_MEMORY, max_memory, require, size_text

sitk = lazy_module("SimpleITK")  # imported at first use: a DICOM-only run never loads it

__all__ = [
    "LabelImage",
    "read_label_image",
    "check_label_header",
    "segmentation_layers",
    "header_geometry",
    "write_label_image",
    "write_image",
    "READ_SUFFIXES",
    "WRITE_SUFFIXES",
    "AXIS_NAMES",
    "DEFAULT_MAX_MEMORY",
    "FILL_MEMORY_FACTOR",
    "max_memory",
    "fill_memory_bytes",
    "check_memory",
    "quiet_itk",
]

log = logging.getLogger(__name__)

READ_SUFFIXES = (".nii", ".nii.gz", ".nrrd", ".nhdr", ".mha", ".mhd")
WRITE_SUFFIXES = (".nii", ".nii.gz", ".nrrd", ".mha")
#: voxel axis name -> numpy array axis
AXIS_NAMES = {"x": 2, "y": 1, "z": 0}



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
    #: a 3D Slicer segmentation (``.seg.nrrd``) read: its segments' descriptions (names,
    #: colours, IDs, terminology) by number, and its other fields, written back with it
    segments: dict | None = None
    segmentation_header: dict | None = None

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


@contextlib.contextmanager
def quiet_itk() -> Iterator[None]:
    """Keep what ITK writes straight to the process's stderr (MetaIO's "data not read
    completely", writers' metadata warnings) out of rotflow's stderr; it goes to the debug log.

    rotflow's own message says what went wrong (the exception ITK raises carries it).
    """
    try:
        saved = os.dup(2)
    except OSError:  # no stderr to protect
        yield
        return
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            text = sink.read().decode("utf-8", "replace").strip()
            if text:
                log.debug("ITK: %s", " | ".join(ln.strip() for ln in text.splitlines() if ln.strip()))


def _header(path: Path | str) -> sitk.ImageFileReader:
    """SimpleITK's reader of ``path`` with its header read (no voxel); RuntimeError when it
    cannot be read."""
    reader = sitk.ImageFileReader()
    reader.SetFileName(str(path))
    with quiet_itk():
        reader.ReadImageInformation()
    return reader


def estimated_bytes(path: Path, reader: sitk.ImageFileReader | None = None) -> int:
    """Bytes the voxels of ``path`` take in memory, from its header alone (``reader``: its
    header already read)."""
    reader = reader or _header(path)
    n = int(np.prod(reader.GetSize(), dtype=object)) * reader.GetNumberOfComponents()
    size = sitk.GetPixelIDValueAsString(reader.GetPixelID())
    per = 8 if "64" in size else 4 if ("32" in size or "float" in size) else 2 if "16" in size else 1
    return n * per


#: A fill holds about this many copies of the voxels at once: the image as SimpleITK
#: read it, its numpy array, the filled copy and the image written from it.
FILL_MEMORY_FACTOR = 4


def fill_memory_bytes(voxel_bytes: int, n_voxels: int) -> int:
    """Memory a fill needs: :data:`FILL_MEMORY_FACTOR` x the voxel bytes plus one bool volume."""
    return FILL_MEMORY_FACTOR * voxel_bytes + n_voxels


def check_memory(path: Path, *, doing: str = "fill", reader: sitk.ImageFileReader | None = None) -> None:
    """Raise :class:`TooLargeError` when ``doing`` (``"fill"``, ``"convert"``, ...) with
    ``path`` would exceed :func:`max_memory` (the estimate of a fill, :func:`fill_memory_bytes`).

    Only the header is read (once; ``reader``: already read). A file whose header cannot be
    read is left to the reader, which reports it.
    """
    try:
        reader = reader or _header(path)
    except RuntimeError:
        return
    n_voxels = int(np.prod(reader.GetSize(), dtype=object))
    voxel_bytes = estimated_bytes(path, reader)
    size = "x".join(map(str, reader.GetSize()))
    require(fill_memory_bytes(voxel_bytes, n_voxels), f"{path}: too large: {size} voxels ({size_text(voxel_bytes)})",
            doing=doing)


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


def _check_gzip_complete(path: Path, need: int) -> None:
    """ITK reads a ``.nii.gz`` cut short without complaint (the rest comes back as zeros).

    The gzip trailer's ISIZE (the last 4 bytes: uncompressed length mod 2**32) equal to the
    ``need`` bytes header and voxels take says a whole file at the cost of one read; any
    other ending (a cut file, or several gzip members) is decompressed to the end to be sure.
    """
    if not path.name.lower().endswith(".gz"):
        return
    with open(path, "rb") as fh:
        fh.seek(0, os.SEEK_END)
        if fh.tell() >= 18:
            fh.seek(-4, os.SEEK_END)
            if int.from_bytes(fh.read(4), "little") == need % 2**32:
                return
    have = 0
    try:
        with gzip.open(path, "rb") as fh:
            while chunk := fh.read(1 << 22):
                have += len(chunk)
    except (EOFError, OSError, zlib.error) as exc:
        raise InputError(
            f"{path}: cannot be read: compressed data is truncated or damaged ({exc}); "
            "copy the file again"
        ) from exc
    if have < need:
        raise InputError(f"{path}: cannot be read: file is truncated ({have} of {need} bytes uncompressed)")


def _nifti_voxel_offset(path: Path) -> int | None:
    """``vox_offset`` of a NIfTI-1 header (bytes 108-111, a float32 in the byte order that
    ``sizeof_hdr`` = 348 at bytes 0-3 tells), or None when ``path`` is not NIfTI-1."""
    opener = gzip.open if path.name.lower().endswith(".gz") else open
    try:
        with opener(path, "rb") as fh:
            head = fh.read(112)
    except (EOFError, OSError, zlib.error):
        return None
    if len(head) < 112:
        return None
    for order in "<>":
        if np.frombuffer(head[:4], f"{order}i4")[0] == 348:
            return int(np.frombuffer(head[108:112], f"{order}f4")[0])
    return None


def _itk_read(path: Path) -> sitk.Image:
    """``sitk.ReadImage`` with ITK's own stderr lines (MetaIO prints some) kept out of ours."""
    with quiet_itk():
        return sitk.ReadImage(str(path))


def _integer_pixels() -> set[int]:
    return {
        sitk.sitkUInt8, sitk.sitkInt8, sitk.sitkUInt16, sitk.sitkInt16,
        sitk.sitkUInt32, sitk.sitkInt32, sitk.sitkUInt64, sitk.sitkInt64,
    }


def _check_label_kind(path: Path, reader_or_image) -> None:
    """The header properties of a label image: one component, 3-D, not empty, integer."""
    n = reader_or_image.GetNumberOfComponents() if isinstance(reader_or_image, sitk.ImageFileReader) \
        else reader_or_image.GetNumberOfComponentsPerPixel()
    if n != 1:
        raise InputError(f"{path}: has {n} components per voxel; a label image has one")
    dim = reader_or_image.GetDimension()
    if dim != 3:
        raise InputError(f"{path}: is {dim}-D; a 3-D label volume is needed")
    if any(s < 1 for s in reader_or_image.GetSize()):
        raise InputError(f"{path}: is empty")
    pixel = reader_or_image.GetPixelID()
    if pixel not in _integer_pixels():
        raise InputError(
            f"{path}: voxels are {sitk.GetPixelIDValueAsString(pixel)}; a label image has "
            "integer voxels (uint8, uint16, int16, ...): save it with an integer pixel type"
        )


def _sitk_from(array: np.ndarray, affine: np.ndarray) -> sitk.Image:
    """An image of ``array`` ``(z, y, x)`` with the geometry of ``affine`` (index -> LPS mm)."""
    img = sitk.GetImageFromArray(np.ascontiguousarray(array))
    steps = np.asarray(affine, float)[:3, :3][:, ::-1]  # columns: mm steps of x, y, z
    spacing = np.linalg.norm(steps, axis=0)
    img.SetSpacing(tuple(float(v) for v in spacing))
    img.SetOrigin(tuple(float(v) for v in np.asarray(affine, float)[:3, 3]))
    img.SetDirection(tuple(float(v) for v in (steps / spacing).ravel()))
    return img


def _read_slicer(path: Path, doing: str = "fill") -> LabelImage:
    """A ``.seg.nrrd`` whose segments do not overlap, as a label image of segment numbers."""
    from rotflow_cli.io.slicerseg import read_seg_nrrd

    seg = read_seg_nrrd(path)
    if seg.overlapping and doing in ("compare", "check"):  # qa takes overlapping segments in DICOM
        raise InputError(
            f"{path}: its segments overlap ({seg.layers.shape[0]} layers), which qa cannot take from a "
            f".seg.nrrd; convert it to a SEG (rotflow convert {path.name} --ct CT -o SEG.dcm --format seg) "
            f"and {doing} that"
        )
    array = seg.label_map()
    return LabelImage(array=array, spacing=seg.spacing, image=_sitk_from(array, seg.affine), path=path,
                      segments=seg.by_number(), segmentation_header=seg.header)


def segmentation_layers(path: Path | str, *, doing: str = "convert") -> tuple[LabelImage, dict[int, np.ndarray]]:
    """A ``.seg.nrrd`` whose segments may overlap: a :class:`LabelImage` of its grid (its
    first layer, to write masks on) and, by segment number, the layer that holds it (the
    segment's mask is ``layer == number``)."""
    from rotflow_cli.io.slicerseg import read_seg_nrrd

    path = Path(path)
    check_input_file(path)
    check_memory(path, doing=doing)
    seg = read_seg_nrrd(path)
    where = {int(n): layer for layer in seg.layers for n in np.unique(layer) if n}
    like = LabelImage(array=seg.layers[0], spacing=seg.spacing, image=_sitk_from(seg.layers[0], seg.affine), path=path)
    return like, {n: where.get(n, seg.layers[0]) for n in seg.numbers}


def write_image(image: sitk.Image, path: Path, *, names: dict[int, str] | None = None,
                colors: dict | None = None, segments: dict | None = None, header: dict | None = None) -> None:
    """Write ``image`` to ``path`` atomically: by SimpleITK, or, for a ``.seg.nrrd``, as a 3D
    Slicer segmentation whose segments are the labels (``segments``: the descriptions read
    with a segmentation, kept; else made from ``names`` and ``colors``)."""
    from rotflow_cli.io.slicerseg import is_seg_nrrd, new_segment, write_seg_nrrd

    if is_seg_nrrd(path):
        array = sitk.GetArrayViewFromImage(image)
        present = [int(v) for v in np.unique(array) if v]
        d = np.array(image.GetDirection()).reshape(3, 3)
        affine = np.eye(4)
        affine[:3, :3] = (d * np.array(image.GetSpacing()))[:, ::-1]
        affine[:3, 3] = image.GetOrigin()
        names, colors, segments = names or {}, colors or {}, segments or {}
        numbers = sorted(set(present) | set(segments))
        described = {n: segments.get(n) or new_segment(n, names.get(n, f"label_{n}"), colors.get(n)) for n in numbers}
        write_seg_nrrd(path, np.asarray(array), affine, described, header=header)
        return
    try:
        with atomic_path(path) as tmp, quiet_itk():
            sitk.WriteImage(image, str(tmp), useCompression=compound_suffix(path) != ".nii")
    except RuntimeError as exc:
        raise OutputError(f"{path}: cannot be written: {str(exc).strip().splitlines()[-1][:160]}") from exc


def _is_slicer(path: Path) -> bool:
    return str(path).lower().endswith(".seg.nrrd")


def check_label_header(path: Path | str, *, doing: str = "fill") -> None:
    """Raise :class:`InputError` unless ``path`` is a label image by its header (no voxel is
    read): a file SimpleITK reads, 3-D, one integer component per voxel; and
    :class:`TooLargeError` when ``doing`` that (fill, convert, ...) would exceed :func:`max_memory`.

    Commands check this before they judge their outputs, so a wrong input is named first.
    """
    path = Path(path)
    check_input_file(path)
    if _is_slicer(path):  # layers are a 4-D NRRD: its reader judges it
        check_memory(path, doing=doing)
        return
    try:
        reader = _header(path)
    except RuntimeError as exc:
        raise _unreadable(path, exc) from exc
    _check_label_kind(path, reader)
    check_memory(path, doing=doing, reader=reader)


def header_geometry(path: Path | str) -> tuple[tuple[int, int, int], np.ndarray]:
    """The array shape ``(Z, Y, X)`` and the affine (:attr:`LabelImage.affine`) of a label
    image, from its header alone (call :func:`check_label_header` first)."""
    try:
        reader = _header(path)
    except RuntimeError as exc:
        raise _unreadable(Path(path), exc) from exc
    d = np.array(reader.GetDirection()).reshape(3, 3)
    m = np.eye(4)
    m[:3, :3] = (d * np.array(reader.GetSpacing()))[:, ::-1]
    m[:3, 3] = reader.GetOrigin()
    return tuple(int(n) for n in reader.GetSize()[::-1]), m


def _unreadable(path: Path, exc: RuntimeError) -> InputError:
    lines = str(exc).strip().splitlines()
    hint = next((ln for ln in lines if "ERROR" in ln or "rror" in ln), "")
    what = "an image (NIfTI, NRRD, MHA/MHD)"
    if compound_suffix(path) == ".dcm":
        what = "an image (NIfTI, NRRD, MHA/MHD) nor as DICOM (damaged or truncated?)"
    return InputError(f"{path}: cannot be read as {what}{': ' + hint.strip()[:160] if hint else ''}")


def read_label_image(path: Path | str, *, doing: str = "fill") -> LabelImage:
    """Read and validate a 3-D integer label image (to ``doing``: fill, convert, ...).

    Raises
    ------
    InputError
        The file is missing or unreadable, truncated (also inside a compressed
        ``.nii.gz``), or is not a 3-D, single-component image of non-negative integers.
    TooLargeError
        ``doing`` that would need more memory than :func:`max_memory` (checked from the
        header, before any voxel is read).
    """
    path = Path(path)
    check_input_file(path)
    check_memory(path, doing=doing)
    if _is_slicer(path):
        return _read_slicer(path, doing)
    try:
        image = _itk_read(path)
    except RuntimeError as exc:
        raise _unreadable(path, exc) from exc
    _check_label_kind(path, image)
    array = sitk.GetArrayFromImage(image)
    _check_nifti_complete(path, image, array.dtype)
    if path.name.lower().endswith(".nii.gz"):
        offset = _nifti_voxel_offset(path)
        if offset is not None:
            _check_gzip_complete(path, offset + array.nbytes)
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
    path: Path | str, array: np.ndarray, like: LabelImage, *, force: bool = False,
    names: dict[int, str] | None = None, colors: dict | None = None,
) -> None:
    """Write ``array`` with the geometry and pixel type of ``like``, atomically; a
    ``.seg.nrrd`` gets ``like``'s segment descriptions (when it was one), else segments
    named from ``names`` and coloured from ``colors``."""
    path = Path(path)
    check_output(path, [like.path], force=force)
    check_write_suffix(path)
    out = sitk.GetImageFromArray(np.ascontiguousarray(array.astype(like.array.dtype, copy=False)))
    out.CopyInformation(like.image)
    write_image(out, path, names=names, colors=colors, segments=like.segments, header=like.segmentation_header)
