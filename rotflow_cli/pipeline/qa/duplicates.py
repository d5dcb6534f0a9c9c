"""Copied contours: a drawn slice identical to its neighbour, or to a slice a few drawn
slices away, when that is unlikely by chance in that structure (a structure resampled along
its slice axis, or drawn as one shape on every slice, repeats slices by construction; a small
mask whose slices differ by a voxel or two repeats by chance)."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from rotflow_cli.pipeline.qa.findings import FindingKind
from rotflow_cli.pipeline.qa.rules import StructureSlices
from rotflow_cli.pipeline.qa.thresholds import CheckThresholds


def pair_repeats(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each pair of consecutive slices ``(z, z + 1)`` of a ``(Z, Y, X)`` mask: whether
    both have voxels, and whether they are identical."""
    present = mask.any(axis=(1, 2))
    same = ~(mask[1:] ^ mask[:-1]).any(axis=(1, 2))
    return present[1:] & present[:-1], same


def repeated_pairs(pairs: Iterable[tuple[np.ndarray, np.ndarray]],
                   th: CheckThresholds = CheckThresholds()) -> frozenset[int]:
    """The slices ``z`` whose next slice repeats them in most structures of an image (those with
    voxels on both): the pattern of a segmentation resampled along its slice axis (from 3 mm
    to 2 mm, every third pair identical). ``pairs``: :func:`pair_repeats` of each structure."""
    total = same = None
    for both, eq in pairs:
        total = both.astype(int) if total is None else total + both
        same = (both & eq).astype(int) if same is None else same + (both & eq)
    if total is None:
        return frozenset()
    return _pattern(total, same, th)


def label_repeats(labels: np.ndarray, axis: int = 0,
                  th: CheckThresholds = CheckThresholds()) -> frozenset[int]:
    """:func:`repeated_pairs` of every non-zero label of a label image (slices along ``axis``),
    in one pass over the image: a label is repeated on ``z, z + 1`` when no voxel where either
    slice has it differs."""
    a = np.moveaxis(np.asarray(labels), axis, 0)
    if a.shape[0] < 2 or a.size == 0:
        return frozenset()
    small = a.dtype.kind in "iub" and int(a.min()) >= 0 and int(a.max()) < 1 << 20

    def present(sl):
        v = np.flatnonzero(np.bincount(sl.ravel().astype(np.intp))) if small else np.unique(sl)
        return set(v.tolist()) - {0}

    total, same = np.zeros(a.shape[0] - 1, int), np.zeros(a.shape[0] - 1, int)
    prev = present(a[0])
    for z in range(a.shape[0] - 1):
        nxt = present(a[z + 1])
        d = a[z] != a[z + 1]
        both = prev & nxt
        total[z] = len(both)
        same[z] = len(both - set(np.unique(np.concatenate([a[z][d], a[z + 1][d]])).tolist()))
        prev = nxt
    return _pattern(total, same, th)


def _pattern(total: np.ndarray, same: np.ndarray, th: CheckThresholds) -> frozenset[int]:
    hit = (total >= th.repeat_structures) & (same >= th.repeat_fraction * np.maximum(total, 1))
    return frozenset(int(z) for z in np.flatnonzero(hit))


def duplicates(s: StructureSlices) -> None:
    """A contour copied onto the next drawn slice (:func:`_neighbour_copy`, else
    :func:`_stepped_copy`, else :func:`_overlap_copy`), or onto one 2-4 drawn slices away
    (:func:`_far_copy`)."""
    before = len(s.findings)
    _neighbour_copy(s)
    if len(s.findings) == before:
        _stepped_copy(s)
    if len(s.findings) == before:
        _overlap_copy(s)
    _far_copy(s)


def _neighbour_copy(s: StructureSlices) -> None:
    """Identical consecutive drawn slices that chance does not explain: (1) beside a pair the
    image's other structures repeat (a resampled segmentation) that this one does not, the
    pattern's repeat moved by a slice; else (2) the structure's only run of identical slices,
    outside the image's pattern, of at least ``duplicate_px`` voxels, or (3) of at least
    ``duplicate_small_px`` on inner slices when its other slices rarely come that close (at most
    ``duplicate_chance_fraction`` of them within ``duplicate_chance_px`` voxels) and a slice beside
    the run differs from it by at least the structure's usual step (the copy took a step away,
    so the next step is about twice the usual one)."""
    th, at, m, drawn, areas = s.th, s.at, s.m, s.drawn, s.areas
    pairs = [(a, b) for a, b in zip(drawn, drawn[1:]) if not s.across(a, b)]
    if not pairs:
        return
    vox = np.array([int(m[a].sum()) for a, _ in pairs])
    diff = np.array([int((m[a] ^ m[b]).sum()) for a, b in pairs])
    pattern = np.array([b == a + 1 and a in s.repeats for a, b in pairs], bool)
    zero = (diff == 0) & (vox >= th.duplicate_small_px)

    def beside(i, j):  # pairs i and j share a slice
        return 0 <= j < len(pairs) and (pairs[i][1] == pairs[j][0] or pairs[j][1] == pairs[i][0])

    moved = [i for i in np.flatnonzero(zero & ~pattern)
             if any(beside(i, j) and pattern[j] and diff[j] > 0 for j in (i - 1, i + 1))]
    if len(moved) == 1:
        a, b = pairs[moved[0]]
        s.add(FindingKind.DUPLICATE_SLICE, [a, b],
              f"{at.many([a, b])} are identical ({areas[a]:.0f} mm²) where the image's other "
              f"structures repeat a slice beside them, as a segmentation resampled along its slice "
              f"axis does, and this one does not: a contour copied onto its neighbour?", 2)
        return
    runs: list[list[int]] = []
    for i in np.flatnonzero(zero):
        if runs and runs[-1][-1] == i - 1 and beside(i, i - 1):
            runs[-1].append(int(i))
        else:
            runs.append([int(i)])
    runs = [r for r in runs if not pattern[r].any()]  # a run with the image's repeat is its pattern
    if len(runs) != 1 or len(runs[0]) > 2:
        return
    run = runs[0]
    ks = [pairs[run[0]][0]] + [pairs[i][1] for i in run]
    # a structure whose slices are all, or mostly, one shape (a prism, a bolus) was drawn so
    if len(drawn) - len(ks) < 2:
        return
    others = diff[[i for i in range(len(pairs)) if i not in run and not pattern[i]]]
    close = float(np.mean(others <= th.duplicate_chance_px)) if others.size else 1.0
    # three identical slices where the structure's slices often come within a voxel or two of
    # each other: it hardly changes there (a copy makes three only beside a chance repeat)
    if vox[run[0]] >= th.duplicate_px and (len(ks) == 2 or close <= th.duplicate_chance_fraction):
        s.add(FindingKind.DUPLICATE_SLICE, ks,
              f"{at.many(ks)} are identical ({areas[ks[0]]:.0f} mm²), the structure's only "
              f"identical consecutive slices: a contour copied onto its neighbour?", len(ks))
        return
    i0, i1 = run[0], run[-1]
    if not (beside(i0, i0 - 1) and beside(i1, i1 + 1)):  # a structure's ends taper and repeat
        return
    if vox[run[0]] >= th.duplicate_px:
        return
    step = max(diff[i0 - 1], diff[i1 + 1])
    # a pair of duplicate_plain_px voxels or more needs the step test alone (chance rarely
    # repeats a mask that large exactly)
    plain = len(ks) == 2 and vox[i0] >= th.duplicate_plain_px
    if plain and close > th.duplicate_chance_fraction and others.size and step >= np.median(others):
        s.add(FindingKind.DUPLICATE_SLICE, ks,
              f"{at.many(ks)} are identical ({vox[i0]} voxels, {areas[ks[0]]:.0f} mm²), the "
              f"structure's only identical consecutive slices, and the slice beside them differs by "
              f"{step} voxels (usually {np.median(others):.0f}): a contour copied onto its neighbour?", 2)
        return
    if close <= th.duplicate_chance_fraction and others.size and step >= np.median(others):
        s.add(FindingKind.DUPLICATE_SLICE, ks,
              f"{at.many(ks)} are identical ({vox[i0]} voxels, {areas[ks[0]]:.0f} mm²), the "
              f"structure's only identical consecutive slices, while {close:.0%} of its other "
              f"consecutive slices come within {th.duplicate_chance_px} voxels of each other and "
              f"the slice beside them differs by {step} voxels (usually {np.median(others):.0f}): "
              f"a contour copied onto its neighbour?", len(ks))


def _stepped_copy(s: StructureSlices) -> None:
    """(4) The structure's only pair of identical consecutive inner drawn slices (at least
    ``duplicate_step_px`` voxels, outside the image's pattern), in a structure whose consecutive
    slices rarely come within ``duplicate_chance_px`` voxels of each other (at most
    ``far_chance_fraction`` of its other pairs), with a step beside it at least
    ``duplicate_step_ratio`` times the step on its other side and at least the structure's
    median step: a contour copied onto its neighbour leaves the step of two slices beside the
    copy (a structure that just stops changing for a slice steps alike on both sides)."""
    th, at, m, drawn = s.th, s.at, s.m, s.drawn
    pairs = [(a, b) for a, b in zip(drawn, drawn[1:]) if not s.across(a, b)]
    if len(pairs) < 3:
        return
    vox = np.array([int(m[a].sum()) for a, _ in pairs])
    diff = np.array([int((m[a] ^ m[b]).sum()) for a, b in pairs])
    pattern = np.array([b == a + 1 and a in s.repeats for a, b in pairs], bool)
    zero = [int(i) for i in np.flatnonzero((diff == 0) & (vox >= th.duplicate_step_px) & ~pattern)]
    if len(zero) != 1:
        return
    i = zero[0]
    if not (0 < i < len(pairs) - 1 and pairs[i - 1][1] == pairs[i][0] and pairs[i][1] == pairs[i + 1][0]):
        return
    if min(diff[i - 1], diff[i + 1]) == 0:  # three identical slices (beside the image's pattern): not this rule
        return
    others = diff[[j for j in range(len(pairs)) if j != i and not pattern[j]]]
    if not others.size or float(np.mean(others <= th.duplicate_chance_px)) > th.far_chance_fraction:
        return
    lo, hi = sorted((int(diff[i - 1]), int(diff[i + 1])))
    med = float(np.median(others))
    if hi >= th.duplicate_step_ratio * max(lo, 1) and hi >= med:
        a, b = pairs[i]
        s.add(FindingKind.DUPLICATE_SLICE, [a, b],
              f"{at.many([a, b])} are identical ({vox[i]} voxels, {s.areas[a]:.0f} mm²), the "
              f"structure's only identical consecutive slices, and the slice beside them differs by "
              f"{hi} voxels against {lo} on the other side (usually {med:.0f}): a contour copied "
              f"onto its neighbour leaves a step of two slices beside it?", 2)


def _overlap_copy(s: StructureSlices) -> None:
    """(5) With the image's other structures as separate masks (``s.cover``): an inner slice of
    an identical consecutive drawn pair (outside the image's pattern of repeats) that overlaps them by at least ``copy_overlap_px`` voxels
    more than either of its neighbouring drawn slices does, and by more than any other inner
    drawn slice of the structure does beyond its neighbours. A contour copied onto its neighbour
    keeps its old place while the structures beside it move on that slice, so it runs into them;
    a chance repeat is the structure's own shape there (measured on the benchmark's structures:
    no identical inner pair of the 188 unedited ones has such an overlap, including the OpenKBP
    targets that overlap organs on most slices, whose overlaps change by up to a few voxels a
    slice). A structure's first and last slices are left alone: an end often runs into the
    structure that continues it (a spinal cord into the brainstem)."""
    if s.cover is None:
        return
    m, drawn, at = s.m, s.drawn, s.at
    n = len(drawn)
    # a pair the image's pattern repeats is not this structure's copy (a copy of another
    # structure that runs into this one there makes the overlap on both)
    ident = [i for i in range(n - 1) if not s.across(drawn[i], drawn[i + 1])
             and not (drawn[i + 1] == drawn[i] + 1 and drawn[i] in s.repeats)
             and np.array_equal(m[drawn[i]], m[drawn[i + 1]])]
    if not ident:
        return
    ov = np.array([int((m[k] & (s.cover[k] >= 2)).sum()) for k in drawn])
    # beyond both neighbours, on inner slices (a drawn neighbour each side, none across a break)
    inner = np.array([0 < i < n - 1 and not s.across(drawn[i - 1], drawn[i + 1]) for i in range(n)], bool)
    new = np.full(n, np.iinfo(np.int64).min // 2, np.int64)
    for i in np.flatnonzero(inner):
        new[i] = ov[i] - max(ov[i - 1], ov[i + 1])
    best = None
    for i in ident:
        j = i if new[i] >= new[i + 1] else i + 1  # the slice of the pair that runs into the others
        if not inner[j]:
            continue
        rest = np.delete(new, [i, i + 1])[np.delete(inner, [i, i + 1])]
        if new[j] >= s.th.copy_overlap_px and new[j] > (rest.max() if rest.size else 0):
            if best is None or new[j] > new[best[1]]:
                best = (i, j)
    if best is None:
        return
    i, j = best
    a, b = drawn[i], drawn[i + 1]
    k = drawn[j]
    s.add(FindingKind.DUPLICATE_SLICE, [a, b],
          f"{at.many([a, b])} are identical ({int(m[a].sum())} voxels, {s.areas[a]:.0f} mm²), and on "
          f"{at.one(k)} it overlaps the other structures by {int(ov[j])} voxels "
          f"({ov[j] * s.px_mm2:.0f} mm²), {int(new[j])} more than on {at.one(drawn[j - 1])} or "
          f"{at.one(drawn[j + 1])}: a contour copied onto its neighbour, while the structures beside "
          f"it moved?", 2)


def _far_copy(s: StructureSlices) -> None:
    """A drawn slice identical to one 2-4 drawn slices away: (1) of at least ``duplicate_px``
    voxels, the slice after it unlike it (10 % of its voxels differ), the structure's only such
    pair; or (2) of at least ``duplicate_small_px``, the only such pair, one of the two out of
    place (it differs from both its neighbours by at least the structure's usual step), in a
    structure whose slices rarely come within ``duplicate_chance_px`` voxels of each other (at
    most ``far_chance_fraction`` of its consecutive pairs outside the image's pattern of repeats)."""
    th, at, m, drawn, areas = s.th, s.at, s.m, s.drawn, s.areas
    far = [(a, c) for i, a in enumerate(drawn) if m[a].sum() >= th.duplicate_px
           and (m[a] ^ m[drawn[min(i + 1, len(drawn) - 1)]]).sum() >= 0.1 * m[a].sum()
           for c in drawn[i + 2: i + 5] if not s.across(a, c) and np.array_equal(m[a], m[c])]
    if len(far) == 1:
        a, c = far[0]
        s.add(FindingKind.DUPLICATE_SLICE, [a, c],
              f"{at.one(a)} and {at.one(c)} are identical ({areas[a]:.0f} mm²) while the slices "
              f"between differ: a contour copied from another slice?", 2)
        return
    # slices the image's pattern repeats, and this structure too, count as one
    same_as_prev = [i > 0 and drawn[i] - 1 == drawn[i - 1] and drawn[i - 1] in s.repeats
                    and np.array_equal(m[drawn[i - 1]], m[drawn[i]]) for i in range(len(drawn))]
    far_i = [(i, j) for i, a in enumerate(drawn) if m[a].sum() >= th.duplicate_small_px
             and not same_as_prev[i] for j in range(i + 2, min(i + 5, len(drawn)))
             if not same_as_prev[j] and not s.across(a, drawn[j]) and np.array_equal(m[a], m[drawn[j]])]
    if len(far_i) != 1:
        return
    step = np.array([int((m[a] ^ m[b]).sum()) for a, b in zip(drawn, drawn[1:])])
    usual = step[[i for i, a in enumerate(drawn[:-1]) if a not in s.repeats]]
    if not usual.size or float(np.mean(usual <= th.duplicate_chance_px)) > th.far_chance_fraction:
        return
    med = max(float(np.median(usual)), 1.0)
    i, j = far_i[0]
    if any(0 < x < len(drawn) - 1 and min(step[x - 1], step[x]) >= med for x in (i, j)):
        a, c = drawn[i], drawn[j]
        s.add(FindingKind.DUPLICATE_SLICE, [a, c],
              f"{at.one(a)} and {at.one(c)} are identical ({int(m[a].sum())} voxels, {areas[a]:.0f} mm²), "
              f"one of them as far from its neighbours as the structure's usual step or farther "
              f"({med:.0f} voxels): a contour copied from another slice?", 2)
