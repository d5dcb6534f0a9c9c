"""PNG plots from a benchmark run: Dice against k per method, and the worst slices.

    python benchmarks/plots.py benchmarks/out/full/accuracy_rows.json --out benchmarks
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from cases import real_cases, sparsify, synthetic_cases  # noqa: E402
from peers import METHODS  # noqa: E402

from rotflow_cli.geometry.contours import extract_contours  # noqa: E402


def dice_vs_k(rows, out: Path):
    methods = list(dict.fromkeys(r["method"] for r in rows))
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, kind in zip(axes, ("synthetic", "real")):
        for m in methods:
            ks = sorted({r["k"] for r in rows if r["kind"] == kind})
            means = [np.mean([r["dice"] for r in rows if r["kind"] == kind and r["k"] == k and r["method"] == m]) for k in ks]
            ax.plot(ks, means, marker="o", label=m)
        ax.set_title(f"{kind} cases: mean Dice on dropped slices")
        ax.set_xlabel("k (every k-th slice drawn)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("mean Dice")
    axes[1].legend()
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def worst_slices(rows, data_dir: Path, out: Path, k: int = 5, min_area: int = 30):
    """For each method, its worst dropped slice (truth of at least ``min_area`` pixels),
    searched in the 3 structures where that method scored lowest, one row per kind."""
    methods = list(dict.fromkeys(r["method"] for r in rows))
    cases = {c[0]: c for c in synthetic_cases() + real_cases(data_dir)}
    kinds = ("synthetic", "real")
    fig, axes = plt.subplots(len(kinds), len(methods), figsize=(3.6 * len(methods), 8), squeeze=False)
    cache = {}
    for row, kind in enumerate(kinds):
        for col, m in enumerate(methods):
            ax = axes[row, col]
            sub = sorted((r for r in rows if r["method"] == m and r["k"] == k and r["kind"] == kind), key=lambda r: r["dice"])
            best = None
            for r in sub[:3]:
                name, _, arr, sp = cases[r["case"]]
                key = (name, m)
                if key not in cache:
                    sparse, dropped = sparsify(arr, k)
                    cache[key] = (METHODS[m](sparse, sp), dropped)
                filled, dropped = cache[key]
                lab = r["label"]
                for z in dropped[lab]:
                    a, b = arr[z] == lab, filled[z] == lab
                    if a.sum() < min_area:
                        continue
                    d = 2 * (a & b).sum() / max(a.sum() + b.sum(), 1)
                    if best is None or d < best[0]:
                        best = (d, name, lab, z, a, b)
            ax.set_xticks([])
            ax.set_yticks([])
            if best is None:
                continue
            d, name, lab, z, truth, got = best
            rr, cc = np.nonzero(truth | got)
            pad = 6
            r0, r1 = max(rr.min() - pad, 0), rr.max() + pad
            c0, c1 = max(cc.min() - pad, 0), cc.max() + pad
            ax.imshow(truth[r0:r1, c0:c1], cmap="Greys", alpha=0.35, interpolation="nearest")
            for c in extract_contours(truth[r0:r1, c0:c1]):
                ax.plot(c[:, 1], c[:, 0], "g-", lw=1.5)
            for c in extract_contours(got[r0:r1, c0:c1]):
                ax.plot(c[:, 1], c[:, 0], "r--", lw=1.5)
            ax.set_title(f"{m}\n{name[:30]}\nlabel {lab}, slice {z}, Dice {d:.2f}", fontsize=8)
    fig.suptitle(f"Worst dropped slice per method at k={k} (green: truth, red dashed: filled); top: synthetic, bottom: real")
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    fig.savefig(out, dpi=100)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("rows", type=Path)
    ap.add_argument("--out", type=Path, default=HERE)
    ap.add_argument("--data", type=Path, default=HERE.parent / "tests" / "data")
    a = ap.parse_args(argv)
    rows = json.loads(a.rows.read_text())
    dice_vs_k(rows, a.out / "dice_vs_k.png")
    worst_slices(rows, a.data, a.out / "worst_slices.png")


if __name__ == "__main__":
    main()
