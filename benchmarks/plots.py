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


def worst_slices(rows, data_dir: Path, out: Path, k: int = 5):
    methods = list(dict.fromkeys(r["method"] for r in rows))
    cases = {c[0]: c for c in synthetic_cases() + real_cases(data_dir)}
    fig, axes = plt.subplots(1, len(methods), figsize=(4 * len(methods), 4.4))
    for ax, m in zip(np.atleast_1d(axes), methods):
        sub = [r for r in rows if r["method"] == m and r["k"] == k]
        worst = min(sub, key=lambda r: r["dice"])
        name, _, arr, sp = cases[worst["case"]]
        sparse, dropped = sparsify(arr, k)
        filled = METHODS[m](sparse, sp)
        lab = worst["label"]
        per = []
        for z in dropped[lab]:
            a, b = arr[z] == lab, filled[z] == lab
            per.append((2 * (a & b).sum() / max(a.sum() + b.sum(), 1), z))
        d, z = min(per)
        truth, got = arr[z] == lab, filled[z] == lab
        rows_, cols_ = np.nonzero(truth | got)
        pad = 6
        r0, r1 = max(rows_.min() - pad, 0), rows_.max() + pad
        c0, c1 = max(cols_.min() - pad, 0), cols_.max() + pad
        ax.imshow(truth[r0:r1, c0:c1], cmap="Greys", alpha=0.35, interpolation="nearest")
        for c in extract_contours(truth[r0:r1, c0:c1]):
            ax.plot(c[:, 1], c[:, 0], "g-", lw=1.5)
        for c in extract_contours(got[r0:r1, c0:c1]):
            ax.plot(c[:, 1], c[:, 0], "r--", lw=1.5)
        ax.set_title(f"{m}: {name[:28]}\nlabel {lab}, slice {z}, k={k}, Dice {d:.2f}", fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle("Worst dropped slice per method (green: truth, red dashed: filled)")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("rows", type=Path)
    ap.add_argument("--out", type=Path, default=HERE)
    ap.add_argument("--data", type=Path, default=HERE.parents[1] / "shared" / "data")
    a = ap.parse_args(argv)
    rows = json.loads(a.rows.read_text())
    dice_vs_k(rows, a.out / "dice_vs_k.png")
    worst_slices(rows, a.data, a.out / "worst_slices.png")


if __name__ == "__main__":
    main()
