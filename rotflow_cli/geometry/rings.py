"""A filled plane in contour space made fit to write as rings (issue 25.2).

The contour-space fill of a plane is the union of its pieces: flowed regions (a flowed
boundary may fold on itself; made valid it leaves needles and slivers chained at points),
shape-based masks contoured again on a local grid, and the part both drawn planes have.
The union is valid (shapely), but not every reader draws a valid geometry the same way: its
rings may touch one another at a point (a hole its outer boundary, two regions each other)
and a sliver of 0.01 mm^2 is a ring of its own. Readers that round points to whole pixels
(rt-utils with OpenCV) draw such a sliver as a line of pixels, and a needle too. Here the
geometry is opened by a small width (needles narrower than twice it go), polygons and holes
under ``min_area`` are dropped, and rings that still meet (or come within a writer's rounding
of one another) are parted by eroding the plane by that width. What is left: exterior and interior rings, each simple, none meeting another.
"""

from __future__ import annotations

import numpy as np
import shapely

__all__ = ["clean_polygonal", "rings_meet"]


def rings_meet(geom: shapely.Geometry, tolerance: float = 1e-3) -> bool:
    """Whether a ring of the polygonal ``geom`` meets itself, or comes within ``tolerance``
    (mm; a writer rounds points) of another ring.

    Examples
    --------
    >>> rings_meet(shapely.union_all([shapely.box(0, 0, 1, 1), shapely.box(1, 1, 2, 2)]))
    True
    >>> rings_meet(shapely.box(0, 0, 1, 1).difference(shapely.box(0.2, 0.2, 0.8, 0.8)))
    False
    """
    rings = _rings(geom)
    return not all(r.is_simple for r in rings) or bool(_meeting(rings, tolerance))


def clean_polygonal(
    geom: shapely.Geometry, *, min_area: float, width: float, tolerance: float = 1e-3
) -> shapely.Geometry:
    """``geom`` (polygonal, valid) without needles narrower than ``2 * width``, polygons
    and holes of less than ``min_area``, and rings that meet.

    The opening uses mitred joins: corners stay where they were, and the area changes only
    where something was narrower than ``2 * width``. Rings within ``tolerance`` (mm) of
    one another meet (:func:`rings_meet`: 1e-13 mm apart, a writer's rounding joins them);
    they are parted where they meet, by a disc of radius ``width`` taken out there (a hole
    that touches its outer ring opens into a notch), or, if that does not part them, by an
    erosion of the whole plane by ``width``.

    Examples
    --------
    A square with a needle 0.02 wide, and a sliver touching it at a corner:

    >>> sq = shapely.box(0, 0, 4, 4)
    >>> needle = shapely.box(4, 2, 9, 2.02)
    >>> sliver = shapely.Polygon([(4, 4), (5, 4.01), (5, 4.02)])
    >>> out = clean_polygonal(shapely.union_all([sq, needle, sliver]), min_area=0.25, width=0.05)
    >>> out.geom_type, round(out.area, 6), rings_meet(out)
    ('Polygon', 16.0, False)

    Two squares that touch at a corner are parted there:

    >>> two = shapely.union_all([sq, shapely.box(4, 4, 8, 8)])
    >>> out = clean_polygonal(two, min_area=0.25, width=0.05)
    >>> len(out.geoms), round(two.area - out.area, 4), rings_meet(out)
    (2, 0.0039, False)
    """
    if geom.is_empty:
        return geom
    if width > 0:
        geom = shapely.buffer(shapely.buffer(geom, -width, join_style="mitre"), width, join_style="mitre")
    geom = _drop_small(geom, min_area)
    if width <= 0:
        return geom
    for _ in range(3):
        rings = _rings(geom)
        if not all(r.is_simple for r in rings):
            break
        pairs = _meeting(rings, tolerance)
        if not pairs:
            return geom
        cuts = shapely.union_all(shapely.buffer([shapely.shortest_line(rings[i], rings[j]) for i, j in pairs], width))
        geom = _drop_small(shapely.difference(geom, cuts), min_area)
    if rings_meet(geom, tolerance):
        geom = _drop_small(shapely.buffer(geom, -width, join_style="mitre"), min_area)
    return geom


def _rings(geom: shapely.Geometry) -> list[shapely.LinearRing]:
    return [r for p in shapely.get_parts(geom) if isinstance(p, shapely.Polygon) and not p.is_empty
            for r in (p.exterior, *p.interiors)]


def _meeting(rings: list[shapely.LinearRing], tolerance: float) -> list[tuple[int, int]]:
    """The pairs of ``rings`` within ``tolerance`` of each other."""
    arr = np.array(rings, dtype=object)
    return [(i, i + 1 + int(j)) for i in range(len(arr) - 1)
            for j in np.flatnonzero(shapely.dwithin(arr[i], arr[i + 1 :], tolerance))]


def _drop_small(geom: shapely.Geometry, min_area: float) -> shapely.Geometry:
    polys = []
    for p in shapely.get_parts(geom):
        if not isinstance(p, shapely.Polygon) or p.is_empty or p.area < min_area:
            continue
        holes = [h for h in p.interiors if shapely.Polygon(h).area >= min_area]
        polys.append(p if len(holes) == len(p.interiors) else shapely.Polygon(p.exterior, holes))
    if not polys:
        return shapely.Polygon()
    return polys[0] if len(polys) == 1 else shapely.MultiPolygon(polys)
