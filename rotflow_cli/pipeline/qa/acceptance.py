"""Acceptance criteria of ``qa compare --thresholds``: each structure passes or fails.

A CSV with a ``structure`` column (a structure name, matched case-insensitively, or ``*``
for every structure without a row of its own) and any of the criteria columns below; an
empty cell sets no criterion. Used to commission auto-contours and to check a fill before
it is used.
"""

from __future__ import annotations

import csv
import logging
import math
from dataclasses import dataclass
from pathlib import Path

from rotflow_cli.errors import InputError
from rotflow_cli.pipeline.qa.comparison import Comparison, StructureComparison

__all__ = ["CRITERIA", "Criteria", "read_thresholds", "judge"]

log = logging.getLogger(__name__)

#: criterion column -> (metric attribute, True when the metric must be at least the value)
CRITERIA = {
    "dice_min": ("dice", True),
    "surface_dice_min": ("surface_dice", True),
    "hd95_mm_max": ("hd95_mm", False),
    "msd_mm_max": ("msd_mm", False),
    "apl_mm_max": ("apl_mm", False),
}


@dataclass(frozen=True)
class Criteria:
    """The criteria of one row: ``{column: value}``, and the row's ``structure``."""

    structure: str
    limits: dict[str, float]

    def failed(self, s: StructureComparison) -> list[str]:
        """The criteria ``s`` fails, each as ``"dice 0.812 < 0.85"`` (an undefined metric fails)."""
        out = []
        for column, limit in self.limits.items():
            attr, at_least = CRITERIA[column]
            value = float(getattr(s, attr))
            name = attr.replace("_mm", "")
            if not math.isfinite(value):
                out.append(f"{name} undefined ({'>=' if at_least else '<='} {limit:g} required)")
            elif at_least and value < limit:
                out.append(f"{name} {value:.3g} < {limit:g}")
            elif not at_least and value > limit:
                out.append(f"{name} {value:.3g} mm > {limit:g} mm")
        return out


def read_thresholds(path: Path | str) -> dict[str, Criteria]:
    """The criteria of a thresholds CSV, by structure name (casefolded) or ``"*"``.

    Raises
    ------
    InputError
        Unreadable file, no ``structure`` column, an unknown column, a value that is not a
        number (or a Dice above 1, a negative distance), a structure named twice.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: --thresholds cannot be read: {exc}") from exc
    reader = csv.DictReader(text.splitlines())
    fields = [f.strip().lower() for f in (reader.fieldnames or [])]
    if "structure" not in fields:
        raise InputError(f"{path}: --thresholds needs a 'structure' column, and any of {', '.join(CRITERIA)}")
    unknown = [f for f in fields if f != "structure" and f not in CRITERIA]
    if unknown:
        raise InputError(f"{path}: unknown column(s) {', '.join(unknown)}; the criteria are {', '.join(CRITERIA)}")
    out: dict[str, Criteria] = {}
    for line, row in enumerate(reader, start=2):
        row = {(k or "").strip().lower(): (v or "").strip() for k, v in row.items()}
        name = row.get("structure", "")
        if not name:
            raise InputError(f"{path}, line {line}: the structure is empty (a name, or * for every other)")
        limits = {}
        for column in CRITERIA:
            cell = row.get(column, "")
            if cell == "":
                continue
            try:
                value = float(cell)
            except ValueError:
                raise InputError(f"{path}, line {line}: {column} {cell!r} is not a number") from None
            if not math.isfinite(value):
                raise InputError(f"{path}, line {line}: {column} {cell!r} is not a finite number")
            # limits no structure can meet: a Dice given in percent, a negative distance
            if CRITERIA[column][1] and value > 1:
                raise InputError(f"{path}, line {line}: {column} {cell!r} is above 1 (a fraction, not a percentage)")
            if not CRITERIA[column][1] and value < 0:
                raise InputError(f"{path}, line {line}: {column} {cell!r} is negative (a distance in mm)")
            limits[column] = value
        key = name.casefold()
        if key in out:
            raise InputError(f"{path}, line {line}: structure {name!r} has a row already")
        out[key] = Criteria(name, limits)
    if not out:
        raise InputError(f"{path}: --thresholds has no rows")
    return out


def judge(result: Comparison, thresholds: dict[str, Criteria]) -> None:
    """Set each structure's ``passed`` and ``failed`` (in place); a structure without a row
    of its own and without a ``*`` row is not judged (``passed`` stays None)."""
    result.judged = True
    names = {s.name.casefold() for s in result.structures}
    unmatched = [c.structure for key, c in thresholds.items() if key != "*" and key not in names]
    if unmatched:  # a misspelt name would otherwise leave its structure unjudged, silently
        shown = ", ".join(s.name for s in result.structures[:12]) + (" ..." if len(result.structures) > 12 else "")
        log.warning("--thresholds: no structure compared is named %s; %s judged nothing (the structures: %s)",
                    ", ".join(repr(n) for n in unmatched), "its row" if len(unmatched) == 1 else "their rows",
                    shown)
    for s in result.structures:
        crit = thresholds.get(s.name.casefold()) or thresholds.get("*")
        if crit is None:
            s.passed, s.failed = None, []
            continue
        s.failed = crit.failed(s)
        s.passed = not s.failed
