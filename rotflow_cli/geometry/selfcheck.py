"""The stack engine's self-check: which candidate fills a gap.

Each interior drawn plane of a structure is left out of a sub-stack and predicted from its
two drawn neighbours by each candidate (order-3 flows, order-1 flows, cubic shape-based),
scored by Dice against what was drawn there; a gap, or the whole structure, is filled by
the candidate that predicted best. :func:`~rotflow_cli.geometry.stack.interpolate_stack`
builds one when asked (``check=``); it is off by default (benchmarks/RESULTS.md: a small
gain for 1.5x the time).
"""

from __future__ import annotations

import numpy as np

from rotflow_cli.geometry.interpolate import Method
from rotflow_cli.geometry.planes import Grid
from rotflow_cli.geometry.raster import rasterize

__all__ = ["CANDIDATES", "CHECK_STEP_FACTOR", "SelfCheck"]

#: The self-check predicts a left-out plane with contour points this many times as far
#: apart as the fill's (half the correspondence work; a score, not a fill).
CHECK_STEP_FACTOR = 2.0
#: The candidates of the self-check, the first is kept on a tie.
CANDIDATES = ((Method.ROTATIONAL, 3), (Method.ROTATIONAL, 1), (Method.SDF, 3))


class SelfCheck:
    """Which candidate fills a gap: each interior drawn plane is predicted from its two
    drawn neighbours (the plane left out of the stack) by each candidate and scored
    against what was drawn there (Dice); a gap takes the candidate that predicted its two
    planes best (``per="gap"``), or a structure the one that predicted all its planes best
    (``per="structure"``). A candidate must beat the first by more than ``margin``.

    ``engine`` is the stack engine that asks (``rotflow_cli.geometry.stack._Stack``): a
    plane is predicted by its sub-stacks (``engine.sub``), which share its caches."""

    def __init__(self, engine, per: str, candidates, margin: float, floor: float):
        if per not in ("gap", "structure"):
            raise ValueError(f"check must be 'gap' or 'structure', not {per!r}")
        self.e, self.per, self.margin, self.floor = engine, per, float(margin), float(floor)
        self.cands = [(Method(m), int(o)) for m, o in (candidates or CANDIDATES)]
        if engine.method is Method.SDF:
            self.cands = [c for c in self.cands if c[0] is Method.SDF] or [(Method.SDF, engine.order)]
        self._scores: dict[int, dict | None] = {}
        self._whole = None

    def choice(self, g: int) -> tuple[Method, int]:
        if self.per == "gap":
            return self._pick(self._rows((g, g + 1)))
        if self._whole is None:
            for j in range(1, len(self.e.planes) - 1):
                self.score(j)
                for k in [k for k in self.e._sdf if k < j - 2]:
                    del self.e._sdf[k]
            rows = self._rows(range(1, len(self.e.planes) - 1))
            self._whole = {c: float(np.mean([r[c] for r in rows])) for c in self.cands} if rows else None
        return self._pick([self._whole] if self._whole else [])

    def _rows(self, planes) -> list[dict]:
        return [s for s in (self.score(j) for j in planes) if s is not None and max(s.values()) >= self.floor]

    def _pick(self, rows) -> tuple[Method, int]:
        if not rows:
            return self.cands[0]
        mean = {c: float(np.mean([r[c] for r in rows])) for c in self.cands}
        best = max(self.cands, key=lambda c: mean[c])
        return best if mean[best] > mean[self.cands[0]] + self.margin else self.cands[0]

    def score(self, j: int) -> dict | None:
        """Dice of each candidate's prediction of plane ``j`` from planes ``j - 1`` and
        ``j + 1`` (with ``j - 2`` and ``j + 2`` for the stack terms); None at the ends and
        next to planes drawn empty."""
        if j in self._scores:
            return self._scores[j]
        e, n = self.e, len(self.e.planes)
        out = None
        if 1 <= j < n - 1 and not any(e.planes[i].empty for i in (j - 1, j, j + 1)):
            keep = [i for i in (j - 2, j - 1, j + 1, j + 2) if 0 <= i < n]
            mid = keep.index(j - 1)
            z = [pl.position for pl in e.planes]
            ts = []
            for a, b in zip(keep[:-1], keep[1:]):
                ts.append([(z[j] - z[a]) / (z[b] - z[a])] if b - a == 2 else e.ts[a])
            sub = e.sub(keep, ts, e.step * CHECK_STEP_FACTOR)
            truth, raster = self._raster(j)
            out = {}
            for m, o in self.cands:
                (fill,) = sub.fill_gap(mid, m, o)
                pred = raster(fill)
                tot = int(truth.sum()) + int(pred.sum())
                out[(m, o)] = 2.0 * int((truth & pred).sum()) / tot if tot else 1.0
        self._scores[j] = out
        return out

    def _raster(self, j):
        """Plane ``j`` as drawn, and a function rasterising a fill, on one grid: the fixed
        grid, or a local grid round plane ``j`` and its neighbours."""
        e = self.e
        if e.grid is not None:  # a crop of it round the three planes: less to rasterise
            masks = [e.planes[i].raster(e.grid, True) for i in (j - 1, j, j + 1)]
            crop, grid = _crop(np.logical_or.reduce(masks), e.grid, CHECK_MARGIN_PX)
            truth = masks[1][crop]
        else:
            regs = [r for i in (j - 1, j, j + 1) for r in e.planes[i].regions]
            grid = Grid.around(regs, e.step, margin=4 * e.step + 2.0)
            crop = None
            truth = grid.rasterize(e.planes[j].regions)

        def raster(fill):
            out = np.zeros(grid.shape, dtype=bool)
            for polys in fill.flowed:
                out |= rasterize([grid.to_pixels(p) for p in polys], grid.shape, rule="positive")
            for g, m in fill.shaped:
                out |= m[crop] if g is e.grid else grid.rasterize(g.regions(m))
            if fill.common is not None:
                out |= fill.common_mask(e.grid)[crop] if crop is not None else fill.common_mask(grid)
            return out

        return truth, raster


#: Margin (pixels) of the self-check's crop of a fixed grid, room for flows that bulge.
CHECK_MARGIN_PX = 8


def _crop(box: np.ndarray, grid: Grid, margin: int):
    """The slices of ``grid`` round the true pixels of ``box`` (with ``margin``), and that
    crop as a grid of its own."""
    rows, cols = np.flatnonzero(box.any(axis=1)), np.flatnonzero(box.any(axis=0))
    r0, r1 = max(rows[0] - margin, 0), min(rows[-1] + margin + 1, grid.shape[0])
    c0, c1 = max(cols[0] - margin, 0), min(cols[-1] + margin + 1, grid.shape[1])
    origin = grid.origin + np.array([c0, r0]) * grid.spacing[::-1]
    return (slice(r0, r1), slice(c0, c1)), Grid(origin, grid.spacing, (r1 - r0, c1 - c0))
