"""``qa check``: drawing errors in one segmentation, structure by structure.

Skipped slices, invalid polygons, tiny fragments, abrupt changes between drawn slices,
displaced slices, copied contours, and drawn slices that disagree with their rotational-flow
prediction from their drawn neighbours. The rules are in :mod:`.rules` and :mod:`.duplicates`, the
prediction and its adaptive limits in :mod:`.consistency`, what is reported in
:mod:`.findings`, the thresholds in :mod:`.thresholds`. File handling is in
:func:`check_files`; everything else works on arrays.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from rotflow_cli.errors import InputError
from rotflow_cli.io.atomic import is_dicom
from rotflow_cli.pipeline.qa.consistency import _consistency
from rotflow_cli.pipeline.qa.duplicates import (
    duplicates,
    label_repeats,
    pair_repeats,
    repeated_pairs,
)
from rotflow_cli.pipeline.qa.findings import (
    SEVERITY,
    CheckResult,
    Finding,
    FindingKind,
    Severity,
    SliceNames,
    SliceScore,
    StructureCheck,
)
from rotflow_cli.pipeline.qa.rules import (
    StructureSlices,
    empty_slices,
    isolated_pieces,
    jumps,
    regions,
)
from rotflow_cli.pipeline.qa.structures import (
    Structure,
    _bbox,
    _dicom_masks,
    _image_structures,
    _numbered,
    qa_grid,
    select_dicom,
    ticked,
)
from rotflow_cli.pipeline.qa.thresholds import CheckThresholds

__all__ = [
    "Severity",
    "FindingKind",
    "SEVERITY",
    "Finding",
    "CheckThresholds",
    "SliceScore",
    "StructureCheck",
    "SliceNames",
    "CheckResult",
    "check_structure",
    "check_files",
]

log = logging.getLogger(__name__)

#: In-plane margin (pixels) kept around a structure when slices are cropped for QA.
_MARGIN = 8


def check_structure(
    structure: Structure,
    mask: np.ndarray,
    spacing: Sequence[float],
    *,
    axis: int = 0,
    positions: Sequence[float] | None = None,
    polygons: dict[int, list[np.ndarray]] | None = None,
    thresholds: CheckThresholds = CheckThresholds(),
    drawn_slices: Sequence[int] | None = None,
    every: int | None = None,
    names: SliceNames | None = None,
    repeats: frozenset[int] = frozenset(),
    cover: np.ndarray | None = None,
) -> StructureCheck:
    """Look for drawing errors in one structure's mask.

    Parameters
    ----------
    mask : ndarray of bool, shape (Z, Y, X)
    spacing : (float, float, float)
        Voxel size (mm) per array axis.
    axis : int
        Slice axis (array axis) the structure was drawn on.
    positions : sequence of float, optional
        Slice positions (mm) along ``axis`` when they are not evenly spaced.
    polygons : dict, optional
        The contours as drawn (RTSTRUCT): slice index -> list of ``(K, 2)`` pixel
        ``(row, col)`` polygons; each is checked for self-intersection. Without them,
        the regions extracted from the mask are checked.
    drawn_slices : sequence of int, optional
        The slices that were drawn (an RTSTRUCT filled by rotflow: those with a drawn
        contour); the others with voxels were filled. Only drawn slices are checked for
        fragments, jumps and interpolation consistency (a filled slice is predicted from
        them already), and a 3-D piece on filled slices alone is not a fragment.
        Default: every slice with voxels.
    every : int, optional
        The structure was drawn on every ``every``-th slice from its first: the empty
        slices between are intended, not skipped; an empty slice of that series is.
    names : SliceNames, optional
        How the findings name slices (default: by index).
    repeats : frozenset of int
        The slices ``z`` (along ``axis``) that the image's structures mostly repeat on ``z + 1``
        (:func:`~rotflow_cli.pipeline.qa.duplicates.repeated_pairs`): a resampled segmentation's
        pattern, not a copy.
    cover : ndarray of int, shape of ``mask``, optional
        How many of the image's structures cover each voxel, this one included, when they are
        separate masks that may overlap (an RTSTRUCT's ROIs, a SEG's segments): a copied slice
        that runs into the others where its neighbours do not is a copy
        (:func:`~rotflow_cli.pipeline.qa.duplicates.duplicates`). A label image has no overlaps.
    """
    th = thresholds
    mask = np.moveaxis(np.asarray(mask, bool), axis, 0)
    sp = np.asarray(spacing, float)
    sp = np.concatenate([[sp[axis]], np.delete(sp, axis)])
    pos = np.arange(mask.shape[0]) * sp[0] if positions is None else np.asarray(positions, float)
    result = StructureCheck(structure.label, structure.name, [])
    box = _bbox(mask, _MARGIN)
    if box is None:
        return result
    crop = (slice(0, mask.shape[0]),) + box[1:]
    m = mask[crop]
    cov = None if cover is None else np.moveaxis(np.asarray(cover), axis, 0)[crop]
    with_voxels = [int(k) for k in np.flatnonzero(m.any(axis=(1, 2)))]
    drawn = with_voxels
    if drawn_slices is not None:
        drawn = sorted(set(with_voxels) & {int(k) for k in drawn_slices}) or with_voxels
    result.drawn_slices = drawn
    s = StructureSlices(structure.label, structure.name, m, drawn, with_voxels, sp, pos, th,
                        names or SliceNames(), result.findings, repeats=frozenset(repeats), cover=cov)
    empty_slices(s, every)  # 1. gaps and separate parts
    centroids, nregions = regions(s, polygons)  # 2. validity and fragments
    isolated_pieces(s)  # 2b. a stray piece
    jumps(s, centroids, nregions)  # 3. abrupt changes between consecutive drawn slices, displaced slices
    duplicates(s)  # 3b. copied contours
    # 4. interpolation consistency: predict each drawn slice from its drawn neighbours
    result.scores = _consistency(m, drawn, pos, s.sp2, th, s.add, s.at, s.across)
    # one slice, one error: an isolated piece explains its slice's disagreement with the prediction
    isolated = {f.slices[0] for f in s.findings if f.kind is FindingKind.ISOLATED_PIECE}
    result.findings = [f for f in s.findings
                       if not (f.kind is FindingKind.INCONSISTENT_SLICE and f.slices[0] in isolated)]
    return result


def _cover(masks) -> np.ndarray | None:
    """How many of ``masks`` (a mapping of name to mask) cover each voxel (None for fewer
    than two); one whole mask at a time (``CroppedMasks`` makes each on lookup)."""
    if len(masks) < 2:
        return None
    total = None
    for name in masks:
        m = np.asarray(masks[name], bool)
        if total is None:
            total = np.zeros(m.shape, np.uint8 if len(masks) < 255 else np.uint16)
        total += m
    return total


def check_files(
    input: Path | str,
    *,
    ct: Path | str | None = None,
    labels: Sequence[int] | None = None,
    axis: int | None = 0,
    thresholds: CheckThresholds = CheckThresholds(),
    every: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    spacing: float | None = None,
) -> CheckResult:
    """``qa check`` on a label image (every label, or ``labels``), an RTSTRUCT with its CT, or a SEG.

    An RTSTRUCT's findings name planes by their position (mm) and the CT's Instance
    Numbers, polygon problems by patient mm; contours rotflow fill generated are not
    drawn slices (see :func:`check_structure`). A SEG is checked on the regions of its
    masks, every non-empty frame a drawn slice. ``every``: drawn on every K-th slice
    (plane of the CT), so the slices between are not skipped ones. ``axis=None`` (``--axis
    auto``): a label image's acquisition axis, else the axis it is sparsely drawn along, else
    its axial planes (:func:`~rotflow_cli.pipeline.axis.check_axis`; the result's
    ``axis_reason`` says which); DICOM inputs use their planes.
    ``labels``: numbers and names (:class:`~rotflow_cli.structures.model.Selection`); what
    is not selected is not checked (an RTSTRUCT's or SEG's other structures are read: the
    pattern of repeats and a copy's overlap with them are the image's evidence). An RTSTRUCT without ``ct`` is checked on the
    planes its contours lie on (:func:`~rotflow_cli.pipeline.qa.structures.qa_grid`;
    ``spacing``: the plane spacing where the planes cannot tell it).
    """
    path = Path(input)
    if is_dicom(path):
        from rotflow_cli.io.seg import is_seg

        numbers: dict[str, int] = {}
        only = select_dicom([path], labels)  # what is not selected is not checked
        grid = qa_grid([path], ct, spacing=spacing)  # the CT, or the contours' planes
        # every structure is read (each kept as its bounding box): the image's pattern of repeats
        # and the overlap a copy makes with the others are the image's evidence, so a selected
        # structure's findings are those of the whole check (as a label image's)
        masks, spacing, positions = _dicom_masks(path, grid, numbers=numbers)
        # the pattern of repeated slices a resampling leaves, from all the structures
        repeats = repeated_pairs((pair_repeats(np.asarray(m, bool)) for m in masks.values()), thresholds)
        cover = _cover(masks)  # ROIs and segments may overlap: a copied slice runs into others
        chosen = [n for n in masks if only is None or n in only]
        if is_seg(path):
            structures = [s for s in _numbered(list(masks), numbers) if s.name in chosen]
            checks = [
                check_structure(s, masks[s.name], spacing, axis=0, positions=positions,
                                thresholds=thresholds, every=every, repeats=repeats, cover=cover,
                                names=SliceNames(np.asarray(positions, float)))
                for s in ticked(structures, progress)
            ]
            return CheckResult(str(path), 0, checks, axis_reason="the SEG's frames", dicom=True)
        from rotflow_cli.io.dicom_ct import read_ct_series
        from rotflow_cli.io.rtstruct import read_rtstruct
        from rotflow_cli.pipeline.rtstruct.convert import roi_plane_polygons

        geometry = read_ct_series(ct) if ct else grid
        drawn_planes: dict[str, set[int]] = {}
        rs = read_rtstruct(path)
        drawn = roi_plane_polygons(rs, geometry, drawn=drawn_planes,
                                   rois=None if only is None else [r.name for r in rs.rois if r.name in only])
        names = SliceNames(np.asarray(positions, float), geometry.instance_numbers,
                           lambda k, rc: geometry.index_to_patient(rc, k))
        structures = [s for s in _numbered(list(masks), numbers) if s.name in chosen]
        checks = [
            check_structure(s, masks[s.name], spacing, axis=0, positions=positions,
                            polygons={k: p for k, p in drawn.get(s.name, {}).items() if k in drawn_planes.get(s.name, ())},
                            thresholds=thresholds, drawn_slices=sorted(drawn_planes.get(s.name, ())),
                            every=every, names=names, repeats=repeats, cover=cover)
            for s in ticked(structures, progress)
        ]
        return CheckResult(str(path), 0, checks, axis_reason="the CT's planes" if ct else "the contours' planes", dicom=True)
    if ct:
        raise InputError(f"{path}: --ct applies to an RTSTRUCT input, not a label image")
    from rotflow_cli.io.images import read_label_image
    from rotflow_cli.io.labelnames import read_label_names

    img = read_label_image(path, doing="check")
    structures = _image_structures([img.array], [read_label_names(path)], labels, str(path))
    if not structures:
        raise InputError(f"{path}: no structure (non-zero label) in the image")
    why = f"--axis {'zyx'[axis]}" if axis is not None else ""
    if axis is None:  # --axis auto: acquisition axis, else the sparsely drawn one, else the axial planes
        from rotflow_cli.pipeline.axis import check_axis

        auto = check_axis(img.array, img.spacing, img.affine, [s.label for s in structures])
        axis, why = auto.axis, auto.reason
        log.info("qa check along %s: %s", "zyx"[axis], why)
    repeats = label_repeats(img.array, axis, thresholds)  # the image's pattern of repeated slices
    checks = [
        check_structure(s, img.array == s.label, img.spacing, axis=axis, thresholds=thresholds, every=every,
                        repeats=repeats)
        for s in ticked(structures, progress)
    ]
    return CheckResult(str(path), axis, checks, axis_reason=why)
