"""``rotflow convert``: label image, RTSTRUCT and SEG into one another (thin; see pipeline.convert
and pipeline.segconvert)."""

from __future__ import annotations

from pathlib import Path

import click

from rotflow_cli.commands.common import handle_errors
from rotflow_cli.commands.options import selection_options

__all__ = ["command"]


@click.command(name="convert")
@click.argument("input", type=click.Path(path_type=str))
@click.option("--ct", "ct_dir", default=None, type=click.Path(path_type=str), help="Folder of the CT series the masks and contours are on (needed except for a SEG to images, which are then on the SEG's own grid).")
@click.option("-o", "--output", required=True, type=click.Path(path_type=str), help="A .dcm file (RTSTRUCT or SEG), an image file (label map) or a folder (one mask file per ROI or segment).")
@click.option("--format", "fmt", default=None, type=click.Choice(["rtstruct", "seg"]), help="Label image input to a .dcm output: RTSTRUCT (the default) or DICOM SEG.")
@click.option("--names", default=None, help="Label image input: ROI names, '1=Bladder,2=Rectum' or a JSON file (default: the SEG.labels.json sidecar, else label_N).")
@selection_options
@click.option("--holes", default="xor", show_default=True, type=click.Choice(["xor", "keyhole"]), help="Label image input: write holes as contours of their own (xor) or joined to the outer contour by a zero-width channel (keyhole, for readers that fill every contour).")
@click.option("--overlap", default=None, type=click.Choice(["error", "smaller"]), help="RTSTRUCT input to one label map: ROIs sharing voxels are an error (the default), or each shared voxel goes to the smaller ROI.")
@click.option("--force", is_flag=True, help="Replace existing outputs.")
@handle_errors
def convert(input, ct_dir, output, fmt, names, labels, rois, holes, overlap, force):
    """Convert between label images, RTSTRUCTs and DICOM SEGs on a CT series.

    The direction comes from INPUT and OUTPUT: a label image (NIfTI, NRRD, MHA) gives
    an RTSTRUCT (or with --format seg a SEG); an RTSTRUCT gives masks, or a SEG for a
    .dcm output; a SEG gives masks (on its own grid, or on --ct), or an RTSTRUCT for a
    .dcm output.
    """
    from rotflow_cli.io.atomic import check_input_file, is_dicom
    from rotflow_cli.io.seg import is_seg
    from rotflow_cli.pipeline import convert as conv
    from rotflow_cli.pipeline import segconvert as segc

    check_input_file(Path(input), expected="a label image, RTSTRUCT or SEG")
    seg_in = is_dicom(Path(input)) and is_seg(Path(input))
    rtstruct_in = not seg_in and is_dicom(Path(input))
    to_dicom = Path(output).suffix.lower() == ".dcm"
    kind = "a SEG" if seg_in else "an RTSTRUCT" if rtstruct_in else "a label image"
    if fmt and (seg_in or rtstruct_in or not to_dicom):
        raise click.UsageError("--format applies to a label image input with a .dcm output")
    if names and (seg_in or rtstruct_in):
        raise click.UsageError(f"--names applies to a label image input, not {kind}")
    if overlap and (to_dicom or not (seg_in or rtstruct_in)):
        raise click.UsageError("--overlap applies to an RTSTRUCT input (or a SEG input) with an image output")
    if not ct_dir and not (seg_in and not to_dicom):
        raise click.UsageError(f"--ct is required for {kind} to {'a .dcm file' if to_dicom else 'images'}")
    if seg_in and to_dicom:
        result = segc.seg_to_rtstruct(input, ct_dir, output, force=force, holes=holes, labels=labels, rois=rois)
    elif seg_in:
        result = segc.seg_to_mask_files(input, output, ct_dir=ct_dir, force=force, overlap=overlap or "error",
                                        labels=labels, rois=rois)
    elif rtstruct_in and to_dicom:
        result = segc.rtstruct_to_seg(input, ct_dir, output, force=force, labels=labels, rois=rois)
    elif rtstruct_in:
        result = conv.rtstruct_to_mask_files(
            input, ct_dir, output, force=force, labels=labels, rois=rois, overlap=overlap or "error"
        )
    elif fmt == "seg":
        result = segc.labels_to_seg(input, ct_dir, output, names=names, force=force, labels=labels, rois=rois)
    else:
        result = conv.labels_to_rtstruct(input, ct_dir, output, names=names, force=force, holes=holes,
                                         labels=labels, rois=rois)
    click.echo(result.summary(), err=True)


command = convert
