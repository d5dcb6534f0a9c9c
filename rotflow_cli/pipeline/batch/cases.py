"""The cases of a batch: one input and its output each, from a folder or a CSV manifest,
and the fill options they share.
"""

from __future__ import annotations

import csv
import io
import logging
import os
from dataclasses import dataclass
from pathlib import Path

from rotflow_cli.errors import InputError
from rotflow_cli.geometry.correspondence import Correspondence
from rotflow_cli.geometry.interpolate import Method
from rotflow_cli.io.atomic import compound_suffix, is_dicom
from rotflow_cli.io.images import READ_SUFFIXES

__all__ = [
    "Case",
    "FillOptions",
    "find_cases",
    "read_manifest",
    "discover_cases",
]

#: input extension -> output extension for formats that are read but not written
_OUTPUT_SUFFIX = {".mhd": ".mha", ".nhdr": ".nrrd"}

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Case:
    """One input to fill and where its output goes.

    Attributes
    ----------
    input : Path
        Label image or RTSTRUCT, absolute.
    output : Path
        Output file, absolute.
    ct : Path or None
        CT series folder, for an RTSTRUCT input.
    name : str
        Short name for messages: the path relative to the input folder, or the
        manifest's input cell.
    spacing, labels, every : optional
        The manifest row's own fill options, which replace the batch's
        (:meth:`FillOptions.for_case`).
    """

    input: Path
    output: Path
    ct: Path | None = None
    name: str = ""
    #: the manifest row's own ``spacing``, ``labels`` and ``every`` (None: the batch's options)
    spacing: float | None = None
    labels: str | None = None
    every: int | None = None

    def __post_init__(self):
        object.__setattr__(self, "input", Path(self.input))
        object.__setattr__(self, "output", Path(self.output))
        if self.ct is not None:
            object.__setattr__(self, "ct", Path(self.ct))
        if not self.name:
            object.__setattr__(self, "name", self.input.name)


@dataclass(frozen=True)
class FillOptions:
    """The fill options shared by every case of a batch (those of ``rotflow fill``)."""

    axis: str = "auto"
    method: Method = Method.ROTATIONAL
    correspondence: Correspondence = Correspondence.SHIFT
    #: label values and sidecar names (each case resolves the names against its own sidecar)
    labels: tuple[int | str, ...] | None = None
    every: int | None = None
    #: RTSTRUCT cases only: how generated contours write holes ("xor" or "keyhole").
    holes: str | None = None
    order: int = 3
    #: RTSTRUCT cases without a CT: the plane spacing (mm).
    spacing: float | None = None
    #: the kind of .dcm outputs ("rtstruct", "seg"; None: the input's kind)
    fmt: str | None = None
    #: RTSTRUCT and SEG cases with a label map output: filled structures sharing voxels are an
    #: error ("error", None) or each shared voxel goes to the smaller one ("smaller")
    overlap: str | None = None

    def __post_init__(self):
        from rotflow_cli.pipeline.images import parse_axis

        axis = str(self.axis).lower()
        parse_axis(axis)  # raises AxisError on a bad value
        object.__setattr__(self, "axis", axis)
        try:
            object.__setattr__(self, "method", Method(self.method))
        except ValueError as exc:
            raise ValueError(
                f"method must be one of {[m.value for m in Method]}, not {self.method!r}"
            ) from exc
        try:
            object.__setattr__(self, "correspondence", Correspondence(self.correspondence))
        except ValueError as exc:
            raise ValueError(
                "correspondence must be one of "
                f"{[c.value for c in Correspondence]}, not {self.correspondence!r}"
            ) from exc
        if self.labels is not None:
            object.__setattr__(self, "labels", _label_tuple(self.labels))
        if self.holes not in (None, "xor", "keyhole"):
            raise ValueError(f"holes must be 'xor' or 'keyhole', not {self.holes!r}")
        object.__setattr__(self, "holes", self.holes or "xor")  # the default, said or not
        if self.order not in (1, 3):
            raise ValueError(f"order must be 1 or 3, not {self.order!r}")
        if self.overlap not in (None, "error", "smaller"):
            raise ValueError(f"overlap must be 'error' or 'smaller', not {self.overlap!r}")

    def for_case(self, case: Case) -> FillOptions:
        """These options with the case's own (a manifest row's ``spacing``, ``labels``,
        ``every``) in place of the batch's."""
        from dataclasses import replace

        own = {k: getattr(case, k) for k in ("spacing", "labels", "every") if getattr(case, k) is not None}
        if "labels" in own:
            from rotflow_cli.structures.model import Selection

            own["labels"] = Selection.of(own["labels"]).items
        return replace(self, **own) if own else self

    def as_dict(self) -> dict:
        """Plain JSON-able form, as recorded in the state file (``order`` and ``spacing``
        only when not the defaults, so that the records of earlier versions still match)."""
        out = {
            "axis": self.axis,
            "method": self.method.value,
            "correspondence": self.correspondence.value,
            "labels": list(self.labels) if self.labels is not None else None,
            "every": self.every,
            "holes": self.holes,
        }
        if self.order != 3:
            out["order"] = self.order
        if self.spacing is not None:
            out["spacing"] = self.spacing
        if self.fmt is not None:
            out["format"] = self.fmt
        if self.overlap is not None:
            out["overlap"] = self.overlap
        return out


def _label_tuple(labels) -> tuple[int | str, ...]:
    """Values first, in order, then names, in order; each once (a number given as text is a value)."""
    values, names = set(), set()
    for v in labels:
        text = str(v).strip()
        if text.lstrip("+-").isdigit():
            values.add(int(text))
        else:
            names.add(text)
    return (*sorted(values), *sorted(names))


def holes_apply(path: Path) -> bool:
    """True for an RTSTRUCT input, the one kind ``holes`` applies to (not a label image or a SEG)."""
    if not is_dicom(path):
        return False
    from rotflow_cli.io.seg import is_seg  # pydicom: only for DICOM inputs

    return not is_seg(path)


def overlap_applies(case: Case) -> bool:
    """True for a DICOM input (RTSTRUCT or SEG) with a label map output, the cases
    ``overlap`` applies to."""
    return is_dicom(case.input) and compound_suffix(case.output) not in (".dcm", "")


def _output_name(rel: Path) -> Path:
    suffix = compound_suffix(rel)
    if suffix in _OUTPUT_SUFFIX:
        return rel.with_name(rel.name[: -len(suffix)] + _OUTPUT_SUFFIX[suffix])
    return rel


def find_cases(folder: Path | str, output_dir: Path | str, *, pattern: str | None = None) -> list[Case]:
    """Every label image in ``folder`` that matches ``pattern``, one case each.

    Parameters
    ----------
    folder : Path
        Folder of label images.
    output_dir : Path
        Outputs get the same path relative to ``output_dir`` as the input has relative to
        ``folder`` (``.mhd`` becomes ``.mha`` and ``.nhdr`` becomes ``.nrrd``, which
        rotflow reads but does not write).
    pattern : str, optional
        Glob relative to ``folder``; ``**`` recurses (``**/*.nii.gz``). Default ``*``.
        Only files with a label image extension are taken; hidden files (names starting
        with ``.``, such as temporary files) and files inside ``output_dir`` never are.

    Raises
    ------
    InputError
        The folder does not exist, the pattern is invalid, or nothing matches.
    """
    folder = Path(folder).resolve()
    output_dir = Path(output_dir).resolve()
    pattern = pattern or "*"
    if not folder.is_dir():
        raise InputError(f"{folder}: no such folder")
    if folder == output_dir:
        raise InputError(f"{folder}: the output folder is the input folder; choose another")
    try:
        matches = sorted(folder.glob(pattern))
    except (ValueError, NotImplementedError) as exc:
        raise InputError(f"--pattern {pattern!r}: {exc}") from exc
    cases, skipped = [], []
    for path in matches:
        rel = path.relative_to(folder)
        if any(part.startswith(".") for part in rel.parts) or not path.is_file():
            continue
        if compound_suffix(path) not in READ_SUFFIXES:
            # a label image's names sidecar goes with its image: not a file skipped
            if path.name.endswith(".labels.json"):
                continue
            if not (output_dir in path.parents or output_dir in path.resolve().parents):
                skipped.append(rel)
            continue
        if output_dir in path.parents or output_dir in path.resolve().parents:
            continue
        cases.append(Case(input=path, output=output_dir / _output_name(rel), name=str(rel)))
    if skipped:
        from rotflow_cli.io.atomic import is_dicom

        dicom = [r for r in skipped if is_dicom(folder / r)]
        log.warning(
            "%s: skipped %d file(s) that are not label images: %s%s", folder, len(skipped),
            ", ".join(map(str, skipped[:8])) + (" ..." if len(skipped) > 8 else ""),
            f" ({len(dicom)} DICOM: an RTSTRUCT or a SEG is a manifest row 'input,output.dcm,ct', the CT "
            "folder optional for a SEG)"
            if dicom else "",
        )
    if not cases:
        raise InputError(
            f"{folder}: no label images ({', '.join(READ_SUFFIXES)}) match --pattern {pattern!r}"
            + (f"; {len(skipped)} other file(s) skipped" if skipped else "")
        )
    return cases


#: The columns a manifest may have, by header name; without a header: input,output[,ct].
MANIFEST_COLUMNS = ("input", "output", "ct", "spacing", "labels", "every")


def _row_options(cells: dict[str, str], where: str) -> dict:
    """A manifest row's own ``spacing``, ``labels`` and ``every`` (empty cells: the batch's)."""
    out: dict = {}
    if cells.get("spacing"):
        try:
            out["spacing"] = float(cells["spacing"])
        except ValueError:
            out["spacing"] = float("nan")
        if not out["spacing"] > 0:
            raise InputError(f"{where}: spacing must be a positive number of mm, not {cells['spacing']!r}")
    if cells.get("every"):
        text = cells["every"]
        if not text.isdigit() or int(text) < 2:
            raise InputError(f"{where}: every must be an integer >= 2, not {text!r}")
        out["every"] = int(text)
    if cells.get("labels"):
        from rotflow_cli.structures.model import Selection

        try:  # a bad item is the manifest's error, before any case runs, naming its row
            Selection.of(cells["labels"])
        except InputError as exc:
            raise InputError(f"{where}: labels: {str(exc).split(': ', 1)[-1]}") from exc
        out["labels"] = cells["labels"]
    return out


def read_manifest(manifest: Path | str, output_dir: Path | str, *, ct: Path | str | None = None) -> list[Case]:
    """Cases from a CSV manifest with rows ``input,output[,ct]``.

    An optional header row starting with ``input`` is skipped, as are blank rows and
    rows whose first cell starts with ``#``. With a header, the columns are named by it:
    ``input``, ``output``, and any of ``ct``, ``spacing``, ``labels`` (quoted when it has
    commas) and ``every``, the row's own fill options (an empty cell: the batch's). Relative
    ``input`` and ``ct`` paths are relative to the manifest's folder; relative ``output``
    paths are relative to ``output_dir``. ``ct``: the CT of rows without one (``--ct``).

    Raises
    ------
    InputError
        The manifest cannot be read, a row has the wrong number of cells or an empty
        cell, a header names an unknown column, a row's option is not valid, two rows
        write the same output, or there are no rows.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> _ = (d / "m.csv").write_text("input,output\\na.nii.gz,filled/a.nii.gz\\n")
    >>> [c.output.relative_to(d / "out").as_posix() for c in read_manifest(d / "m.csv", d / "out")]
    ['filled/a.nii.gz']
    >>> _ = (d / "n.csv").write_text('input,output,labels,every\\nb.nii.gz,b.nii.gz,"Liver,2",3\\n')
    >>> c = read_manifest(d / "n.csv", d / "out")[0]
    >>> c.labels, c.every
    ('Liver,2', 3)
    """
    manifest = Path(manifest).resolve()
    output_dir = Path(output_dir).resolve()
    try:
        text = manifest.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{manifest}: cannot be read as a CSV manifest: {exc}") from exc
    base = manifest.parent
    cases: list[Case] = []
    seen: dict[Path, int] = {}
    header: list[str] | None = None
    for lineno, row in enumerate(csv.reader(io.StringIO(text)), start=1):
        cells = [c.strip() for c in row]
        if not any(cells) or cells[0].startswith("#"):
            continue
        if lineno == 1 and cells[0].lower() == "input":
            header = [c.lower() for c in cells]
            while header and not header[-1]:
                header.pop()
            unknown = [c for c in header if c not in MANIFEST_COLUMNS]
            if unknown or len(set(header)) != len(header) or header[1:2] != ["output"]:
                raise InputError(
                    f"{manifest}, line 1: the header must be input,output then any of "
                    f"{', '.join(MANIFEST_COLUMNS[2:])}, each once; got {','.join(row)!r}"
                )
            continue
        where = f"{manifest}, line {lineno}"
        if header is not None and len(header) > 2:
            while len(cells) > len(header) and not cells[-1]:
                cells.pop()
            if len(cells) > len(header) or len(cells) < 2 or not cells[0] or not cells[1]:
                raise InputError(f"{where}: expected {','.join(header)!r}, got {','.join(row)!r}")
            named = dict(zip(header, cells))
        else:
            while cells and not cells[-1] and len(cells) > 2:
                cells.pop()
            if len(cells) not in (2, 3) or not cells[0] or not cells[1]:
                raise InputError(f"{where}: expected 'input,output[,ct]', got {','.join(row)!r}")
            named = dict(zip(("input", "output", "ct"), cells))
        inp = base / named["input"]
        out = Path(os.path.normpath(output_dir / named["output"]))
        row_ct = base / named["ct"] if named.get("ct") else (Path(ct).resolve() if ct else None)
        if out in seen:
            raise InputError(f"{where}: output {out} is also the output of line {seen[out]}")
        seen[out] = lineno
        cases.append(Case(input=Path(os.path.normpath(inp)), output=out,
                          ct=Path(os.path.normpath(row_ct)) if row_ct else None, name=named["input"],
                          **_row_options(named, where)))
    if not cases:
        raise InputError(f"{manifest}: the manifest has no cases")
    return cases


def discover_cases(
    input: Path | str, output_dir: Path | str, *, pattern: str | None = None, ct: Path | str | None = None
) -> list[Case]:
    """Cases from a folder (:func:`find_cases`) or a ``.csv`` manifest (:func:`read_manifest`);
    ``ct`` (``--ct``) is the CT of every case that has none of its own."""
    path = Path(input)
    if path.is_dir():
        cases = find_cases(path, output_dir, pattern=pattern)
        if ct:
            from dataclasses import replace

            cases = [replace(c, ct=Path(ct).resolve()) for c in cases]
        return cases
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    if path.suffix.lower() != ".csv":
        raise InputError(f"{path}: batch input is a folder of label images or a .csv manifest")
    if pattern is not None:
        raise InputError("--pattern applies to a folder input, not a manifest")
    return read_manifest(path, output_dir, ct=ct)
