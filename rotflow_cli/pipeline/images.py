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
    check_input_file,
    check_write_suffix,
    read_label_image,
    write_label_image,
)
from rotflow_cli.io.labelnames import read_label_names, sidecar_path, write_label_names
from rotflow_cli.pipeline.fill import FillReport, detect_axis, fill_volume

__all__ = ["fill_image_file", "FillResult"]

log = logging.getLogger(__name__)


@dataclass
class FillResult:
    input: Path
    output: Path
    axis: str
    report: FillReport

    def summary(self) -> str:
        """One line for the user: what was filled, where."""
        n = len([r for r in self.report.labels if r.filled_slices])
        return (
            f"rotflow: filled {self.report.filled_slices} slices of {n} label(s) along "
            f"{self.axis} -> {self.output}"
        )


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
    labels: list[int] | None = None,
    force: bool = False,
    workers: int | None = None,
    every: int | None = None,
) -> FillResult:
    """Fill the label image ``input`` and write it to ``output`` (format from extension)."""
    input, output = Path(input), Path(output)
    check_input_file(input)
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
    ax = parse_axis(axis)
    if ax is None:
        ax = detect_axis(img.array, labels)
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
    return FillResult(input=input, output=output, axis=axis_names[ax], report=report)
