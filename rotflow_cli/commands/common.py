"""What the ``rotflow`` commands share: the one-line error handling and ``--labels`` parsing.

Kept apart from :mod:`rotflow_cli.cli` (which only builds the group and registers the
commands) so that every command module can be imported on its own.
"""

from __future__ import annotations

import functools
import traceback

import click

from rotflow_cli.errors import ExitCode, RotflowError

__all__ = ["MAX_ERROR_CHARS", "handle_errors", "label_numbers", "label_selection", "one_line"]


def label_numbers(value: str | None) -> list[int] | None:
    if value is None:
        return None
    try:
        labels = [int(v) for v in value.replace(" ", "").split(",") if v]
    except ValueError as exc:
        raise click.BadParameter(f"expected comma-separated label numbers, got {value!r}") from exc
    if not labels or any(v < 1 for v in labels):
        raise click.BadParameter(f"labels are positive integers, got {value!r}")
    return labels


def label_selection(value: str | None) -> list[int | str] | None:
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


def one_line(exc: BaseException) -> str:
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
            click.echo(f"rotflow: error: {one_line(exc)}", err=True)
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
                f"rotflow: internal error: {type(exc).__name__}: {one_line(exc)} (rerun with --debug "
                "for a traceback, and please report it)",
                err=True,
            )
            ctx.exit(int(ExitCode.INTERNAL))

    return wrapper
