"""DICOM SEG <-> label map, masks and RTSTRUCT.

A SEG is read onto its own voxel grid, or onto a CT series' with ``--ct`` (see
:mod:`rotflow_cli.io.seg`). Label values: a segment rotflow wrote from label value N
gives N back, any other segment its Segment Number; segment labels are the names
(``.labels.json`` sidecar, ROI names). Label maps and RTSTRUCTs become SEGs on the CT
series, one segment per label or ROI.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from rotflow_cli.errors import InputError
from rotflow_cli.geometry.raster import rasterize
from rotflow_cli.io.atomic import check_output, compound_suffix
from rotflow_cli.io.dicom_ct import align_to_ct, read_ct_series
from rotflow_cli.io.images import WRITE_SUFFIXES, read_label_image
from rotflow_cli.io.memory import require
from rotflow_cli.io.rtstruct import check_rtstruct_output, read_rtstruct, write_new_rtstruct
from rotflow_cli.io.seg import SegImage, grid_of, new_segments, write_seg
from rotflow_cli.pipeline.rtstruct.convert import (
    ConvertResult,
    disjoint_label_map,
    masks_to_files,
    masks_to_rois,
    parse_colors,
    parse_names,
    roi_plane_polygons,
    structures_of,
    write_label_map,
)
from rotflow_cli.pipeline.seg.fill import read_seg_grid
from rotflow_cli.structures.labelmap import selected_labels
from rotflow_cli.structures.rtstruct import selected_rois
from rotflow_cli.structures.seg import selected_segments

__all__ = [
    "labels_to_seg",
    "seg_to_mask_files",
    "seg_to_rtstruct",
    "rtstruct_to_seg",
    "segment_masks",
    "segment_values",
]

log = logging.getLogger(__name__)


def segment_values(image: SegImage) -> dict[int, int]:
    """``{segment number: label value}``: the values rotflow recorded when they are
    distinct, else the segment numbers (with a warning)."""
    values = {s.number: s.value for s in image.segments}
    if len(set(values.values())) != len(values):
        log.warning("%s: recorded label values repeat; the segment numbers are the label values", image.path)
        return {s.number: s.number for s in image.segments}
    return values


def segment_masks(image: SegImage, only: Sequence[int] | None = None, into=None) -> tuple[dict[str, np.ndarray], dict[str, int]]:
    """A read SEG's segments (those numbered ``only``, default all) as masks by segment label
    (a repeated label gets ``_NUMBER``), and each name's label value (:func:`segment_values`);
    the masks are stored in ``into`` (a mapping to set, as QA's ``CroppedMasks``) or a new dict."""
    values = segment_values(image)
    masks: dict[str, np.ndarray] = {} if into is None else into
    numbers: dict[str, int] = {}
    for s in image.segments:
        if only is not None and s.number not in only:
            continue
        name = s.label
        while name in masks:
            name = f"{name}_{s.number}"
        masks[name] = image.mask(s.number)
        numbers[name] = values[s.number]
    return masks, numbers


def _write_segments(output, items, ct, *, description, force, inputs, colors=None):
    """``items``: ``[(value, name, mask), ...]`` on the CT grid -> a SEG (labels when no
    voxel is in two masks, else a stack); ``colors``: value -> RGB."""
    segments = new_segments([(v, n) for v, n, _ in items], description=description, colors=colors)
    count = np.zeros(ct.shape, np.uint16)
    for _, _, m in items:
        count += m
    if count.max() <= 1:
        del count
        labels = np.zeros(ct.shape, np.uint8 if len(segments) < 256 else np.uint16)
        for seg, (_, _, m) in zip(segments, items):
            labels[m] = seg.number
        out = {"labels": labels}
    else:
        del count
        # the (Z, Y, X, S) bytes highdicom takes, filled mask by mask: no stacked copy beside it
        pixels = np.zeros((*ct.shape, len(items)), np.uint8)
        for i, (_, _, m) in enumerate(items):
            pixels[..., i] = m
        out = {"stack_zyxs": pixels}
    write_seg(output, segments=segments, ct=ct, description=description, force=force, inputs=inputs, **out)
    return segments


def labels_to_seg(
    label_path: Path | str, ct_dir: Path | str, output: Path | str, *, names: str | None = None,
    force: bool = False, labels=None, rois=(),
) -> ConvertResult:
    """A label image on the CT grid -> a SEG on the CT series, one segment per label (those
    ``labels``/``rois`` select)."""
    label_path, output = Path(label_path), Path(output)
    check_output(output, [label_path], force=force)
    ct = read_ct_series(ct_dir)
    img = read_label_image(label_path, doing="convert")
    volume = align_to_ct(img.array, img.affine, ct, name=str(label_path))
    label_names = parse_names(names, label_path)
    values = [int(v) for v in np.unique(volume) if v != 0]
    if not values:
        raise InputError(f"{label_path}: has no labelled voxels")
    top = max(values)
    values = selected_labels(values, label_names, labels, rois, where=str(label_path))
    if top > 65535:
        raise InputError(f"{label_path}: label values above 65535 cannot be recorded in a SEG")
    segments = new_segments(
        [(v, label_names.get(v, f"label_{v}")) for v in values],
        description=f"rotflow convert of {label_path.name}", colors=parse_colors(names, label_path),
    )
    lut = np.zeros(top + 1, np.uint8 if len(segments) < 256 else np.uint16)  # labels not selected -> 0
    lut[values] = [s.number for s in segments]
    write_seg(output, segments=segments, labels=lut[volume], ct=ct,
              description=f"rotflow convert of {label_path.name}", force=force, inputs=[label_path])
    return ConvertResult(label_path, output, f"{structures_of(label_path)} to SEG segments", len(segments))


def seg_to_mask_files(
    seg_path: Path | str, output: Path | str, *, ct_dir: Path | str | None = None,
    force: bool = False, overlap: str = "error", labels=None, rois=(), remedy: str | None = None,
) -> ConvertResult:
    """A SEG -> one label map (image extension) or one mask file per segment (a folder),
    on the SEG's own grid or on the CT series ``ct_dir``; the segments ``labels``/``rois``
    select (default all). ``remedy``: what the error of overlapping segments tells to do."""
    seg_path, output = Path(seg_path), Path(output)
    image, ct = read_seg_grid(seg_path, ct_dir, doing="convert")
    grid = ct if ct is not None else grid_of(image)
    chosen = selected_segments(image, labels, rois)
    colors = {n: c for n, c in zip(_mask_names(image), (s.color for s in image.segments)) if c}
    if image.labels is not None and compound_suffix(output) in WRITE_SUFFIXES:
        # segments that do not overlap, to one label map: straight from the SEG's own, no mask
        # per segment held (memory: two label maps)
        check_output(output, [seg_path], force=force)
        values = segment_values(image)
        keep = [(s, n) for s, n in zip(image.segments, _mask_names(image)) if chosen is None or s.number in chosen]
        vals = [values[s.number] for s, _ in keep]
        if len(set(vals)) != len(vals) or min(vals) < 1 or max(vals) > 65535:
            vals = list(range(1, len(keep) + 1))
        lut = np.zeros(max(s.number for s in image.segments) + 1, np.uint8 if max(vals) < 256 else np.uint16)
        for (s, _), v in zip(keep, vals):
            lut[s.number] = v
        return write_label_map(seg_path, lut[image.labels], vals, [n for _, n in keep], grid, output, force=force,
                               colors=colors, what="segments")
    if image.labels is not None:  # a mask per segment made from the segment numbers, held at once
        n = len(chosen) if chosen is not None else len(image.segments)
        require(n * int(np.prod(image.shape)) + 4 * int(np.prod(image.shape)),
                f"{seg_path}: {n} segment(s) as masks on the {'x'.join(map(str, image.shape))} grid", doing="convert",
                hint="choose segments with --roi, or set ROTFLOW_MAX_MEMORY")
    masks, numbers = segment_masks(image, chosen)
    return masks_to_files(seg_path, masks, numbers, grid, output, force=force, overlap=overlap, what="segments",
                          colors=colors, remedy=remedy)


def _mask_names(image: SegImage) -> list[str]:
    """The names :func:`segment_masks` gives the segments, in order (a repeated label gets
    ``_NUMBER``)."""
    seen: list[str] = []
    for s in image.segments:
        name = s.label
        while name in seen:
            name = f"{name}_{s.number}"
        seen.append(name)
    return seen


def seg_to_rtstruct(
    seg_path: Path | str, ct_dir: Path | str, output: Path | str, *, force: bool = False,
    holes: str = "xor", labels=None, rois=(),
) -> ConvertResult:
    """A SEG -> an RTSTRUCT on the CT series: one ROI per segment (ROI Number = label value),
    of the segments ``labels``/``rois`` select (default all)."""
    seg_path, output = Path(seg_path), Path(output)
    check_output(output, [seg_path], force=force)
    check_rtstruct_output(output)
    image, ct = read_seg_grid(seg_path, ct_dir, doing="convert")
    values = segment_values(image)
    chosen = selected_segments(image, labels, rois)
    items = ((values[s.number], s.label, image.mask(s.number)) for s in image.segments
             if chosen is None or s.number in chosen)
    colors = {values[s.number]: s.color for s in image.segments if s.color}
    rois = masks_to_rois(items, ct, holes=holes, description=f"rotflow convert of {seg_path.name}", colors=colors)
    rois = [r for r in rois if r.contours]
    if not rois:
        raise InputError(f"{seg_path}: every segment is empty")
    del image, items  # the masks are contours now: the RTSTRUCT is not built beside them
    write_new_rtstruct(output, ct, rois)
    return ConvertResult(seg_path, output, "segments to RTSTRUCT ROIs", len(rois))


def rtstruct_to_seg(
    rs_path: Path | str, ct_dir: Path | str, output: Path | str, *, force: bool = False, rois=None,
    labels=None,
) -> ConvertResult:
    """An RTSTRUCT -> a SEG on the CT series: one segment per ROI (its ROI Number recorded
    as the label value, ROIs may overlap), of the ROIs ``labels``/``rois`` select."""
    rs_path, output = Path(rs_path), Path(output)
    rs = read_rtstruct(rs_path)  # the input first
    chosen = selected_rois(rs, labels, rois or ())
    check_output(output, [rs_path], force=force)
    numbers: dict[str, int] = {}
    ct = read_ct_series(ct_dir)
    colors = {r.number: r.color for r in rs.rois if r.color}
    description = f"rotflow convert of {rs_path.name}"
    # ROIs that do not overlap (the usual case) go straight into one label map, one plane at
    # a time: no mask per ROI is held (memory: the label map, ~1 byte a voxel)
    polygons = roi_plane_polygons(rs, ct, rois=chosen, numbers=numbers)
    drawn = [(numbers[n], n, planes) for n, planes in polygons.items() if any(len(p) for p in planes.values())]
    labels = disjoint_label_map(drawn, ct, source=rs_path)
    if labels is not None:
        present = set(np.unique(labels).tolist()) - {0}
        if not present:
            raise InputError(f"{rs_path}: has no ROI with contours to convert")
        kept = [(i, v, n) for i, (v, n, _) in enumerate(drawn, start=1) if i in present]
        segments = new_segments([(v, n) for _, v, n in kept], description=description,
                                colors={v: colors[v] for _, v, _ in kept if v in colors})
        renumber = np.zeros(len(drawn) + 1, labels.dtype)
        for seg, (i, _, _) in zip(segments, kept):
            renumber[i] = seg.number
        write_seg(output, segments=segments, labels=renumber[labels], ct=ct, description=description,
                  force=force, inputs=[rs_path])
        return ConvertResult(rs_path, output, "ROIs to SEG segments", len(segments))
    del labels
    # ROIs that overlap: each rasterised straight into its channel of the (Z, Y, X, S) bytes
    # highdicom takes, a plane at a time (no boolean volume per ROI beside it)
    require(len(drawn) * int(np.prod(ct.shape)),
            f"{rs_path}: {len(drawn)} overlapping ROIs as SEG frames on the {'x'.join(map(str, ct.shape))} CT grid",
            doing="convert", hint="choose ROIs with --roi, or set ROTFLOW_MAX_MEMORY")
    pixels = np.zeros((*ct.shape, len(drawn)), np.uint8)
    for i, (_, _, planes) in enumerate(drawn):
        for k, polys in planes.items():
            pixels[k, :, :, i] = rasterize(polys, ct.shape[1:], rule="evenodd")
    keep = [i for i in range(len(drawn)) if pixels[..., i].any()]
    if not keep:
        raise InputError(f"{rs_path}: has no ROI with contours to convert")
    if len(keep) < len(drawn):
        pixels = np.ascontiguousarray(pixels[..., keep])
    kept = [drawn[i][:2] for i in keep]
    del rs, polygons, drawn  # the contours are voxels now: the SEG is not built beside them
    segments = new_segments(kept, description=description, colors={v: colors[v] for v, _ in kept if v in colors})
    write_seg(output, segments=segments, stack_zyxs=pixels, ct=ct, description=description, force=force,
              inputs=[rs_path])
    return ConvertResult(rs_path, output, "ROIs to SEG segments", len(segments))
