"""The ``rotflow`` command: the group, its global options, and its subcommands registered.

The subcommands are thin click commands over the pipeline, one module each in
:mod:`rotflow_cli.commands`.
"""

from __future__ import annotations

import logging
import sys

import click

from rotflow_cli import __version__, threads  # noqa: F401  (threads: before numpy loads)
from rotflow_cli.commands import batch, convert, fill, qa
from rotflow_cli.commands.common import MAX_ERROR_CHARS, handle_errors, one_line

__all__ = ["MAX_ERROR_CHARS", "handle_errors", "main"]


class _OneLineUsageError(click.UsageError):
    """A usage error shown as one line (click's default is usage text, a hint and the error)."""

    def show(self, file=None) -> None:
        where = self.ctx.command_path if self.ctx else "rotflow"
        click.echo(f"rotflow: error: {one_line(self)} (see '{where} --help')", err=True, file=file)


#: the options of ``rotflow`` itself, which go before the command
_GLOBAL = ("-v", "--verbose", "--debug")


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
            message = exc.format_message()
            name = getattr(exc, "option_name", "")
            if isinstance(exc, click.NoSuchOption) and (name in _GLOBAL or name.startswith("-vv")):
                # rotflow's own options, given after the command (a natural place to add them)
                command = exc.ctx.command_path if exc.ctx else "rotflow COMMAND"
                message = (f"{name} is an option of rotflow itself: put it before the command, "
                           f"rotflow {name} {command.split(' ', 1)[-1]} ...")
            raise _OneLineUsageError(message, ctx=exc.ctx) from exc

    def make_context(self, info_name, args, parent=None, **extra):
        return self._one_line_usage(super().make_context, info_name, args, parent=parent, **extra)

    def invoke(self, ctx):
        return self._one_line_usage(super().invoke, ctx)

    def main(self, args=None, *more, **kwargs):
        """The command line (``rotflow ...``, ``python -m rotflow_cli ...``): run, then leave
        without the interpreter's teardown (:func:`_leave`). Called with ``args`` (a test's
        CliRunner, a caller's code), click's own ending."""
        if args is not None or not kwargs.get("standalone_mode", True):
            return super().main(args, *more, **kwargs)
        try:
            super().main(args, *more, **kwargs)
        except SystemExit as exc:
            _leave(exc)
        raise SystemExit(0)  # (click always ends a standalone run with SystemExit)


def _leave(exc: SystemExit) -> None:
    """End the process with ``exc``'s exit status at once, once the output is flushed: the
    interpreter's teardown (freeing every module and object; SimpleITK's alone some 40 ms)
    takes 0.1-0.15 s of CPU after a fill of the speed reference case (benchmarks/RESULTS.md,
    "Speed (25.3), third pass"). When a process or a thread of ours is still running, or
    the output cannot be flushed, the usual exit (``exc`` raised again) waits for them."""
    import os
    import threading

    code = exc.code
    if code is not None and not isinstance(code, int):
        raise exc  # a message to print: Python's own exit prints it
    mp = sys.modules.get("multiprocessing")
    if threading.active_count() > 1 or (mp is not None and mp.active_children()):
        raise exc
    try:
        logging.shutdown()
        sys.stdout.flush()
        sys.stderr.flush()
    except Exception:  # a closed pipe, say: the usual exit reports it
        raise exc from None
    os._exit(code or 0)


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


for _command in (fill.command, convert.command, qa.command, batch.command):
    main.add_command(_command)
