"""Fill a label image file: read, choose the axis, fill, write."""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

from rotflow_cli.errors import AxisError
from rotflow_cli.geometry.correspondence import Correspondence
from rotflow_cli.geometry.interpolate import Method
from rotflow_cli.io.atomic import check_output
from rotflow_cli.io.images import (
    AXIS_NAMES,
    check_label_header,
    check_write_suffix,
    read_label_image,
    write_label_image,
)
from rotflow_cli.io.labelnames import read_label_names, sidecar_path, write_label_names
from rotflow_cli.pipeline.axis import choose_axis, resolve_labels
from rotflow_cli.pipeline.fill import FillReport, fill_volume

__all__ = ["fill_image_file", "FillResult"]

log = logging.getLogger(__name__)


@dataclass
class FillResult:
    input: Path
    output: Path
    axis: str
    report: FillReport
    #: why nothing was filled, when nothing was (see :meth:`summary`)
    nothing: str = ""

    def summary(self) -> str:
        """One line for the user: what was filled, where; or why nothing was."""
        n = len([r for r in self.report.labels if r.filled_slices])
        if not self.report.filled_slices:
            return f"rotflow: {self.nothing or 'nothing was filled'} -> {self.output}"
        return (
            f"rotflow: filled {self.report.filled_slices} slices of {n} label(s) along "
            f"{self.axis} -> {self.output}"
        )


def _why_nothing(report: FillReport, axis: str, names: dict[int, str]) -> str:
    """Per label, why a fill along ``axis`` filled nothing (grouped by reason)."""
    reasons: dict[str, list[str]] = {}
    for r in report.labels:
        if r.drawn_slices < 2:
            why = "drawn on one slice"
        elif not r.gaps:
            why = "no empty slice inside the extent"
        else:
            why = "only slices drawn empty (--every) or taken by other labels between drawn slices"
        reasons.setdefault(why, []).append(f"{r.label}{' (' + names[r.label] + ')' if r.label in names else ''}")
    if not reasons:
        return f"nothing to fill along {axis}: the image has no labelled voxels; the output is an unchanged copy"
    parts = [f"{why}: label{'s' if len(labs) > 1 else ''} {', '.join(labs[:8])}{' ...' if len(labs) > 8 else ''}"
             for why, labs in reasons.items()]
    return f"nothing to fill along {axis} ({'; '.join(parts)}); the output is an unchanged copy"


def parse_axis(axis: str) -> int | None:
    """``"auto"`` -> None, ``"x"|"y"|"z"`` -> array axis."""
    a = str(axis).lower()
    if a == "auto":
        return None
    if a not in AXIS_NAMES:
        raise AxisError(f"--axis must be auto, x, y or z, not {axis!r}")
    return AXIS_NAMES[a]


def fill_image_file(
    input: Path | str,
    output: Path | str,
    *,
    axis: str = "auto",
    method: Method | str = Method.ROTATIONAL,
    correspondence: Correspondence | str = Correspondence.SHIFT,
    labels: list[int | str] | None = None,
    force: bool = False,
    workers: int | None = None,
    every: int | None = None,
) -> FillResult:
    """Fill the label image ``input`` and write it to ``output`` (format from extension).

    ``labels`` are label values or names of the ``INPUT.labels.json`` sidecar; each must
    be in the image. ``axis="auto"`` follows :func:`~rotflow_cli.pipeline.axis.choose_axis`.
    A fill that fills nothing writes an unchanged copy and says why in its summary.
    """
    input, output = Path(input), Path(output)
    check_label_header(input)  # the input first: a wrong input is named before the output
    check_output(output, [input], force=force)
    check_write_suffix(output)
    names = read_label_names(input)  # the sidecar's names go with the output
    side_in, side_out = sidecar_path(input), sidecar_path(output)
    same_sidecar = os.path.realpath(side_in) == os.path.realpath(side_out)  # a.nii.gz -> a.nii
    if not same_sidecar and (names or side_out.exists()):
        # replaced by the input's names, or removed when it has none: a sidecar left from
        # an earlier output would name this one's labels wrongly
        check_output(side_out, [side_in], force=force)
    img = read_label_image(input)
    labels = resolve_labels(labels, img.array, names, where=str(input))
    ax = parse_axis(axis)
    choice = None
    if ax is None:
        choice = choose_axis(img.array, img.spacing, labels)
        ax = choice.axis
    axis_names = {v: k for k, v in AXIS_NAMES.items()}
    filled, report = fill_volume(
        img.array, img.spacing, axis=ax, method=Method(method),
        correspondence=Correspondence(correspondence), labels=labels, workers=workers,
        inplace=True,  # the array is ours: read for this fill alone
        every=every,
    )
    write_label_image(output, filled, img, force=force)
    if not same_sidecar:
        if names:
            write_label_names(output, names)
        else:
            side_out.unlink(missing_ok=True)
    log.info("filled %d slices along %s", report.filled_slices, axis_names[ax])
    nothing = ""
    if not report.filled_slices:
        gapless = choice is not None and not choice.gaps[ax]
        nothing = choice.nothing_to_fill(img.spacing) if gapless else _why_nothing(report, axis_names[ax], names)
    return FillResult(input=input, output=output, axis=axis_names[ax], report=report, nothing=nothing)
