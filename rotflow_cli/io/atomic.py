"""Safe output paths: refuse to overwrite inputs, write to a temporary name, rename."""

from __future__ import annotations

import contextlib
import os
import uuid
from collections.abc import Iterator
from pathlib import Path

from rotflow_cli.errors import InputError, OutputError

__all__ = ["check_input_file", "check_output", "atomic_path", "compound_suffix", "is_dicom", "has_dicom_preamble"]


def check_input_file(path: Path, *, expected: str = "a label image") -> None:
    """Raise :class:`InputError` unless ``path`` is an existing file (not a folder)."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file")
    if path.is_dir():
        raise InputError(f"{path}: is a folder; {expected} file is expected")


def has_dicom_preamble(path: Path) -> bool:
    """True when ``path`` is a file with the DICOM Part 10 preamble (``DICM`` at 128)."""
    try:
        with open(path, "rb") as fh:
            fh.seek(128)
            return fh.read(4) == b"DICM"
    except OSError:
        return False


def _starts_like_dicom(head: bytes) -> bool:
    """A data set written without the 128-byte preamble (as older systems and pydicom's own
    ``rtstruct.dcm`` do): it opens with a little-endian element of group 0002 (file meta) or
    0008, in explicit VR (two capital letters) or implicit VR (a 32-bit length)."""
    if len(head) < 8:
        return False
    group = int.from_bytes(head[0:2], "little")
    if group not in (0x0002, 0x0008):
        return False
    vr = head[4:6]
    if vr.isalpha() and vr.isupper():
        return True
    return int.from_bytes(head[4:8], "little") < 1 << 16


def is_dicom(path: Path) -> bool:
    """True when ``path`` is a DICOM file, with its preamble or without (by content).

    Examples
    --------
    >>> _starts_like_dicom(b"\\x08\\x00\\x05\\x00CS\\x0a\\x00ISO_IR 100")
    True
    >>> _starts_like_dicom(b"\\x5c\\x01\\x00\\x00" + bytes(4))  # a NIfTI-1 header
    False
    """
    if has_dicom_preamble(path):
        return True
    try:
        with open(path, "rb") as fh:
            return _starts_like_dicom(fh.read(8))
    except OSError:
        return False


def compound_suffix(path: Path) -> str:
    """``.nii.gz`` for ``a.nii.gz``, ``.mha`` for ``a.mha``, lower-cased."""
    name = path.name.lower()
    for double in (".nii.gz", ".tar.gz"):
        if name.endswith(double):
            return double
    return path.suffix.lower()


def check_output(output: Path, inputs: list[Path], *, force: bool) -> None:
    """Raise :class:`OutputError` if ``output`` is an input or exists without ``force``."""
    out = Path(output)
    for inp in inputs:
        inp = Path(inp)
        same = os.path.realpath(out) == os.path.realpath(inp)
        if not same and out.exists() and inp.exists():
            with contextlib.suppress(OSError):
                same = os.path.samefile(out, inp)
        if same:
            raise OutputError(f"{out}: output is the same file as the input; choose another path")
    if out.is_dir():
        raise OutputError(f"{out}: output is a folder; give a file name (such as filled.nii.gz or out.dcm)")
    if out.exists() and not force:
        raise OutputError(f"{out}: output exists; pass --force to replace it")
    parent = out.parent if str(out.parent) else Path(".")
    if parent.exists() and not parent.is_dir():
        raise OutputError(f"{out}: {parent} is a file, not a folder")
    if not parent.is_dir():
        raise OutputError(f"{out}: folder {parent} does not exist")


@contextlib.contextmanager
def atomic_path(output: Path) -> Iterator[Path]:
    """Yield a temporary path beside ``output`` (same extension); rename it into place.

    If the body raises, the temporary file is removed and ``output`` is untouched.
    """
    output = Path(output)
    suffix = compound_suffix(output)
    tmp = output.with_name(f".{output.name}.{uuid.uuid4().hex[:8]}.tmp{suffix}")
    try:
        yield tmp
        os.replace(tmp, output)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def check_dicom_complete(ds, path: Path) -> None:
    """pydicom reads a file cut short without complaint; a value shorter than its length tells.

    Raises
    ------
    InputError
        An element of the data set ``ds`` read from ``path`` holds fewer bytes than its length.
    """
    for tag in ds.keys():
        raw = ds.get_item(tag)
        value = getattr(raw, "value", None)
        length = getattr(raw, "length", None)
        if isinstance(value, bytes) and length not in (None, 0xFFFFFFFF) and len(value) < length:
            raise InputError(
                f"{path}: cannot be read as DICOM: file is truncated (element {tag} has "
                f"{len(value)} of {length} bytes)"
            )
