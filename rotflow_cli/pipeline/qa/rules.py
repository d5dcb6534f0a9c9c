"""The slice-by-slice rules of ``qa check``: empty slices inside a structure's extent,
invalid polygons and fragments, pieces with nothing near them on the slices before and
after, abrupt changes of area or centroid between consecutive drawn slices, and drawn slices
displaced from where their neighbours put them.

Each rule reads one structure's :class:`StructureSlices` and adds its findings there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import shapely
from scipy import ndimage

from rotflow_cli.geometry.contours import extract_regions
from rotflow_cli.pipeline.qa.findings import (
    Finding,
    FindingKind,
    Severity,
    SliceNames,
    _consecutive_runs,
)
from rotflow_cli.pipeline.qa.polygons import polygon_problems
from rotflow_cli.pipeline.qa.thresholds import CheckThresholds


@dataclass
class StructureSlices:
    """One structure as the rules see it: its mask cropped around it, slices first.

    Attributes
    ----------
    m : ndarray of bool, shape (Z, Y, X)
    drawn : list of int
        The drawn slices (with voxels).
    with_voxels : list of int
        Every slice with voxels (drawn or filled).
    sp : ndarray of shape (3,)
        Voxel size (mm): slice spacing, then in-plane (row, col).
    pos : ndarray of shape (Z,)
        Slice positions (mm).
    breaks : ndarray of int
        The empty slices between separate parts (set by :func:`empty_slices`): no slice is
        predicted or judged across them.
    repeats : frozenset of int
        The slices ``z`` that the image's structures mostly repeat on ``z + 1`` (a segmentation
        resampled along its slice axis; :func:`~rotflow_cli.pipeline.qa.duplicates.repeated_pairs`).
    cover : ndarray of int, shape (Z, Y, X), or None
        How many of the image's structures cover each voxel, this one included, cropped as ``m``
        (structures as separate masks: an RTSTRUCT's ROIs, a SEG's segments); None when not known.
    """

    label: int
    name: str
    m: np.ndarray
    drawn: list[int]
    with_voxels: list[int]
    sp: np.ndarray
    pos: np.ndarray
    th: CheckThresholds
    at: SliceNames
    findings: list[Finding] = field(default_factory=list)
    breaks: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    areas: dict[int, float] = field(default_factory=dict)
    repeats: frozenset[int] = frozenset()
    cover: np.ndarray | None = None

    @property
    def sp2(self) -> np.ndarray:
        return self.sp[1:]

    @property
    def px_mm2(self) -> float:
        return float(self.sp[1] * self.sp[2])

    def add(self, kind: FindingKind, slices, message: str, value: float | None = None,
            level: Severity | None = None) -> None:
        self.findings.append(Finding(self.label, self.name, kind, list(slices), message, value, level))

    def across(self, a: int, b: int) -> bool:
        """True when the empty slices between separate parts lie between slices ``a`` and ``b``."""
        return bool(np.any((self.breaks > a) & (self.breaks < b)))


def empty_slices(s: StructureSlices, every: int | None) -> None:
    """Slices skipped inside the extent (with ``every``, those of the drawing series only): a gap
    where the structure goes on through it, else separate parts (which set ``s.breaks``)."""
    th, at, m = s.th, s.at, s.m
    present = m.any(axis=(1, 2))
    first, last = s.with_voxels[0], s.with_voxels[-1]
    skipped = [k for k in range(first, last + 1) if not present[k]]
    if every:
        series = set(range(s.drawn[0], last + 1, int(every)))
        skipped = [k for k in skipped if k in series]
    gaps, parts = [], []
    grow = max(0, int(round(th.isolated_px)))  # overlap within a pixel: masks of a few voxels move
    for run in _consecutive_runs(skipped, every or 1):
        before = max(k for k in s.with_voxels if k < run[0])
        after = min(k for k in s.with_voxels if k > run[-1])
        overlap = _overlap(m[before], m[after], grow)
        left_out = len(run) == 1 and overlap >= th.gap_overlap
        (gaps if left_out else parts).append((run, before, after, overlap))
    for run, before, after, overlap in gaps:
        s.add(FindingKind.GAP, run,
              f"{len(run)} empty slice(s) where the structure goes on ({at.one(before)} and "
              f"{at.one(after)} overlap by {overlap:.0%}, within {grow} pixel): {at.many(run)}", len(run))
    s.breaks = np.array(sorted(k for run, *_ in parts for k in run), int)
    if parts:
        ks = [k for run, *_ in parts for k in run]
        what = f"slice(s) of the every-{every} series" if every else "slice(s)"
        s.add(FindingKind.SKIPPED_SLICES, ks,
              f"{len(ks)} empty {what} inside its extent ({at.one(first)} to {at.one(last)}) "
              f"between parts that do not overlap: {at.many(ks)}", len(ks))


def _overlap(a: np.ndarray, b: np.ndarray, grow: int) -> float:
    """The share of the smaller of two slices within ``grow`` pixels of the other (of equal
    sizes, the larger share): the same whichever comes first, at most 1."""
    def share(x, y):
        near = ndimage.binary_dilation(y, np.ones((3, 3), bool), iterations=grow) if grow else y
        return float((x & near).sum()) / max(1.0, float(x.sum()))

    na, nb = int(a.sum()), int(b.sum())
    return share(a, b) if na < nb else share(b, a) if nb < na else max(share(a, b), share(b, a))


def regions(s: StructureSlices, polygons: dict[int, list[np.ndarray]] | None):
    """Per-slice regions of the drawn slices: validity (of ``polygons``, the contours as drawn,
    when given) and 2-D and 3-D fragments. Sets ``s.areas``; returns the centroids (mm) and
    the number of regions of each drawn slice."""
    th, at, m, sp2 = s.th, s.at, s.m, s.sp2
    centroids, nregions = {}, {}
    scale = sp2[::-1]  # (x, y) = (col, row)
    frag_slices, invalid = [], []
    for k in s.drawn:
        regs = extract_regions(m[k])
        polys = [shapely.Polygon(r.outer * scale, [h * scale for h in r.holes]) for r in regs]
        for p in polys:
            if not p.is_valid:
                invalid.append((k, shapely.is_valid_reason(p)))
        rareas = np.array([p.area for p in polys]) if polys else np.zeros(0)
        if rareas.size > 1 and np.any(rareas[rareas < rareas.max()] < th.fragment_mm2):
            frag_slices.append(k)
        s.areas[k] = float(m[k].sum()) * s.px_mm2
        rr, cc = np.nonzero(m[k])
        centroids[k] = np.array([rr.mean() * sp2[0], cc.mean() * sp2[1]])
        nregions[k] = len(regs)
    if polygons is not None:
        invalid = [
            (k, at.reason(k, why, sp2)) for k in sorted(polygons)
            for why in polygon_problems([np.asarray(p, float) * sp2 for p in polygons[k]])
        ]
    for k, why in invalid:
        s.add(FindingKind.INVALID_POLYGON, [k], f"{at.one(k)}: invalid polygon ({why})")
    if frag_slices:
        s.add(FindingKind.TINY_FRAGMENT, frag_slices,
              f"region(s) under {th.fragment_mm2:g} mm² beside a larger one on {at.many(frag_slices)}")
    lab3, n3 = ndimage.label(m, structure=np.ones((3, 3, 3), bool))
    if n3 > 1:
        vols = ndimage.sum_labels(np.ones(m.shape), lab3, index=np.arange(1, n3 + 1))
        vols_ml = vols * float(np.prod(s.sp)) / 1000.0
        on_slices = [np.flatnonzero((lab3 == c + 1).any(axis=(1, 2))) for c in range(n3)]
        drawn_set = set(s.drawn)
        small = [c for c in np.flatnonzero(vols_ml < th.fragment_ml)
                 if drawn_set.intersection(int(k) for k in on_slices[c])]  # not on filled slices alone
        if small and vols_ml.max() >= th.fragment_ml:
            ks = sorted({int(k) for c in small for k in on_slices[c]})
            s.add(FindingKind.TINY_FRAGMENT, ks,
                  f"{len(small)} separate piece(s) under {th.fragment_ml:g} ml on {at.many(ks)}",
                  float(vols_ml[small].sum()))
    return centroids, nregions


def isolated_pieces(s: StructureSlices) -> None:
    """Pieces of an inner drawn slice with nothing of the structure near them on the drawn
    slices before and after it."""
    th, at, m, drawn = s.th, s.at, s.m, s.drawn
    grow = max(0, int(round(th.isolated_px)))
    for prev, k, nxt in zip(drawn, drawn[1:], drawn[2:]):
        if s.across(prev, nxt):
            continue
        near = m[prev] | m[nxt]
        if grow:
            near = ndimage.binary_dilation(near, np.ones((3, 3), bool), iterations=grow)
        lab2, n2 = ndimage.label(m[k], structure=np.ones((3, 3), bool))
        if n2 == 0:
            continue
        hit = ndimage.maximum(near, lab2, index=np.arange(1, n2 + 1))
        size = ndimage.sum_labels(m[k], lab2, index=np.arange(1, n2 + 1)) * s.px_mm2
        alone = [i for i in range(n2) if not hit[i] and size[i] >= th.isolated_mm2]
        if alone:
            s.add(FindingKind.ISOLATED_PIECE, [k],
                  f"{at.one(k)}: {len(alone)} region(s) ({', '.join(f'{size[i]:.0f}' for i in alone)} mm²) "
                  f"with nothing of the structure near them on {at.one(prev)} or {at.one(nxt)}",
                  float(sum(size[i] for i in alone)))


def jumps(s: StructureSlices, centroids: dict, nregions: dict) -> None:
    """Abrupt changes of area or centroid between consecutive drawn slices, and a drawn slice
    displaced from where its neighbours' centroids put it."""
    th, at, drawn, areas = s.th, s.at, s.drawn, s.areas
    max_area = max(areas.values())
    shifts = {}
    for a, b in zip(drawn, drawn[1:]):
        shifts[(a, b)] = float(np.linalg.norm(centroids[b] - centroids[a]))
    med_shift = float(np.median(list(shifts.values()))) if shifts else 0.0
    for a, b in zip(drawn, drawn[1:]):
        lo, hi = sorted((areas[a], areas[b]))
        if hi > th.area_ratio * lo and lo >= th.area_min_fraction * max_area:
            s.add(FindingKind.AREA_JUMP, [a, b],
                  f"area changes {areas[a]:.0f} -> {areas[b]:.0f} mm² from {at.one(a)} to {at.one(b)}",
                  hi / lo)
        if nregions[a] == nregions[b]:
            r_eq = math.sqrt(lo / math.pi)
            limit = max(th.centroid_mm, th.centroid_radius_factor * r_eq,
                        th.centroid_median_factor * med_shift)
            if shifts[(a, b)] > limit:
                s.add(FindingKind.CENTROID_JUMP, [a, b],
                      f"centroid moves {shifts[(a, b)]:.1f} mm from {at.one(a)} to {at.one(b)} "
                      f"(limit {limit:.1f} mm)", shifts[(a, b)])
    displaced(s, centroids, nregions, med_shift)


def displaced(s: StructureSlices, centroids: dict, nregions: dict, med_shift: float) -> None:
    """An inner drawn slice whose centroid is farther from where its drawn neighbours' centroids
    put it (linear in t) than a centroid jump's limit (the smallest equivalent radius of the three)
    and than ``inconsistency_ratio`` times the distance between the neighbours' centroids, all
    three with as many regions: the slice was drawn in the wrong place (shifted), not a structure
    that moves (its neighbours would be far apart too)."""
    th, at, drawn, areas = s.th, s.at, s.drawn, s.areas
    for prev, k, nxt in zip(drawn, drawn[1:], drawn[2:]):
        if s.across(prev, nxt) or not nregions[prev] == nregions[k] == nregions[nxt]:
            continue
        t = float((s.pos[k] - s.pos[prev]) / (s.pos[nxt] - s.pos[prev]))
        off = float(np.linalg.norm(centroids[k] - ((1 - t) * centroids[prev] + t * centroids[nxt])))
        apart = float(np.linalg.norm(centroids[nxt] - centroids[prev]))
        r_eq = math.sqrt(min(areas[prev], areas[k], areas[nxt]) / math.pi)
        limit = max(th.centroid_mm, th.centroid_radius_factor * r_eq, th.centroid_median_factor * med_shift,
                    th.inconsistency_ratio * apart)
        if off > limit:
            s.add(FindingKind.DISPLACED_SLICE, [k],
                  f"{at.one(k)}: its centroid is {off:.1f} mm from where {at.one(prev)} and {at.one(nxt)} "
                  f"put it (limit {limit:.1f} mm; their centroids are {apart:.1f} mm apart): drawn in "
                  f"the wrong place?", off)
