"""Point correspondence between two closed contours, and tangent frames.

Two strategies, chosen with :class:`Correspondence`:

``SHIFT``
    Both contours resampled to the same number of points at equal arc length; the
    cyclic shift is the one whose pairs fit a similarity transform best (normalised
    Procrustes residual, found for all shifts at once by FFT cross-correlation), with
    a small penalty on the rotation so that symmetric shapes are not spun round.
``DP``
    The same start point, then an optimal monotone alignment by dynamic programming
    on the distance between the similarity-aligned contours and the tangent angle:
    non-uniform arc-length matching, so a bulge on one slice meets a bulge on the
    other even when the arc in between grows or shrinks.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np
import numpy.fft  # noqa: F401  (numpy loads it on first use: here, once before a fill forks, not in each process)

from rotflow_cli import tolerances as tol
from rotflow_cli.geometry.flows import as_complex, mean
from rotflow_cli.geometry.smoothing import gaussian_wrap

__all__ = [
    "Correspondence",
    "Matched",
    "resample_closed",
    "tangents",
    "best_shift",
    "correspond",
]


class Correspondence(str, Enum):
    """How points of one contour are paired with points of the other."""

    SHIFT = "shift"
    DP = "dp"


@dataclass
class Matched:
    """Paired oriented points of two contours, ``(M, 2)`` each, in order along the contour."""

    x0: np.ndarray
    x1: np.ndarray
    e0: np.ndarray
    e1: np.ndarray


def perimeter(points: np.ndarray) -> float:
    """Length of the closed polygon ``points``."""
    return float(np.sum(_sides(np.asarray(points))))


def _sides(pts: np.ndarray) -> np.ndarray:
    """Lengths of the sides of the closed polygon ``pts``, the last one closing it."""
    d = np.empty_like(pts)  # np.roll(pts, -1) - pts, without np.roll's overhead
    np.subtract(pts[1:], pts[:-1], out=d[:-1])
    d[-1:] = pts[:1] - pts[-1:]
    return np.hypot(d[:, 0], d[:, 1])


def resample_closed(points: np.ndarray, n: int, sides: np.ndarray | None = None) -> np.ndarray:
    """``n`` points at equal arc length along the closed polygon ``points``, from its first.

    Examples
    --------
    >>> sq = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
    >>> resample_closed(sq, 8)[:3].tolist()
    [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]
    """
    pts = np.asarray(points, dtype=float)
    closed = np.concatenate((pts, pts[:1]))
    seg = _sides(pts) if sides is None else sides  # (sides: _sides(points), when known)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return np.repeat(pts[:1], n, axis=0)
    targets = np.arange(n) * (s[-1] / n)
    out = np.empty((n, 2))  # np.stack of the two, without its overhead
    out[:, 0] = np.interp(targets, s, closed[:, 0])
    out[:, 1] = np.interp(targets, s, closed[:, 1])
    return out


def tangents(points: np.ndarray, *, smooth: float) -> np.ndarray:
    """Unit tangents of a closed, evenly sampled contour.

    The coordinates are smoothed with a circular Gaussian of ``smooth`` samples
    before a central difference, so that the staircase of a pixel contour does not
    put noise into the rotation angles.

    Returns
    -------
    e0 : ndarray of shape (K, 2)
    """
    pts = np.asarray(points, dtype=float)
    if smooth > 0:
        pts = gaussian_wrap(pts, smooth, axis=0)
    return _unit_differences(pts)


def _unit_differences(pts: np.ndarray) -> np.ndarray:
    """Central differences ``pts[i + 1] - pts[i - 1]`` round a closed curve, made unit length."""
    if len(pts) < 3:
        d = np.roll(pts, -1, axis=0) - np.roll(pts, 1, axis=0)
    else:  # the same differences without np.roll's overhead
        d = np.empty_like(pts)
        np.subtract(pts[2:], pts[:-2], out=d[1:-1])
        d[0] = pts[1] - pts[-1]
        d[-1] = pts[0] - pts[-2]
    norm = np.hypot(d[:, 0], d[:, 1])
    norm[norm == 0] = 1.0
    return d / norm[:, None]


def point_count(p0: np.ndarray, p1: np.ndarray, step: float) -> int:
    """Common number of resampled points for two contours at about ``step`` spacing."""
    return _count(max(perimeter(p0), perimeter(p1)), step)


def _count(length: float, step: float) -> int:
    n = int(np.ceil(length / max(step, 1e-9)))
    return min(max(n, tol.RESAMPLE_MIN_POINTS), tol.RESAMPLE_MAX_POINTS)


def best_shift(z0: np.ndarray, z1: np.ndarray) -> tuple[int, complex]:
    """Cyclic shift ``s`` pairing ``z0[i]`` with ``z1[i + s]``, and its similarity.

    Parameters
    ----------
    z0, z1 : ndarray of shape (N,), complex
        Evenly resampled contours of the same orientation.

    Returns
    -------
    shift : int
    a : complex
        The rotation-and-scale of the best similarity ``z1 - m1 ~ a (z0 - m0)``.
    """
    c0 = z0 - mean(z0)
    c1 = z1 - mean(z1)
    n0 = np.vdot(c0, c0).real
    n1 = np.vdot(c1, c1).real
    if n0 <= 0 or n1 <= 0:
        return 0, 1.0 + 0j
    # corr[s] = sum_i conj(c0[i]) c1[i + s]
    corr = np.fft.ifft(np.conj(np.fft.fft(c0)) * np.fft.fft(c1))
    residual = 1.0 - np.abs(corr) ** 2 / (n0 * n1)
    cos_phi = np.cos(np.angle(corr))
    cost = residual + tol.ROTATION_PENALTY * (1.0 - cos_phi)
    s = int(np.argmin(cost))
    return s, complex(corr[s] / n0)


def _dp_path(cost: np.ndarray) -> np.ndarray:
    """Monotone path through ``cost`` from (0, 0) to (N-1, M-1) of least total cost.

    Steps are (1, 0), (0, 1) and (1, 1). Each row is solved in one vectorised pass:
    ``D[i, j] = C[i, j] + min(D[i, j-1], D[i-1, j], D[i-1, j-1])`` unrolls to a
    running minimum over ``j``.
    """
    n, m = cost.shape
    acc = np.empty((n, m))
    acc[0] = np.cumsum(cost[0])
    inf = np.array([np.inf])
    for i in range(1, n):
        up = acc[i - 1]
        diag = np.concatenate([inf, acc[i - 1, :-1]])
        best_prev = np.minimum(up, diag)
        csum = np.cumsum(cost[i])
        before = np.concatenate([[0.0], csum[:-1]])
        acc[i] = csum + np.minimum.accumulate(best_prev - before)
    # Backtrack.
    i, j = n - 1, m - 1
    path = [(i, j)]
    while i > 0 or j > 0:
        if i == 0:
            j -= 1
        elif j == 0:
            i -= 1
        else:
            options = (acc[i - 1, j - 1], acc[i - 1, j], acc[i, j - 1])
            k = int(np.argmin(options))
            if k == 0:
                i, j = i - 1, j - 1
            elif k == 1:
                i -= 1
            else:
                j -= 1
        path.append((i, j))
    return np.array(path[::-1])


def correspond(
    p0: np.ndarray,
    p1: np.ndarray,
    *,
    method: Correspondence = Correspondence.SHIFT,
    step: float = 0.5,
) -> Matched:
    """Pair the points of closed contour ``p0`` with those of ``p1``.

    Parameters
    ----------
    p0, p1 : ndarray of shape (K, 2)
        Closed contours, ``(x, y)`` in mm, both counter-clockwise (or both clockwise).
    method : Correspondence
        ``SHIFT`` (equal arc length, best cyclic shift) or ``DP``.
    step : float
        Target spacing of the resampled points, in mm.

    Returns
    -------
    Matched
        The paired points with their unit tangents, in order along the contours.
    """
    method = Correspondence(method)
    p0, p1 = np.asarray(p0, dtype=float), np.asarray(p1, dtype=float)
    s0, s1 = _sides(p0), _sides(p1)
    longer = max(float(np.sum(s0)), float(np.sum(s1)))  # the perimeters
    n = _count(longer, step)  # point_count(p0, p1, step)
    r0 = resample_closed(p0, n, s0)
    r1 = resample_closed(p1, n, s1)
    z0, z1 = as_complex(r0), as_complex(r1)
    s, a = best_shift(z0, z1)
    r1 = np.roll(r1, -s, axis=0)
    z1 = np.roll(z1, -s)
    ds = longer / n
    smooth = max(tol.TANGENT_SMOOTH_MM / ds, 1.0)
    # tangents(r0), tangents(r1), smoothed in one call
    both = gaussian_wrap(np.concatenate([r0, r1], axis=1), smooth, axis=0)
    e0, e1 = _unit_differences(both[:, :2]), _unit_differences(both[:, 2:])
    if method is Correspondence.SHIFT:
        return Matched(r0, r1, e0, e1)
    # DP on the similarity-aligned contours: distance and tangent-angle agreement.
    aligned = a * (z0 - z0.mean()) + z1.mean()
    scale = max(np.mean(np.abs(z1 - z1.mean())), 1e-9)
    dist = np.abs(aligned[:, None] - z1[None, :]) ** 2 / scale**2
    rot = a / abs(a) if abs(a) > 0 else 1.0
    t0 = as_complex(e0) * rot
    t1 = as_complex(e1)
    ang = 1.0 - (t0[:, None] * np.conj(t1[None, :])).real
    path = _dp_path(dist + tol.DP_TANGENT_WEIGHT * ang)
    i, j = path[:, 0], path[:, 1]
    return Matched(r0[i], r1[j], e0[i], e1[j])
