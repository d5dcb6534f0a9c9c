"""The DICOM SEG adapter: a read SEG's segments as a structure set and the segments a
selection picks.

A segment's number in the set is its label value: the value rotflow recorded when it made
the segment from a label map (``TrackingID 'label N'``), else its Segment Number, so that
``--labels 52`` means the same structure in a label image, the RTSTRUCT and the SEG
``rotflow convert`` makes of it. Its name is the Segment Label, its colour the Recommended
Display CIELab Value as RGB.
"""

from __future__ import annotations

from collections.abc import Sequence

from rotflow_cli.structures.model import Selection, Structure, StructureSet

__all__ = ["segment_set", "selected_segments"]


def _values(image) -> dict[int, int]:
    """Segment Number -> label value (the numbers themselves when the values repeat)."""
    values = {s.number: s.value for s in image.segments}
    if len(set(values.values())) != len(values):
        return {s.number: s.number for s in image.segments}
    return values


def segment_set(image) -> StructureSet:
    """The segments of ``image`` (:class:`~rotflow_cli.io.seg.SegImage`) in file order."""
    values = _values(image)
    return StructureSet(
        [Structure(values[s.number], s.label, getattr(s, "color", None)) for s in image.segments],
        kind="segment", where=str(image.path),
    )


def selected_segments(image, labels=None, rois: Sequence[str] | str = ()) -> list[int] | None:
    """The Segment Numbers of the segments ``labels`` (label values, see the module
    docstring, and Segment Labels) and ``rois`` (labels) select, or None for every segment.

    Raises
    ------
    InputError
        An item no segment matches (exit 3), named in the message.
    """
    sel = Selection.of(labels, rois)
    if sel.everything:
        return None
    by_value = {v: n for n, v in _values(image).items()}
    return [by_value[s.number] for s in segment_set(image).select(sel)]
