"""What kind of structure set a path holds (input) or gets (output), decided here for every
command: a label image, an RTSTRUCT, a SEG, or (output only) a folder of mask files.

The output kind comes from the extension and ``--format``: an image extension is a label
map, ``.dcm`` an RTSTRUCT (``--format seg``: a SEG), a path that ends with ``/`` or is an
existing folder a folder; any other extension is an :class:`~rotflow_cli.errors.OutputError`
(exit 4) raised before anything is read or created.
"""

from __future__ import annotations

import os
from enum import Enum
from pathlib import Path

from rotflow_cli.errors import InputError, OutputError

__all__ = ["Kind", "input_kind", "output_kind"]

#: Label image extensions rotflow writes (and reads, with .nhdr and .mhd).
IMAGE_WRITE = (".nii", ".nii.gz", ".nrrd", ".mha")


class Kind(Enum):
    """A kind of structure set on disk."""

    LABELMAP = "labelmap"
    RTSTRUCT = "rtstruct"
    SEG = "seg"
    FOLDER = "folder"

    @property
    def what(self) -> str:
        return {"labelmap": "a label image", "rtstruct": "an RTSTRUCT", "seg": "a SEG",
                "folder": "a folder of mask files"}[self.value]


def input_kind(path: Path | str) -> Kind:
    """The kind of an input file, by its content (DICOM: RTSTRUCT or SEG), else a label image."""
    from rotflow_cli.io.atomic import is_dicom

    path = Path(path)
    if is_dicom(path):
        from rotflow_cli.io.seg import is_seg

        return Kind.SEG if is_seg(path) else Kind.RTSTRUCT
    return Kind.LABELMAP


def _suffix(path: str) -> str:
    from rotflow_cli.io.atomic import compound_suffix

    return compound_suffix(Path(path))


def output_kind(output: Path | str, fmt: str | None = None, *, folders: bool = True,
                default_dicom: Kind = Kind.RTSTRUCT) -> Kind:
    """The kind ``output`` gets (see the module docstring); ``fmt`` is ``--format``
    ("rtstruct" or "seg", for a ``.dcm`` output); ``folders``: whether a folder output is
    allowed (``convert``) or not (``fill``); ``default_dicom``: the kind of a ``.dcm``
    without ``--format``.

    Raises
    ------
    OutputError
        An extension that is none of these (exit 4), a folder where none is allowed.
    InputError
        ``--format`` with an output that is not ``.dcm``, or an unknown ``--format``.

    Examples
    --------
    >>> output_kind("out.nii.gz"), output_kind("out.dcm", "seg"), output_kind("masks/")
    (<Kind.LABELMAP: 'labelmap'>, <Kind.SEG: 'seg'>, <Kind.FOLDER: 'folder'>)
    >>> output_kind("q.png")
    Traceback (most recent call last):
    ...
    rotflow_cli.errors.OutputError: q.png: unknown output extension '.png'; use .dcm (RTSTRUCT, or SEG with --format seg), one of .nii, .nii.gz, .nrrd, .mha (label map) or a folder (a path ending in '/')
    """
    text = os.fspath(output)
    folder = text.endswith(("/", os.sep)) or Path(text).is_dir()
    if fmt is not None and fmt not in ("rtstruct", "seg"):
        raise InputError(f"--format must be 'rtstruct' or 'seg', not {fmt!r}")
    suffix = "" if folder else _suffix(text).lower()
    if fmt is not None and suffix != ".dcm":
        raise InputError(f"{text}: --format {fmt} needs an output ending in .dcm")
    if folder:
        if not folders:
            raise OutputError(f"{text}: output is a folder; give a file name (such as filled.nii.gz or out.dcm)")
        return Kind.FOLDER
    if suffix == ".dcm":
        return Kind(fmt) if fmt else default_dicom
    if suffix in IMAGE_WRITE:
        return Kind.LABELMAP
    where = " or a folder (a path ending in '/')" if folders else ""
    raise OutputError(
        f"{text}: unknown output extension {suffix or '(none)'!r}; use .dcm (RTSTRUCT, or SEG with "
        f"--format seg), one of {', '.join(IMAGE_WRITE)} (label map){where}"
    )
