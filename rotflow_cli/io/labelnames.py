"""Structure names of a label image from its sidecar ``<stem>.labels.json``.

The sidecar maps label values to names: ``{"1": "Bladder", "2": "Rectum"}``. It sits
beside the image, with the image's name minus its extension (``.nii.gz`` counts as one).
"""

from __future__ import annotations

import json
from pathlib import Path

from rotflow_cli.errors import InputError, OutputError
from rotflow_cli.io.atomic import atomic_path, compound_suffix

__all__ = ["sidecar_path", "read_names_file", "read_label_names", "write_label_names"]


def sidecar_path(image_path: Path | str) -> Path:
    """``a/b.labels.json`` for ``a/b.nii.gz``.

    Examples
    --------
    >>> sidecar_path("data/ct.nii.gz").as_posix()
    'data/ct.labels.json'
    """
    p = Path(image_path)
    suffix = compound_suffix(p)
    stem = p.name[: len(p.name) - len(suffix)] if suffix else p.name
    return p.with_name(f"{stem}.labels.json")


def read_names_file(path: Path | str) -> dict[int, str]:
    """``{label: name}`` from a JSON file ``{"1": "Bladder", ...}``.

    Raises
    ------
    InputError
        The file cannot be read or is not a JSON object of label numbers to strings.
    """
    path = Path(path)
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(raw, dict):
            raise ValueError("not an object")
        return {int(k): str(v) for k, v in raw.items()}
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        raise InputError(
            f"{path}: not a label-name file ({{\"1\": \"Bladder\", ...}}): {exc}"
        ) from exc


def read_label_names(image_path: Path | str) -> dict[int, str]:
    """``{label: name}`` from the sidecar of ``image_path``; empty when there is none. A 3D
    Slicer segmentation (``.seg.nrrd``) names its segments itself (numbers 1..N in file order).

    Raises
    ------
    InputError
        The sidecar exists but is not a JSON object of label numbers to strings.
    """
    if str(image_path).lower().endswith(".seg.nrrd") and Path(image_path).is_file():
        return _segment_names(Path(image_path))
    side = sidecar_path(image_path)
    return read_names_file(side) if side.is_file() else {}


def _segment_names(path: Path) -> dict[int, str]:
    import slicerio

    try:
        seg = slicerio.read_segmentation(str(path), skip_voxels=True)
    except Exception as exc:
        raise InputError(f"{path}: cannot be read as a 3D Slicer segmentation: {' '.join(str(exc).split())[:200]}") from exc
    return {n: str(s.get("name") or s.get("id") or f"Segment_{n}") for n, s in enumerate(seg.get("segments", []), start=1)}


def write_label_names(image_path: Path | str, names: dict[int, str]) -> Path:
    """Write ``names`` as the sidecar of ``image_path`` (atomically); return its path."""
    side = sidecar_path(image_path)
    text = json.dumps({str(k): v for k, v in sorted(names.items())}, indent=2, ensure_ascii=False) + "\n"
    try:
        with atomic_path(side) as tmp:
            tmp.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise OutputError(f"{side}: cannot be written: {exc.strerror or exc}") from exc
    return side
