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


#: In-plane pixel size (mm) of the grid contours are rasterised on without a CT, and the most
#: pixels a plane of it may have (the pixel size grows for larger contours).
CONTOUR_PIXEL_MM = 0.5
CONTOUR_PLANE_PIXELS = 1024 * 1024


def contour_grid(rs_list: Sequence, *, spacing: float | None = None, where: str = ""):
    """A voxel grid (:class:`~rotflow_cli.io.dicom_ct.SliceGeometry`) on the planes the
    contours of the RTSTRUCTs ``rs_list`` lie on, for QA without a CT.

    The planes are those ``rotflow fill`` infers without a CT: the contours' common normal,
    the drawn planes' positions at the largest step of which every gap between them is a
    multiple (:func:`~rotflow_cli.pipeline.rtfill.infer_plane_spacing`), or every
    ``spacing`` mm. In the plane: the contours' bounding box plus a margin, in pixels of
    :data:`CONTOUR_PIXEL_MM` (more when the box is large).

    Raises
    ------
    InputError
        No closed contour, contours not on parallel planes, or drawn planes that are not on
        one lattice of planes (pass ``spacing``).
    """
    import numpy as np

    from rotflow_cli.errors import InputError
    from rotflow_cli.io.dicom_ct import SliceGeometry
    from rotflow_cli.pipeline.rtfill import PLANE_MERGE_MM, infer_frame, infer_plane_spacing

    closed = [c.points for rs in rs_list for r in rs.rois for c in r.contours
              if c.geometric_type == "CLOSED_PLANAR" and len(c.points) >= 3]
    frame = infer_frame(closed, where=where)
    uvs, pos = zip(*(frame.to_plane(p) for p in closed))
    drawn = np.unique(np.round([float(np.mean(s)) for s in pos], 3))
    step = float(spacing) if spacing else (infer_plane_spacing(drawn) or 1.0)
    k = np.round((drawn - drawn[0]) / step)
    if np.any(np.abs(drawn - drawn[0] - k * step) > max(PLANE_MERGE_MM, 0.02 * step)):
        raise InputError(f"{where}: the drawn planes are not every {step:g} mm; pass --spacing MM (or --ct CT)")
    positions = drawn[0] + step * np.arange(int(k.max()) + 1)
    uv = np.concatenate(uvs)
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    pixel = max(CONTOUR_PIXEL_MM, float(np.sqrt(np.prod(hi - lo + 20.0) / CONTOUR_PLANE_PIXELS)))
    lo = lo - 10.0
    cols, rows = (np.ceil((hi + 10.0 - lo) / pixel).astype(int) + 1)
    origins = lo[0] * frame.u + lo[1] * frame.v + positions[:, None] * frame.n
    uid = next((rs.frame_of_reference_uid for rs in rs_list if rs.frame_of_reference_uid), "")
    return SliceGeometry(origins=origins, row_dir=frame.u, col_dir=frame.v, spacing=np.array([pixel, pixel]),
                         shape=(len(positions), int(rows), int(cols)), frame_of_reference_uid=uid,
                         instance_numbers=[None] * len(positions))
