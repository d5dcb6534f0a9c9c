"""Overlap and surface-distance metrics between two binary masks, in millimetres.

Pure numpy/scipy; every function works on masks of two or three dimensions (a volume
``(slice, row, col)`` or one slice ``(row, col)``) with one voxel size per array axis.

Surface models (:class:`Surface`)
---------------------------------
``surfels`` (the default)
    Surface elements with their areas, as DeepMind's ``surface-distance`` computes them
    (Nikolov et al. 2018, arXiv:1809.04430): surfels on the voxel corners, each weighted by
    the area of the marching-cubes surface in its 2×2×2 cube (contour elements weighted by
    their length in 2-D); distances corner to corner. See :mod:`.surfels`.
``voxels``
    Surface voxels, each counted once (MONAI's default without sub-voxels); distances voxel
    centre to voxel centre. See :mod:`.voxels`.

Definitions (``d(A->B)``: the distances of A's surface elements to B's surface; ``w``: their
areas with surfels, 1 each with voxels; ``tau``: the tolerance)
-----------------------------------------------------------------------------------------
Hausdorff distance (HD)
    ``max(max d(A->B), max d(B->A))``.
HD95
    ``max(P95(d(A->B)), P95(d(B->A)))``. Surfels: the area-weighted percentile of
    ``compute_robust_hausdorff`` (the smallest distance whose cumulative area share reaches
    95 %). Voxels: ``numpy.percentile`` (linear interpolation), as MONAI.
Mean surface distance (MSD)
    Both directions pooled, weighted: ``(sum w d(A->B) + sum w d(B->A)) / (sum w_A + sum w_B)``.
    With surfels this is DeepMind's two ``compute_average_surface_distance`` values averaged
    with the surface areas as weights.
Surface Dice at tolerance tau (Nikolov et al. 2018)
    ``(sum w[d(A->B) <= tau] + sum w[d(B->A) <= tau]) / (sum w_A + sum w_B)``, as
    ``compute_surface_dice_at_tolerance``; a distance equal to tau within
    ``DISTANCE_EPS_MM`` counts as within it.
Added path length (APL; Vaassen et al. 2020, Phys. Imaging Radiat. Oncol. 13:1-6)
    Slice by slice along ``axis``, the length (mm) of the reference contour that lies
    farther than tau (in-plane) from the test contour, i.e. the part a person would have
    to draw; summed over slices. Surfels: the contour is the slice's 2-D contour elements
    (marching squares through the pixel corners) with their lengths, distances to the test
    slice's elements. Voxels: the contour pixels (a 4-neighbour outside), each as long as
    its pixel edges facing outside (crack length), distances to the test contour pixels.
    Vaassen et al. count contour pixels times the pixel size; a length of contour elements
    measures the same path without the undercount of pixel counting on oblique edges.

Empty masks
-----------
Both empty: Dice 1, HD/HD95/MSD 0, surface Dice 1, APL 0 (the two agree perfectly).
Exactly one empty: Dice 0, surface Dice 0, HD/HD95/MSD ``inf`` (no finite distance exists;
write them as JSON ``null``). APL with an empty test is the full reference contour length;
with an empty reference it is 0 (nothing to add).
"""

from __future__ import annotations

from collections.abc import Sequence
from enum import Enum

import numpy as np
from scipy import ndimage

from rotflow_cli.geometry import surfels as _surfels
from rotflow_cli.geometry import voxels as _voxels
from rotflow_cli.geometry.voxels import surface

__all__ = [
    "Surface",
    "dice",
    "surface",
    "surface_distances",
    "hausdorff",
    "hd95",
    "mean_surface_distance",
    "surface_dice",
    "added_path_length",
    "volume_ml",
    "surface_metrics",
    "inplane_surface_metrics",
    "DISTANCE_EPS_MM",
]

#: A distance within this many mm of the tolerance counts as within it, so that the
#: result does not depend on how the distance transform rounds ``sqrt``.
DISTANCE_EPS_MM = 1e-9


class Surface(str, Enum):
    """Surface model of the distance metrics (see the module docstring)."""

    SURFELS = "surfels"
    VOXELS = "voxels"

    @classmethod
    def coerce(cls, value: Surface | str) -> Surface:
        try:
            return cls(value)
        except ValueError:
            valid = ", ".join(m.value for m in cls)
            raise ValueError(f"surface must be one of {valid}, got {value!r}") from None


#: Surface model of every function here when none is given.
DEFAULT_SURFACE = Surface.SURFELS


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


def _check_tolerance(tolerance_mm: float) -> None:
    if not (tolerance_mm >= 0 and np.isfinite(tolerance_mm)):
        raise ValueError(f"tolerance_mm must be >= 0, got {tolerance_mm}")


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


def _weighted(a, b, sp, on, surface_: Surface):
    """``(d_ab, w_a, d_ba, w_b)`` of the chosen surface model."""
    if surface_ is Surface.SURFELS:
        sd = _surfels.surfel_distances(a, b, sp, on=on)
        return sd.d_ab, sd.area_a, sd.d_ba, sd.area_b
    dab, dba = _voxels.surface_voxel_distances(a, b, sp, on=on)
    return dab, np.ones(dab.size), dba, np.ones(dba.size)


def _percentile(d: np.ndarray, w: np.ndarray, q: float, surface_: Surface) -> float:
    if surface_ is Surface.SURFELS:
        return _surfels.weighted_percentile(d, w, q)
    if np.isinf(d).any():  # interpolating towards an infinite distance: infinite, not NaN
        with np.errstate(invalid="ignore"):
            v = float(np.percentile(d, q))
        return np.inf if np.isnan(v) else v
    return float(np.percentile(d, q))


def surface_distances(
    a: np.ndarray, b: np.ndarray, spacing: Sequence[float], *, surface: Surface | str = DEFAULT_SURFACE
) -> np.ndarray:
    """Directed distances (mm) from each surface element of ``a`` to the surface of ``b``.

    Parameters
    ----------
    a, b : ndarray of bool, same shape
    spacing : sequence of float
        Voxel size in mm per array axis.
    surface : Surface or str
        Surface model: surfels (their corners) or surface voxels.

    Returns
    -------
    distances : ndarray of shape (N,)
        One value per surface element of ``a``; empty when ``a`` is empty, all ``inf``
        when ``b`` is empty and ``a`` is not.

    Examples
    --------
    >>> a = np.zeros((1, 6), bool); a[0, 0] = True
    >>> b = np.zeros((1, 6), bool); b[0, 3:5] = True
    >>> surface_distances(a, b, (1.0, 2.0), surface="voxels").tolist()
    [6.0]
    >>> surface_distances(a, b, (1.0, 2.0), surface="surfels").tolist()  # the four corners of a's pixel
    [6.0, 4.0, 6.0, 4.0]
    """
    a, b, sp = _check_pair(a, b, spacing)
    return _weighted(a, b, sp, None, Surface.coerce(surface))[0]


def _empty_cases(a: np.ndarray, b: np.ndarray) -> float | None:
    ea, eb = not a.any(), not b.any()
    if ea and eb:
        return 0.0
    if ea or eb:
        return float("inf")
    return None


def hausdorff(
    a: np.ndarray, b: np.ndarray, spacing: Sequence[float], *, percentile: float = 100.0,
    surface: Surface | str = DEFAULT_SURFACE,
) -> float:
    """Symmetric (percentile) Hausdorff distance in mm: max of the two directed percentiles.

    ``percentile=100`` is the Hausdorff distance, 95 is HD95. 0 when both masks are empty,
    ``inf`` when exactly one is.
    """
    a, b, sp = _check_pair(a, b, spacing)
    special = _empty_cases(a, b)
    if special is not None:
        return special
    s = Surface.coerce(surface)
    dab, wa, dba, wb = _weighted(a, b, sp, None, s)
    if percentile >= 100:
        return float(max(dab.max(), dba.max()))
    return max(_percentile(dab, wa, percentile, s), _percentile(dba, wb, percentile, s))


def hd95(
    a: np.ndarray, b: np.ndarray, spacing: Sequence[float], *, surface: Surface | str = DEFAULT_SURFACE
) -> float:
    """95th-percentile Hausdorff distance in mm (see the module docstring).

    Examples
    --------
    >>> a = np.zeros((3, 8), bool); a[1, 1:3] = True
    >>> b = np.zeros((3, 8), bool); b[1, 4:6] = True
    >>> hd95(a, b, (1.0, 0.5), surface="voxels")  # [1.5, 1.0] both ways, P95 interpolated
    1.475
    >>> hd95(a, b, (1.0, 0.5), surface="surfels")  # corners 1.5 mm apart at most
    1.5
    """
    return hausdorff(a, b, spacing, percentile=95.0, surface=surface)


def mean_surface_distance(
    a: np.ndarray, b: np.ndarray, spacing: Sequence[float], *, surface: Surface | str = DEFAULT_SURFACE
) -> float:
    """Mean of both directed surface-distance sets pooled (area-weighted with surfels), in mm.

    Examples
    --------
    >>> a = np.zeros((1, 8), bool); a[0, 1] = True
    >>> b = np.zeros((1, 8), bool); b[0, 1:3] = True
    >>> mean_surface_distance(a, b, (1.0, 1.0), surface="voxels")
    0.3333333333333333
    """
    return surface_metrics(a, b, spacing, 0.0, surface=surface)["msd_mm"]


def surface_dice(
    a: np.ndarray, b: np.ndarray, spacing: Sequence[float], tolerance_mm: float,
    *, surface: Surface | str = DEFAULT_SURFACE,
) -> float:
    """Share of both surfaces (by area with surfels) within ``tolerance_mm`` of the other.

    Examples
    --------
    >>> a = np.zeros((1, 8), bool); a[0, 1] = True
    >>> b = np.zeros((1, 8), bool); b[0, 1:4] = True
    >>> surface_dice(a, b, (1.0, 1.0), 1.0, surface="voxels")  # d(a->b) = [0], d(b->a) = [0, 1, 2]
    0.75
    """
    return surface_metrics(a, b, spacing, tolerance_mm, surface=surface)["surface_dice"]


def surface_metrics(
    a: np.ndarray, b: np.ndarray, spacing: Sequence[float], tolerance_mm: float,
    *, on: np.ndarray | None = None, surface: Surface | str = DEFAULT_SURFACE,
) -> dict[str, float]:
    """HD, HD95, MSD and surface Dice from one computation of the surface distances.

    ``on`` (bool, one per index of axis 0): only the surface on those slices counts,
    measured against the other mask's whole surface (the leave-slices-out scoring of a
    fill; how a surfel between two slices is shared is in
    :func:`.surfels.surfel_distances`); both masks without surface there -> 0 mm, surface
    Dice 1.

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
    >>> surface_metrics(a, b, (1.0, 1.0), 0.5, surface="voxels")["surface_dice"]
    0.6666666666666666
    """
    a, b, sp = _check_pair(a, b, spacing)
    _check_tolerance(tolerance_mm)
    s = Surface.coerce(surface)
    special = _empty_cases(a, b)
    if special is not None:
        sd = 1.0 if special == 0.0 else 0.0
        return {"hd_mm": special, "hd95_mm": special, "msd_mm": special, "surface_dice": sd}
    return _pooled(*_weighted(a, b, sp, on, s), tolerance_mm, s)


def inplane_surface_metrics(
    a: np.ndarray, b: np.ndarray, spacing: Sequence[float], tolerance_mm: float,
    *, on: np.ndarray | None = None, surface: Surface | str = DEFAULT_SURFACE,
) -> dict[str, float]:
    """HD, HD95, MSD and surface Dice of the in-plane contours of slices, pooled over them.

    On each slice along axis 0 (those ``on``, default all), the 2-D surface of one mask
    is measured against the other mask's contour on the *same* slice (surfels: the
    marching-squares elements weighted by their length; voxels: contour pixels, once
    each); the distances of all those slices are pooled as :func:`surface_metrics` pools
    a surface. This is how a fill is scored on the slices it made (``qa compare
    --drawn``): a slice's error is not absorbed by the drawn slices beside it. A slice
    where both masks are empty adds nothing; one where exactly one is empty makes its
    elements infinitely far (HD, HD95 and MSD ``inf``, surface Dice counts them missed),
    as an empty mask does for :func:`surface_metrics`.

    Examples
    --------
    >>> a = np.zeros((2, 6, 6), bool); a[:, 1:4, 1:4] = True
    >>> b = np.roll(a, 1, axis=2)  # every slice one column (2 mm) over
    >>> inplane_surface_metrics(a, b, (3.0, 1.0, 2.0), 0.0)["hd95_mm"]
    2.0
    """
    a, b, sp = _check_pair(a, b, spacing)
    if a.ndim != 3:
        raise ValueError(f"inplane_surface_metrics needs 3-D masks, got {a.ndim}-D")
    _check_tolerance(tolerance_mm)
    s = Surface.coerce(surface)
    sel = np.ones(a.shape[0], bool) if on is None else np.asarray(on, bool).reshape(-1)
    if sel.size != a.shape[0]:
        raise ValueError(f"on needs one value per slice ({a.shape[0]}), got {sel.size}")
    parts: list[list[np.ndarray]] = [[], [], [], []]
    for k in np.flatnonzero(sel & (a.any(axis=(1, 2)) | b.any(axis=(1, 2)))):
        for part, x in zip(parts, _weighted(a[k], b[k], sp[1:], None, s)):
            part.append(x)
    if not parts[0] and not parts[2]:
        return {"hd_mm": 0.0, "hd95_mm": 0.0, "msd_mm": 0.0, "surface_dice": 1.0}
    return _pooled(*(np.concatenate(p) if p else np.zeros(0) for p in parts), tolerance_mm, s)


def _pooled(dab, wa, dba, wb, tolerance_mm: float, s: Surface) -> dict[str, float]:
    """HD, HD95, MSD and surface Dice of two weighted sets of directed distances."""
    sides = [(d, w) for d, w in ((dab, wa), (dba, wb)) if d.size]
    if not sides:  # no surface on the selected slices in either mask
        return {"hd_mm": 0.0, "hd95_mm": 0.0, "msd_mm": 0.0, "surface_dice": 1.0}
    # One side without surface there (only with `on`): the other side's values alone.
    d = np.concatenate([d for d, _ in sides])
    w = np.concatenate([w for _, w in sides])
    total = float(w.sum())
    return {
        "hd_mm": float(d.max()),
        "hd95_mm": max(_percentile(dd, ww, 95.0, s) for dd, ww in sides),
        "msd_mm": float(np.dot(w, d) / total),
        "surface_dice": float(w[d <= tolerance_mm + DISTANCE_EPS_MM].sum() / total),
    }


def added_path_length(
    ref: np.ndarray,
    test: np.ndarray,
    spacing: Sequence[float],
    tolerance_mm: float,
    *,
    axis: int = 0,
    on: np.ndarray | None = None,
    surface: Surface | str = DEFAULT_SURFACE,
) -> float:
    """Added path length in mm: reference contour farther than the tolerance from the test.

    Slice by slice along ``axis`` (Vaassen et al. 2020; contour and length of each surface
    model in the module docstring), summed over the slices; ``on`` (bool, one per slice
    along ``axis``) limits the sum to those slices.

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
    >>> added_path_length(ref, np.zeros_like(ref), (3.0, 1.0, 2.0), 0.0, surface="voxels")
    12.0
    >>> round(added_path_length(ref, np.zeros_like(ref), (3.0, 1.0, 2.0), 0.0, surface="surfels"), 3)  # 4 corner cuts, 4 sides
    10.472
    >>> added_path_length(ref, ref, (3.0, 1.0, 2.0), 0.0, surface="surfels")
    0.0
    """
    ref, test, sp = _check_pair(ref, test, spacing)
    if ref.ndim != 3:
        raise ValueError(f"added_path_length needs 3-D masks, got {ref.ndim}-D")
    _check_tolerance(tolerance_mm)
    s = Surface.coerce(surface)
    ax = int(axis) % 3
    r = np.moveaxis(ref, ax, 0)
    t = np.moveaxis(test, ax, 0)
    sp2 = np.delete(sp, ax)
    lim = tolerance_mm + DISTANCE_EPS_MM
    if s is Surface.SURFELS:
        return _apl_surfels(r, t, sp2, lim, on)
    return _apl_voxels(r, t, sp2, lim, on)


def _apl_surfels(r: np.ndarray, t: np.ndarray, sp2: np.ndarray, lim: float, on) -> float:
    box = _voxels.bbox(r | t, pad=0)
    if box is None or not r.any():
        return 0.0
    rc, tc = r[box], t[box]
    table = _surfels.element_table(sp2)
    codes_r = _surfels.corner_codes(rc, axes=(1, 2))
    codes_t = _surfels.corner_codes(tc, axes=(1, 2))
    border_r = (codes_r != 0) & (codes_r != 15)
    border_t = (codes_t != 0) & (codes_t != 15)
    total = 0.0
    for k in range(rc.shape[0]):
        if not border_r[k].any() or (on is not None and not on[box[0].start + k]):
            continue
        length = table[codes_r[k][border_r[k]]]
        if not border_t[k].any():
            total += float(length.sum())
            continue
        d = ndimage.distance_transform_edt(~border_t[k], sampling=sp2)[border_r[k]]
        total += float(length[d > lim].sum())
    return total


def _apl_voxels(r: np.ndarray, t: np.ndarray, sp2: np.ndarray, lim: float, on) -> float:
    box = _voxels.bbox(r, pad=1)
    if box is None:
        return 0.0
    total = 0.0
    for k in range(box[0].start, box[0].stop):
        rs = r[k]
        if not rs.any() or (on is not None and not on[k]):
            continue
        # In-plane crop around both slices (margin 1, clipped: border rule of `surface`).
        b2 = _voxels.bbox(rs | t[k], pad=1)
        rs, ts = rs[b2], t[k][b2]
        sr, st = surface(rs), surface(ts)
        missed = sr & ~(_voxels.distance_map(sr.shape, st, sp2) <= lim)
        if missed.any():
            total += float(_voxels.edge_length(rs, sp2)[missed].sum())
    return total


def volume_ml(mask: np.ndarray, spacing: Sequence[float]) -> float:
    """Volume in millilitres (voxel count times voxel volume in mm³, / 1000).

    Examples
    --------
    >>> volume_ml(np.ones((10, 10, 10), bool), (1.0, 1.0, 2.0))
    2.0
    """
    return float(np.count_nonzero(mask)) * float(np.prod(np.asarray(spacing, dtype=float))) / 1000.0
