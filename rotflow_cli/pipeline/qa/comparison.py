"""What ``qa compare`` finds: the comparison of two structures and its metrics, slice by slice.

:func:`compare_structure` scores one structure's two masks (on the slices a fill made, with
``on``); :class:`Comparison` holds every structure and writes the table, JSON and CSV. The
metrics come from :mod:`rotflow_cli.geometry.metrics` (surface definition there). The files
are read by :mod:`.compare` and :mod:`.mixed`, which both build on this module.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from rotflow_cli.errors import InputError
from rotflow_cli.geometry import metrics
from rotflow_cli.pipeline.qa.structures import Structure, _bbox, json_number, ticked

if TYPE_CHECKING:
    from rotflow_cli.pipeline.qa.overlap import PlaneAreas

__all__ = [
    "SliceComparison",
    "StructureComparison",
    "Comparison",
    "CSV_FIELDS",
    "compare_structure",
    "filled_slices",
    "ct_under_report",
]

log = logging.getLogger(__name__)


@dataclass
class SliceComparison:
    """Metrics of one slice (inside the union extent of reference and test)."""

    index: int
    dice: float
    hd_mm: float
    area_ref_mm2: float
    area_test_mm2: float

    def to_dict(self) -> dict:
        return {
            "index": self.index,
            "dice": json_number(self.dice),
            "hd_mm": json_number(self.hd_mm),
            "area_ref_mm2": json_number(self.area_ref_mm2),
            "area_test_mm2": json_number(self.area_test_mm2),
        }


@dataclass
class StructureComparison:
    """Metrics of one structure; distances in mm, volumes in ml (``inf`` = undefined)."""

    label: int
    name: str
    dice: float
    hd_mm: float
    hd95_mm: float
    msd_mm: float
    surface_dice: float
    apl_mm: float
    volume_ref_ml: float
    volume_test_ml: float
    slices: list[SliceComparison] = field(default_factory=list)
    #: With ``--drawn``: how many slices were scored (the ones the fill made), else None.
    scored_slices: int | None = None
    #: With ``--thresholds``: whether it passes (None: no criteria for it) and what it fails.
    passed: bool | None = None
    failed: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {
            "label": self.label,
            "name": self.name,
            "scored_slices": self.scored_slices,
            "dice": json_number(self.dice),
            "hd95_mm": json_number(self.hd95_mm),
            "hd_mm": json_number(self.hd_mm),
            "msd_mm": json_number(self.msd_mm),
            "surface_dice": json_number(self.surface_dice),
            "apl_mm": json_number(self.apl_mm),
            "volume_ref_ml": json_number(self.volume_ref_ml),
            "volume_test_ml": json_number(self.volume_test_ml),
            "slices": [s.to_dict() for s in self.slices],
        }

    def worst_slices(self, n: int) -> list[SliceComparison]:
        """The ``n`` slices that disagree over the largest area (ties: lower Dice).

        The disagreement area is ``|ref| + |test| - 2|ref ∩ test|`` (mm²), what an editor
        has to add or remove: a tiny end slice with Dice 0 ranks below a large slice
        that is off by a few millimetres all round.
        """

        def key(s: SliceComparison):
            both = s.area_ref_mm2 + s.area_test_mm2
            return (-(both * (1.0 - s.dice)), s.dice)

        return sorted(self.slices, key=key)[:n]


CSV_FIELDS = (
    "label", "name", "scored_slices", "dice", "hd95_mm", "hd_mm", "msd_mm", "surface_dice", "apl_mm",
    "volume_ref_ml", "volume_test_ml",
)


@dataclass
class Comparison:
    """Result of ``qa compare``: per-structure metrics and what the report needs.

    ``mask_pair(label)`` gives the full reference and test masks ``(Z, Y, X)`` of a
    structure, in the original array orientation; ``axis`` is the slice axis.
    """

    reference: str
    test: str
    tolerance_mm: float
    axis: int
    spacing: np.ndarray
    structures: list[StructureComparison]
    mask_pair: Callable[[int], tuple[np.ndarray, np.ndarray]] | None = None
    #: the CT under the report's contours, or a function that reads it (only a report needs it)
    ct: np.ndarray | Callable[[], np.ndarray | None] | None = None
    surface: metrics.Surface = metrics.Surface.SURFELS
    #: True once ``--thresholds`` judged the structures (:func:`.acceptance.judge`).
    judged: bool = False
    #: Position (mm, patient) of each slice along ``axis``, when the inputs say where.
    slice_positions: np.ndarray | None = None
    #: The CT's Instance Number of each slice, or a function that reads them (RTSTRUCT inputs).
    instance_numbers: Sequence | Callable[[], Sequence] | None = None

    #: Array indices ``(N, 3)`` (of the masks' arrays) -> patient points ``(N, 3)`` mm, when known.
    to_patient: Callable[[np.ndarray], np.ndarray] | None = None
    #: What Dice and volumes are measured on: ``"voxels"`` (the masks) or ``"polygons"`` (the
    #: contours' exact areas on each plane: RTSTRUCTs without a CT, :mod:`.overlap`).
    overlap: str = "voxels"

    def slice_name(self, index: int) -> str:
        """How the report names a slice: ``plane -123.0 mm (CT image 13)``, else ``slice 13``."""
        if callable(self.instance_numbers):
            self.instance_numbers = self.instance_numbers()
        if self.slice_positions is None:
            return f"slice {index}"
        out = f"plane {float(self.slice_positions[index]):.1f} mm"
        nums = self.instance_numbers
        if nums is not None and index < len(nums) and nums[index] is not None:
            out += f" (CT image {nums[index]})"
        return out + f", slice {index}"

    def ct_image(self) -> np.ndarray | None:
        """The CT voxels under the report's contours (read on first use), or None."""
        if callable(self.ct):
            self.ct = self.ct()
        return self.ct

    def _structure_dict(self, s: StructureComparison) -> dict:
        d = s.to_dict()
        if self.judged:
            d["pass"] = s.passed
            d["failed"] = list(s.failed)
        return d

    def to_dict(self) -> dict:
        out = {
            "reference": self.reference,
            "test": self.test,
            "tolerance_mm": float(self.tolerance_mm),
            "surface": metrics.Surface(self.surface).value,
            "overlap": self.overlap,
            "slice_axis": "zyx"[self.axis],
            "spacing_mm": [float(s) for s in self.spacing],
            "structures": [self._structure_dict(s) for s in self.structures],
        }
        if self.judged:
            out["pass"] = not self.fails
        return out

    @property
    def fails(self) -> bool:
        """With ``--thresholds``: some structure fails its criteria."""
        return any(s.passed is False for s in self.structures)

    def csv_fields(self) -> tuple[str, ...]:
        return CSV_FIELDS + (("pass", "failed") if self.judged else ())

    def csv_rows(self) -> list[dict]:
        rows = []
        for s in self.structures:
            d = self._structure_dict(s)
            if self.judged:
                d["failed"] = "; ".join(d["failed"])
            rows.append({k: ("" if d[k] is None else d[k]) for k in self.csv_fields()})
        return rows

    def summary_lines(self) -> list[str]:
        """One line per structure, then the means over structures (undefined values left out)."""

        def f(x, spec, unit=""):  # fixed width, so that the columns line up
            width = len(format(0.0, spec))
            return ("n/a".rjust(width) if not math.isfinite(x) else format(x, spec)) + unit

        def line(head, dice, hd95, msd, sd, apl):
            return (
                f"{head} Dice {f(dice, '5.3f')}  HD95 {f(hd95, '6.2f', ' mm')}  MSD {f(msd, '5.2f', ' mm')}  "
                f"sDice@{self.tolerance_mm:g} {f(sd, '5.3f')}  APL {f(apl, '8.1f', ' mm')}"
            )

        out = []
        for s in self.structures:
            n = "" if s.scored_slices is None else f" [{s.scored_slices} sl]"
            row = line(f"{s.label:>4} {(s.name[:28] + n):<36}", s.dice, s.hd95_mm, s.msd_mm, s.surface_dice, s.apl_mm)
            if self.judged:
                row += {True: "  PASS", False: "  FAIL: " + "; ".join(s.failed), None: "  (no criteria)"}[s.passed]
            out.append(row)

        def mean(attr):
            v = [getattr(s, attr) for s in self.structures if math.isfinite(getattr(s, attr))]
            return float(np.mean(v)) if v else float("nan")

        scored = self.structures and self.structures[0].scored_slices is not None
        head = f"mean of {len(self.structures)} structure{'s' if len(self.structures) != 1 else ''}"
        head += " (filled slices only)" if scored else ""
        out.append(line(f"{head:<41}", *(mean(a) for a in ("dice", "hd95_mm", "msd_mm", "surface_dice", "apl_mm"))))
        if self.judged:
            n_pass = sum(s.passed is True for s in self.structures)
            n_fail = sum(s.passed is False for s in self.structures)
            out.append(f"thresholds: {n_pass} pass, {n_fail} fail"
                       + (f", {len(self.structures) - n_pass - n_fail} without criteria"
                          if n_pass + n_fail < len(self.structures) else ""))
        return out


def compare_structure(
    structure: Structure,
    ref: np.ndarray,
    test: np.ndarray,
    spacing: Sequence[float],
    *,
    tolerance_mm: float = 2.0,
    axis: int = 0,
    on: np.ndarray | None = None,
    surface: metrics.Surface | str = metrics.Surface.SURFELS,
    areas: PlaneAreas | None = None,
) -> StructureComparison:
    """All metrics of one structure; ``ref`` and ``test`` are boolean volumes on one grid.

    With ``on`` (bool, one per slice along ``axis``) only those slices are scored: Dice
    over them; HD, HD95, MSD and surface Dice of their in-plane contours, each slice's
    against the other mask's on that slice, pooled
    (:func:`~rotflow_cli.geometry.metrics.inplane_surface_metrics`); APL and the
    per-slice table on them; volumes stay those of the whole structures.

    Parameters
    ----------
    ref, test : ndarray of bool, shape (Z, Y, X)
    spacing : (float, float, float)
        Voxel size in mm per array axis.
    tolerance_mm : float
        Tolerance of surface Dice and of the added path length.
    axis : int
        Slice axis (array axis) of the per-slice metrics and of the APL.
    surface : Surface or str
        Surface model of the distance metrics: surfels with their areas (DeepMind's
        surface-distance, the default) or surface voxels counted once.
    areas : PlaneAreas, optional
        Exact areas of the two structures on each slice (contours without a CT,
        :mod:`.overlap`): Dice, volumes and the per-slice Dice and areas come from them;
        the distances stay those of the masks.
    """
    surface = metrics.Surface.coerce(surface)
    ref = np.moveaxis(np.asarray(ref, bool), axis, 0)
    test = np.moveaxis(np.asarray(test, bool), axis, 0)
    sp = np.asarray(spacing, float)
    sp = np.concatenate([[sp[axis]], np.delete(sp, axis)])
    if areas is not None:
        return _with_areas(structure, ref, test, sp, areas, tolerance_mm=tolerance_mm, on=on, surface=surface)
    box = _bbox(ref | test, 1)
    if box is None:  # both empty
        ref = test = np.zeros((1, 1, 1), bool)
        box = (slice(0, 1),) * 3
    r, t = ref[box], test[box]
    sel = None if on is None else np.asarray(on, bool)[box[0]]
    if sel is None:
        surf = metrics.surface_metrics(r, t, sp, tolerance_mm, surface=surface)
    else:  # a fill's slices: each against the other mask's contour on that slice (docs/qa.md)
        surf = metrics.inplane_surface_metrics(r, t, sp, tolerance_mm, on=sel, surface=surface)
    px_mm2 = float(sp[1] * sp[2])
    slices = []
    for k in range(r.shape[0]):
        rk, tk = r[k], t[k]
        if (not rk.any() and not tk.any()) or (sel is not None and not sel[k]):
            continue
        slices.append(
            SliceComparison(
                index=int(box[0].start + k),
                dice=metrics.dice(rk, tk),
                hd_mm=metrics.hausdorff(rk, tk, sp[1:], surface=surface),
                area_ref_mm2=float(rk.sum()) * px_mm2,
                area_test_mm2=float(tk.sum()) * px_mm2,
            )
        )
    return StructureComparison(
        label=structure.label,
        name=structure.name,
        dice=metrics.dice(r, t) if sel is None else metrics.dice(r[sel], t[sel]),
        hd_mm=surf["hd_mm"],
        hd95_mm=surf["hd95_mm"],
        msd_mm=surf["msd_mm"],
        surface_dice=surf["surface_dice"],
        apl_mm=metrics.added_path_length(r, t, sp, tolerance_mm, axis=0, on=sel, surface=surface),
        volume_ref_ml=metrics.volume_ml(r, sp),
        volume_test_ml=metrics.volume_ml(t, sp),
        slices=slices,
        scored_slices=None if on is None else int(np.count_nonzero(on)),
    )


def _with_areas(structure, ref, test, spacing, areas: PlaneAreas, *, tolerance_mm, on, surface) -> StructureComparison:
    """:func:`compare_structure` along axis 0 with Dice, volumes and the per-slice Dice and
    areas from ``areas``; the slices listed are those either contour covers."""
    out = compare_structure(structure, ref, test, spacing, tolerance_mm=tolerance_mm, axis=0, on=on, surface=surface)
    sel = np.ones(ref.shape[0], bool) if on is None else np.asarray(on, bool)
    box = _bbox(ref | test, 1)
    box = box[1:] if box is not None else (slice(0, 1), slice(0, 1))
    hd = {s.index: s.hd_mm for s in out.slices}
    plane_dice = areas.plane_dice()
    slices = []
    for k in np.flatnonzero((areas.ref + areas.test > 0) & sel):
        k = int(k)
        if k not in hd:  # a contour too small to cover a pixel centre
            hd[k] = metrics.hausdorff(ref[k][box], test[k][box], np.asarray(spacing, float)[1:], surface=surface)
        slices.append(SliceComparison(index=k, dice=float(plane_dice[k]), hd_mm=hd[k],
                                      area_ref_mm2=float(areas.ref[k]), area_test_mm2=float(areas.test[k])))
    out.dice = areas.dice(sel)
    out.volume_ref_ml, out.volume_test_ml = areas.volumes_ml()
    out.slices = slices
    return out


def filled_slices(drawn: np.ndarray, axis: int = 0, every: int | None = None) -> np.ndarray | None:
    """The slices a fill of ``drawn`` makes: inside its extent along ``axis``, not drawn.

    With ``every`` (the fill's ``--every``), the slices of the drawing series from the
    first drawn one are drawn too, even when empty, and are not counted.
    Returns a bool array (one per slice), or None when ``drawn`` is empty.

    Examples
    --------
    >>> d = np.zeros((7, 2, 2), bool); d[[1, 4, 5], 0, 0] = True
    >>> filled_slices(d).astype(int).tolist()
    [0, 0, 1, 1, 0, 0, 0]
    >>> d = np.zeros((8, 2, 2), bool); d[[0, 6, 7], 0, 0] = True
    >>> filled_slices(d, every=3).astype(int).tolist()  # slice 3 was drawn empty
    [0, 1, 1, 0, 1, 1, 0, 0]
    """
    present = np.moveaxis(np.asarray(drawn, bool), axis, 0).reshape(drawn.shape[axis], -1).any(axis=1)
    idx = np.flatnonzero(present)
    if not idx.size:
        return None
    on = np.zeros(present.size, bool)
    on[idx[0] : idx[-1] + 1] = True
    if every:
        on[np.arange(idx[0], idx[-1] + 1, int(every))] = False
    return on & ~present


def _scored(structures, results_of, drawn_of, where: str, every: int | None = None, progress=None):
    """Compare each structure, on the slices its drawn input lacks (``drawn_of`` given);
    ``progress(done, total)`` before each and after the last."""
    out = []
    for s in ticked(structures, progress):
        on = None
        if drawn_of is not None:
            d = drawn_of(s)
            on = None if d is None else filled_slices(d[0], d[1], every)
            if on is None:
                log.warning("%s: structure %s is not in the drawn input; not scored", where, s.name)
                continue
            if not on.any():
                log.warning("%s: structure %s has no slice between drawn slices; not scored", where, s.name)
                continue
        out.append(results_of(s, on))
    empty = [r.name for r in out if r.slices and not any(sl.area_ref_mm2 for sl in r.slices)]
    if drawn_of is not None and empty:  # REFERENCE given the drawn input (a slip: it scores 0)
        log.warning(
            "%s: the reference has nothing on the slices the fill made for %d of %d structure(s) (%s), "
            "so they score Dice 0: REFERENCE must be the complete segmentation, not the drawn input",
            where, len(empty), len(out), ", ".join(empty[:4]) + (" ..." if len(empty) > 4 else ""),
        )
    return out


def ct_under_report(ct_dir, shape) -> np.ndarray | None:
    """CT voxels of a series folder in the masks' ``(slice, row, col)`` order, if they fit."""
    from rotflow_cli.io.grid import read_ct_array

    try:
        arr = read_ct_array(ct_dir)
    except InputError as exc:
        log.warning("CT not drawn in the report: %s", exc)
        return None
    if arr.shape != tuple(shape):
        log.warning("CT not drawn in the report: its shape %s is not that of the masks %s", arr.shape, shape)
        return None
    return arr
