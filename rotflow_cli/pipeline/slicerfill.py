"""Fill a 3D Slicer segmentation whose segments overlap (layers): each layer is a label
volume of segment numbers, filled on its own as a label image is, along one axis for all;
the output keeps every segment's name, colour, ID and terminology.

A ``.seg.nrrd`` whose segments do not overlap is a label image to the rest of rotflow
(:func:`~rotflow_cli.io.images.read_label_image` reads it) and is filled by
:func:`~rotflow_cli.pipeline.images.fill_image_file` like any other.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from rotflow_cli.errors import OutputError
from rotflow_cli.io.atomic import check_output
from rotflow_cli.io.images import AXIS_NAMES
from rotflow_cli.io.slicerseg import SlicerSegmentation, is_seg_nrrd, segment_names, write_seg_nrrd
from rotflow_cli.pipeline.axis import choose_axis, resolve_labels
from rotflow_cli.pipeline.fill import FillReport

__all__ = ["fill_layers"]

log = logging.getLogger(__name__)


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
        raise OutputError(
            f"{output}: the segments of {seg.path} overlap ({seg.layers.shape[0]} layers), which a "
            "label map cannot hold; write a .seg.nrrd (or convert it to an RTSTRUCT or a SEG)"
        )
    names = segment_names(seg)
    present = np.array(sorted({int(v) for layer in seg.layers for v in np.unique(layer) if v}), np.uint16)
    chosen = resolve_labels(labels, present, names, where=str(seg.path), rois=rois)
    flat = seg.layers.max(axis=0)  # for the choice of axis only (gaps along each axis)
    auto = None
    if axis_index is None:
        auto = choose_axis(flat, seg.spacing, chosen)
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
    segments = {n: s for n, s in enumerate(seg.segments, start=1)}
    write_seg_nrrd(output, filled, seg.affine, segments, header=seg.header)
    axis_names = {v: k for k, v in AXIS_NAMES.items()}
    nothing = ""
    if not report.filled_slices:
        gapless = auto is not None and not auto.gaps[axis_index]
        nothing = (auto.nothing_to_fill(seg.spacing) if gapless
                   else _why_nothing(report, axis_names[axis_index], names))
    log.info("filled %d slices of %d layer(s) along %s", report.filled_slices, seg.layers.shape[0],
             axis_names[axis_index])
    return FillResult(input=seg.path, output=output, axis=axis_names[axis_index], report=report, nothing=nothing,
                      names=names)
