"""Regions that merge or split within a gap, carried by flows (issue 25.2).

Two mandible rami on one drawn plane and the joined arch on the next make a group of
regions that is not one-to-one (:func:`~rotflow_cli.geometry.topology.match_regions` gives
``([0, 1], [0])``). No single flow carries it, and the shape-based blend alone shows the
joined shape only past half-way (a thin arch's signed distance is barely negative). Here the
joined region is cut into one part per region of the other side (each pixel to the nearest
of them), and each region is carried by its rotational flow into its part: the joined shape
grows in from the side where it is drawn. The stack engine adds these flows to the group's
shape-based blend (their union is the fill). A split (one region to several) is the same
read backwards. Groups with several regions on both sides, and parts the flows cannot carry
(a part in pieces or empty, holes that do not pair, an implausible area), keep the blend
alone. The designs measured are in benchmarks/RESULTS.md ("What the engine does at a
merge (25.2)").
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from rotflow_cli.geometry.contours import Region
from rotflow_cli.geometry.correspondence import Correspondence
from rotflow_cli.geometry.edt import distance_transform_edt
from rotflow_cli.geometry.interpolate import region_arcs
from rotflow_cli.geometry.planes import Grid
from rotflow_cli.geometry.topology import Group

__all__ = ["FLOWS", "carry", "is_merge", "partition", "sub_grid"]

#: Merge and split groups get the flows of their parts (added to the shape-based blend);
#: False: the blend alone, the code before issue 25.2's second pass.
FLOWS = True


def is_merge(grp: Group) -> bool:
    """One region on one side, several on the other."""
    n0, n1 = len(grp.first), len(grp.second)
    return (n0 == 1 and n1 > 1) or (n1 == 1 and n0 > 1)


def sub_grid(grid: Grid | None, regions: Sequence[Region], step: float, margin_px: int = 3) -> Grid:
    """A grid round ``regions``: a window of the fixed ``grid`` (pixel for pixel), or a
    local grid of pixel ``step`` when there is none."""
    if grid is None:
        return Grid.around(list(regions), step, margin=(margin_px + 1) * step)
    r0, c0, r1, c1 = grid.pixel_span(regions, margin_px)
    origin = grid.origin + np.array([c0 * grid.spacing[1], r0 * grid.spacing[0]])
    return Grid(origin, grid.spacing, (int(r1 - r0), int(c1 - c0)))


def partition(whole: np.ndarray, others: Sequence[np.ndarray], spacing) -> list[np.ndarray]:
    """``whole`` cut into one part per mask of ``others``: each pixel to the nearest of
    them (Euclidean distance in mm; ties to the first).

    Examples
    --------
    >>> whole = np.ones((1, 6), bool)
    >>> left, right = np.zeros((1, 6), bool), np.zeros((1, 6), bool)
    >>> left[0, 0] = right[0, 5] = True
    >>> [p.astype(int).tolist() for p in partition(whole, [left, right], (1.0, 1.0))]
    [[[1, 1, 1, 0, 0, 0]], [[0, 0, 0, 1, 1, 1]]]
    """
    # scipy's transform without importing scipy.ndimage (0.6 s of CPU), as the blend: geometry.edt
    dist = np.stack([distance_transform_edt(~m, sampling=spacing) if m.any()
                     else np.full(whole.shape, np.inf) for m in others])
    owner = np.argmin(dist, axis=0)
    return [whole & (owner == i) for i in range(len(others))]


def carry(
    grp: Group,
    reg0: Sequence[Region],
    reg1: Sequence[Region],
    ts: Sequence[float],
    grid: Grid | None,
    step: float,
    correspondence: Correspondence,
    plausible: Callable[[list, Region, Region], bool],
) -> list[list[list[np.ndarray]]] | None:
    """The flows of a merge or split group at ``ts``: for each t, one entry per part (its
    boundaries in mm, outer first); None when the group is not carried this way.

    ``grid`` is the engine's fixed grid (None: a local grid of pixel ``step`` is made round
    the group); ``plausible(flowed, a, b)`` is the engine's area check of one flow from
    ``a`` to ``b``.
    """
    if not FLOWS or not is_merge(grp):
        return None
    a, b = [reg0[i] for i in grp.first], [reg1[j] for j in grp.second]
    joined_first = len(a) == 1
    one, many = (a[0], b) if joined_first else (b[0], a)
    g = sub_grid(grid, [one, *many], step)
    parts = partition(g.rasterize([one]), [g.rasterize([r]) for r in many], g.spacing)
    out: list[list[list[np.ndarray]]] = [[] for _ in ts]
    for reg, part in zip(many, parts):
        pieces = g.regions(part)
        if len(pieces) != 1:
            return None
        src, dst = (pieces[0], reg) if joined_first else (reg, pieces[0])
        arcs = region_arcs(src, dst, correspondence=correspondence, step=step)
        if arcs is None:
            return None
        per_arc = [arc.at_each(ts) for arc in arcs]
        flowed = [[points[k] for points in per_arc] for k in range(len(ts))]
        if not plausible(flowed, src, dst):
            return None
        for k, polys in enumerate(flowed):
            out[k].append(polys)
    return out
