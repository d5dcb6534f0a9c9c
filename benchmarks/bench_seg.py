"""SEG against NIfTI: the same jobs on the 31-label TotalSegmentator map of the real
512x512x20 CT series, each as its own ``rotflow`` process, runs alternating.

Jobs (the NIfTI job first, then the SEG job):

- fill: every 3rd slice of each label kept (the same data as a NIfTI on the CT grid and
  as a SEG made from it), filled; the SEG also with ``--ct``;
- convert to RTSTRUCT: the full label map / the full SEG -> RTSTRUCT through the CT;
- convert to the other format: label map -> SEG (``--format seg``) against label map ->
  RTSTRUCT, and SEG -> label map (no NIfTI counterpart: time only);
- the SEG floor (``seg_floor.py``): highdicom alone importing, reading the thinned SEG and
  writing the fill's result on the CT, nothing of rotflow (the least a SEG fill can cost
  beyond the fill itself), as it comes and with the garbage collector off.

Prints the median wall and CPU (user + system) time of each job and the medians of the
per-round SEG / NIfTI ratios, of both (on a shared machine CPU time is the steadier one).
Usage:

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
from bench_speed import run_process  # noqa: E402
from cases import sparsify  # noqa: E402

DATA = HERE.parent / "tests" / "data" / "dicom"


def prepare(out: Path) -> dict[str, Path]:
    import numpy as np

    from rotflow_cli.io.dicom_ct import align_to_ct, read_ct_series, write_volume_on_ct
    from rotflow_cli.io.images import read_label_image
    from rotflow_cli.io.seg import place_on_ct, read_seg

    out.mkdir(parents=True, exist_ok=True)
    ct = read_ct_series(DATA / "ts_ct_series")
    img = read_label_image(DATA / "ts_ct_seg.nii.gz")
    vol = align_to_ct(img.array, img.affine, ct)
    thin, _ = sparsify(vol, 3)
    paths = {"full_nii": DATA / "ts_ct_seg.nii.gz", "thin_nii": out / "thin.nii.gz",
             "full_seg": out / "full.dcm", "thin_seg": out / "thin.dcm", "filled": out / "filled.npy"}
    write_volume_on_ct(paths["thin_nii"], thin, ct, force=True)
    for src, dst in (("full_nii", "full_seg"), ("thin_nii", "thin_seg")):
        subprocess.run([rotflow(), "convert", str(paths[src]), "--ct", str(DATA / "ts_ct_series"),
                        "-o", str(paths[dst]), "--format", "seg", "--force"], check=True, capture_output=True)
    # the fill's result on the CT grid (segment numbers), for the floor to write
    subprocess.run([rotflow(), "fill", str(paths["thin_seg"]), "--ct", str(DATA / "ts_ct_series"),
                    "-o", str(out / "filled.dcm"), "--force"], check=True, capture_output=True)
    np.save(paths["filled"], place_on_ct(read_seg(out / "filled.dcm"), ct).labels)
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
        "SEG floor (highdicom only)": [sys.executable, str(HERE / "seg_floor.py"), str(p["thin_seg"]), str(p["filled"]),
                                       ct, str(out / "floor.dcm")],
        "SEG floor, collector off": [sys.executable, str(HERE / "seg_floor.py"), str(p["thin_seg"]), str(p["filled"]),
                                     ct, str(out / "floor.dcm"), "--no-gc"],
    }


def timed(cmd) -> tuple[float, float]:
    """Wall and CPU (user + system) seconds of one process."""
    wall, cpu, _ = run_process(cmd)
    return wall, cpu


RATIOS = [("fill SEG", "fill NIfTI"), ("fill SEG --ct", "fill NIfTI"), ("SEG -> RTSTRUCT", "NIfTI -> RTSTRUCT"),
          ("NIfTI -> SEG", "NIfTI -> RTSTRUCT"), ("SEG floor (highdicom only)", "fill NIfTI"),
          ("SEG floor, collector off", "fill NIfTI")]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", type=Path, default=HERE / "out" / "seg")
    args = ap.parse_args(argv)
    paths = prepare(args.out)
    cmds = jobs(paths, args.out)
    wall, cpu = {k: [] for k in cmds}, {k: [] for k in cmds}
    for _ in range(args.repeats):
        for k, cmd in cmds.items():  # alternate
            w, c = timed(cmd)
            wall[k].append(w)
            cpu[k].append(c)
    print("| job | median wall s | median CPU s | wall runs |\n|---|---|---|---|")
    for k in cmds:
        print(f"| {k} | {statistics.median(wall[k]):.2f} | {statistics.median(cpu[k]):.2f} | "
              f"{' '.join(f'{x:.2f}' for x in wall[k])} |")
    print("\n| ratio | wall: median of per-round ratios (range) | CPU: the same |\n|---|---|---|")
    for a, b in RATIOS:
        cells = []
        for t in (wall, cpu):
            per = [x / y for x, y in zip(t[a], t[b])]
            cells.append(f"{statistics.median(per):.2f} ({min(per):.2f}-{max(per):.2f})")
        print(f"| {a} / {b} | {cells[0]} | {cells[1]} |")


if __name__ == "__main__":
    main()
