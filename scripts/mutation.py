"""Mutation testing of rotflow's core with mutmut: one module at a time, each with the fast
test files that exercise it. Slow (minutes per module), so not part of CI.

Usage, from the project root after ``.venv/bin/pip install -e '.[mutation]'``::

    .venv/bin/python scripts/mutation.py                      # every module below
    .venv/bin/python scripts/mutation.py geometry/flows.py    # one of them

Each module is mutated in a scratch copy of the project (``$TMPDIR/rotflow-mutation/<module>``;
mutmut writes its ``mutants/`` folder there, never into the work tree), with a
``[tool.mutmut]`` section made for it: only that module is mutated and only its test files
run. A run that was stopped resumes where it was (mutmut keeps each mutant's result);
``--fresh`` starts over from the current sources. mutmut itself runs, for each
mutant, only the tests that reach the mutated function. Results go to
``benchmarks/out/mutation/<module>.txt`` (one line per mutant, with the diff of every
survivor) and a summary line per module is printed; equivalent survivors are listed with
their reasons in ``benchmarks/RESULTS.md`` (Mutation testing).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: Module (under rotflow_cli/) -> the fast tests that exercise it (files or test ids).
GEO = "tests/test_geometry_units.py::"
MODULES: dict[str, list[str]] = {
    "geometry/flows.py": [
        "tests/test_flows_properties.py",
        GEO + "test_similar_ellipses_interpolate_to_a_rotated_scaled_ellipse",
        GEO + "test_thin_tube_moving_more_than_its_width",
        "tests/test_doctests.py::test_doctests[rotflow_cli.geometry.flows]",
    ],
    "geometry/correspondence.py": [
        "tests/test_correspondence_units.py",
        GEO + "test_resample_closed_equal_steps",
        GEO + "test_dp_path_is_a_least_cost_monotone_path",
        GEO + "test_correspondence_recovers_rotation",
        GEO + "test_correspondence_finds_a_known_nonzero_shift",
        GEO + "test_similar_ellipses_interpolate_to_a_rotated_scaled_ellipse",
        "tests/test_doctests.py::test_doctests[rotflow_cli.geometry.correspondence]",
    ],
    # The rest of geometry/ (issue 15, sixth session): each with the fast test files that
    # import it or the engines built on it (a few seconds each).
    "geometry/topology.py": [
        "tests/test_geometry_units.py",
        "tests/test_stack.py",
        "tests/test_fuzz.py",
        "tests/test_topology_units.py",
    ],
    "geometry/raster.py": [
        "tests/test_geometry_units.py",
        "tests/test_stack.py",
        "tests/test_fill_pipeline.py",
        "tests/test_raster_units.py",
    ],
    "geometry/voxels.py": ["tests/test_metrics.py", "tests/test_surfels.py", "tests/test_voxels_units.py"],
    "geometry/selfcheck.py": ["tests/test_stack.py", "tests/test_fill_pipeline.py", "tests/test_selfcheck_units.py"],
    "geometry/contours.py": [
        "tests/test_geometry_units.py",
        "tests/test_stack.py",
        "tests/test_correspondence_units.py",
        "tests/test_qa_check.py",
        "tests/test_contours_units.py",
    ],
    "geometry/interpolate.py": [
        "tests/test_geometry_units.py",
        "tests/test_stack.py",
        "tests/test_fuzz.py",
        "tests/test_fill_pipeline.py",
        "tests/test_interpolate_units.py",
    ],
    "geometry/stack.py": [
        "tests/test_stack.py",
        "tests/test_stack_blend_units.py",
        "tests/test_stack_grid_units.py",
        "tests/test_stack_engine_units.py",
        "tests/test_geometry_units.py",
        "tests/test_fuzz.py",
        "tests/test_fill_pipeline.py",
        "tests/test_stack_curved_units.py",
    ],
    "geometry/planes.py": [
        "tests/test_stack_grid_units.py",
        "tests/test_stack_engine_units.py",
        "tests/test_stack.py",
        "tests/test_fill_pipeline.py",
    ],
    "geometry/tangents.py": ["tests/test_stack_curved_units.py", "tests/test_stack.py", "tests/test_stack_grid_units.py"],
    "geometry/metrics.py": ["tests/test_metrics.py", "tests/test_surfels.py", "tests/test_qa_compare.py", "tests/test_metrics_units.py"],
    "geometry/surfels.py": ["tests/test_surfels.py", "tests/test_metrics.py", "tests/test_surfels_units.py"],
    "io/dicom_ct.py": [
        "tests/test_dicom_ct_units.py",
        "tests/test_dicom_ct_reader_units.py",
        "tests/test_dicom_io.py",
        "tests/test_doctests.py::test_doctests[rotflow_cli.io.dicom_ct]",
    ],
    "io/rtstruct.py": ["tests/test_rtstruct_units.py", "tests/test_dicom_io.py", "tests/test_dicom_convert.py"],
    # test_batch.py as a whole takes minutes (real subprocesses, signals, Dask): its fast
    # resume tests only, with the unit tests of the state functions.
    "pipeline/batch/state.py": [
        "tests/test_batch_state.py",
        "tests/test_batch.py::test_existing_output_without_record_is_kept",
        "tests/test_batch.py::test_leftover_temp_files_are_removed_not_taken_for_outputs",
        "tests/test_batch.py::test_holes_does_not_redo_label_image_cases",
    ],
}

#: Lines left out of a module's run (mutmut's do_not_mutate_patterns; a pattern on a ``def``
#: line does not leave out the function's body).
SKIP: dict[str, list[str]] = {}


def _config(module: str, tests: list[str]) -> str:
    def lst(items):
        return "[" + ", ".join(f'"{i}"' for i in items) + "]"

    # The text of error and log messages is not mutated (a reworded message is not a bug;
    # which error is raised, and when, is).
    skip = [r"raise \w+Error\(", r"log\.(debug|info|warning)\(", *SKIP.get(module, [])]

    return (
        "\n[tool.mutmut]\n"
        'source_paths = ["rotflow_cli"]\n'
        f'only_mutate = ["rotflow_cli/{module}"]\n'
        f"pytest_add_cli_args_test_selection = {lst(tests)}\n"
        'pytest_add_cli_args = ["-p", "no:warnings", "-p", "no:cacheprovider", "-p", "no:xdist"]\n'
        'also_copy = ["benchmarks", "sample_data"]\n'
        "do_not_mutate_patterns = [" + ", ".join(f"'{p}'" for p in skip) + "]\n"
    )


def run_module(module: str, out_dir: Path, *, fresh: bool = False, children: int = 1) -> dict[str, int]:
    tests = MODULES[module]
    work = Path(tempfile.gettempdir()) / "rotflow-mutation" / re.sub(r"[/.]", "_", module)
    if fresh and work.exists():
        shutil.rmtree(work)
    if not work.exists():
        work.mkdir(parents=True)
        for name in ("rotflow_cli", "tests", "benchmarks", "sample_data"):
            shutil.copytree(ROOT / name, work / name, ignore=shutil.ignore_patterns("__pycache__", "out"))
        text = (ROOT / "pyproject.toml").read_text()
        (work / "pyproject.toml").write_text(text + _config(module, tests))
    mutmut = [sys.executable, "-m", "mutmut"]
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")
    t0 = time.perf_counter()
    run = subprocess.run([*mutmut, "run", "--max-children", str(children)], cwd=work, env=env, capture_output=True, text=True)
    secs = time.perf_counter() - t0
    res = subprocess.run([*mutmut, "results", "--all", "true"], cwd=work, env=env, capture_output=True, text=True)
    lines = [ln.strip() for ln in res.stdout.splitlines() if ": " in ln]
    statuses = [ln.rsplit(": ", 1)[1] for ln in lines]
    report = [f"# {module}: mutmut run over {', '.join(tests)} ({secs:.0f} s)", ""] + lines + [""]
    for ln in lines:
        name, status = ln.rsplit(": ", 1)
        if status not in ("killed", "timeout", "not checked"):  # a stopped run: only the mutants run
            show = subprocess.run([*mutmut, "show", name], cwd=work, env=env, capture_output=True, text=True)
            report.append(show.stdout)
    if run.returncode != 0 or not lines:
        report.append("mutmut run failed:\n" + run.stdout[-3000:] + run.stderr[-3000:])
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / (re.sub(r"[/.]", "_", module) + ".txt")).write_text("\n".join(report))
    counts = {s: statuses.count(s) for s in sorted(set(statuses))}
    counts["seconds"] = round(secs)
    return counts


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("modules", nargs="*", default=list(MODULES), choices=list(MODULES), metavar="MODULE")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "out" / "mutation")
    ap.add_argument("--fresh", action="store_true", help="start over instead of resuming a stopped run")
    ap.add_argument("--children", type=int, default=1, help="mutants run at once (mutmut --max-children)")
    a = ap.parse_args(argv)
    for module in a.modules:
        counts = run_module(module, a.out, fresh=a.fresh, children=a.children)
        total = sum(v for k, v in counts.items() if k != "seconds")
        killed = counts.get("killed", 0) + counts.get("timeout", 0)
        score = 100.0 * killed / total if total else float("nan")
        print(f"{module}: {killed}/{total} killed ({score:.1f} %), {counts}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
