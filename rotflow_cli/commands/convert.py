"""``rotflow convert``: label image <-> RTSTRUCT on a CT series (thin; see pipeline.convert)."""

from __future__ import annotations

from pathlib import Path

import click

from rotflow_cli.cli import handle_errors

__all__ = ["command"]


@click.command(name="convert")
@click.argument("input", type=click.Path(path_type=str))
@click.option("--ct", "ct_dir", required=True, type=click.Path(path_type=str), help="Folder of the CT series the masks and contours are on.")
@click.option("-o", "--output", required=True, type=click.Path(path_type=str), help="RTSTRUCT (.dcm) for a label image input; for an RTSTRUCT input, an image file (label map) or a folder (one file per ROI).")
@click.option("--names", default=None, help="Label image input: ROI names, '1=Bladder,2=Rectum' or a JSON file (default: the SEG.labels.json sidecar, else label_N).")
@click.option("--roi", "rois", multiple=True, help="RTSTRUCT input: convert only this ROI (repeatable).")
@click.option("--holes", default="xor", show_default=True, type=click.Choice(["xor", "keyhole"]), help="Label image input: write holes as contours of their own (xor) or joined to the outer contour by a zero-width channel (keyhole, for readers that fill every contour).")
@click.option("--overlap", default=None, type=click.Choice(["error", "smaller"]), help="RTSTRUCT input to one label map: ROIs sharing voxels are an error (the default), or each shared voxel goes to the smaller ROI.")
@click.option("--force", is_flag=True, help="Replace existing outputs.")
@handle_errors
def convert(input, ct_dir, output, names, rois, holes, overlap, force):
    """Convert a label image on a CT grid to an RTSTRUCT, or an RTSTRUCT to masks.

    The direction comes from INPUT: a DICOM RTSTRUCT gives masks, a label image
    (NIfTI, NRRD, MHA) gives an RTSTRUCT with one ROI per label.
    """
    from rotflow_cli.io.atomic import check_input_file, is_dicom
    from rotflow_cli.pipeline.convert import labels_to_rtstruct, rtstruct_to_mask_files

    check_input_file(Path(input), expected="a label image or RTSTRUCT")
    if is_dicom(Path(input)):
        if names:
            raise click.UsageError("--names applies to a label image input")
        result = rtstruct_to_mask_files(
            input, ct_dir, output, force=force, rois=list(rois) or None, overlap=overlap or "error"
        )
    else:
        if rois or overlap:
            raise click.UsageError(f"{'--roi' if rois else '--overlap'} applies to an RTSTRUCT input")
        result = labels_to_rtstruct(input, ct_dir, output, names=names, force=force, holes=holes)
    click.echo(result.summary(), err=True)


command = convert
