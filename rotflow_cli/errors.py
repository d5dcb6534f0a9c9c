"""Exceptions raised by rotflow, and the exit code the CLI maps each one to.

The library raises these; only :mod:`rotflow_cli.cli` turns them into a line on
stderr and an exit status.
"""

from __future__ import annotations

from enum import IntEnum


class ExitCode(IntEnum):
    """Documented exit statuses of the ``rotflow`` command (see docs/exit-codes.md)."""

    OK = 0
    INTERNAL = 1  # a bug: please report it (traceback with --debug)
    USAGE = 2  # bad command line (click's own code)
    BAD_INPUT = 3  # an input file is missing, unreadable or not what it should be
    OUTPUT = 4  # the output cannot be written (exists without --force, same as input, ...)
    PARTIAL = 5  # batch: some cases failed, the others are done
    FINDINGS = 6  # qa check: findings reached --fail-on
    TOO_LARGE = 7  # the input would not fit the documented memory limit


class RotflowError(Exception):
    """Base class of every error rotflow raises on purpose."""

    exit_code = ExitCode.INTERNAL


class InputError(RotflowError, ValueError):
    """An input file is missing, unreadable, or not a valid input of its kind."""

    exit_code = ExitCode.BAD_INPUT


class OutputError(RotflowError, OSError):
    """An output cannot be written where it was asked for."""

    exit_code = ExitCode.OUTPUT


class AxisError(InputError):
    """The slice axis cannot be determined (or is not valid) for this input."""


class TooLargeError(InputError):
    """The input would need more memory than rotflow's documented limit."""

    exit_code = ExitCode.TOO_LARGE


def choice(enum, value, *, name: str):
    """``value`` as a member of ``enum`` (a member, or its string value), else InputError.

    The message names the parameter and lists the valid values.

    Examples
    --------
    >>> from rotflow_cli.geometry.interpolate import Method
    >>> choice(Method, "sdf", name="method")
    <Method.SDF: 'sdf'>
    >>> choice(Method, "linear", name="method")
    Traceback (most recent call last):
    ...
    rotflow_cli.errors.InputError: method must be one of 'rotational', 'sdf', not 'linear'
    """
    try:
        return enum(value)
    except ValueError:
        valid = ", ".join(repr(m.value) for m in enum)
        raise InputError(f"{name} must be one of {valid}, not {value!r}") from None
