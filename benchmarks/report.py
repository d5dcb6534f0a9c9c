"""Markdown tables from benchmark rows."""

from __future__ import annotations

import numpy as np


def _agg(rows, kind, k, method, key, fn):
    vals = [r[key] for r in rows if r["kind"] == kind and r["k"] == k and r["method"] == method]
    vals = [v for v in vals if np.isfinite(v)] if key != "dice" else vals
    return fn(vals) if vals else float("nan")


def accuracy_table(rows, methods):
    out = ["| data | k | method | mean Dice | min Dice | median HD95 mm | mean MSD mm | worst gap to best peer |", "|---|---|---|---|---|---|---|---|"]
    for kind in ("synthetic", "real", "rearranged"):
        for k in sorted({r["k"] for r in rows}):
            sub = [r for r in rows if r["kind"] == kind and r["k"] == k]
            if not sub:
                continue
            keyed = {}
            for r in sub:
                keyed.setdefault((r["case"], r["label"]), {})[r["method"]] = r["dice"]
            for m in methods:
                gaps = [max(v for mm, v in d.items() if mm != m and mm in methods) - d[m]
                        for d in keyed.values() if m in d and len(d) > 1]
                worst = max(gaps) if gaps else float("nan")
                n_inf = sum(1 for r in sub if r["method"] == m and not np.isfinite(r["hd95"]))
                out.append(
                    f"| {kind} | {k} | {m} | {_agg(rows, kind, k, m, 'dice', np.mean):.4f} | "
                    f"{_agg(rows, kind, k, m, 'dice', np.min):.4f} | "
                    f"{_agg(rows, kind, k, m, 'hd95', np.median):.2f}{'*' if n_inf else ''} | "
                    f"{_agg(rows, kind, k, m, 'msd', np.mean):.2f} | {worst:+.4f} |"
                )
    return "\n".join(out)
