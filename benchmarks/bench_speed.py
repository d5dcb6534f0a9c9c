"""Whole-process wall time and peak memory of rotflow against ITK's MCI, alternately.

The reference case: a CT-sized 512x512x200 label volume at 0.98x0.98x2.5 mm with 12
structures drawn on every 5th slice (made deterministically by ``cases.ct_reference_case``).
Each method runs as its own process (start-up, reading, filling, writing); runs alternate
between methods so that machine noise hits all of them alike. Usage:

    python benchmarks/bench_speed.py --repeats 3 --out benchmarks/out
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

import SimpleITK as sitk

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from cases import ct_reference_case  # noqa: E402


def write_case(path: Path, n_slices=200, n_labels=12):
    vol, sp = ct_reference_case(n_slices=n_slices, n_labels=n_labels)
    img = sitk.GetImageFromArray(vol)
    img.SetSpacing(sp[::-1])
    sitk.WriteImage(img, str(path), useCompression=True)
    return path


def run_process(cmd, *, env=None, cwd=None) -> tuple[float, float, float]:
    """Wall seconds, CPU seconds (user + system) and peak RSS (MB) of one process; its
    failure raises with the end of its stderr."""
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, env=env, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(f"{cmd} failed: {p.stderr.read().decode()[-500:]}")
    return wall, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024.0


def timed(cmd) -> tuple[float, float]:
    """Wall seconds and peak RSS (MB) of one process."""
    wall, _, rss = run_process(cmd)
    return wall, rss


def commands(src: Path, out_dir: Path):
    rotflow = shutil.which("rotflow") or str(Path(sys.executable).parent / "rotflow")
    return {
        "rotflow": [rotflow, "fill", str(src), "-o", str(out_dir / "rotflow.nii.gz"), "--force", "--axis", "z"],
        "itk-mci": [sys.executable, str(HERE / "itk_fill.py"), str(src), str(out_dir / "itk.nii.gz")],
        "io-floor": [sys.executable, str(HERE / "io_floor.py"), str(src), str(out_dir / "io.nii.gz")],
    }


def measure(src, out_dir, repeats, methods):
    cmds = commands(src, out_dir)
    res = {m: [] for m in methods}
    for _ in range(repeats):
        for m in methods:  # alternate
            res[m].append(timed(cmds[m]))
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, default=HERE / "out")
    ap.add_argument("--skip-scaling", action="store_true")
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    src = write_case(a.out / "ct_ref_200x12.nii.gz")
    res = measure(src, a.out, a.repeats, ["rotflow", "itk-mci", "io-floor"])
    lines = ["| method | median wall s | runs | peak RSS MB |", "|---|---|---|---|"]
    med = {}
    for m, runs in res.items():
        med[m] = statistics.median(s for s, _ in runs)
        lines.append(f"| {m} | {med[m]:.2f} | {', '.join(f'{s:.2f}' for s, _ in runs)} | {max(r for _, r in runs):.0f} |")
    lines.append("")
    lines.append(f"rotflow / itk-mci wall-time ratio (medians): {med['rotflow'] / med['itk-mci']:.3f}")
    lines.append(f"rotflow / io-floor: {med['rotflow'] / med['io-floor']:.2f}")
    if not a.skip_scaling:
        lines += ["", "| slices | labels | rotflow median wall s |", "|---|---|---|"]
        for n_slices, n_labels in [(100, 12), (200, 12), (400, 12), (200, 6), (200, 24)]:
            f = write_case(a.out / f"ct_{n_slices}x{n_labels}.nii.gz", n_slices, n_labels)
            cmd = commands(f, a.out)["rotflow"]
            secs = statistics.median(timed(cmd)[0] for _ in range(a.repeats))
            lines.append(f"| {n_slices} | {n_labels} | {secs:.2f} |")
    text = "\n".join(lines)
    print(text)
    (a.out / "speed.md").write_text(text + "\n")


if __name__ == "__main__":
    main()
