"""Whether a contour as drawn is a valid polygon (keyhole contours are).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely

__all__ = [
    "polygon_problems",
]



def polygon_problems(polygons: Sequence[np.ndarray]) -> list[str]:
    """Why each invalid polygon is invalid (shapely), for closed ``(K, 2)`` point arrays.

    Each array is one closed contour (outer boundary) as drawn; a self-intersecting
    contour, or one with fewer than three distinct points, is a problem. A keyhole
    contour (a hole joined to the outer boundary by a zero-width channel, a standard way
    to draw holes) touches itself but encloses exactly its area once: it is not one.

    Examples
    --------
    >>> bowtie = np.array([[0, 0], [2, 2], [2, 0], [0, 2]], float)
    >>> polygon_problems([bowtie])
    ['Self-intersection[1 1]']
    >>> keyhole = np.array([[0, 0], [9, 0], [9, 9], [0, 9], [0, 5], [3, 5], [3, 6], [6, 6],
    ...                     [6, 3], [3, 3], [3, 5], [0, 5]], float)
    >>> polygon_problems([keyhole])
    []
    """
    out = []
    for pts in polygons:
        pts = np.asarray(pts, float)
        if len(np.unique(pts, axis=0)) < 3:
            out.append(f"fewer than 3 distinct points ({len(pts)} given)")
            continue
        poly = shapely.Polygon(pts)
        if not poly.is_valid and not _is_keyhole(poly, pts):
            out.append(shapely.is_valid_reason(poly))
    return out


def _winding(pts: np.ndarray, x: float, y: float) -> int:
    """Winding number of the closed polygon ``pts`` around the point ``(x, y)``."""
    x0, y0 = pts[:, 0], pts[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    cross = (x1 - x0) * (y - y0) - (x - x0) * (y1 - y0)
    up = (y0 <= y) & (y1 > y) & (cross > 0)
    down = (y0 > y) & (y1 <= y) & (cross < 0)
    return int(up.sum()) - int(down.sum())


def _is_keyhole(poly, pts: np.ndarray) -> bool:
    """An invalid ring that only touches itself (keyhole channels, holes entered where they
    touch): cut into faces where it meets itself, every face it encloses is wound once, the
    same way. A crossing (bow-tie, a twisted lobe, however small) winds a face the other
    way; a loop drawn twice winds one twice."""
    line = shapely.LineString(np.vstack([pts, pts[:1]]))
    faces = shapely.get_parts(shapely.polygonize(shapely.get_parts(shapely.node(line))))
    signs = set()
    for f in faces:
        if f.area <= 0:
            continue
        x, y = f.representative_point().coords[0]
        w = _winding(pts, x, y)
        if abs(w) > 1:
            return False
        if w:
            signs.add(w)
    return len(signs) == 1
