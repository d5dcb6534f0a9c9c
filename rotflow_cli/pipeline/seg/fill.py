"""Fill a DICOM SEG: its segments as labels, through the label-image engine.

The SEG is read onto its voxel grid (or the CT's, with ``--ct``) as the label path's
``(slice, row, col)`` volume, slices along the frames' normal; segments that do not
overlap are filled together as one label map (:func:`~rotflow_cli.pipeline.fill.fill_volume`,
exactly as a label image), overlapping ones each on its own. The result is a new SEG
of the same study and Frame of Reference with the same segments, those that were
filled marked as such (rotflow as their first algorithm, MANUAL -> SEMIAUTOMATIC).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rotflow_cli.errors import OutputError
from rotflow_cli.geometry.correspondence import Correspondence
from rotflow_cli.geometry.interpolate import Method
from rotflow_cli.io.atomic import check_output
from rotflow_cli.io.dicom_ct import read_ct_series
from rotflow_cli.io.seg import filled_segment, place_on_ct, read_seg, write_seg
from rotflow_cli.pipeline.fill import FillReport, LabelReport, fill_volume
from rotflow_cli.structures.seg import selected_segments

__all__ = ["SegFillResult", "fill_seg_file", "read_seg_grid"]

log = logging.getLogger(__name__)


@dataclass
class SegFillResult:
    input: Path
    output: Path
    report: FillReport
    #: segment number -> Segment Label, for :meth:`details`
    names: dict = field(default_factory=dict)

    def details(self, *, verbose: bool = False) -> list[str]:
        """Per segment: frames filled, or why none were."""
        return self.report.structure_lines(self.names, verbose=verbose, unit="frame", kind="segment")

    def summary(self) -> str:
        n = len([r for r in self.report.labels if r.filled_slices])
        return (
            f"rotflow: filled {self.report.filled_slices} frames of {n} segment(s) along the "
            f"frames' normal -> {self.output}"
        )


def seg_memory_bytes(shape, segments: int, overlap: bool, *, doing: str = "read") -> int:
    """Memory a SEG of ``segments`` on a grid of ``shape`` takes to ``doing``: read, 2 bytes a
    voxel (segment numbers), or 2 a voxel and segment when its segments may overlap (a mask
    each, and highdicom's bytes they come from); a fill adds what a label image's adds
    (:data:`~rotflow_cli.io.images.FILL_MEMORY_FACTOR` - 1 copies of a 2-byte volume and a
    byte a voxel), a conversion 4 bytes a voxel (the output's label map and its copies).

    Examples
    --------
    >>> seg_memory_bytes((10, 100, 100), 3, False, doing="fill") == 4 * 2 * 10**5 + 10**5
    True
    >>> seg_memory_bytes((10, 100, 100), 3, True, doing="convert") == (2 * 3 + 4) * 10**5
    True
    """
    from rotflow_cli.io.images import FILL_MEMORY_FACTOR

    voxels = int(np.prod(shape, dtype=object))
    held = 2 * voxels * (segments if overlap else 1)
    if doing == "fill":
        return held + (FILL_MEMORY_FACTOR - 1) * 2 * voxels + voxels
    if doing == "convert":
        return held + 4 * voxels
    return held


def _seg_budget(path: Path, doing: str, planes: int | None = None):
    """The memory limit's check of :func:`~rotflow_cli.io.seg.read_seg` for ``doing`` (on a
    grid of ``planes`` slices when given: the CT's)."""
    from rotflow_cli.io.memory import require

    def budget(shape, segments, overlap):
        shape = (planes, *shape[1:]) if planes is not None else tuple(shape)
        require(seg_memory_bytes(shape, segments, overlap, doing=doing),
                f"{path}: {segments} segment(s) on the {'x'.join(map(str, shape))} grid", doing=doing)

    return budget


def read_seg_grid(path: Path | str, ct_dir: Path | str | None = None, *, doing: str = "read"):
    """The SEG at ``path`` on its own grid, or on the CT series ``ct_dir``: ``(image, ct)``.
    Each grid is checked against the memory limit (:func:`seg_memory_bytes` to ``doing``)
    before its voxels are made."""
    image = read_seg(path, budget=_seg_budget(Path(path), doing))
    ct = None
    if ct_dir is not None:
        ct = read_ct_series(ct_dir)
        if ct.shape[0] > image.shape[0]:
            _seg_budget(Path(path), doing, ct.shape[0])(image.shape, len(image.segments), image.stack is not None)
        image = place_on_ct(image, ct)
    return image, ct


def fill_seg_file(
    input: Path | str,
    output: Path | str,
    *,
    ct_dir: Path | str | None = None,
    method: Method | str = Method.ROTATIONAL,
    correspondence: Correspondence | str = Correspondence.SHIFT,
    labels: list[int | str] | str | None = None,
    force: bool = False,
    every: int | None = None,
    workers: int | None = None,
    order: int = 3,
    rois: list[str] | str = (),
) -> SegFillResult:
    """``rotflow fill SEG.dcm -o OUT.dcm [--ct CT]``: read, fill each segment, write a new SEG.

    ``labels`` (and ``rois``) select segments to fill by number or Segment Label
    (:class:`~rotflow_cli.structures.model.Selection`; the others are copied unchanged).
    """
    input, output = Path(input), Path(output)
    check_output(output, [input], force=force)
    if output.suffix.lower() != ".dcm":
        raise OutputError(f"{output}: a SEG input is filled into a DICOM SEG: give an output ending in .dcm")
    image, ct = read_seg_grid(input, ct_dir, doing="fill")
    numbers = [s.number for s in image.segments]
    labels = selected_segments(image, labels, rois)
    spacing = image.spacing
    positions = ct.positions if ct is not None else None
    options = dict(
        axis=0, method=Method(method), correspondence=Correspondence(correspondence),
        positions=positions, workers=workers, inplace=True, every=every, order=order,
    )
    if image.labels is not None:
        filled, report = fill_volume(image.labels, spacing, labels=labels, **options)
        out = {"labels": filled}
    else:  # overlapping segments: each is a label image of its own
        report = FillReport(axis=0)
        stack = image.stack
        for i, n in enumerate(numbers):
            if labels and n not in labels:
                continue
            layer, rep = fill_volume(stack[i].view(np.uint8), spacing, **options)
            stack[i] = layer.view(bool)
            report.conflicts += rep.conflicts
            report.labels.extend(LabelReport(n, r.drawn_slices, r.filled_slices, r.gaps) for r in rep.labels)
        out = {"stack": stack}
    filled_numbers = {r.label for r in report.labels if r.filled_slices}
    params = {"method": Method(method).value, "correspondence": Correspondence(correspondence).value}
    if every:
        params["every"] = str(every)
    segments = [filled_segment(s, parameters=params) if s.number in filled_numbers else s for s in image.segments]
    write_seg(
        output, segments=segments, ct=ct, like=None if ct is not None else image, affine=image.affine,
        description=f"rotflow fill of {input.name}", force=force, inputs=[input], **out,
    )
    log.info("filled %d frames", report.filled_slices)
    return SegFillResult(input=input, output=output, report=report,
                         names={sg.number: sg.label for sg in image.segments})
