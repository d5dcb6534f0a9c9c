"""Leave-slices-out accuracy of rotflow against its peers, in one run on the same data.

Keep every k-th slice of each structure's extent (and its last), fill with each method,
score the dropped slices only. Usage (from the project root):

    python benchmarks/bench_accuracy.py --k 3 5 --out benchmarks/out
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from cases import real_cases, rearranged_cases, sparsify, synthetic_cases  # noqa: E402
from peers import KNOWS_K, METHODS  # noqa: E402
from scoring import score  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def run(cases, ks, methods):
    rows = []
    for name, kind, arr, sp in cases:
        for k in ks:
            sparse, dropped = sparsify(arr, k)
            for meth in methods:
                t0 = time.perf_counter()
                out = METHODS[meth](sparse, sp, every=k) if meth in KNOWS_K else METHODS[meth](sparse, sp)
                secs = time.perf_counter() - t0
                for lab, dz in dropped.items():
                    s = score(arr == lab, out == lab, dz, sp)
                    if s is None:
                        continue
                    rows.append(dict(case=name, kind=kind, k=k, method=meth, label=lab, seconds=secs, **s))
            print(f"{name} k={k}: " + ", ".join(
                f"{m} {np.mean([r['dice'] for r in rows if r['case']==name and r['k']==k and r['method']==m]):.4f}"
                for m in methods), file=sys.stderr, flush=True)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--k", type=int, nargs="+", default=[3, 5])
    ap.add_argument("--methods", nargs="+", default=list(METHODS))
    ap.add_argument("--data", type=Path, default=ROOT / "tests" / "data")
    ap.add_argument("--only", choices=["synthetic", "real", "all"], default="all")
    ap.add_argument("--limit-openkbp", type=int, default=None)
    ap.add_argument("--cases", nargs="+", default=None, help="only cases whose name contains one of these")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "out")
    a = ap.parse_args(argv)
    cases = []
    if a.only in ("synthetic", "all"):
        cases += synthetic_cases()
    if a.only in ("real", "all"):
        cases += real_cases(a.data, limit_openkbp=a.limit_openkbp) + rearranged_cases(a.data)
    if a.cases:
        cases = [c for c in cases if any(s in c[0] for s in a.cases)]
    rows = run(cases, a.k, a.methods)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "accuracy_rows.json").write_text(json.dumps(rows))
    from report import accuracy_table

    print(accuracy_table(rows, a.methods))


if __name__ == "__main__":
    main()
