"""The memory limit (``ROTFLOW_MAX_MEMORY``) and the one check every command makes against
it before it allocates voxels: :func:`require`."""

from __future__ import annotations

import os
import re

from rotflow_cli.errors import InputError, TooLargeError

__all__ = ["DEFAULT_MAX_MEMORY", "max_memory", "size_text", "require"]

#: Memory limit (bytes) of one command when ``ROTFLOW_MAX_MEMORY`` is not set: 8 GiB.
DEFAULT_MAX_MEMORY = 8 * 1024**3

_SIZE_UNITS = {"": 1, "K": 1024, "M": 1024**2, "G": 1024**3, "T": 1024**4}


def max_memory() -> int:
    """The memory limit in bytes: ``ROTFLOW_MAX_MEMORY``, else :data:`DEFAULT_MAX_MEMORY`.

    The variable holds bytes, or a number with a binary suffix K, M, G or T
    (``512M``, ``1.5G``, ``8GiB``; case-insensitive).

    Examples
    --------
    >>> os.environ["ROTFLOW_MAX_MEMORY"] = "512M"; max_memory()
    536870912
    >>> del os.environ["ROTFLOW_MAX_MEMORY"]; max_memory() == DEFAULT_MAX_MEMORY
    True
    """
    raw = os.environ.get("ROTFLOW_MAX_MEMORY", "").strip()
    if not raw:
        return DEFAULT_MAX_MEMORY
    m = re.fullmatch(r"(\d+(?:\.\d*)?|\.\d+)\s*([KMGT]?)(?:I?B)?", raw.upper())
    if not m or float(m.group(1)) <= 0:
        raise InputError(
            f"ROTFLOW_MAX_MEMORY={raw!r}: expected a number of bytes or a size such as 512M or 8G"
        )
    return int(float(m.group(1)) * _SIZE_UNITS[m.group(2)])


def size_text(n: float) -> str:
    """``"2.50 GiB"``, or ``"25.0 MiB"`` below a GiB.

    Examples
    --------
    >>> size_text(25 * 1024**2), size_text(2.5 * 1024**3)
    ('25.0 MiB', '2.50 GiB')
    """
    return f"{n / 1024**3:.2f} GiB" if n >= 1024**3 else f"{n / 1024**2:.1f} MiB"


def require(need: int, what: str, *, doing: str = "", hint: str = "set ROTFLOW_MAX_MEMORY to raise it") -> None:
    """Raise :class:`TooLargeError` (exit 7) when ``need`` bytes exceed :func:`max_memory`:
    ``"{what} need about {need} to {doing}, over the memory limit of {limit} ({hint})"``.

    Examples
    --------
    >>> os.environ["ROTFLOW_MAX_MEMORY"] = "1M"
    >>> require(2 * 1024**2, "a.dcm: 3 segments as masks", doing="convert")
    Traceback (most recent call last):
    ...
    rotflow_cli.errors.TooLargeError: a.dcm: 3 segments as masks need about 2.0 MiB to convert, over the memory limit of 1.0 MiB (set ROTFLOW_MAX_MEMORY to raise it)
    >>> del os.environ["ROTFLOW_MAX_MEMORY"]
    """
    limit = max_memory()
    if need > limit:
        raise TooLargeError(
            f"{what} need about {size_text(need)}{' to ' + doing if doing else ''}, over the memory limit of "
            f"{size_text(limit)} ({hint})"
        )
