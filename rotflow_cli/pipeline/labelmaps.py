"""``rotflow convert`` from a label image (NIfTI, NRRD, MHA, 3D Slicer ``.seg.nrrd``) to
another label image format or to a folder of mask files, on the label image's own grid (no
CT): its voxels, pixel type and geometry kept, the labels ``--labels``/``--roi`` select, their
names and colours carried (``.labels.json`` sidecar, or the segments of a ``.seg.nrrd``)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from rotflow_cli.errors import OutputError
from rotflow_cli.io.atomic import check_output, compound_suffix
from rotflow_cli.io.images import (
    check_label_header,
    read_label_image,
    segmentation_layers,
    write_label_image,
)
from rotflow_cli.io.labelnames import (
    read_label_colors,
    read_label_names,
    sidecar_path,
    write_label_names,
)
from rotflow_cli.io.slicerseg import is_seg_nrrd
from rotflow_cli.pipeline.rtstruct.convert import ConvertResult, safe_file_names, structures_of
from rotflow_cli.structures.labelmap import selected_labels

__all__ = ["label_image_to_image", "label_image_to_masks"]


#: the format a label map output is written in, by its extension
_FORMATS = {".nii": "NIfTI", ".nii.gz": "NIfTI", ".nrrd": "NRRD", ".mha": "MetaImage"}


def label_image_to_image(
    path: Path | str, output: Path | str, *, force: bool = False, labels=None, rois=(),
) -> ConvertResult:
    """A label image -> a label image of another format (NIfTI, NRRD, MHA, or a 3D Slicer
    segmentation ``.seg.nrrd``) on the same grid, no CT needed: the labels ``labels``/``rois``
    select, with their values, the input's pixel type and their names and colours (the
    sidecar's, or the segments'; a label map gets them in its ``.labels.json`` sidecar when
    the input has any). A segmentation whose segments overlap cannot be a label map (exit 3,
    from the reader)."""
    path, output = Path(path), Path(output)
    check_label_header(path, doing="convert")
    check_output(output, [path], force=force)
    names, colors = read_label_names(path), read_label_colors(path)
    side_in, side_out = sidecar_path(path), sidecar_path(output)
    # a sidecar beside the output: the input's own (the same file), or replaced by the input's
    # names, or removed when it has none (it would name this output's labels wrongly)
    own_sidecar = is_seg_nrrd(output) or os.path.realpath(side_in) == os.path.realpath(side_out)
    if not own_sidecar and (names or side_out.exists()):
        check_output(side_out, [path], force=force)
    img = read_label_image(path, doing="convert")
    values = [int(v) for v in np.unique(img.array) if v]
    chosen = selected_labels(values, names, labels, rois, where=str(path))
    array = img.array
    if len(chosen) < len(values):
        array = np.where(np.isin(array, chosen), array, 0).astype(array.dtype)
    named = bool(names)
    names = {v: names.get(v, f"label_{v}") for v in chosen}
    colors = {v: c for v, c in colors.items() if v in names}
    if img.segments is not None:  # a segmentation to a label image: no segment descriptions
        img.segments, img.segmentation_header = None, None
    files = [output]
    noun = structures_of(path)
    if is_seg_nrrd(output):
        write_label_image(output, array, img, force=force, names=names, colors=colors)
        what = "labels to a 3D Slicer segmentation"
    else:
        write_label_image(output, array, img, force=force)
        if not own_sidecar and named:
            try:
                files.append(write_label_names(output, names, colors))
            except OutputError:
                output.unlink(missing_ok=True)  # no label map without its names
                raise
        elif not own_sidecar:
            side_out.unlink(missing_ok=True)
        what = f"{noun} to a label map ({_FORMATS.get(compound_suffix(output), compound_suffix(output))})"
    return ConvertResult(path, output, what, len(chosen), files)


def label_image_to_masks(
    path: Path | str, output: Path | str, *, force: bool = False, labels=None, rois=(),
) -> ConvertResult:
    """A label image -> the folder ``output`` of one binary ``NAME.nii.gz`` per label (those
    ``labels``/``rois`` select), on the image's grid; names from the sidecar (a ``.seg.nrrd``:
    its segments), else ``label_N``, as an RTSTRUCT's or SEG's masks are named."""
    path, output = Path(path), Path(output)
    check_label_header(path, doing="convert")
    if output.exists() and not output.is_dir():
        raise OutputError(f"{output}: exists and is not a folder")
    if not output.parent.is_dir():
        raise OutputError(f"{output}: folder {output.parent} does not exist")
    names = read_label_names(path)
    layers = None
    if is_seg_nrrd(path):  # each segment from its layer: masks hold segments that overlap
        img, layers = segmentation_layers(path)
        values = [v for v, layer in layers.items() if (layer == v).any()]
    else:
        img = read_label_image(path, doing="convert")
        values = [int(v) for v in np.unique(img.array) if v]
    chosen = selected_labels(values, names, labels, rois, where=str(path))
    files = [output / f"{stem}.nii.gz" for stem in safe_file_names([names.get(v, f"label_{v}") for v in chosen])]
    if output.is_dir():  # refuse before writing anything
        for f in files:
            check_output(f, [path], force=force)
    img.segments, img.segmentation_header = None, None
    try:
        output.mkdir(exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{output}: output folder cannot be created: {exc.strerror or exc}") from exc
    for f, v in zip(files, chosen):  # one mask at a time
        write_label_image(f, ((img.array if layers is None else layers[v]) == v).astype(np.uint8), img, force=force)
    return ConvertResult(path, output, f"{structures_of(path)} to mask files", len(files), files)
