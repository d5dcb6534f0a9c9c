"""Leave-slices-out accuracy on the structures whose regions merge or split within a gap.

A structure is in the subset at a given k when, with every k-th slice of its extent kept
(:func:`cases.sparsify`), some gap has a group of regions (:func:`match_regions`) with
regions on both sides that is not one-to-one (two rami on one drawn slice and the joined
arch on the next). Each such structure is filled alone, in its bounding box, by every
method; the dropped slices are scored (Dice over all of them, HD95, and Dice over the
dropped slices of its merge gaps alone). Usage (from the project root):

    python benchmarks/bench_merges.py --k 3 5 --methods rotflow rotflow-sdf itk-mci nearest

``--set NAME=VALUE`` sets a module attribute of rotflow_cli.geometry before the run
(``merge.FLOWS=False``), so designs can be measured in turn; ``--variant`` names extra
rotflow columns, each ``label:NAME=VALUE[,NAME=VALUE]``, run side by side in one run.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from cases import real_cases, sparsify, synthetic_cases  # noqa: E402
from peers import METHODS  # noqa: E402
from scoring import score  # noqa: E402

from rotflow_cli.geometry.interpolate import regions_mm  # noqa: E402
from rotflow_cli.geometry.topology import match_regions  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
MARGIN = 8


def merge_gaps(mask: np.ndarray, kept: np.ndarray, spacing) -> list[tuple[int, int]]:
    """The gaps ``(i, j)`` between kept slices of ``mask`` with a group that is not
    one-to-one and has regions on both sides."""
    regs = {int(i): regions_mm(mask[i], spacing[1:]) for i in kept}
    out = []
    for i, j in zip(kept[:-1], kept[1:]):
        if not regs[int(i)] or not regs[int(j)]:
            continue
        if any(g.first and g.second and not g.one_to_one for g in match_regions(regs[int(i)], regs[int(j)])):
            out.append((int(i), int(j)))
    return out


def subset(cases, ks):
    """``(name, label, k, crop, spacing, gaps, box)`` for every structure with a merge gap at
    k (``box``: the crop's place in the case's volume)."""
    out = []
    for name, _, arr, sp in cases:
        for lab in np.unique(arr)[1:]:
            m = arr == lab
            zs = np.flatnonzero(m.any(axis=(1, 2)))
            rs = np.flatnonzero(m.any(axis=(0, 2)))
            cs = np.flatnonzero(m.any(axis=(0, 1)))
            box = (slice(max(zs[0] - 1, 0), zs[-1] + 2),
                   slice(max(rs[0] - MARGIN, 0), rs[-1] + MARGIN + 1),
                   slice(max(cs[0] - MARGIN, 0), cs[-1] + MARGIN + 1))
            crop = m[box].astype(np.uint8)
            for k in ks:
                sparse, _ = sparsify(crop, k)
                kept = np.flatnonzero(sparse.any(axis=(1, 2)))
                gaps = merge_gaps(sparse > 0, kept, sp)
                if gaps:
                    out.append((name, int(lab), k, crop, sp, gaps, box))
    return out


def _setter(assignments):
    """Set ``module.ATTR=value`` pairs of rotflow_cli.geometry; return the old values."""
    old = []
    for a in assignments:
        lhs, value = a.split("=", 1)
        mod_name, attr = lhs.rsplit(".", 1)
        mod = importlib.import_module(f"rotflow_cli.geometry.{mod_name}")
        old.append(f"{lhs}={getattr(mod, attr)!r}")
        setattr(mod, attr, eval(value, {}, {}))  # noqa: S307 - benchmark switches
    return old


#: Peers whose code this work does not touch: their fills are kept in ``--cache`` between runs.
CACHED = {"rotflow-sdf", "rotflow-sdf3", "itk-mci", "nearest"}
#: Peers run once per case and k on the whole volume (as bench_accuracy.py runs them), not on
#: each structure alone: ITK MCI's process start (importing itk) is most of its time on a crop.
WHOLE = {"itk-mci"}


def _whole(meth, name, k, volumes, cache):
    hit = None if cache is None else cache / f"{name}_whole_{k}_{meth}.npy"
    if hit is not None and hit.exists():
        return np.load(hit)
    arr, sp = volumes[name]
    out = METHODS[meth](sparsify(arr, k)[0], sp)
    if hit is not None:
        np.save(hit, out)
    return out


def run(items, methods, variants, cache=None, volumes=None):
    rows = []
    for name, lab, k, crop, sp, gaps, box in items:
        sparse, dropped = sparsify(crop, k)
        dz = dropped[1]
        in_gap = np.array([z for z in dz if any(i < z < j for i, j in gaps)], dtype=int)
        cols = [(m, m, []) for m in methods] + [(v.split(":", 1)[0], "rotflow", v.split(":", 1)[1].split(","))
                                                 for v in variants]
        for col, meth, sets in cols:
            old = _setter(sets) if sets else []
            t0 = time.process_time()
            hit = None if cache is None or meth not in CACHED else cache / f"{name}_{lab}_{k}_{meth}.npy"
            try:
                if meth in WHOLE and volumes is not None:
                    out = (_whole(meth, name, k, volumes, cache)[box] == lab).astype(np.uint8)
                elif hit is not None and hit.exists():
                    out = np.load(hit)
                else:
                    out = METHODS[meth](sparse, sp)
                    if hit is not None:
                        np.save(hit, out)
            finally:
                if old:
                    _setter([o for o in old])
            secs = time.process_time() - t0
            ref, test = crop == 1, out == 1
            s = score(ref, test, dz, sp)
            inter = (ref[in_gap] & test[in_gap]).sum()
            tot = ref[in_gap].sum() + test[in_gap].sum()
            per_plane = [float(2 * (ref[z] & test[z]).sum() / max(ref[z].sum() + test[z].sum(), 1)) for z in in_gap]
            rows.append(dict(case=name, label=lab, k=k, method=col, seconds=secs, merge_gaps=len(gaps),
                             merge_dice=float(2 * inter / max(tot, 1)), merge_planes=per_plane, **s))
        line = "  ".join(f"{c} {r['dice']:.4f}/{r['merge_dice']:.3f}" for (c, _, _), r in zip(cols, rows[-len(cols):]))
        print(f"{name} {lab} k={k} ({len(gaps)} gaps): {line}", file=sys.stderr, flush=True)
    return rows


def table(rows, cols):
    lines = ["| k | structures | " + " | ".join(cols) + " |", "|---|---|" + "---|" * len(cols)]
    for k in sorted({r["k"] for r in rows}):
        for what in ("dice", "merge_dice"):
            sel = [r for r in rows if r["k"] == k]
            n = len({(r["case"], r["label"]) for r in sel})
            vals = [np.mean([r[what] for r in sel if r["method"] == c]) for c in cols]
            lines.append(f"| {k} {what} | {n} | " + " | ".join(f"{v:.4f}" for v in vals) + " |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--k", type=int, nargs="+", default=[3, 5])
    ap.add_argument("--methods", nargs="+", default=["rotflow", "rotflow-sdf", "itk-mci", "nearest"])
    ap.add_argument("--variant", nargs="*", default=[], help="label:module.ATTR=value[,...] rotflow columns")
    ap.add_argument("--set", nargs="*", default=[], help="module.ATTR=value for the whole run")
    ap.add_argument("--data", type=Path, default=ROOT / "tests" / "data")
    ap.add_argument("--synthetic", action="store_true", help="the synthetic suite too")
    ap.add_argument("--cases", nargs="+", default=None, help="only cases whose name contains one of these")
    ap.add_argument("--flip", action="store_true",
                    help="each volume upside down (name~flip): the other phase of the kept slices, merges read as splits")
    ap.add_argument("--out", type=Path, default=Path("/tmp/bench_merges"))
    ap.add_argument("--cache", type=Path, default=None, help="keep the peers' fills here (" + ", ".join(sorted(CACHED)) + ")")
    a = ap.parse_args(argv)
    _setter(a.set)
    cases = real_cases(a.data) + (synthetic_cases() if a.synthetic else [])
    if a.cases:
        cases = [c for c in cases if any(s in c[0] for s in a.cases)]
    if a.flip:
        cases = [(f"{n}~flip", kind, arr[::-1].copy(), sp) for n, kind, arr, sp in cases]
    items = subset(cases, a.k)
    print(f"{len(items)} structure x k with merges or splits", file=sys.stderr)
    if a.cache is not None:
        a.cache.mkdir(parents=True, exist_ok=True)
    rows = run(items, a.methods, a.variant, a.cache, {n: (arr, sp) for n, _, arr, sp in cases})
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "merge_rows.json").write_text(json.dumps(rows))
    cols = list(a.methods) + [v.split(":", 1)[0] for v in a.variant]
    print(table(rows, cols))


if __name__ == "__main__":
    main()
