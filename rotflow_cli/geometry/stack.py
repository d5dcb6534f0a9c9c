"""The one stack engine: drawn planes' regions (mm) -> what lies at the planes between them.

Every input format is an adapter around this module: label images
(:mod:`rotflow_cli.pipeline.fill`) and RTSTRUCTs (:mod:`rotflow_cli.pipeline.rtstruct.fill`)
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

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from rotflow_cli.geometry import merge
from rotflow_cli.geometry import tangents as tg
from rotflow_cli.geometry.contours import Region, signed_area
from rotflow_cli.geometry.correspondence import Correspondence
from rotflow_cli.geometry.flows import as_complex, from_complex, mean
from rotflow_cli.geometry.interpolate import (
    Method,
    region_arcs,
    regions_mm,
    signed_distance,
    vanish,
)
from rotflow_cli.geometry.planes import LOCAL_MAX_PX, Grid, Plane, PlaneFill, StackReport
from rotflow_cli.geometry.selfcheck import SelfCheck
from rotflow_cli.geometry.topology import match_regions

__all__ = ["Grid", "Plane", "PlaneFill", "StackReport", "interpolate_stack", "interpolate_pair", "AREA_RANGE",
           "LOCAL_MAX_PX"]

#: Accepted range of the area of a flowed region, relative to the linear blend of the
#: two drawn areas. Outside it the flow is taken to have failed (a bad correspondence)
#: and the group falls back to shape-based interpolation.
AREA_RANGE = (0.5, 1.6)
#: A gap's stack terms use a neighbouring gap only when that gap is at most this many
#: times as long or as short (None: any).
CHAIN_RATIO: float | None = 2.0
#: A one-to-one flow between regions whose areas differ by this factor or more is taken, at
#: each t where its area falls below the linear blend of the two areas, at the later (or
#: earlier) time where it reaches that area, towards the larger region (None: off). A flow
#: moves the boundary, so a growing region's area grows as t squared, where a round organ's
#: end (a sphere's cap) grows linearly. Off: measured (benchmarks/RESULTS.md, helper h25b),
#: 3.0 gains +0.0004 / +0.0008 on the TS CT / SlicerRT RTSTRUCTs at k = 3 (femoral heads'
#: and bladder's ends +0.02 to +0.07 per plane) and +0.0005 / +0.0009 on the real label
#: volumes at k = 3 / 5, but a rib's end of 90 -> 18 pixels (TS CT 1 mm label 115, k = 5)
#: falls 0.825 -> 0.766, under ITK MCI's 0.796; 1.0-2.0 lose on TS CT at k = 3.
RETIME_RATIO: float | None = None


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
        engine.checker = SelfCheck(engine, check, candidates, margin, floor)
    return [engine.fill_gap(g) for g in range(len(targets))]


def interpolate_pair(
    mask0: np.ndarray,
    mask1: np.ndarray,
    ts: Sequence[float],
    *,
    spacing: Sequence[float],
    method: Method = Method.ROTATIONAL,
    correspondence: Correspondence = Correspondence.SHIFT,
) -> list[np.ndarray]:
    """In-between slices of one label from its drawn slices ``mask0`` and ``mask1``.

    Two drawn slices through the stack engine (:func:`interpolate_stack`):
    with ``Method.ROTATIONAL``, each group of regions that pair one-to-one (see
    :func:`match_regions`) is carried by rotational flows, holes included; groups that
    branch, merge, appear or vanish, and flows whose area goes out of range, are
    filled by shape-based interpolation inside a box around that group.

    Parameters
    ----------
    mask0, mask1 : ndarray of shape (R, C)
        The drawn slices at t = 0 and t = 1.
    ts : sequence of float
        Parameters of the slices wanted, in (0, 1), from physical positions.
    spacing : (float, float)
        Pixel size ``(row_mm, col_mm)``.

    Returns
    -------
    slices : list of ndarray of bool, shape (R, C)
    """
    method = Method(method)
    spacing = np.asarray(spacing, dtype=float)
    grid = Grid(np.zeros(2), spacing, mask0.shape)
    rot = method is Method.ROTATIONAL
    planes = [Plane(t, (lambda m=m: regions_mm(m, spacing)) if rot else [], m) for t, m in ((0.0, mask0), (1.0, mask1))]
    (fills,) = interpolate_stack(
        planes, [list(ts)], method=method, correspondence=correspondence,
        step=0.5 * float(spacing.min()), grid=grid,
    )
    return [f.to_mask(grid) for f in fills]


@dataclass
class _GapFlows:
    """One gap's region groups and, per one-to-one group that flows, its arcs."""

    groups: list
    arcs: dict  # (i0, i1) -> list of Arc, for the one-to-one groups
    flowed: dict = field(default_factory=dict)  # (i0, i1) -> the arcs at the gap's t values
    per_arc: dict = field(default_factory=dict)  # (i0, i1) -> the same, one (t, point, 2) array per arc
    plausible: dict = field(default_factory=dict)  # (i0, i1) -> their areas are plausible
    #: id of an arc -> its ends as tangents.Centred and its end velocities (order 3), once
    #: per arc: they serve its own gap and, through the chain, both neighbouring gaps
    terms: dict = field(default_factory=dict)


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

    def sub(self, keep: list[int], ts, step: float) -> _Stack:
        """The sub-stack of planes ``keep`` (numbers in this stack) with gaps' ``ts``,
        sharing this stack's caches and never sweeping them (the self-check's)."""
        s = _Stack([self.planes[i] for i in keep], keep, ts, self.method, self.corr, step, self.grid,
                   self.order, StackReport(), flows=self._flows, sdf=self._sdf, sweep=False)
        s.parent = self
        return s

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
                    curved = self._curved(g, gf, grp, arcs, ts, flowed)
                    if curved is not None and _areas_plausible(curved, a, b, ts):
                        flowed = curved
                if RETIME_RATIO is not None:
                    flowed = self._retimed(g, gf, grp, arcs, ts, flowed, order > 1 and flowed is not gf.flowed[key])
            parts = None
            # a merge or split: each region flows into its part of the joined one (on a label
            # image's grid, or a local grid in contour space, where the RTSTRUCT writer makes
            # the union one clean set of rings: geometry/rings.py)
            if flowed is None and method is Method.ROTATIONAL and not grp.one_to_one:
                parts = merge.carry(grp, reg0, reg1, ts, self.grid, self.step, self.corr,
                                    lambda f, a, b: _areas_plausible(f, a, b, ts))
            if flowed is None:
                fallback.append(grp)  # a merge or split carried by its parts' flows keeps its blend too
                if parts is None:
                    self.report.fallback_groups += 1
                    continue
            self.report.flow_groups += 1
            for k, fill in enumerate(fills):
                if parts is None:
                    fill.flowed.append(flowed[k])
                else:
                    fill.flowed.extend(parts[k])
                fill.common = (p, q)
        if not fallback:
            return
        grid = self.grid
        if grid is not None:  # the whole planes' blend, inside boxes round the groups
            by_time: dict[tuple, np.ndarray] = {}  # the blend's t values -> the zone blended with them
            for grp in fallback:
                zone = grid.box([reg0[i] for i in grp.first]) | grid.box([reg1[j] for j in grp.second])
                key = tuple(_merge_times(grp, ts))
                by_time[key] = by_time[key] | zone if key in by_time else zone
            for key, zone in by_time.items():
                for fill, m in zip(fills, self._blend(g, list(key), grid, None, order=order)):
                    fill.shaped.append((grid, m & zone))
            return
        for grp in fallback:
            a, b = [reg0[i] for i in grp.first], [reg1[j] for j in grp.second]
            local = Grid.around(a + b, self.step, margin=4 * self.step + 2.0)
            m0, m1 = local.rasterize(a), local.rasterize(b)
            times = _merge_times(grp, ts)
            if m0.any() and m1.any():
                masks = self._blend(g, times, local, (m0, m1), self._chained(g, grp, local, order), order=order)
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
                        per_arc = [arc.at_each(ts) for arc in ra]
                        gf.per_arc[key] = per_arc
                        gf.flowed[key] = [[points[k] for points in per_arc] for k in range(len(ts))]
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
                return (arcs, gf) if gf.plausible[(i0, i1)] else None
        return None

    @staticmethod
    def _terms(gf: _GapFlows, arc, h: float):
        """``(Centred x0, Centred x1, v leaving x0, v reaching x1)`` of an arc of the gap
        ``gf`` (of length ``h``), computed once."""
        terms = gf.terms.get(id(arc))
        if terms is None:
            terms = gf.terms[id(arc)] = (tg.Centred(as_complex(arc.x0)), tg.Centred(as_complex(arc.x1)),
                                         *tg.velocities(arc, h))
        return terms

    def _retimed(self, g, gf, grp, arcs, ts, flowed, curved):
        """``flowed`` re-timed by area (:func:`_retime`); ``curved``: with the Hermite terms."""
        a0, a1 = (self.planes[g + i].regions[j].area for i, j in ((0, grp.first[0]), (1, grp.second[0])))

        def at(times):
            per_arc = [arc.at_each(times) for arc in arcs]
            out = self._curved(g, gf, grp, arcs, times, None, per_arc) if curved else None
            return out if out is not None else [[pa[k] for pa in per_arc] for k in range(len(times))]

        return _retime(ts, a0, a1, flowed, at, lambda f: sum(signed_area(p) for p in f))

    def _curved(self, g, gf, grp, arcs, ts, flowed, per_arc=None):
        """The gap's flows (``flowed``: the arcs at ``ts``, or ``per_arc`` at ``ts``) with the
        Hermite correction of each end that has a chain; None when neither has."""
        h = self.planes[g + 1].position - self.planes[g].position
        prev = self._neighbour_arcs(g - 1, grp.first[0], 1) if self._comparable(g, g - 1) else None
        nxt = self._neighbour_arcs(g + 1, grp.second[0], 0) if self._comparable(g, g + 1) else None
        if prev is None and nxt is None:
            return None
        hp = None if prev is None else self.planes[g].position - self.planes[g - 1].position
        hn = None if nxt is None else self.planes[g + 2].position - self.planes[g + 1].position
        per_arc = gf.per_arc[(grp.first[0], grp.second[0])] if per_arc is None else per_arc
        out = [[] for _ in ts]
        for c, arc in enumerate(arcs):
            z0, z1, vplus, vminus = self._terms(gf, arc, h)
            dp = dq = None
            if prev is not None:
                pa = tg.partner(prev[0], arc.key, 1)
                if pa is not None:
                    _, end, _, reaching = self._terms(prev[1], pa, hp)
                    vin = tg.affine_field(end, reaching, z0)
                    dp = h * (vin - vplus) / (hp + h)
                    dp = tg.similarity_part(dp, z0, tg.rates(tg.expansion(vin, z0), tg.expansion(vplus, z0), hp, h),
                                          tg.shift_rates(mean(vin), mean(vplus), hp, h))
            if nxt is not None:
                na = tg.partner(nxt[0], arc.key, 0)
                if na is not None:
                    start, _, leaving, _ = self._terms(nxt[1], na, hn)
                    vout = tg.affine_field(start, leaving, z1)
                    dq = h * (vout - vminus) / (h + hn)
                    dq = tg.similarity_part(dq, z1, tg.rates(tg.expansion(vminus, z1), tg.expansion(vout, z1), h, hn),
                                          tg.shift_rates(mean(vminus), mean(vout), h, hn))
            # all t at once (the same numbers as one t at a time: each row's coefficient
            # is the same scalar, only the calls are fewer)
            x = as_complex(per_arc[c][: len(ts)])  # the flowed points of this arc at every t
            if dp is not None:
                x = x + np.array([h * (t**3 - 2 * t**2 + t) for t in ts])[:, None] * dp
            if dq is not None:
                x = x + np.array([h * (t**3 - t**2) for t in ts])[:, None] * dq
            for k, points in enumerate(from_complex(x)):
                out[k].append(points)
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


#: Regions that merge (or split) within a gap: the shape-based blend's weight runs as
#: ``t ** MERGE_POWER`` towards the side where they are one region (None: linear in t), so
#: the joined shape grows in from the side where it is drawn (issue 25.2). Off: measured on
#: the 27 OpenKBP mandibles and parotids of tests/data, 0.5 gave k = 3 0.8770 -> 0.8787 and
#: k = 5 0.8371 -> 0.8363 (0.7: 0.8792, 0.8370), with single structures -0.06 to +0.034.
MERGE_POWER: float | None = None


def _retime(ts, a0, a1, fills, at, area) -> list:
    """Where the two drawn areas ``a0``, ``a1`` differ by :data:`RETIME_RATIO` or more, each
    of ``fills`` (at ``ts``) whose ``area`` falls below the linear blend of the two is replaced
    by ``at([t'])``, the fill at the time towards the larger side where it reaches that area."""
    out = list(fills)
    if RETIME_RATIO is None or min(a0, a1) <= 0 or max(a0, a1) < RETIME_RATIO * min(a0, a1):
        return out
    for k, t in enumerate(ts):
        ref = (1 - t) * a0 + t * a1
        if area(fills[k]) >= ref:
            continue
        times = np.linspace(t, 1.0 if a1 > a0 else 0.0, 9)
        areas = [area(fills[k])] + [area(f) for f in at(list(times[1:]))]
        j = next((j for j in range(1, 9) if areas[j] >= ref), 8)
        w = (ref - areas[j - 1]) / (areas[j] - areas[j - 1]) if areas[j] > areas[j - 1] else 1.0
        out[k] = at([float(times[j - 1] + w * (times[j] - times[j - 1]))])[0]
    return out


def _merge_times(grp, ts) -> list[float]:
    """The t values of a fallback group's blend: ``ts``, or re-timed towards the side with
    one region when the other has several (:data:`MERGE_POWER`)."""
    if MERGE_POWER is None or grp.one_to_one or not grp.first or not grp.second:
        return list(ts)
    if len(grp.second) == 1 < len(grp.first):
        return [float(t) ** MERGE_POWER for t in ts]
    if len(grp.first) == 1 < len(grp.second):
        return [1.0 - (1.0 - float(t)) ** MERGE_POWER for t in ts]
    return list(ts)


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
