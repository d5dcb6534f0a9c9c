"""DICOM-RT accuracy (issue 4): fill thinned RTSTRUCTs in contour space and score exactly.

Two cases, as the issue sets them:

* ``ts_ct`` - the 31-label segmentation of the CT series in ``tests/data/dicom`` converted
  to an RTSTRUCT, every k-th plane of each ROI kept (and its last), ``rotflow fill --ct``.
  The same segmentation and the same kept planes are also filled as a label image by every
  peer (ITK MorphologicalContourInterpolator, shape-based, nearest-slice copy), and two
  diagnostics are reported: how many dropped planes are exact copies of a kept neighbour
  (the segmentation was made on a coarser grid and resampled), the Dice on the other
  ("genuine") planes, and an oracle that picks, per plane and knowing the truth, the best of
  all candidates (an upper bound of any per-plane choice among them).
* ``slicerrt`` - the real planning-system RTSTRUCT, thinned the same way, filled without CT.

Usage (from the project root)::

    python benchmarks/bench_rtstruct.py --k 3 5 --out benchmarks/out/rtstruct [--write-results]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import SimpleITK as sitk

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from cases import sparsify as sparsify_labels  # noqa: E402
from peers import METHODS  # noqa: E402
from rt_scoring import dropped_plane_dice, sparsify  # noqa: E402

from rotflow_cli.pipeline.rtstruct.convert import labels_to_rtstruct  # noqa: E402
from rotflow_cli.pipeline.rtstruct.fill import fill_rtstruct_file  # noqa: E402

ROOT = HERE.parent
CONTOUR_METHODS = {  # name -> (method, correspondence, order) of fill_rtstruct_file
    "rotflow (contours, shift: the default)": ("rotational", "shift", 3),
    "rotflow (contours, --order 1)": ("rotational", "shift", 1),
    "rotflow (contours, dp)": ("rotational", "dp", 3),
    "rotflow-sdf (contours, --order 1: shape-based)": ("sdf", "dp", 1),
    "rotflow-sdf (contours, cubic)": ("sdf", "dp", 3),
}
LABEL_METHODS = ("rotflow", "rotflow-o1", "rotflow-sdf", "rotflow-sdf3", "itk-mci", "nearest")


def contour_rows(case, full, ct, k, tmp):
    sparse = tmp / f"{case}_k{k}_sparse.dcm"
    kept = sparsify(full, sparse, k)
    rows = []
    for name, (method, corr, order) in CONTOUR_METHODS.items():
        out = tmp / f"{case}_k{k}_{method}_{corr}_{order}.dcm"
        t0 = time.perf_counter()
        fill_rtstruct_file(sparse, out, ct_dir=ct, method=method, correspondence=corr, order=order)
        secs = time.perf_counter() - t0
        s = dropped_plane_dice(full, out, kept)
        rows.append(dict(
            case=case, k=k, method=name, structures=len(s["per_roi"]), planes=len(s["per_plane"]),
            mean_per_structure=float(np.mean(list(s["per_roi"].values()))),
            mean_per_plane=float(np.mean(s["per_plane"])), pooled=float(s["pooled"]), seconds=secs,
            genuine_mean_per_structure=float(np.mean(list(s["per_roi_genuine"].values()))),
            per_roi=s["per_roi"], per_roi_genuine=s["per_roi_genuine"],
        ))
    return rows


def _dice(a, b):
    tot = int(a.sum()) + int(b.sum())
    return 2 * int((a & b).sum()), tot


def label_rows(arr, sp, k):
    """The same segmentation and kept planes as label images: peers, copies, oracle."""
    sparse, dropped = sparsify_labels(arr, k)
    outs = {m: METHODS[m](sparse.copy(), sp) for m in LABEL_METHODS}
    acc = {m: {} for m in (*LABEL_METHODS, "oracle")}
    genuine = {m: {} for m in LABEL_METHODS}
    n_planes = n_copies = 0
    for lab, dz in dropped.items():
        if not dz.size:
            continue
        truth = arr == lab
        zs = np.flatnonzero(truth.any(axis=(1, 2)))
        kept = np.setdiff1d(np.arange(zs[0], zs[-1] + 1), dz)
        tot = {m: [0, 0] for m in acc}
        gen = {m: [0, 0] for m in genuine}
        for z in dz:
            lo, hi = kept[kept < z].max(), kept[kept > z].min()
            t = truth[z]
            cand = {m: outs[m][z] == lab for m in LABEL_METHODS}
            st = {m: _dice(t, v) for m, v in cand.items()}
            st["copy-below"], st["copy-above"] = _dice(t, truth[lo]), _dice(t, truth[hi])
            for m in LABEL_METHODS:
                tot[m][0] += st[m][0]
                tot[m][1] += st[m][1]
            best = max(st.values(), key=lambda s: s[0] / s[1] if s[1] else 1.0)
            tot["oracle"][0] += best[0]
            tot["oracle"][1] += best[1]
            n_planes += 1
            if np.array_equal(t, truth[lo]) or np.array_equal(t, truth[hi]):
                n_copies += 1
                continue
            for m in LABEL_METHODS:
                gen[m][0] += st[m][0]
                gen[m][1] += st[m][1]
        for m, (i, s) in tot.items():
            acc[m][lab] = i / s if s else 1.0
        for m, (i, s) in gen.items():
            if s:
                genuine[m][lab] = i / s
    rows = []
    for m in acc:
        rows.append(dict(
            case="ts_ct (label images)", k=k, method=m, structures=len(acc[m]), planes=n_planes,
            mean_per_structure=float(np.mean(list(acc[m].values()))),
            genuine_mean_per_structure=float(np.mean(list(genuine[m].values()))) if m in genuine else None,
            copies=n_copies, per_label={str(k): v for k, v in acc[m].items()},
            per_label_genuine={str(k): v for k, v in genuine.get(m, {}).items()},
        ))
    return rows


def markdown(rows, ks):
    out = [
        "## DICOM-RT: thinned RTSTRUCTs filled in contour space (issue 4)",
        "",
        f"Command: `python benchmarks/bench_rtstruct.py --k {' '.join(map(str, ks))} --write-results`",
        "",
        "Every k-th plane of each ROI kept (and its last); Dice on the dropped planes, exact (shapely",
        "areas of the XOR-combined contours). \"per structure\" is the mean over ROIs of each ROI's Dice",
        "over its dropped planes; \"per plane\" the mean over (ROI, plane); \"pooled\" one Dice over all.",
        "\"genuine planes\": mean per structure over the dropped planes whose full contours are not a",
        "copy of the nearest kept plane's (below the table: why the TotalSegmentator case has copies).",
        "",
        "| case | k | method | ROIs | planes | mean per structure | on genuine planes | mean per plane | pooled | seconds |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if "pooled" in r:
            out.append(
                f"| {r['case']} | {r['k']} | {r['method']} | {r['structures']} | {r['planes']} | "
                f"{r['mean_per_structure']:.3f} | {r['genuine_mean_per_structure']:.3f} | "
                f"{r['mean_per_plane']:.3f} | {r['pooled']:.3f} | {r['seconds']:.1f} |"
            )
    out += [
        "",
        "The same TotalSegmentator segmentation and kept planes as label images (voxel Dice on the",
        "dropped slices, mean per structure). \"copies\": dropped planes that are voxel-for-voxel equal",
        "to a kept neighbour (the segmentation was made on a coarser grid and resampled to the CT's",
        "2 mm planes; in-plane it is made of 3x3-voxel blocks). \"genuine planes\": the others only.",
        "\"oracle\": per plane, the best of all methods and of copying either kept neighbour, chosen",
        "knowing the truth - no method can know which plane is a copy.",
        "",
        "| k | method | structures | dropped planes | copies | mean per structure | on genuine planes |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if "copies" in r:
            g = "-" if r["genuine_mean_per_structure"] is None else f"{r['genuine_mean_per_structure']:.3f}"
            out.append(
                f"| {r['k']} | {r['method']} | {r['structures']} | {r['planes']} | {r['copies']} | "
                f"{r['mean_per_structure']:.3f} | {g} |"
            )
    out += ["", "Structures more than 0.02 below the best peer (ITK MCI, shape-based, a nearest-slice copy),",
            "label images, rotflow:", ""]
    for k in ks:
        by = {r["method"]: r for r in rows if "copies" in r and r["k"] == k}
        if "rotflow" not in by:
            continue
        for key, what in (("per_label", "all dropped planes"), ("per_label_genuine", "genuine planes")):
            mine = by["rotflow"][key]
            peers = [by[m][key] for m in ("itk-mci", "rotflow-sdf", "nearest") if m in by]
            worse = sorted(lab for lab, d in mine.items() if d < max(p.get(lab, 0.0) for p in peers) - 0.02)
            out.append(f"- k = {k}, {what}: {len(worse)} of {len(mine)}" + (f" (labels {', '.join(worse)})" if worse else ""))
    return "\n".join(out) + "\n"


def write_results(md: str) -> None:
    path = HERE / "RESULTS.md"
    text = path.read_text()
    head = "## DICOM-RT"
    if head in text:
        start = text.index(head)
        nxt = text.find("\n## ", start + 1)
        text = text[:start] + md + ("" if nxt < 0 else text[nxt:])
    else:
        text = text.rstrip("\n") + "\n\n" + md
    path.write_text(text)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--k", type=int, nargs="+", default=[3])
    ap.add_argument("--data", type=Path, default=ROOT / "tests" / "data")
    ap.add_argument("--out", type=Path, default=HERE / "out" / "rtstruct")
    ap.add_argument("--write-results", action="store_true", help="put the table into benchmarks/RESULTS.md")
    args = ap.parse_args(argv)
    d = args.data / "dicom"
    seg, ct = d / "ts_ct_seg.nii.gz", d / "ts_ct_series"
    slicer = d / "rtstruct" / "slicerrt_prostate_phantom_RS.dcm"
    args.out.mkdir(parents=True, exist_ok=True)
    img = sitk.ReadImage(str(seg))
    arr, sp = sitk.GetArrayFromImage(img), img.GetSpacing()[::-1]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        full = tmp / "ts_full.dcm"
        labels_to_rtstruct(seg, ct, full)
        for k in args.k:
            rows += contour_rows("ts_ct (--ct)", full, ct, k, tmp)
            rows += contour_rows("slicerrt (no CT)", slicer, None, k, tmp)
            rows += label_rows(arr, sp, k)
            print(f"k={k} done", file=sys.stderr, flush=True)
    rows.sort(key=lambda r: (r["case"], r["k"]))
    (args.out / "rtstruct_rows.json").write_text(json.dumps(rows, indent=1))
    md = markdown(rows, args.k)
    (args.out / "rtstruct.md").write_text(md)
    print(md)
    if args.write_results:
        write_results(md)


if __name__ == "__main__":
    main()
