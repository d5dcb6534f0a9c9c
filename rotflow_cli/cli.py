"""The ``rotflow`` command: thin click commands over the pipeline."""

from __future__ import annotations

import functools
import logging
import sys
import traceback

import click

from rotflow_cli import __version__
from rotflow_cli.errors import ExitCode, RotflowError

__all__ = ["main"]


def _labels_option(value: str | None) -> list[int] | None:
    if value is None:
        return None
    try:
        labels = [int(v) for v in value.replace(" ", "").split(",") if v]
    except ValueError as exc:
        raise click.BadParameter(f"expected comma-separated label numbers, got {value!r}") from exc
    if not labels or any(v < 1 for v in labels):
        raise click.BadParameter(f"labels are positive integers, got {value!r}")
    return labels


def _label_selection(value: str | None) -> list[int | str] | None:
    """``--labels 1,3`` or ``--labels Liver,3``: label values, or names from the image's
    ``.labels.json`` sidecar (resolved, and checked against the image, by the fill)."""
    if value is None:
        return None
    out: list[int | str] = []
    for token in (t.strip() for t in value.split(",")):
        if not token:
            continue
        if token.lstrip("+-").isdigit():
            if int(token) < 1:
                raise click.BadParameter(f"labels are positive integers or names, got {token!r}")
            out.append(int(token))
        else:
            out.append(token)
    if not out:
        raise click.BadParameter(f"expected comma-separated labels (numbers or names), got {value!r}")
    return out


#: An error line is cut to this many characters (an exception may quote a whole DICOM value).
MAX_ERROR_CHARS = 400


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text if len(text) <= MAX_ERROR_CHARS else text[: MAX_ERROR_CHARS - 3] + "..."


def handle_errors(func):
    """Turn rotflow's errors into one line on stderr and the documented exit code."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        ctx = click.get_current_context()
        debug = bool(ctx.find_root().params.get("debug"))
        try:
            return func(*args, **kwargs)
        except RotflowError as exc:
            if debug:
                traceback.print_exc()
            click.echo(f"rotflow: error: {_one_line(exc)}", err=True)
            ctx.exit(int(exc.exit_code))
        except KeyboardInterrupt:
            click.echo("rotflow: interrupted", err=True)
            ctx.exit(130)
        except MemoryError:
            click.echo("rotflow: error: out of memory", err=True)
            ctx.exit(int(ExitCode.TOO_LARGE))
        except click.exceptions.Exit:
            raise
        except click.ClickException:
            raise
        except Exception as exc:  # a bug: say so plainly
            if debug:
                traceback.print_exc()
            click.echo(
                f"rotflow: internal error: {type(exc).__name__}: {_one_line(exc)} (rerun with --debug "
                "for a traceback, and please report it)",
                err=True,
            )
            ctx.exit(int(ExitCode.INTERNAL))

    return wrapper


class _OneLineUsageError(click.UsageError):
    """A usage error shown as one line (click's default is usage text, a hint and the error)."""

    def show(self, file=None) -> None:
        where = self.ctx.command_path if self.ctx else "rotflow"
        click.echo(f"rotflow: error: {_one_line(self)} (see '{where} --help')", err=True, file=file)


class _Group(click.Group):
    """The top-level group: usage errors of any (sub)command become one line."""

    @staticmethod
    def _one_line_usage(call, *args, **kwargs):
        try:
            return call(*args, **kwargs)
        except click.UsageError as exc:
            # "rotflow" alone shows the help (click >= 8.2 raises it as a usage error)
            if isinstance(exc, (_OneLineUsageError, getattr(click.exceptions, "NoArgsIsHelpError", ()))):
                raise
            raise _OneLineUsageError(exc.format_message(), ctx=exc.ctx) from exc

    def make_context(self, info_name, args, parent=None, **extra):
        return self._one_line_usage(super().make_context, info_name, args, parent=parent, **extra)

    def invoke(self, ctx):
        return self._one_line_usage(super().invoke, ctx)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="rotflow")
@click.option("--debug", is_flag=True, help="Show tracebacks on errors.")
@click.option("-v", "--verbose", count=True, help="More log output (-vv for debug).")
def main(debug: bool, verbose: int) -> None:
    """Fill the missing slices of segmentations with rotational flows.

    Exit codes: 0 ok, 1 internal error, 2 usage error, 3 bad input, 4 output
    problem, 5 some batch cases failed, 6 QA findings, 7 input too large.
    """
    level = logging.WARNING - 10 * min(verbose, 2)
    logging.basicConfig(level=level, format="rotflow: %(levelname)s: %(message)s", stream=sys.stderr)


@main.command()
@click.argument("input", type=click.Path(path_type=str))
@click.option("-o", "--output", required=True, type=click.Path(path_type=str), help="Output file; format from its extension.")
@click.option("--axis", default="auto", show_default=True, type=click.Choice(["auto", "x", "y", "z"], case_sensitive=False), help="Slice axis: the image's first (x), second (y) or third (z) voxel axis.")
@click.option("--method", default="rotational", show_default=True, type=click.Choice(["rotational", "sdf"]), help="rotational flows, or shape-based (signed distance) interpolation.")
@click.option("--correspondence", default="shift", show_default=True, type=click.Choice(["shift", "dp"]), help="Contour point matching: equal arc length with the best cyclic shift, or dynamic programming (non-uniform arc length).")
@click.option("--labels", default=None, help="Comma-separated labels to fill, values or names from the INPUT.labels.json sidecar, e.g. 'Liver,3' (default: all).")
@click.option("--every", type=click.IntRange(min=2), default=None, help="The structures were drawn on every K-th slice or plane (from each one's first); an empty one of that series was drawn empty, so the structure ends there instead of being bridged.")
@click.option("--ct", "ct_dir", default=None, type=click.Path(path_type=str), help="RTSTRUCT input: CT series folder whose slice positions to fill on.")
@click.option("--spacing", type=click.FloatRange(min=0, min_open=True), default=None, help="RTSTRUCT input without --ct: the plane spacing (mm) to fill on, when the drawn planes cannot tell it (every ROI drawn on every k-th plane).")
@click.option("--roi", "rois", multiple=True, help="RTSTRUCT input: fill only this ROI (repeatable).")
@click.option("--holes", default=None, type=click.Choice(["xor", "keyhole"]), help="RTSTRUCT input: write holes of new contours as contours of their own (xor, the default) or joined to the outer contour by a zero-width channel (keyhole, for readers that fill every contour).")
@click.option("--force", is_flag=True, help="Replace an existing output.")
@handle_errors
def fill(input, output, axis, method, correspondence, labels, every, ct_dir, spacing, rois, holes, force):
    """Fill the empty slices between drawn slices of INPUT and write OUTPUT.

    INPUT is a label image (NIfTI, NRRD, MHA/MHD) or a DICOM RTSTRUCT.
    """
    from rotflow_cli.pipeline.dispatch import fill_any

    result = fill_any(
        input, output, axis=axis, method=method, correspondence=correspondence,
        labels=_label_selection(labels), ct_dir=ct_dir, rois=list(rois), force=force, holes=holes,
        every=every, spacing=spacing,
    )
    click.echo(result.summary(), err=True)


# The subcommands that live in their own modules (imported here, after ``main`` exists:
# they use its error handling).
from rotflow_cli.commands import batch as _batch  # noqa: E402
from rotflow_cli.commands import convert as _convert  # noqa: E402
from rotflow_cli.commands import qa as _qa  # noqa: E402

main.add_command(_convert.command)
main.add_command(_qa.command)
main.add_command(_batch.command)
