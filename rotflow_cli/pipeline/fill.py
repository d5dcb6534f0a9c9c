"""Slice filling of label volumes: drawn slices -> contours -> flows -> filled volume.

The volume is an array ``(z, y, x)`` with a voxel size per array axis; the slice axis
is moved to the front internally, so everything below works on ``(slice, row, col)``.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from rotflow_cli.errors import AxisError, InputError
from rotflow_cli.geometry import cadence as cad
from rotflow_cli.geometry.correspondence import Correspondence
from rotflow_cli.geometry.interpolate import Method, regions_mm, regions_mm_stack
from rotflow_cli.geometry.pieces import bounding_boxes, slice_pieces
from rotflow_cli.geometry.planes import masks_of
from rotflow_cli.geometry.stack import Grid, Plane, StackReport, interpolate_stack
from rotflow_cli.pipeline.parallel import run_shared

__all__ = ["FillReport", "LabelReport", "gap_counts", "detect_axis", "fill_volume"]

log = logging.getLogger(__name__)

#: In-plane margin (pixels) around a label's bounding box, room for flows that bulge.
_MARGIN = 8
#: Labels are shared among processes (``workers``) only in shares of at least this cost
#: (slices x (rows + columns) of their boxes; about 3.6 us each on the speed reference case,
#: so 20000 is some 70 ms of work: a forked process costs 10-40 ms).
MIN_SHARE_COST = 20_000
#: A long gap (geometry.cadence) whose two sides overlap in-plane is bridged all the same.
OVERLAP_BRIDGES = True


@dataclass
class LabelReport:
    label: int
    drawn_slices: int
    filled_slices: int
    gaps: int
    #: empty slices taken as drawn empty without --every (runs of several cadences, geometry.cadence)
    drawn_empty: int = 0


    def why_none(self, unit: str = "slice") -> str:
        """Why this label got no filled slice (when it got none)."""
        if self.drawn_slices < 2:
            return f"drawn on {'no' if not self.drawn_slices else 'one'} {unit}"
        if not self.gaps and self.drawn_empty:
            return (f"its empty {unit}s are runs of several drawing steps between parts apart in-plane, "
                    "taken as drawn empty")
        if not self.gaps:
            return f"no empty {unit} inside the extent"
        return f"only {unit}s drawn empty (--every) or taken by other labels between drawn {unit}s"


@dataclass
class FillReport:
    axis: int
    labels: list[LabelReport] = field(default_factory=list)
    conflicts: int = 0

    @property
    def filled_slices(self) -> int:
        return sum(r.filled_slices for r in self.labels)

    def structure_lines(self, names: dict[int, str], *, verbose: bool, unit: str = "slice",
                        kind: str = "label") -> list[str]:
        """One line per label (``verbose``), or per label left unfilled while others were
        filled (a partial fill is never silent): its slices filled, or why none were."""
        filled_any = any(r.filled_slices for r in self.labels)
        lines = []
        for r in self.labels:
            if not verbose and (r.filled_slices or not filled_any):
                continue
            who = f"{kind} {r.label}" + (f" ({names[r.label]})" if r.label in names else "")
            if r.filled_slices:
                lines.append(f"rotflow:   {who}: {r.filled_slices} {unit}(s) filled between {r.drawn_slices} drawn")
            else:
                lines.append(f"rotflow:   {who}: none filled ({r.why_none(unit)})")
        return lines


def _gap_slices(present: np.ndarray) -> int:
    idx = np.flatnonzero(present)
    if idx.size < 2:
        return 0
    return int((idx[-1] - idx[0] + 1) - idx.size)


def gap_counts(array: np.ndarray, labels: Sequence[int] | None = None) -> dict[int, int]:
    """Number of empty slices inside the labels' extents, per array axis.

    Returns
    -------
    counts : dict
        ``{array_axis: n}`` summed over labels.
    """
    boxes = bounding_boxes(array)
    if labels is not None:
        boxes = {k: v for k, v in boxes.items() if k in set(labels)}
    counts = {0: 0, 1: 0, 2: 0}
    for lab, box in boxes.items():
        m = array[box] == lab
        for ax in range(3):
            other = tuple(a for a in range(3) if a != ax)
            counts[ax] += _gap_slices(m.any(axis=other))
    return counts


def detect_axis(array: np.ndarray, labels: Sequence[int] | None = None) -> int:
    """The array axis along which the labels have gaps.

    The axis with the most empty slices inside the labels' extents wins. A structure
    that moves sideways between drawn slices leaves a few gaps along the other axes
    too; a warning is logged only when the runner-up has at least a quarter as many.

    Raises
    ------
    AxisError
        When two axes have equally many gap slices (and at least one), which is
        ambiguous; pass the axis explicitly then.
    """
    counts = gap_counts(array, labels)
    order = sorted(counts, key=lambda a: -counts[a])
    best, second = order[0], order[1]
    names = {2: "x", 1: "y", 0: "z"}
    if counts[best] == 0:
        return 0
    if counts[second] == counts[best]:
        raise AxisError(
            "cannot tell the slice axis: labels have gaps along "
            + " and ".join(f"{names[a]} ({counts[a]} slices)" for a in order if counts[a])
            + "; pass --axis x|y|z"
        )
    if counts[second] >= 0.25 * counts[best]:
        log.warning(
            "gaps along several axes (%s); filling along %s, pass --axis to choose",
            ", ".join(f"{names[a]}: {counts[a]}" for a in order if counts[a]),
            names[best],
        )
    return best


def fill_volume(
    array: np.ndarray,
    spacing: Sequence[float],
    *,
    axis: int,
    method: Method = Method.ROTATIONAL,
    correspondence: Correspondence = Correspondence.SHIFT,
    labels: Sequence[int] | None = None,
    positions: Sequence[float] | None = None,
    workers: int | None = None,
    inplace: bool = False,
    every: int | None = None,
    order: int = 3,
    check: str | None = None,
) -> tuple[np.ndarray, FillReport]:
    """Fill every run of empty slices between two drawn slices of each label.

    Parameters
    ----------
    array : ndarray of shape (Z, Y, X), integer
        Label volume; 0 is background.
    spacing : sequence of 3 float
        Voxel size in mm per array axis.
    axis : int
        Array axis of the slices.
    method : Method
        ``ROTATIONAL`` (default) or ``SDF``.
    labels : sequence of int, optional
        Labels to fill; the others are copied unchanged. Default: all.
    positions : sequence of float, optional
        Physical position (mm) of every slice along ``axis``; default
        ``index * spacing[axis]``. The flow parameter t comes from these.
    workers : int, optional
        Processes interpolating labels in parallel (this one and ``workers - 1`` forked,
        :mod:`rotflow_cli.pipeline.parallel`); default 1. The result is the same for any
        number. ``rotflow fill`` uses 2 on 2 cores or more (benchmarks/RESULTS.md).
    inplace : bool
        Fill ``array`` itself instead of a copy (saves one volume of memory and the
        time to copy it; every interpolation is computed before the first write).
    every : int, optional
        The structures were drawn on every ``every``-th slice, counted from each label's
        first drawn slice: an empty slice of that series inside the label's extent was
        drawn *empty* (the structure is absent there) and is not bridged. Next to such a
        slice the structure ends (or starts) by :func:`~rotflow_cli.geometry.interpolate.vanish`.
        Drawn slices between two members of the series raise InputError (a wrong ``every``).
        Default: inferred (:mod:`rotflow_cli.geometry.cadence`): a gap of several cadences
        between regions that do not overlap in-plane was drawn empty on that cadence; every
        other gap is bridged.
    order : {3, 1}
        3 (default): flows and shape-based blends through the whole drawn stack
        (:func:`~rotflow_cli.geometry.stack.interpolate_stack`); 1: each gap from its two
        drawn slices alone.
    check : {None, "gap", "structure"}
        The engine's self-check (:func:`~rotflow_cli.geometry.stack.interpolate_stack`);
        off by default (measured in benchmarks/RESULTS.md: a small gain for +35 % time).

    Returns
    -------
    filled : ndarray
        A new array of the same shape and dtype (``array`` itself with ``inplace``).
        Voxels that are non-zero in ``array`` are never changed. A filled slice keeps no
        piece under ``FRAGMENT_MM2`` beside a larger one unless a drawn slice of its gap
        has a piece as small.
    report : FillReport

    Notes
    -----
    Labels are filled independently. A background voxel that the fills of several
    labels claim goes to the label whose fill covers the smaller area on that slice,
    so a structure drawn inside another stays on top of it; ties go to the lower
    label value. But when one label was filled there across a gap more than
    ``GAP_RATIO`` (1.5) times as long as the other's, the shorter gap wins: a label
    bridged across slices where it was not drawn is the less certain of the two. Drawn
    voxels are never overwritten.

    Examples
    --------
    >>> a = np.zeros((3, 5, 5), np.uint8); a[0, 1:4, 1:4] = 1; a[2, 1:4, 1:4] = 1
    >>> out, rep = fill_volume(a, (2.0, 1.0, 1.0), axis=0)
    >>> int(out[1].sum()), rep.filled_slices
    (9, 1)
    """
    method = Method(method)
    correspondence = Correspondence(correspondence)
    if array.ndim != 3:
        raise InputError(f"array must be 3-D, not {array.ndim}-D")
    if axis not in (0, 1, 2):
        raise AxisError(f"axis must be 0, 1 or 2, not {axis!r}")
    if every is not None and (int(every) != every or every < 2):
        raise InputError(f"every must be an integer >= 2, not {every!r}")
    if order not in (1, 3):
        raise InputError(f"order must be 1 or 3, not {order!r}")
    spacing = np.asarray(spacing, dtype=float)
    src = np.moveaxis(array, axis, 0)
    out_full = array if inplace else array.copy()
    out = np.moveaxis(out_full, axis, 0)
    plane_spacing = tuple(np.delete(spacing, axis))
    if positions is None:
        positions = np.arange(src.shape[0]) * spacing[axis]
    positions = np.asarray(positions, dtype=float)
    if positions.shape != (src.shape[0],) or np.any(np.diff(positions) <= 0):
        raise InputError("slice positions must increase strictly, one per slice")
    claimed = np.zeros(src.shape, dtype=bool)  # voxels set by a fill
    report = FillReport(axis=axis)
    boxes = bounding_boxes(src)
    wanted = set(boxes) if labels is None else {int(v) for v in labels}
    for lab in sorted(wanted - set(boxes)):
        log.warning("label %d is not in the image", lab)
    todo = sorted(wanted & set(boxes))

    crops = {lab: _crop(src, lab, boxes[lab]) for lab in todo}
    # the cadence of a structure too short to have its own (geometry.cadence)
    fallback = None if every else cad.image_cadence([c[2] for c in crops.values()])

    def job(lab):
        crop = crops.pop(lab) if lab in crops else _crop(src, lab, boxes[lab])  # (again: a failed share)
        rep, fills = _label_fills(crop, lab, positions, plane_spacing, method, correspondence, every, order, check,
                                  fallback)
        return rep, _as_bits(fills)

    # Labels may be filled in parallel processes; their fills are applied in label order,
    # so the result does not depend on the number of workers.
    costs = [(b[0].stop - b[0].start) * (b[1].stop - b[1].start + b[2].stop - b[2].start)
             for b in (boxes[lab] for lab in todo)]  # slices x (rows + columns): measured as a fair guide
    results = run_shared(job, todo, costs, max(1, int(workers or 1)), min_share=MIN_SHARE_COST)
    gaps: dict[tuple[int, int], float] = {}  # (slice, label) -> length of the gap filled there
    floors: dict[tuple[int, int], tuple] = {}  # (slice, label) -> (region, drawn on both sides of its gap)
    pieces = []  # (region, label, fewest pixels a piece of it keeps) of each filled slice
    for lab, (rep, packed) in zip(todo, results):
        report.labels.append(rep)
        for region, fill, gap, both, least in _unpacked(packed):
            # background in the input: still 0, or set by an earlier label's fill
            fill = fill & ((out[region] == 0) | claimed[region])
            if not fill.any():
                continue
            rep.filled_slices += 1
            gaps[(region[0], lab)] = gap
            floors[(region[0], lab)] = (region, both)
            taken = fill & claimed[region]
            if taken.any():
                mine = both & fill
                report.conflicts += int(taken.sum())
                fill = _resolve(fill, taken, out[region], lab, {v: gaps.get((region[0], v)) for v in _values(out[region][taken])}, gap)
                if not fill.any():  # lost every voxel: it keeps those it has on both drawn slices
                    fill = mine & ~_held(mine, out[region], region, floors)
            out[region][fill] = lab
            claimed[region] |= fill
            pieces.append((region, lab, least))
    # Last, once every label is in (a later label may take voxels that split an earlier one's
    # fill): the pieces of each filled slice that its drawn slices did not have go (issue 24.3).
    by_label: dict[int, list] = {}
    for region, lab, least in pieces:
        by_label.setdefault(lab, []).append((region, least))
    for lab, items in by_label.items():
        ks = np.array([r[0] for r, _ in items])
        (_, rs, cs), least = items[0][0], np.array([q for _, q in items])
        sub = out[ks, rs, cs]
        drop = _fragments(sub == lab, least) & claimed[ks, rs, cs]
        if drop.any():
            sub[drop] = 0
            out[ks, rs, cs] = sub
    return out_full, report


class _Bits:
    """A boolean array held as bits (np.packbits): a label's fills take 8x less memory
    while they wait to be applied, and 8x less to send back from a fill process."""

    __slots__ = ("shape", "bits")

    def __init__(self, mask: np.ndarray):
        self.shape = mask.shape
        self.bits = np.packbits(mask, axis=None)

    def unpack(self) -> np.ndarray:
        return np.unpackbits(self.bits, count=int(np.prod(self.shape))).reshape(self.shape).view(bool)


def _as_bits(fills):
    """:func:`_label_fills`' fills (all on the label's box) as ``(entries, fill bits, both
    bits)``: the fill masks stacked in one :class:`_Bits`, the gaps' drawn-on-both masks in
    another (once per gap), ``entries`` ``(region, gap, index of its both mask, least)``.
    One array each to pack, send back and unpack instead of two per fill (1200 on the
    speed reference case)."""
    if not fills:
        return [], None, None
    index: dict[int, int] = {}
    boths, entries = [], []
    for region, _, h, both, least in fills:
        if id(both) not in index:
            index[id(both)] = len(boths)
            boths.append(both)
        entries.append((region, h, index[id(both)], least))
    return entries, _Bits(np.stack([f for _, f, _, _, _ in fills])), _Bits(np.stack(boths))


def _unpacked(packed):
    """:func:`_as_bits` undone: ``(region, fill, gap, both, least)`` per fill, the masks as
    views of one array each."""
    entries, fill_bits, both_bits = packed
    if not entries:
        return
    fills, boths = fill_bits.unpack(), both_bits.unpack()
    for (region, h, b, least), fill in zip(entries, fills):
        yield region, fill, h, boths[b], least


def _crop(src, lab, box):
    """A label's mask in its bounding box with a margin in-plane: ``(region, mask, drawn)``,
    ``drawn`` its slices with the label (numbers in the box)."""
    zs, rs, cs = box
    rs = slice(max(rs.start - _MARGIN, 0), min(rs.stop + _MARGIN, src.shape[1]))
    cs = slice(max(cs.start - _MARGIN, 0), min(cs.stop + _MARGIN, src.shape[2]))
    mask = src[zs, rs, cs] == lab
    return (zs, rs, cs), mask, np.flatnonzero(mask.any(axis=(1, 2)))


def _label_fills(crop, lab, positions, plane_spacing, method, correspondence, every=None, order=3, check=None,
                 fallback=None):
    """Interpolated slices of one label (``crop``: from :func:`_crop`): its report and
    ``[(region, mask), ...]``.

    The label's drawn slices become the stack engine's planes (regions in mm on the
    label's pixel grid); the engine's fills come back as masks on that grid.
    """
    (zs, rs, cs), mask, drawn = crop
    rep = LabelReport(label=lab, drawn_slices=int(drawn.size), filled_slices=0, gaps=0)
    if every:  # empty slices of the drawing series are drawn slices too (drawn empty)
        problem = cad.series_problem(drawn + zs.start, int(every))
        if problem:
            raise InputError(f"label {lab}: {problem}")
        drawn = _values(np.concatenate((drawn, np.arange(drawn[0], drawn[-1] + 1, int(every)))))
    else:  # a gap of several cadences whose two sides do not overlap was drawn empty
        empty = [k for g, c in cad.long_gaps(drawn, fallback=fallback)
                 if not (OVERLAP_BRIDGES and (mask[drawn[g]] & mask[drawn[g + 1]]).any())
                 for k in cad.drawn_empty(drawn[g], drawn[g + 1], c)]
        rep.drawn_empty = len(empty)
        if empty:
            log.debug("label %d: slices %s taken as drawn empty (gaps of several cadences)", lab,
                      ", ".join(str(k + zs.start) for k in empty))
            drawn = _values(np.concatenate((drawn, empty)))
    grid = Grid(np.zeros(2), np.asarray(plane_spacing, dtype=float), mask.shape[1:])
    rot = Method(method) is Method.ROTATIONAL
    targets = [positions[zs.start + i + 1 : zs.start + j] for i, j in zip(drawn[:-1], drawn[1:])]
    found = {}  # drawn slice -> its regions, found in one pass for the planes the engine will use
    if rot:
        reach = 1 if order > 1 else 0  # the gaps beside a gap (order 3) use the planes beyond it
        near = {p for g, t in enumerate(targets) if len(t) for p in range(g - reach, g + 2 + reach)}
        use = [int(drawn[p]) for p in sorted(near) if 0 <= p < len(drawn)]
        found = dict(zip(use, regions_mm_stack(mask[use], plane_spacing))) if use else {}
    planes = [
        Plane(positions[zs.start + i], (found[i] if i in found else (lambda m=mask[i]: regions_mm(m, plane_spacing)))
              if rot else [], mask[i])
        for i in drawn
    ]
    stats = StackReport()
    gaps = interpolate_stack(
        planes, targets, method=method, correspondence=correspondence,
        step=0.5 * float(min(plane_spacing)), grid=grid, order=order, check=check, report=stats,
    )
    rep.gaps = stats.gaps
    fills = []
    limit = FRAGMENT_MM2 / float(plane_spacing[0] * plane_spacing[1])  # pixels
    smallest = dict(zip(drawn.tolist(), _smallest_regions(mask[drawn]).tolist()))  # drawn slice -> pixels
    for i, j, gap in zip(drawn[:-1], drawn[1:], gaps):
        if not gap:
            continue
        h = float(positions[zs.start + j] - positions[zs.start + i])
        both = mask[i] & mask[j]  # drawn on both sides of the gap
        least = min(limit, smallest[i], smallest[j])  # a fill's pieces smaller than this are fragments
        fills.extend(((k, rs, cs), f, h, both, least) for k, f in enumerate(gap, start=zs.start + i + 1))
    masks = masks_of([f for _, f, _, _, _ in fills], grid)  # all the label's fills in one pass
    return rep, [(region, m, h, both, least) for (region, _, h, both, least), m in zip(fills, masks)]


#: A piece of a filled slice smaller than this (mm²), beside a larger one, that no drawn slice
#: of its gap has a piece as small as, is a fragment and is not kept (issue 24.3).
FRAGMENT_MM2 = 10.0


def _smallest_regions(stack: np.ndarray) -> np.ndarray:
    """Pixels of the smallest 4-connected piece of each slice of ``stack`` (inf when empty)."""
    pieces = slice_pieces(stack)
    out = np.full(stack.shape[0], np.inf)
    np.minimum.at(out, pieces.slice, pieces.size.astype(float))
    return out


def _fragments(stack: np.ndarray, least: np.ndarray) -> np.ndarray:
    """The 4-connected pieces of each slice ``k`` of ``stack`` with fewer than ``least[k]``
    pixels when a piece of at least that many is beside them: what the drawing did not have
    (a flow's small loop, a pixel that both drawn slices share where the flow passed
    elsewhere, a sliver left by another label). 4-connected as the contours of
    :mod:`rotflow_cli.geometry.contours` (and ``qa check``) see them: two pixels that touch at
    a corner are two regions."""
    pieces = slice_pieces(stack)
    size, where = pieces.size, pieces.slice
    if size.size < 2:
        return np.zeros(stack.shape, dtype=bool)
    lim = np.asarray(least, dtype=float)[where]
    big = np.zeros(stack.shape[0], dtype=bool)
    big[where[size >= lim]] = True
    return pieces.mask((size < lim) & big[where])


def _without_fragments(fill: np.ndarray, least: float) -> np.ndarray:
    """One slice ``fill`` without its :func:`_fragments` (fewer than ``least`` pixels)."""
    return fill & ~_fragments(fill[None], np.array([least]))[0]


#: Contested voxels go to the label filled across the shorter gap when the two gaps differ
#: by more than this factor (None: never); otherwise to the smaller structure.
GAP_RATIO: float | None = 1.5


def _values(a: np.ndarray) -> np.ndarray:
    """The distinct values of ``a``, sorted: ``np.unique(a)``, which imports numpy.ma
    (25 ms, in each fill process) to ask whether ``a`` is masked."""
    a = np.sort(a, axis=None)
    keep = np.ones(a.size, dtype=bool)
    keep[1:] = a[1:] != a[:-1]
    return a[keep]


def _held(where, current, region, floors):
    """The voxels of ``where`` (in ``region``) whose label there (``current``) has them on
    both drawn slices of the gap it filled them across (``floors``: (slice, label) ->
    (that fill's region, its drawn-on-both mask))."""
    held = np.zeros_like(where)
    k, rs, cs = region
    for v in _values(current[where]):
        entry = floors.get((k, int(v)))
        if entry is None:
            continue
        (_, vr, vc), both = entry
        r0, r1, c0, c1 = max(rs.start, vr.start), min(rs.stop, vr.stop), max(cs.start, vc.start), min(cs.stop, vc.stop)
        if r0 < r1 and c0 < c1:
            mine = both[r0 - vr.start : r1 - vr.start, c0 - vc.start : c1 - vc.start]
            part = held[r0 - rs.start : r1 - rs.start, c0 - cs.start : c1 - cs.start]
            part |= mine & (current[r0 - rs.start : r1 - rs.start, c0 - cs.start : c1 - cs.start] == v)
    return held & where


def _resolve(fill, taken, current, lab, their_gaps=None, gap=None):
    """Keep the contested voxels of ``fill`` where ``lab`` wins them: filled across a gap
    (mm) much shorter than the other label's there (``their_gaps``: label -> gap), else
    the smaller structure on this slice."""
    mine = int(fill.sum())
    keep = fill & ~taken
    for other in _values(current[taken]):
        theirs = int((current == other).sum())
        h = None if their_gaps is None else their_gaps.get(other)
        if GAP_RATIO is not None and gap is not None and h is not None and max(h, gap) > GAP_RATIO * min(h, gap):
            win = gap < h
        else:
            win = mine < theirs or (mine == theirs and lab < other)
        if win:
            keep |= taken & (current == other)
    return keep
