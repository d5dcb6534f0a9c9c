"""Contour QA: ``qa compare`` (two segmentations, structure by structure) and ``qa check``
(drawing errors in one).

Modules: :mod:`.structures` (structures and masks from label images or RTSTRUCTs, shared
by both), :mod:`.comparison` (a comparison and its metrics), :mod:`.compare` and
:mod:`.mixed` (reading the inputs of ``qa compare``), :mod:`.overlap` (exact per-plane
areas of contours compared without a CT), :mod:`.check` (``qa check``: one structure, one
file), with :mod:`.findings` (what it reports), :mod:`.thresholds`, :mod:`.rules` (empty
slices, fragments, isolated pieces, jumps), :mod:`.duplicates` (copied contours) and
:mod:`.consistency` (each slice against its prediction), :mod:`.polygons`
(validity of contours as drawn). The visual report of a comparison is
:mod:`rotflow_cli.pipeline.report`. The public names are re-exported here.
"""

import importlib

#: Where each public name lives; imported on first use, so that ``qa compare`` does not load
#: the check's interpolation engine, nor ``qa check`` the comparison.
_HOME = {
    **dict.fromkeys(["CheckResult", "CheckThresholds", "Finding", "FindingKind", "Severity",
                     "StructureCheck", "check_files", "check_structure"], "check"),
    **dict.fromkeys(["CSV_FIELDS", "Comparison", "SliceComparison", "StructureComparison",
                     "compare_structure", "filled_slices"], "comparison"),
    "compare_files": "compare",
    "polygon_problems": "polygons",
    "Structure": "structures",
    "json_number": "structures",
}


def __getattr__(name: str):
    if name in _HOME:
        return getattr(importlib.import_module(f"{__name__}.{_HOME[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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
