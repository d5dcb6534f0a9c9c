"""Contours of a binary slice (marching squares, as scikit-image's) and the regions they bound."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import shapely

from rotflow_cli.geometry.marching import closed_contours, closed_contours_stack
from rotflow_cli.tolerances import MIN_CONTOUR_AREA_PX

log = logging.getLogger(__name__)

__all__ = ["Region", "extract_contours", "extract_contours_stack", "extract_regions", "extract_regions_stack",
           "signed_area", "region_polygons", "keyhole", "region_rings"]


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
        import shapely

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
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if not rows.size:
        return []
    # marching squares over the mask's bounding box only (the same contours: the rows and
    # columns left out have no edge; coordinates are k + 0.5, exact after the shift back)
    r0, c0 = int(rows[0]), int(cols[0])
    box = mask[r0 : rows[-1] + 1, c0 : cols[-1] + 1]
    padded = np.zeros((box.shape[0] + 2, box.shape[1] + 2), dtype=bool)  # np.pad(box, 1), without its overhead
    padded[1:-1, 1:-1] = box
    shift = np.array([r0 - 1.0, c0 - 1.0])
    # skimage's find_contours, 2x faster (geometry.marching)
    return _kept(closed_contours(padded), shift)


def _kept(contours: list[np.ndarray], shift: np.ndarray) -> list[np.ndarray]:
    """The contours moved by ``shift``, without those under ``MIN_CONTOUR_AREA_PX``."""
    out = []
    for c in contours:
        c = c + shift
        if len(c) < 3 or abs(signed_area(c[:, ::-1])) < MIN_CONTOUR_AREA_PX:
            continue
        out.append(c)
    return out


#: :func:`extract_contours_stack` works on this many pixels at a time.
STACK_CHUNK_PX = 1 << 22


def extract_contours_stack(stack: np.ndarray) -> list[list[np.ndarray]]:
    """:func:`extract_contours` of each slice of a ``(K, R, C)`` stack, in one pass over
    chunks of slices (:func:`~rotflow_cli.geometry.marching.closed_contours_stack`): the
    same contours (their coordinates are exact half-pixels, whatever box they are found
    in), without some 45 numpy calls a slice."""
    stack = np.asarray(stack, dtype=bool)
    n, rows, cols = stack.shape
    step = max(1, STACK_CHUNK_PX // max((rows + 2) * (cols + 2), 1))
    shift = np.array([-1.0, -1.0])
    out: list[list[np.ndarray]] = []
    for lo in range(0, n, step):
        part = stack[lo : lo + step]
        padded = np.zeros((part.shape[0], rows + 2, cols + 2), dtype=bool)
        padded[:, 1:-1, 1:-1] = part
        out.extend(_kept(cs, shift) for cs in closed_contours_stack(padded))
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
    return _regions(extract_contours(mask))


def extract_regions_stack(stack: np.ndarray) -> list[list[Region]]:
    """:func:`extract_regions` of each slice of a ``(K, R, C)`` stack, the contours found
    in one pass (:func:`extract_contours_stack`)."""
    return [_regions(cs) for cs in extract_contours_stack(stack)]


def _regions(contours: list[np.ndarray]) -> list[Region]:
    """The regions bounded by one slice's contours (:func:`extract_regions`)."""
    outers, holes = [], []
    for c in contours:
        xy = c[:, ::-1].copy()
        (outers if signed_area(xy) > 0 else holes).append(xy)
    regions = [Region(o) for o in outers]
    if holes and regions:
        # imported here: a slice of one region without holes (most) needs no shapely, and
        # a fill that meets none does not import it (38 ms)
        import shapely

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


#: Nearest vertex pairs tried per hole when looking for a keyhole channel.
KEYHOLE_CANDIDATES = 400
#: Hole vertices tried (nearest first) for a channel to the nearest point of the ring.
KEYHOLE_EDGE_CANDIDATES = 2000


def _closed(ring: np.ndarray) -> shapely.LineString:
    import shapely

    return shapely.LineString(np.vstack([ring, ring[:1]]))


def _channel_ok(p, q, region, current, hole_line) -> bool:
    """The segment p-q stays in the region and meets the ring only at p, the hole only at q."""
    import shapely

    seg = shapely.LineString([p, q])
    return (
        region.covers(seg)
        and seg.intersection(current).equals(shapely.Point(p))
        and seg.intersection(hole_line).equals(shapely.Point(q))
    )


def _splice(ring, i, hole, j, touching=False):
    """``ring`` entering ``hole`` at its vertex j from ring vertex i (and back)."""
    if touching:  # ring[i] is hole[j]: no channel
        return np.vstack([ring[: i + 1], hole[j + 1 :], hole[:j], ring[i:]])
    return np.vstack([ring[: i + 1], hole[j:], hole[: j + 1], ring[i:]])


def _join(ring, hole, region):
    """``ring`` with ``hole`` spliced in, or None when no channel is found."""
    d = ((ring[:, None, :] - hole[None, :, :]) ** 2).sum(axis=-1)
    # 1. The hole already touches the ring at a shared vertex: enter it there.
    i, j = np.unravel_index(int(np.argmin(d)), d.shape)
    if d[i, j] <= 1e-18:
        return _splice(ring, i, hole, j, touching=True)
    import shapely

    current, hole_line = _closed(ring), shapely.LinearRing(hole)
    # 2. A channel between two vertices, nearest pairs first.
    for f in np.argsort(d, axis=None)[:KEYHOLE_CANDIDATES]:
        i, j = np.unravel_index(f, d.shape)
        if _channel_ok(ring[i], hole[j], region, current, hole_line):
            return _splice(ring, i, hole, j)
    # 3. A channel from a hole vertex to the nearest point of the ring (a new vertex there):
    #    a sparse outline across a concavity from a dense one can block every vertex pair.
    seg_len = np.hypot(*np.diff(np.vstack([ring, ring[:1]]), axis=0).T)
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    for j in np.argsort(d.min(axis=0))[:KEYHOLE_EDGE_CANDIDATES]:
        s = current.project(shapely.Point(hole[j]))
        p = np.asarray(current.interpolate(s).coords[0])
        i = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(ring) - 1))
        if np.allclose(p, ring[i]):
            ring2, i2 = ring, i
        elif np.allclose(p, ring[(i + 1) % len(ring)]):
            ring2, i2 = ring, (i + 1) % len(ring)
        else:
            ring2, i2 = np.insert(ring, i + 1, p, axis=0), i + 1
        if _channel_ok(ring2[i2], hole[j], region, _closed(ring2), hole_line):
            return _splice(ring2, i2, hole, j)
    return None


def keyhole(outer: np.ndarray, holes: list[np.ndarray]) -> tuple[np.ndarray, list[np.ndarray]]:
    """Join the holes of a region to its outer boundary by zero-width channels (keyholes).

    Each hole is entered from the ring along a channel (from a vertex of the ring, or a
    point of one of its edges, to a vertex of the hole, nearest first, staying inside the
    region and crossing no earlier channel), traversed, and left along the same channel; a
    hole that already touches the ring is entered where it touches. The result is one
    ring whose even-odd and nonzero fills both equal the region, which readers that fill
    every contour of a plane (no XOR) also draw with its holes.

    Parameters
    ----------
    outer : ndarray of shape (K, 2)
        Outer boundary; ``holes`` run the other way round (as from :func:`extract_regions`).

    Returns
    -------
    ring : ndarray of shape (M, 2)
        The outer boundary with the channels and holes spliced in.
    left : list of ndarray
        Holes for which no channel was found (to be written as separate contours).

    Examples
    --------
    >>> sq = lambda a, b: np.array([[a, a], [b, a], [b, b], [a, b]], float)
    >>> ring, left = keyhole(sq(0, 10), [sq(4, 6)[::-1]])
    >>> len(ring), left
    (10, [])
    >>> import shapely
    >>> shapely.make_valid(shapely.Polygon(ring)).area
    96.0
    """
    import shapely

    ring = np.asarray(outer, dtype=float)
    holes = [np.asarray(h, dtype=float) for h in holes]
    region = shapely.Polygon(ring, holes)
    left: list[np.ndarray] = []
    # Holes nearest the outer boundary first: their channels are shortest.
    outline = shapely.LinearRing(ring)
    for k in sorted(range(len(holes)), key=lambda k: outline.distance(shapely.LinearRing(holes[k]))):
        joined = _join(ring, holes[k], region)
        if joined is None:
            left.append(holes[k])
        else:
            ring = joined
    return ring, left


def region_rings(regions: list[Region], *, holes: str = "xor") -> list[np.ndarray]:
    """The rings to write for ``regions``: ``"xor"`` one per boundary (holes as their own
    contours, combined by the even-odd rule), ``"keyhole"`` one per region where possible."""
    if holes == "xor":
        return region_polygons(regions)
    if holes != "keyhole":
        raise ValueError(f"holes must be 'xor' or 'keyhole', not {holes!r}")
    out: list[np.ndarray] = []
    unjoined = 0
    for r in regions:
        ring, left = keyhole(r.outer, r.holes) if r.holes else (r.outer, [])
        out.append(ring)
        out.extend(left)
        unjoined += len(left)
    if unjoined:
        log.warning("%d hole(s) could not be joined by a keyhole channel; written as contours of their own", unjoined)
    return out
