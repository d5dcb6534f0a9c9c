"""Contours of a binary slice (scikit-image marching squares) and the regions they bound."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely
from skimage import measure

from rotflow_cli.tolerances import MIN_CONTOUR_AREA_PX

__all__ = ["Region", "extract_contours", "extract_regions", "signed_area", "region_polygons"]


def signed_area(points: np.ndarray) -> float:
    """Shoelace area of a closed polygon of ``(a, b)`` points; positive when a->b is CCW.

    Examples
    --------
    >>> signed_area(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]))
    1.0
    """
    a, b = points[:, 0], points[:, 1]
    # sum over edges of a_i b_{i+1} - a_{i+1} b_i, the closing edge written out (no np.roll)
    return float(0.5 * (np.dot(a[:-1], b[1:]) - np.dot(a[1:], b[:-1]) + a[-1] * b[0] - a[0] * b[-1]))


@dataclass
class Region:
    """One connected piece of a slice: an outer boundary and the holes inside it.

    Attributes
    ----------
    outer : ndarray of shape (K, 2)
        Outer boundary, counter-clockwise in the coordinates it is given in.
    holes : list of ndarray of shape (Ki, 2)
        Hole boundaries, each clockwise.
    """

    outer: np.ndarray
    holes: list[np.ndarray] = field(default_factory=list)

    @property
    def area(self) -> float:
        return signed_area(self.outer) + sum(signed_area(h) for h in self.holes)

    @property
    def centroid(self) -> np.ndarray:
        return np.asarray(shapely.Polygon(self.outer).centroid.coords[0])

    def scaled(self, scale: np.ndarray) -> Region:
        """The same region with coordinates multiplied by ``scale`` (per column)."""
        return Region(self.outer * scale, [h * scale for h in self.holes])


def extract_contours(mask: np.ndarray) -> list[np.ndarray]:
    """Closed sub-pixel contours of a 2-D binary mask at level 0.5.

    The mask is padded by one pixel so every contour closes, even at the image
    border. Contours are ``(row, col)`` arrays without the repeated end point;
    outer boundaries have positive :func:`signed_area` in ``(col, row)`` order
    (counter-clockwise with x = col, y = row) and holes negative. Contours
    enclosing less than ``MIN_CONTOUR_AREA_PX`` are dropped.

    Parameters
    ----------
    mask : ndarray of shape (R, C)
        Binary slice.

    Returns
    -------
    contours : list of ndarray of shape (K, 2)

    Examples
    --------
    >>> m = np.zeros((5, 5), bool); m[1:4, 1:4] = True
    >>> [len(c) for c in extract_contours(m)]
    [12]
    """
    mask = np.asarray(mask, dtype=bool)
    if not mask.any():
        return []
    padded = np.pad(mask, 1).astype(np.float32)
    out = []
    for c in measure.find_contours(padded, 0.5):
        c = c[:-1] - 1.0 if np.allclose(c[0], c[-1]) else c - 1.0
        if len(c) < 3 or abs(signed_area(c[:, ::-1])) < MIN_CONTOUR_AREA_PX:
            continue
        out.append(c)
    return out


def extract_regions(mask: np.ndarray) -> list[Region]:
    """Regions (outer boundary with its holes) of a binary slice, in ``(x, y)`` pixels.

    Points are returned as ``(x, y) = (col, row)`` so that the outer boundary is
    counter-clockwise and holes clockwise. Each hole belongs to the smallest outer
    boundary that contains it; islands inside holes are regions of their own.

    Returns
    -------
    regions : list of Region
    """
    outers, holes = [], []
    for c in extract_contours(mask):
        xy = c[:, ::-1].copy()
        (outers if signed_area(xy) > 0 else holes).append(xy)
    regions = [Region(o) for o in outers]
    if holes and regions:
        polys = [shapely.Polygon(o) for o in outers]
        areas = np.array([p.area for p in polys])
        for h in holes:
            x, y = h[0]
            inside = np.array([shapely.contains_xy(p, x, y) for p in polys])
            if not inside.any():  # numerical corner case: nearest by distance
                inside = np.array([p.distance(shapely.Point(x, y)) for p in polys])
                regions[int(np.argmin(inside))].holes.append(h)
                continue
            best = int(np.argmin(np.where(inside, areas, np.inf)))
            regions[best].holes.append(h)
    return regions


def region_polygons(regions: list[Region]) -> list[np.ndarray]:
    """All boundaries of ``regions`` as a flat list, for even-odd rasterisation."""
    polys: list[np.ndarray] = []
    for r in regions:
        polys.append(r.outer)
        polys.extend(r.holes)
    return polys
