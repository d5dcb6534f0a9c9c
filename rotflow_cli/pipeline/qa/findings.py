"""What ``qa check`` reports: findings, their kinds and severities, the scores of the
predicted slices, one structure's check and a whole input's, and how findings name slices."""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from rotflow_cli.pipeline.qa.structures import json_number

__all__ = [
    "Severity",
    "FindingKind",
    "SEVERITY",
    "Finding",
    "SliceScore",
    "StructureCheck",
    "CheckResult",
    "SliceNames",
]


class Severity(str, Enum):
    """How bad a finding is; ``--fail-on`` names the lowest severity that fails."""

    WARNING = "warning"
    ERROR = "error"

    @property
    def rank(self) -> int:
        return {"warning": 1, "error": 2}[self.value]


class FindingKind(str, Enum):
    SKIPPED_SLICES = "skipped_slices"
    GAP = "gap"
    ISOLATED_PIECE = "isolated_piece"
    INVALID_POLYGON = "invalid_polygon"
    TINY_FRAGMENT = "tiny_fragment"
    AREA_JUMP = "area_jump"
    CENTROID_JUMP = "centroid_jump"
    DISPLACED_SLICE = "displaced_slice"
    INCONSISTENT_SLICE = "inconsistent_slice"
    DUPLICATE_SLICE = "duplicate_slice"


#: Severity of each kind of finding.
SEVERITY = {
    FindingKind.SKIPPED_SLICES: Severity.WARNING,
    FindingKind.GAP: Severity.ERROR,
    FindingKind.ISOLATED_PIECE: Severity.ERROR,
    FindingKind.INVALID_POLYGON: Severity.ERROR,
    FindingKind.TINY_FRAGMENT: Severity.WARNING,
    FindingKind.AREA_JUMP: Severity.WARNING,
    FindingKind.CENTROID_JUMP: Severity.WARNING,
    FindingKind.DISPLACED_SLICE: Severity.ERROR,
    FindingKind.INCONSISTENT_SLICE: Severity.ERROR,
    FindingKind.DUPLICATE_SLICE: Severity.ERROR,
}


@dataclass
class Finding:
    label: int
    name: str
    kind: FindingKind
    slices: list[int]
    message: str
    value: float | None = None
    #: the severity when it is not its kind's (:data:`SEVERITY`): a slice only just past its limit
    level: Severity | None = None

    @property
    def severity(self) -> Severity:
        return self.level or SEVERITY[self.kind]

    def to_dict(self) -> dict:
        return {
            "label": self.label,
            "name": self.name,
            "kind": self.kind.value,
            "severity": self.severity.value,
            "slices": [int(k) for k in self.slices],
            "value": json_number(self.value),
            "message": self.message,
        }

    def line(self) -> str:
        return f"{self.severity.value}: {self.label} {self.name}: {self.message}"


@dataclass
class SliceScore:
    """Disagreement of one drawn slice with its prediction from its drawn neighbours."""

    index: int
    msd_mm: float
    dice: float
    neighbours: tuple[int, int]
    neighbour_msd_mm: float
    area_mm2: float = 0.0
    predicted_area_mm2: float = 0.0
    radius_excess: float = 0.0
    neighbour_radius_mm: float = 0.0
    #: signed mean offset (mm) from the prediction: area drawn beyond it less the area of it not
    #: drawn, over the contour length (> 0: drawn larger)
    offset_mm: float = 0.0
    #: that difference of areas over their sum: 1 all outward, -1 all inward
    one_way: float = 0.0


@dataclass
class StructureCheck:
    label: int
    name: str
    drawn_slices: list[int]
    scores: list[SliceScore] = field(default_factory=list)
    findings: list[Finding] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {
            "label": self.label,
            "name": self.name,
            "drawn_slices": len(self.drawn_slices),
            "first_slice": self.drawn_slices[0] if self.drawn_slices else None,
            "last_slice": self.drawn_slices[-1] if self.drawn_slices else None,
            "consistency": [
                {
                    "index": s.index,
                    "msd_mm": json_number(s.msd_mm),
                    "dice": json_number(s.dice),
                    "neighbours": list(s.neighbours),
                    "neighbour_msd_mm": json_number(s.neighbour_msd_mm),
                    "area_mm2": json_number(s.area_mm2),
                    "predicted_area_mm2": json_number(s.predicted_area_mm2),
                    "offset_mm": json_number(s.offset_mm),
                }
                for s in self.scores
            ],
            "findings": [f.to_dict() for f in self.findings],
        }


@dataclass
class CheckResult:
    input: str
    axis: int
    structures: list[StructureCheck]
    #: why the structures were judged along ``axis`` (``--axis auto``: which rule chose it); for
    #: an RTSTRUCT or a SEG, the planes they were judged on
    axis_reason: str = ""
    #: a DICOM input, judged on its own planes (``axis`` 0 of its grid)
    dicom: bool = False

    def along(self) -> str:
        """Where the structures were judged, for the user: ``"along z (the acquisition axis: ...)"``."""
        if self.dicom:
            return f"on {self.axis_reason}"
        return f"along {'zyx'[self.axis]}" + (f" ({self.axis_reason})" if self.axis_reason else "")

    @property
    def findings(self) -> list[Finding]:
        return [f for s in self.structures for f in s.findings]

    def count(self, severity: Severity) -> int:
        return sum(1 for f in self.findings if f.severity is severity)

    def fails(self, fail_on: Severity | str) -> bool:
        """True when a finding is at least as severe as ``fail_on``."""
        level = Severity(fail_on).rank
        return any(f.severity.rank >= level for f in self.findings)

    def to_dict(self) -> dict:
        return {
            "input": self.input,
            "slice_axis": "zyx"[self.axis],
            "slice_axis_reason": self.axis_reason,
            "errors": self.count(Severity.ERROR),
            "warnings": self.count(Severity.WARNING),
            "structures": [s.to_dict() for s in self.structures],
        }


def _runs(idx: Sequence[int]) -> str:
    """``[3, 4, 5, 9]`` -> ``"3-5, 9"``."""
    out, idx = [], list(idx)
    i = 0
    while i < len(idx):
        j = i
        while j + 1 < len(idx) and idx[j + 1] == idx[j] + 1:
            j += 1
        out.append(f"{idx[i]}" if i == j else f"{idx[i]}-{idx[j]}")
        i = j + 1
    return ", ".join(out)


def _consecutive_runs(idx: Sequence[int], step: int = 1) -> list[list[int]]:
    """``[3, 4, 9]`` -> ``[[3, 4], [9]]`` (``step``: members of one run are that far apart)."""
    runs: list[list[int]] = []
    for k in idx:
        if runs and k - runs[-1][-1] == step:
            runs[-1].append(k)
        else:
            runs.append([k])
    return runs


@dataclass
class SliceNames:
    """How findings name slices: array indices (label images), or for an RTSTRUCT the plane
    positions in mm along the slice normal, the CT's Instance Numbers and patient mm.

    Attributes
    ----------
    positions : ndarray of shape (Z,), optional
        Plane position (mm) of each slice; None: name slices by index.
    instances : sequence, optional
        The CT's Instance Number of each slice (None where it has none).
    to_patient : callable, optional
        ``to_patient(k, rc)``: pixel ``(row, col)`` on slice ``k`` -> patient ``(x, y, z)`` mm.
    """

    positions: np.ndarray | None = None
    instances: Sequence | None = None
    to_patient: Callable[[int, np.ndarray], np.ndarray] | None = None

    def _ct(self, ks: Sequence[int]) -> str:
        nums = [self.instances[k] for k in ks] if self.instances is not None else []
        if not nums or any(n is None for n in nums):
            return ""
        return f" (CT image{'s' if len(nums) > 1 else ''} {_runs(sorted(nums))})"

    def one(self, k: int) -> str:
        if self.positions is None:
            return f"slice {k}"
        return f"plane {self.positions[k]:.2f} mm{self._ct([k])}"

    def many(self, ks: Sequence[int]) -> str:
        ks = list(ks)
        if self.positions is None:
            return f"slice(s) {_runs(ks)}"
        shown = ", ".join(f"{self.positions[k]:.2f}" for k in ks[:8]) + (" ..." if len(ks) > 8 else "")
        return f"plane(s) at {shown} mm{self._ct(ks)}"

    def reason(self, k: int, why: str, sp2) -> str:
        """Shapely's reason with its in-plane point ``[row_mm col_mm]`` in patient mm."""
        if self.to_patient is None:
            return why

        def repl(m):
            rc = np.array([[float(m.group(1)) / sp2[0], float(m.group(2)) / sp2[1]]])
            x, y, z = self.to_patient(k, rc)[0]
            return f" at ({x:.1f}, {y:.1f}, {z:.1f}) mm"

        return re.sub(r"\[(\S+) (\S+)\]", repl, why)
