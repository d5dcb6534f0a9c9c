"""The drawing cadence of a structure: on which slices it was drawn, and which it was drawn
empty on.

A structure drawn on every k-th slice has its drawn slices k apart; a slice of that series
with nothing on it was drawn *empty* (the structure is absent there), and the engine
(:mod:`rotflow_cli.geometry.stack`) ends the structure next to it instead of bridging it.
``--every k`` says the cadence; without it the cadence is inferred here from the drawn
slices' own spacing (:func:`long_gaps`). Everything works on slice indices (integers along
the slice axis), whatever the format the slices came from.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["LONG_GAP", "cadence", "image_cadence", "off_series", "fitting_cadence", "series_problem", "long_gaps", "drawn_empty"]

#: A gap between drawn slices is taken to span slices drawn empty when it is at least this
#: many times the structure's local cadence (and its two sides do not overlap in-plane);
#: None: never (every gap is bridged unless ``--every`` is given).
LONG_GAP: float | None = 2.5


def cadence(drawn: Sequence[int]) -> int | None:
    """The most common step between consecutive drawn slices (the smaller on a tie), or None
    with fewer than two drawn slices.

    Examples
    --------
    >>> cadence([0, 3, 6, 9, 21, 24])
    3
    >>> cadence([4]) is None
    True
    """
    d = np.diff(np.asarray(drawn, dtype=int))
    if d.size == 0:
        return None
    values, counts = np.unique(d, return_counts=True)
    return int(values[counts == counts.max()].min())


def image_cadence(drawn_lists: Sequence[Sequence[int]]) -> int | None:
    """The most common step between consecutive drawn slices over all structures (the
    smaller on a tie): the cadence of a structure too short to have its own.

    Examples
    --------
    >>> image_cadence([[0, 3, 6], [10, 13, 16, 30], [2, 20]])
    3
    """
    steps = [np.diff(np.asarray(d, dtype=int)) for d in drawn_lists]
    steps = np.concatenate(steps) if steps else np.zeros(0, int)
    if steps.size == 0:
        return None
    values, counts = np.unique(steps, return_counts=True)
    return int(values[counts == counts.max()].min())


def off_series(drawn: Sequence[int], every: int) -> list[int]:
    """Drawn slices that lie strictly between two members of the series ``every`` slices
    apart from the first drawn one, i.e. off it. A last drawn slice beyond the series' last
    member is on it (a structure is often drawn on its last slice too).

    Examples
    --------
    >>> off_series([0, 3, 6, 9, 12], 5)
    [3, 6, 9]
    >>> off_series([0, 5, 10, 12], 5)
    []
    """
    drawn = np.asarray(sorted(drawn), dtype=int)
    if drawn.size == 0:
        return []
    rel = drawn - drawn[0]
    last_member = (rel[-1] // every) * every
    bad = (rel % every != 0) & ~((rel == rel[-1]) & (rel > last_member))
    return [int(i) for i in drawn[bad]]


def fitting_cadence(drawn: Sequence[int]) -> int:
    """The largest step of which every step between consecutive drawn slices is a multiple
    (the last step excepted, as :func:`off_series` excepts the last slice); 1 when none.

    Examples
    --------
    >>> fitting_cadence([0, 3, 6, 9, 12, 14])
    3
    """
    d = np.diff(np.asarray(sorted(drawn), dtype=int))
    if d.size > 1:
        d = d[:-1]
    return int(np.gcd.reduce(d)) if d.size else 1


def series_problem(drawn: Sequence[int], every: int) -> str | None:
    """What is wrong with ``--every every`` for slices ``drawn`` (None: nothing): which
    drawn slices lie off its series and which cadence the drawn slices fit.

    Examples
    --------
    >>> series_problem([0, 3, 6, 9, 12], 5)
    'drawn slices 3, 6, 9 lie off the --every 5 series (every 5th slice from slice 0, the first drawn); they fit --every 3'
    """
    bad = off_series(drawn, every)
    if not bad:
        return None
    fits = fitting_cadence(drawn)
    fit = f"they fit --every {fits}" if fits >= 2 else "they fit no --every (some are on neighbouring slices)"
    shown = ", ".join(map(str, bad[:8])) + (f" and {len(bad) - 8} more" if len(bad) > 8 else "")
    return (f"drawn slices {shown} lie off the --every {every} series (every {_nth(every)} slice from "
            f"slice {int(min(drawn))}, the first drawn); {fit}")


def long_gaps(drawn: Sequence[int], *, ratio: float | None = None, fallback: int | None = None) -> list[tuple[int, int]]:
    """Gaps between consecutive drawn slices that span several cadences: ``(g, c)``, the
    gap's number and its local cadence ``c``.

    The local cadence of a gap is the structure's :func:`cadence`, or the longer of its
    two neighbouring gaps when that is longer: a structure drawn on every slice in places
    and every k-th elsewhere has its k-gaps beside k-gaps, and none of them is long; a run
    of slices drawn empty is a gap much longer than the gaps on both sides of it (two such
    runs with one drawn slice between them are missed). A gap is long when it is at least
    ``ratio`` (default ``LONG_GAP``) times its local cadence. ``fallback``: the cadence when the structure has fewer than three drawn slices
    (the image's), else None and no gap is long.

    Examples
    --------
    >>> long_gaps([0, 3, 6, 9, 21, 24, 27])
    [(3, 3)]
    >>> long_gaps([0, 1, 2, 3, 8, 13, 18])  # every slice, then every 5th: nothing long
    []
    """
    ratio = LONG_GAP if ratio is None else ratio
    drawn = np.asarray(drawn, dtype=int)
    d = np.diff(drawn)
    if ratio is None or d.size == 0:
        return []
    c = cadence(drawn) if d.size >= 3 else fallback
    if c is None:
        return []
    out = []
    for g, step in enumerate(d):
        local = max([c, *(int(d[h]) for h in (g - 1, g + 1) if 0 <= h < d.size)])
        if step >= ratio * local:
            out.append((g, local))
    return out


def drawn_empty(start: int, stop: int, every: int) -> list[int]:
    """The slices of a series ``every`` apart from ``start``, strictly before ``stop``, after
    ``start``: the slices a gap from ``start`` to ``stop`` was drawn empty on.

    Examples
    --------
    >>> drawn_empty(9, 21, 3)
    [12, 15, 18]
    """
    return list(range(int(start) + int(every), int(stop), int(every)))


def _nth(n: int) -> str:
    """``2`` -> ``"2nd"``, ``11`` -> ``"11th"``, ``23`` -> ``"23rd"``."""
    suffix = "th" if 10 <= n % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(n % 10, "th")
    return f"{n}{suffix}"
