"""``qa compare``: two segmentations compared structure by structure.

:func:`compare_masks` compares two label volumes held in memory; :func:`compare_files`
reads label images (and calls it), RTSTRUCTs or SEGs with their CT, or one of each
(:mod:`.mixed`). What a comparison holds and how one structure is scored is in
:mod:`.comparison`; its names are re-exported here. Imports run one way:
``comparison`` <- ``mixed`` <- ``compare``.
"""

from __future__ import annotations

import logging
import math
import numbers
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from rotflow_cli.errors import InputError, choice
from rotflow_cli.geometry import metrics
from rotflow_cli.io.atomic import is_dicom
from rotflow_cli.pipeline.qa.comparison import (
    CSV_FIELDS,
    Comparison,
    SliceComparison,
    StructureComparison,
    _scored,
    compare_structure,
    ct_under_report,
    filled_slices,
)
from rotflow_cli.pipeline.qa.mixed import compare_image_rtstruct
from rotflow_cli.pipeline.qa.structures import (
    _dicom_masks,
    _image_structures,
    _numbered,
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
    names_of=("reference", "test", "drawn"), progress=None,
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
        drawn_of, drawn_name, every, progress,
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
    progress=None,
) -> Comparison:
    """Compare two label images on one grid, two RTSTRUCTs or SEGs on the CT series ``ct`` (two
    RTSTRUCTs without it: on the planes their contours lie on, ``spacing`` where the planes
    cannot tell it; :func:`~rotflow_cli.pipeline.qa.structures.qa_grid`; Dice and volumes
    then from the contours' exact areas, :mod:`.overlap`), or a
    label image and an RTSTRUCT (either order) on ``ct``
    (:func:`~rotflow_cli.pipeline.qa.mixed.compare_image_rtstruct`).

    ``axis=None`` (``--axis auto``): label images' per-slice axis: the axis TEST was filled
    along from ``drawn``, else ``fill``'s choice on ``drawn``
    (:func:`~rotflow_cli.pipeline.axis.choose_axis`), else ``qa check``'s on REFERENCE
    (:func:`~rotflow_cli.pipeline.axis.check_axis`: the acquisition axis, else a sparsely drawn
    axis, else the axial planes); RTSTRUCTs always use the CT's slices.

    ``surface``: surface model of HD, HD95, MSD, surface Dice and APL (see
    :mod:`rotflow_cli.geometry.metrics`): surfels with their areas (the default) or
    surface voxels.

    ``drawn`` (the input a fill started from; same kind and grid as ``reference``): score
    only the slices the fill made, per structure (see :func:`filled_slices`).

    ``progress(done, total)``: called before each structure is scored and after the last
    (``qa compare``'s bar on a terminal).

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

            return compare_image_rtstruct(reference, test, ct, image_is_reference=dicom[1],
                                          tolerance_mm=tolerance_mm, labels=labels, surface=surface,
                                          progress=progress)
        if drawn is not None and not is_dicom(Path(drawn)):
            raise InputError(f"{drawn}: --drawn must be an RTSTRUCT or a SEG, like REFERENCE and TEST")
        return _compare_rtstructs(
            reference, test, ct, tolerance_mm=tolerance_mm, drawn=drawn, every=every, surface=surface,
            labels=labels, grid=qa_grid([reference, test, drawn], ct, spacing=spacing), progress=progress,
        )
    if drawn is not None and is_dicom(Path(drawn)):
        raise InputError(f"{drawn}: --drawn must be a label image, like REFERENCE and TEST")
    from rotflow_cli.io.grid import check_same_grid, grid_difference, read_ct_on_grid, resample_like
    from rotflow_cli.io.images import read_label_image
    from rotflow_cli.io.labelnames import read_label_names

    ref_img = read_label_image(reference, doing="compare")
    test_img = read_label_image(test, doing="compare")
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
    drawn_img = read_label_image(drawn, doing="compare") if drawn is not None else None
    if axis is None:  # --axis auto, as fill and qa check decide it
        from rotflow_cli.pipeline.axis import check_axis, choose_axis

        filled = filled_axis(drawn_img.array, test_img.array) if drawn_img is not None else None
        if filled is not None:  # the axis the fill of DRAWN made TEST's new slices along
            axis = filled
        elif drawn_img is not None:  # the axis fill would fill DRAWN along
            axis = choose_axis(drawn_img.array, drawn_img.spacing, affine=drawn_img.affine).axis
        else:  # as qa check judges REFERENCE: acquisition axis, else sparsely drawn, else axial
            axis = check_axis(ref_img.array, ref_img.spacing, ref_img.affine).axis
    if drawn is not None:
        check_same_grid(ref_img, drawn_img, hint="--drawn must be on the grid of REFERENCE")
        drawn_array = drawn_img.array
    result = _compare_label_arrays(
        ref_img.array, test_img.array, ref_img.spacing,
        names={**read_label_names(test), **read_label_names(reference)},  # the reference's first
        labels=labels, tolerance_mm=tolerance_mm, axis=axis, drawn=drawn_array, every=every,
        surface=surface, names_of=(str(reference), str(test), str(drawn)), progress=progress,
    )
    result.ct = (lambda: read_ct_on_grid(ct, ref_img.image)) if ct else None  # read for a report only
    result.slice_positions = _positions(ref_img.image, axis)
    image = ref_img.image

    def to_patient(idx: np.ndarray) -> np.ndarray:  # array (z, y, x) -> image index (x, y, z)
        return np.array([image.TransformContinuousIndexToPhysicalPoint([float(v) for v in i[::-1]])
                         for i in np.asarray(idx, float)])

    result.to_patient = to_patient
    return result


def filled_axis(drawn: np.ndarray, test: np.ndarray) -> int | None:
    """The array axis along which ``test`` holds a label on slices where ``drawn`` has none
    of it, inside the label's drawn extent: the axis a fill of ``drawn`` filled along (None
    when no axis has such slices, or two have as many).

    Examples
    --------
    >>> d = np.zeros((4, 4, 9), np.uint8); d[1:3, 1:3, [0, 4, 8]] = 1
    >>> t = d.copy(); t[1:3, 1:3, :] = 1
    >>> filled_axis(d, t)  # filled along x, the third array axis
    2
    """
    if drawn.shape != test.shape:
        return None
    counts = np.zeros(3, int)
    for lab in (int(v) for v in np.unique(drawn) if v):
        d, t = drawn == lab, test == lab
        for ax in range(3):
            others = tuple(a for a in range(3) if a != ax)
            on_d, on_t = d.any(axis=others), t.any(axis=others)
            idx = np.flatnonzero(on_d)
            inside = np.zeros_like(on_d)
            inside[idx[0]: idx[-1] + 1] = True
            counts[ax] += int((on_t & ~on_d & inside).sum())
    best = int(np.argmax(counts))
    if not counts[best] or (counts == counts[best]).sum() > 1:
        return None
    return best


def _positions(image, axis: int) -> np.ndarray:
    """Patient position (mm) of each slice of a SimpleITK image along array ``axis``: its
    centre projected on the slice normal."""
    dim = image.GetDimension() - 1 - axis  # array (z, y, x) -> image index (x, y, z)
    normal = np.asarray(image.GetDirection(), float).reshape(image.GetDimension(), -1)[:, dim]
    idx = [0] * image.GetDimension()
    out = []
    for k in range(image.GetSize()[dim]):
        idx[dim] = k
        out.append(float(np.dot(image.TransformIndexToPhysicalPoint(idx), normal)))
    return np.asarray(out)


def is_seg_path(path) -> bool:
    from rotflow_cli.io.seg import is_seg

    return is_seg(Path(path))


def _compare_rtstructs(
    reference: Path, test: Path, ct, *, tolerance_mm: float, drawn=None, every=None, surface=metrics.Surface.SURFELS,
    labels=None, grid=None, progress=None,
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
    exact = ct is None and grid is not None and not is_seg_path(reference)  # contours on their own planes
    areas_of = lambda s: None  # noqa: E731
    if exact:  # Dice and volumes from the polygons (docs/qa.md)
        from rotflow_cli.pipeline.qa.overlap import plane_areas, rtstruct_regions

        ref_regions, test_regions = rtstruct_regions(reference, grid, only=only), rtstruct_regions(test, grid, only=only)
        areas_of = lambda s: plane_areas(ref_regions.get(s.name), test_regions.get(s.name), shape[0], spacing)  # noqa: E731
    drawn_of = None
    if drawn is not None:
        drawn_masks, spacing_d, drawn_pos = _dicom_masks(Path(drawn), grid, share, None, only)
        _check_same_slices(reference, Path(drawn), ref_masks, drawn_masks, ref_pos, drawn_pos, spacing, spacing_d)
        drawn_of = lambda s: (drawn_masks[s.name], 0) if s.name in drawn_masks else None  # noqa: E731
        if exact:  # the planes drawn are those with a contour, however small
            drawn_regions = rtstruct_regions(Path(drawn), grid, only=only)
            drawn_of = lambda s: (_on_planes(drawn_regions[s.name], shape[0]), 0) if s.name in drawn_regions else None  # noqa: E731
    results = _scored(
        structures,
        lambda s, on: compare_structure(
            s, ref_masks.get(s.name, empty), test_masks.get(s.name, empty), spacing,
            tolerance_mm=tolerance_mm, axis=0, on=on, surface=surface, areas=areas_of(s),
        ),
        drawn_of, str(drawn), every, progress,
    )
    if not results:
        raise InputError(f"{drawn}: no ROI has planes between its drawn planes to score")
    by_label = {s.label: s.name for s in structures}

    def mask_pair(label: int):
        n = by_label[label]
        return ref_masks.get(n, empty), test_masks.get(n, empty)

    ct_array = (lambda: ct_under_report(ct, shape)) if ct else None  # read for a report only

    series = []

    def geometry():
        from rotflow_cli.io.dicom_ct import read_ct_series

        if not series:
            try:
                series.append(read_ct_series(ct))
            except (InputError, OSError):
                series.append(None)
        return series[0]

    def numbers():
        g = geometry()
        return None if g is None else g.instance_numbers

    def to_patient(idx: np.ndarray) -> np.ndarray:  # (slice, row, col) of the CT
        g = geometry()
        idx = np.asarray(idx, float)
        return np.vstack([g.index_to_patient(i[None, 1:], int(round(i[0]))) for i in idx])

    return Comparison(
        reference=str(reference), test=str(test), tolerance_mm=tolerance_mm, surface=surface, axis=0,
        spacing=spacing, structures=results, mask_pair=mask_pair, ct=ct_array,
        overlap="polygons" if exact else "voxels",
        slice_positions=None if ref_pos is None else np.asarray(ref_pos, float),
        instance_numbers=numbers if ct and not is_seg_path(reference) else None,
        to_patient=to_patient if ct and not is_seg_path(reference) else None,
    )


def _on_planes(regions: dict, planes: int) -> np.ndarray:
    """``(planes, 1, 1)`` bool: the planes where ``regions`` (``{plane: region}``) has an area."""
    out = np.zeros((planes, 1, 1), bool)
    for k, g in regions.items():
        out[k] = g.area > 0
    return out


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
