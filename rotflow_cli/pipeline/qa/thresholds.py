"""The thresholds of ``qa check``, in one table (documented in docs/qa.md)."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["CheckThresholds"]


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
        either side overlap, within ``isolated_px`` pixels, by at least this fraction of the
        smaller one (the structure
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
        A slice is judged against the flows' prediction, or against the part of it within
        ``prediction_clip_px`` pixels of either neighbour (and what both neighbours have)
        when that is closer to it (0: the flows' prediction only).
    uniform_one_way, uniform_badness, uniform_mm, uniform_alone_mm, uniform_px : float
        Or a slice is inconsistent when it is drawn larger (or smaller) all around than its
        prediction and its two neighbours' predictions, each made with it, come out the other way
        all around (each at least ``uniform_one_way`` of its difference with its prediction one
        way: area drawn beyond it against area of it not drawn), by an offset ``min(|o_k|, 2
        |o_(k-1)|, 2 |o_(k+1)|)`` of at least ``max(uniform_mm, uniform_px * pixel)`` (``o`` the
        signed mean offset: the difference of those areas over the contour length), while it is
        more than ``uniform_badness`` of the way to its limits above (two signals together), or
        of at least ``max(uniform_alone_mm, uniform_px * pixel)`` whatever those limits: the
        signature of a slice drawn too large or too small, always an error.
    error_margin, error_margin_px, error_window : float, float, int
        An inconsistent slice is an error when it is more than ``error_margin`` times its limit
        and at least ``error_margin_px`` pixels past it (on the worse of the two terms, both of
        its conditions), and no predicted slice within ``error_window`` of it (of the same part:
        none across the empty slices between separate parts) is farther past its limits (a
        stretch of irregular slices: the worst is the error); else a warning (1, 0 and 1: every
        inconsistent slice an error).
    min_predicted : int
        Fewer predictable slices than this (inner drawn slices, none predicted across the
        empty slices between separate parts): no interpolation-consistency check.
    duplicate_px : int
        Consecutive drawn slices with identical masks of at least this many voxels are a
        duplicate (an error: a contour copied onto its neighbour) when they are the
        structure's only run of identical slices (a structure with several, as one
        resampled along its slice axis, repeats slices by construction). Smaller masks
        coincide by chance. Likewise a drawn slice identical to one 2-4 drawn slices away, at
        least 10 % of its voxels differing on the slice after it, when that is the only
        such pair: a contour copied from another slice.
    duplicate_small_px, duplicate_chance_px, duplicate_chance_fraction : int, int, float
        A smaller run of identical inner slices (at least ``duplicate_small_px`` voxels) is a
        duplicate too when a copy explains it better than chance: at most
        ``duplicate_chance_fraction`` of the structure's other consecutive slices differ by at
        most ``duplicate_chance_px`` voxels, and a slice beside the run differs from it by at
        least the median of those differences (the copy took a step away: the next is doubled).
    duplicate_step_px, duplicate_step_ratio : int, float
        A structure's only pair of identical consecutive inner slices (at least
        ``duplicate_step_px`` voxels, outside the image's pattern, beside no other identical
        pair) is a copy too when at most ``far_chance_fraction`` of its other consecutive slices
        differ by at most ``duplicate_chance_px`` voxels and the step on one side of the pair is at
        least ``duplicate_step_ratio`` times the step on the other and at least the structure's
        median step (a copy leaves the step of two slices beside it).
    far_chance_fraction : float
        A smaller drawn slice (at least ``duplicate_small_px``) identical to one 2-4 drawn slices
        away is a copy when it is the only such pair, one of the two differs from both its
        neighbours by at least the structure's median step, and at most this fraction of the
        structure's consecutive slices (outside the image's pattern of repeats) differ by at most
        ``duplicate_chance_px`` voxels.
    repeat_structures, repeat_fraction : int, float
        Slices ``z, z + 1`` identical in at least ``repeat_fraction`` of the image's structures
        that have voxels on both (and at least ``repeat_structures`` of them) are the image's
        pattern of repeats (a segmentation resampled along its slice axis): not a duplicate; a
        structure's identical pair beside such a pair that it does not repeat is one (the
        pattern broken by a copy onto the neighbour).
    duplicate_plain_px : int
        The only pair of identical inner slices, of at least this many voxels (and under
        ``duplicate_px``), is a copy with the step test of ``duplicate_small_px`` alone, without
        its chance test: chance repeats of 15-29 voxels that are a structure's only identical
        pair step less than usual beside them (the two of the benchmark's unedited structures).
    copy_overlap_px : int
        With the image's other structures as separate masks (an RTSTRUCT's ROIs, a SEG's
        segments): a slice of an identical consecutive pair that overlaps the other structures
        by at least this many voxels more than either of its neighbouring slices does, and by
        more than any other slice of the structure does beyond its neighbours, is a copy (the
        copied contour kept its old place while the structures beside it moved).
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
    prediction_clip_px: int = 1
    error_margin: float = 1.0
    error_margin_px: float = 0.1
    error_window: int = 2
    uniform_one_way: float = 0.8
    uniform_badness: float = 0.3
    uniform_mm: float = 2.5
    uniform_alone_mm: float = 3.0
    uniform_px: float = 0.5
    min_predicted: int = 4
    duplicate_px: int = 30
    duplicate_small_px: int = 8
    duplicate_chance_px: int = 2
    duplicate_chance_fraction: float = 0.12
    far_chance_fraction: float = 0.3
    duplicate_step_px: int = 5
    duplicate_step_ratio: float = 1.5
    repeat_structures: int = 5
    repeat_fraction: float = 0.8
    copy_overlap_px: int = 1
    duplicate_plain_px: int = 15
