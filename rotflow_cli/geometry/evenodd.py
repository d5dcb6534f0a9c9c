"""The even-odd region of closed polygons, exactly (shapely): what
:func:`rotflow_cli.geometry.raster.rasterize` fills with ``rule="evenodd"``, without pixels.

A point is inside when a ray from it crosses the polygons' edges an odd number of times:
contours on one plane combine as XOR (a contour inside another is a hole, one inside the
hole an island), a keyhole contour encloses its area once, a bow-tie both of its lobes, and a
loop traced twice nothing. As the pixel size goes to 0 the raster's area tends to this one's.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely

__all__ = ["evenodd_region"]


def evenodd_region(polygons: Sequence[np.ndarray]) -> shapely.Geometry:
    """The region inside an odd number of the closed polygons ``polygons``.

    Parameters
    ----------
    polygons : sequence of ndarray of shape (K, 2)
        Closed polygons (the last vertex joins the first), in any one 2-D coordinate system;
        those with fewer than 3 points enclose nothing.

    Returns
    -------
    shapely.Geometry
        A valid (Multi)Polygon, empty when nothing is inside, in the same coordinates.

    Examples
    --------
    A square with a square hole, given as two contours, and a bow-tie:

    >>> outer = np.array([[0, 0], [4, 0], [4, 4], [0, 4]], float)
    >>> evenodd_region([outer, outer / 2 + 1]).area
    12.0
    >>> evenodd_region([np.array([[0, 0], [2, 2], [2, 0], [0, 2]], float)]).area
    2.0
    """
    region = shapely.Polygon()
    for pts in polygons:
        pts = np.asarray(pts, float)
        if len(pts) < 3:
            continue
        poly = shapely.Polygon(pts)
        part = poly if poly.is_valid else _ring_region(pts)
        region = part if region.is_empty else shapely.symmetric_difference(region, part)
    return _polygonal(region)


def _ring_region(pts: np.ndarray) -> shapely.Geometry:
    """Even-odd region of one ring that touches or crosses itself: the faces of its noded
    linework that a ray from their inside leaves across an odd number of its edges."""
    line = shapely.LineString(np.vstack([pts, pts[:1]]))
    faces = shapely.get_parts(shapely.polygonize(shapely.get_parts(shapely.node(line))))
    faces = faces[shapely.area(faces) > 0]
    if not faces.size:
        return shapely.Polygon()
    inside = [_crossings(pts, *shapely.get_coordinates(shapely.point_on_surface(f))[0]) % 2 == 1 for f in faces]
    return shapely.union_all(faces[np.asarray(inside, bool)])


def _crossings(pts: np.ndarray, x: float, y: float) -> int:
    """How many edges of the closed polygon ``pts`` a ray from ``(x, y)`` towards +x crosses
    (half-open in y, as the raster counts them)."""
    x0, y0 = pts[:, 0], pts[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    spans = (y0 <= y) != (y1 <= y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xc = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    return int(np.count_nonzero(spans & (xc > x)))


def _polygonal(geom) -> shapely.Geometry:
    """The polygons of ``geom`` (a symmetric difference can leave lines and points)."""
    parts = [g for g in shapely.get_parts(geom) if isinstance(g, shapely.Polygon) and not g.is_empty]
    if not parts:
        return shapely.Polygon()
    return parts[0] if len(parts) == 1 else shapely.MultiPolygon(parts)
