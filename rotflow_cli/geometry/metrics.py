"""Overlap and surface-distance metrics between two binary masks, in millimetres.

Pure numpy/scipy; every function works on masks of any dimension (a volume
``(slice, row, col)`` or one slice ``(row, col)``) with one voxel size per array axis.

Definitions
-----------
Surface
    The surface of a mask is the set of its voxels that have at least one face
    neighbour (6-neighbour in 3-D, 4-neighbour in 2-D) outside the mask. Outside the
    array counts as outside the mask, so voxels on the array border are surface voxels.
    A one-voxel-thick mask is all surface.
Distance
    Centre to centre, Euclidean, in mm: voxel index times ``spacing`` per axis. The
    directed distance of a surface voxel of A to B is the distance to the nearest
    surface voxel of B (0 when the surfaces share that voxel).
HD95
    ``max(P95(d(A->B)), P95(d(B->A)))``, the larger of the two directed 95th
    percentiles (``numpy.percentile``, linear interpolation), as in MONAI and the
    DeepMind ``surface-distance`` package (unweighted: every surface voxel counts once).
Mean surface distance (MSD)
    Mean of both directed distance sets pooled:
    ``(sum d(A->B) + sum d(B->A)) / (|dA| + |dB|)``.
Surface Dice at tolerance tau
    ``(#{d(A->B) <= tau} + #{d(B->A) <= tau}) / (|dA| + |dB|)``, counting surface voxels
    (a distance equal to tau, within ``DISTANCE_EPS_MM``, is within it).
Added path length (APL)
    Slice-wise along ``axis``: on each slice, the 2-D contour of the reference (pixels with
    a 4-neighbour outside, as above) is compared with the 2-D contour of the test; a
    reference contour pixel farther than ``tolerance_mm`` (in-plane, centre to centre) from
    every test contour pixel must be drawn by hand. Its length is the total length of its
    pixel edges that face outside the reference (an edge between two pixels of the same row
    is as long as the row spacing, one between two pixels of the same column as long as the
    column spacing), so APL is the crack length of the missed contour, in mm.

Empty masks
-----------
Both empty: Dice 1, HD95 0, MSD 0, surface Dice 1, APL 0 (the two agree perfectly).
Exactly one empty: Dice 0, surface Dice 0, HD95 and MSD ``inf`` (no finite distance
exists; write them as JSON ``null``). APL with an empty test is the full reference
contour length; with an empty reference it is 0 (nothing to add).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy import ndimage

__all__ = [
    "dice",
    "surface",
    "surface_distances",
    "symmetric_surface_distances",
    "hausdorff",
    "hd95",
    "mean_surface_distance",
    "surface_dice",
    "added_path_length",
    "volume_ml",
    "surface_metrics",
    "DISTANCE_EPS_MM",
]

#: A distance within this many mm of the tolerance counts as within it, so that the
#: result does not depend on how the distance transform rounds ``sqrt``.
DISTANCE_EPS_MM = 1e-9


def _check_pair(a, b, spacing) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a = np.asarray(a, dtype=bool)
    b = np.asarray(b, dtype=bool)
    if a.shape != b.shape:
        raise ValueError(f"masks must have the same shape, got {a.shape} and {b.shape}")
    sp = np.asarray(spacing, dtype=float).reshape(-1)
    if sp.size != a.ndim:
        raise ValueError(f"spacing needs one value per axis ({a.ndim}), got {sp.size}")
    if not np.all(np.isfinite(sp)) or np.any(sp <= 0):
        raise ValueError(f"spacing must be positive and finite, got {sp.tolist()}")
    return a, b, sp


def _bbox(mask: np.ndarray, pad: int = 1) -> tuple[slice, ...] | None:
    """Bounding box of ``mask``, grown by ``pad`` and clipped to the array."""
    if not mask.any():
        return None
    box = []
    for ax in range(mask.ndim):
        other = tuple(i for i in range(mask.ndim) if i != ax)
        idx = np.flatnonzero(mask.any(axis=other))
        box.append(slice(max(int(idx[0]) - pad, 0), min(int(idx[-1]) + pad + 1, mask.shape[ax])))
    return tuple(box)


def dice(a: np.ndarray, b: np.ndarray) -> float:
    """Dice coefficient ``2|A∩B| / (|A|+|B|)``; 1.0 when both masks are empty.

    Examples
    --------
    >>> a = np.array([1, 1, 0, 0], bool); b = np.array([0, 1, 1, 0], bool)
    >>> dice(a, b)
    0.5
    >>> dice(np.zeros(3, bool), np.zeros(3, bool))
    1.0
    """
    a = np.asarray(a, dtype=bool)
    b = np.asarray(b, dtype=bool)
    if a.shape != b.shape:
        raise ValueError(f"masks must have the same shape, got {a.shape} and {b.shape}")
    total = int(a.sum()) + int(b.sum())
    if total == 0:
        return 1.0
    return 2.0 * int(np.logical_and(a, b).sum()) / total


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
    box = _bbox(sa | sb, pad=0)
    a, b = sa[box], sb[box]
    edt = ndimage.distance_transform_edt(~b, sampling=sp)
    return edt[a]


def surface_distances(
    a: np.ndarray, b: np.ndarray, spacing: Sequence[float]
) -> np.ndarray:
    """Directed distances (mm) from each surface voxel of ``a`` to the surface of ``b``.

    Parameters
    ----------
    a, b : ndarray of bool, same shape
    spacing : sequence of float
        Voxel size in mm per array axis.

    Returns
    -------
    distances : ndarray of shape (N,)
        One value per surface voxel of ``a`` (in C order); empty when ``a`` is empty,
        all ``inf`` when ``b`` is empty and ``a`` is not.

    Examples
    --------
    >>> a = np.zeros((1, 6), bool); a[0, 0] = True
    >>> b = np.zeros((1, 6), bool); b[0, 3:5] = True
    >>> surface_distances(a, b, (1.0, 2.0)).tolist()
    [6.0]
    """
    return symmetric_surface_distances(a, b, spacing)[0]


def symmetric_surface_distances(
    a: np.ndarray, b: np.ndarray, spacing: Sequence[float], *, on: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Both directed distance sets ``(d(a->b), d(b->a))``, surfaces computed once.

    ``on`` (bool, one per index of axis 0) keeps only the surface voxels on those slices;
    their distances are still to the whole other surface.
    """
    a, b, sp = _check_pair(a, b, spacing)
    box = _bbox(a | b, pad=1)
    if box is None:
        return np.zeros(0), np.zeros(0)
    # Crop with a one-voxel margin (clipped at the array border, where the border rule
    # of `surface` applies): the surfaces inside the crop are those of the full arrays.
    sa, sb = surface(a[box]), surface(b[box])
    if on is None:
        return _distances_between(sa, sb, sp), _distances_between(sb, sa, sp)
    sel = np.asarray(on, bool)[box[0]].reshape((-1,) + (1,) * (a.ndim - 1))
    return _distances_between(sa & sel, sb, sp), _distances_between(sb & sel, sa, sp)


def _empty_cases(a: np.ndarray, b: np.ndarray) -> float | None:
    ea, eb = not a.any(), not b.any()
    if ea and eb:
        return 0.0
    if ea or eb:
        return float("inf")
    return None


def hausdorff(
    a: np.ndarray, b: np.ndarray, spacing: Sequence[float], *, percentile: float = 100.0
) -> float:
    """Symmetric (percentile) Hausdorff distance in mm: max of the two directed percentiles.

    ``percentile=100`` is the Hausdorff distance, 95 is HD95. 0 when both masks are empty,
    ``inf`` when exactly one is.
    """
    a, b, sp = _check_pair(a, b, spacing)
    special = _empty_cases(a, b)
    if special is not None:
        return special
    dab, dba = symmetric_surface_distances(a, b, sp)
    return float(max(np.percentile(dab, percentile), np.percentile(dba, percentile)))


def hd95(a: np.ndarray, b: np.ndarray, spacing: Sequence[float]) -> float:
    """95th-percentile Hausdorff distance in mm (see the module docstring).

    Examples
    --------
    >>> a = np.zeros((3, 8), bool); a[1, 1:3] = True
    >>> b = np.zeros((3, 8), bool); b[1, 4:6] = True
    >>> hd95(a, b, (1.0, 0.5))  # directed distances [1.5, 1.0] both ways, P95 by interpolation
    1.475
    """
    return hausdorff(a, b, spacing, percentile=95.0)


def mean_surface_distance(a: np.ndarray, b: np.ndarray, spacing: Sequence[float]) -> float:
    """Mean of both directed surface-distance sets pooled, in mm.

    Examples
    --------
    >>> a = np.zeros((1, 8), bool); a[0, 1] = True
    >>> b = np.zeros((1, 8), bool); b[0, 1:3] = True
    >>> mean_surface_distance(a, b, (1.0, 1.0))
    0.3333333333333333
    """
    a, b, sp = _check_pair(a, b, spacing)
    special = _empty_cases(a, b)
    if special is not None:
        return special
    dab, dba = symmetric_surface_distances(a, b, sp)
    return float((dab.sum() + dba.sum()) / (dab.size + dba.size))


def surface_dice(
    a: np.ndarray, b: np.ndarray, spacing: Sequence[float], tolerance_mm: float
) -> float:
    """Fraction of both surfaces within ``tolerance_mm`` of the other surface.

    Examples
    --------
    >>> a = np.zeros((1, 8), bool); a[0, 1] = True
    >>> b = np.zeros((1, 8), bool); b[0, 1:4] = True
    >>> surface_dice(a, b, (1.0, 1.0), 1.0)  # d(a->b) = [0], d(b->a) = [0, 1, 2]
    0.75
    """
    a, b, sp = _check_pair(a, b, spacing)
    if tolerance_mm < 0 or not np.isfinite(tolerance_mm):
        raise ValueError(f"tolerance_mm must be >= 0, got {tolerance_mm}")
    ea, eb = not a.any(), not b.any()
    if ea and eb:
        return 1.0
    if ea or eb:
        return 0.0
    dab, dba = symmetric_surface_distances(a, b, sp)
    lim = tolerance_mm + DISTANCE_EPS_MM
    ok = int((dab <= lim).sum()) + int((dba <= lim).sum())
    return ok / (dab.size + dba.size)


def surface_metrics(
    a: np.ndarray, b: np.ndarray, spacing: Sequence[float], tolerance_mm: float,
    *, on: np.ndarray | None = None,
) -> dict[str, float]:
    """HD, HD95, MSD and surface Dice from one computation of the surface distances.

    ``on`` (bool, one per index of axis 0): only the surface voxels on those slices count,
    measured against the other mask's whole surface (the leave-slices-out scoring of a
    fill); both masks without surface there -> 0 mm, surface Dice 1.

    Returns
    -------
    metrics : dict
        ``{"hd_mm", "hd95_mm", "msd_mm", "surface_dice"}``, the same values as
        :func:`hausdorff`, :func:`hd95`, :func:`mean_surface_distance` and
        :func:`surface_dice`.

    Examples
    --------
    >>> a = np.zeros((1, 8), bool); a[0, 1] = True
    >>> b = np.zeros((1, 8), bool); b[0, 1:3] = True
    >>> surface_metrics(a, b, (1.0, 1.0), 0.5)["surface_dice"]
    0.6666666666666666
    """
    a, b, sp = _check_pair(a, b, spacing)
    special = _empty_cases(a, b)
    if special is not None:
        sd = 1.0 if special == 0.0 else 0.0
        return {"hd_mm": special, "hd95_mm": special, "msd_mm": special, "surface_dice": sd}
    dab, dba = symmetric_surface_distances(a, b, sp, on=on)
    n = dab.size + dba.size
    if n == 0:  # no surface on the selected slices in either mask
        return {"hd_mm": 0.0, "hd95_mm": 0.0, "msd_mm": 0.0, "surface_dice": 1.0}
    if not dab.size or not dba.size:  # one side has no surface there: pool what there is
        d = dab if dab.size else dba
        return {
            "hd_mm": float(d.max()), "hd95_mm": float(np.percentile(d, 95)), "msd_mm": float(d.mean()),
            "surface_dice": int((d <= tolerance_mm + DISTANCE_EPS_MM).sum()) / d.size,
        }
    lim = tolerance_mm + DISTANCE_EPS_MM
    return {
        "hd_mm": float(max(dab.max(), dba.max())),
        "hd95_mm": float(max(np.percentile(dab, 95), np.percentile(dba, 95))),
        "msd_mm": float((dab.sum() + dba.sum()) / n),
        "surface_dice": (int((dab <= lim).sum()) + int((dba <= lim).sum())) / n,
    }


def _edge_length(mask2d: np.ndarray, sp2: np.ndarray) -> np.ndarray:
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


def added_path_length(
    ref: np.ndarray,
    test: np.ndarray,
    spacing: Sequence[float],
    tolerance_mm: float,
    *,
    axis: int = 0,
    on: np.ndarray | None = None,
) -> float:
    """Added path length in mm: reference contour farther than the tolerance from the test.

    ``on`` (bool, one per slice along ``axis``) limits the sum to those slices.

    Slice by slice along ``axis`` (see the module docstring for the contour and length
    definitions). The result is the sum over slices.

    Parameters
    ----------
    ref, test : ndarray of bool, shape (Z, Y, X)
    spacing : (float, float, float)
        Voxel size in mm per array axis.
    tolerance_mm : float
    axis : int
        Slice axis (array axis).

    Examples
    --------
    >>> ref = np.zeros((1, 4, 4), bool); ref[0, 1:3, 1:3] = True
    >>> added_path_length(ref, np.zeros_like(ref), (3.0, 1.0, 2.0), 0.0)
    12.0
    >>> added_path_length(ref, ref, (3.0, 1.0, 2.0), 0.0)
    0.0
    """
    ref, test, sp = _check_pair(ref, test, spacing)
    if ref.ndim != 3:
        raise ValueError(f"added_path_length needs 3-D masks, got {ref.ndim}-D")
    if tolerance_mm < 0 or not np.isfinite(tolerance_mm):
        raise ValueError(f"tolerance_mm must be >= 0, got {tolerance_mm}")
    ax = int(axis) % 3
    r = np.moveaxis(ref, ax, 0)
    t = np.moveaxis(test, ax, 0)
    sp2 = np.delete(sp, ax)
    box = _bbox(r, pad=1)
    if box is None:
        return 0.0
    total = 0.0
    for k in range(box[0].start, box[0].stop):
        rs = r[k]
        if not rs.any() or (on is not None and not on[k]):
            continue
        # In-plane crop around both slices (margin 1, clipped: border rule of `surface`).
        b2 = _bbox(rs | t[k], pad=1)
        rs, ts = rs[b2], t[k][b2]
        sr, st = surface(rs), surface(ts)
        missed = sr & ~(_distance_mask(sr, st, sp2) <= tolerance_mm + DISTANCE_EPS_MM)
        if missed.any():
            total += float(_edge_length(rs, sp2)[missed].sum())
    return total


def _distance_mask(sa: np.ndarray, sb: np.ndarray, sp: np.ndarray) -> np.ndarray:
    """Distance map (mm) to the nearest True voxel of ``sb`` (inf everywhere if none)."""
    if not sb.any():
        return np.full(sa.shape, np.inf)
    return ndimage.distance_transform_edt(~sb, sampling=sp)


def volume_ml(mask: np.ndarray, spacing: Sequence[float]) -> float:
    """Volume in millilitres (voxel count times voxel volume in mm³, / 1000).

    Examples
    --------
    >>> volume_ml(np.ones((10, 10, 10), bool), (1.0, 1.0, 2.0))
    2.0
    """
    return float(np.count_nonzero(mask)) * float(np.prod(np.asarray(spacing, dtype=float))) / 1000.0
