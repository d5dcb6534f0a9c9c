"""What ``qa compare`` and ``qa check`` share: structures and their masks from label images,
RTSTRUCTs (with the CT) or DICOM SEGs (on their own grid, or the CT's), and JSON numbers.

Volumes are arrays ``(slice, row, col)`` after moving the slice axis to the front.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage

from rotflow_cli.errors import InputError
from rotflow_cli.geometry.voxels import bbox
from rotflow_cli.structures.labelmap import selected_labels
from rotflow_cli.structures.model import Selection

__all__ = [
    "Structure",
    "json_number",
]

log = logging.getLogger(__name__)


def json_number(x: float | None, digits: int = 6) -> float | None:
    """``x`` rounded for JSON, or ``None`` when it is missing, NaN or infinite.

    Examples
    --------
    >>> json_number(float("inf")) is None, json_number(0.12345678)
    (True, 0.123457)
    """
    if x is None:
        return None
    x = float(x)
    if not math.isfinite(x):
        return None
    return round(x, digits)


@dataclass(frozen=True)
class Structure:
    """One structure: a label value of an image (or the ROI number of an RTSTRUCT) and a name."""

    label: int
    name: str


def _bbox(mask: np.ndarray, margin: int) -> tuple[slice, ...] | None:
    box = ndimage.find_objects(mask.astype(np.uint8))
    if not box or box[0] is None:
        return None
    return tuple(
        slice(max(s.start - margin, 0), min(s.stop + margin, n)) for s, n in zip(box[0], mask.shape)
    )


def _image_structures(
    arrays: Sequence[np.ndarray], names: Sequence[dict], labels, where: str
) -> list[Structure]:
    """The structures of label volumes: every non-zero label of any, or those ``labels``
    (numbers and names, a :class:`~rotflow_cli.structures.model.Selection`) select."""
    present: set[int] = set()
    for a in arrays:
        present.update(int(v) for v in np.unique(a) if v != 0)
    named = {}
    for n in reversed(list(names)):  # the first mapping's name wins
        named.update({int(k): v for k, v in n.items()})
    chosen = selected_labels(sorted(present), named, labels, where=where)
    return [Structure(lab, named.get(lab, f"label_{lab}")) for lab in chosen]


def dicom_catalog(path: Path) -> dict[int, str]:
    """``{number: name}`` of an RTSTRUCT's ROIs (ROI Numbers) or a SEG's segments (their
    label values, as the masks of :func:`_dicom_masks` are numbered), names as the masks
    are keyed."""
    from rotflow_cli.io.seg import is_seg

    if is_seg(path):
        import pydicom

        from rotflow_cli.io.seg import SegSegment, label_value

        ds = pydicom.dcmread(path, stop_before_pixels=True)
        segments = [SegSegment(int(item.SegmentNumber), str(item.get("SegmentLabel", "")), None,
                               str(item.get("TrackingID", ""))) for item in ds.get("SegmentSequence", [])]
        values = [label_value(s) for s in segments]
        if len(set(values)) != len(values):  # as segment_values: the numbers then
            values = [s.number for s in segments]
        out: dict[int, str] = {}
        for s, v in zip(segments, values):
            name = s.label
            while name in out.values():
                name = f"{name}_{s.number}"
            out[v] = name
        return out
    from rotflow_cli.io.rtstruct import read_rtstruct

    return {int(r.number): r.name for r in read_rtstruct(path).rois}


def select_dicom(paths: Sequence[Path], labels, *, catalogs: Sequence[dict[int, str]] | None = None) -> set[str] | None:
    """The structure names ``labels`` select among RTSTRUCTs and SEGs ``paths`` (an item
    must match in at least one; numbers are ROI or Segment Numbers), None for all.

    Raises
    ------
    InputError
        An item that matches in none of them (exit 3), named in the message.
    """
    sel = Selection.of(labels)
    if sel.everything:
        return None
    catalogs = [dicom_catalog(Path(p)) for p in paths] if catalogs is None else catalogs
    where = ", ".join(map(str, paths))
    chosen: set[str] = set()
    unknown: set = set(sel.items)
    for cat in catalogs:
        numbers, missing = sel.split(cat, where=where, kind="structure")
        chosen.update(cat[n] for n in numbers)
        unknown &= set(missing)
    if unknown:
        merged = {k: v for cat in reversed(list(catalogs)) for k, v in cat.items()}
        Selection.fail([u for u in sel.items if u in unknown], merged, where=where, kind="structure")
    return chosen


#: In-plane pixel size (mm) of the grid contours are rasterised on without a CT, and the most
#: pixels a plane of it may have (the pixel size grows for larger contours).
CONTOUR_PIXEL_MM = 0.5
CONTOUR_PLANE_PIXELS = 1024 * 1024


def contour_grid(rs_list: Sequence, *, spacing: float | None = None, where: str = ""):
    """A voxel grid (:class:`~rotflow_cli.io.dicom_ct.SliceGeometry`) on the planes the
    contours of the RTSTRUCTs ``rs_list`` lie on, for QA without a CT.

    The planes are those ``rotflow fill`` infers without a CT: the contours' common normal,
    the drawn planes' positions at the largest step of which every gap between them is a
    multiple (:func:`~rotflow_cli.pipeline.rtstruct.fill.infer_plane_spacing`), or every
    ``spacing`` mm. In the plane: the contours' bounding box plus a margin, in pixels of
    :data:`CONTOUR_PIXEL_MM` (more when the box is large).

    Raises
    ------
    InputError
        No closed contour, contours not on parallel planes, or drawn planes that are not on
        one lattice of planes (pass ``spacing``).
    """
    from rotflow_cli.io.dicom_ct import SliceGeometry
    from rotflow_cli.pipeline.rtstruct.fill import PLANE_MERGE_MM, infer_frame, infer_plane_spacing

    closed = [c.points for rs in rs_list for r in rs.rois for c in r.contours
              if c.geometric_type == "CLOSED_PLANAR" and len(c.points) >= 3]
    frame = infer_frame(closed, where=where)
    uvs, pos = zip(*(frame.to_plane(p) for p in closed))
    drawn = np.unique(np.round([float(np.mean(s)) for s in pos], 3))
    step = float(spacing) if spacing else (infer_plane_spacing(drawn) or 1.0)
    k = np.round((drawn - drawn[0]) / step)
    if np.any(np.abs(drawn - drawn[0] - k * step) > max(PLANE_MERGE_MM, 0.02 * step)):
        raise InputError(f"{where}: the drawn planes are not every {step:g} mm; pass --spacing MM (or --ct CT)")
    positions = drawn[0] + step * np.arange(int(k.max()) + 1)
    uv = np.concatenate(uvs)
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    pixel = max(CONTOUR_PIXEL_MM, float(np.sqrt(np.prod(hi - lo + 20.0) / CONTOUR_PLANE_PIXELS)))
    lo = lo - 10.0
    cols, rows = (np.ceil((hi + 10.0 - lo) / pixel).astype(int) + 1)
    origins = lo[0] * frame.u + lo[1] * frame.v + positions[:, None] * frame.n
    uid = next((rs.frame_of_reference_uid for rs in rs_list if rs.frame_of_reference_uid), "")
    return SliceGeometry(origins=origins, row_dir=frame.u, col_dir=frame.v, spacing=np.array([pixel, pixel]),
                         shape=(len(positions), int(rows), int(cols)), frame_of_reference_uid=uid,
                         instance_numbers=[None] * len(positions))


def qa_grid(paths: Sequence[Path], ct, *, spacing: float | None = None):
    """What RTSTRUCT inputs are made into masks on: the CT series ``ct`` when given, else
    (every input an RTSTRUCT) a grid on the planes their contours lie on
    (:func:`contour_grid`, ``spacing`` where the planes
    cannot tell it); None otherwise (a SEG, a label image)."""
    from rotflow_cli.io.atomic import is_dicom
    from rotflow_cli.io.seg import is_seg

    if ct:
        if spacing is not None:
            raise InputError(f"{ct}: --spacing sets the planes without a CT; with --ct the CT's slices are used")
        return ct
    paths = [Path(p) for p in paths if p is not None]
    if not paths or not all(is_dicom(p) and not is_seg(p) for p in paths):
        return None
    from rotflow_cli.io.rtstruct import read_rtstruct

    return contour_grid([read_rtstruct(p) for p in paths], spacing=spacing, where=", ".join(map(str, paths)))


class CroppedMasks(Mapping):
    """Masks by name held as their bounding boxes' contents; each lookup gives a fresh full
    boolean volume (``shape``), so a comparison holds two whole masks at a time rather than
    every ROI's of two or three structure sets (a 512x512x134 CT: 35 MB a mask).

    Examples
    --------
    >>> m = np.zeros((4, 5, 6), bool); m[1:3, 2, 3:5] = True
    >>> cm = CroppedMasks({"a": m})
    >>> list(cm), cm.shape, np.array_equal(cm["a"], m), cm.stored_bytes
    (['a'], (4, 5, 6), True, 4)
    """

    def __init__(self, masks: Mapping[str, np.ndarray] | None = None):
        self._crops: dict[str, tuple[tuple[slice, ...], np.ndarray]] = {}
        self.shape: tuple[int, ...] | None = None
        for name in list(masks or ()):
            self[name] = masks[name]
            if isinstance(masks, dict):
                masks[name] = None  # let the whole volume go as soon as it is cropped

    def __setitem__(self, name: str, mask: np.ndarray) -> None:
        """Keep ``mask``'s bounding box only: a reader that stores each mask here as it makes
        it holds one whole mask at a time (``rtstruct_to_masks(into=...)``)."""
        m = np.asarray(mask, bool)
        self.shape = m.shape
        box = bbox(m, pad=0) or (slice(0, 0),) * m.ndim
        self._crops[str(name)] = (box, m[box].copy())

    def __getitem__(self, name: str) -> np.ndarray:
        box, crop = self._crops[name]
        out = np.zeros(self.shape, bool)
        out[box] = crop
        return out

    def __contains__(self, name) -> bool:  # without making the volume (Mapping's looks it up)
        return name in self._crops

    def __iter__(self) -> Iterator[str]:
        return iter(self._crops)

    def __len__(self) -> int:
        return len(self._crops)

    @property
    def stored_bytes(self) -> int:
        return sum(c.nbytes for _, c in self._crops.values())


def ticked(items, progress):
    """``items``, calling ``progress(done, total)`` before each and after the last."""
    items = list(items)
    for i, x in enumerate(items):
        if progress:
            progress(i, len(items))
        yield x
    if progress:
        progress(len(items), len(items))


def _rtstruct_masks(path: Path, ct_dir: str | Path | None, share: int = 1, numbers: dict | None = None,
                    only: set[str] | None = None):
    if ct_dir is None or (isinstance(ct_dir, (str, Path)) and not str(ct_dir)):
        raise InputError(f"{path}: an RTSTRUCT input with a SEG or a label image needs --ct CT_DIR (its CT series)")
    try:
        from rotflow_cli.io.dicom_ct import read_ct_series
        from rotflow_cli.io.rtstruct import read_rtstruct
        from rotflow_cli.pipeline.rtstruct.convert import rtstruct_to_masks
    except ImportError as exc:
        raise InputError(f"{path}: RTSTRUCT support needs the DICOM module") from exc
    rs = read_rtstruct(path)
    rois = None if only is None else [r.name for r in rs.rois if r.name in only]
    grid = ct_dir if hasattr(ct_dir, "positions") else read_ct_series(ct_dir)  # a grid (qa_grid) or a CT folder
    masks, geometry = rtstruct_to_masks(path, ct_dir, share=share, numbers=numbers, rois=rois, read=(rs, grid),
                                        into=CroppedMasks())  # each mask cropped as it is made
    positions = np.asarray(geometry.positions, float)
    gaps = np.diff(positions)
    dz = float(np.median(gaps)) if gaps.size else 1.0
    if gaps.size and np.ptp(gaps) > 0.01 * dz:
        log.warning("%s: slices are unevenly spaced; volume metrics use the median gap %.3g mm",
                    getattr(ct_dir, "source", None) or ct_dir, dz)
    spacing = np.array([dz, *np.asarray(geometry.spacing, float)])
    return masks, spacing, positions


def _seg_masks(path: Path, ct_dir: str | Path | None, share: int = 1, numbers: dict | None = None,
               only: set[str] | None = None):
    """A SEG's segments as masks by segment label, on its own grid or the CT's (``ct_dir``);
    ``numbers`` gets each label's value. Returns ``(masks, spacing, positions)``."""
    from rotflow_cli.errors import TooLargeError
    from rotflow_cli.io.images import max_memory
    from rotflow_cli.pipeline.seg.convert import segment_masks
    from rotflow_cli.pipeline.seg.fill import read_seg_grid

    image, ct = read_seg_grid(path, ct_dir)
    voxels = int(np.prod(image.shape))
    need, limit = share * len(image.segments) * voxels, max_memory()
    if need > limit:
        raise TooLargeError(
            f"{path}: {len(image.segments)} segments as masks need about {need / 1024**3:.2f} GiB, over the "
            f"memory limit of {limit / 1024**3:.2f} GiB (set ROTFLOW_MAX_MEMORY)"
        )
    chosen = None
    if only is not None:  # the segments' names as segment_masks keys them
        seen: list[str] = []
        chosen = []
        for seg in image.segments:
            name = seg.label
            while name in seen:
                name = f"{name}_{seg.number}"
            seen.append(name)
            if name in only:
                chosen.append(seg.number)
    masks, values = segment_masks(image, chosen, into=CroppedMasks())  # each cropped as it is made
    if numbers is not None:
        numbers.update(values)
    if ct is not None:
        positions = np.asarray(ct.positions, float)
        gaps = np.diff(positions)
        dz = float(np.median(gaps)) if gaps.size else 1.0
        spacing = np.array([dz, *np.asarray(ct.spacing, float)])
    else:
        spacing = image.spacing
        positions = image.affine[:3, 3] @ _unit(image.affine[:3, 0]) + spacing[0] * np.arange(image.shape[0])
    return masks, spacing, positions


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _dicom_masks(path: Path, ct_dir: str | Path | None, share: int = 1, numbers: dict | None = None,
                 only: set[str] | None = None):
    """Masks by name of an RTSTRUCT (on ``ct_dir``) or a SEG: ``(masks, spacing, positions)``;
    with ``only`` (names, from :func:`select_dicom`) just those structures are read."""
    from rotflow_cli.io.seg import is_seg

    if is_seg(path):
        return _seg_masks(path, ct_dir, share, numbers, only)
    return _rtstruct_masks(path, ct_dir, share, numbers, only)


def _numbered(names: list[str], numbers: dict[str, int]) -> list[Structure]:
    """Structures of ROI ``names`` labelled by their ROI Numbers (the reference's first), or
    by position 1..N when those are missing or collide (a name only in TEST, say)."""
    values = [numbers.get(n) for n in names]
    if None in values or len(set(values)) != len(values):
        values = list(range(1, len(names) + 1))
    return [Structure(int(v), n) for v, n in zip(values, names)]
