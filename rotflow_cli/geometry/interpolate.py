"""Interpolation between two drawn slices: rotational flows and shape-based (SDF).

Both work on one label's binary slices and return the in-between slices. Slices
are ``(rows, cols)`` arrays; ``spacing`` is ``(row_mm, col_mm)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

import numpy as np

from rotflow_cli import tolerances as tol
from rotflow_cli.geometry.contours import Region, extract_regions, extract_regions_stack
from rotflow_cli.geometry.correspondence import Correspondence, correspond
from rotflow_cli.geometry.edt import distance_transform_edt
from rotflow_cli.geometry.flows import flow_points, rotation_angle
from rotflow_cli.geometry.smoothing import gaussian_wrap
from rotflow_cli.geometry.topology import match_regions

__all__ = [
    "Method",
    "signed_distance",
    "sdf_interpolate",
    "Arc",
    "contour_arc",
    "region_arcs",
    "flow_contour",
    "flow_region",
    "regions_mm",
    "regions_mm_stack",
    "vanish",
]

class Method(str, Enum):
    """Interpolation method of ``rotflow fill --method``."""

    ROTATIONAL = "rotational"
    SDF = "sdf"


def signed_distance(mask: np.ndarray, spacing: Sequence[float]) -> np.ndarray:
    """Signed Euclidean distance in mm: negative inside, positive outside.

    Examples
    --------
    >>> m = np.zeros((1, 5), bool); m[0, 2] = True
    >>> signed_distance(m, (1.0, 1.0)).tolist()
    [[2.0, 1.0, -1.0, 1.0, 2.0]]
    """
    # scipy's transform without importing scipy.ndimage (0.6 s of CPU): geometry.edt
    mask = np.asarray(mask, dtype=bool)
    if not mask.any():
        return np.full(mask.shape, np.inf)
    outside = distance_transform_edt(~mask, sampling=spacing)
    if mask.all():
        return -np.full(mask.shape, np.inf)
    inside = distance_transform_edt(mask, sampling=spacing)
    return outside - inside


def vanish(mask: np.ndarray, ts: Sequence[float], *, spacing: Sequence[float]) -> list[np.ndarray]:
    """A structure drawn on one slice and drawn *absent* on the next (t = 1): each region
    shrinks by erosion, its area falling linearly to zero at t = 1.

    At ``t`` a region keeps the ``(1 - t)`` share of its pixels that lie deepest inside it
    (distance to its boundary in mm; ties by position), so a disc shrinks to a concentric
    disc, a ring to a thinner ring round its middle, and the area is ``(1 - t)`` times the
    drawn one whatever the shape: the expected area when the structure's end is equally
    likely anywhere in the gap.

    Examples
    --------
    >>> yy, xx = np.mgrid[:41, :41]; r2 = (yy - 20) ** 2 + (xx - 20) ** 2
    >>> disc, ring = r2 <= 15 ** 2, (r2 <= 15 ** 2) & (r2 > 10 ** 2)
    >>> [round(float(m.sum() / disc.sum()), 2) for m in vanish(disc, [0.25, 0.5, 0.75], spacing=(1, 1))]
    [0.75, 0.5, 0.25]
    >>> [round(float(m.sum() / ring.sum()), 2) for m in vanish(ring, [1 / 3, 2 / 3], spacing=(1, 1))]
    [0.67, 0.33]
    """
    from scipy import ndimage  # (see signed_distance)

    mask = np.asarray(mask, dtype=bool)
    if not mask.any():
        return [np.zeros(mask.shape, dtype=bool) for _ in ts]
    depth = ndimage.distance_transform_edt(mask, sampling=spacing)
    lab, n = ndimage.label(mask)
    flat_lab, flat_depth = lab.ravel(), depth.ravel()
    idx = np.flatnonzero(flat_lab)
    # deepest first within each region (stable: ties by position)
    order = idx[np.lexsort((idx, -flat_depth[idx], flat_lab[idx]))]
    starts = np.searchsorted(flat_lab[order], np.arange(1, n + 2))
    out = []
    for t in ts:
        keep = np.zeros(mask.size, dtype=bool)
        share = max(0.0, 1.0 - float(t))
        for r in range(n):
            a, b = starts[r], starts[r + 1]
            keep[order[a : a + int(round(share * (b - a)))]] = True
        out.append(keep.reshape(mask.shape))
    return out


def sdf_interpolate(
    mask0: np.ndarray, mask1: np.ndarray, ts: Sequence[float], *, spacing: Sequence[float]
) -> list[np.ndarray]:
    """Shape-based interpolation: the zero level of ``(1-t) d0 + t d1``.

    ``d0`` and ``d1`` are signed distances in mm (:func:`signed_distance`). An empty
    slice has distance +inf everywhere, so a shape drawn on one slice only never
    appears in between; callers give such regions a box of their own.
    """
    d0 = signed_distance(mask0, spacing)
    d1 = signed_distance(mask1, spacing)
    out = []
    with np.errstate(invalid="ignore"):
        for t in ts:
            out.append((1.0 - t) * d0 + t * d1 < 0)
    return out


@dataclass
class Arc:
    """The rotational flow of one contour pair: paired points ``x0`` -> ``x1`` (``(M, 2)``,
    mm) turning by ``theta`` (``(M,)``); ``key`` names the contours, ``("outer",)`` or
    ``("hole", i0, i1)`` (hole indices in the two regions)."""

    key: tuple
    x0: np.ndarray
    x1: np.ndarray
    theta: np.ndarray

    def at(self, t: float) -> np.ndarray:
        return flow_points(self.x0, self.x1, self.theta, t)

    def at_each(self, ts: Sequence[float]) -> np.ndarray:
        """``[self.at(t) for t in ts]`` in one pass (the same numbers), as one array
        ``(len(ts), M, 2)``."""
        if not len(ts):
            return np.empty((0, len(self.x0), 2))
        return flow_points(self.x0, self.x1, self.theta, np.asarray(ts, dtype=float)[:, None])


def contour_arc(p0: np.ndarray, p1: np.ndarray, *, correspondence, step, key=("outer",)) -> Arc:
    """Correspondence and regularised rotation angles of closed contours ``p0``, ``p1``."""
    m = correspond(p0, p1, method=correspondence, step=step)
    theta = regularise_angles(rotation_angle(m.e0, m.e1), step=step)
    return Arc(key, m.x0, m.x1, theta)


def flow_contour(p0: np.ndarray, p1: np.ndarray, ts: Sequence[float], *, correspondence, step):
    """Rotational flow of closed contour ``p0`` onto ``p1``: one ``(M, 2)`` array per t."""
    arc = contour_arc(p0, p1, correspondence=correspondence, step=step)
    return [arc.at(t) for t in ts]


def regularise_angles(theta: np.ndarray, *, step: float) -> np.ndarray:
    """Smooth the per-point rotation angles of one contour pair along the contour.

    A circular Gaussian on ``exp(i theta)`` over ``THETA_SMOOTH_MM`` of arc: where a
    small concavity on one slice meets a convexity on the other, single tangents
    disagree wildly, and the raw angle would send a few points round a large arc.
    Between similar curves every angle equals the rotation and nothing changes
    (Theorems 1 and 3 still hold).
    """
    sigma = tol.THETA_SMOOTH_MM / max(step, 1e-9)
    if sigma <= 0 or len(theta) < 4:
        return theta
    w = np.exp(1j * theta)
    # both parts in one call: (real, imag) columns, as they lie in memory
    smooth = gaussian_wrap(w.view(np.float64).reshape(-1, 2), sigma)
    w = smooth[:, 0] + 1j * smooth[:, 1]
    return np.where(np.abs(w) > 1e-12, np.angle(w), theta)


def region_arcs(r0: Region, r1: Region, *, correspondence=Correspondence.SHIFT, step=0.5) -> list[Arc] | None:
    """The arcs carrying one region onto another: outer boundary first, then each pair of
    matched holes; ``None`` when holes branch (not carried by flows)."""
    pairs = []
    if r0.holes or r1.holes:
        h0 = [Region(h[::-1]) for h in r0.holes]  # as counter-clockwise regions
        h1 = [Region(h[::-1]) for h in r1.holes]
        for g in match_regions(h0, h1):
            if g.one_to_one:
                pairs.append((g.first[0], g.second[0]))
            elif g.first and g.second:
                return None  # holes that branch: not carried by flows
            # A hole present on one side only closes (or opens) between the slices:
            # it is dropped from the flow and left to the area check / fallback.
    arcs = [contour_arc(r0.outer, r1.outer, correspondence=correspondence, step=step)]
    for i, j in pairs:
        arcs.append(contour_arc(r0.holes[i], r1.holes[j], correspondence=correspondence, step=step, key=("hole", i, j)))
    return arcs


def flow_region(
    r0: Region, r1: Region, ts: Sequence[float], *, correspondence=Correspondence.SHIFT, step=0.5
):
    """Flow one region onto another, holes included; ``None`` when holes do not pair up.

    Returns
    -------
    list of list of ndarray or None
        For each t, the boundaries (outer first, then holes) in ``(x, y)``.
    """
    arcs = region_arcs(r0, r1, correspondence=correspondence, step=step)
    if arcs is None:
        return None
    per_arc = [arc.at_each(ts) for arc in arcs]
    return [[points[k] for points in per_arc] for k in range(len(ts))]


def regions_mm(mask: np.ndarray, spacing: Sequence[float]) -> list[Region]:
    """:func:`extract_regions` of a slice, in mm ``(x, y)`` for pixel size ``(row_mm, col_mm)``."""
    scale_xy = np.asarray(spacing, dtype=float)[::-1]  # (x, y) = (col, row)
    return [r.scaled(scale_xy) for r in extract_regions(mask)]


def regions_mm_stack(stack: np.ndarray, spacing: Sequence[float]) -> list[list[Region]]:
    """:func:`regions_mm` of each slice of a ``(K, R, C)`` stack, the contours found in one
    pass (:func:`~rotflow_cli.geometry.contours.extract_regions_stack`)."""
    scale_xy = np.asarray(spacing, dtype=float)[::-1]
    return [[r.scaled(scale_xy) for r in regs] for regs in extract_regions_stack(stack)]
