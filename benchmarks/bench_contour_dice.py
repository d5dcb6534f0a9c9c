"""Exact (shapely) against 0.5 mm raster Dice and volumes of RTSTRUCTs compared without a CT.

``qa compare A.dcm B.dcm`` without ``--ct`` scores Dice and volumes on the contours' exact
areas, plane by plane (:mod:`rotflow_cli.pipeline.qa.overlap`), and keeps the masks on the
contour grid (0.5 mm pixels) for the surface distances. This prints, per case, how far the
masks' Dice and volumes (what ``qa compare`` reported before) are from the exact ones:

* ``prostate``: the SlicerRT planning-system RTSTRUCT (tests/data) against a copy with every
  contour moved by (1.3, 0.7) mm, and against one with every contour shrunk by 1.5 mm
  (shapely ``buffer``);
* ``ts_ct``: the 31-label TotalSegmentator map converted to an RTSTRUCT on its CT (holes as
  contours of their own), against a copy with every contour moved by (0.25, 0.35) mm.

Usage (from the project root)::

    python benchmarks/bench_contour_dice.py [--data tests/data] [--out benchmarks/out/contour_dice]
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path

import numpy as np
import pydicom
import shapely

from rotflow_cli.geometry import metrics
from rotflow_cli.pipeline.qa import overlap
from rotflow_cli.pipeline.qa.compare import compare_files
from rotflow_cli.pipeline.rtstruct.convert import labels_to_rtstruct

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def edited(src: Path, dst: Path, edit) -> Path:
    """A copy of the RTSTRUCT ``src`` with each contour's (x, y) points replaced by ``edit(xy)``
    (None or fewer than 3 points: the contour is dropped)."""
    ds = copy.deepcopy(pydicom.dcmread(src))
    for rc in ds.ROIContourSequence:
        keep = []
        for item in rc.get("ContourSequence", []):
            pts = np.asarray(item.ContourData, float).reshape(-1, 3)
            xy = edit(pts[:, :2])
            if xy is None or len(xy) < 3:
                continue
            item.ContourData = [f"{v:.4f}" for v in np.column_stack([xy, np.full(len(xy), pts[0, 2])]).ravel()]
            item.NumberOfContourPoints = len(xy)
            keep.append(item)
        if "ContourSequence" in rc:
            rc.ContourSequence = keep
    ds.save_as(dst)
    return dst


def shrunk(mm: float):
    def edit(xy):
        g = shapely.Polygon(xy).buffer(-mm)
        parts = [p for p in shapely.get_parts(g) if isinstance(p, shapely.Polygon) and not p.is_empty]
        return np.asarray(max(parts, key=lambda p: p.area).exterior.coords)[:-1] if parts else None

    return edit


def measure(name: str, ref: Path, test: Path) -> dict:
    calls = {"s": 0.0}
    inner = {f: getattr(overlap, f) for f in ("rtstruct_regions", "plane_areas")}

    def timed(f):
        def call(*a, **k):
            t = time.perf_counter()
            try:
                return f(*a, **k)
            finally:
                calls["s"] += time.perf_counter() - t

        return call

    for n, f in inner.items():
        setattr(overlap, n, timed(f))
    try:
        t0 = time.perf_counter()
        cmp = compare_files(ref, test)
        wall = time.perf_counter() - t0
    finally:
        for n, f in inner.items():
            setattr(overlap, n, f)
    rows = []
    for s in cmp.structures:
        r, t = cmp.mask_pair(s.label)
        if not (s.volume_ref_ml or s.volume_test_ml):
            continue
        raster_dice = metrics.dice(r, t)
        vr = metrics.volume_ml(r, cmp.spacing)
        rows.append((s.name, s.dice, raster_dice, s.volume_ref_ml, vr))
    d = np.array([abs(a - b) for _, a, b, _, _ in rows])
    v = np.array([abs(b - a) / a for _, _, _, a, b in rows if a > 0])
    worst = rows[int(np.argmax(d))]
    return {"case": name, "rois": len(rows), "pixel": float(cmp.spacing[1]), "max_dd": float(d.max()),
            "mean_dd": float(d.mean()), "worst": f"{worst[0]}, {worst[3]:.2f} ml ({worst[1]:.4f} vs {worst[2]:.4f})",
            "max_dv": float(v.max()), "mean_dv": float(v.mean()), "wall": wall, "regions": calls["s"]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=ROOT / "tests" / "data")
    ap.add_argument("--out", type=Path, default=HERE / "out" / "contour_dice")
    args = ap.parse_args(argv)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    rs = args.data / "dicom" / "rtstruct" / "slicerrt_prostate_phantom_RS.dcm"
    ts = out / "ts_ct_rs.dcm"
    if not ts.exists():
        labels_to_rtstruct(args.data / "dicom" / "ts_ct_seg.nii.gz", args.data / "dicom" / "ts_ct_series", ts)
    cases = [
        ("prostate, moved (1.3, 0.7) mm", rs, edited(rs, out / "moved.dcm", lambda xy: xy + [1.3, 0.7])),
        ("prostate, shrunk 1.5 mm", rs, edited(rs, out / "shrunk.dcm", shrunk(1.5))),
        ("ts_ct, moved (0.25, 0.35) mm", ts, edited(ts, out / "ts_moved.dcm", lambda xy: xy + [0.25, 0.35])),
    ]
    print("| case | ROIs | pixel mm | max abs dDice | mean abs dDice | worst ROI (exact vs raster) "
          "| max rel dVolume | mean rel dVolume | compare s | of which polygons s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, a, b in cases:
        m = measure(name, a, b)
        print(f"| {m['case']} | {m['rois']} | {m['pixel']:.3f} | {m['max_dd']:.4f} | {m['mean_dd']:.4f} | {m['worst']} "
              f"| {100 * m['max_dv']:.2f} % | {100 * m['mean_dv']:.2f} % | {m['wall']:.1f} | {m['regions']:.2f} |")
        sys.stdout.flush()


if __name__ == "__main__":
    main()
