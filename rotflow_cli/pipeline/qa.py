"""Contour QA: compare two segmentations structure by structure, and check one for errors.

Volumes are arrays ``(slice, row, col)`` after moving the slice axis to the front; the
metrics come from :mod:`rotflow_cli.geometry.metrics` (surface definition there).
File handling (label images, RTSTRUCT with its CT) is in :func:`compare_files` and
:func:`check_file`; everything else works on arrays.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

import numpy as np
import shapely
from scipy import ndimage

from rotflow_cli.errors import InputError
from rotflow_cli.geometry import metrics
from rotflow_cli.geometry.contours import extract_regions
from rotflow_cli.geometry.interpolate import interpolate_pair
from rotflow_cli.io.atomic import is_dicom

__all__ = [
    "Structure",
    "SliceComparison",
    "StructureComparison",
    "Comparison",
    "compare_structure",
    "compare_files",
    "Severity",
    "FindingKind",
    "Finding",
    "CheckThresholds",
    "StructureCheck",
    "CheckResult",
    "check_structure",
    "polygon_problems",
    "check_files",
    "json_number",
]

log = logging.getLogger(__name__)

#: In-plane margin (pixels) kept around a structure when slices are cropped for QA.
_MARGIN = 8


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


# ------------------------------------------------------------------------------ compare
@dataclass
class SliceComparison:
    """Metrics of one slice (inside the union extent of reference and test)."""

    index: int
    dice: float
    hd_mm: float
    area_ref_mm2: float
    area_test_mm2: float

    def to_dict(self) -> dict:
        return {
            "index": self.index,
            "dice": json_number(self.dice),
            "hd_mm": json_number(self.hd_mm),
            "area_ref_mm2": json_number(self.area_ref_mm2),
            "area_test_mm2": json_number(self.area_test_mm2),
        }


@dataclass
class StructureComparison:
    """Metrics of one structure; distances in mm, volumes in ml (``inf`` = undefined)."""

    label: int
    name: str
    dice: float
    hd_mm: float
    hd95_mm: float
    msd_mm: float
    surface_dice: float
    apl_mm: float
    volume_ref_ml: float
    volume_test_ml: float
    slices: list[SliceComparison] = field(default_factory=list)
    #: With ``--drawn``: how many slices were scored (the ones the fill made), else None.
    scored_slices: int | None = None

    def to_dict(self) -> dict:
        return {
            "label": self.label,
            "name": self.name,
            "scored_slices": self.scored_slices,
            "dice": json_number(self.dice),
            "hd95_mm": json_number(self.hd95_mm),
            "hd_mm": json_number(self.hd_mm),
            "msd_mm": json_number(self.msd_mm),
            "surface_dice": json_number(self.surface_dice),
            "apl_mm": json_number(self.apl_mm),
            "volume_ref_ml": json_number(self.volume_ref_ml),
            "volume_test_ml": json_number(self.volume_test_ml),
            "slices": [s.to_dict() for s in self.slices],
        }

    def worst_slices(self, n: int) -> list[SliceComparison]:
        """The ``n`` slices that disagree over the largest area (ties: lower Dice).

        The disagreement area is ``|ref| + |test| - 2|ref ∩ test|`` (mm²), what an editor
        has to add or remove: a tiny end slice with Dice 0 ranks below a large slice
        that is off by a few millimetres all round.
        """

        def key(s: SliceComparison):
            both = s.area_ref_mm2 + s.area_test_mm2
            return (-(both * (1.0 - s.dice)), s.dice)

        return sorted(self.slices, key=key)[:n]


CSV_FIELDS = (
    "label", "name", "scored_slices", "dice", "hd95_mm", "hd_mm", "msd_mm", "surface_dice", "apl_mm",
    "volume_ref_ml", "volume_test_ml",
)


@dataclass
class Comparison:
    """Result of ``qa compare``: per-structure metrics and what the report needs.

    ``mask_pair(label)`` gives the full reference and test masks ``(Z, Y, X)`` of a
    structure, in the original array orientation; ``axis`` is the slice axis.
    """

    reference: str
    test: str
    tolerance_mm: float
    axis: int
    spacing: np.ndarray
    structures: list[StructureComparison]
    mask_pair: Callable[[int], tuple[np.ndarray, np.ndarray]] | None = None
    ct: np.ndarray | None = None

    def to_dict(self) -> dict:
        return {
            "reference": self.reference,
            "test": self.test,
            "tolerance_mm": float(self.tolerance_mm),
            "slice_axis": "zyx"[self.axis],
            "spacing_mm": [float(s) for s in self.spacing],
            "structures": [s.to_dict() for s in self.structures],
        }

    def csv_rows(self) -> list[dict]:
        rows = []
        for s in self.structures:
            d = s.to_dict()
            rows.append({k: ("" if d[k] is None else d[k]) for k in CSV_FIELDS})
        return rows

    def summary_lines(self) -> list[str]:
        """One line per structure, then the means over structures (undefined values left out)."""

        def f(x, spec, unit=""):  # fixed width, so that the columns line up
            width = len(format(0.0, spec))
            return ("n/a".rjust(width) if not math.isfinite(x) else format(x, spec)) + unit

        def line(head, dice, hd95, msd, sd, apl):
            return (
                f"{head} Dice {f(dice, '5.3f')}  HD95 {f(hd95, '6.2f', ' mm')}  MSD {f(msd, '5.2f', ' mm')}  "
                f"sDice@{self.tolerance_mm:g} {f(sd, '5.3f')}  APL {f(apl, '8.1f', ' mm')}"
            )

        out = []
        for s in self.structures:
            n = "" if s.scored_slices is None else f" [{s.scored_slices} sl]"
            out.append(line(f"{s.label:>4} {(s.name[:28] + n):<36}", s.dice, s.hd95_mm, s.msd_mm, s.surface_dice, s.apl_mm))

        def mean(attr):
            v = [getattr(s, attr) for s in self.structures if math.isfinite(getattr(s, attr))]
            return float(np.mean(v)) if v else float("nan")

        scored = self.structures and self.structures[0].scored_slices is not None
        head = f"mean of {len(self.structures)} structure{'s' if len(self.structures) != 1 else ''}"
        head += " (filled slices only)" if scored else ""
        out.append(line(f"{head:<41}", *(mean(a) for a in ("dice", "hd95_mm", "msd_mm", "surface_dice", "apl_mm"))))
        return out


def compare_structure(
    structure: Structure,
    ref: np.ndarray,
    test: np.ndarray,
    spacing: Sequence[float],
    *,
    tolerance_mm: float = 2.0,
    axis: int = 0,
    on: np.ndarray | None = None,
) -> StructureComparison:
    """All metrics of one structure; ``ref`` and ``test`` are boolean volumes on one grid.

    With ``on`` (bool, one per slice along ``axis``) only those slices are scored: Dice
    over them, surface voxels on them against the other mask's whole surface, APL and
    the per-slice table on them; volumes stay those of the whole structures.

    Parameters
    ----------
    ref, test : ndarray of bool, shape (Z, Y, X)
    spacing : (float, float, float)
        Voxel size in mm per array axis.
    tolerance_mm : float
        Tolerance of surface Dice and of the added path length.
    axis : int
        Slice axis (array axis) of the per-slice metrics and of the APL.
    """
    ref = np.moveaxis(np.asarray(ref, bool), axis, 0)
    test = np.moveaxis(np.asarray(test, bool), axis, 0)
    sp = np.asarray(spacing, float)
    sp = np.concatenate([[sp[axis]], np.delete(sp, axis)])
    box = _bbox(ref | test, 1)
    if box is None:  # both empty
        ref = test = np.zeros((1, 1, 1), bool)
        box = (slice(0, 1),) * 3
    r, t = ref[box], test[box]
    sel = None if on is None else np.asarray(on, bool)[box[0]]
    surf = metrics.surface_metrics(r, t, sp, tolerance_mm, on=sel)
    px_mm2 = float(sp[1] * sp[2])
    slices = []
    for k in range(r.shape[0]):
        rk, tk = r[k], t[k]
        if (not rk.any() and not tk.any()) or (sel is not None and not sel[k]):
            continue
        slices.append(
            SliceComparison(
                index=int(box[0].start + k),
                dice=metrics.dice(rk, tk),
                hd_mm=metrics.hausdorff(rk, tk, sp[1:]),
                area_ref_mm2=float(rk.sum()) * px_mm2,
                area_test_mm2=float(tk.sum()) * px_mm2,
            )
        )
    return StructureComparison(
        label=structure.label,
        name=structure.name,
        dice=metrics.dice(r, t) if sel is None else metrics.dice(r[sel], t[sel]),
        hd_mm=surf["hd_mm"],
        hd95_mm=surf["hd95_mm"],
        msd_mm=surf["msd_mm"],
        surface_dice=surf["surface_dice"],
        apl_mm=metrics.added_path_length(r, t, sp, tolerance_mm, axis=0, on=sel),
        volume_ref_ml=metrics.volume_ml(r, sp),
        volume_test_ml=metrics.volume_ml(t, sp),
        slices=slices,
        scored_slices=None if on is None else int(np.count_nonzero(on)),
    )


def filled_slices(drawn: np.ndarray, axis: int = 0, every: int | None = None) -> np.ndarray | None:
    """The slices a fill of ``drawn`` makes: inside its extent along ``axis``, not drawn.

    With ``every`` (the fill's ``--every``), the slices of the drawing series from the
    first drawn one are drawn too, even when empty, and are not counted.
    Returns a bool array (one per slice), or None when ``drawn`` is empty.

    Examples
    --------
    >>> d = np.zeros((7, 2, 2), bool); d[[1, 4, 5], 0, 0] = True
    >>> filled_slices(d).astype(int).tolist()
    [0, 0, 1, 1, 0, 0, 0]
    >>> d = np.zeros((8, 2, 2), bool); d[[0, 6, 7], 0, 0] = True
    >>> filled_slices(d, every=3).astype(int).tolist()  # slice 3 was drawn empty
    [0, 1, 1, 0, 1, 1, 0, 0]
    """
    present = np.moveaxis(np.asarray(drawn, bool), axis, 0).reshape(drawn.shape[axis], -1).any(axis=1)
    idx = np.flatnonzero(present)
    if not idx.size:
        return None
    on = np.zeros(present.size, bool)
    on[idx[0] : idx[-1] + 1] = True
    if every:
        on[np.arange(idx[0], idx[-1] + 1, int(every))] = False
    return on & ~present


def _scored(structures, results_of, drawn_of, where: str, every: int | None = None):
    """Compare each structure, on the slices its drawn input lacks (``drawn_of`` given)."""
    out = []
    for s in structures:
        on = None
        if drawn_of is not None:
            d = drawn_of(s)
            on = None if d is None else filled_slices(d[0], d[1], every)
            if on is None:
                log.warning("%s: structure %s is not in the drawn input; not scored", where, s.name)
                continue
            if not on.any():
                log.warning("%s: structure %s has no slice between drawn slices; not scored", where, s.name)
                continue
        out.append(results_of(s, on))
    return out


# ------------------------------------------------------------------------------ inputs
def _image_structures(
    arrays: Sequence[np.ndarray], names: Sequence[dict], labels, where: str
) -> list[Structure]:
    present: set[int] = set()
    for a in arrays:
        present.update(int(v) for v in np.unique(a) if v != 0)
    if labels is not None:
        missing = sorted(set(labels) - present)
        if missing:
            raise InputError(f"{where}: no voxel has label(s) {', '.join(map(str, missing))}")
        present = set(labels)
    out = []
    for lab in sorted(present):
        name = next((n[lab] for n in names if lab in n), f"label_{lab}")
        out.append(Structure(lab, name))
    return out


def _rtstruct_masks(path: Path, ct_dir: str | Path | None, share: int = 1, numbers: dict | None = None):
    if not ct_dir:
        raise InputError(f"{path}: an RTSTRUCT input needs --ct CT_DIR (its CT series)")
    try:
        from rotflow_cli.pipeline.convert import rtstruct_to_masks
    except ImportError as exc:
        raise InputError(f"{path}: RTSTRUCT support needs the DICOM module") from exc
    masks, geometry = rtstruct_to_masks(path, ct_dir, share=share, numbers=numbers)
    positions = np.asarray(geometry.positions, float)
    gaps = np.diff(positions)
    dz = float(np.median(gaps)) if gaps.size else 1.0
    if gaps.size and np.ptp(gaps) > 0.01 * dz:
        log.warning("%s: slices are unevenly spaced; volume metrics use the median gap %.3g mm", ct_dir, dz)
    spacing = np.array([dz, *np.asarray(geometry.spacing, float)])
    return {str(k): np.asarray(v, bool) for k, v in masks.items()}, spacing, positions


def _rtstruct_polygons(path: Path, ct_dir) -> dict[str, dict[int, list[np.ndarray]]]:
    """The contours of each ROI as drawn, in CT pixel ``(row, col)`` per slice index."""
    from rotflow_cli.io.dicom_ct import read_ct_series
    from rotflow_cli.io.rtstruct import read_rtstruct
    from rotflow_cli.pipeline.convert import roi_plane_polygons

    return roi_plane_polygons(read_rtstruct(path), read_ct_series(ct_dir))


def compare_files(
    reference: Path | str,
    test: Path | str,
    *,
    tolerance_mm: float = 2.0,
    ct: Path | str | None = None,
    resample: bool = False,
    labels: Sequence[int] | None = None,
    axis: int = 0,
    drawn: Path | str | None = None,
    every: int | None = None,
) -> Comparison:
    """Compare two label images on one grid, or two RTSTRUCTs on the CT series ``ct``.

    ``drawn`` (the input a fill started from; same kind and grid as ``reference``): score
    only the slices the fill made, per structure (see :func:`filled_slices`).

    Label images: every non-zero label of either image is a structure, named from
    ``<stem>.labels.json`` beside the reference (else the test). The two grids must
    match (size, spacing, origin, direction) unless ``resample``, which resamples TEST
    onto REFERENCE by nearest neighbour. ``ct`` (optional) is drawn under the report's
    contours. RTSTRUCTs: structures are paired by ROI name; ``ct`` is required.
    """
    reference, test = Path(reference), Path(test)
    if not (tolerance_mm >= 0 and math.isfinite(tolerance_mm)):
        raise InputError(f"--tolerance must be a non-negative number of mm, not {tolerance_mm}")
    dicom = [is_dicom(reference), is_dicom(test)]
    if any(dicom):
        if not all(dicom):
            which = test if dicom[0] else reference
            raise InputError(
                f"{which}: both inputs must be RTSTRUCTs, or both label images "
                f"({reference.name} and {test.name} are not the same kind)"
            )
        if drawn is not None and not is_dicom(Path(drawn)):
            raise InputError(f"{drawn}: --drawn must be an RTSTRUCT, like REFERENCE and TEST")
        return _compare_rtstructs(reference, test, ct, tolerance_mm=tolerance_mm, drawn=drawn, every=every)
    if drawn is not None and is_dicom(Path(drawn)):
        raise InputError(f"{drawn}: --drawn must be a label image, like REFERENCE and TEST")
    from rotflow_cli.io.grid import check_same_grid, grid_difference, read_ct_on_grid, resample_like
    from rotflow_cli.io.images import read_label_image
    from rotflow_cli.io.labelnames import read_label_names

    ref_img = read_label_image(reference)
    test_img = read_label_image(test)
    if resample:
        if grid_difference(ref_img.image, test_img.image) is not None:
            log.info("resampling %s onto the grid of %s (nearest neighbour)", test, reference)
            test_img = resample_like(test_img, ref_img)
    else:
        check_same_grid(
            ref_img, test_img,
            hint="pass --resample to resample TEST onto REFERENCE (nearest neighbour)",
        )
    structures = _image_structures(
        [ref_img.array, test_img.array], [read_label_names(reference), read_label_names(test)], labels,
        f"{reference}, {test}",
    )
    if not structures:
        raise InputError(f"{reference}, {test}: no structure (non-zero label) in either image")
    drawn_of = None
    if drawn is not None:
        drawn_img = read_label_image(drawn)
        check_same_grid(ref_img, drawn_img, hint="--drawn must be on the grid of REFERENCE")
        drawn_of = lambda s: (drawn_img.array == s.label, axis)  # noqa: E731
    results = _scored(
        structures,
        lambda s, on: compare_structure(
            s, ref_img.array == s.label, test_img.array == s.label, ref_img.spacing,
            tolerance_mm=tolerance_mm, axis=axis, on=on,
        ),
        drawn_of, str(drawn), every,
    )
    if not results:
        raise InputError(f"{drawn}: no structure has slices between its drawn slices to score")

    def mask_pair(label: int):
        return ref_img.array == label, test_img.array == label

    ct_array = read_ct_on_grid(ct, ref_img.image) if ct else None
    return Comparison(
        reference=str(reference), test=str(test), tolerance_mm=tolerance_mm, axis=axis,
        spacing=ref_img.spacing, structures=results, mask_pair=mask_pair, ct=ct_array,
    )


def _numbered(names: list[str], numbers: dict[str, int]) -> list[Structure]:
    """Structures of ROI ``names`` labelled by their ROI Numbers (the reference's first), or
    by position 1..N when those are missing or collide (a name only in TEST, say)."""
    values = [numbers.get(n) for n in names]
    if None in values or len(set(values)) != len(values):
        values = list(range(1, len(names) + 1))
    return [Structure(int(v), n) for v, n in zip(values, names)]


def _compare_rtstructs(reference: Path, test: Path, ct, *, tolerance_mm: float, drawn=None, every=None) -> Comparison:
    share = 3 if drawn is not None else 2  # sets of masks held at once
    ref_numbers: dict[str, int] = {}
    test_numbers: dict[str, int] = {}
    ref_masks, spacing, _ = _rtstruct_masks(reference, ct, share, ref_numbers)
    test_masks, spacing_t, _ = _rtstruct_masks(test, ct, share, test_numbers)
    names = list(ref_masks) + [n for n in test_masks if n not in ref_masks]
    if not names:
        raise InputError(f"{reference}, {test}: no ROI with contours in either RTSTRUCT")
    shape = next(iter((ref_masks or test_masks).values())).shape
    empty = np.zeros(shape, bool)
    structures = _numbered(names, {**test_numbers, **ref_numbers})
    for s in structures:
        if s.name not in ref_masks or s.name not in test_masks:
            log.warning("ROI %r is only in %s", s.name, reference if s.name in ref_masks else test)
    drawn_of = None
    if drawn is not None:
        drawn_masks = _rtstruct_masks(Path(drawn), ct, share)[0]
        drawn_of = lambda s: (drawn_masks[s.name], 0) if s.name in drawn_masks else None  # noqa: E731
    results = _scored(
        structures,
        lambda s, on: compare_structure(
            s, ref_masks.get(s.name, empty), test_masks.get(s.name, empty), spacing,
            tolerance_mm=tolerance_mm, axis=0, on=on,
        ),
        drawn_of, str(drawn), every,
    )
    if not results:
        raise InputError(f"{drawn}: no ROI has planes between its drawn planes to score")
    by_label = {s.label: s.name for s in structures}

    def mask_pair(label: int):
        n = by_label[label]
        return ref_masks.get(n, empty), test_masks.get(n, empty)

    ct_array = _ct_slices(ct, shape)
    return Comparison(
        reference=str(reference), test=str(test), tolerance_mm=tolerance_mm, axis=0,
        spacing=spacing, structures=results, mask_pair=mask_pair, ct=ct_array,
    )


def _ct_slices(ct_dir, shape) -> np.ndarray | None:
    """CT voxels of a series folder in the masks' ``(slice, row, col)`` order, if they fit."""
    from rotflow_cli.io.grid import read_ct_array

    try:
        arr = read_ct_array(ct_dir)
    except InputError as exc:
        log.warning("CT not drawn in the report: %s", exc)
        return None
    if arr.shape != tuple(shape):
        log.warning("CT not drawn in the report: its shape %s is not that of the masks %s", arr.shape, shape)
        return None
    return arr


# ------------------------------------------------------------------------------ check
class Severity(str, Enum):
    """How bad a finding is; ``--fail-on`` names the lowest severity that fails."""

    WARNING = "warning"
    ERROR = "error"

    @property
    def rank(self) -> int:
        return {"warning": 1, "error": 2}[self.value]


class FindingKind(str, Enum):
    SKIPPED_SLICES = "skipped_slices"
    INVALID_POLYGON = "invalid_polygon"
    TINY_FRAGMENT = "tiny_fragment"
    AREA_JUMP = "area_jump"
    CENTROID_JUMP = "centroid_jump"
    INCONSISTENT_SLICE = "inconsistent_slice"


#: Severity of each kind of finding.
SEVERITY = {
    FindingKind.SKIPPED_SLICES: Severity.WARNING,
    FindingKind.INVALID_POLYGON: Severity.ERROR,
    FindingKind.TINY_FRAGMENT: Severity.WARNING,
    FindingKind.AREA_JUMP: Severity.WARNING,
    FindingKind.CENTROID_JUMP: Severity.WARNING,
    FindingKind.INCONSISTENT_SLICE: Severity.ERROR,
}


@dataclass(frozen=True)
class CheckThresholds:
    """The thresholds of ``qa check`` (all documented in the README).

    Attributes
    ----------
    fragment_mm2 : float
        A 2-D region smaller than this on a slice that has a larger region is a fragment.
    fragment_ml : float
        A 3-D connected piece (26-connectivity) smaller than this, beside a larger one,
        is a fragment.
    area_ratio : float
        Consecutive drawn slices whose areas differ by more than this factor ...
    area_min_fraction : float
        ... while the smaller is at least this fraction of the largest slice area of the
        structure (so that the tapering ends of a structure are not flagged).
    centroid_mm : float
        Consecutive drawn slices (same number of regions) whose centroids are farther
        apart than ``max(centroid_mm, centroid_radius_factor * r_eq,
        centroid_median_factor * median shift)``, ``r_eq`` the equivalent radius of the
        smaller slice.
    inconsistency_mm, inconsistency_factor, inconsistency_ratio : float
        A drawn slice is inconsistent with its drawn neighbours (the drawn slices just
        before and after it) when the in-plane mean surface distance ``d`` between it and
        its rotational-flow prediction from them exceeds
        ``max(inconsistency_mm, pixel size, inconsistency_factor * median d)`` over the
        structure, exceeds ``inconsistency_ratio`` times the distance between the two
        neighbours themselves (a fast-changing shape is hard to predict, a mis-drawn
        slice between two similar ones is not), and is not smaller than the ``d`` of
        the slices beside it (a shifted slice spoils its neighbours' predictions by
        about half as much).
    min_predicted : int
        Fewer predictable slices than this: no interpolation-consistency check.
    """

    fragment_mm2: float = 10.0
    fragment_ml: float = 0.05
    area_ratio: float = 2.0
    area_min_fraction: float = 0.25
    centroid_mm: float = 5.0
    centroid_radius_factor: float = 0.5
    centroid_median_factor: float = 4.0
    inconsistency_mm: float = 2.0
    inconsistency_factor: float = 4.0
    inconsistency_ratio: float = 1.25
    min_predicted: int = 4


@dataclass
class Finding:
    label: int
    name: str
    kind: FindingKind
    slices: list[int]
    message: str
    value: float | None = None

    @property
    def severity(self) -> Severity:
        return SEVERITY[self.kind]

    def to_dict(self) -> dict:
        return {
            "label": self.label,
            "name": self.name,
            "kind": self.kind.value,
            "severity": self.severity.value,
            "slices": [int(k) for k in self.slices],
            "value": json_number(self.value),
            "message": self.message,
        }

    def line(self) -> str:
        return f"{self.severity.value}: {self.label} {self.name}: {self.message}"


@dataclass
class SliceScore:
    """Disagreement of one drawn slice with its prediction from its drawn neighbours."""

    index: int
    msd_mm: float
    dice: float
    neighbours: tuple[int, int]
    neighbour_msd_mm: float


@dataclass
class StructureCheck:
    label: int
    name: str
    drawn_slices: list[int]
    scores: list[SliceScore] = field(default_factory=list)
    findings: list[Finding] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {
            "label": self.label,
            "name": self.name,
            "drawn_slices": len(self.drawn_slices),
            "first_slice": self.drawn_slices[0] if self.drawn_slices else None,
            "last_slice": self.drawn_slices[-1] if self.drawn_slices else None,
            "consistency": [
                {
                    "index": s.index,
                    "msd_mm": json_number(s.msd_mm),
                    "dice": json_number(s.dice),
                    "neighbours": list(s.neighbours),
                    "neighbour_msd_mm": json_number(s.neighbour_msd_mm),
                }
                for s in self.scores
            ],
            "findings": [f.to_dict() for f in self.findings],
        }


@dataclass
class CheckResult:
    input: str
    axis: int
    structures: list[StructureCheck]

    @property
    def findings(self) -> list[Finding]:
        return [f for s in self.structures for f in s.findings]

    def count(self, severity: Severity) -> int:
        return sum(1 for f in self.findings if f.severity is severity)

    def fails(self, fail_on: Severity | str) -> bool:
        """True when a finding is at least as severe as ``fail_on``."""
        level = Severity(fail_on).rank
        return any(f.severity.rank >= level for f in self.findings)

    def to_dict(self) -> dict:
        return {
            "input": self.input,
            "slice_axis": "zyx"[self.axis],
            "errors": self.count(Severity.ERROR),
            "warnings": self.count(Severity.WARNING),
            "structures": [s.to_dict() for s in self.structures],
        }


def _runs(idx: Sequence[int]) -> str:
    """``[3, 4, 5, 9]`` -> ``"3-5, 9"``."""
    out, idx = [], list(idx)
    i = 0
    while i < len(idx):
        j = i
        while j + 1 < len(idx) and idx[j + 1] == idx[j] + 1:
            j += 1
        out.append(f"{idx[i]}" if i == j else f"{idx[i]}-{idx[j]}")
        i = j + 1
    return ", ".join(out)


def polygon_problems(polygons: Sequence[np.ndarray]) -> list[str]:
    """Why each invalid polygon is invalid (shapely), for closed ``(K, 2)`` point arrays.

    Each array is one closed contour (outer boundary) as drawn; a self-intersecting
    contour, or one with fewer than three distinct points, is a problem. A keyhole
    contour (a hole joined to the outer boundary by a zero-width channel, a standard way
    to draw holes) touches itself but encloses exactly its area once: it is not one.

    Examples
    --------
    >>> bowtie = np.array([[0, 0], [2, 2], [2, 0], [0, 2]], float)
    >>> polygon_problems([bowtie])
    ['Self-intersection[1 1]']
    >>> keyhole = np.array([[0, 0], [9, 0], [9, 9], [0, 9], [0, 5], [3, 5], [3, 6], [6, 6],
    ...                     [6, 3], [3, 3], [3, 5], [0, 5]], float)
    >>> polygon_problems([keyhole])
    []
    """
    out = []
    for pts in polygons:
        pts = np.asarray(pts, float)
        if len(np.unique(pts, axis=0)) < 3:
            out.append(f"fewer than 3 distinct points ({len(pts)} given)")
            continue
        poly = shapely.Polygon(pts)
        if not poly.is_valid and not _is_keyhole(poly, pts):
            out.append(shapely.is_valid_reason(poly))
    return out


def _winding(pts: np.ndarray, x: float, y: float) -> int:
    """Winding number of the closed polygon ``pts`` around the point ``(x, y)``."""
    x0, y0 = pts[:, 0], pts[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    cross = (x1 - x0) * (y - y0) - (x - x0) * (y1 - y0)
    up = (y0 <= y) & (y1 > y) & (cross > 0)
    down = (y0 > y) & (y1 <= y) & (cross < 0)
    return int(up.sum()) - int(down.sum())


def _is_keyhole(poly, pts: np.ndarray) -> bool:
    """An invalid ring that only touches itself (keyhole channels, holes entered where they
    touch): cut into faces where it meets itself, every face it encloses is wound once, the
    same way. A crossing (bow-tie, a twisted lobe, however small) winds a face the other
    way; a loop drawn twice winds one twice."""
    line = shapely.LineString(np.vstack([pts, pts[:1]]))
    faces = shapely.get_parts(shapely.polygonize(shapely.get_parts(shapely.node(line))))
    signs = set()
    for f in faces:
        if f.area <= 0:
            continue
        x, y = f.representative_point().coords[0]
        w = _winding(pts, x, y)
        if abs(w) > 1:
            return False
        if w:
            signs.add(w)
    return len(signs) == 1


def check_structure(
    structure: Structure,
    mask: np.ndarray,
    spacing: Sequence[float],
    *,
    axis: int = 0,
    positions: Sequence[float] | None = None,
    polygons: dict[int, list[np.ndarray]] | None = None,
    thresholds: CheckThresholds = CheckThresholds(),
) -> StructureCheck:
    """Look for drawing errors in one structure's mask.

    Parameters
    ----------
    mask : ndarray of bool, shape (Z, Y, X)
    spacing : (float, float, float)
        Voxel size (mm) per array axis.
    axis : int
        Slice axis (array axis) the structure was drawn on.
    positions : sequence of float, optional
        Slice positions (mm) along ``axis`` when they are not evenly spaced.
    polygons : dict, optional
        The contours as drawn (RTSTRUCT): slice index -> list of ``(K, 2)`` pixel
        ``(row, col)`` polygons; each is checked for self-intersection. Without them,
        the regions extracted from the mask are checked.
    """
    th = thresholds
    mask = np.moveaxis(np.asarray(mask, bool), axis, 0)
    sp = np.asarray(spacing, float)
    sp = np.concatenate([[sp[axis]], np.delete(sp, axis)])
    sp2 = sp[1:]
    px_mm2 = float(sp2[0] * sp2[1])
    pos = np.arange(mask.shape[0]) * sp[0] if positions is None else np.asarray(positions, float)
    lab, name = structure.label, structure.name
    box = _bbox(mask, _MARGIN)
    result = StructureCheck(lab, name, [])
    if box is None:
        return result
    box = (slice(0, mask.shape[0]),) + box[1:]
    m = mask[box]
    present = m.any(axis=(1, 2))
    drawn = [int(k) for k in np.flatnonzero(present)]
    result.drawn_slices = drawn
    find = result.findings

    def add(kind, slices, message, value=None):
        find.append(Finding(lab, name, kind, list(slices), message, value))

    # 1. slices skipped inside the extent
    skipped = [k for k in range(drawn[0], drawn[-1] + 1) if not present[k]]
    if skipped:
        add(FindingKind.SKIPPED_SLICES, skipped,
            f"{len(skipped)} empty slice(s) inside its extent {drawn[0]}-{drawn[-1]}: {_runs(skipped)}",
            len(skipped))

    # 2. per-slice regions: validity and fragments
    areas, centroids, nregions = {}, {}, {}
    scale = sp2[::-1]  # (x, y) = (col, row)
    frag_slices, invalid = [], []
    for k in drawn:
        regions = extract_regions(m[k])
        polys = [shapely.Polygon(r.outer * scale, [h * scale for h in r.holes]) for r in regions]
        for p in polys:
            if not p.is_valid:
                invalid.append((k, shapely.is_valid_reason(p)))
        rareas = np.array([p.area for p in polys]) if polys else np.zeros(0)
        if rareas.size > 1 and np.any(rareas[rareas < rareas.max()] < th.fragment_mm2):
            frag_slices.append(k)
        areas[k] = float(m[k].sum()) * px_mm2
        rr, cc = np.nonzero(m[k])
        centroids[k] = np.array([rr.mean() * sp2[0], cc.mean() * sp2[1]])
        nregions[k] = len(regions)
    if polygons is not None:
        invalid = [
            (k, why) for k in sorted(polygons)
            for why in polygon_problems([np.asarray(p, float) * sp2 for p in polygons[k]])
        ]
    for k, why in invalid:
        add(FindingKind.INVALID_POLYGON, [k], f"slice {k}: invalid polygon ({why})")
    if frag_slices:
        add(FindingKind.TINY_FRAGMENT, frag_slices,
            f"region(s) under {th.fragment_mm2:g} mm² beside a larger one on slice(s) {_runs(frag_slices)}")
    lab3, n3 = ndimage.label(m, structure=np.ones((3, 3, 3), bool))
    if n3 > 1:
        vols = ndimage.sum_labels(np.ones(m.shape), lab3, index=np.arange(1, n3 + 1))
        vols_ml = vols * float(np.prod(sp)) / 1000.0
        small = np.flatnonzero(vols_ml < th.fragment_ml)
        if small.size and vols_ml.max() >= th.fragment_ml:
            ks = sorted({int(k) for c in small for k in np.flatnonzero((lab3 == c + 1).any(axis=(1, 2)))})
            add(FindingKind.TINY_FRAGMENT, ks,
                f"{small.size} separate piece(s) under {th.fragment_ml:g} ml on slice(s) {_runs(ks)}",
                float(vols_ml[small].sum()))

    # 3. abrupt changes between consecutive drawn slices
    max_area = max(areas.values())
    shifts = {}
    for a, b in zip(drawn, drawn[1:]):
        shifts[(a, b)] = float(np.linalg.norm(centroids[b] - centroids[a]))
    med_shift = float(np.median(list(shifts.values()))) if shifts else 0.0
    for a, b in zip(drawn, drawn[1:]):
        lo, hi = sorted((areas[a], areas[b]))
        if hi > th.area_ratio * lo and lo >= th.area_min_fraction * max_area:
            add(FindingKind.AREA_JUMP, [a, b],
                f"area changes {areas[a]:.0f} -> {areas[b]:.0f} mm² from slice {a} to {b}",
                hi / lo)
        if nregions[a] == nregions[b]:
            r_eq = math.sqrt(lo / math.pi)
            limit = max(th.centroid_mm, th.centroid_radius_factor * r_eq,
                        th.centroid_median_factor * med_shift)
            if shifts[(a, b)] > limit:
                add(FindingKind.CENTROID_JUMP, [a, b],
                    f"centroid moves {shifts[(a, b)]:.1f} mm from slice {a} to {b} "
                    f"(limit {limit:.1f} mm)", shifts[(a, b)])

    # 4. interpolation consistency: predict each drawn slice from its drawn neighbours
    result.scores = _consistency(m, drawn, pos, sp2, th, add)
    return result


def _consistency(m, drawn, pos, sp2, th: CheckThresholds, add) -> list[SliceScore]:
    """Predict every inner drawn slice from the drawn slices before and after it."""
    if len(drawn) < th.min_predicted + 2:
        return []
    scores = []
    for prev, k, nxt in zip(drawn, drawn[1:], drawn[2:]):
        t = (pos[k] - pos[prev]) / (pos[nxt] - pos[prev])
        pred = interpolate_pair(m[prev], m[nxt], [float(t)], spacing=sp2)[0]
        scores.append(
            SliceScore(
                index=k,
                msd_mm=metrics.mean_surface_distance(pred, m[k], sp2),
                dice=metrics.dice(pred, m[k]),
                neighbours=(prev, nxt),
                neighbour_msd_mm=metrics.mean_surface_distance(m[prev], m[nxt], sp2),
            )
        )
    vals = np.array([s.msd_mm for s in scores])
    vals = np.where(np.isfinite(vals), vals, 1e6)
    med = float(np.median(vals))
    limit = max(th.inconsistency_mm, float(np.max(sp2)), th.inconsistency_factor * med)
    for i, s in enumerate(scores):
        local_max = all(vals[i] >= vals[j] for j in (i - 1, i + 1) if 0 <= j < len(vals))
        if vals[i] > limit and local_max and s.msd_mm > th.inconsistency_ratio * s.neighbour_msd_mm:
            add(FindingKind.INCONSISTENT_SLICE, [s.index],
                f"slice {s.index} disagrees with its rotational-flow prediction from slices "
                f"{s.neighbours[0]} and {s.neighbours[1]}: mean surface distance {s.msd_mm:.1f} mm "
                f"(limit {limit:.1f} mm; the two neighbours differ by {s.neighbour_msd_mm:.1f} mm), "
                f"Dice {s.dice:.2f}", s.msd_mm)
    return scores


def check_files(
    input: Path | str,
    *,
    ct: Path | str | None = None,
    labels: Sequence[int] | None = None,
    axis: int = 0,
    thresholds: CheckThresholds = CheckThresholds(),
) -> CheckResult:
    """``qa check`` on a label image (every label, or ``labels``) or an RTSTRUCT with its CT."""
    path = Path(input)
    if is_dicom(path):
        numbers: dict[str, int] = {}
        masks, spacing, positions = _rtstruct_masks(path, ct, numbers=numbers)
        drawn = _rtstruct_polygons(path, ct)
        structures = _numbered(list(masks), numbers)
        checks = [
            check_structure(s, masks[s.name], spacing, axis=0, positions=positions,
                            polygons=drawn.get(s.name), thresholds=thresholds)
            for s in structures
        ]
        return CheckResult(str(path), 0, checks)
    if ct:
        raise InputError(f"{path}: --ct applies to an RTSTRUCT input, not a label image")
    from rotflow_cli.io.images import read_label_image
    from rotflow_cli.io.labelnames import read_label_names

    img = read_label_image(path)
    structures = _image_structures([img.array], [read_label_names(path)], labels, str(path))
    if not structures:
        raise InputError(f"{path}: no structure (non-zero label) in the image")
    checks = [
        check_structure(s, img.array == s.label, img.spacing, axis=axis, thresholds=thresholds)
        for s in structures
    ]
    return CheckResult(str(path), axis, checks)
