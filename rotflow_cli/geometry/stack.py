"""The one stack engine: drawn planes' regions (mm) -> what lies at the planes between them.

Every input format is an adapter around this module: label images
(:mod:`rotflow_cli.pipeline.fill`) and RTSTRUCTs (:mod:`rotflow_cli.pipeline.rtfill`)
turn one structure's drawn planes into :class:`Plane` objects (position along the
slice normal, regions in in-plane mm ``(x, y)``), call :func:`interpolate_stack`, and
turn the :class:`PlaneFill` of each target plane back into voxels or contours. Gap
logic lives here once: region matching, rotational flows with their area check, the
shape-based fallback, and structures that end at a plane drawn empty.

Shape-based work needs a raster. A label image has one, its pixel grid: give it as
``grid`` (and each plane's ``mask`` on it). Contours have none: with ``grid=None`` the
engine makes a fine local grid round each group of regions (:meth:`Grid.around`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from rotflow_cli.geometry.contours import Region, extract_regions, region_polygons, signed_area
from rotflow_cli.geometry.correspondence import Correspondence
from rotflow_cli.geometry.interpolate import (
    Method,
    flow_region,
    sdf_interpolate,
    signed_distance,
    vanish,
)
from rotflow_cli.geometry.raster import rasterize
from rotflow_cli.geometry.topology import match_regions

__all__ = ["Grid", "Plane", "PlaneFill", "StackReport", "interpolate_stack", "AREA_RANGE"]

#: Accepted range of the area of a flowed region, relative to the linear blend of the
#: two drawn areas. Outside it the flow is taken to have failed (a bad correspondence)
#: and the group falls back to shape-based interpolation.
AREA_RANGE = (0.5, 1.6)
#: Local grids (``grid=None``): the largest side in pixels.
LOCAL_MAX_PX = 1500


@dataclass(frozen=True)
class Grid:
    """A pixel grid of a plane: pixel ``(r, c)`` has its centre at
    ``origin + (c * spacing[1], r * spacing[0])`` in-plane mm ``(x, y)``.

    Examples
    --------
    >>> g = Grid(np.array([10.0, 20.0]), np.array([2.0, 1.0]), (4, 5))
    >>> g.to_pixels(np.array([[12.0, 24.0]])).tolist()
    [[2.0, 2.0]]
    """

    origin: np.ndarray
    spacing: np.ndarray
    shape: tuple[int, int]

    @classmethod
    def around(cls, regions: Sequence[Region], step: float, margin: float) -> Grid:
        """A square-pixel grid of side ``step`` (coarser if it would exceed
        ``LOCAL_MAX_PX``) covering the regions' outer boundaries with ``margin`` mm."""
        pts = np.concatenate([r.outer for r in regions])
        lo = pts.min(axis=0) - margin
        hi = pts.max(axis=0) + margin
        h = max(step, float((hi - lo).max()) / LOCAL_MAX_PX)
        shape = (int(np.ceil((hi[1] - lo[1]) / h)) + 1, int(np.ceil((hi[0] - lo[0]) / h)) + 1)
        return cls(lo, np.array([h, h]), shape)

    def to_pixels(self, points: np.ndarray) -> np.ndarray:
        """``(K, 2)`` mm ``(x, y)`` -> pixel ``(row, col)``."""
        return (points - self.origin)[:, ::-1] / self.spacing

    def rasterize(self, regions: Sequence[Region]) -> np.ndarray:
        """Even-odd mask of the regions' boundaries."""
        if not regions:
            return np.zeros(self.shape, dtype=bool)
        return rasterize([self.to_pixels(p) for p in region_polygons(list(regions))], self.shape)

    def regions(self, mask: np.ndarray) -> list[Region]:
        """The regions of a mask on this grid, in mm."""
        scale = self.spacing[::-1]
        return [Region(r.outer * scale + self.origin, [q * scale + self.origin for q in r.holes])
                for r in extract_regions(mask)]

    def box(self, regions: Sequence[Region], margin_px: int = 3) -> np.ndarray:
        """Boolean box round each region's outer boundary, with a margin in pixels."""
        zone = np.zeros(self.shape, dtype=bool)
        for reg in regions:
            px = self.to_pixels(reg.outer)
            r0, c0 = np.floor(px.min(axis=0)).astype(int) - margin_px
            r1, c1 = np.ceil(px.max(axis=0)).astype(int) + margin_px + 1
            zone[max(r0, 0) : max(r1, 0), max(c0, 0) : max(c1, 0)] = True
        return zone


class Plane:
    """One drawn plane of a structure: its position (mm) and its regions (mm ``(x, y)``).

    ``regions`` may be given as a list, or as a function that makes it (called once, the
    first time the engine needs it). ``mask`` is the plane on the engine's fixed grid,
    when the caller has one. A plane without regions (and with an empty mask) was drawn
    *empty*: the structure is absent there.
    """

    def __init__(
        self,
        position: float,
        regions: list[Region] | Callable[[], list[Region]],
        mask: np.ndarray | None = None,
    ):
        self.position = float(position)
        self._regions = regions
        self.mask = mask

    @property
    def regions(self) -> list[Region]:
        if callable(self._regions):
            self._regions = self._regions()
        return self._regions

    @property
    def empty(self) -> bool:
        if self.mask is not None:
            return not self.mask.any()
        return not self.regions

    def raster(self, grid: Grid, fixed: bool) -> np.ndarray:
        """The plane on ``grid``: its own mask on the fixed grid, else its regions rasterised."""
        if fixed and self.mask is not None:
            return self.mask
        return grid.rasterize(self.regions)


@dataclass
class PlaneFill:
    """What the engine puts on one target plane.

    Attributes
    ----------
    flowed : list of list of ndarray of shape (K, 2)
        One entry per region carried by a flow: its boundaries in mm ``(x, y)``, outer
        first (counter-clockwise), then holes; a boundary may self-intersect.
    shaped : list of (Grid, ndarray of bool)
        Masks from the shape-based fallback and from vanishing, each on its grid.
    """

    flowed: list[list[np.ndarray]] = field(default_factory=list)
    shaped: list[tuple[Grid, np.ndarray]] = field(default_factory=list)

    def to_mask(self, grid: Grid) -> np.ndarray:
        """The fill on the fixed grid ``grid``: flowed boundaries by the positive winding
        rule (a self-overlapping outer boundary stays filled), shape-based masks added."""
        out = np.zeros(grid.shape, dtype=bool)
        for polys in self.flowed:
            out |= rasterize([grid.to_pixels(p) for p in polys], grid.shape, rule="positive")
        for _, m in self.shaped:
            out |= m
        return out


@dataclass
class StackReport:
    """Counts of how the gaps were filled."""

    gaps: int = 0
    flow_groups: int = 0
    fallback_groups: int = 0


def interpolate_stack(
    planes: Sequence[Plane],
    targets: Sequence[Sequence[float]],
    *,
    method: Method = Method.ROTATIONAL,
    correspondence: Correspondence = Correspondence.SHIFT,
    step: float = 0.5,
    grid: Grid | None = None,
    report: StackReport | None = None,
) -> list[list[PlaneFill]]:
    """Fill the planes between consecutive drawn planes of one structure.

    Parameters
    ----------
    planes : sequence of Plane
        The drawn planes, by increasing position.
    targets : sequence of sequences of float
        For each gap ``(planes[g], planes[g + 1])``, the positions (mm) to fill, strictly
        between the two.
    method : Method
        ``ROTATIONAL``: one-to-one region groups are carried by rotational flows, the rest
        interpolated shape-based. ``SDF``: everything shape-based.
    step : float
        Contour point spacing of the correspondence (mm); also the pixel of local grids.
    grid : Grid, optional
        The fixed grid of every plane (label images); shape-based work is done on it,
        over the planes' whole masks. Default: a local grid round each group.

    Returns
    -------
    fills : list of list of PlaneFill
        For each gap, one :class:`PlaneFill` per target position.

    Examples
    --------
    A square drawn at 0 mm and at 4 mm, filled at 2 mm:

    >>> sq = Region(np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]]))
    >>> (fill,), = interpolate_stack([Plane(0.0, [sq]), Plane(4.0, [sq])], [[2.0]])
    >>> round(signed_area(fill.flowed[0][0]), 3)
    16.0
    """
    method, correspondence = Method(method), Correspondence(correspondence)
    if len(targets) != max(len(planes) - 1, 0):
        raise ValueError(f"targets must have one entry per gap ({len(planes) - 1}), not {len(targets)}")
    report = report if report is not None else StackReport()
    out = []
    for g, pos in enumerate(targets):
        p, q = planes[g], planes[g + 1]
        if not len(pos):
            out.append([])
            continue
        ts = [(float(s) - p.position) / (q.position - p.position) for s in pos]
        fills = [PlaneFill() for _ in ts]
        if not (p.empty and q.empty):
            report.gaps += 1
            if q.empty:
                _vanish(p, ts, fills, grid, step)
            elif p.empty:
                _vanish(q, [1.0 - t for t in ts], fills, grid, step)
            else:
                _between(p, q, ts, fills, method, correspondence, step, grid, report)
        out.append(fills)
    return out


def _vanish(plane: Plane, ts, fills, grid, step) -> None:
    """The structure ends at a plane drawn empty (t = 1): area falls linearly to zero."""
    g = grid if grid is not None else Grid.around(plane.regions, step, margin=2 * step + 1.0)
    for fill, m in zip(fills, vanish(plane.raster(g, grid is not None), ts, spacing=g.spacing)):
        fill.shaped.append((g, m))


def _between(p, q, ts, fills, method, correspondence, step, grid, report) -> None:
    if method is Method.SDF and grid is not None:  # one blend of the whole planes
        for fill, m in zip(fills, sdf_interpolate(p.mask, q.mask, ts, spacing=grid.spacing)):
            fill.shaped.append((grid, m))
        return
    reg0, reg1 = p.regions, q.regions
    fallback = []
    for grp in match_regions(reg0, reg1):
        flowed = None
        if method is Method.ROTATIONAL and grp.one_to_one:
            a, b = reg0[grp.first[0]], reg1[grp.second[0]]
            flowed = flow_region(a, b, ts, correspondence=correspondence, step=step)
            if flowed is not None and not _areas_plausible(flowed, a, b, ts):
                flowed = None
        if flowed is None:
            fallback.append(grp)
            report.fallback_groups += 1
            continue
        report.flow_groups += 1
        for fill, polys in zip(fills, flowed):
            fill.flowed.append(polys)
    if not fallback:
        return
    if grid is not None:  # the whole planes' blend, inside boxes round the groups
        zone = np.zeros(grid.shape, dtype=bool)
        for grp in fallback:
            zone |= grid.box([reg0[i] for i in grp.first]) | grid.box([reg1[j] for j in grp.second])
        for fill, m in zip(fills, sdf_interpolate(p.raster(grid, True), q.raster(grid, True), ts, spacing=grid.spacing)):
            fill.shaped.append((grid, m & zone))
        return
    for grp in fallback:
        a, b = [reg0[i] for i in grp.first], [reg1[j] for j in grp.second]
        g = Grid.around(a + b, step, margin=4 * step + 2.0)
        for fill, m in zip(fills, _shape_based(g.rasterize(a), g.rasterize(b), ts, g)):
            fill.shaped.append((g, m))


def _shape_based(m0: np.ndarray, m1: np.ndarray, ts, g: Grid) -> list[np.ndarray]:
    """Signed-distance blend of one group on its own grid; a group present on one side
    only shrinks towards its medial axis and vanishes at the other plane."""
    d0 = signed_distance(m0, g.spacing) if m0.any() else None
    d1 = signed_distance(m1, g.spacing) if m1.any() else None
    if d0 is None and d1 is None:
        return [np.zeros(g.shape, dtype=bool) for _ in ts]
    if d0 is None:
        d0 = d1 - d1.min()
    if d1 is None:
        d1 = d0 - d0.min()
    return [(1.0 - t) * d0 + t * d1 < 0 for t in ts]


def _areas_plausible(flowed, a: Region, b: Region, ts) -> bool:
    a0, a1 = a.area, b.area
    for polys, t in zip(flowed, ts):
        area = sum(signed_area(p) for p in polys)
        ref = (1 - t) * a0 + t * a1
        if not (AREA_RANGE[0] * ref <= area <= AREA_RANGE[1] * ref):
            return False
    return True
