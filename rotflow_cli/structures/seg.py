"""The DICOM SEG adapter: a read SEG's segments as a structure set (Segment Number, Segment
Label) and the segments a selection picks."""

from __future__ import annotations

from collections.abc import Sequence

from rotflow_cli.structures.model import Selection, Structure, StructureSet

__all__ = ["segment_set", "selected_segments"]


def segment_set(image) -> StructureSet:
    """The segments of ``image`` (:class:`~rotflow_cli.io.seg.SegImage`) in file order."""
    return StructureSet(
        [Structure(int(s.number), s.label, getattr(s, "color", None)) for s in image.segments],
        kind="segment", where=str(image.path),
    )


def selected_segments(image, labels=None, rois: Sequence[str] | str = ()) -> list[int] | None:
    """The numbers of the segments ``labels`` (numbers and Segment Labels) and ``rois``
    (labels) select, or None for every segment.

    Raises
    ------
    InputError
        An item no segment matches (exit 3), named in the message.
    """
    sel = Selection.of(labels, rois)
    if sel.everything:
        return None
    return [s.number for s in segment_set(image).select(sel)]
