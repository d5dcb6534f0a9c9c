"""``rotflow fill`` of this tree against another tree of rotflow and ITK's MCI, alternately.

Whole processes on the speed reference case (``cases.ct_reference_case``, as
bench_speed.py): the other tree (``--base``, a folder holding a ``rotflow_cli`` package, e.g.
``git archive main rotflow_cli | tar -x -C /tmp/main``), this tree, this tree with one fill
process, ITK MCI. Wall time, CPU time (user + system of the process and its children) and
peak RSS per run; ratios of the medians to ITK's. Usage:

    python benchmarks/bench_speed_ab.py --base /tmp/main --repeats 5 --out benchmarks/out
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from bench_speed import run_process, write_case  # noqa: E402

ONE_PROCESS = (
    "import sys; import rotflow_cli.pipeline.parallel as p; p.default_workers = lambda: 1; "
    "from rotflow_cli.cli import main; sys.argv = ['rotflow'] + sys.argv[1:]; main()"
)


def run(cmd, env) -> tuple[float, float, float]:
    return run_process(cmd, env=env, cwd="/")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--base", type=Path, required=True, help="folder holding the other tree's rotflow_cli")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", type=Path, default=HERE / "out")
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    src = write_case(a.out / "ct_ref_200x12.nii.gz")
    fill = ["fill", str(src), "-o", str(a.out / "ab.nii.gz"), "--force", "--axis", "z"]
    here = dict(os.environ, PYTHONPATH=str(HERE.parent))
    cmds = {
        "base": ([sys.executable, "-m", "rotflow_cli", *fill], dict(os.environ, PYTHONPATH=str(a.base.resolve()))),
        "this tree": ([sys.executable, "-m", "rotflow_cli", *fill], here),
        "this tree, 1 process": ([sys.executable, "-c", ONE_PROCESS, *fill], here),
        "itk-mci": ([sys.executable, str(HERE / "itk_fill.py"), str(src), str(a.out / "ab_itk.nii.gz")], here),
    }
    res = {k: [] for k in cmds}
    for _ in range(a.repeats):
        for k, (cmd, env) in cmds.items():
            res[k].append(run(cmd, env))
    lines = ["| method | median wall s | runs | median CPU s | peak RSS MB |", "|---|---|---|---|---|"]
    med = {}
    for k, runs in res.items():
        med[k] = statistics.median(w for w, _, _ in runs)
        lines.append(f"| {k} | {med[k]:.2f} | {', '.join(f'{w:.2f}' for w, _, _ in runs)} | "
                     f"{statistics.median(c for _, c, _ in runs):.2f} | {max(m for _, _, m in runs):.0f} |")
    lines.append("")
    lines += [f"{k} / itk-mci: {med[k] / med['itk-mci']:.3f}" for k in cmds if k != "itk-mci"]
    text = "\n".join(lines)
    print(text)
    (a.out / "speed_ab.md").write_text(text + "\n")


if __name__ == "__main__":
    main()
