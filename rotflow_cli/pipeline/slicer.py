"""What ``fill`` and ``convert`` do with a 3D Slicer segmentation (``.seg.nrrd``).

A segmentation whose segments do not overlap is a label image to the rest of rotflow
(:func:`~rotflow_cli.io.images.read_label_image` reads it, segment numbers as labels) and is
filled by :func:`~rotflow_cli.pipeline.images.fill_image_file` like any other. One whose
segments overlap (layers) is filled layer by layer (:func:`fill_layers`): each layer is a
label volume of segment numbers, filled on its own, along one axis for all. Either way the
output keeps every segment's name, colour, ID and terminology. (A label image and a
segmentation convert into one another on the same grid in :mod:`rotflow_cli.pipeline.labelmaps`.)
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from rotflow_cli.errors import InputError
from rotflow_cli.io.atomic import check_output
from rotflow_cli.io.images import AXIS_NAMES
from rotflow_cli.io.slicerseg import SlicerSegmentation, is_seg_nrrd, segment_names, write_seg_nrrd
from rotflow_cli.pipeline.axis import choose_axis, resolve_labels
from rotflow_cli.pipeline.fill import FillReport
from rotflow_cli.pipeline.rtstruct.convert import ConvertResult
from rotflow_cli.structures.labelmap import selected_labels

__all__ = ["fill_segmentation_file", "fill_layers", "segmentation_to_dicom"]

log = logging.getLogger(__name__)


def fill_segmentation_file(input: Path | str, output: Path | str, *, axis: str = "auto", force: bool = False,
                           labels=None, rois=(), **fill_options):
    """``rotflow fill x.seg.nrrd -o OUT``: by layers when segments overlap, else as a label image."""
    from rotflow_cli.io.slicerseg import read_seg_nrrd
    from rotflow_cli.pipeline.images import fill_image_file, parse_axis

    seg = read_seg_nrrd(input)
    if seg.overlapping:
        return fill_layers(seg, output, axis_index=parse_axis(axis), force=force, labels=labels, rois=rois,
                           inplace=True, **fill_options)
    return fill_image_file(input, output, axis=axis, force=force, labels=labels, rois=rois, **fill_options)


def fill_layers(seg: SlicerSegmentation, output: Path, *, axis_index: int | None, force: bool, labels=None,
                rois=(), **fill_options):
    """Fill every layer of ``seg`` (segments selected by ``labels``/``rois``) into ``output``.

    ``axis_index`` is the array axis to fill along (None: ``--axis auto`` over all layers);
    ``fill_options`` go to :func:`~rotflow_cli.pipeline.images.fill_labels`.
    """
    from rotflow_cli.pipeline.images import FillResult, _why_nothing, fill_labels

    output = Path(output)
    check_output(output, [seg.path], force=force)
    if not is_seg_nrrd(output):
        raise InputError(  # as convert and an RTSTRUCT's overlapping ROIs: the input's content (exit 3)
            f"{seg.path}: its segments overlap ({seg.layers.shape[0]} layers), which one label map "
            f"({output.name}) cannot hold; write a .seg.nrrd (or convert it to an RTSTRUCT or a SEG)"
        )
    names = segment_names(seg)
    present = np.array(sorted({int(v) for layer in seg.layers for v in np.unique(layer) if v}), np.uint16)
    chosen = resolve_labels(labels, present, names, where=str(seg.path), rois=rois)
    flat = seg.layers.max(axis=0)  # for the choice of axis only (gaps along each axis)
    auto = None
    if axis_index is None:
        auto = choose_axis(flat, seg.spacing, chosen, seg.affine)
        axis_index = auto.axis
    report = FillReport(axis=axis_index)
    filled = seg.layers.copy()
    for k, layer in enumerate(seg.layers):
        here = [int(v) for v in np.unique(layer) if v and (chosen is None or int(v) in chosen)]
        if not here:
            continue
        filled[k], part = fill_labels(layer, seg.spacing, axis=axis_index, labels=here, **fill_options)
        report.labels.extend(part.labels)
        report.conflicts += part.conflicts
    report.labels.sort(key=lambda r: r.label)
    segments = seg.by_number()
    write_seg_nrrd(output, filled, seg.affine, segments, header=seg.header)
    axis_names = {v: k for k, v in AXIS_NAMES.items()}
    nothing = ""
    if not report.filled_slices:
        gapless = auto is not None and not auto.gaps[axis_index] and report.labels  # an empty one: says so
        nothing = (auto.nothing_to_fill(seg.spacing) if gapless
                   else _why_nothing(report, axis_names[axis_index], names))
    log.info("filled %d slices of %d layer(s) along %s", report.filled_slices, seg.layers.shape[0],
             axis_names[axis_index])
    return FillResult(input=seg.path, output=output, axis=axis_names[axis_index], report=report, nothing=nothing,
                      names=names)


def segmentation_to_dicom(
    path: Path | str, ct_dir: Path | str, output: Path | str, *, kind: str, force: bool = False,
    holes: str = "xor", labels=None, rois=(),
) -> ConvertResult:
    """A segmentation whose segments overlap (layers) -> an RTSTRUCT (``kind="rtstruct"``) or a
    SEG (``kind="seg"``) on the CT series: one ROI / segment per segment selected, each from its
    own mask, so overlapping segments stay whole. (One without overlaps takes the label-image
    way, :func:`~rotflow_cli.pipeline.rtstruct.convert.labels_to_rtstruct` and its SEG twin.)"""
    from rotflow_cli.io.dicom_ct import align_to_ct, read_ct_series
    from rotflow_cli.io.rtstruct import check_rtstruct_output, write_new_rtstruct
    from rotflow_cli.io.slicerseg import read_seg_nrrd, segment_colors
    from rotflow_cli.pipeline.rtstruct.convert import masks_to_rois
    from rotflow_cli.pipeline.seg.convert import _write_segments

    path, output = Path(path), Path(output)
    seg = read_seg_nrrd(path)
    ct = read_ct_series(ct_dir)
    check_output(output, [path], force=force)
    if kind == "rtstruct":
        check_rtstruct_output(output)
    names, colors = segment_names(seg), segment_colors(seg)
    present = sorted({int(v) for layer in seg.layers for v in np.unique(layer) if v})
    chosen = selected_labels(present, names, labels, rois, where=str(path))
    layer_of = {n: int(s.get("layer", 0)) for n, s in seg.by_number().items()}

    def items():  # one mask at a time, on the CT grid
        for n in chosen:
            mask = (seg.layers[layer_of[n]] == n).astype(np.uint8)
            yield n, names[n], align_to_ct(mask, seg.affine, ct, name=str(path)) > 0

    description = f"rotflow convert of {path.name}"
    if kind == "rtstruct":
        made = [r for r in masks_to_rois(items(), ct, holes=holes, description=description, colors=colors)
                if r.contours]
        write_new_rtstruct(output, ct, made)
        return ConvertResult(path, output, "segments to RTSTRUCT ROIs", len(made))
    made = _write_segments(output, list(items()), ct, description=description, force=force, inputs=[path],
                           colors=colors)
    return ConvertResult(path, output, "segments to SEG segments", len(made))
