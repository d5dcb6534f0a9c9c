"""SEG against NIfTI: the same jobs on the 31-label TotalSegmentator map of the real
512x512x20 CT series, each as its own ``rotflow`` process, runs alternating.

Jobs (the NIfTI job first, then the SEG job):

- fill: every 3rd slice of each label kept (the same data as a NIfTI on the CT grid and
  as a SEG made from it), filled; the SEG also with ``--ct``;
- convert to RTSTRUCT: the full label map / the full SEG -> RTSTRUCT through the CT;
- convert to the other format: label map -> SEG (``--format seg``) against label map ->
  RTSTRUCT, and SEG -> label map (no NIfTI counterpart: time only).

Prints the median wall time of each job and the SEG / NIfTI ratios. Usage:

    python benchmarks/bench_seg.py --repeats 5 --out benchmarks/out/seg
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from bench_speed import timed  # noqa: E402
from cases import sparsify  # noqa: E402

DATA = HERE.parent / "tests" / "data" / "dicom"


def prepare(out: Path) -> dict[str, Path]:
    from rotflow_cli.io.dicom_ct import align_to_ct, read_ct_series, write_volume_on_ct
    from rotflow_cli.io.images import read_label_image

    out.mkdir(parents=True, exist_ok=True)
    ct = read_ct_series(DATA / "ts_ct_series")
    img = read_label_image(DATA / "ts_ct_seg.nii.gz")
    vol = align_to_ct(img.array, img.affine, ct)
    thin, _ = sparsify(vol, 3)
    paths = {"full_nii": DATA / "ts_ct_seg.nii.gz", "thin_nii": out / "thin.nii.gz",
             "full_seg": out / "full.dcm", "thin_seg": out / "thin.dcm"}
    write_volume_on_ct(paths["thin_nii"], thin, ct, force=True)
    for src, dst in (("full_nii", "full_seg"), ("thin_nii", "thin_seg")):
        subprocess.run([rotflow(), "convert", str(paths[src]), "--ct", str(DATA / "ts_ct_series"),
                        "-o", str(paths[dst]), "--format", "seg", "--force"], check=True, capture_output=True)
    return paths


def rotflow() -> str:
    return shutil.which("rotflow") or str(Path(sys.executable).parent / "rotflow")


def jobs(p: dict[str, Path], out: Path) -> dict[str, list[str]]:
    r, ct = rotflow(), str(DATA / "ts_ct_series")
    return {
        "fill NIfTI": [r, "fill", str(p["thin_nii"]), "-o", str(out / "f.nii.gz"), "--force", "--axis", "z"],
        "fill SEG": [r, "fill", str(p["thin_seg"]), "-o", str(out / "f.dcm"), "--force"],
        "fill SEG --ct": [r, "fill", str(p["thin_seg"]), "-o", str(out / "fct.dcm"), "--force", "--ct", ct],
        "NIfTI -> RTSTRUCT": [r, "convert", str(p["full_nii"]), "--ct", ct, "-o", str(out / "rs1.dcm"), "--force"],
        "SEG -> RTSTRUCT": [r, "convert", str(p["full_seg"]), "--ct", ct, "-o", str(out / "rs2.dcm"), "--force"],
        "NIfTI -> SEG": [r, "convert", str(p["full_nii"]), "--ct", ct, "-o", str(out / "s.dcm"), "--force", "--format", "seg"],
        "SEG -> NIfTI": [r, "convert", str(p["full_seg"]), "-o", str(out / "back.nii.gz"), "--force"],
        "SEG -> NIfTI --ct": [r, "convert", str(p["full_seg"]), "--ct", ct, "-o", str(out / "back_ct.nii.gz"), "--force"],
    }


RATIOS = [("fill SEG", "fill NIfTI"), ("fill SEG --ct", "fill NIfTI"), ("SEG -> RTSTRUCT", "NIfTI -> RTSTRUCT"),
          ("NIfTI -> SEG", "NIfTI -> RTSTRUCT")]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", type=Path, default=HERE / "out" / "seg")
    args = ap.parse_args(argv)
    paths = prepare(args.out)
    cmds = jobs(paths, args.out)
    times = {k: [] for k in cmds}
    for _ in range(args.repeats):
        for k, cmd in cmds.items():  # alternate
            times[k].append(timed(cmd)[0])
    print("| job | median s | runs |\n|---|---|---|")
    for k, v in times.items():
        print(f"| {k} | {statistics.median(v):.2f} | {' '.join(f'{x:.2f}' for x in v)} |")
    print("\n| ratio | median of per-round ratios |\n|---|---|")
    for a, b in RATIOS:
        per = [x / y for x, y in zip(times[a], times[b])]
        print(f"| {a} / {b} | {statistics.median(per):.2f} ({min(per):.2f}-{max(per):.2f}) |")


if __name__ == "__main__":
    main()
