"""Structure names (and colours) of a label image from its sidecar ``<stem>.labels.json``.

The sidecar maps label values to names, ``{"1": "Bladder", "2": "Rectum"}``, or to a name
and a display colour (RGB, 0-255), ``{"1": {"name": "Bladder", "color": [255, 0, 0]}}``;
the two forms may be mixed. It sits beside the image, with the image's name minus its
extension (``.nii.gz`` counts as one).
"""

from __future__ import annotations

import json
from pathlib import Path

from rotflow_cli.errors import InputError, OutputError
from rotflow_cli.io.atomic import atomic_path, compound_suffix

__all__ = [
    "sidecar_path", "read_names_file", "read_label_table", "read_label_names", "read_label_colors",
    "write_label_names",
]

Color = tuple[int, int, int]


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


def _color(value, where: str) -> Color:
    if (not isinstance(value, (list, tuple)) or len(value) != 3
            or not all(isinstance(c, int) and not isinstance(c, bool) and 0 <= c <= 255 for c in value)):
        raise ValueError(f"{where}: color must be 3 integers 0-255 (RGB), not {value!r}")
    return tuple(int(c) for c in value)


def read_label_table(path: Path | str) -> tuple[dict[int, str], dict[int, Color]]:
    """``({label: name}, {label: (r, g, b)})`` from a sidecar or names file, in either form.

    Raises
    ------
    InputError
        The file cannot be read, or is not a JSON object of label numbers to names (or to
        ``{"name": ..., "color": [r, g, b]}``).

    Examples
    --------
    >>> import json, tempfile, pathlib
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "a.labels.json"
    >>> _ = p.write_text(json.dumps({"1": {"name": "Bladder", "color": [255, 0, 0]}, "2": "Rectum"}))
    >>> read_label_table(p)
    ({1: 'Bladder', 2: 'Rectum'}, {1: (255, 0, 0)})
    """
    path = Path(path)
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(raw, dict):
            raise ValueError("not an object")
        names, colors = {}, {}
        for k, v in raw.items():
            label = int(k)
            if isinstance(v, dict):
                if not isinstance(v.get("name"), str) or set(v) - {"name", "color"}:
                    raise ValueError(f"label {k}: expected {{\"name\": ..., \"color\": [r, g, b]}}, got {v!r}")
                names[label] = v["name"]
                if v.get("color") is not None:
                    colors[label] = _color(v["color"], f"label {k}")
            else:
                names[label] = str(v)
        return names, colors
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        raise InputError(
            f"{path}: not a label-name file ({{\"1\": \"Bladder\", ...}} or "
            f"{{\"1\": {{\"name\": \"Bladder\", \"color\": [255, 0, 0]}}}}): {exc}"
        ) from exc


def read_names_file(path: Path | str) -> dict[int, str]:
    """``{label: name}`` from a JSON file ``{"1": "Bladder", ...}`` (or the form with colours).

    Raises
    ------
    InputError
        The file cannot be read or is not a label-name file.
    """
    return read_label_table(path)[0]


def read_label_names(image_path: Path | str) -> dict[int, str]:
    """``{label: name}`` from the sidecar of ``image_path``; empty when there is none. A 3D
    Slicer segmentation (``.seg.nrrd``) names its segments itself (by their numbers,
    :func:`~rotflow_cli.io.slicerseg.segment_numbers`).

    Raises
    ------
    InputError
        The sidecar exists but is not a label-name file.
    """
    if str(image_path).lower().endswith(".seg.nrrd") and Path(image_path).is_file():
        return _segment_names(Path(image_path))
    side = sidecar_path(image_path)
    return read_names_file(side) if side.is_file() else {}


def _segments(path: Path) -> list[dict]:
    import slicerio

    try:
        seg = slicerio.read_segmentation(str(path), skip_voxels=True)
    except Exception as exc:
        raise InputError(f"{path}: cannot be read as a 3D Slicer segmentation: {' '.join(str(exc).split())[:200]}") from exc
    return seg.get("segments", [])


def _segment_names(path: Path) -> dict[int, str]:
    from rotflow_cli.io.slicerseg import segment_numbers

    segments = _segments(path)
    return {n: str(s.get("name") or s.get("id") or f"Segment_{n}") for n, s in zip(segment_numbers(segments), segments)}


def read_label_colors(image_path: Path | str) -> dict[int, Color]:
    """``{label: (r, g, b)}`` from the sidecar of ``image_path`` (a ``.seg.nrrd``: its
    segments' colours); empty when it has none."""
    if str(image_path).lower().endswith(".seg.nrrd") and Path(image_path).is_file():
        from rotflow_cli.io.slicerseg import segment_numbers

        segments = _segments(Path(image_path))
        return {n: tuple(int(round(float(v) * 255)) for v in s["color"])
                for n, s in zip(segment_numbers(segments), segments) if len(s.get("color") or ()) == 3}
    side = sidecar_path(image_path)
    return read_label_table(side)[1] if side.is_file() else {}


def write_label_names(image_path: Path | str, names: dict[int, str], colors: dict[int, Color] | None = None) -> Path:
    """Write ``names`` (and ``colors``) as the sidecar of ``image_path`` (atomically); return
    its path. A label with a colour is written as ``{"name": ..., "color": [r, g, b]}``."""
    side = sidecar_path(image_path)
    colors = colors or {}
    table = {
        str(k): ({"name": v, "color": [int(c) for c in colors[k]]} if colors.get(k) is not None else v)
        for k, v in sorted(names.items())
    }
    text = json.dumps(table, indent=2, ensure_ascii=False) + "\n"
    try:
        with atomic_path(side) as tmp:
            tmp.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise OutputError(f"{side}: cannot be written: {exc.strerror or exc}") from exc
    return side
