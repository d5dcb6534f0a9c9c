"""``rotflow convert``: label image, RTSTRUCT and SEG into one another (thin; see
pipeline.dispatch.convert_any)."""

from __future__ import annotations

import click

from rotflow_cli.commands.common import handle_errors
from rotflow_cli.commands.options import (
    format_option,
    into_option,
    overlap_option,
    replace_option,
    selection_options,
)

__all__ = ["command"]


@click.command(name="convert")
@click.argument("input", type=click.Path(path_type=str))
@click.option("--ct", "ct_dir", default=None, type=click.Path(path_type=str), help="Folder of the CT series the masks and contours are on (needed for an RTSTRUCT, and for a label image to DICOM; not for a label image to images, on its own grid; a SEG to images is on its own grid without it).")
@click.option("-o", "--output", required=True, type=click.Path(path_type=str), help="A .dcm file (RTSTRUCT or SEG), an image file (label map) or a folder, a path ending in '/' or an existing folder (one mask file per ROI or segment); any other extension is refused (exit 4).")
@format_option
@click.option("--names", default=None, help="Label image input: ROI names, '1=Bladder,2=Rectum' or a JSON file (default: the SEG.labels.json sidecar, else label_N).")
@selection_options
@click.option("--holes", default="xor", show_default=True, type=click.Choice(["xor", "keyhole"]), help="Label image input: write holes as contours of their own (xor) or joined to the outer contour by a zero-width channel (keyhole, for readers that fill every contour).")
@overlap_option
@into_option
@replace_option
@click.option("--force", is_flag=True, help="Replace existing outputs.")
@handle_errors
def convert(input, ct_dir, output, fmt, names, labels, rois, holes, overlap, into, replace, force):
    """Convert between label images, RTSTRUCTs and DICOM SEGs on a CT series.

    The direction comes from INPUT and OUTPUT: a label image (NIfTI, NRRD, MHA,
    .seg.nrrd) gives an RTSTRUCT (or with --format seg a SEG) on --ct, or a label image of
    another format or a folder of masks on its own grid (no --ct); an RTSTRUCT gives a label
    map or masks, or a SEG for a .dcm output; a SEG gives a label map or masks (on its own
    grid, or on --ct), or an RTSTRUCT for a .dcm output.
    """
    from rotflow_cli.pipeline.dispatch import convert_any

    result = convert_any(input, output, ct_dir=ct_dir, fmt=fmt, names=names, labels=labels, rois=rois,
                         holes=holes, overlap=overlap, force=force, into=into, replace=list(replace))
    click.echo(result.summary(), err=True)


command = convert
