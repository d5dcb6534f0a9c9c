"""``qa compare``: two segmentations compared structure by structure.

The metrics come from :mod:`rotflow_cli.geometry.metrics` (surface definition there).
:func:`compare_masks` compares two label volumes held in memory; :func:`compare_files`
reads label images (and calls it) or RTSTRUCTs with their CT.
"""

from __future__ import annotations

import logging
import math
import numbers
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rotflow_cli.errors import InputError, choice
from rotflow_cli.geometry import metrics
from rotflow_cli.io.atomic import is_dicom
from rotflow_cli.pipeline.qa.structures import (
    Structure,
    _bbox,
    _dicom_masks,
    _image_structures,
    _numbered,
    json_number,
    qa_grid,
    select_dicom,
)

__all__ = [
    "SliceComparison",
    "StructureComparison",
    "Comparison",
    "CSV_FIELDS",
    "compare_structure",
    "filled_slices",
    "compare_masks",
    "compare_files",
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
    ct: np.ndarray | None = None
    surface: metrics.Surface = metrics.Surface.SURFELS

    def to_dict(self) -> dict:
        return {
            "reference": self.reference,
            "test": self.test,
            "tolerance_mm": float(self.tolerance_mm),
            "surface": metrics.Surface(self.surface).value,
            "slice_axis": "zyx"[self.axis],
            "spacing_mm": [float(s) for s in self.spacing],
            "structures": [s.to_dict() for s in self.structures],
        }

    def csv_rows(self) -> list[dict]:
        rows = []
        for s in self.structures:
            d = s.to_dict()
            rows.append({k: ("" if d[k] is None else d[k]) for k in CSV_FIELDS})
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
            out.append(line(f"{s.label:>4} {(s.name[:28] + n):<36}", s.dice, s.hd95_mm, s.msd_mm, s.surface_dice, s.apl_mm))

        def mean(attr):
            v = [getattr(s, attr) for s in self.structures if math.isfinite(getattr(s, attr))]
            return float(np.mean(v)) if v else float("nan")

        scored = self.structures and self.structures[0].scored_slices is not None
        head = f"mean of {len(self.structures)} structure{'s' if len(self.structures) != 1 else ''}"
        head += " (filled slices only)" if scored else ""
        out.append(line(f"{head:<41}", *(mean(a) for a in ("dice", "hd95_mm", "msd_mm", "surface_dice", "apl_mm"))))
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
) -> StructureComparison:
    """All metrics of one structure; ``ref`` and ``test`` are boolean volumes on one grid.

    With ``on`` (bool, one per slice along ``axis``) only those slices are scored: Dice
    over them, their surface against the other mask's whole surface, APL and the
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
    """
    surface = metrics.Surface.coerce(surface)
    ref = np.moveaxis(np.asarray(ref, bool), axis, 0)
    test = np.moveaxis(np.asarray(test, bool), axis, 0)
    sp = np.asarray(spacing, float)
    sp = np.concatenate([[sp[axis]], np.delete(sp, axis)])
    box = _bbox(ref | test, 1)
    if box is None:  # both empty
        ref = test = np.zeros((1, 1, 1), bool)
        box = (slice(0, 1),) * 3
    r, t = ref[box], test[box]
    sel = None if on is None else np.asarray(on, bool)[box[0]]
    surf = metrics.surface_metrics(r, t, sp, tolerance_mm, on=sel, surface=surface)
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


def _scored(structures, results_of, drawn_of, where: str, every: int | None = None):
    """Compare each structure, on the slices its drawn input lacks (``drawn_of`` given)."""
    out = []
    for s in structures:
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
    return out


def _check_tolerance(tolerance_mm, name: str) -> None:
    if not (isinstance(tolerance_mm, numbers.Real) and tolerance_mm >= 0 and math.isfinite(tolerance_mm)):
        raise InputError(f"{name} must be a non-negative number of mm, not {tolerance_mm}")


def compare_masks(
    reference: np.ndarray,
    test: np.ndarray,
    spacing: Sequence[float],
    *,
    tolerance_mm: float = 2.0,
    axis: int = 0,
    labels: Sequence[int] | None = None,
    names: Mapping[int, str] | None = None,
    drawn: np.ndarray | None = None,
    every: int | None = None,
    surface: metrics.Surface | str = metrics.Surface.SURFELS,
) -> Comparison:
    """Compare two label volumes on one grid, structure by structure.

    The metrics of ``rotflow qa compare`` (the command calls this once it has read two
    label images): Dice, HD95, HD, mean surface distance, surface Dice at
    ``tolerance_mm``, added path length, volumes, and Dice, HD and areas per slice.

    Parameters
    ----------
    reference, test : ndarray of int or bool, shape (Z, Y, X)
        Label volumes on the same grid, 0 the background; every non-zero label of
        either is a structure (a bool array is one structure, label 1).
    spacing : sequence of 3 float
        Voxel size in mm along each array axis.
    tolerance_mm : float
        Tolerance of surface Dice and of the added path length (default 2 mm).
    axis : int
        The slice axis (array axis) of the per-slice metrics and of the added path length.
    labels : sequence of int and str, or str, optional
        Compare only these labels: values and names (``names``), as ``--labels``
        (:class:`~rotflow_cli.structures.model.Selection`); each must be in one of the volumes.
    names : dict of int to str, optional
        Structure names by label value; default ``label_N``.
    drawn : ndarray, optional
        The volume ``test`` was filled from (``--drawn``): score only the slices the
        fill made, per structure, between its drawn slices along ``axis``.
    every : int, optional
        With ``drawn``: the fill's ``every``; the empty slices of that series were drawn
        empty and are not scored.
    surface : {"surfels", "voxels"}
        Surface model of the distance metrics (``--surface``): surface elements with their
        areas (DeepMind's surface-distance, the default) or surface voxels counted once.

    Returns
    -------
    Comparison
        ``structures`` (one :class:`StructureComparison` each: ``dice``, ``hd95_mm``,
        ``hd_mm``, ``msd_mm``, ``surface_dice``, ``apl_mm``, ``volume_ref_ml``,
        ``volume_test_ml``, ``slices``), ``to_dict()`` (the JSON of ``--json``),
        ``csv_rows()``, ``summary_lines()`` (the printed table); distances in mm,
        ``inf`` (``None`` in JSON) where undefined.

    Raises
    ------
    InputError
        A parameter is not valid (the message names it), or there is no structure.

    Examples
    --------
    Two 8 mm squares one pixel apart:

    >>> import numpy as np
    >>> from rotflow_cli import compare_masks
    >>> a = np.zeros((3, 20, 20), np.uint8); a[:, 4:12, 4:12] = 1
    >>> b = np.zeros_like(a); b[:, 5:13, 4:12] = 1
    >>> s = compare_masks(a, b, (2.0, 1.0, 1.0), names={1: "square"}).structures[0]
    >>> s.name, round(s.dice, 3), s.hd_mm
    ('square', 0.875, 1.0)
    """
    _check_tolerance(tolerance_mm, "tolerance_mm")
    surface = choice(metrics.Surface, surface, name="surface")
    if axis not in (0, 1, 2):
        raise InputError(f"axis must be 0, 1 or 2, not {axis!r}")
    arrays = {"reference": np.asarray(reference), "test": np.asarray(test)}
    if drawn is not None:
        arrays["drawn"] = np.asarray(drawn)
    for what, a in arrays.items():
        if a.ndim != 3:
            raise InputError(f"{what} must be a 3-D array, not {a.ndim}-D")
        if not (a.dtype == bool or np.issubdtype(a.dtype, np.integer)):
            raise InputError(f"{what} must be an integer or bool array, not {a.dtype}")
        if a.shape != arrays["reference"].shape:
            raise InputError(f"{what} has shape {a.shape}, reference {arrays['reference'].shape}")
    sp = np.asarray(spacing, float)
    if sp.shape != (3,) or not np.all(np.isfinite(sp) & (sp > 0)):
        raise InputError(f"spacing must be 3 positive numbers (mm per array axis), not {spacing!r}")
    if every is not None and drawn is None:
        raise InputError("every applies with drawn")
    if every is not None and (int(every) != every or every < 2):
        raise InputError(f"every must be an integer >= 2, not {every!r}")
    return _compare_label_arrays(
        arrays["reference"], arrays["test"], sp, names=dict(names or {}), labels=labels,
        tolerance_mm=tolerance_mm, axis=axis, drawn=arrays.get("drawn"), every=every, surface=surface,
    )


def _compare_label_arrays(
    ref, test, spacing, *, names, labels, tolerance_mm, axis, drawn, every, surface,
    names_of=("reference", "test", "drawn"),
) -> Comparison:
    """:func:`compare_masks` on checked arrays; ``names_of`` names the inputs in messages
    and in the result (their paths, for :func:`compare_files`)."""
    ref_name, test_name, drawn_name = names_of
    structures = _image_structures([ref, test], [names], labels, f"{ref_name}, {test_name}")
    if not structures:
        raise InputError(f"{ref_name}, {test_name}: no structure (non-zero label) in either image")
    drawn_of = None
    if drawn is not None:
        drawn_of = lambda s: (drawn == s.label, axis)  # noqa: E731
    results = _scored(
        structures,
        lambda s, on: compare_structure(
            s, ref == s.label, test == s.label, spacing,
            tolerance_mm=tolerance_mm, axis=axis, on=on, surface=surface,
        ),
        drawn_of, drawn_name, every,
    )
    if not results:
        raise InputError(f"{drawn_name}: no structure has slices between its drawn slices to score")

    def mask_pair(label: int):
        return ref == label, test == label

    return Comparison(
        reference=ref_name, test=test_name, tolerance_mm=tolerance_mm, surface=surface, axis=axis,
        spacing=spacing, structures=results, mask_pair=mask_pair,
    )


def compare_files(
    reference: Path | str,
    test: Path | str,
    *,
    tolerance_mm: float = 2.0,
    ct: Path | str | None = None,
    resample: bool = False,
    labels: Sequence[int] | None = None,
    axis: int | None = 0,
    drawn: Path | str | None = None,
    every: int | None = None,
    surface: metrics.Surface | str = metrics.Surface.SURFELS,
    spacing: float | None = None,
) -> Comparison:
    """Compare two label images on one grid, two RTSTRUCTs or SEGs on the CT series ``ct`` (two
    RTSTRUCTs without it: on the planes their contours lie on, ``spacing`` where the planes
    cannot tell it; :func:`~rotflow_cli.pipeline.qa.structures.qa_grid`), or a
    label image and an RTSTRUCT (either order) on ``ct``
    (:func:`~rotflow_cli.pipeline.qa.mixed.compare_image_rtstruct`).

    ``axis=None`` (``--axis auto``): label images' per-slice axis by the rule of ``fill``
    (:func:`~rotflow_cli.pipeline.axis.choose_axis` on ``drawn`` when given, else the
    acquisition axis of REFERENCE's spacing, else z); RTSTRUCTs always use the CT's slices.

    ``surface``: surface model of HD, HD95, MSD, surface Dice and APL (see
    :mod:`rotflow_cli.geometry.metrics`): surfels with their areas (the default) or
    surface voxels.

    ``drawn`` (the input a fill started from; same kind and grid as ``reference``): score
    only the slices the fill made, per structure (see :func:`filled_slices`).

    Label images: every non-zero label of either image is a structure, named from
    ``<stem>.labels.json`` beside the reference (else the test). The two grids must
    match (size, spacing, origin, direction) unless ``resample``, which resamples TEST
    onto REFERENCE by nearest neighbour. ``ct`` (optional) is drawn under the report's
    contours. RTSTRUCTs and SEGs: structures are paired by ROI name or segment label; ``ct``
    is required for an RTSTRUCT (SEGs on one grid may go without).
    """
    reference, test = Path(reference), Path(test)
    surface = metrics.Surface.coerce(surface)
    _check_tolerance(tolerance_mm, "--tolerance")
    dicom = [is_dicom(reference), is_dicom(test)]
    if any(dicom):
        if not all(dicom):
            if drawn is not None:
                raise InputError(f"{drawn}: --drawn needs REFERENCE and TEST of one kind (both label images or RTSTRUCTs)")
            from rotflow_cli.pipeline.qa.mixed import compare_image_rtstruct

            return compare_image_rtstruct(reference, test, ct, image_is_reference=dicom[1],
                                          tolerance_mm=tolerance_mm, labels=labels, surface=surface)
        if drawn is not None and not is_dicom(Path(drawn)):
            raise InputError(f"{drawn}: --drawn must be an RTSTRUCT or a SEG, like REFERENCE and TEST")
        return _compare_rtstructs(
            reference, test, ct, tolerance_mm=tolerance_mm, drawn=drawn, every=every, surface=surface,
            labels=labels, grid=qa_grid([reference, test, drawn], ct, spacing=spacing),
        )
    if drawn is not None and is_dicom(Path(drawn)):
        raise InputError(f"{drawn}: --drawn must be a label image, like REFERENCE and TEST")
    from rotflow_cli.io.grid import check_same_grid, grid_difference, read_ct_on_grid, resample_like
    from rotflow_cli.io.images import read_label_image
    from rotflow_cli.io.labelnames import read_label_names

    ref_img = read_label_image(reference)
    test_img = read_label_image(test)
    if resample:
        if grid_difference(ref_img.image, test_img.image) is not None:
            log.info("resampling %s onto the grid of %s (nearest neighbour)", test, reference)
            before = float(np.count_nonzero(test_img.array)) * float(np.prod(test_img.spacing))
            test_img = resample_like(test_img, ref_img)
            after = float(np.count_nonzero(test_img.array)) * float(np.prod(test_img.spacing))
            if before and after < 0.99 * before:
                log.warning(
                    "%s: %s of its labelled volume lies outside the grid of %s after resampling%s",
                    test, "all" if not after else f"{100 * (1 - after / before):.0f} %", reference,
                    ": the two images do not overlap in patient space" if not after else "",
                )
    else:
        check_same_grid(
            ref_img, test_img,
            hint="pass --resample to resample TEST onto REFERENCE (nearest neighbour)",
        )
    drawn_array = None
    drawn_img = read_label_image(drawn) if drawn is not None else None
    if axis is None:  # --axis auto, as fill decides it
        from rotflow_cli.pipeline.axis import acquisition_axis, choose_axis

        axis = (choose_axis(drawn_img.array, drawn_img.spacing).axis if drawn_img is not None
                else acquisition_axis(ref_img.spacing))
        axis = 0 if axis is None else axis
    if drawn is not None:
        check_same_grid(ref_img, drawn_img, hint="--drawn must be on the grid of REFERENCE")
        drawn_array = drawn_img.array
    result = _compare_label_arrays(
        ref_img.array, test_img.array, ref_img.spacing,
        names={**read_label_names(test), **read_label_names(reference)},  # the reference's first
        labels=labels, tolerance_mm=tolerance_mm, axis=axis, drawn=drawn_array, every=every,
        surface=surface, names_of=(str(reference), str(test), str(drawn)),
    )
    result.ct = read_ct_on_grid(ct, ref_img.image) if ct else None
    return result


def _compare_rtstructs(
    reference: Path, test: Path, ct, *, tolerance_mm: float, drawn=None, every=None, surface=metrics.Surface.SURFELS,
    labels=None, grid=None,
) -> Comparison:
    share = 3 if drawn is not None else 2  # sets of masks held at once
    grid = ct if grid is None else grid  # the CT, or the planes of the contours
    only = select_dicom([reference, test], labels)  # what is not selected is not read
    ref_numbers: dict[str, int] = {}
    test_numbers: dict[str, int] = {}
    ref_masks, spacing, ref_pos = _dicom_masks(reference, grid, share, ref_numbers, only)
    test_masks, spacing_t, test_pos = _dicom_masks(test, grid, share, test_numbers, only)
    _check_same_slices(reference, test, ref_masks, test_masks, ref_pos, test_pos, spacing, spacing_t)
    names = list(ref_masks) + [n for n in test_masks if n not in ref_masks]
    if not names:
        raise InputError(f"{reference}, {test}: no ROI with contours in either RTSTRUCT")
    shape = next(iter((ref_masks or test_masks).values())).shape
    empty = np.zeros(shape, bool)
    structures = _numbered(names, {**test_numbers, **ref_numbers})
    for s in structures:
        if s.name not in ref_masks or s.name not in test_masks:
            log.warning("ROI %r is only in %s", s.name, reference if s.name in ref_masks else test)
    drawn_of = None
    if drawn is not None:
        drawn_masks, spacing_d, drawn_pos = _dicom_masks(Path(drawn), grid, share, None, only)
        _check_same_slices(reference, Path(drawn), ref_masks, drawn_masks, ref_pos, drawn_pos, spacing, spacing_d)
        drawn_of = lambda s: (drawn_masks[s.name], 0) if s.name in drawn_masks else None  # noqa: E731
    results = _scored(
        structures,
        lambda s, on: compare_structure(
            s, ref_masks.get(s.name, empty), test_masks.get(s.name, empty), spacing,
            tolerance_mm=tolerance_mm, axis=0, on=on, surface=surface,
        ),
        drawn_of, str(drawn), every,
    )
    if not results:
        raise InputError(f"{drawn}: no ROI has planes between its drawn planes to score")
    by_label = {s.label: s.name for s in structures}

    def mask_pair(label: int):
        n = by_label[label]
        return ref_masks.get(n, empty), test_masks.get(n, empty)

    ct_array = _ct_slices(ct, shape) if ct else None
    return Comparison(
        reference=str(reference), test=str(test), tolerance_mm=tolerance_mm, surface=surface, axis=0,
        spacing=spacing, structures=results, mask_pair=mask_pair, ct=ct_array,
    )


def _check_same_slices(a: Path, b: Path, masks_a, masks_b, pos_a, pos_b, sp_a, sp_b) -> None:
    """Masks of two DICOM inputs must be on one grid (always so on a CT; SEGs on their own
    grids may differ)."""
    shape_a = next(iter(masks_a.values())).shape if masks_a else None
    shape_b = next(iter(masks_b.values())).shape if masks_b else None
    same = (
        shape_a is None or shape_b is None
        or (shape_a == shape_b and np.allclose(pos_a, pos_b, atol=0.01) and np.allclose(sp_a, sp_b, atol=1e-3))
    )
    if not same:
        raise InputError(f"{a}, {b}: the SEGs are not on the same voxel grid; pass --ct CT_DIR to put both on the CT's")


def _ct_slices(ct_dir, shape) -> np.ndarray | None:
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
