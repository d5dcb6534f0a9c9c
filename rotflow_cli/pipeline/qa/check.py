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
from rotflow_cli.geometry.stack import interpolate_pair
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


class Severity(str, Enum):
    """How bad a finding is; ``--fail-on`` names the lowest severity that fails."""

    WARNING = "warning"
    ERROR = "error"

    @property
    def rank(self) -> int:
        return {"warning": 1, "error": 2}[self.value]


class FindingKind(str, Enum):
    SKIPPED_SLICES = "skipped_slices"
    GAP = "gap"
    ISOLATED_PIECE = "isolated_piece"
    INVALID_POLYGON = "invalid_polygon"
    TINY_FRAGMENT = "tiny_fragment"
    AREA_JUMP = "area_jump"
    CENTROID_JUMP = "centroid_jump"
    INCONSISTENT_SLICE = "inconsistent_slice"
    DUPLICATE_SLICE = "duplicate_slice"


#: Severity of each kind of finding.
SEVERITY = {
    FindingKind.SKIPPED_SLICES: Severity.WARNING,
    FindingKind.GAP: Severity.ERROR,
    FindingKind.ISOLATED_PIECE: Severity.ERROR,
    FindingKind.INVALID_POLYGON: Severity.ERROR,
    FindingKind.TINY_FRAGMENT: Severity.WARNING,
    FindingKind.AREA_JUMP: Severity.WARNING,
    FindingKind.CENTROID_JUMP: Severity.WARNING,
    FindingKind.INCONSISTENT_SLICE: Severity.ERROR,
    FindingKind.DUPLICATE_SLICE: Severity.ERROR,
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
    gap_overlap : float
        A single empty slice inside the extent is an error, a gap, when the slices on
        either side overlap by at least this fraction of the smaller one (the structure
        goes on through it: a slice left out); other empty slices are a warning
        (separate parts, as vertebrae; several empty slices in a row, as a disc).
    isolated_px, isolated_mm2 : float
        A region (at least ``isolated_mm2``) of an inner drawn slice with nothing of the
        structure within this many pixels on the drawn slices before and after it is an
        isolated piece (an error): a stray blob, a slice drawn on the wrong structure.
    inconsistency_px, inconsistency_mm, inconsistency_z, inconsistency_ratio : float
        Each inner drawn slice is predicted from the drawn slices before and after it
        (rotational flows); ``d`` is the in-plane mean surface distance between the slice
        and its prediction, ``n`` the distance between the two neighbours themselves. A
        slice is inconsistent when ``d`` exceeds ``max(floor, median + inconsistency_z *
        1.4826 MAD)`` of ``d`` over the structure's own slices (a robust z-score: the
        limit adapts to how much that structure's slices normally disagree) and
        ``d - inconsistency_ratio * n`` exceeds the floor too (a shape that really
        changes fast is hard to predict, a mis-drawn slice between two that agree is
        not); ``floor = max(inconsistency_px * pixel, inconsistency_mm)``. Or ...
    radius_px, radius_mm, radius_z : float
        ... when its size excess ``|r - ((1 - t) r_prev + t r_next)|`` (``r`` the
        equivalent radius ``sqrt(area / pi)``, ``t`` the slice's position between its
        neighbours, so a slice drawn 5 mm too wide has an excess of about 5 mm) exceeds ``max(radius_px * pixel, radius_mm, median +
        radius_z * 1.4826 MAD)`` and, less ``inconsistency_ratio`` times the neighbours'
        own difference of ``r``, that floor. Either way, only the worst of a slice and its two
        neighbours is flagged (a mis-drawn slice spoils its neighbours' predictions too).
    min_predicted : int
        Fewer predictable slices than this: no interpolation-consistency check.
    duplicate_px : int
        Consecutive drawn slices with identical masks of at least this many voxels are a
        duplicate (an error: a contour copied onto its neighbour) when they are the
        structure's only run of identical slices (a structure with several, as one
        resampled along its slice axis, repeats slices by construction). Smaller masks
        coincide by chance. Likewise a drawn slice identical to one 2-4 drawn slices away, at
        least 10 % of its voxels differing on the slice after it, when that is the only
        such pair: a contour copied from another slice.
    """

    fragment_mm2: float = 10.0
    fragment_ml: float = 0.05
    area_ratio: float = 2.0
    area_min_fraction: float = 0.25
    centroid_mm: float = 5.0
    centroid_radius_factor: float = 0.5
    centroid_median_factor: float = 4.0
    gap_overlap: float = 0.25
    isolated_px: float = 1.0
    isolated_mm2: float = 25.0
    inconsistency_px: float = 0.3
    inconsistency_mm: float = 1.0
    inconsistency_z: float = 3.0
    inconsistency_ratio: float = 1.5
    radius_px: float = 0.5
    radius_mm: float = 1.0
    radius_z: float = 3.0
    min_predicted: int = 4
    duplicate_px: int = 30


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
    area_mm2: float = 0.0
    predicted_area_mm2: float = 0.0
    radius_excess: float = 0.0
    neighbour_radius_mm: float = 0.0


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
                    "area_mm2": json_number(s.area_mm2),
                    "predicted_area_mm2": json_number(s.predicted_area_mm2),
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


def _consecutive_runs(idx: Sequence[int], step: int = 1) -> list[list[int]]:
    """``[3, 4, 9]`` -> ``[[3, 4], [9]]`` (``step``: members of one run are that far apart)."""
    runs: list[list[int]] = []
    for k in idx:
        if runs and k - runs[-1][-1] == step:
            runs[-1].append(k)
        else:
            runs.append([k])
    return runs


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

    # 1. slices skipped inside the extent (with --every, those of the drawing series only):
    # a gap where the structure goes on through it, else separate parts
    first, last = with_voxels[0], with_voxels[-1]
    skipped = [k for k in range(first, last + 1) if not present[k]]
    if every:
        series = set(range(drawn[0], last + 1, int(every)))
        skipped = [k for k in skipped if k in series]
    gaps, parts = [], []
    for run in _consecutive_runs(skipped, every or 1):
        before = max(k for k in with_voxels if k < run[0])
        after = min(k for k in with_voxels if k > run[-1])
        a_, b_ = m[before], m[after]
        overlap = float((a_ & b_).sum()) / max(1.0, float(min(a_.sum(), b_.sum())))
        left_out = len(run) == 1 and overlap >= th.gap_overlap
        (gaps if left_out else parts).append((run, before, after, overlap))
    for run, before, after, overlap in gaps:
        add(FindingKind.GAP, run,
            f"{len(run)} empty slice(s) where the structure goes on ({at.one(before)} and "
            f"{at.one(after)} overlap by {overlap:.0%}): {at.many(run)}", len(run))
    # empty slices between separate parts: no slice is predicted or judged across them
    breaks = np.array(sorted(k for run, *_ in parts for k in run), int)

    def across(a: int, b: int) -> bool:
        return bool(np.any((breaks > a) & (breaks < b)))

    if parts:
        ks = [k for run, *_ in parts for k in run]
        what = f"slice(s) of the every-{every} series" if every else "slice(s)"
        add(FindingKind.SKIPPED_SLICES, ks,
            f"{len(ks)} empty {what} inside its extent ({at.one(first)} to {at.one(last)}) "
            f"between parts that do not overlap: {at.many(ks)}", len(ks))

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

    # 2b. pieces of an inner drawn slice with nothing near them on the slices before and after
    grow = max(0, int(round(th.isolated_px)))
    for prev, k, nxt in zip(drawn, drawn[1:], drawn[2:]):
        if across(prev, nxt):
            continue
        near = m[prev] | m[nxt]
        if grow:
            near = ndimage.binary_dilation(near, np.ones((3, 3), bool), iterations=grow)
        lab2, n2 = ndimage.label(m[k], structure=np.ones((3, 3), bool))
        if n2 == 0:
            continue
        hit = ndimage.maximum(near, lab2, index=np.arange(1, n2 + 1))
        size = ndimage.sum_labels(m[k], lab2, index=np.arange(1, n2 + 1)) * px_mm2
        alone = [i for i in range(n2) if not hit[i] and size[i] >= th.isolated_mm2]
        if alone:
            add(FindingKind.ISOLATED_PIECE, [k],
                f"{at.one(k)}: {len(alone)} region(s) ({', '.join(f'{size[i]:.0f}' for i in alone)} mm²) "
                f"with nothing of the structure near them on {at.one(prev)} or {at.one(nxt)}",
                float(sum(size[i] for i in alone)))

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

    # 3b. a contour copied onto the next drawn slice: the structure's only run of identical ones
    same = [i for i, (a, b) in enumerate(zip(drawn, drawn[1:])) if not across(a, b)
            and m[a].sum() >= th.duplicate_px and np.array_equal(m[a], m[b])]
    runs = _consecutive_runs(same)
    ks = drawn[runs[0][0]: runs[0][-1] + 2] if len(runs) == 1 else []
    # a copy makes two identical slices (three beside one already so); a structure whose
    # slices are all, or mostly, one shape (a prism, a bolus) was drawn so: not a copy
    if ks and len(ks) <= 3 and len(drawn) - len(ks) >= 2:
        add(FindingKind.DUPLICATE_SLICE, ks,
            f"{at.many(ks)} are identical ({areas[ks[0]]:.0f} mm²), the structure's only "
            f"identical consecutive slices: a contour copied onto its neighbour?", len(ks))
    # ... or onto a slice 2-4 drawn slices away, the slice after it unlike it (10 % of its voxels
    # differ): the only such pair
    far = [(a, c) for i, a in enumerate(drawn) if m[a].sum() >= th.duplicate_px
           and (m[a] ^ m[drawn[min(i + 1, len(drawn) - 1)]]).sum() >= 0.1 * m[a].sum()
           for c in drawn[i + 2: i + 5] if not across(a, c) and np.array_equal(m[a], m[c])]
    if len(far) == 1:
        a, c = far[0]
        add(FindingKind.DUPLICATE_SLICE, [a, c],
            f"{at.one(a)} and {at.one(c)} are identical ({areas[a]:.0f} mm²) while the slices "
            f"between differ: a contour copied from another slice?", 2)

    # 4. interpolation consistency: predict each drawn slice from its drawn neighbours
    result.scores = _consistency(m, drawn, pos, sp2, th, add, at, across)
    # one slice, one error: an isolated piece explains its slice's disagreement with the prediction
    isolated = {f.slices[0] for f in find if f.kind is FindingKind.ISOLATED_PIECE}
    result.findings = [f for f in find
                       if not (f.kind is FindingKind.INCONSISTENT_SLICE and f.slices[0] in isolated)]
    return result


def _robust_limit(values: np.ndarray, z: float, floor: float) -> float:
    """``max(floor, median + z * 1.4826 * MAD)`` of the finite ``values``."""
    v = values[np.isfinite(values)]
    if v.size == 0:
        return floor
    med = float(np.median(v))
    return max(floor, med + z * 1.4826 * float(np.median(np.abs(v - med))))


def _consistency(m, drawn, pos, sp2, th: CheckThresholds, add, at: SliceNames,
                 across=lambda a, b: False) -> list[SliceScore]:
    """Predict every inner drawn slice from the drawn slices before and after it (not across
    the empty slices between separate parts: ``across(a, b)``)."""
    if len(drawn) < th.min_predicted + 2:
        return []
    px_mm2 = float(sp2[0] * sp2[1])
    scores = []
    for prev, k, nxt in zip(drawn, drawn[1:], drawn[2:]):
        if across(prev, nxt):
            continue
        t = float((pos[k] - pos[prev]) / (pos[nxt] - pos[prev]))
        pred = interpolate_pair(m[prev], m[nxt], [t], spacing=sp2)[0]
        if not pred.any():  # the flows found no way between them: the nearer neighbour
            pred = m[prev] if t <= 0.5 else m[nxt]
        area = [float(x.sum()) * px_mm2 for x in (m[k], pred, m[prev], m[nxt])]
        r = [math.sqrt(a / math.pi) for a in area]
        area[1] = math.pi * ((1 - t) * r[2] + t * r[3]) ** 2  # what the neighbours' sizes predict
        scores.append(
            SliceScore(
                index=k,
                msd_mm=metrics.mean_surface_distance(pred, m[k], sp2),
                dice=metrics.dice(pred, m[k]),
                neighbours=(prev, nxt),
                neighbour_msd_mm=metrics.mean_surface_distance(m[prev], m[nxt], sp2),
                area_mm2=area[0],
                predicted_area_mm2=area[1],
                radius_excess=abs(r[0] - ((1 - t) * r[2] + t * r[3])),
                neighbour_radius_mm=abs(r[2] - r[3]),
            )
        )
    floor_d = max(th.inconsistency_px * float(np.max(sp2)), th.inconsistency_mm)
    floor_r = max(th.radius_px * float(np.max(sp2)), th.radius_mm)
    d = np.array([s.msd_mm for s in scores])
    dr = np.array([s.radius_excess for s in scores])
    lim_d = _robust_limit(d, th.inconsistency_z, floor_d)
    lim_r = _robust_limit(dr, th.radius_z, floor_r)
    excess = d - th.inconsistency_ratio * np.array([s.neighbour_msd_mm for s in scores])  # > floor
    # how far past its limit each slice is (> 1: flagged), on the worse of the two terms
    excess_r = dr - th.inconsistency_ratio * np.array([s.neighbour_radius_mm for s in scores])
    badness = np.maximum(np.minimum(d / lim_d, excess / floor_d), np.minimum(dr / lim_r, excess_r / floor_r))
    for i, s in enumerate(scores):
        local_max = all(badness[i] >= badness[j] for j in (i - 1, i + 1) if 0 <= j < len(badness))
        if badness[i] > 1.0 and local_max:
            why = []
            if d[i] > lim_d and excess[i] > floor_d:
                why.append(f"mean surface distance {s.msd_mm:.1f} mm (limit {lim_d:.1f} mm; the two "
                           f"neighbours differ by {s.neighbour_msd_mm:.1f} mm)")
            if dr[i] > lim_r and excess_r[i] > floor_r:
                r = s.area_mm2 / s.predicted_area_mm2
                why.append(f"area {s.area_mm2:.0f} mm², {max(r, 1 / r):.2f}x "
                           f"{'larger' if r > 1 else 'smaller'} than its neighbours' "
                           f"({s.predicted_area_mm2:.0f} mm²; equivalent radius {dr[i]:.1f} mm off, "
                           f"limit {lim_r:.1f} mm)")
            add(FindingKind.INCONSISTENT_SLICE, [s.index],
                f"{at.one(s.index)} disagrees with its rotational-flow prediction from "
                f"{at.one(s.neighbours[0])} and {at.one(s.neighbours[1])}: {'; '.join(why)}; "
                f"Dice {s.dice:.2f}", s.msd_mm)
    return scores


def _tick(items, progress):
    """``items``, calling ``progress(done, total)`` before each and after the last."""
    items = list(items)
    for i, x in enumerate(items):
        if progress:
            progress(i, len(items))
        yield x
    if progress:
        progress(len(items), len(items))


def check_files(
    input: Path | str,
    *,
    ct: Path | str | None = None,
    labels: Sequence[int] | None = None,
    axis: int | None = 0,
    thresholds: CheckThresholds = CheckThresholds(),
    every: int | None = None,
    progress: Callable[[int, int], None] | None = None,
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
                for s in _tick(structures, progress)
            ]
            return CheckResult(str(path), 0, checks)
        from rotflow_cli.io.dicom_ct import read_ct_series
        from rotflow_cli.io.rtstruct import read_rtstruct
        from rotflow_cli.pipeline.rtstruct.convert import roi_plane_polygons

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
            for s in _tick(structures, progress)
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
        for s in _tick(structures, progress)
    ]
    return CheckResult(str(path), axis, checks)
