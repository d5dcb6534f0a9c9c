"""What the stack engine works on and gives back, plane by plane.

A :class:`Plane` is one drawn plane of a structure (its position along the slice normal
and its regions in in-plane mm ``(x, y)``, with its mask when the caller has a fixed
pixel :class:`Grid`); a :class:`PlaneFill` is what the engine
(:mod:`rotflow_cli.geometry.stack`) puts on one target plane; a :class:`StackReport`
counts how the gaps were filled. Adapters (label images, RTSTRUCTs, SEGs) build the
first and read the second; neither knows how the gap between was filled.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from rotflow_cli.geometry.contours import Region, extract_regions, region_polygons
from rotflow_cli.geometry.raster import rasterize, rasterize_layers

__all__ = ["Grid", "Plane", "PlaneFill", "StackReport", "LOCAL_MAX_PX", "masks_of"]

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
            r0, c0, r1, c1 = self.pixel_span([reg], margin_px)
            zone[max(r0, 0) : max(r1, 0), max(c0, 0) : max(c1, 0)] = True
        return zone

    def pixel_span(self, regions: Sequence[Region], margin_px: int = 3) -> tuple[int, int, int, int]:
        """First row and column and one past the last of the pixels round the regions'
        outer boundaries, with a margin in pixels (may fall outside the grid)."""
        px = np.concatenate([self.to_pixels(r.outer) for r in regions])
        r0, c0 = np.floor(px.min(axis=0)).astype(int) - margin_px
        r1, c1 = np.ceil(px.max(axis=0)).astype(int) + margin_px + 1
        return int(r0), int(c0), int(r1), int(c1)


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
    common : (Plane, Plane) or None
        Where regions were carried by flows, the gap's two drawn planes: what lies inside
        both stays inside (the fill's floor; a flow that slides a boundary along itself,
        or a shape that grows at one end and shrinks at the other, would otherwise move
        pixels that both drawn planes have). Shape-based blends keep it by themselves.
    """

    flowed: list[list[np.ndarray]] = field(default_factory=list)
    shaped: list[tuple[Grid, np.ndarray]] = field(default_factory=list)
    common: tuple[Plane, Plane] | None = None

    def to_mask(self, grid: Grid) -> np.ndarray:
        """The fill on the fixed grid ``grid``: flowed boundaries by the positive winding
        rule (a self-overlapping outer boundary stays filled), shape-based masks and the
        common part of each flowed pair added."""
        out = np.zeros(grid.shape, dtype=bool)
        for polys in self.flowed:
            out |= rasterize([grid.to_pixels(p) for p in polys], grid.shape, rule="positive")
        for _, m in self.shaped:
            out |= m
        if self.common is not None:
            out |= self.common_mask(grid)
        return out

    def common_mask(self, grid: Grid) -> np.ndarray:
        """What both drawn planes of ``common`` have, on ``grid`` (their own masks when it
        is their fixed grid)."""
        p, q = self.common
        if p.mask is not None and q.mask is not None and p.mask.shape == grid.shape:
            return p.mask & q.mask
        return grid.rasterize(p.regions) & grid.rasterize(q.regions)


def masks_of(fills: Sequence[PlaneFill], grid: Grid) -> list[np.ndarray]:
    """``[fill.to_mask(grid) for fill in fills]``, the flowed boundaries of all of them
    rasterised in one pass (:func:`~rotflow_cli.geometry.raster.rasterize_layers`)."""
    owner = [i for i, fill in enumerate(fills) for _ in fill.flowed]
    layers = [[grid.to_pixels(p) for p in polys] for fill in fills for polys in fill.flowed]
    flowed = rasterize_layers(layers, grid.shape, rule="positive")
    out = [np.zeros(grid.shape, dtype=bool) for _ in fills]
    for i, m in zip(owner, flowed):
        out[i] |= m
    common: dict[tuple[int, int], np.ndarray] = {}  # a gap's common part, once for all its fills
    for fill, mask in zip(fills, out):
        for _, m in fill.shaped:
            mask |= m
        if fill.common is not None:
            key = (id(fill.common[0]), id(fill.common[1]))
            if key not in common:
                common[key] = fill.common_mask(grid)
            mask |= common[key]
    return out


@dataclass
class StackReport:
    """Counts of how the gaps were filled."""

    gaps: int = 0
    flow_groups: int = 0
    fallback_groups: int = 0
