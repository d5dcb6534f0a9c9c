"""RTSTRUCT fills side by side in one run, per ROI and per plane, with the per-plane oracle.

The cases of ``bench_rtstruct.py`` (the TotalSegmentator CT segmentation converted to an
RTSTRUCT and filled on its CT; the SlicerRT phantom without a CT), every k-th plane of each
ROI kept (and its last), exact Dice on the dropped planes. Each variant is
``NAME:METHOD:ORDER[:SETTINGS]``; SETTINGS are ``;``-separated ``module.ATTR=VALUE`` (a module
of ``rotflow_cli.geometry``, or a dotted path from ``rotflow_cli``) or ``kw.NAME=VALUE`` (a
keyword of ``interpolate_stack``, e.g. ``kw.check='gap'``), set for that variant only.
Prints the mean per structure and on genuine planes (not a copy of a kept neighbour); the
oracle picks, per plane (or per ROI) and knowing the truth, the best of all variants; ROIs
where the first two variants differ by more than 0.003 are listed with their worst planes.

Usage (from the project root)::

    python benchmarks/bench_rt_variants.py --k 3 5 --variant rotflow:rotational:3 sdf1:sdf:1 \\
        "chk:rotational:3:kw.check='gap'" "chain:rotational:3:stack.CHAIN_RATIO=None"
"""

from __future__ import annotations

import argparse
import importlib
import sys
import tempfile
from pathlib import Path

import numpy as np
import shapely

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from rt_scoring import sparsify  # noqa: E402

import rotflow_cli.pipeline.rtstruct.fill as rtfill  # noqa: E402
from rotflow_cli.geometry.interpolate import Method  # noqa: E402,F401  (for kw.candidates=...)
from rotflow_cli.io.rtstruct import read_rtstruct  # noqa: E402
from rotflow_cli.pipeline.rtstruct.convert import labels_to_rtstruct  # noqa: E402


def per_plane(full, filled, kept):
    """ROI name -> [(position, intersection, truth area, fill area, copy of a kept neighbour)]."""
    frame = rtfill.PlaneFrame.from_normal(np.array([0.0, 0.0, 1.0]))
    a, b = read_rtstruct(full), read_rtstruct(filled)
    out = {}
    for ra in a.rois:
        if ra.number not in kept:
            continue
        rb = next(r for r in b.rois if r.number == ra.number)
        ga = rtfill.plane_geometries([(c.points, c.geometric_type) for c in ra.contours], frame)
        gb = rtfill.plane_geometries([(c.points, c.geometric_type) for c in rb.contours], frame)
        kept_z = sorted(t for t in ga if round(t, 2) in kept[ra.number])
        rows = []
        for s, g in sorted(ga.items()):
            if round(s, 2) in kept[ra.number]:
                continue
            h = next((gb[t] for t in gb if abs(t - s) < 0.05), shapely.Polygon())
            near = [max((t for t in kept_z if t < s), default=None), min((t for t in kept_z if t > s), default=None)]
            copy = any(t is not None and g.symmetric_difference(ga[t]).area <= 1e-6 * g.area for t in near)
            rows.append((s, g.intersection(h).area, g.area, h.area, copy))
        out[ra.name] = rows
    return out


def settings(text):
    """Apply ``text``'s settings; return the undo list."""
    undo, kws = [], {}
    for kv in filter(None, text.split(";")):
        key, value = kv.split("=", 1)
        if key.startswith("kw."):
            kws[key[3:]] = eval(value)
            continue
        mod, attr = key.rsplit(".", 1)
        m = importlib.import_module(mod if mod.startswith("rotflow_cli") else f"rotflow_cli.geometry.{mod}")
        undo.append((m, attr, getattr(m, attr)))
        setattr(m, attr, eval(value))
    if kws:
        base = rtfill.interpolate_stack
        undo.append((rtfill, "interpolate_stack", base))
        rtfill.interpolate_stack = lambda *a, **kw: base(*a, **{**kw, **kws})
    return undo


def _dice(rows):
    tot = sum(r[2] + r[3] for r in rows)
    return 2 * sum(r[1] for r in rows) / tot if tot else 1.0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--k", type=int, nargs="+", default=[3])
    ap.add_argument("--cases", nargs="+", default=["ts_ct", "slicerrt"])
    ap.add_argument("--variant", nargs="+", default=["rotflow:rotational:3", "sdf1:sdf:1"])
    ap.add_argument("--data", type=Path, default=HERE.parent / "tests" / "data")
    args = ap.parse_args(argv)
    d = args.data / "dicom"
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        full_ts = tmp / "ts_full.dcm"
        labels_to_rtstruct(d / "ts_ct_seg.nii.gz", d / "ts_ct_series", full_ts)
        cases = {"ts_ct": (full_ts, d / "ts_ct_series"),
                 "slicerrt": (d / "rtstruct" / "slicerrt_prostate_phantom_RS.dcm", None)}
        for case in args.cases:
            full, ct = cases[case]
            for k in args.k:
                sparse = tmp / f"{case}_{k}.dcm"
                kept = sparsify(full, sparse, k)
                res = {}
                for v in args.variant:
                    name, method, order, *rest = v.split(":", 3)
                    undo = settings(rest[0] if rest else "")
                    out = tmp / f"{case}_{k}_{name}.dcm"
                    try:
                        rtfill.fill_rtstruct_file(sparse, out, ct_dir=ct, method=method, order=int(order),
                                                  correspondence="shift" if method == "rotational" else "dp")
                    finally:
                        for m, attr, val in reversed(undo):
                            setattr(m, attr, val)
                    res[name] = per_plane(full, out, kept)
                for name, pp in res.items():
                    roi = [_dice(rows) for rows in pp.values() if rows]
                    gen = [_dice([r for r in rows if not r[4]]) for rows in pp.values() if any(not r[4] for r in rows)]
                    print(f"{case} k={k} {name:28s} per structure {np.mean(roi):.4f}  genuine planes {np.mean(gen):.4f}")
                names = list(res)
                rois = [n for n, rows in res[names[0]].items() if rows]
                plane_oracle = [_dice([max((res[n][r][i] for n in names), key=lambda x: _dice([x]))
                                       for i in range(len(res[names[0]][r]))]) for r in rois]
                roi_oracle = [max(_dice(res[n][r]) for n in names) for r in rois]
                print(f"{case} k={k} oracle of {len(names)}: per plane {np.mean(plane_oracle):.4f}, per ROI {np.mean(roi_oracle):.4f}")
                if len(names) > 1:
                    a, b = names[:2]
                    for r in sorted(rois, key=lambda r: _dice(res[a][r]) - _dice(res[b][r])):
                        da, db = _dice(res[a][r]), _dice(res[b][r])
                        if abs(da - db) > 0.003:
                            print(f"   {r:16s} {a} {da:.3f} {b} {db:.3f} ({da - db:+.3f}), {len(res[a][r])} planes")
                sys.stdout.flush()


if __name__ == "__main__":
    main()
