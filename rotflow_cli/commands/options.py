"""The options shared by the ``rotflow`` commands, each defined once (docs/options.md lists
them with the commands that take each).

``--labels`` and ``--roi`` are passed to the library as given: the one
:class:`~rotflow_cli.structures.model.Selection` parses and resolves them, so a bad value is
the same error (exit 3) in every command and in the Python API.
"""

from __future__ import annotations

import click

__all__ = [
    "axis_option", "ct_option", "format_option", "into_option", "replace_option", "every_option", "holes_option", "labels_option", "method_option",
    "correspondence_option", "order_option", "overlap_option", "roi_option", "selection_options", "spacing_option",
]

def _joined(ctx, param, values):
    """``--labels A --labels B`` is ``--labels A,B`` (a repeated option kept only its last)."""
    return ",".join(values) if values else None


labels_option = click.option(
    "--labels", multiple=True, callback=_joined,
    help="Structures to use, comma-separated label numbers (ROI Numbers, Segment Numbers) or names "
         "(sidecar names, ROI Names, Segment Labels; any case), e.g. 'Liver,3'; repeatable "
         "(default: all).",
)
roi_option = click.option(
    "--roi", "rois", multiple=True, help="A structure to use, by name (repeatable; the same as a name in --labels).",
)


def selection_options(func):
    """``--labels`` and ``--roi``, in that order."""
    return labels_option(roi_option(func))


axis_option = click.option(
    "--axis", default="auto", show_default=True, type=click.Choice(["auto", "x", "y", "z"], case_sensitive=False),
    help="Slice axis of label images: auto (the acquisition axis, else the axis the structures are "
         "sparsely drawn along, else the axial planes), or the image's first (x), second (y) or third "
         "(z) voxel axis.",
)
every_option = click.option(
    "--every", type=click.IntRange(min=2), default=None,
    help="The structures were drawn on every K-th slice or plane (from each one's first); an empty one "
         "of that series was drawn empty, so the structure ends there instead of being bridged.",
)
method_option = click.option(
    "--method", default="rotational", show_default=True, type=click.Choice(["rotational", "sdf"]),
    help="rotational flows, or shape-based (signed distance) interpolation.",
)
correspondence_option = click.option(
    "--correspondence", default="shift", show_default=True, type=click.Choice(["shift", "dp"]),
    help="Contour point matching: equal arc length with the best cyclic shift, or dynamic programming "
         "(non-uniform arc length).",
)
order_option = click.option(
    "--order", default="3", show_default=True, type=click.Choice(["3", "1"]),
    help="3: paths and shape-based blends through the whole drawn stack (cubic, C1 at drawn slices); "
         "1: each gap from its two drawn slices alone.",
)
ct_option = click.option(
    "--ct", "ct_dir", default=None, type=click.Path(path_type=str),
    help="The CT series folder the contours and masks are on (RTSTRUCT inputs: the slice positions to "
         "fill on and the grid of masks).",
)
spacing_option = click.option(
    "--spacing", type=click.FloatRange(min=0, min_open=True), default=None,
    help="RTSTRUCT input without --ct: the plane spacing (mm), when the drawn planes cannot tell it "
         "(fill: every ROI drawn on every k-th plane; qa: planes not on one lattice).",
)
format_option = click.option(
    "--format", "fmt", default=None, type=click.Choice(["rtstruct", "seg"]),
    help="The kind of a .dcm output: rtstruct or seg (fill: default the input's kind, an RTSTRUCT for a "
         "label image; convert: the other kind than a DICOM input, an RTSTRUCT for a label image).",
)
into_option = click.option(
    "--into", default=None, type=click.Path(path_type=str),
    help="An RTSTRUCT: the output (an RTSTRUCT) holds its ROIs, unchanged, plus the new ones (same Frame "
         "of Reference; a name it has already is an error unless --replace names it).",
)
replace_option = click.option(
    "--replace", multiple=True, help="With --into: an ROI of that RTSTRUCT the new one of the same name replaces (repeatable).",
)
holes_option = click.option(
    "--holes", default=None, type=click.Choice(["xor", "keyhole"]),
    help="Contours written: holes as contours of their own (xor, the default) or joined to the outer "
         "contour by a zero-width channel (keyhole, for readers that fill every contour).",
)
overlap_option = click.option(
    "--overlap", default=None, type=click.Choice(["error", "smaller"]),
    help="An RTSTRUCT or SEG written as one label map: structures sharing voxels are an error (the "
         "default), or each shared voxel goes to the smaller structure.",
)
