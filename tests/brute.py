"""Brute-force references shared by the metric and voxel tests: written out voxel by voxel,
sharing no code with rotflow_cli."""

from __future__ import annotations

import itertools

import numpy as np
from scipy.spatial.distance import cdist


def surface(mask: np.ndarray) -> np.ndarray:
    """Voxels of ``mask`` (nonzero) with a face neighbour outside it or off the array."""
    mask = np.asarray(mask) != 0
    out = np.zeros(mask.shape, bool)
    for idx in itertools.product(*[range(n) for n in mask.shape]):
        if not mask[idx]:
            continue
        for ax in range(mask.ndim):
            for step in (-1, 1):
                nb = list(idx)
                nb[ax] += step
                if not 0 <= nb[ax] < mask.shape[ax] or not mask[tuple(nb)]:
                    out[idx] = True
    return out


def directed(sa: np.ndarray, sb: np.ndarray, sp) -> np.ndarray:
    """Distance (mm) of every True voxel of ``sa`` (C order) to the nearest True voxel of ``sb``."""
    pa = np.argwhere(sa) * np.asarray(sp, float)
    pb = np.argwhere(sb) * np.asarray(sp, float)
    if len(pa) == 0:
        return np.zeros(0)
    if len(pb) == 0:
        return np.full(len(pa), np.inf)
    return cdist(pa, pb).min(axis=1)
