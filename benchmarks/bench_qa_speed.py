"""Wall time and peak memory of ``qa compare`` and ``qa check`` beside the ``fill`` of the same
case, whole processes, alternating (issue 23's speed target: each at most 1.5x the fill).

The case: the real CT series of tests/data (``dicom/ts_ct_series``, 512x512x20) with an
RTSTRUCT converted from its segmentation (``--labels``: 4 ROIs by default, as issue 23's
512x512x134 case had; the project carries no 134-slice CT). Every 3rd plane of each ROI is
kept (and its last), rotflow fills it back; then ``qa compare FULL FILLED`` and
``qa check FULL`` run on the same CT. Usage (from the project root)::

    python benchmarks/bench_qa_speed.py --repeats 3 --out benchmarks/out [--labels 1,5,6,20]
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(ROOT))
from bench_speed import timed  # noqa: E402
from rt_scoring import sparsify  # noqa: E402


def build(out: Path, labels: str, data: Path, slices: int = 0) -> tuple[Path, Path, Path]:
    from rotflow_cli.pipeline.rtstruct.convert import labels_to_rtstruct
    from rotflow_cli.structures.model import Selection

    ct, seg = data / "dicom" / "ts_ct_series", data / "dicom" / "ts_ct_seg.nii.gz"
    if slices:  # the 512x512x134 case, as bench_convert_memory lays it out (labels 1-4)
        import bench_convert_memory

        bench_convert_memory.SLICES = slices
        ct, seg = bench_convert_memory.build_case(out / f"ct{slices}")
        labels = "1,2,3,4"
    full, sparse = out / "qa_full.dcm", out / "qa_sparse.dcm"
    labels_to_rtstruct(seg, ct, full, force=True, labels=Selection.of(labels, None))
    sparsify(full, sparse, 3)
    return ct, full, sparse


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=ROOT / "tests" / "data")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "out")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--labels", default="1,5,6,20", help="labels of ts_ct_seg made ROIs")
    ap.add_argument("--slices", type=int, default=0,
                    help="lay the 20-slice series out as this many slices (134: issue 23's case; the four "
                         "largest structures, as benchmarks/bench_convert_memory.py builds it)")
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    ct, full, sparse = build(a.out, a.labels, a.data, a.slices)
    rotflow = shutil.which("rotflow") or str(Path(sys.executable).parent / "rotflow")
    filled = a.out / "qa_filled.dcm"
    subprocess.run([rotflow, "fill", str(sparse), "--ct", str(ct), "-o", str(filled), "--force"], check=True,
                   capture_output=True)
    cmds = {
        "fill": [rotflow, "fill", str(sparse), "--ct", str(ct), "-o", str(filled), "--force"],
        "qa compare": [rotflow, "qa", "compare", str(full), str(filled), "--ct", str(ct)],
        "qa compare --drawn": [rotflow, "qa", "compare", str(full), str(filled), "--ct", str(ct), "--drawn", str(sparse)],
        "qa check": [rotflow, "qa", "check", str(full), "--ct", str(ct), "--fail-on", "warning"],
    }
    res: dict[str, list[tuple[float, float]]] = {k: [] for k in cmds}
    for _ in range(a.repeats):
        for name, cmd in cmds.items():
            if name == "qa check":  # exit 6 on findings is not a failure here
                import os
                import time

                t0 = time.perf_counter()
                p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                _, _, usage = os.wait4(p.pid, 0)
                res[name].append((time.perf_counter() - t0, usage.ru_maxrss / 1024.0))
            else:
                res[name].append(timed(cmd))
    fill_s = statistics.median(s for s, _ in res["fill"])
    print(f"case: {ct.name} (512x512x{a.slices or 20}) with ROIs of labels {a.slices and '1,2,3,4' or a.labels}; "
          "every 3rd plane kept; "
          f"median of {a.repeats} alternating runs")
    print("| command | wall s (median) | × fill | peak MB (max) |")
    print("|---|---|---|---|")
    for name, runs in res.items():
        s = statistics.median(x for x, _ in runs)
        mb = max(m for _, m in runs)
        print(f"| `rotflow {name}` | {s:.2f} | {s / fill_s:.2f} | {mb:.0f} |")


if __name__ == "__main__":
    main()
