"""The RTSTRUCT adapter: a read RTSTRUCT's ROIs as a structure set (ROI Number, ROI Name,
ROI Display Color) and the ROIs a selection picks."""

from __future__ import annotations

from collections.abc import Sequence

from rotflow_cli.structures.model import Selection, Structure, StructureSet

__all__ = ["roi_set", "selected_rois"]


def roi_set(rs) -> StructureSet:
    """The ROIs of ``rs`` (:class:`~rotflow_cli.io.rtstruct.RTStructure`) in file order."""
    return StructureSet(
        [Structure(int(r.number), r.name, getattr(r, "color", None)) for r in rs.rois], kind="ROI", where=str(rs.path)
    )


def selected_rois(rs, labels=None, rois: Sequence[str] | str = ()) -> list[str] | None:
    """The names of the ROIs ``labels`` (ROI Numbers and names) and ``rois`` (names) select,
    or None for every ROI.

    Raises
    ------
    InputError
        An item no ROI matches (exit 3), named in the message.
    """
    sel = Selection.of(labels, rois)
    if sel.everything:
        return None
    return [s.name for s in roi_set(rs).select(sel)]

