"""Rotational flows between oriented points (chapter eqs. 5.1-5.3).

Points are ``(K, 2)`` arrays of ``(x, y)``; a frame is given by its first axis
``e0`` (the unit tangent), the second being ``e0`` turned by +90 degrees.
Angles are counter-clockwise positive in the ``(x, y)`` plane.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "as_complex",
    "from_complex",
    "rotation_angle",
    "rotation_centres",
    "flow_points",
    "flow_frames",
    "sinc",
    "mean",
]


def as_complex(points: np.ndarray) -> np.ndarray:
    """``(K, 2)`` array of ``(x, y)`` to a ``(K,)`` complex array ``x + iy``."""
    points = np.asarray(points, dtype=float)
    return points[..., 0] + 1j * points[..., 1]


def from_complex(z: np.ndarray) -> np.ndarray:
    """Inverse of :func:`as_complex`."""
    z = np.asarray(z)
    if z.dtype == np.complex128:  # the same numbers, (real, imag) pairs as they lie in memory
        return np.ascontiguousarray(z).view(np.float64).reshape(z.shape + (2,))
    return np.stack([z.real, z.imag], axis=-1)


def rotation_angle(e0: np.ndarray, e1: np.ndarray) -> np.ndarray:
    """Signed angle in (-pi, pi] that turns frame axis ``e0`` onto ``e1``.

    Parameters
    ----------
    e0, e1 : ndarray of shape (K, 2)
        First frame axes (tangents); they need not be normalised.

    Returns
    -------
    theta : ndarray of shape (K,)

    Examples
    --------
    >>> float(rotation_angle(np.array([[1.0, 0.0]]), np.array([[0.0, 2.0]]))[0])
    1.5707963267948966
    """
    w = as_complex(e1) * np.conj(as_complex(e0))
    theta = np.angle(w)
    # np.angle returns [-pi, pi]; map -pi to +pi so the range is (-pi, pi].
    return np.where(theta <= -np.pi, np.pi, theta)


def rotation_centres(x0: np.ndarray, x1: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Centres of rotation of eq. (5.1): ``c = xbar + 1/2 cot(theta/2) |dx| x_perp``.

    ``x_perp`` is ``dx`` turned by +90 degrees, so that a positive ``theta`` sweeps
    counter-clockwise about ``c``. Where ``theta == 0`` the centre is at infinity and
    the result holds ``inf``/``nan``; the flow itself never uses this function.

    Returns
    -------
    c : ndarray of shape (K, 2)
    """
    z0, z1 = as_complex(x0), as_complex(x1)
    dz = z1 - z0
    with np.errstate(divide="ignore", invalid="ignore"):
        c = 0.5 * (z0 + z1) + 0.5 / np.tan(np.asarray(theta) / 2.0) * 1j * dz
    return from_complex(c)


def _chord_ratio(theta: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``sin(t theta/2) / sin(theta/2)``, evaluated stably (it tends to ``t`` at 0)."""
    half = np.asarray(theta) / (2.0 * np.pi)
    return t * sinc(t * half) / sinc(half)


def sinc(x: np.ndarray) -> np.ndarray:
    """``np.sinc`` of float64 values, the same numbers without its overhead (at 0 numpy 1
    takes 1e-20 for eps: sin(y) / y is 1.0 for both)."""
    y = np.pi * np.asarray(x, dtype=np.float64)
    y = np.where(y, y, _EPS)
    return np.sin(y) / y


_EPS = np.finfo(np.float64).eps


def mean(z: np.ndarray):
    """``z.mean()``, the same number (its sum over all axes divided by the count, as
    numpy's does) without the Python wrapper: 3 us a call against 9 on this machine, and
    the order-3 terms take some 3500 means a fill of the speed reference case."""
    return np.add.reduce(z, axis=None) / z.size


def flow_points(x0: np.ndarray, x1: np.ndarray, theta: np.ndarray, t) -> np.ndarray:
    """Positions on the rotational flow from ``x0`` to ``x1`` at parameter ``t``.

    Eq. (5.2), ``f(t) = c + R(t theta)(x0 - c)``, rewritten without the centre:
    ``f(t) = x0 + sin(t theta/2)/sin(theta/2) * R((t - 1) theta/2) (x1 - x0)``,
    which is the same arc and tends to the straight line (5.3) as ``theta -> 0``
    without dividing by a small sine.

    Parameters
    ----------
    x0, x1 : ndarray of shape (K, 2)
        Start and end points.
    theta : ndarray of shape (K,)
        Rotation angle of each point's frame, in (-pi, pi].
    t : float or ndarray broadcastable to (K,)
        Flow parameter in [0, 1].

    Returns
    -------
    xt : ndarray of shape (K, 2)

    Examples
    --------
    Half-way round a quarter turn about the origin:

    >>> p = flow_points(np.array([[1.0, 0.0]]), np.array([[0.0, 1.0]]), np.array([np.pi / 2]), 0.5)
    >>> np.round(p, 6).tolist()
    [[0.707107, 0.707107]]
    """
    z0, z1 = as_complex(x0), as_complex(x1)
    theta = np.asarray(theta, dtype=float)
    t = np.asarray(t, dtype=float)
    zt = z0 + _chord_ratio(theta, t) * np.exp(0.5j * (t - 1.0) * theta) * (z1 - z0)
    return from_complex(zt)


def flow_frames(e0: np.ndarray, theta: np.ndarray, t) -> np.ndarray:
    """First frame axis at ``t``: ``R(t theta) e0`` (the frame turns with the point)."""
    return from_complex(as_complex(e0) * np.exp(1j * np.asarray(t) * np.asarray(theta)))
