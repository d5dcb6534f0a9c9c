"""Regions that merge or split within a gap, carried by flows (issue 25.2).

Two mandible rami on one drawn plane and the joined arch on the next make a group of
regions that is not one-to-one (:func:`~rotflow_cli.geometry.topology.match_regions` gives
``([0, 1], [0])``). Such a group cannot be carried by one flow. Here the single region of
the joined side is cut into one part per region of the other side (each pixel to the
nearest of those regions), each region is carried by its rotational flow into its part,
and the fill at ``t`` is the union of the parts' flows: the joined shape grows in from the
side where it is drawn, as each part does. A split (one region to several) is the same
read backwards. Groups with several regions on both sides, parts the flows cannot carry
(holes that do not pair, a part in pieces, an implausible area) are left to the caller's
shape-based blend (None).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from rotflow_cli.geometry.contours import Region
from rotflow_cli.geometry.correspondence import Correspondence
from rotflow_cli.geometry.interpolate import region_arcs, vanish
from rotflow_cli.geometry.planes import Grid
from rotflow_cli.geometry.topology import Group

__all__ = ["MODE", "carry", "partition"]

#: How a merge/split group is filled: ``"flows"`` (the parts' flows, kept), ``"union"``
#: (their union with the caller's shape-based blend), ``"close"`` (the flows, and the gap
#: between each two parts' cut edges closed by their convex hull from t = ``CLOSE_FROM`` of
#: the way from the side with several regions), ``None`` (the shape-based blend of the
#: caller, the code before issue 25.2's second pass).
MODE: str | None = "union"
CLOSE_FROM = 0.0
#: A region of the side with several that gets no part of the joined region ends within the
#: gap (shrinks to nothing, :func:`~rotflow_cli.geometry.interpolate.vanish`); False: the
#: group goes to the blend.
VANISH = True
#: ``"step"``/``"step+"``: the joined region as drawn is added from this share of the way
#: from the other side (0.5: on its half of the gap, as the nearest slice).
STEP_FROM = 0.5


def is_merge(grp: Group) -> bool:
    """One region on one side, several on the other."""
    n0, n1 = len(grp.first), len(grp.second)
    return (n0 == 1 and n1 > 1) or (n1 == 1 and n0 > 1)


def sub_grid(grid: Grid | None, regions: Sequence[Region], step: float, margin_px: int = 3) -> Grid:
    """A grid round ``regions``: a window of the fixed ``grid`` (pixel for pixel), or a
    local grid of pixel ``step`` when there is none."""
    if grid is None:
        return Grid.around(list(regions), step, margin=(margin_px + 1) * step)
    px = np.concatenate([grid.to_pixels(r.outer) for r in regions])
    r0, c0 = np.floor(px.min(axis=0)).astype(int) - margin_px
    r1, c1 = np.ceil(px.max(axis=0)).astype(int) + margin_px + 1
    origin = grid.origin + np.array([c0 * grid.spacing[1], r0 * grid.spacing[0]])
    return Grid(origin, grid.spacing, (int(r1 - r0), int(c1 - c0)))


def partition(whole: np.ndarray, others: Sequence[np.ndarray], spacing) -> list[np.ndarray]:
    """``whole`` cut into one part per mask of ``others``: each pixel to the nearest of
    them (Euclidean distance in mm; ties to the first)."""
    from scipy import ndimage  # the shape-based path imports it too; flows alone never get here

    dist = np.stack([ndimage.distance_transform_edt(~m, sampling=spacing) if m.any()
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
) -> tuple[list[list[list[np.ndarray]]], list[list[tuple[Grid, np.ndarray]]]] | None:
    """The flows of a merge or split group at ``ts``: for each t, one entry per part (its
    boundaries in mm, outer first), and for each t the masks (``(grid, mask)``, on the fixed
    grid when there is one) of the regions that get no part (they end within the gap, as a
    structure ends at a plane drawn empty); None when the group is not carried this way.

    ``plausible(flowed, a, b)`` is the caller's area check of one flow from ``a`` to ``b``.
    """
    if MODE is None or not is_merge(grp):
        return None
    a, b = [reg0[i] for i in grp.first], [reg1[j] for j in grp.second]
    joined_first = len(a) == 1
    one, many = (a[0], b) if joined_first else (b[0], a)
    g = sub_grid(grid, [one, *many], step)
    res = None if MODE == "step" else _part_flows(one, many, joined_first, ts, grid, g, step, correspondence, plausible)
    if MODE in ("step", "step+"):  # the joined region as drawn, near its side (with the caller's blend)
        out, shaped = res if res is not None else ([[] for _ in ts], [[] for _ in ts])
        m = _on(grid, g, g.rasterize([one]))
        for k, t in enumerate(ts):
            if (1.0 - t if joined_first else t) >= STEP_FROM:
                shaped[k].append(m)
        return out, shaped
    return res


def _part_flows(one, many, joined_first, ts, grid, g, step, correspondence, plausible):
    """:func:`carry`'s flows of each region of ``many`` into its part of ``one`` on ``g``."""
    masks = [g.rasterize([r]) for r in many]
    parts = partition(g.rasterize([one]), masks, g.spacing)
    out: list[list[list[np.ndarray]]] = [[] for _ in ts]
    shaped: list[list[tuple[Grid, np.ndarray]]] = [[] for _ in ts]
    if sum(bool(p.any()) for p in parts) == 0:
        return None
    cuts = []  # per part, its outer boundary's points at each t whose joined-side end is on a cut
    for i, (reg, part) in enumerate(zip(many, parts)):
        if not part.any() and VANISH:
            for k, m in enumerate(vanish(masks[i], [1.0 - t if joined_first else t for t in ts], spacing=g.spacing)):
                shaped[k].append(_on(grid, g, m))
            continue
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
        if MODE == "close":
            rest = np.zeros(part.shape, dtype=bool)
            for j, other in enumerate(parts):
                if j != i:
                    rest |= other
            on_joined = arcs[0].x0 if joined_first else arcs[0].x1
            cuts.append([pts[_near(on_joined, rest, g)] for pts in per_arc[0]])
    if MODE == "close":
        for k, t in enumerate(ts):
            if (1.0 - t if joined_first else t) >= CLOSE_FROM:
                out[k].extend(_hulls([c[k] for c in cuts]))
    return out, shaped


def _on(grid: Grid | None, g: Grid, m: np.ndarray) -> tuple[Grid, np.ndarray]:
    """A mask on the window ``g`` as the engine's shaped masks are: on the fixed grid when
    there is one (``g`` is a window of it), else on ``g``."""
    if grid is None:
        return g, m
    r0, c0 = np.rint((g.origin - grid.origin)[::-1] / grid.spacing).astype(int)
    full = np.zeros(grid.shape, dtype=bool)
    rs, cs = slice(max(r0, 0), min(r0 + m.shape[0], grid.shape[0])), slice(max(c0, 0), min(c0 + m.shape[1], grid.shape[1]))
    full[rs, cs] = m[rs.start - r0 : rs.stop - r0, cs.start - c0 : cs.stop - c0]
    return grid, full


def _near(points: np.ndarray, mask: np.ndarray, g: Grid) -> np.ndarray:
    """Which of ``points`` (mm) lie within one pixel of ``mask`` on ``g``."""
    from scipy import ndimage

    if not mask.any():
        return np.zeros(len(points), dtype=bool)
    d = ndimage.distance_transform_edt(~mask)
    rc = np.clip(np.rint(g.to_pixels(points)).astype(int), 0, np.array(g.shape) - 1)
    return d[rc[:, 0], rc[:, 1]] <= 1.5


def _hulls(cut_points: list[np.ndarray]) -> list[list[np.ndarray]]:
    """The convex hull of each two parts' cut points, as counter-clockwise regions."""
    import shapely

    out = []
    for i in range(len(cut_points)):
        for j in range(i + 1, len(cut_points)):
            if len(cut_points[i]) < 2 or len(cut_points[j]) < 2:
                continue
            hull = shapely.MultiPoint(np.concatenate([cut_points[i], cut_points[j]])).convex_hull
            if hull.geom_type != "Polygon" or hull.area <= 0:
                continue
            ring = np.asarray(shapely.geometry.polygon.orient(hull, 1.0).exterior.coords)[:-1]
            out.append([ring])
    return out
