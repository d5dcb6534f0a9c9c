"""``rotflow fill``: fill the empty slices of a label image, RTSTRUCT or SEG (thin; see
pipeline.dispatch)."""

from __future__ import annotations

import click

from rotflow_cli.commands.common import handle_errors
from rotflow_cli.commands.options import (
    axis_option,
    correspondence_option,
    ct_option,
    every_option,
    format_option,
    holes_option,
    into_option,
    labels_option,
    method_option,
    order_option,
    overlap_option,
    replace_option,
    roi_option,
    spacing_option,
)

__all__ = ["command"]


@click.command(name="fill")
@click.argument("input", type=click.Path(path_type=str))
@click.option("-o", "--output", required=True, type=click.Path(path_type=str), help="Output file: its kind from its extension (.dcm: RTSTRUCT or SEG, see --format; .nii.gz, .nii, .nrrd, .mha: a label map); another kind than the input's is written as convert does (a label image to or from DICOM needs --ct).")
@format_option
@axis_option
@method_option
@correspondence_option
@order_option
@labels_option
@every_option
@ct_option
@spacing_option
@roi_option
@holes_option
@overlap_option
@into_option
@replace_option
@click.option("--force", is_flag=True, help="Replace an existing output.")
@handle_errors
def command(input, output, fmt, axis, method, correspondence, order, labels, every, ct_dir, spacing, rois, holes,
            overlap, into, replace, force):
    """Fill the empty slices between drawn slices of INPUT and write OUTPUT.

    INPUT is a label image (NIfTI, NRRD, MHA/MHD), a DICOM RTSTRUCT or a DICOM SEG. The
    options are listed once, with the commands that take each, in docs/options.md.
    """
    from rotflow_cli.pipeline.dispatch import fill_any
    from rotflow_cli.pipeline.parallel import default_workers

    result = fill_any(
        input, output, axis=axis, method=method, correspondence=correspondence, order=int(order),
        labels=labels, ct_dir=ct_dir, rois=list(rois), force=force, holes=holes,
        every=every, spacing=spacing, fmt=fmt, overlap=overlap, into=into, replace=list(replace), workers=default_workers(),
    )
    click.echo(result.summary(), err=True)
    verbose = bool(click.get_current_context().find_root().params.get("verbose"))
    for line in result.details(verbose=verbose):
        click.echo(line, err=True)
