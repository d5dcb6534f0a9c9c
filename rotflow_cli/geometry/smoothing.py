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
    ndarray of float64, the shape of ``values``. Each column along ``axis`` is smoothed
    on its own: several curves of as many points go in one call (a call costs about as
    much as scipy's for every column at once, so stack them).

    Examples
    --------
    >>> gaussian_wrap(np.array([0.0, 0.0, 3.0, 0.0]), 1.0).round(3).tolist()
    [0.324, 0.739, 1.198, 0.739]
    """
    x = np.moveaxis(np.asarray(values, dtype=np.float64), axis, 0)
    n = x.shape[0]
    sd = float(sigma)
    radius = int(truncate * sd + 0.5)
    if radius < 0:
        raise ValueError(f"sigma must be >= 0, not {sigma!r}")
    w = _kernel(sd, radius)[::-1]  # correlation: scipy reverses the (symmetric) kernel
    out = x * w[radius]
    if n == 0 or radius == 0:
        return np.moveaxis(out, 0, axis)
    ext = x[np.arange(-radius, n + radius) % n]  # periodic extension: ext[radius + i] is x[i]
    # scipy's order: the centre tap, then (left + right) tap pairs from the outermost in,
    # one after another (a numpy reduction could sum them pairwise, and a running-sum
    # ufunc over the taps is slower than this loop)
    tmp = np.empty_like(out)
    for i in range(radius):
        np.add(ext[i : i + n], ext[2 * radius - i : 2 * radius - i + n], out=tmp)
        tmp *= w[i]
        out += tmp
    return np.moveaxis(out, 0, axis)
