"""3D Slicer segmentations (``.seg.nrrd``) through slicerio: read onto the internal volume
convention, write with the segments' names, colours, IDs and terminology kept.

A ``.seg.nrrd`` is an NRRD whose header describes segments (``Segment0_Name``, ``_Color``,
``_ID``, ``_LabelValue``, ``_Layer``, ``_Tags`` with the terminology, ...). Segments that do
not overlap share one 3-D label volume (a *layer*); Slicer puts segments that overlap in
further layers, a 4-D array. Read here, each segment gets its **number**: the label value
rotflow recorded in its tags when it wrote the segment (``rotflow.LabelValue``, the label of a
label image, the ROI Number of an RTSTRUCT, as a SEG's Tracking ID records it), when every
segment has one and no two share it; else the label value its voxels hold in the file
(``_LabelValue``), when no two segments share one (one layer: a label map imported into Slicer
keeps its values, 1, 5, 52 ...); otherwise (layers, whose values repeat) its position in the
file, 1..N, the label value Slicer's "Export to label map" gives it. Each layer becomes a label volume of those numbers, so
the layers' numbers never clash and each layer can be filled as a label image. Written, each
segment keeps what the input said of it (ID, name, colour, terminology, tags), gets its number
in its tags, and is stored as slicerio stores segments: in the first layer where it overlaps
nothing, else a new one.

Arrays are ``(slice, row, col)`` = Slicer's (k, j, i); ``affine`` maps ``(k, j, i, 1)`` to LPS mm.
"""

from __future__ import annotations

import copy
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rotflow_cli.errors import InputError, OutputError
from rotflow_cli.io.atomic import atomic_path, check_input_file

__all__ = ["SUFFIX", "LABEL_TAG", "SlicerSegmentation", "is_seg_nrrd", "read_seg_nrrd", "write_seg_nrrd",
           "segment_names", "segment_colors", "segment_numbers", "new_segment", "has_layers"]

log = logging.getLogger(__name__)

SUFFIX = ".seg.nrrd"
#: the segment tag in which rotflow records a segment's number (its label value)
LABEL_TAG = "rotflow.LabelValue"


def segment_numbers(segments: list[dict]) -> list[int]:
    """The number of each segment (slicerio's descriptions, in file order): the label values
    rotflow recorded in their tags (:data:`LABEL_TAG`) when every segment has a distinct
    one, else the label values of their voxels in the file (``labelValue``) when no two
    share one, else the positions 1..N.

    Examples
    --------
    >>> segment_numbers([{"tags": {LABEL_TAG: "5"}}, {"tags": {LABEL_TAG: "117"}}])
    [5, 117]
    >>> segment_numbers([{"tags": {LABEL_TAG: "5"}}, {"name": "drawn in Slicer"}])
    [1, 2]
    >>> segment_numbers([{"labelValue": 1}, {"labelValue": 5}, {"labelValue": 52}])
    [1, 5, 52]
    >>> segment_numbers([{"labelValue": 1, "layer": 0}, {"labelValue": 1, "layer": 1}])
    [1, 2]
    """
    for values in (
        [str((s.get("tags") or {}).get(LABEL_TAG, "")).strip() for s in segments],
        [str(s.get("labelValue", "")).strip() for s in segments],
    ):
        if all(v.isdigit() for v in values):
            numbers = [int(v) for v in values]
            if len(set(numbers)) == len(numbers) and min(numbers, default=1) >= 1 and max(numbers, default=1) <= 65535:
                return numbers
    return list(range(1, len(segments) + 1))


def is_seg_nrrd(path: Path | str) -> bool:
    """Whether ``path`` names a Slicer segmentation (by its name, as Slicer saves them).

    Examples
    --------
    >>> is_seg_nrrd("a/Segmentation.seg.nrrd"), is_seg_nrrd("a/b.nrrd")
    (True, False)
    """
    return str(path).lower().endswith(SUFFIX)


@dataclass
class SlicerSegmentation:
    """A Slicer segmentation in rotflow's convention.

    Attributes
    ----------
    layers : ndarray of shape (L, Z, Y, X)
        One label volume per layer, holding segment numbers (1..N, 0 the background).
    affine : ndarray of shape (4, 4)
        ``(slice, row, col, 1)`` -> LPS mm.
    segments : list of dict
        slicerio's description of each segment, in file order (``numbers`` gives their
        numbers): ``id``, ``name``, ``color`` (RGB 0-1), ``terminology``, ``tags``...
    header : dict
        The segmentation's other fields (conversion parameters, representations), kept.
    path : Path
    """

    layers: np.ndarray
    affine: np.ndarray
    segments: list[dict]
    header: dict = field(default_factory=dict)
    path: Path = Path()

    @property
    def spacing(self) -> np.ndarray:
        """Voxel size (mm) per array axis ``(slice, row, col)``."""
        return np.linalg.norm(self.affine[:3, :3], axis=0)

    @property
    def numbers(self) -> list[int]:
        """The number of each segment, in file order (:func:`segment_numbers`)."""
        return segment_numbers(self.segments)

    def by_number(self) -> dict[int, dict]:
        """``{number: description}`` in file order."""
        return dict(zip(self.numbers, self.segments))

    @property
    def overlapping(self) -> bool:
        return self.layers.shape[0] > 1

    def label_map(self) -> np.ndarray:
        """The segments as one label volume of numbers; only when no two overlap."""
        if self.overlapping:
            raise InputError(
                f"{self.path}: its segments overlap ({self.layers.shape[0]} layers), which one "
                "label map cannot hold; write a .seg.nrrd, an RTSTRUCT or a SEG instead"
            )
        return self.layers[0]


def _ijk_to_rotflow(ijk_to_lps: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = np.asarray(ijk_to_lps, float)[:3, [2, 1, 0]]
    m[:3, 3] = np.asarray(ijk_to_lps, float)[:3, 3]
    return m


def _rotflow_to_ijk(affine: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = np.asarray(affine, float)[:3, [2, 1, 0]]
    m[:3, 3] = np.asarray(affine, float)[:3, 3]
    return m


def has_layers(path: Path | str) -> bool:
    """Whether the ``.seg.nrrd`` ``path`` keeps segments in more than one layer (segments
    that overlap), from its header alone; False when the header cannot tell (its reader
    judges the file)."""
    import slicerio

    try:
        seg = slicerio.read_segmentation(str(path), skip_voxels=True)
    except Exception:
        return False
    return any(int(s.get("layer", 0) or 0) > 0 for s in seg.get("segments", []))


def read_seg_nrrd(path: Path | str) -> SlicerSegmentation:
    """Read a ``.seg.nrrd`` (one layer or several) into :class:`SlicerSegmentation`.

    Raises
    ------
    InputError
        The file is missing, is not a segmentation slicerio reads, or has no segment.
    """
    import slicerio

    path = Path(path)
    check_input_file(path, expected="a 3D Slicer segmentation (.seg.nrrd)")
    try:
        seg = slicerio.read_segmentation(str(path))
    except Exception as exc:  # nrrd and slicerio raise several kinds
        raise InputError(f"{path}: cannot be read as a 3D Slicer segmentation: "
                         f"{' '.join(str(exc).split())[:200]}") from exc
    voxels = seg.pop("voxels")
    segments = seg.pop("segments", [])
    ijk = seg.pop("ijkToLPS")
    if voxels is None or voxels.ndim not in (3, 4):
        raise InputError(f"{path}: a segmentation's voxels are 3-D or 4-D (layers)")
    if not segments:
        raise InputError(f"{path}: the segmentation has no segment")
    if not np.issubdtype(voxels.dtype, np.integer):
        raise InputError(f"{path}: voxels are {voxels.dtype}; a segmentation's are integers")
    # (i, j, k) -> (k, j, i), the layer axis first
    raw = voxels[np.newaxis] if voxels.ndim == 3 else voxels
    raw = np.ascontiguousarray(np.transpose(raw, (0, 3, 2, 1)))
    numbers = segment_numbers(segments)
    dtype = np.uint8 if max(numbers) < 256 else np.uint16
    layers = np.zeros(raw.shape, dtype)
    for number, s in zip(numbers, segments):
        layer = int(s.get("layer", 0))
        if not 0 <= layer < raw.shape[0]:
            raise InputError(f"{path}: segment {s.get('name', number)!r} is in layer {layer}, "
                             f"of {raw.shape[0]}")
        layers[layer][raw[layer] == int(s.get("labelValue", 1))] = number
    return SlicerSegmentation(layers, _ijk_to_rotflow(ijk), segments, seg, path)


def segment_names(seg: SlicerSegmentation) -> dict[int, str]:
    """``{number: name}`` of the segments."""
    return {n: str(s.get("name") or s.get("id") or f"Segment_{n}") for n, s in seg.by_number().items()}


def segment_colors(seg: SlicerSegmentation) -> dict[int, tuple[int, int, int]]:
    """``{number: (r, g, b)}`` (0-255) of the segments that have a colour."""
    out = {}
    for n, s in seg.by_number().items():
        c = s.get("color")
        if c is not None and len(c) == 3:
            out[n] = tuple(int(round(float(v) * 255)) for v in c)
    return out


def new_segment(number: int, name: str, color: tuple[int, int, int] | None = None) -> dict:
    """The description of a segment made from a label (a label map, an ROI, a SEG segment)."""
    seg = {"id": f"Segment_{number}", "name": name, "nameAutoGenerated": False}
    if color is not None:
        seg["color"] = [round(v / 255.0, 6) for v in color]
        seg["colorAutoGenerated"] = False
    return seg


def write_seg_nrrd(
    path: Path | str,
    volumes: np.ndarray,
    affine: np.ndarray,
    segments: dict[int, dict],
    *,
    header: dict | None = None,
) -> Path:
    """Write segments to a ``.seg.nrrd``, atomically (the caller checks ``--force``).

    Parameters
    ----------
    volumes : ndarray of shape (Z, Y, X) or (L, Z, Y, X)
        Label volume(s) of segment numbers; a number may appear in one volume only.
    affine : ndarray of shape (4, 4)
        ``(slice, row, col, 1)`` -> LPS mm.
    segments : dict of int to dict
        Number -> the segment's description (:func:`new_segment`, or one read), in the
        order they are written; numbers with no voxel are written as empty segments.
    header : dict, optional
        Fields of a segmentation that was read, kept.
    """
    import slicerio

    path = Path(path)
    if not is_seg_nrrd(path):
        raise OutputError(f"{path}: a 3D Slicer segmentation output needs the extension {SUFFIX}")
    vols = np.asarray(volumes)
    vols = vols[np.newaxis] if vols.ndim == 3 else vols
    where = {}
    for k, v in enumerate(vols):
        for n in np.unique(v):
            if n:
                where.setdefault(int(n), k)
    shape_ijk = tuple(vols.shape[1:][::-1])
    out = slicerio.create_segmentation(shape_ijk, _rotflow_to_ijk(affine),
                                       dtype="uint8" if len(segments) < 255 else "uint16")
    for key, value in (header or {}).items():
        if key not in ("voxels", "segments", "ijkToLPS"):
            out[key] = copy.deepcopy(value)
    for number, desc in segments.items():
        k = where.get(int(number))
        mask = (vols[k] == number) if k is not None else np.zeros(vols.shape[1:], bool)
        keep = {key: copy.deepcopy(v) for key, v in desc.items() if key not in ("labelValue", "layer", "extent")}
        keep["tags"] = {**(keep.get("tags") or {}), LABEL_TAG: str(int(number))}  # read back as its number
        slicerio.add_segment(out, np.transpose(mask, (2, 1, 0)), keep)
    try:
        with atomic_path(path) as tmp:
            # slicerio writes by the name's extension: the temporary name keeps it
            slicerio.write_segmentation(str(tmp), out)
    except OSError as exc:
        raise OutputError(f"{path}: cannot be written: {exc.strerror or exc}") from exc
    return path
