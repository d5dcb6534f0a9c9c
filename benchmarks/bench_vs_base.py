"""Wall time of this checkout against another one (a base commit's worktree), alternately.

The jobs: ``bench_speed.py``'s rotflow fill of its reference case (512x512x200, 12 labels,
every 5th slice), and the RTSTRUCT fill, without a CT (the SlicerRT planning-system RTSTRUCT
kept on every 3rd plane) and with one (the 31-label TotalSegmentator map of the CT in
tests/data as an RTSTRUCT, every 3rd plane). Each job runs as its own process with each
checkout's ``rotflow`` on the same input files; rounds alternate base / this, so machine noise
hits both alike. Prints each job's runs (wall and CPU seconds) and the min and median of the per-round ratios
(this / base), and those of the fastest and the median runs. Run under ``flock /work/bench.lock`` on a shared machine:

    python benchmarks/bench_vs_base.py --base /path/to/base/worktree --rounds 3
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
from bench_speed import run_process, write_case  # noqa: E402
from rt_scoring import sparsify  # noqa: E402


def timed(cmd) -> tuple[float, float]:
    """Wall and CPU (user + system) seconds of one process."""
    wall, cpu, _ = run_process(cmd)
    return wall, cpu


def jobs(out: Path, data: Path) -> dict[str, list[str]]:
    """Job name -> rotflow arguments (after the executable), on inputs made once in ``out``."""
    from rotflow_cli.pipeline.rtstruct.convert import labels_to_rtstruct

    out.mkdir(parents=True, exist_ok=True)
    src = write_case(out / "ct_ref_200x12.nii.gz")
    thin = out / "prostate_thin.dcm"
    sparsify(data / "dicom" / "rtstruct" / "slicerrt_prostate_phantom_RS.dcm", thin, 3)
    ct = data / "dicom" / "ts_ct_series"
    ts = out / "ts_rs.dcm"
    if not ts.exists():
        labels_to_rtstruct(data / "dicom" / "ts_ct_seg.nii.gz", ct, ts)
    ts_thin = out / "ts_thin.dcm"
    sparsify(ts, ts_thin, 3)
    return {
        "bench_speed fill (200x12)": ["fill", str(src), "-o", str(out / "{who}_speed.nii.gz"), "--force", "--axis", "z"],
        "RTSTRUCT fill, no CT (prostate)": ["fill", str(thin), "-o", str(out / "{who}_prostate.dcm"), "--force"],
        "RTSTRUCT fill --ct (ts_ct, 31 ROIs)": ["fill", str(ts_thin), "--ct", str(ct), "-o", str(out / "{who}_ts.dcm"),
                                                "--force"],
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base", type=Path, required=True, help="the other worktree (with its own .venv)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--data", type=Path, default=ROOT / "tests" / "data")
    ap.add_argument("--out", type=Path, default=HERE / "out" / "vs_base")
    a = ap.parse_args(argv)
    exe = {"base": str(a.base / ".venv" / "bin" / "rotflow"), "this": str(ROOT / ".venv" / "bin" / "rotflow")}
    todo = jobs(a.out, a.data)
    runs = {(j, w): [] for j in todo for w in exe}
    for r in range(a.rounds):
        for j, args in todo.items():
            for w in ("base", "this") if r % 2 == 0 else ("this", "base"):  # alternate who goes first
                runs[j, w].append(timed([exe[w], *(x.format(who=w) for x in args)]))
    print(f"{a.rounds} rounds; ratios this / base: of the fastest runs, of the medians, and the median "
          "of the per-round ratios")
    print("| job | clock | base s (runs) | this s (runs) | min ratio | median ratio | per-round ratios (median) |")
    print("|---|---|---|---|---|---|---|")
    for j in todo:
        for c, clock in enumerate(("wall", "CPU")):
            b = [r[c] for r in runs[j, "base"]]
            t = [r[c] for r in runs[j, "this"]]
            ratios = [x / y for x, y in zip(t, b)]
            print(f"| {j} | {clock} | {' '.join(f'{x:.2f}' for x in b)} | {' '.join(f'{x:.2f}' for x in t)} | "
                  f"{min(t) / min(b):.3f} | {statistics.median(t) / statistics.median(b):.3f} | "
                  f"{' '.join(f'{x:.3f}' for x in ratios)} ({statistics.median(ratios):.3f}) |")


if __name__ == "__main__":
    main()
