"""Thin RTSTRUCTs and score filled ones: shared by ``bench_rtstruct.py`` and the DICOM tests.

Scoring is exact: the XOR-combined contours of each plane become shapely polygons and
Dice is computed from their areas (no rasterisation).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pydicom
import shapely

from rotflow_cli.io.rtstruct import read_rtstruct
from rotflow_cli.pipeline.rtstruct.fill import PlaneFrame, plane_geometries


def sparsify(src: Path, dst: Path, k: int = 3) -> dict[int, set[float]]:
    """Keep every k-th plane of each ROI (and its last one); return the kept z per ROI number."""
    ds = pydicom.dcmread(src)
    kept = {}
    for rc in ds.ROIContourSequence:
        cs = list(rc.get("ContourSequence", []))
        if not cs:
            continue
        zs = sorted({round(float(c.ContourData[2]), 2) for c in cs})
        keep = set(zs[::k]) | {zs[-1]}
        rc.ContourSequence = [c for c in cs if round(float(c.ContourData[2]), 2) in keep]
        kept[int(rc.ReferencedROINumber)] = keep
    ds.save_as(dst)
    return kept


def dropped_plane_dice(full: Path, filled: Path, kept: dict[int, set[float]]) -> dict:
    """Dice of the filled contours against the full ones on the dropped (axial) planes, exactly
    (shapely areas of the XOR-combined contours of each plane).

    Returns ``per_roi`` (Dice over all dropped planes of an ROI), ``per_plane`` (list),
    ``pooled`` (all ROIs and planes together), and ``per_roi_genuine``: Dice over the
    dropped planes that are not a copy of the nearest kept plane below or above (the same
    polygons: a segmentation resampled from a coarser grid repeats its planes).
    """
    frame = PlaneFrame.from_normal(np.array([0.0, 0.0, 1.0]))
    a, b = read_rtstruct(full), read_rtstruct(filled)
    per_plane, per_roi, per_roi_genuine = [], {}, {}
    inter_all = total_all = 0.0
    for ra in a.rois:
        if ra.number not in kept:
            continue
        rb = next(r for r in b.rois if r.number == ra.number)
        ga = plane_geometries([(c.points, c.geometric_type) for c in ra.contours], frame)
        gb = plane_geometries([(c.points, c.geometric_type) for c in rb.contours], frame)
        inter = total = g_inter = g_total = 0.0
        kept_z = sorted(t for t in ga if round(t, 2) in kept[ra.number])
        for s, g in ga.items():
            if round(s, 2) in kept[ra.number]:
                continue
            h = next((gb[t] for t in gb if abs(t - s) < 0.05), shapely.Polygon())
            i = g.intersection(h).area
            per_plane.append(2 * i / (g.area + h.area))
            inter += i
            total += g.area + h.area
            near = [max((t for t in kept_z if t < s), default=None), min((t for t in kept_z if t > s), default=None)]
            if not any(t is not None and g.symmetric_difference(ga[t]).area <= 1e-6 * g.area for t in near):
                g_inter += i
                g_total += g.area + h.area
        if total:
            per_roi[ra.name] = 2 * inter / total
        if g_total:
            per_roi_genuine[ra.name] = 2 * g_inter / g_total
        inter_all += inter
        total_all += total
    return {"per_roi": per_roi, "per_plane": per_plane, "pooled": 2 * inter_all / total_all,
            "per_roi_genuine": per_roi_genuine}
