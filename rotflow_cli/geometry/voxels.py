"""Surface voxels of masks and the distances between them: the voxel-count surface model.

The model of MONAI's surface metrics without sub-voxels (and of rotflow before surfels):
every surface voxel counts once, whatever its faces cover.

Surface
    The voxels of a mask with at least one face neighbour (6-neighbour in 3-D, 4-neighbour
    in 2-D) outside it; outside the array counts as outside, so voxels on the array border
    are surface voxels, and a one-voxel-thick mask is all surface.
Distance
    Centre to centre, Euclidean, in mm: voxel index times ``spacing`` per axis. The
    directed distance of a surface voxel of A to B is the distance to the nearest surface
    voxel of B (0 when the surfaces share that voxel).
Contour length (for the added path length)
    A contour pixel of a slice is as long as its pixel edges that face outside the mask
    (an edge between two pixels of one row is as long as the row spacing, one between two
    pixels of one column as long as the column spacing): the crack length.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

__all__ = ["bbox", "surface", "surface_voxel_distances", "edge_length", "distance_map"]


def bbox(mask: np.ndarray, pad: int = 1) -> tuple[slice, ...] | None:
    """Bounding box of ``mask``, grown by ``pad`` and clipped to the array (None if empty)."""
    if not mask.any():
        return None
    box = []
    for ax in range(mask.ndim):
        other = tuple(i for i in range(mask.ndim) if i != ax)
        idx = np.flatnonzero(mask.any(axis=other))
        box.append(slice(max(int(idx[0]) - pad, 0), min(int(idx[-1]) + pad + 1, mask.shape[ax])))
    return tuple(box)


def surface(mask: np.ndarray) -> np.ndarray:
    """Surface voxels: voxels of ``mask`` with a face neighbour outside it (or off the array).

    Parameters
    ----------
    mask : ndarray of bool, any shape

    Returns
    -------
    surface : ndarray of bool, same shape

    Examples
    --------
    >>> m = np.zeros((5, 5), bool); m[1:4, 1:4] = True
    >>> surface(m).astype(int)[1:4, 1:4]
    array([[1, 1, 1],
           [1, 0, 1],
           [1, 1, 1]])
    """
    mask = np.asarray(mask, dtype=bool)
    if mask.ndim == 0 or not mask.any():
        return np.zeros(mask.shape, dtype=bool)
    structure = ndimage.generate_binary_structure(mask.ndim, 1)
    inner = ndimage.binary_erosion(mask, structure=structure, border_value=0)
    return mask & ~inner


def _distances_between(sa: np.ndarray, sb: np.ndarray, sp: np.ndarray) -> np.ndarray:
    """Distances (mm) from every True voxel of ``sa`` to the nearest True voxel of ``sb``."""
    if not sa.any():
        return np.zeros(0)
    if not sb.any():
        return np.full(int(sa.sum()), np.inf)
    # Every voxel of both surfaces lies in the union box, so the EDT inside it is exact.
    box = bbox(sa | sb, pad=0)
    edt = ndimage.distance_transform_edt(~sb[box], sampling=sp)
    return edt[sa[box]]


def surface_voxel_distances(
    a: np.ndarray, b: np.ndarray, sp: np.ndarray, *, on: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Both directed distance sets ``(d(a->b), d(b->a))`` of surface voxels, in C order.

    ``on`` (bool, one per index of axis 0) keeps only the surface voxels on those slices;
    their distances are still to the whole other surface.
    """
    box = bbox(a | b, pad=1)
    if box is None:
        return np.zeros(0), np.zeros(0)
    # Crop with a one-voxel margin (clipped at the array border, where the border rule
    # of `surface` applies): the surfaces inside the crop are those of the full arrays.
    sa, sb = surface(a[box]), surface(b[box])
    if on is None:
        return _distances_between(sa, sb, sp), _distances_between(sb, sa, sp)
    sel = np.asarray(on, bool)[box[0]].reshape((-1,) + (1,) * (a.ndim - 1))
    return _distances_between(sa & sel, sb, sp), _distances_between(sb & sel, sa, sp)


def edge_length(mask2d: np.ndarray, sp2: np.ndarray) -> np.ndarray:
    """Per pixel of a 2-D mask: total length (mm) of its edges facing outside it."""
    padded = np.pad(mask2d, 1)
    out = np.zeros(mask2d.shape, dtype=float)
    core = padded[1:-1, 1:-1]
    # Neighbour above/below shares an edge running along the row: its length is col spacing.
    for nb, length in (
        (padded[:-2, 1:-1], sp2[1]),
        (padded[2:, 1:-1], sp2[1]),
        (padded[1:-1, :-2], sp2[0]),
        (padded[1:-1, 2:], sp2[0]),
    ):
        out += np.where(core & ~nb, length, 0.0)
    return out


def distance_map(shape: tuple[int, ...], sb: np.ndarray, sp: np.ndarray) -> np.ndarray:
    """Distance map (mm) to the nearest True voxel of ``sb`` (inf everywhere if none)."""
    if not sb.any():
        return np.full(shape, np.inf)
    return ndimage.distance_transform_edt(~sb, sampling=sp)
