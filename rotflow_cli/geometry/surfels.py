"""Surface elements (surfels) of voxel masks and the area-weighted distances between them.

This is the surface model of DeepMind's ``surface-distance`` package, in which surface
Dice was introduced (Nikolov et al. 2018, arXiv:1809.04430, "Deep learning to achieve
clinically applicable segmentation of head and neck anatomy for radiotherapy"); this module
is written from that definition, not from its code.

Model
-----
Corner grid
    The points of the surface sit on the voxel *corners*: corner ``c`` (one index per axis,
    ``0 .. n``) is the centre of the 2×2×2 cube of voxels ``c - 1 + k``, ``k ∈ {0, 1}³``
    (2×2 in 2-D). Voxels off the array are outside the mask. The cube's *code* is the set of
    its voxels inside the mask, one bit each.
Surfel
    A corner whose cube is neither empty nor full. Its area (mm²; in 2-D its length in mm) is
    that of the marching-cubes surface at level ½ inside the cube (the iso-surface through the
    midpoints of the cube's edges that separate inside from outside): classic marching cubes
    (Lorensen & Cline 1987) as scikit-image triangulates it (``method='lorensen'``), a cube
    with more than four inside voxels taking the triangles of its complement, which is the
    same surface; in 2-D the marching-squares segments (a corner cut off: half the diagonal;
    a half: one voxel side; a saddle: two half diagonals). Areas are exact for the spacing:
    the triangles are scaled by it before their areas are taken.
Distance
    From a surfel of A to the surface of B: the Euclidean distance (mm, index times spacing)
    from its corner to the nearest surfel corner of B.

The statistics weight every surfel by its area (:func:`weighted_percentile` and the sums in
:mod:`rotflow_cli.geometry.metrics`), so that a face of a 0.98 × 0.98 × 3 mm voxel counts
for what it covers, not once.
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rotflow_cli.geometry.voxels import bbox

__all__ = [
    "SurfelDistances",
    "corner_codes",
    "element_table",
    "surfels",
    "surfel_distances",
    "weighted_percentile",
]


def _offsets(ndim: int) -> list[tuple[int, ...]]:
    """The cube's voxel offsets ``k``; offset number ``i`` is bit ``i`` of a code."""
    return list(itertools.product((0, 1), repeat=ndim))


def corner_codes(mask: np.ndarray, axes: Sequence[int] | None = None) -> np.ndarray:
    """Code of the cube around every corner of ``mask`` (uint8; one more entry per axis).

    ``axes`` (default: all) are the axes the cubes span; the other axes are kept as they are,
    so that ``axes=(1, 2)`` gives the 2-D codes of every slice of a volume at once.

    Examples
    --------
    >>> corner_codes(np.array([[True]])).tolist()  # one pixel: four corners, one bit each
    [[8, 4], [2, 1]]
    """
    mask = np.asarray(mask, dtype=bool)
    axes = tuple(range(mask.ndim)) if axes is None else tuple(int(a) % mask.ndim for a in axes)
    if len(axes) not in (2, 3):
        raise ValueError(f"surfels need 2 or 3 axes, got {len(axes)}")
    pad = [(1, 1) if ax in axes else (0, 0) for ax in range(mask.ndim)]
    padded = np.pad(mask, pad).view(np.uint8)
    codes = np.zeros(tuple(n + 1 if ax in axes else n for ax, n in enumerate(mask.shape)), np.uint8)
    for bit, k in enumerate(_offsets(len(axes))):
        # The cube of corner c holds voxel c - 1 + k, which is padded[c + k].
        sl = [slice(None)] * mask.ndim
        for ax, kk in zip(axes, k):
            sl[ax] = slice(kk, kk + mask.shape[ax] + 1)
        codes |= padded[tuple(sl)] << np.uint8(bit)
    return codes


@functools.cache
def _unit_triangles() -> tuple[np.ndarray, np.ndarray]:
    """Marching-cubes triangles of every 3-D code in the unit cube: ``(T, 3, 3)`` and code ids."""
    from skimage.measure import marching_cubes

    tris, ids = [], []
    offsets = _offsets(3)
    for code in range(1, 255):
        # More than four voxels inside: the complement's triangles (the same surface), so
        # that the table is symmetric under inside <-> outside.
        c = code if bin(code).count("1") <= 4 else 255 - code
        cube = np.zeros((2, 2, 2))
        for bit, k in enumerate(offsets):
            cube[k] = (c >> bit) & 1
        verts, faces, _, _ = marching_cubes(cube, 0.5, method="lorensen")
        tris.append(verts.astype(float)[faces])
        ids.append(np.full(len(faces), code))
    return np.concatenate(tris), np.concatenate(ids)


@functools.lru_cache(maxsize=64)
def _table(spacing: tuple[float, ...]) -> np.ndarray:
    if len(spacing) == 3:
        tris, ids = _unit_triangles()
        t = tris * np.asarray(spacing)
        area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
        return np.bincount(ids, weights=area, minlength=256)
    s0, s1 = spacing
    half_diag = 0.5 * float(np.hypot(s0, s1))
    out = np.zeros(16)
    offsets = _offsets(2)
    for code in range(1, 15):
        inside = [k for bit, k in enumerate(offsets) if (code >> bit) & 1]
        if len(inside) in (1, 3):  # one corner cut off
            out[code] = half_diag
        elif inside[0][0] == inside[1][0]:  # the two share a row: the segment runs along axis 1
            out[code] = s1
        elif inside[0][1] == inside[1][1]:  # the two share a column: along axis 0
            out[code] = s0
        else:  # saddle: two corners cut off
            out[code] = 2 * half_diag
    return out


def element_table(spacing: Sequence[float]) -> np.ndarray:
    """Area (mm², 3-D: 256 codes) or length (mm, 2-D: 16 codes) of the surfel of each code.

    Examples
    --------
    >>> element_table((1.0, 2.0))[[1, 3, 5, 6]].tolist()  # corner, row pair, column pair, saddle
    [1.118033988749895, 2.0, 1.0, 2.23606797749979]
    >>> round(float(element_table((1.0, 1.0, 1.0))[1]), 6)  # a corner: triangle of area sqrt(3)/8
    0.216506
    """
    sp = tuple(float(s) for s in spacing)
    if len(sp) not in (2, 3):
        raise ValueError(f"spacing needs 2 or 3 values, got {len(sp)}")
    return _table(sp)


def surfels(mask: np.ndarray, spacing: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """Surfel corners of ``mask`` and their areas: ``(border, area)`` on the corner grid.

    ``border`` is a bool array of shape ``mask.shape + 1`` per axis; ``area`` (same shape)
    holds each surfel's area in mm² (length in mm in 2-D), 0 off the border.

    Examples
    --------
    >>> border, area = surfels(np.ones((1, 1, 1), bool), (1.0, 1.0, 1.0))
    >>> int(border.sum()), round(float(area.sum()), 4)  # 8 corners, 8 corner triangles
    (8, 1.7321)
    """
    codes, border = _codes(mask)
    return border, element_table(spacing)[codes] * border


def _codes(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The corner codes of ``mask`` and where they are surfels (neither empty nor full)."""
    codes = corner_codes(mask)
    full = (1 << (2 ** codes.ndim)) - 1
    return codes, (codes != 0) & (codes != full)


@dataclass(frozen=True)
class SurfelDistances:
    """Distances (mm) of each surfel of A to the surface of B and back, with the areas.

    Attributes
    ----------
    d_ab, area_a : ndarray of shape (N,)
        Distance of each surfel of A to the nearest surfel corner of B, and its area
        (``inf`` distances when B has no surfel).
    d_ba, area_b : ndarray of shape (M,)
        The same from B to A.
    """

    d_ab: np.ndarray
    area_a: np.ndarray
    d_ba: np.ndarray
    area_b: np.ndarray


def _border(mask: np.ndarray, sp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The surfel corners of ``mask`` as indices ``(N, ndim)`` in C order (the order of
    ``area[border]`` of :func:`surfels`) and their areas ``(N,)``: no per-corner volume of
    areas is made, only the corner codes (a byte each)."""
    codes, border = _codes(mask)
    return np.argwhere(border), element_table(sp)[codes[border]]


def _to(src: np.ndarray, dst: np.ndarray, sp: np.ndarray) -> np.ndarray:
    """Distance (mm) of each corner ``src`` (indices) to the nearest corner of ``dst``.

    A k-d tree of ``dst``'s corners in mm (scipy.spatial): exact nearest neighbours, as the
    Euclidean distance transform of the corner grid gives them, in memory of the corners
    rather than 20 bytes per voxel of the bounding box."""
    if not len(dst):
        return np.full(len(src), np.inf)
    from scipy.spatial import cKDTree

    nearest = cKDTree(dst * sp).query(src * sp)[1]
    # The distance from the index offset, as the transform computes it: ties stay exact ties.
    return np.sqrt((((src - dst[nearest]) * sp) ** 2).sum(axis=1))


def surfel_distances(
    a: np.ndarray, b: np.ndarray, spacing: Sequence[float], *, on: np.ndarray | None = None
) -> SurfelDistances:
    """Surfels of both masks with their distances to the other mask's surface.

    The work is done in the bounding box of ``a | b`` (its corner grid holds every surfel).
    ``on`` (bool, one per index of axis 0) keeps only the surface of those slices: a surfel's
    cube spans half of the slice before its corner plane and half of the one after, and its
    area is weighted by the share of that span on selected slices (0, ½ or 1; a corner plane
    at either end of the array belongs to its one slice); surfels of weight 0 are dropped.
    Their distances are still to the other mask's whole surface.

    Examples
    --------
    >>> a = np.zeros((1, 6), bool); a[0, 1] = True
    >>> sd = surfel_distances(a, a, (1.0, 1.0))
    >>> sd.d_ab.tolist(), sd.area_a.round(3).tolist()  # one pixel: four corners, 0 mm apart
    ([0.0, 0.0, 0.0, 0.0], [0.707, 0.707, 0.707, 0.707])
    """
    a = np.asarray(a, dtype=bool)
    b = np.asarray(b, dtype=bool)
    sp = np.asarray(spacing, dtype=float)
    box = bbox(a | b, pad=0)
    if box is None:
        z = np.zeros(0)
        return SurfelDistances(z, z, z, z)
    border_a, area_a = _border(a[box], sp)
    border_b, area_b = _border(b[box], sp)
    keep_a, keep_b = border_a, border_b
    if on is not None:
        # The end planes of the array have one slice only: it takes the whole cube.
        sel = np.pad(np.asarray(on, bool).astype(float), 1, mode="edge")
        # Corner plane i (of the crop) lies between voxel slices box0.start + i - 1 and + i.
        planes = np.arange(box[0].start, box[0].stop + 1)
        w = 0.5 * (sel[planes] + sel[planes + 1])
        wa, wb = w[border_a[:, 0]], w[border_b[:, 0]]
        keep_a, keep_b = border_a[wa > 0], border_b[wb > 0]
        area_a, area_b = (area_a * wa)[wa > 0], (area_b * wb)[wb > 0]
    return SurfelDistances(
        d_ab=_to(keep_a, border_b, sp) if len(border_a) else np.zeros(0),
        area_a=area_a,
        d_ba=_to(keep_b, border_a, sp) if len(border_b) else np.zeros(0),
        area_b=area_b,
    )


def weighted_percentile(d: np.ndarray, w: np.ndarray, q: float) -> float:
    """Area-weighted percentile: the smallest distance whose cumulative area share reaches q %.

    Distances sorted (ties by area), the share of each is its cumulated area over the total;
    the result is the first distance whose share is at least ``q / 100`` (the last one if
    rounding leaves every share below it), as DeepMind's ``compute_robust_hausdorff``.

    Examples
    --------
    >>> weighted_percentile(np.array([3.0, 1.0, 2.0]), np.array([1.0, 1.0, 2.0]), 50)
    2.0
    """
    if d.size == 0:
        return float("inf")
    order = np.lexsort((w, d))
    share = np.cumsum(w[order]) / np.sum(w)
    i = int(np.searchsorted(share, q / 100.0))
    return float(d[order][min(i, d.size - 1)])

