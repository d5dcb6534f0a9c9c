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


for _command in (fill.command, convert.command, qa.command, batch.command):
    main.add_command(_command)
