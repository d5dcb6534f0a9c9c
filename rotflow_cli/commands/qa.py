"""``rotflow qa``: compare two segmentations, or check one for drawing errors."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import click

from rotflow_cli.commands.common import handle_errors
from rotflow_cli.commands.options import axis_option, selection_options, spacing_option
from rotflow_cli.errors import ExitCode, OutputError
from rotflow_cli.io.atomic import atomic_path, check_output

_AXES = {"x": 2, "y": 1, "z": 0}
#: ``qa check``'s --axis: auto judges a complete segmentation on its axial planes (docs/qa.md)
_check_axis = click.option(
    "--axis", default="auto", show_default=True, type=click.Choice(["auto", "x", "y", "z"], case_sensitive=False),
    help="Slice axis of a label image: auto (the acquisition axis, one spacing >= 1.2x the others; else "
         "the axis the structures are sparsely drawn along, a quarter of the steps between their "
         "slices skipping slices; else the voxel axis closest to the patient's superior-inferior "
         "axis, the axial planes), or the image's first (x), second (y) or third (z) voxel axis.",
)


#: ``--json -`` and ``--csv -`` write to standard output, as ``/dev/stdout`` does.
_STDOUT_NAMES = ("-", "/dev/stdout", "/dev/fd/1")


def _to_stdout(path: Path | None) -> bool:
    return path is not None and str(path) in _STDOUT_NAMES


def _stream(path: Path) -> bool:
    """A character device or pipe (``/dev/null``, ``/dev/stderr``, a FIFO): written as it is,
    not through a temporary file renamed into place."""
    import stat

    try:
        return not stat.S_ISREG(path.stat().st_mode) and not path.is_dir()
    except OSError:
        return False


def _check_inputs(files: list[Path | None], ct: Path | None = None) -> None:
    """Inputs before outputs: a missing input is named before any output is judged."""
    from rotflow_cli.errors import InputError

    for p in files:
        if p is not None and not Path(p).exists():
            raise InputError(f"{p}: no such file")
    if ct is not None and not Path(ct).exists():
        raise InputError(f"{ct}: --ct: the CT (series folder or image) does not exist")


def _prepare_outputs(outputs: list[Path | None], inputs: list[Path], force: bool) -> None:
    """Refuse bad output paths before any work is done (standard output and streams are fine;
    only one output may go to standard output)."""
    if sum(_to_stdout(o) for o in outputs) > 1:
        raise click.UsageError("only one of --json and --csv can be '-' (standard output)")
    for out in outputs:
        if out is not None and not _to_stdout(out) and not _stream(out):
            check_output(out, inputs, force=force)


def _write_text(path: Path, text: str) -> None:
    if _to_stdout(path):
        click.echo(text, nl=False)
        return
    try:
        if _stream(path):
            with open(path, "w", encoding="utf-8") as fh:
                fh.write(text)
            return
        with atomic_path(path) as tmp:
            tmp.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise OutputError(f"{path}: cannot be written: {exc.strerror or exc}") from exc


def _progress_bar(what: str, unit: str):
    """A ``progress(done, total)`` that draws a bar on a terminal's stderr once the work has
    taken more than 2 s (nothing when stderr is not a terminal)."""
    import sys
    import time

    start = time.monotonic()
    shown = [False]

    def progress(done: int, total: int) -> None:
        if not sys.stderr.isatty() or total <= 1:
            return
        if not shown[0] and time.monotonic() - start < 2.0:
            return
        shown[0] = True
        width = 30
        fill = int(width * done / total)
        end = "\n" if done == total else ""
        click.echo(f"\rrotflow: {what} [{'#' * fill}{'.' * (width - fill)}] {done}/{total} {unit}(s)",
                   nl=False, err=True)
        if end:
            click.echo("", err=True)

    return progress


def _json_text(data: dict) -> str:
    return json.dumps(data, indent=2, allow_nan=False) + "\n"


_labels = selection_options
_force = click.option("--force", is_flag=True, help="Replace existing output files.")


@click.group("qa")
def command() -> None:
    """Contour QA: compare two segmentations, or check one for drawing errors."""


@command.command("compare")
@click.argument("reference", type=click.Path(path_type=Path), required=False)
@click.argument("test", type=click.Path(path_type=Path), required=False)
@click.option("--json", "json_out", type=click.Path(path_type=Path), help="Write the metrics as JSON ('-': to standard output, the table then goes to stderr).")
@click.option("--csv", "csv_out", type=click.Path(path_type=Path), help="Write one row per structure as CSV ('-': to standard output, the table then goes to stderr).")
@click.option("--report", "report_out", type=click.Path(path_type=Path), help="Write a visual report (.png or .html).")
@click.option("--tolerance", default=2.0, show_default=True, type=float, help="Tolerance (mm) of surface Dice and added path length.")
@click.option("--surface", "surface", default="surfels", show_default=True, type=click.Choice(["surfels", "voxels"]), help="Surface of HD, HD95, MSD, surface Dice and APL: surface elements weighted by their areas (DeepMind's surface-distance), or surface voxels counted once.")
@click.option("--ct", "ct", type=click.Path(path_type=Path), help="CT: the series folder of RTSTRUCT inputs; with label images, a CT image or series drawn under the report's contours.")
@click.option("--resample", is_flag=True, help="Resample TEST onto the grid of REFERENCE (nearest neighbour) when the grids differ.")
@click.option("--drawn", type=click.Path(path_type=Path), help="The input TEST was filled from (same kind and grid as REFERENCE): score only the slices the fill made, per structure.")
@click.option("--every", type=click.IntRange(min=2), default=None, help="With --drawn: the fill's --every; the empty slices of that series were drawn empty and are not scored.")
@_labels
@axis_option
@click.option("--thresholds", type=click.Path(path_type=Path), help="Acceptance criteria (CSV: structure, and any of dice_min, surface_dice_min, hd95_mm_max, msd_mm_max, apl_mm_max): each structure passes or fails; exit status 6 when one fails.")
@click.option("--manifest", type=click.Path(path_type=Path), help="A cohort: CSV with columns reference,test (optional ct, drawn, case), one pair a row, instead of REFERENCE TEST; --csv writes one row per case and structure.")
@click.option("--jobs", type=click.IntRange(min=1), default=None, help="With --manifest: worker processes (default: the usable cores).")
@spacing_option
@_force
@handle_errors
def compare(reference, test, json_out, csv_out, report_out, tolerance, surface, ct, resample, drawn, every, labels, rois, axis, spacing, force, thresholds, manifest, jobs):
    """Compare TEST with REFERENCE, structure by structure.

    Each is a label image (NIfTI, NRRD, MHA, .seg.nrrd: every non-zero label is a
    structure, named from <stem>.labels.json), an RTSTRUCT or a SEG. Two label images (or
    two SEGs) on one grid need nothing more; two RTSTRUCTs are compared on their own planes,
    or on the CT grid with --ct; a label image or a SEG with an RTSTRUCT, or a label image
    with a SEG, needs --ct (the CT series). Prints a table; --json/--csv/--report write the
    metrics and the visual report.
    """
    from rotflow_cli.pipeline.qa.acceptance import judge, read_thresholds
    from rotflow_cli.pipeline.qa.compare import compare_files
    from rotflow_cli.structures.model import Selection

    if manifest is not None:
        if thresholds is not None:
            raise click.UsageError("--thresholds judges one pair; with --manifest, judge the cohort's CSV")
        return _cohort(manifest, reference, test, csv_out, json_out, report_out, force, jobs,
                       dict(tolerance_mm=tolerance, surface=surface, resample=resample, every=every,
                            labels=Selection.of(labels, rois), axis=_AXES.get(axis.lower()), spacing=spacing),
                       ct=ct, drawn=drawn)
    if reference is None or test is None:
        raise click.UsageError("give REFERENCE and TEST, or --manifest")
    if every and drawn is None:
        raise click.UsageError("--every applies with --drawn")
    inputs = [reference, test] + [p for p in (ct, drawn) if p]
    _check_inputs([reference, test, drawn, thresholds], ct)
    criteria = read_thresholds(thresholds) if thresholds is not None else None
    if report_out is not None:  # matplotlib is imported only for a report
        from rotflow_cli.pipeline.report import check_report_suffix, write_report

        check_report_suffix(report_out)
    _prepare_outputs([json_out, csv_out, report_out], inputs, force)
    result = compare_files(
        reference, test, tolerance_mm=tolerance, surface=surface, ct=ct, resample=resample,
        labels=Selection.of(labels, rois), axis=_AXES.get(axis.lower()), drawn=drawn, every=every, spacing=spacing,
        progress=_progress_bar("qa compare", "structure"),
    )
    if criteria is not None:
        judge(result, criteria)
    table_err = _to_stdout(json_out) or _to_stdout(csv_out)
    for line in result.summary_lines():
        click.echo(line, err=table_err)
    if json_out is not None:
        _write_text(json_out, _json_text(result.to_dict()))
    if csv_out is not None:
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=list(result.csv_fields()), lineterminator="\n")
        writer.writeheader()
        writer.writerows(result.csv_rows())
        _write_text(csv_out, buf.getvalue())
    if report_out is not None:
        write_report(result, report_out, more_in=[n for o, n in ((json_out, "JSON"), (csv_out, "CSV")) if o])
    if result.fails:
        click.get_current_context().exit(int(ExitCode.FINDINGS))


def _cohort(manifest, reference, test, csv_out, json_out, report_out, force, jobs, options, *, ct, drawn):
    """``qa compare --manifest``: the cases of the manifest, in worker processes, resumable."""
    import os

    from rotflow_cli.pipeline.qa.cohort import (
        COHORT_FIELDS,
        cohort_dict,
        read_pairs,
        run_cohort,
        state_path,
        summarise,
        summary_lines,
    )
    from rotflow_cli.pipeline.report import check_report_suffix, write_cohort_report

    if reference is not None or test is not None:
        raise click.UsageError("--manifest takes the pairs from the manifest: give no REFERENCE or TEST")
    if ct is not None or drawn is not None:
        raise click.UsageError("with --manifest, --ct and --drawn are columns of the manifest")
    if csv_out is None or _to_stdout(csv_out):
        raise click.UsageError("--manifest needs --csv FILE (the cohort's rows; its resume state is kept beside it)")
    _check_inputs([manifest])
    cases = read_pairs(manifest)
    if report_out is not None:
        check_report_suffix(report_out)
    state = state_path(csv_out)
    if force and state.exists():
        state.unlink()
    resuming = state.exists()
    _prepare_outputs([json_out, report_out] + ([] if resuming else [csv_out]), [manifest], force or resuming)

    progress = _progress_bar("qa compare", "case")
    workers = jobs or max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))
    rows, failed = run_cohort(cases, state, jobs=workers, options=options, progress=progress)
    summary = summarise(rows)
    table_err = _to_stdout(json_out)
    for line in summary_lines(summary):
        click.echo(line, err=table_err)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(COHORT_FIELDS), lineterminator="\n", extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    _write_text(csv_out, buf.getvalue())
    if json_out is not None:
        _write_text(json_out, _json_text(cohort_dict(rows, summary, failed)))
    if report_out is not None:
        write_cohort_report(rows, summary, report_out, tolerance_mm=options["tolerance_mm"])
    for case, why in failed:
        click.echo(f"rotflow: error: case {case}: {why}", err=True)
    if failed:
        click.echo(f"rotflow: qa compare: {len(failed)} of {len(cases)} case(s) failed; rerun to retry them", err=True)
        click.get_current_context().exit(int(ExitCode.PARTIAL))


@command.command("check")
@click.argument("input", type=click.Path(path_type=Path))
@click.option("--ct", "ct_dir", type=click.Path(path_type=Path), help="RTSTRUCT input: its CT series folder.")
@click.option("--json", "json_out", type=click.Path(path_type=Path), help="Write the findings as JSON ('-': to standard output, the findings' lines then go to stderr).")
@click.option("--fail-on", default="error", show_default=True, type=click.Choice(["warning", "error"]), help="Exit with status 6 when a finding of this severity (or worse) is found.")
@click.option("--every", type=click.IntRange(min=2), default=None, help="The structures were drawn on every K-th slice (CT slice for an RTSTRUCT) from each one's first: the slices between are not skipped ones; an empty slice of that series is.")
@_labels
@_check_axis
@spacing_option
@_force
@handle_errors
def check(input, ct_dir, json_out, fail_on, every, labels, rois, axis, spacing, force):
    """Look for drawing errors in INPUT (a label image, or an RTSTRUCT with --ct).

    Per structure: empty slices inside its extent, invalid polygons, tiny fragments,
    abrupt changes of area or centroid, and drawn slices that disagree with their
    rotational-flow prediction from the drawn slices beside them. One line per finding
    on stdout; exit status 6 when findings reach --fail-on. The count on stderr says the
    slice axis a label image was judged along and why (--axis).
    """
    from rotflow_cli.pipeline.qa.check import Severity, check_files
    from rotflow_cli.structures.model import Selection

    _check_inputs([input], ct_dir)
    _prepare_outputs([json_out], [input] + ([ct_dir] if ct_dir else []), force)
    result = check_files(input, progress=_progress_bar("qa check", "structure"), ct=ct_dir,
                         labels=Selection.of(labels, rois), axis=_AXES.get(axis.lower()), every=every, spacing=spacing)
    for f in result.findings:
        click.echo(f.line(), err=_to_stdout(json_out))
    n_err, n_warn = result.count(Severity.ERROR), result.count(Severity.WARNING)
    click.echo(
        f"rotflow: qa check: {len(result.structures)} structure(s), {n_err} error(s), "
        f"{n_warn} warning(s), {result.along()}",
        err=True,
    )
    if json_out is not None:
        _write_text(json_out, _json_text(result.to_dict()))
    if result.fails(fail_on):
        click.get_current_context().exit(int(ExitCode.FINDINGS))
