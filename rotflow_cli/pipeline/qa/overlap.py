"""Exact overlap of RTSTRUCT contours, plane by plane, for ``qa compare`` without a CT.

Without a CT, two RTSTRUCTs are compared on the planes their contours lie on
(:func:`~rotflow_cli.pipeline.qa.structures.contour_grid`). Their masks on that grid (0.5 mm
pixels) still give the surface distances, but Dice and volumes come from the contours
themselves: on each plane, a structure is the even-odd region of its contours
(:func:`~rotflow_cli.geometry.evenodd.evenodd_region`, the rule the masks are rasterised by),
and the areas of the two regions and of their intersection are computed by shapely. Pooled
over planes, each plane a slab of the plane spacing's thickness:

    Dice = 2 Σ_k |R_k ∩ T_k| / Σ_k (|R_k| + |T_k|),   volume = Σ_k |R_k| × spacing.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely

from rotflow_cli.geometry.evenodd import evenodd_region

__all__ = [
    "PlaneAreas",
    "plane_areas",
    "rtstruct_regions",
]


@dataclass(frozen=True)
class PlaneAreas:
    """Exact areas (mm²) of one structure on each plane of the grid: ``ref``, ``test`` and
    ``both`` (their intersection), arrays of shape ``(Z,)``, and the planes' thickness (mm).

    Examples
    --------
    >>> a = PlaneAreas(np.array([4.0, 0.0]), np.array([2.0, 2.0]), np.array([2.0, 0.0]), 2.5)
    >>> round(a.dice(), 3), a.plane_dice().tolist(), a.volumes_ml()
    (0.5, [0.6666666666666666, 0.0], (0.01, 0.01))
    """

    ref: np.ndarray
    test: np.ndarray
    both: np.ndarray
    thickness_mm: float

    def dice(self, on: np.ndarray | None = None) -> float:
        """Dice pooled over the planes ``on`` (bool, one per plane; all by default); 1.0 when
        both are empty there, as :func:`~rotflow_cli.geometry.metrics.dice`."""
        sel = slice(None) if on is None else np.asarray(on, bool)
        total = float(self.ref[sel].sum() + self.test[sel].sum())
        return 1.0 if total == 0 else min(1.0, 2.0 * float(self.both[sel].sum()) / total)

    def plane_dice(self) -> np.ndarray:
        """Dice of each plane (1.0 where both are empty)."""
        total = self.ref + self.test
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(total > 0, np.minimum(1.0, 2.0 * self.both / total), 1.0)

    def volumes_ml(self) -> tuple[float, float]:
        """Volumes (ml) of reference and test: area times the plane thickness, summed."""
        return (float(self.ref.sum()) * self.thickness_mm / 1000.0,
                float(self.test.sum()) * self.thickness_mm / 1000.0)


def rtstruct_regions(path: Path | str, grid, *, only: set[str] | None = None) -> dict[str, dict[int, shapely.Geometry]]:
    """Each ROI of the RTSTRUCT ``path`` as ``{plane index: region}`` on the planes of ``grid``
    (a :class:`~rotflow_cli.io.dicom_ct.SliceGeometry`), in its pixel ``(row, col)``
    coordinates: the even-odd region of the ROI's contours on that plane. ROIs are named (and
    assigned to planes) as their masks are
    (:func:`~rotflow_cli.pipeline.rtstruct.convert.roi_plane_polygons`); ``only`` keeps those names."""
    from rotflow_cli.io.rtstruct import read_rtstruct
    from rotflow_cli.pipeline.rtstruct.convert import roi_plane_polygons

    rs = read_rtstruct(path)
    rois = None if only is None else [r.name for r in rs.rois if r.name in only]
    polygons = roi_plane_polygons(rs, grid, rois=rois)
    return {name: {k: evenodd_region(p) for k, p in planes.items()} for name, planes in polygons.items()}


def plane_areas(
    ref: Mapping[int, shapely.Geometry] | None, test: Mapping[int, shapely.Geometry] | None,
    planes: int, spacing: Sequence[float],
) -> PlaneAreas:
    """The :class:`PlaneAreas` of two structures' regions (``{plane: region}`` in pixel
    coordinates, None for a structure absent from one input) on ``planes`` planes, with
    ``spacing`` the grid's ``(plane, row, col)`` spacing in mm."""
    empty = shapely.Polygon()
    r = np.full(planes, empty, dtype=object)
    t = np.full(planes, empty, dtype=object)
    for k, g in (ref or {}).items():
        r[k] = g
    for k, g in (test or {}).items():
        t[k] = g
    px_mm2 = float(spacing[1]) * float(spacing[2])
    return PlaneAreas(
        ref=shapely.area(r) * px_mm2, test=shapely.area(t) * px_mm2,
        both=shapely.area(shapely.intersection(r, t)) * px_mm2, thickness_mm=float(spacing[0]),
    )
