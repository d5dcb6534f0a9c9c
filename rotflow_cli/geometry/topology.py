"""Matching the regions of two drawn slices: one-to-one, branching, appearing, vanishing."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from rotflow_cli import tolerances as tol
from rotflow_cli.geometry.contours import Region

if TYPE_CHECKING:
    import shapely

__all__ = ["Group", "match_regions", "to_polygon"]


@dataclass
class Group:
    """Regions of slice 0 (``first``) and slice 1 (``second``) that belong together."""

    first: list[int] = field(default_factory=list)
    second: list[int] = field(default_factory=list)

    @property
    def one_to_one(self) -> bool:
        return len(self.first) == 1 and len(self.second) == 1


def to_polygon(region: Region) -> shapely.Polygon:
    """The region as a valid shapely polygon (holes as interiors)."""
    import shapely

    poly = shapely.Polygon(region.outer, region.holes)
    if not poly.is_valid:
        poly = shapely.make_valid(poly)
    return poly


def _equivalent_radius(poly) -> float:
    return float(np.sqrt(max(poly.area, 0.0) / np.pi))


def match_regions(regions0: list[Region], regions1: list[Region]) -> list[Group]:
    """Group the regions of two slices by overlap, then by proximity.

    Regions whose projections overlap are in one group (several on one side is a
    branch or a merge). Regions that overlap nothing are paired across the slices by
    an optimal assignment on centroid distance, accepted when the distance is at most
    ``MATCH_DISTANCE_FACTOR`` times the sum of their equivalent radii: a thin tube
    that moves more than its width is still one structure. What is left over is a
    group with an empty side: a region that ends (or starts) between the slices.
    When each slice holds a single region, the two are one group whatever the distance.

    Returns
    -------
    groups : list of Group
        Every region index appears in exactly one group.
    """
    if len(regions0) == 1 and len(regions1) == 1:
        return [Group([0], [0])]
    # imported here: slices of one region each (most gaps) need no shapely (38 ms to import)
    import shapely

    p0 = [to_polygon(r) for r in regions0]
    p1 = [to_polygon(r) for r in regions1]
    n0, n1 = len(p0), len(p1)
    parent = list(range(n0 + n1))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    linked = np.zeros(n0 + n1, dtype=bool)
    if n0 and n1:
        tree = shapely.STRtree(p1)
        for i, poly in enumerate(p0):
            for j in tree.query(poly, predicate="intersects"):
                if poly.intersection(p1[j]).area > 0:
                    parent[find(i)] = find(n0 + int(j))
                    linked[i] = linked[n0 + int(j)] = True
    lone0 = [i for i in range(n0) if not linked[i]]
    lone1 = [j for j in range(n1) if not linked[n0 + j]]
    if lone0 and lone1:
        c0 = np.array([p0[i].centroid.coords[0] for i in lone0])
        c1 = np.array([p1[j].centroid.coords[0] for j in lone1])
        dist = np.hypot(*(c0[:, None, :] - c1[None, :, :]).transpose(2, 0, 1))
        rad = np.array([_equivalent_radius(p0[i]) for i in lone0])[:, None] + np.array(
            [_equivalent_radius(p1[j]) for j in lone1]
        )[None, :]
        # Imported here: scipy.optimize costs ~0.15 s of start-up, and most fills never get here.
        from scipy.optimize import linear_sum_assignment

        rows, cols = linear_sum_assignment(dist)
        for a, b in zip(rows, cols):
            if dist[a, b] <= tol.MATCH_DISTANCE_FACTOR * rad[a, b]:
                parent[find(lone0[a])] = find(n0 + lone1[b])
    groups: dict[int, Group] = {}
    for k in range(n0 + n1):
        g = groups.setdefault(find(k), Group())
        (g.first if k < n0 else g.second).append(k if k < n0 else k - n0)
    return list(groups.values())
