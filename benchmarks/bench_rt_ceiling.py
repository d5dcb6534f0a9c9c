"""How far can an interpolation between the kept planes of an RTSTRUCT get? Ceilings, chosen
knowing the truth.

The cases of ``bench_rt_variants.py`` (TotalSegmentator's segmentation as an RTSTRUCT on its CT;
the SlicerRT phantom without one), every k-th plane of each ROI kept (and its last), exact
Dice on the dropped planes, mean per structure. Per dropped plane the candidates are:

* rotflow (rotational, order 3) and linear shape-based (``--method sdf --order 1``) at the
  plane's own t (the fills);
* each of the two at t' = 0.05, 0.10, ..., 0.95 (rotflow: one engine call per t', every gap
  filled at t' alone, so its area check sees t' only; shape-based: one call for all t');
* copies of the two kept neighbours;
* the truth's own jitter: the plane interpolated (shape-based, and rotflow order 1) from its
  two true neighbours in the full data, which no interpolation of the kept planes is given.

Printed: the fills, oracles per plane over families of candidates, one timing for all planes
(t moved towards or away from the nearer kept plane), oracles within |t' - t| <= w, rotflow
re-timed to an area (the truth's: an oracle; the linear blend of the kept planes'), per ROI,
and the planes that cost the mean most. Usage (from the project root)::

    python benchmarks/bench_rt_ceiling.py --k 3 5 [--cases ts_ct slicerrt] [--cache DIR]
"""

from __future__ import annotations

import argparse
import pickle
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from rt_scoring import sparsify  # noqa: E402

import rotflow_cli.pipeline.rtstruct.fill as rtfill  # noqa: E402
from rotflow_cli.geometry.correspondence import Correspondence  # noqa: E402
from rotflow_cli.geometry.interpolate import Method  # noqa: E402
from rotflow_cli.geometry.stack import Plane, interpolate_stack  # noqa: E402
from rotflow_cli.io.dicom_ct import read_ct_series  # noqa: E402
from rotflow_cli.io.rtstruct import read_rtstruct  # noqa: E402
from rotflow_cli.pipeline.rtstruct.convert import labels_to_rtstruct  # noqa: E402

TG = [round(0.05 * i, 2) for i in range(1, 20)]
ROT = dict(method=Method.ROTATIONAL, correspondence=Correspondence.SHIFT, order=3)
LIN = dict(method=Method.SDF, correspondence=Correspondence.DP, order=1)
ROT1 = dict(method=Method.ROTATIONAL, correspondence=Correspondence.SHIFT, order=1)


def _geoms(rs, frame):
    return {r.number: (r.name, rtfill.plane_geometries([(c.points, c.geometric_type) for c in r.contours], frame))
            for r in rs.rois}


def _fill(stack, targets, kw):
    gaps = interpolate_stack(stack, targets, step=rtfill.DEFAULT_STEP_MM, **kw)
    return [[rtfill.fill_geometry(f, step=rtfill.DEFAULT_STEP_MM) for f in fills] for fills in gaps]


def _inter(g, h):
    return 0.0 if g.is_empty or h.is_empty else g.intersection(h).area


def candidates(case, k, data, tmp):
    """ROI name -> one row per dropped plane: position, t, gap, true area, copy?, and per
    candidate (intersection with the truth, area)."""
    d = data / "dicom"
    if case == "ts_ct":
        full = tmp / "ts_full.dcm"
        if not full.exists():
            labels_to_rtstruct(d / "ts_ct_seg.nii.gz", d / "ts_ct_series", full)
        frame = rtfill.PlaneFrame.from_ct(read_ct_series(d / "ts_ct_series"))
    else:
        full = d / "rtstruct" / "slicerrt_prostate_phantom_RS.dcm"
        rs = read_rtstruct(full)
        frame = rtfill.infer_frame([c.points for r in rs.rois for c in r.contours if c.geometric_type == "CLOSED_PLANAR"],
                                   where=str(full))
    sparse = tmp / f"{case}_{k}.dcm"
    sparsify(full, sparse, k)
    truth, kept = _geoms(read_rtstruct(full), frame), _geoms(read_rtstruct(sparse), frame)
    out = {}
    for num, (name, tg) in truth.items():
        if num not in kept or not kept[num][1]:
            continue
        kp = kept[num][1]
        pos, tpos = sorted(kp), sorted(tg)
        dropped = [s for s in tpos if min(abs(s - p) for p in pos) > 0.05 and pos[0] < s < pos[-1]]
        if not dropped:
            continue
        gap_of = {s: int(np.searchsorted(pos, s)) - 1 for s in dropped}
        targets = [[s for s in dropped if gap_of[s] == g] for g in range(len(pos) - 1)]
        stack = [Plane(s, rtfill.geometry_to_regions(kp[s])) for s in pos]
        cand = {}
        for lab, kw in (("rot", ROT), ("lin", LIN)):
            f = _fill(stack, targets, kw)
            cand[f"{lab}@t"] = {s: f[g][j] for g, tt in enumerate(targets) for j, s in enumerate(tt)}
        on = [bool(tt) for tt in targets]
        f = _fill(stack, [[pos[g] + t * (pos[g + 1] - pos[g]) for t in TG] if on[g] else [] for g in range(len(on))], LIN)
        for i, t in enumerate(TG):
            cand[f"lin@{t}"] = {s: f[gap_of[s]][i] for s in dropped}
        for t in TG:
            f = _fill(stack, [[pos[g] + t * (pos[g + 1] - pos[g])] if on[g] else [] for g in range(len(on))], ROT)
            cand[f"rot@{t}"] = {s: f[gap_of[s]][0] for s in dropped}
        cand["copy0"] = {s: kp[pos[gap_of[s]]] for s in dropped}
        cand["copy1"] = {s: kp[pos[gap_of[s] + 1]] for s in dropped}
        for lab, kw in (("jit_lin", LIN), ("jit_rot1", ROT1)):
            cand[lab] = {}
            for s in dropped:
                i = tpos.index(s)
                if 0 < i < len(tpos) - 1:
                    a, b = tpos[i - 1], tpos[i + 1]
                    pair = [Plane(a, rtfill.geometry_to_regions(tg[a])), Plane(b, rtfill.geometry_to_regions(tg[b]))]
                    cand[lab][s] = _fill(pair, [[s]], kw)[0][0]
        rows = []
        for s in dropped:
            g, (p0, p1) = tg[s], (pos[gap_of[s]], pos[gap_of[s] + 1])
            copy = any(g.symmetric_difference(kp[p]).area <= 1e-6 * g.area for p in (p0, p1))
            rows.append(dict(s=s, t=(s - p0) / (p1 - p0), area=g.area, copy=copy,
                             cand={n: (_inter(g, c[s]), c[s].area) for n, c in cand.items() if s in c}))
        out[name] = rows
    return out


def _dice(r, n):
    i, a = r["cand"][n]
    return 2 * i / (r["area"] + a) if r["area"] + a else 1.0


def _pooled(rows, pick):
    inter = tot = 0.0
    for r in rows:
        i, a = pick(r)
        inter, tot = inter + i, tot + r["area"] + a
    return 2 * inter / tot if tot else 1.0


def _best(names):
    return lambda r: r["cand"][max((n for n in names if n in r["cand"]), key=lambda n: _dice(r, n))]


def _mean(out, pick, genuine=False):
    v = [_pooled([r for r in rows if not (genuine and r["copy"])], pick) for rows in out.values()
         if any(not (genuine and r["copy"]) for r in rows)]
    return float(np.mean(v))


def _at_grid(r, fam, t):
    return r["cand"][f"{fam}@{TG[int(np.argmin([abs(x - t) for x in TG]))]}"]


def _by_area(r, fam, target):
    names = [f"{fam}@{t}" for t in TG]
    return r["cand"][names[int(np.argmin([abs(r["cand"][n][1] - target) for n in names]))]]


def report(case, k, out):
    head = f"{case} k={k}"
    grid = {f: [f"{f}@t"] + [f"{f}@{t}" for t in TG] for f in ("rot", "lin")}
    fams = {
        "rotflow (the fill)": ["rot@t"], "linear shape-based (the peer)": ["lin@t"],
        "copy of the better kept neighbour": ["copy0", "copy1"],
        "oracle: rotflow, linear": ["rot@t", "lin@t"], "oracle: rotflow, linear, copies": ["rot@t", "lin@t", "copy0", "copy1"],
        "oracle: linear at any t'": grid["lin"], "oracle: rotflow at any t'": grid["rot"],
        "oracle: both at any t', copies": grid["rot"] + grid["lin"] + ["copy0", "copy1"],
        "truth's jitter: linear from the true neighbours": ["jit_lin"],
        "truth's jitter: rotflow o1 from the true neighbours": ["jit_rot1"],
        "truth's jitter: the better of the two": ["jit_lin", "jit_rot1"],
    }
    per_roi = {}
    for name, names in fams.items():
        sub = {roi: [r for r in rows if any(n in r["cand"] for n in names)] for roi, rows in out.items()}
        sub = {roi: rows for roi, rows in sub.items() if rows}
        per_roi[name] = {roi: _pooled(rows, _best(names)) for roi, rows in sub.items()}
        print(f"{head} {name:52s} {_mean(sub, _best(names)):.4f}  genuine planes {_mean(sub, _best(names), True):.4f}")
    lin = _mean(out, _best(["lin@t"]))
    print(f"{head} target: linear + 0.01 = {lin + 0.01:.4f}")
    for fam in ("rot", "lin"):
        for dt in (-0.15, -0.1, -0.05, 0.05, 0.1):
            def warp(r, dt=dt, fam=fam):
                t = r["t"]
                return _at_grid(r, fam, min(max(t + (dt if t < 0.5 else -dt if t > 0.5 else 0.0), 0.05), 0.95))
            way = "towards" if dt < 0 else "away from"
            print(f"{head} {fam} at t {way} the nearer kept plane by {abs(dt):.2f} (on the t' grid): {_mean(out, warp):.4f}")
        for w in (0.05, 0.1, 0.2):
            def near(r, w=w, fam=fam):
                return _best([f"{fam}@t"] + [f"{fam}@{t}" for t in TG if abs(t - r["t"]) <= w + 1e-9])(r)
            print(f"{head} {fam} oracle over |t' - t| <= {w}: {_mean(out, near):.4f}")
        def truth_area(r, fam=fam):
            return _by_area(r, fam, r["area"])
        def lin_area(r, fam=fam):
            a0, a1 = r["cand"]["copy0"][1], r["cand"]["copy1"][1]
            return _by_area(r, fam, (1 - r["t"]) * a0 + r["t"] * a1)
        print(f"{head} {fam} at the t' whose area is the truth's (oracle): {_mean(out, truth_area):.4f}")
        print(f"{head} {fam} at the t' whose area is the kept planes' linear blend: {_mean(out, lin_area):.4f}")
    ceil = per_roi["oracle: both at any t', copies"]
    print(f"{head} per ROI: rotflow, linear, ceiling (both at any t', copies), truth's jitter (linear, better), planes, copies")
    for roi in sorted(ceil, key=ceil.get):
        jl, jb = (per_roi[f].get(roi, float("nan")) for f in ("truth's jitter: linear from the true neighbours",
                                                               "truth's jitter: the better of the two"))
        print(f"   {roi:18s} {per_roi['rotflow (the fill)'][roi]:.3f} {per_roi['linear shape-based (the peer)'][roi]:.3f} "
              f"{ceil[roi]:.3f} {jl:.3f} {jb:.3f}  {len(out[roi])} {sum(r['copy'] for r in out[roi])}")
    names = grid["rot"] + grid["lin"] + ["copy0", "copy1"]
    cost = []
    for roi, rows in out.items():
        tot = sum(r["area"] + r["cand"]["rot@t"][1] for r in rows)
        for r in rows:
            c = (r["area"] + r["cand"]["rot@t"][1]) / tot / len(out) * (1 - _dice(r, "rot@t"))
            cost.append((c, roi, r))
    cost.sort(key=lambda x: -x[0])
    print(f"{head} planes that cost the mean per structure most (1 - Dice, weighted; all planes {sum(c for c, _, _ in cost):.4f}):")
    for c, roi, r in cost[:12]:
        best = max(names, key=lambda n: _dice(r, n))
        jit = _dice(r, "jit_lin") if "jit_lin" in r["cand"] else float("nan")
        print(f"   {roi:16s} z={r['s']:8.1f} t={r['t']:.2f} {r['area']:7.1f} mm2 {'copy' if r['copy'] else 'genuine'}: "
              f"cost {c:.4f}, rotflow {_dice(r, 'rot@t'):.3f}, linear {_dice(r, 'lin@t'):.3f}, best {_dice(r, best):.3f} "
              f"({best}), from the true neighbours {jit:.3f}")
    sys.stdout.flush()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--k", type=int, nargs="+", default=[3])
    ap.add_argument("--cases", nargs="+", default=["ts_ct", "slicerrt"])
    ap.add_argument("--data", type=Path, default=HERE.parent / "tests" / "data")
    ap.add_argument("--cache", type=Path, default=None, help="keep (and reuse) the candidates' areas here")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        for case in args.cases:
            for k in args.k:
                path = args.cache / f"rt_ceiling_{case}_{k}.pkl" if args.cache else None
                if path is not None and path.exists():
                    out = pickle.loads(path.read_bytes())
                else:
                    out = candidates(case, k, args.data, Path(tmp))
                    if path is not None:
                        path.parent.mkdir(parents=True, exist_ok=True)
                        path.write_bytes(pickle.dumps(out))
                report(case, k, out)


if __name__ == "__main__":
    main()
