"""Gaussian smoothing along a closed curve (circular), numpy only.

``scipy.ndimage.gaussian_filter1d(x, sigma, axis=axis, mode="wrap")``, value for value: the
same kernel and the same order of operations as scipy's ``correlate1d`` for a symmetric
kernel (the centre tap, then the pairs of taps from the outermost in), so the flows do not
change by a bit. Written out because importing ``scipy.ndimage`` costs 0.5 s, more than
all the smoothing of a fill (see :mod:`rotflow_cli.geometry.pieces`); tests check it
against scipy.
"""

from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

__all__ = ["gaussian_wrap"]


def _kernel(sigma: float, radius: int) -> np.ndarray:
    """scipy.ndimage's Gaussian kernel (order 0), taps ``-radius .. radius``."""
    x = np.arange(-radius, radius + 1)
    phi = np.exp(-0.5 / (sigma * sigma) * x**2)
    return phi / phi.sum()


def gaussian_wrap(values: np.ndarray, sigma: float, *, axis: int = 0, truncate: float = 4.0) -> np.ndarray:
    """Gaussian filter of standard deviation ``sigma`` (samples) along ``axis``, the axis
    closed on itself (sample ``n`` is sample ``0``).

    Parameters
    ----------
    values : ndarray of float
    sigma : float
        Standard deviation in samples; the kernel reaches ``int(truncate * sigma + 0.5)``
        samples either side.
    axis : int
        The axis along the curve.

    Returns
    -------
    ndarray of float64, the shape of ``values``

    Examples
    --------
    >>> gaussian_wrap(np.array([0.0, 0.0, 3.0, 0.0]), 1.0).round(3).tolist()
    [0.363, 0.742, 1.533, 0.742]
    """
    x = np.moveaxis(np.asarray(values, dtype=np.float64), axis, -1)
    n = x.shape[-1]
    sd = float(sigma)
    radius = int(truncate * sd + 0.5)
    if radius < 0:
        raise ValueError(f"sigma must be >= 0, not {sigma!r}")
    w = _kernel(sd, radius)[::-1]  # correlation: scipy reverses the (symmetric) kernel
    if n == 0 or radius == 0:
        return np.moveaxis(x * w[0], -1, axis) if radius == 0 else np.moveaxis(x.copy(), -1, axis)
    ext = x[..., np.arange(-radius, n + radius) % n]  # periodic extension
    taps = sliding_window_view(ext, n, axis=-1)  # (..., 2 radius + 1, n): tap j is ext[j : j + n]
    # terms in scipy's order: x * w[centre], then (left + right) * w for offsets radius .. 1,
    # added one after another: a running sum (np.add.reduce may sum pairwise instead)
    pairs = (taps[..., :radius, :] + taps[..., : radius : -1, :]) * w[:radius, None]
    terms = np.concatenate([(x * w[radius])[..., None, :], pairs], axis=-2)
    return np.moveaxis(np.add.accumulate(terms, axis=-2)[..., -1, :], -1, axis)
