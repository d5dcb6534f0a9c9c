"""Write benchmarks/RESULTS.md from the latest accuracy rows and speed table.

    python benchmarks/write_results.py benchmarks/out/full/accuracy_rows.json benchmarks/out/speed.md
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from report import accuracy_table  # noqa: E402

PEERS = ("rotflow-sdf", "itk-mci")


def per_case_gaps(rows, method="rotflow"):
    """Per (kind, k): how many structures are more than the issue's margin below the best peer."""
    margin = {"synthetic": 0.005, "real": 0.02, "rearranged": 0.02}
    table = {}
    for r in rows:
        table.setdefault((r["kind"], r["k"], r["case"], r["label"]), {})[r["method"]] = r["dice"]
    out = ["| data | k | structures | below best of sdf/ITK by more than the margin | worst gap | where |", "|---|---|---|---|---|---|"]
    for kind in ("synthetic", "real", "rearranged"):
        for k in sorted({key[1] for key in table}):
            items = [(key, v) for key, v in table.items() if key[0] == kind and key[1] == k and method in v]
            if not items:
                continue
            gaps = [(max(v[p] for p in PEERS if p in v) - v[method], key) for key, v in items]
            bad = [g for g in gaps if g[0] > margin[kind]]
            where = {}
            for _, key in bad:
                where[key[2]] = where.get(key[2], 0) + 1
            worst = max(gaps)[0]
            out.append(
                f"| {kind} | {k} | {len(items)} | {len(bad)} (margin {margin[kind]}) | {worst:+.3f} | "
                + ", ".join(f"{c} ({n})" for c, n in sorted(where.items(), key=lambda x: -x[1])) + " |"
            )
    return "\n".join(out)


def machine():
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=HERE).stdout.strip()
    return (
        f"{platform.system()} {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"numpy {np.__version__}; commit {commit}"
    )


def main():
    rows = json.loads(Path(sys.argv[1]).read_text())
    speed = Path(sys.argv[2]).read_text() if len(sys.argv) > 2 and Path(sys.argv[2]).exists() else "(not run)"
    methods = list(dict.fromkeys(r["method"] for r in rows))
    text = f"""# Benchmark results

Machine: {machine()}. These machines are noisy (2 shared cores); quote ratios.

## Accuracy: leave-slices-out, dropped slices only

Command: `python benchmarks/bench_accuracy.py --k 2 3 5 8 --methods {' '.join(methods)} --out benchmarks/out/full`

Cases: the synthetic suite of `benchmarks/cases.py` (twisting ellipse, thin tube moving more than
its width, branching Y, drifting ring with a moving hole, three components one of which ends,
three touching labels) and every volume of `tests/data/volumes` (OpenKBP head-and-neck,
SlicerRT prostate phantom, TotalSegmentator CT and MR, multi-label). Every k-th slice of each
structure's extent is kept, and its last; Dice, HD95 and mean surface distance (MSD) are scored on
the dropped slices only (surface voxels on dropped slices against the other mask's whole surface).
Means are over structures (each label of each case is one structure). "worst gap" is the largest
amount by which the method falls below the best other method on one structure.

{accuracy_table(rows, methods)}

### Per structure, against the best peer (issue 2's criterion)

{per_case_gaps(rows)}

Plots: `dice_vs_k.png` (mean Dice against k per method), `worst_slices.png` (each method's worst
dropped slice at k = 5, synthetic and real).

## Speed and memory: whole processes, alternating

Command: `python benchmarks/bench_speed.py --repeats 3`

Reference case: 512x512x200 labels at 0.98x0.98x2.5 mm, 12 structures drawn on every 5th slice
(`cases.ct_reference_case`). Each method is its own process (start-up, read, fill, write);
`io-floor` reads and writes the same file with SimpleITK and nothing else.

{speed}
"""
    (HERE / "RESULTS.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
