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
from rotflow_cli.geometry.flows import as_complex, from_complex
from rotflow_cli.geometry.interpolate import Method, region_arcs, signed_distance, vanish
from rotflow_cli.geometry.raster import rasterize
from rotflow_cli.geometry.topology import match_regions

__all__ = ["Grid", "Plane", "PlaneFill", "StackReport", "interpolate_stack", "AREA_RANGE"]

#: Accepted range of the area of a flowed region, relative to the linear blend of the
#: two drawn areas. Outside it the flow is taken to have failed (a bad correspondence)
#: and the group falls back to shape-based interpolation.
AREA_RANGE = (0.5, 1.6)
#: A gap's stack terms use a neighbouring gap only when that gap is at most this many
#: times as long or as short (None: any).
CHAIN_RATIO: float | None = 2.0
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
    order: int = 3,
    check: str | None = None,
    candidates: Sequence[tuple[Method, int]] | None = None,
    margin: float = 0.0,
    floor: float = 0.7,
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
    order : {3, 1}
        3: paths through the whole drawn stack. A point's flow in one gap is given the
        velocity, at each end, of its chain through the neighbouring gap (a cubic Hermite
        correction of the arc, C1 at drawn planes), and shape-based blends are cubic
        Hermite in t with tangents from the neighbouring drawn planes. Where a chain ends
        (a structure's first or last plane, a plane drawn empty, a branch or a fallback in
        the next gap) that end keeps the two-slice velocity; with two drawn planes the
        result is the two-slice one exactly. A neighbouring gap more than ``CHAIN_RATIO``
        times as long or as short as this one ends the chain too (a structure's short
        last gap, a gap bridged across planes where it was not drawn): its velocity says
        little about this gap. 1: every gap from its two planes alone.
    check : {None, "gap", "structure"}
        The self-check (:mod:`rotflow_cli.geometry.selfcheck`; order 3; off by default,
        see docs/method.md for what it gained and cost): each interior drawn plane is
        predicted from its two drawn neighbours by each of ``candidates`` (default:
        order-3 flows, order-1 flows, cubic shape-based) and scored (Dice) against what
        was drawn there; each gap
        (``"gap"``, from its two planes) or the whole structure (``"structure"``) is
        filled by the candidate that predicted best, the first unless another beats it by
        more than ``margin``. Planes that no candidate predicts with Dice ``floor`` or
        more are left out of the vote (a motion too large for two gaps says nothing about
        one).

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
    if len(targets) != max(len(planes) - 1, 0):
        raise ValueError(f"targets must have one entry per gap ({len(planes) - 1}), not {len(targets)}")
    if order not in (1, 3):
        raise ValueError(f"order must be 1 or 3, not {order!r}")
    if candidates is not None and any(int(o) not in (1, 3) for _, o in candidates):
        raise ValueError(f"candidate orders must be 1 or 3, not {[o for _, o in candidates]!r}")
    planes = list(planes)
    z = [pl.position for pl in planes]
    ts = [[(float(s) - z[g]) / (z[g + 1] - z[g]) for s in pos] for g, pos in enumerate(targets)]
    engine = _Stack(planes, list(range(len(planes))), ts, Method(method), Correspondence(correspondence),
                    step, grid, order, report if report is not None else StackReport())
    if check is not None and order > 1:
        from rotflow_cli.geometry.selfcheck import SelfCheck  # built on this module's engine

        engine.checker = SelfCheck(engine, check, candidates, margin, floor)
    return [engine.fill_gap(g) for g in range(len(targets))]


@dataclass
class _GapFlows:
    """One gap's region groups and, per one-to-one group that flows, its arcs."""

    groups: list
    arcs: dict  # (i0, i1) -> list of Arc, for the one-to-one groups
    flowed: dict = field(default_factory=dict)  # (i0, i1) -> the arcs at the gap's t values
    plausible: dict = field(default_factory=dict)  # (i0, i1) -> their areas are plausible


class _Stack:
    """The engine over ``planes``; ``ix`` numbers them in the caller's whole stack (a
    self-check's sub-stack leaves a plane out), the caches are keyed by those numbers so a
    sub-stack shares them with its whole stack."""

    def __init__(self, planes, ix, ts, method, correspondence, step, grid, order, report,
                 flows=None, sdf=None, sweep=True):
        self.planes, self.ix, self.ts, self.method, self.corr = planes, ix, ts, method, correspondence
        self.step, self.grid, self.order, self.report = step, grid, order, report
        self._flows: dict[tuple[int, int], _GapFlows] = {} if flows is None else flows
        self._sdf: dict[int, np.ndarray] = {} if sdf is None else sdf
        self.sweep = sweep  # drop cache entries behind the sweep
        self.checker = None
        self.parent = None  # a self-check's sub-stack: its whole stack

    # ----------------------------------------------------------------- gaps
    def fill_gap(self, g: int, method: Method | None = None, order: int | None = None) -> list[PlaneFill]:
        """The fills of gap ``g`` (by ``method`` and ``order``: default the engine's, or
        the self-check's choice for this gap)."""
        ts = self.ts[g]
        if not ts:
            return []
        p, q = self.planes[g], self.planes[g + 1]
        fills = [PlaneFill() for _ in ts]
        if p.empty and q.empty:
            return fills
        if method is None and self.checker is not None and not (p.empty or q.empty):
            method, order = self.checker.choice(g)
        method = self.method if method is None else method
        order = self.order if order is None else order
        self.report.gaps += 1
        if q.empty:
            _vanish(p, ts, fills, self.grid, self.step)
        elif p.empty:
            _vanish(q, [1.0 - t for t in ts], fills, self.grid, self.step)
        elif method is Method.SDF and self.grid is not None:  # one blend of the whole planes
            for fill, m in zip(fills, self._blend(g, ts, self.grid, None, order=order)):
                fill.shaped.append((self.grid, m))
        else:
            self._between(g, ts, fills, method, order)
        if self.sweep:
            lo = self.ix[g] - (2 if self.checker is not None else 0)
            for k in [k for k in self._sdf if k < lo]:  # planes behind the sweep are not needed again
                del self._sdf[k]
        return fills

    def _between(self, g, ts, fills, method, order) -> None:
        p, q = self.planes[g], self.planes[g + 1]
        reg0, reg1 = p.regions, q.regions
        gf = self.gap_flows(g)
        fallback = []
        for grp in gf.groups:
            key = (grp.first[0], grp.second[0]) if grp.one_to_one else None
            flowed = None
            if method is Method.ROTATIONAL and key in gf.arcs and gf.plausible[key]:
                a, b = reg0[grp.first[0]], reg1[grp.second[0]]
                arcs, flowed = gf.arcs[key], gf.flowed[key]
                if order > 1:
                    curved = self._curved(g, grp, arcs, ts, flowed)
                    if curved is not None and _areas_plausible(curved, a, b, ts):
                        flowed = curved
            if flowed is None:
                fallback.append(grp)
                self.report.fallback_groups += 1
                continue
            self.report.flow_groups += 1
            for fill, polys in zip(fills, flowed):
                fill.flowed.append(polys)
                fill.common = (p, q)
        if not fallback:
            return
        grid = self.grid
        if grid is not None:  # the whole planes' blend, inside boxes round the groups
            zone = np.zeros(grid.shape, dtype=bool)
            for grp in fallback:
                zone |= grid.box([reg0[i] for i in grp.first]) | grid.box([reg1[j] for j in grp.second])
            for fill, m in zip(fills, self._blend(g, ts, grid, None, order=order)):
                fill.shaped.append((grid, m & zone))
            return
        for grp in fallback:
            a, b = [reg0[i] for i in grp.first], [reg1[j] for j in grp.second]
            local = Grid.around(a + b, self.step, margin=4 * self.step + 2.0)
            m0, m1 = local.rasterize(a), local.rasterize(b)
            if m0.any() and m1.any():
                masks = self._blend(g, ts, local, (m0, m1), self._chained(g, grp, local, order), order=order)
            else:
                masks = _shape_based(m0, m1, ts, local)
            for fill, m in zip(fills, masks):
                fill.shaped.append((local, m))

    def gap_flows(self, g: int) -> _GapFlows:
        """Region groups of gap ``g`` and the arcs of its one-to-one groups; computed once."""
        gap = (self.ix[g], self.ix[g + 1])
        if self.parent is not None and gap[1] == gap[0] + 1:  # a gap of the whole stack
            return self.parent.gap_flows(gap[0])
        if gap in self._flows:
            return self._flows[gap]
        reg0, reg1 = self.planes[g].regions, self.planes[g + 1].regions
        groups = match_regions(reg0, reg1)
        gf = _GapFlows(groups, {})
        if self.method is Method.ROTATIONAL:
            ts = self.ts[g] or [0.5]  # a gap with nothing to fill is checked half-way
            for grp in groups:
                if grp.one_to_one:
                    a, b = reg0[grp.first[0]], reg1[grp.second[0]]
                    ra = region_arcs(a, b, correspondence=self.corr, step=self.step)
                    if ra is not None:
                        key = (grp.first[0], grp.second[0])
                        gf.arcs[key] = ra
                        gf.flowed[key] = [[arc.at(t) for arc in ra] for t in ts]
                        gf.plausible[key] = _areas_plausible(gf.flowed[key], a, b, ts)
        self._flows[gap] = gf
        if self.sweep:
            lo = self.ix[g] - (3 if self.checker is not None else 1)
            for k in [k for k in self._flows if k[0] < lo]:
                del self._flows[k]
        return gf

    # ------------------------------------------------------- order 3: flows
    def _neighbour_arcs(self, g: int, region: int, side: int):
        """Arcs of gap ``g`` whose region on plane ``g + side`` is ``region`` (side 1: the
        gap before, ending there; side 0: the gap after, starting there), when that region
        pair is carried by a flow there; else None (the chain ends)."""
        if g < 0 or g + 1 >= len(self.planes) or self.planes[g].empty or self.planes[g + 1].empty:
            return None
        gf = self.gap_flows(g)
        for (i0, i1), arcs in gf.arcs.items():
            if (i1 if side == 1 else i0) == region:
                return arcs if gf.plausible[(i0, i1)] else None
        return None

    def _curved(self, g, grp, arcs, ts, flowed):
        """The gap's flows (``flowed``: the arcs at ``ts``) with the Hermite correction of
        each end that has a chain; None when neither has."""
        h = self.planes[g + 1].position - self.planes[g].position
        prev = self._neighbour_arcs(g - 1, grp.first[0], 1) if self._comparable(g, g - 1) else None
        nxt = self._neighbour_arcs(g + 1, grp.second[0], 0) if self._comparable(g, g + 1) else None
        if prev is None and nxt is None:
            return None
        hp = None if prev is None else self.planes[g].position - self.planes[g - 1].position
        hn = None if nxt is None else self.planes[g + 2].position - self.planes[g + 1].position
        out = [[] for _ in ts]
        for c, arc in enumerate(arcs):
            z0 = as_complex(arc.x0)
            vplus, vminus = _velocities(arc, h)
            dp = dq = None
            if prev is not None:
                pa = _partner(prev, arc.key, 1)
                if pa is not None:
                    vin = _affine_field(pa.x1, _velocities(pa, hp)[1], z0)
                    dp = h * (vin - vplus) / (hp + h)
                    dp = _similarity_part(dp, z0, _rates(_expansion(vin, z0), _expansion(vplus, z0), hp, h),
                                          _shift_rates(vin.mean(), vplus.mean(), hp, h))
            if nxt is not None:
                na = _partner(nxt, arc.key, 0)
                if na is not None:
                    z1 = as_complex(arc.x1)
                    vout = _affine_field(na.x0, _velocities(na, hn)[0], z1)
                    dq = h * (vout - vminus) / (h + hn)
                    dq = _similarity_part(dq, z1, _rates(_expansion(vminus, z1), _expansion(vout, z1), h, hn),
                                          _shift_rates(vminus.mean(), vout.mean(), h, hn))
            for k, t in enumerate(ts):
                x = as_complex(flowed[k][c])
                if dp is not None:
                    x = x + h * (t**3 - 2 * t**2 + t) * dp
                if dq is not None:
                    x = x + h * (t**3 - t**2) * dq
                out[k].append(from_complex(x))
        return out

    def _comparable(self, g: int, other: int) -> bool:
        """Gap ``other`` exists and is comparable in length with gap ``g`` (``CHAIN_RATIO``)."""
        if other < 0 or other + 1 >= len(self.planes):
            return False
        if CHAIN_RATIO is None:
            return True
        z = [self.planes[i].position for i in (g, g + 1, other, other + 1)]
        r = (z[3] - z[2]) / (z[1] - z[0])
        return 1.0 / CHAIN_RATIO <= r <= CHAIN_RATIO

    # -------------------------------------------------- order 3: shape-based
    def _distance(self, k: int, grid: Grid) -> np.ndarray | None:
        """Signed distance of plane ``k`` on ``grid`` (None when it is empty there)."""
        fixed = grid is self.grid
        if fixed and self.ix[k] in self._sdf:
            return self._sdf[self.ix[k]]
        m = self.planes[k].raster(grid, fixed)
        d = signed_distance(m, grid.spacing) if m.any() else None
        if fixed:
            self._sdf[self.ix[k]] = d
        return d

    def _chained(self, g, grp, grid, order):
        """A group's regions on the planes before and after its gap: those matched with it
        in the neighbouring gaps (on a local grid the group stands alone), as masks."""
        if order == 1:
            return None, None
        out = []
        for gap, mine, side in ((g - 1, grp.first, 1), (g + 1, grp.second, 0)):
            k = gap if side == 1 else gap + 1
            if not self._comparable(g, gap) or self.planes[k].empty:
                out.append(None)
                continue
            regs = self.planes[k].regions
            idx = set()
            for other in self.gap_flows(gap).groups:
                near, far = (other.second, other.first) if side == 1 else (other.first, other.second)
                if set(near) & set(mine):
                    idx |= set(far)
            m = grid.rasterize([regs[i] for i in sorted(idx)])
            out.append(m if m.any() else None)
        return tuple(out)

    def _blend(self, g, ts, grid, masks, neighbours=None, *, order) -> list[np.ndarray]:
        """Zero level of the signed-distance blend of planes ``g`` and ``g + 1`` on ``grid``:
        linear in t, plus (order 3) the cubic Hermite terms of each end whose neighbouring
        drawn plane is there (tangents from the two neighbours of that end). ``masks`` and
        ``neighbours``: the two planes and their neighbours on ``grid`` when not the whole
        planes (None: no neighbour there)."""
        if masks is None:
            d0, d1 = self._distance(g, grid), self._distance(g + 1, grid)
        else:
            d0, d1 = (signed_distance(m, grid.spacing) for m in masks)
        if d0 is None or d1 is None:  # an empty plane (whole-plane blend): nothing in between
            d0 = np.full(grid.shape, np.inf) if d0 is None else d0
            d1 = np.full(grid.shape, np.inf) if d1 is None else d1
        cp = cq = None
        if order > 1 and np.isfinite(d0).all() and np.isfinite(d1).all():
            z = [pl.position for pl in self.planes]
            h = z[g + 1] - z[g]
            if neighbours is not None:
                da, db = (None if m is None else signed_distance(m, grid.spacing) for m in neighbours)
            else:
                da = self._distance(g - 1, grid) if self._comparable(g, g - 1) and not self.planes[g - 1].empty else None
                db = self._distance(g + 2, grid) if self._comparable(g, g + 1) and not self.planes[g + 2].empty else None
            if da is not None:  # Bessel tangent at plane g, minus the secant (per t)
                hp = z[g] - z[g - 1]
                cp = h * ((d0 - da) / hp - (d1 - d0) / h) * h / (hp + h)
            if db is not None:
                hn = z[g + 2] - z[g + 1]
                cq = h * ((db - d1) / hn - (d1 - d0) / h) * h / (h + hn)
        out = []
        # The cubic terms are limited to the two drawn planes' range (as PCHIP limits its
        # tangents): a pixel inside (outside) both stays inside (outside), as with the linear
        # blend; unlimited, the negative weights of the neighbours could empty a gap.
        lo, hi = (np.minimum(d0, d1), np.maximum(d0, d1)) if cp is not None or cq is not None else (None, None)
        with np.errstate(invalid="ignore"):
            for t in ts:
                d = (1.0 - t) * d0 + t * d1
                if cp is not None:
                    d = d + (t**3 - 2 * t**2 + t) * cp
                if cq is not None:
                    d = d + (t**3 - t**2) * cq
                if lo is not None:
                    d = np.clip(d, lo, hi)
                out.append(d < 0)
        return out


def _partner(arcs, key, side):
    """The arc of a neighbouring gap continuing contour ``key``: the outer boundary goes
    on as the outer boundary, a hole as the hole it was matched with."""
    for arc in arcs:
        if key[0] == "outer" and arc.key[0] == "outer":
            return arc
        if key[0] == "hole" and arc.key[0] == "hole":
            mine = key[1] if side == 1 else key[2]
            theirs = arc.key[2] if side == 1 else arc.key[1]
            if mine == theirs:
                return arc
    return None


def _velocities(arc, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Complex velocities (mm per mm of plane position) leaving ``x0`` and reaching ``x1``."""
    dz = as_complex(arc.x1) - as_complex(arc.x0)
    ratio = 1.0 / np.sinc(arc.theta / (2 * np.pi)) / h
    return dz * np.exp(-0.5j * arc.theta) * ratio, dz * np.exp(0.5j * arc.theta) * ratio


def _affine_field(points: np.ndarray, v: np.ndarray, query: np.ndarray) -> np.ndarray:
    """The velocities ``v`` given at ``points`` (``(M, 2)``) as a similarity motion field
    ``a (z - mean) + b`` (least squares), evaluated at the complex points ``query``: the
    neighbouring gap's velocity at this gap's points, whatever the two samplings."""
    z = as_complex(points)
    zbar = z.mean()
    w = z - zbar
    a = np.vdot(w, v) / max(np.vdot(w, w).real, 1e-300)
    return a * (query - zbar) + v.mean()


def _expansion(v: np.ndarray, z: np.ndarray) -> float:
    """The expansion rate ``Re a`` of the similarity field ``a (z - mean) + b`` fitted to
    the velocities ``v`` at the points ``z`` (per mm of plane position)."""
    w = z - z.mean()
    return float((np.vdot(w, v) / max(np.vdot(w, w).real, 1e-300)).real)


def _rates(e0: float, e1: float, h0: float, h1: float) -> tuple[float, float]:
    """The Bessel and PCHIP (Fritsch-Butland) estimates of a contour's expansion rate at a
    drawn plane, from the rates ``e0`` of the gap before it (length ``h0``) and ``e1`` of
    the gap after (``h1``): the velocities' own expansion, so that Bessel's estimate is
    exactly the expansion of the Bessel mean velocity."""
    bessel = (h1 * e0 + h0 * e1) / (h0 + h1)
    if e0 * e1 <= 0:
        pchip = 0.0
    else:
        w0, w1 = 2 * h1 + h0, h1 + 2 * h0
        pchip = (w0 + w1) / (w0 / e0 + w1 / e1)
    return bessel, pchip


def _shift_rates(v0: complex, v1: complex, h0: float, h1: float) -> tuple[complex, complex]:
    """The Bessel and the limited estimate of the centroid's velocity at a drawn plane, from
    its velocities ``v0`` in the gap before (length ``h0``) and ``v1`` after (``h1``). The
    limited one is zero where the centroid stops or turns back (the two at 90 degrees or
    more), else Bessel's at most 3x the smaller speed (Fritsch-Carlson's bound), so a region
    that moved and then stays put is not carried past its drawn place (a one-voxel region
    left its pixel and the gap got nothing)."""
    bessel = (h1 * v0 + h0 * v1) / (h0 + h1)
    if (v0.conjugate() * v1).real <= 0:
        return bessel, 0j
    bound = 3.0 * min(abs(v0), abs(v1))
    return bessel, bessel if abs(bessel) <= bound else bessel * (bound / abs(bessel))


def _similarity_part(d: np.ndarray, z0: np.ndarray, rates, shift_rates=None) -> np.ndarray:
    """The correction ``d`` (complex, one per point ``z0``) projected on the similarity
    motions, ``a (z0 - mean) + b`` (least squares), its expansion rate ``Re a`` limited
    (``rates``: the Bessel and monotone estimates from :func:`_rates`).

    The projection keeps Theorem 3 through the stack (a similarity of S[0] plus similarity
    velocities is a similarity) and drops the point-to-point noise of velocities taken from
    pixel contours. The expansion is the size's Hermite tangent at the plane: Bessel's
    estimate is replaced by the monotone (Fritsch-Butland) one, so the size never overshoots
    between two drawn planes (zero where the size stops growing or turns back); the
    translation likewise with ``shift_rates`` (from :func:`_shift_rates`).
    """
    w = z0 - z0.mean()
    a = np.vdot(w, d) / max(np.vdot(w, w).real, 1e-300)
    bessel, monotone = rates
    b = d.mean()
    if shift_rates is not None:  # the centroid's tangent limited as the size's
        b = b - (shift_rates[0] - shift_rates[1])
    return (a - (bessel - monotone)) * w + b


def _vanish(plane: Plane, ts, fills, grid, step) -> None:
    """The structure ends at a plane drawn empty (t = 1): area falls linearly to zero."""
    g = grid if grid is not None else Grid.around(plane.regions, step, margin=2 * step + 1.0)
    for fill, m in zip(fills, vanish(plane.raster(g, grid is not None), ts, spacing=g.spacing)):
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
