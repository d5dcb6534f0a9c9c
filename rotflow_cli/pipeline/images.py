"""Fill a label image: an array with its voxel size (:func:`fill_labels`), or a file
(:func:`fill_image_file`: read, fill the array, write).
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rotflow_cli.errors import AxisError, InputError, choice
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
from rotflow_cli.io.labelnames import (
    read_label_colors,
    read_label_names,
    sidecar_path,
    write_label_names,
)
from rotflow_cli.io.slicerseg import is_seg_nrrd
from rotflow_cli.pipeline.axis import choose_axis, resolve_labels
from rotflow_cli.pipeline.fill import FillReport, fill_volume

__all__ = ["fill_labels", "fill_image_file", "FillResult"]

log = logging.getLogger(__name__)


@dataclass
class FillResult:
    input: Path
    output: Path
    axis: str
    report: FillReport
    #: why nothing was filled, when nothing was (see :meth:`summary`)
    nothing: str = ""
    #: label value -> name (the sidecar's), for :meth:`details`
    names: dict = field(default_factory=dict)

    def details(self, *, verbose: bool = False) -> list[str]:
        """Per label: slices filled, or why none were (see :meth:`FillReport.structure_lines`)."""
        return self.report.structure_lines(self.names, verbose=verbose)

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
        why = r.why_none()
        if not r.gaps and r.drawn_empty:
            why += " (give --every K to say how it was drawn)"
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


def fill_labels(
    volume: np.ndarray,
    spacing: Sequence[float],
    *,
    axis: int | None = None,
    positions: Sequence[float] | None = None,
    method: Method | str = Method.ROTATIONAL,
    correspondence: Correspondence | str = Correspondence.SHIFT,
    labels: Sequence[int] | None = None,
    every: int | None = None,
    workers: int | None = None,
    inplace: bool = False,
    order: int = 3,
) -> tuple[np.ndarray, FillReport]:
    """Fill the empty slices between the drawn slices of a label volume held in memory.

    What ``rotflow fill`` does to a label image once it is read (the command calls this
    function): each label is filled on its own, between each pair of its drawn slices,
    by rotational flows (or shape-based interpolation); drawn voxels never change.

    Parameters
    ----------
    volume : ndarray of int or bool, shape (Z, Y, X)
        Label volume, 0 the background (a bool array is one structure). Any array axis
        can be the slice axis.
    spacing : sequence of 3 float
        Voxel size in mm along each array axis, in the array's axis order.
    axis : int, optional
        The array axis the structures were drawn along (0, 1 or 2). Default: as
        ``--axis auto`` (:func:`~rotflow_cli.pipeline.axis.choose_axis`): the axis whose
        spacing is 1.2 times the others, else the one with the most empty slices inside
        the labels' extents.
    positions : sequence of float, optional
        Position (mm) of every slice along ``axis``, for unevenly spaced slices; they
        must increase. Default ``index * spacing[axis]``.
    method : {"rotational", "sdf"}
        Rotational flows (default) or shape-based (signed distance) interpolation.
    correspondence : {"shift", "dp"}
        Contour point matching of the flows: equal arc length with the best cyclic shift
        (default), or dynamic programming.
    labels : sequence of int, optional
        Fill only these label values (``--labels``; each must be in ``volume``); the
        others are copied unchanged.
    every : int, optional
        The structures were drawn on every ``every``-th slice from each one's first
        (``--every``): an empty slice of that series was drawn empty, so the structure
        ends there instead of being bridged.
    workers : int, optional
        Processes filling labels in parallel (forked; the same result for any number;
        default 1).
    inplace : bool
        Fill ``volume`` itself rather than a copy.
    order : {3, 1}
        ``--order``: 3 fills through the whole drawn stack (each gap by the candidate
        that best predicted its drawn slices from their neighbours), 1 each gap from its
        two drawn slices alone.

    Returns
    -------
    filled : ndarray, same shape and dtype as ``volume``
    report : FillReport
        ``report.axis`` (the array axis filled along), ``report.labels`` (per label:
        drawn slices, filled slices, gaps), ``report.filled_slices``.

    Raises
    ------
    InputError
        A parameter is not valid (the message names it); :class:`AxisError` (an
        InputError) when ``axis`` is None and two axes have as many gaps.

    Examples
    --------
    A disc drawn on slices 0 and 4 (2 mm apart), filled on slices 1 to 3:

    >>> import numpy as np
    >>> from rotflow_cli import fill_labels
    >>> yy, xx = np.mgrid[:32, :32]
    >>> vol = np.zeros((5, 32, 32), np.uint8)
    >>> vol[0] = vol[4] = (yy - 16) ** 2 + (xx - 16) ** 2 <= 64
    >>> filled, report = fill_labels(vol, (2.0, 1.0, 1.0))
    >>> report.axis, report.filled_slices, bool((filled[2] == filled[0]).all())
    (0, 3, True)
    """
    array = np.asarray(volume)
    if array.ndim != 3:
        raise InputError(f"volume must be a 3-D array, not {array.ndim}-D")
    is_bool = array.dtype == bool
    if not (is_bool or np.issubdtype(array.dtype, np.integer)):
        raise InputError(f"volume must be an integer or bool array, not {array.dtype}")
    try:
        sp = [float(s) for s in spacing]
    except (TypeError, ValueError) as exc:
        raise InputError(f"spacing must be 3 numbers (mm), not {spacing!r}") from exc
    if len(sp) != 3 or not all(math.isfinite(s) and s > 0 for s in sp):
        raise InputError(f"spacing must be 3 positive numbers (mm per array axis), not {spacing!r}")
    if axis is not None and axis not in (0, 1, 2):
        raise AxisError(f"axis must be 0, 1, 2 or None, not {axis!r}")
    method = choice(Method, method, name="method")
    correspondence = choice(Correspondence, correspondence, name="correspondence")
    work = array.view(np.uint8) if is_bool else array
    if labels is not None:
        if isinstance(labels, (str, bytes)) or not all(isinstance(v, (int, np.integer)) and v >= 1 for v in labels):
            raise InputError(f"labels must be positive label values, not {labels!r}")
        labels = sorted({int(v) for v in labels})
    if axis is None:
        axis = choose_axis(work, sp, labels).axis
    filled, report = fill_volume(
        work, sp, axis=axis, method=method, correspondence=correspondence, labels=labels,
        positions=positions, workers=workers, inplace=inplace, every=every, order=order,
    )
    absent = sorted(set(labels or ()) - {r.label for r in report.labels})
    if absent:  # (the command refuses them before the fill, in resolve_labels)
        raise InputError(f"labels: {', '.join(map(str, absent))} not in the volume")
    return (filled.view(bool) if is_bool else filled), report


def fill_image_file(
    input: Path | str,
    output: Path | str,
    *,
    axis: str = "auto",
    method: Method | str = Method.ROTATIONAL,
    correspondence: Correspondence | str = Correspondence.SHIFT,
    labels: list[int | str] | str | None = None,
    force: bool = False,
    workers: int | None = None,
    every: int | None = None,
    order: int = 3,
    rois: list[str] | str = (),
) -> FillResult:
    """Fill the label image ``input`` and write it to ``output`` (format from extension).

    ``labels`` (and ``rois``, names) are label values or names of the ``INPUT.labels.json``
    sidecar (:class:`~rotflow_cli.structures.model.Selection`); each must be in the image. ``axis="auto"`` follows :func:`~rotflow_cli.pipeline.axis.choose_axis`.
    A fill that fills nothing writes an unchanged copy and says why in its summary.
    """
    input, output = Path(input), Path(output)
    check_label_header(input)  # the input first: a wrong input is named before the output
    check_output(output, [input], force=force)
    check_write_suffix(output)
    names = read_label_names(input)  # the sidecar's names (and colours) go with the output
    colors = read_label_colors(input)
    side_in, side_out = sidecar_path(input), sidecar_path(output)
    # a .seg.nrrd output holds its segments' names itself: no sidecar
    same_sidecar = os.path.realpath(side_in) == os.path.realpath(side_out) or is_seg_nrrd(output)
    if not same_sidecar and (names or side_out.exists()):
        # replaced by the input's names, or removed when it has none: a sidecar left from
        # an earlier output would name this one's labels wrongly
        check_output(side_out, [side_in], force=force)
    img = read_label_image(input)
    labels = resolve_labels(labels, img.array, names, where=str(input), rois=rois)
    ax = parse_axis(axis)
    auto = None
    if ax is None:
        auto = choose_axis(img.array, img.spacing, labels, img.affine)
        ax = auto.axis
    axis_names = {v: k for k, v in AXIS_NAMES.items()}
    filled, report = fill_labels(
        img.array, img.spacing, axis=ax, method=method, correspondence=correspondence,
        labels=labels, workers=workers,
        inplace=True,  # the array is ours: read for this fill alone
        every=every, order=order,
    )
    write_label_image(output, filled, img, force=force, names=names, colors=colors)
    if not same_sidecar:
        if names:
            write_label_names(output, names, colors)
        else:
            side_out.unlink(missing_ok=True)
    log.info("filled %d slices along %s", report.filled_slices, axis_names[ax])
    nothing = ""
    if not report.filled_slices:
        gapless = auto is not None and not auto.gaps[ax] and report.labels  # an empty image: says so
        nothing = auto.nothing_to_fill(img.spacing) if gapless else _why_nothing(report, axis_names[ax], names)
    return FillResult(input=input, output=output, axis=axis_names[ax], report=report, nothing=nothing,
                      names=names)
