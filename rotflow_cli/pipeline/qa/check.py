"""``qa check``: drawing errors in one segmentation, structure by structure.

Skipped slices, invalid polygons, tiny fragments, abrupt changes between drawn slices,
and drawn slices that disagree with their rotational-flow prediction from their drawn
neighbours. File handling is in :func:`check_files`; everything else works on arrays.
"""

from __future__ import annotations

import math
import re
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
from rotflow_cli.pipeline.qa.polygons import polygon_problems
from rotflow_cli.pipeline.qa.structures import (
    Structure,
    _bbox,
    _dicom_masks,
    _image_structures,
    _numbered,
    json_number,
    qa_grid,
    select_dicom,
)

__all__ = [
    "Severity",
    "FindingKind",
    "SEVERITY",
    "Finding",
    "CheckThresholds",
    "SliceScore",
    "StructureCheck",
    "SliceNames",
    "CheckResult",
    "check_structure",
    "check_files",
]

#: In-plane margin (pixels) kept around a structure when slices are cropped for QA.
_MARGIN = 8

#: The consistency check's thresholds were set on the surface-voxel MSD of slices, so it
#: keeps that model (``qa compare`` defaults to surfels).
_VOXELS = metrics.Surface.VOXELS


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
    """The thresholds of ``qa check`` (all documented in docs/qa.md).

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


@dataclass
class SliceNames:
    """How findings name slices: array indices (label images), or for an RTSTRUCT the plane
    positions in mm along the slice normal, the CT's Instance Numbers and patient mm.

    Attributes
    ----------
    positions : ndarray of shape (Z,), optional
        Plane position (mm) of each slice; None: name slices by index.
    instances : sequence, optional
        The CT's Instance Number of each slice (None where it has none).
    to_patient : callable, optional
        ``to_patient(k, rc)``: pixel ``(row, col)`` on slice ``k`` -> patient ``(x, y, z)`` mm.
    """

    positions: np.ndarray | None = None
    instances: Sequence | None = None
    to_patient: Callable[[int, np.ndarray], np.ndarray] | None = None

    def _ct(self, ks: Sequence[int]) -> str:
        nums = [self.instances[k] for k in ks] if self.instances is not None else []
        if not nums or any(n is None for n in nums):
            return ""
        return f" (CT image{'s' if len(nums) > 1 else ''} {_runs(sorted(nums))})"

    def one(self, k: int) -> str:
        if self.positions is None:
            return f"slice {k}"
        return f"plane {self.positions[k]:.2f} mm{self._ct([k])}"

    def many(self, ks: Sequence[int]) -> str:
        ks = list(ks)
        if self.positions is None:
            return f"slice(s) {_runs(ks)}"
        shown = ", ".join(f"{self.positions[k]:.2f}" for k in ks[:8]) + (" ..." if len(ks) > 8 else "")
        return f"plane(s) at {shown} mm{self._ct(ks)}"

    def reason(self, k: int, why: str, sp2) -> str:
        """Shapely's reason with its in-plane point ``[row_mm col_mm]`` in patient mm."""
        if self.to_patient is None:
            return why

        def repl(m):
            rc = np.array([[float(m.group(1)) / sp2[0], float(m.group(2)) / sp2[1]]])
            x, y, z = self.to_patient(k, rc)[0]
            return f" at ({x:.1f}, {y:.1f}, {z:.1f}) mm"

        return re.sub(r"\[(\S+) (\S+)\]", repl, why)


def check_structure(
    structure: Structure,
    mask: np.ndarray,
    spacing: Sequence[float],
    *,
    axis: int = 0,
    positions: Sequence[float] | None = None,
    polygons: dict[int, list[np.ndarray]] | None = None,
    thresholds: CheckThresholds = CheckThresholds(),
    drawn_slices: Sequence[int] | None = None,
    every: int | None = None,
    names: SliceNames | None = None,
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
    drawn_slices : sequence of int, optional
        The slices that were drawn (an RTSTRUCT filled by rotflow: those with a drawn
        contour); the others with voxels were filled. Only drawn slices are checked for
        fragments, jumps and interpolation consistency (a filled slice is predicted from
        them already), and a 3-D piece on filled slices alone is not a fragment.
        Default: every slice with voxels.
    every : int, optional
        The structure was drawn on every ``every``-th slice from its first: the empty
        slices between are intended, not skipped; an empty slice of that series is.
    names : SliceNames, optional
        How the findings name slices (default: by index).
    """
    th = thresholds
    at = names or SliceNames()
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
    with_voxels = [int(k) for k in np.flatnonzero(present)]
    drawn = with_voxels
    if drawn_slices is not None:
        drawn = sorted(set(with_voxels) & {int(k) for k in drawn_slices}) or with_voxels
    result.drawn_slices = drawn
    find = result.findings

    def add(kind, slices, message, value=None):
        find.append(Finding(lab, name, kind, list(slices), message, value))

    # 1. slices skipped inside the extent (with --every, those of the drawing series only)
    first, last = with_voxels[0], with_voxels[-1]
    skipped = [k for k in range(first, last + 1) if not present[k]]
    if every:
        series = set(range(drawn[0], last + 1, int(every)))
        skipped = [k for k in skipped if k in series]
    if skipped:
        what = f"slice(s) of the every-{every} series" if every else "slice(s)"
        add(FindingKind.SKIPPED_SLICES, skipped,
            f"{len(skipped)} empty {what} inside its extent ({at.one(first)} to {at.one(last)}): "
            f"{at.many(skipped)}", len(skipped))

    # 2. per-slice regions of the drawn slices: validity and fragments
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
            (k, at.reason(k, why, sp2)) for k in sorted(polygons)
            for why in polygon_problems([np.asarray(p, float) * sp2 for p in polygons[k]])
        ]
    for k, why in invalid:
        add(FindingKind.INVALID_POLYGON, [k], f"{at.one(k)}: invalid polygon ({why})")
    if frag_slices:
        add(FindingKind.TINY_FRAGMENT, frag_slices,
            f"region(s) under {th.fragment_mm2:g} mm² beside a larger one on {at.many(frag_slices)}")
    lab3, n3 = ndimage.label(m, structure=np.ones((3, 3, 3), bool))
    if n3 > 1:
        vols = ndimage.sum_labels(np.ones(m.shape), lab3, index=np.arange(1, n3 + 1))
        vols_ml = vols * float(np.prod(sp)) / 1000.0
        on_slices = [np.flatnonzero((lab3 == c + 1).any(axis=(1, 2))) for c in range(n3)]
        drawn_set = set(drawn)
        small = [c for c in np.flatnonzero(vols_ml < th.fragment_ml)
                 if drawn_set.intersection(int(k) for k in on_slices[c])]  # not on filled slices alone
        if small and vols_ml.max() >= th.fragment_ml:
            ks = sorted({int(k) for c in small for k in on_slices[c]})
            add(FindingKind.TINY_FRAGMENT, ks,
                f"{len(small)} separate piece(s) under {th.fragment_ml:g} ml on {at.many(ks)}",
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
                f"area changes {areas[a]:.0f} -> {areas[b]:.0f} mm² from {at.one(a)} to {at.one(b)}",
                hi / lo)
        if nregions[a] == nregions[b]:
            r_eq = math.sqrt(lo / math.pi)
            limit = max(th.centroid_mm, th.centroid_radius_factor * r_eq,
                        th.centroid_median_factor * med_shift)
            if shifts[(a, b)] > limit:
                add(FindingKind.CENTROID_JUMP, [a, b],
                    f"centroid moves {shifts[(a, b)]:.1f} mm from {at.one(a)} to {at.one(b)} "
                    f"(limit {limit:.1f} mm)", shifts[(a, b)])

    # 4. interpolation consistency: predict each drawn slice from its drawn neighbours
    result.scores = _consistency(m, drawn, pos, sp2, th, add, at)
    return result


def _consistency(m, drawn, pos, sp2, th: CheckThresholds, add, at: SliceNames) -> list[SliceScore]:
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
            far = (f"mean surface distance {s.msd_mm:.1f} mm" if math.isfinite(s.msd_mm)
                   else "the prediction is empty")
            add(FindingKind.INCONSISTENT_SLICE, [s.index],
                f"{at.one(s.index)} disagrees with its rotational-flow prediction from "
                f"{at.one(s.neighbours[0])} and {at.one(s.neighbours[1])}: {far} "
                f"(limit {limit:.1f} mm; the two neighbours differ by {s.neighbour_msd_mm:.1f} mm), "
                f"Dice {s.dice:.2f}", s.msd_mm)
    return scores


def check_files(
    input: Path | str,
    *,
    ct: Path | str | None = None,
    labels: Sequence[int] | None = None,
    axis: int | None = 0,
    thresholds: CheckThresholds = CheckThresholds(),
    every: int | None = None,
    spacing: float | None = None,
) -> CheckResult:
    """``qa check`` on a label image (every label, or ``labels``), an RTSTRUCT with its CT, or a SEG.

    An RTSTRUCT's findings name planes by their position (mm) and the CT's Instance
    Numbers, polygon problems by patient mm; contours rotflow fill generated are not
    drawn slices (see :func:`check_structure`). A SEG is checked on the regions of its
    masks, every non-empty frame a drawn slice. ``every``: drawn on every K-th slice
    (plane of the CT), so the slices between are not skipped ones. ``axis=None`` (``--axis
    auto``): a label image's slice axis by the rule of ``fill``
    (:func:`~rotflow_cli.pipeline.axis.choose_axis`); DICOM inputs use their planes.
    ``labels``: numbers and names (:class:`~rotflow_cli.structures.model.Selection`); what
    is not selected is not read nor checked. An RTSTRUCT without ``ct`` is checked on the
    planes its contours lie on (:func:`~rotflow_cli.pipeline.qa.structures.qa_grid`;
    ``spacing``: the plane spacing where the planes cannot tell it).
    """
    path = Path(input)
    if is_dicom(path):
        from rotflow_cli.io.seg import is_seg

        numbers: dict[str, int] = {}
        only = select_dicom([path], labels)  # what is not selected is not read nor checked
        grid = qa_grid([path], ct, spacing=spacing)  # the CT, or the contours' planes
        masks, spacing, positions = _dicom_masks(path, grid, numbers=numbers, only=only)
        if is_seg(path):
            structures = _numbered(list(masks), numbers)
            checks = [
                check_structure(s, masks[s.name], spacing, axis=0, positions=positions,
                                thresholds=thresholds, every=every,
                                names=SliceNames(np.asarray(positions, float)))
                for s in structures
            ]
            return CheckResult(str(path), 0, checks)
        from rotflow_cli.io.dicom_ct import read_ct_series
        from rotflow_cli.io.rtstruct import read_rtstruct
        from rotflow_cli.pipeline.convert import roi_plane_polygons

        geometry = read_ct_series(ct) if ct else grid
        drawn_planes: dict[str, set[int]] = {}
        rs = read_rtstruct(path)
        drawn = roi_plane_polygons(rs, geometry, drawn=drawn_planes,
                                   rois=None if only is None else [r.name for r in rs.rois if r.name in only])
        names = SliceNames(np.asarray(positions, float), geometry.instance_numbers,
                           lambda k, rc: geometry.index_to_patient(rc, k))
        structures = _numbered(list(masks), numbers)
        checks = [
            check_structure(s, masks[s.name], spacing, axis=0, positions=positions,
                            polygons={k: p for k, p in drawn.get(s.name, {}).items() if k in drawn_planes.get(s.name, ())},
                            thresholds=thresholds, drawn_slices=sorted(drawn_planes.get(s.name, ())),
                            every=every, names=names)
            for s in structures
        ]
        return CheckResult(str(path), 0, checks)
    if ct:
        raise InputError(f"{path}: --ct applies to an RTSTRUCT input, not a label image")
    from rotflow_cli.io.images import read_label_image
    from rotflow_cli.io.labelnames import read_label_names

    img = read_label_image(path)
    structures = _image_structures([img.array], [read_label_names(path)], labels, str(path))
    if axis is None:  # --axis auto: the rule of fill
        from rotflow_cli.pipeline.axis import choose_axis

        axis = choose_axis(img.array, img.spacing, [s.label for s in structures]).axis
    if not structures:
        raise InputError(f"{path}: no structure (non-zero label) in the image")
    checks = [
        check_structure(s, img.array == s.label, img.spacing, axis=axis, thresholds=thresholds, every=every)
        for s in structures
    ]
    return CheckResult(str(path), axis, checks)
