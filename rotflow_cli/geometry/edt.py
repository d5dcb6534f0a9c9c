"""Euclidean distance transform: ``scipy.ndimage.distance_transform_edt``'s distances, the
same numbers, without importing the ``scipy.ndimage`` package.

Importing ``scipy.ndimage`` costs 0.6 s of CPU (scipy 1.17 builds its array-API layer and
``scipy.special``'s at import), paid by each fill process the first time a gap falls back
to the shape-based blend (the 400-slice speed reference case does; benchmarks/RESULTS.md,
"Speed (25.3), third pass"). The transform itself is one compiled function of scipy's,
``_nd_image.euclidean_feature_transform``: it is loaded here from its own file (33 ms with
``scipy``'s package), and what ``distance_transform_edt`` does around it is repeated
operation for operation (tests/test_edt_units.py checks the result against scipy's). Where
that file cannot be loaded so, or ``scipy.ndimage`` is imported anyway, scipy's usual import
is used.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence

import numpy as np

__all__ = ["distance_transform_edt"]

_transform = None  # scipy's euclidean_feature_transform, once found


def _feature_transform():
    global _transform
    if _transform is None:
        if "scipy.ndimage" not in sys.modules:
            try:
                _transform = _load_alone()
            except Exception:  # another scipy layout: the usual import below
                _transform = None
        if _transform is None:
            from scipy.ndimage import _nd_image

            _transform = _nd_image.euclidean_feature_transform
    return _transform


def _load_alone():
    """``scipy.ndimage._nd_image``'s feature transform, its extension loaded from its file
    without running the ``scipy.ndimage`` package."""
    import importlib.machinery
    import importlib.util

    import scipy

    folder = os.path.join(os.path.dirname(scipy.__file__), "ndimage")
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        path = os.path.join(folder, "_nd_image" + suffix)
        if os.path.exists(path):
            spec = importlib.util.spec_from_file_location("scipy.ndimage._nd_image", path)
            module = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(module)
            return module.euclidean_feature_transform
    raise ImportError("scipy.ndimage._nd_image")


def distance_transform_edt(mask: np.ndarray, sampling: Sequence[float] | None = None) -> np.ndarray:
    """``scipy.ndimage.distance_transform_edt(mask, sampling=sampling)``: the distance of
    each non-zero element to the nearest zero one (in ``sampling`` units per axis).

    Examples
    --------
    >>> distance_transform_edt(np.array([0, 1, 1, 1, 0]), (2.0,)).tolist()
    [0.0, 2.0, 4.0, 2.0, 0.0]
    """
    # scipy 1.17's distance_transform_edt (distances only), step by step
    data = np.atleast_1d(np.where(mask, 1, 0).astype(np.int8))
    if sampling is not None:
        seq = list(sampling) if not isinstance(sampling, str) and np.iterable(sampling) else [sampling] * data.ndim
        if len(seq) != data.ndim:
            raise RuntimeError("sequence argument must have length equal to input rank")
        sampling = np.asarray(seq, dtype=np.float64)
        if not sampling.flags.contiguous:
            sampling = sampling.copy()
    ft = np.zeros((data.ndim,) + data.shape, dtype=np.int32)
    _feature_transform()(data, sampling, ft)
    dt = ft - np.indices(data.shape, dtype=ft.dtype)
    dt = dt.astype(np.float64)
    if sampling is not None:
        for ii in range(len(sampling)):
            dt[ii, ...] *= sampling[ii]
    np.multiply(dt, dt, dt)
    dt = np.add.reduce(dt, axis=0)
    return np.sqrt(dt)
