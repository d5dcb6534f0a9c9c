"""``rotflow batch``: fill a folder or a CSV manifest of cases, in parallel, resumably."""

from __future__ import annotations

import signal
import sys

import click

from rotflow_cli.commands.common import handle_errors
from rotflow_cli.commands.fill import command as fill
from rotflow_cli.errors import ExitCode

__all__ = ["command"]


class _Progress:
    """tqdm on a terminal, otherwise one plain line per finished case (both on stderr)."""

    def __init__(self):
        self.bar = None
        self.tty = sys.stderr.isatty()

    def __call__(self, row: dict, n: int, total: int) -> None:
        if self.tty:
            if self.bar is None:
                from tqdm import tqdm

                self.bar = tqdm(total=total, unit="case", file=sys.stderr, dynamic_ncols=True)
            if row["status"] == "failed":
                self.bar.write(f"rotflow: failed {row['case']}: {_error(row)}", file=sys.stderr)
            for w in row.get("warnings") or []:
                self.bar.write(f"rotflow: warning: {row['case']}: {w}", file=sys.stderr)
            self.bar.update(1)
        else:
            click.echo(_line(row, n, total), err=True)
            for w in row.get("warnings") or []:
                click.echo(f"rotflow: warning: {row['case']}: {w}", err=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _error(row: dict) -> str:
    """The case's error without a leading ``INPUT: `` (the line names the case already)."""
    err = row.get("error") or ""
    prefix = f"{row['input']}: "
    return err[len(prefix):] if err.startswith(prefix) else err


def _line(row: dict, n: int, total: int) -> str:
    width = len(str(total))
    head = f"rotflow: [{n:>{width}}/{total}] {row['status']:<7} {row.get('case') or row['input']}"
    if row["status"] == "failed":
        return f"{head}: {_error(row)}"
    if row["status"] == "done":
        s = row.get("structures_filled")
        return f"{head} ({row['seconds']:.1f} s, {s if s is not None else '?'} structure(s) filled)"
    return f"{head}{' (' + row['note'] + ')' if row.get('note') else ''}"


#: the fill options, taken from ``rotflow fill`` itself so defaults and choices stay the same
#: (not --into/--replace: they name one RTSTRUCT, which cases do not share)
_FILL_OPTIONS = ("fmt", "axis", "method", "correspondence", "order", "labels", "rois", "every", "ct_dir", "spacing", "holes",
                 "overlap")


def _fill_options(func):
    params = {p.name: p for p in fill.params}
    for name in reversed(_FILL_OPTIONS):
        func = click.option(*params[name].opts, name, **_option_kwargs(params[name]))(func)
    return func


def _option_kwargs(p: click.Option) -> dict:
    return dict(default=p.default, show_default=p.show_default, type=p.type, help=p.help, multiple=p.multiple)


@click.command("batch")
@click.argument("input", type=click.Path(path_type=str))
@click.option("-o", "--output", "output_dir", required=True, type=click.Path(path_type=str), help="Output folder (created if missing); the summary goes here too.")
@click.option("-j", "--jobs", type=click.IntRange(min=1), default=None, help="Worker processes on this machine [default: the usable cores]. Ignored with --scheduler.")
@click.option("--pattern", default=None, help="Folder input: glob of the label images to fill, relative to INPUT; '**' recurses  [default: *].")
@click.option("--scheduler", default=None, help="Run the cases on a Dask distributed cluster, e.g. tcp://HOST:8786 (needs the 'distributed' extra).")
@_fill_options
@click.option("--force", is_flag=True, help="Redo every case, replacing existing outputs.")
@handle_errors
def command(input, output_dir, jobs, pattern, scheduler, fmt, axis, method, correspondence, order, labels, rois, every,
            ct_dir, spacing, holes, overlap, force):
    """Fill every case of INPUT into OUTPUT_DIR, in parallel; rerun to resume.

    INPUT is a folder of label images (outputs keep their file names and sub-folders) or
    a CSV manifest with rows input,output[,ct] (relative inputs from the manifest's
    folder, relative outputs inside OUTPUT_DIR); a manifest with a header row may also
    have the columns spacing, labels and every, which replace the options for their row
    (ct: the row's CT, else --ct). The fill options mean what they mean in rotflow fill. Cases whose outputs are complete are
    skipped; a changed input or different options is redone. OUTPUT_DIR gets
    batch_summary.json and batch_summary.csv.

    Exit codes: 0 every case done or skipped, 5 some cases failed, 3 bad folder or
    manifest, 130 interrupted by Ctrl-C (143 by SIGTERM).
    """
    from rotflow_cli.pipeline.batch.cases import FillOptions, discover_cases
    from rotflow_cli.pipeline.batch.run import run_batch
    from rotflow_cli.structures.model import Selection

    selection = Selection.of(labels, rois)
    options = FillOptions(axis=axis, method=method, correspondence=correspondence, order=int(order),
                          labels=selection.items or None, every=every, holes=holes, spacing=spacing, fmt=fmt,
                          overlap=overlap)
    cases = discover_cases(input, output_dir, pattern=pattern, ct=ct_dir)
    progress = _Progress()
    try:
        result = run_batch(cases, output_dir, options=options, jobs=jobs, scheduler=scheduler,
                           force=force, progress=progress)
    finally:
        progress.close()
    c = result.counts
    click.echo(
        f"rotflow: batch: {c['done']} done, {c['skipped']} skipped, {c['failed']} failed"
        + (f", {c['cancelled']} cancelled" if c["cancelled"] else "")
        + f" in {result.seconds:.1f} s; summary: {result.summary_json}",
        err=True,
    )
    ctx = click.get_current_context()
    if result.interrupted is not None:
        click.echo("rotflow: interrupted; rerun the same command to do the rest", err=True)
        ctx.exit(130 if result.interrupted == signal.SIGINT else 128 + int(result.interrupted))
    if result.failed:
        for row in result.failed[:20]:
            click.echo(f"rotflow: failed: {row['input']}: {_error(row)}", err=True)
        if len(result.failed) > 20:
            click.echo(f"rotflow: ... and {len(result.failed) - 20} more (see the summary)", err=True)
        ctx.exit(int(ExitCode.PARTIAL))
