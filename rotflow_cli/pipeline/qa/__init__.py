"""Contour QA: ``qa compare`` (two segmentations, structure by structure) and ``qa check``
(drawing errors in one).

Modules: :mod:`.structures` (structures and masks from label images or RTSTRUCTs, shared
by both), :mod:`.comparison` (a comparison and its metrics), :mod:`.compare` and
:mod:`.mixed` (reading the inputs of ``qa compare``), :mod:`.check` (the checks),
:mod:`.polygons` (validity of contours as drawn). The visual report of a comparison is
:mod:`rotflow_cli.pipeline.report`. The public names are re-exported here.
"""

from rotflow_cli.pipeline.qa.check import (
    CheckResult,
    CheckThresholds,
    Finding,
    FindingKind,
    Severity,
    StructureCheck,
    check_files,
    check_structure,
)
from rotflow_cli.pipeline.qa.compare import (
    CSV_FIELDS,
    Comparison,
    SliceComparison,
    StructureComparison,
    compare_files,
    compare_structure,
    filled_slices,
)
from rotflow_cli.pipeline.qa.polygons import polygon_problems
from rotflow_cli.pipeline.qa.structures import Structure, json_number

__all__ = [
    "Structure",
    "SliceComparison",
    "StructureComparison",
    "Comparison",
    "CSV_FIELDS",
    "compare_structure",
    "compare_files",
    "filled_slices",
    "Severity",
    "FindingKind",
    "Finding",
    "CheckThresholds",
    "StructureCheck",
    "CheckResult",
    "check_structure",
    "polygon_problems",
    "check_files",
    "json_number",
]
