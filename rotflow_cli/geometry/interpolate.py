"""Interpolation between two drawn slices: rotational flows and shape-based (SDF).

Both work on one label's binary slices and return the in-between slices. Slices
are ``(rows, cols)`` arrays; ``spacing`` is ``(row_mm, col_mm)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from enum import Enum

import numpy as np
from scipy import ndimage
from scipy.ndimage import gaussian_filter1d

from rotflow_cli import tolerances as tol
from rotflow_cli.geometry.contours import Region, extract_regions, signed_area
from rotflow_cli.geometry.correspondence import Correspondence, correspond
from rotflow_cli.geometry.flows import flow_points, rotation_angle
from rotflow_cli.geometry.raster import rasterize
from rotflow_cli.geometry.topology import match_regions

__all__ = [
    "Method",
    "signed_distance",
    "sdf_interpolate",
    "flow_contour",
    "flow_region",
    "interpolate_pair",
]

#: Accepted range of the area of a flowed region, relative to the linear blend of the
#: two drawn areas. Outside it the flow is taken to have failed (a bad correspondence)
#: and the group falls back to shape-based interpolation.
_AREA_RANGE = (0.5, 1.6)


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
    mask = np.asarray(mask, dtype=bool)
    if not mask.any():
        return np.full(mask.shape, np.inf)
    outside = ndimage.distance_transform_edt(~mask, sampling=spacing)
    if mask.all():
        return -np.full(mask.shape, np.inf)
    inside = ndimage.distance_transform_edt(mask, sampling=spacing)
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


def flow_contour(p0: np.ndarray, p1: np.ndarray, ts: Sequence[float], *, correspondence, step):
    """Rotational flow of closed contour ``p0`` onto ``p1``: one ``(M, 2)`` array per t."""
    m = correspond(p0, p1, method=correspondence, step=step)
    theta = regularise_angles(rotation_angle(m.e0, m.e1), step=step)
    return [flow_points(m.x0, m.x1, theta, t) for t in ts]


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
    w = gaussian_filter1d(w.real, sigma, mode="wrap") + 1j * gaussian_filter1d(w.imag, sigma, mode="wrap")
    return np.where(np.abs(w) > 1e-12, np.angle(w), theta)


def flow_region(
    r0: Region, r1: Region, ts: Sequence[float], *, correspondence=Correspondence.SHIFT, step=0.5
):
    """Flow one region onto another, holes included; ``None`` when holes do not pair up.

    Returns
    -------
    list of list of ndarray or None
        For each t, the boundaries (outer first, then holes) in ``(x, y)``.
    """
    pairs = []
    if r0.holes or r1.holes:
        h0 = [Region(h[::-1]) for h in r0.holes]  # as counter-clockwise regions
        h1 = [Region(h[::-1]) for h in r1.holes]
        groups = match_regions(h0, h1)
        for g in groups:
            if g.one_to_one:
                pairs.append((r0.holes[g.first[0]], r1.holes[g.second[0]]))
            elif g.first and g.second:
                return None  # holes that branch: not carried by flows
            # A hole present on one side only closes (or opens) between the slices:
            # it is dropped from the flow and left to the area check / fallback.
    result = [[c] for c in flow_contour(r0.outer, r1.outer, ts, correspondence=correspondence, step=step)]
    for a, b in pairs:
        for k, c in enumerate(flow_contour(a, b, ts, correspondence=correspondence, step=step)):
            result[k].append(c)
    return result


def _zone(regions: list[Region], idx: list[int], shape, spacing, margin_px: int = 3):
    """Boolean box (in pixels) around the given regions (``(x, y)`` mm), with a margin."""
    zone = np.zeros(shape, dtype=bool)
    for i in idx:
        o = regions[i].outer
        c0, r0 = np.floor(o.min(axis=0) / spacing[::-1]).astype(int) - margin_px
        c1, r1 = np.ceil(o.max(axis=0) / spacing[::-1]).astype(int) + margin_px + 1
        zone[max(r0, 0) : max(r1, 0), max(c0, 0) : max(c1, 0)] = True
    return zone


def regions_mm(mask: np.ndarray, spacing: Sequence[float]) -> list[Region]:
    """:func:`extract_regions` of a slice, in mm ``(x, y)`` for pixel size ``(row_mm, col_mm)``."""
    scale_xy = np.asarray(spacing, dtype=float)[::-1]  # (x, y) = (col, row)
    return [r.scaled(scale_xy) for r in extract_regions(mask)]


def interpolate_pair(
    mask0: np.ndarray,
    mask1: np.ndarray,
    ts: Sequence[float],
    *,
    spacing: Sequence[float],
    method: Method = Method.ROTATIONAL,
    correspondence: Correspondence = Correspondence.SHIFT,
    regions: tuple[list[Region], list[Region]] | None = None,
) -> list[np.ndarray]:
    """In-between slices of one label from its drawn slices ``mask0`` and ``mask1``.

    With ``Method.ROTATIONAL``, each group of regions that pair one-to-one (see
    :func:`match_regions`) is carried by rotational flows, holes included; groups that
    branch, merge, appear or vanish, and flows whose area goes out of range, are
    filled by shape-based interpolation inside a box around that group.

    Parameters
    ----------
    mask0, mask1 : ndarray of shape (R, C)
        The drawn slices at t = 0 and t = 1.
    ts : sequence of float
        Parameters of the slices wanted, in (0, 1), from physical positions.
    spacing : (float, float)
        Pixel size ``(row_mm, col_mm)``.
    regions : (list of Region, list of Region), optional
        ``extract_regions`` of the two masks, already in mm (``(x, y)``), when the caller
        has them (a drawn slice is the end of one gap and the start of the next).

    Returns
    -------
    slices : list of ndarray of bool, shape (R, C)
    """
    method = Method(method)
    shape = mask0.shape
    spacing = np.asarray(spacing, dtype=float)
    if method is Method.SDF:
        return sdf_interpolate(mask0, mask1, ts, spacing=spacing)
    if regions is None:
        regions = (regions_mm(mask0, spacing), regions_mm(mask1, spacing))
    reg0, reg1 = regions
    out = [np.zeros(shape, dtype=bool) for _ in ts]
    fallback = np.zeros(shape, dtype=bool)
    step = 0.5 * float(spacing.min())
    for g in match_regions(reg0, reg1):
        flowed = None
        if g.one_to_one:
            a, b = reg0[g.first[0]], reg1[g.second[0]]
            flowed = flow_region(a, b, ts, correspondence=correspondence, step=step)
            if flowed is not None and not _areas_plausible(flowed, a, b, ts):
                flowed = None
        if flowed is None:
            fallback |= _zone(reg0, g.first, shape, spacing) | _zone(reg1, g.second, shape, spacing)
            continue
        for k, polys in enumerate(flowed):
            pix = [p[:, ::-1] / spacing for p in polys]  # (x, y) mm -> (row, col) px
            out[k] |= rasterize(pix, shape, rule="positive")
    if fallback.any():
        for k, s in enumerate(sdf_interpolate(mask0, mask1, ts, spacing=spacing)):
            out[k] = np.where(fallback, out[k] | s, out[k])
    return out


def _areas_plausible(flowed, a: Region, b: Region, ts) -> bool:
    a0, a1 = a.area, b.area
    for polys, t in zip(flowed, ts):
        area = sum(signed_area(p) for p in polys)
        ref = (1 - t) * a0 + t * a1
        if not (_AREA_RANGE[0] * ref <= area <= _AREA_RANGE[1] * ref):
            return False
    return True
