"""``rotflow fill``: fill the empty slices of a label image, RTSTRUCT or SEG (thin; see
pipeline.dispatch)."""

from __future__ import annotations

import click

from rotflow_cli.commands.common import handle_errors, label_selection

__all__ = ["command"]


@click.command(name="fill")
@click.argument("input", type=click.Path(path_type=str))
@click.option("-o", "--output", required=True, type=click.Path(path_type=str), help="Output file; format from its extension.")
@click.option("--axis", default="auto", show_default=True, type=click.Choice(["auto", "x", "y", "z"], case_sensitive=False), help="Slice axis: the image's first (x), second (y) or third (z) voxel axis.")
@click.option("--method", default="rotational", show_default=True, type=click.Choice(["rotational", "sdf"]), help="rotational flows, or shape-based (signed distance) interpolation.")
@click.option("--correspondence", default="shift", show_default=True, type=click.Choice(["shift", "dp"]), help="Contour point matching: equal arc length with the best cyclic shift, or dynamic programming (non-uniform arc length).")
@click.option("--order", default="3", show_default=True, type=click.Choice(["3", "1"]), help="3: paths and shape-based blends through the whole drawn stack (cubic, C1 at drawn slices); 1: each gap from its two drawn slices alone.")
@click.option("--labels", default=None, help="Comma-separated labels to fill, values or names from the INPUT.labels.json sidecar, e.g. 'Liver,3' (default: all).")
@click.option("--every", type=click.IntRange(min=2), default=None, help="The structures were drawn on every K-th slice or plane (from each one's first); an empty one of that series was drawn empty, so the structure ends there instead of being bridged.")
@click.option("--ct", "ct_dir", default=None, type=click.Path(path_type=str), help="RTSTRUCT input: CT series folder whose slice positions to fill on.")
@click.option("--spacing", type=click.FloatRange(min=0, min_open=True), default=None, help="RTSTRUCT input without --ct: the plane spacing (mm) to fill on, when the drawn planes cannot tell it (every ROI drawn on every k-th plane).")
@click.option("--roi", "rois", multiple=True, help="RTSTRUCT input: fill only this ROI (repeatable).")
@click.option("--holes", default=None, type=click.Choice(["xor", "keyhole"]), help="RTSTRUCT input: write holes of new contours as contours of their own (xor, the default) or joined to the outer contour by a zero-width channel (keyhole, for readers that fill every contour).")
@click.option("--force", is_flag=True, help="Replace an existing output.")
@handle_errors
def command(input, output, axis, method, correspondence, order, labels, every, ct_dir, spacing, rois, holes, force):
    """Fill the empty slices between drawn slices of INPUT and write OUTPUT.

    INPUT is a label image (NIfTI, NRRD, MHA/MHD), a DICOM RTSTRUCT or a DICOM SEG.
    """
    from rotflow_cli.pipeline.dispatch import fill_any

    result = fill_any(
        input, output, axis=axis, method=method, correspondence=correspondence, order=int(order),
        labels=label_selection(labels), ct_dir=ct_dir, rois=list(rois), force=force, holes=holes,
        every=every, spacing=spacing,
    )
    click.echo(result.summary(), err=True)
