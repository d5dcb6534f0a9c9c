"""The order-3 stack terms of a flow: a contour's velocity at a drawn plane from the gaps
on both sides of it.

A point's flow through one gap (:class:`~rotflow_cli.geometry.interpolate.Arc`) is given, at
each end, the velocity of its chain through the neighbouring gap (a cubic Hermite
correction, C1 at drawn planes). These functions find the arc that continues a contour
(:func:`partner`), take an arc's end velocities (:func:`velocities`), carry velocities from
one gap's points to another's as a similarity motion field (:func:`affine_field`), and limit
the size's and the centroid's tangents so that neither overshoots between two drawn planes
(:func:`rates`, :func:`shift_rates`, :func:`similarity_part`). The engine
(:mod:`rotflow_cli.geometry.stack`) applies them.
"""

from __future__ import annotations

import numpy as np

from rotflow_cli.geometry.flows import as_complex, mean, sinc

__all__ = ["Centred", "partner", "velocities", "affine_field", "expansion", "rates", "shift_rates", "similarity_part"]


class Centred:
    """Complex points ``z`` with their mean, ``w = z - mean`` and ``|w|^2`` (at least
    1e-300): what each similarity fit at these points needs, computed once when several
    fits share them (the engine fits three or four at each end of an arc). The functions
    below take it wherever they take the points; the numbers are the same."""

    __slots__ = ("z", "mean", "w", "norm")

    def __init__(self, z: np.ndarray):
        self.z = z
        self.mean = mean(z)
        self.w = z - self.mean
        self.norm = max(np.vdot(self.w, self.w).real, 1e-300)


def _centred(z) -> Centred:
    return z if isinstance(z, Centred) else Centred(z)


def partner(arcs, key, side):
    """The arc of a neighbouring gap continuing contour ``key``: the outer boundary goes
    on as the outer boundary, a hole as the hole it was matched with."""
    for arc in arcs:
        if key[0] == "outer" and arc.key[0] == "outer":
            return arc
        if key[0] == "hole" and arc.key[0] == "hole":
            mine = key[1] if side == 1 else key[2]
            theirs = arc.key[2] if side == 1 else arc.key[1]
            if mine == theirs:
                return arc
    return None


def velocities(arc, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Complex velocities (mm per mm of plane position) leaving ``x0`` and reaching ``x1``."""
    dz = as_complex(arc.x1) - as_complex(arc.x0)
    ratio = 1.0 / sinc(arc.theta / (2 * np.pi)) / h
    return dz * np.exp(-0.5j * arc.theta) * ratio, dz * np.exp(0.5j * arc.theta) * ratio


def affine_field(points: np.ndarray, v: np.ndarray, query: np.ndarray) -> np.ndarray:
    """The velocities ``v`` given at ``points`` (``(M, 2)``) as a similarity motion field
    ``a (z - mean) + b`` (least squares), evaluated at the complex points ``query``: the
    neighbouring gap's velocity at this gap's points, whatever the two samplings."""
    c = points if isinstance(points, Centred) else Centred(as_complex(points))
    a = np.vdot(c.w, v) / c.norm
    return a * ((query.z if isinstance(query, Centred) else query) - c.mean) + mean(v)


def expansion(v: np.ndarray, z: np.ndarray) -> float:
    """The expansion rate ``Re a`` of the similarity field ``a (z - mean) + b`` fitted to
    the velocities ``v`` at the points ``z`` (per mm of plane position)."""
    c = _centred(z)
    return float((np.vdot(c.w, v) / c.norm).real)


def rates(e0: float, e1: float, h0: float, h1: float) -> tuple[float, float]:
    """The Bessel and PCHIP (Fritsch-Butland) estimates of a contour's expansion rate at a
    drawn plane, from the rates ``e0`` of the gap before it (length ``h0``) and ``e1`` of
    the gap after (``h1``): the velocities' own expansion, so that Bessel's estimate is
    exactly the expansion of the Bessel mean velocity."""
    bessel = (h1 * e0 + h0 * e1) / (h0 + h1)
    if e0 * e1 <= 0:
        pchip = 0.0
    else:
        w0, w1 = 2 * h1 + h0, h1 + 2 * h0
        pchip = (w0 + w1) / (w0 / e0 + w1 / e1)
    return bessel, pchip


def shift_rates(v0: complex, v1: complex, h0: float, h1: float) -> tuple[complex, complex]:
    """The Bessel and the limited estimate of the centroid's velocity at a drawn plane, from
    its velocities ``v0`` in the gap before (length ``h0``) and ``v1`` after (``h1``). The
    limited one is zero where the centroid stops or turns back (the two at 90 degrees or
    more), else Bessel's at most 3x the smaller speed (Fritsch-Carlson's bound), so a region
    that moved and then stays put is not carried past its drawn place (a one-voxel region
    left its pixel and the gap got nothing)."""
    bessel = (h1 * v0 + h0 * v1) / (h0 + h1)
    if (v0.conjugate() * v1).real <= 0:
        return bessel, 0j
    bound = 3.0 * min(abs(v0), abs(v1))
    return bessel, bessel if abs(bessel) <= bound else bessel * (bound / abs(bessel))


def similarity_part(d: np.ndarray, z0: np.ndarray, rates, shift_rates=None) -> np.ndarray:
    """The correction ``d`` (complex, one per point ``z0``) projected on the similarity
    motions, ``a (z0 - mean) + b`` (least squares), its expansion rate ``Re a`` limited
    (``rates``: the Bessel and monotone estimates from :func:`rates`).

    The projection keeps Theorem 3 through the stack (a similarity of S[0] plus similarity
    velocities is a similarity) and drops the point-to-point noise of velocities taken from
    pixel contours. The expansion is the size's Hermite tangent at the plane: Bessel's
    estimate is replaced by the monotone (Fritsch-Butland) one, so the size never overshoots
    between two drawn planes (zero where the size stops growing or turns back); the
    translation likewise with ``shift_rates`` (from :func:`shift_rates`).
    """
    c = _centred(z0)
    a = np.vdot(c.w, d) / c.norm
    bessel, monotone = rates
    b = mean(d)
    if shift_rates is not None:  # the centroid's tangent limited as the size's
        b = b - (shift_rates[0] - shift_rates[1])
    return (a - (bessel - monotone)) * c.w + b
