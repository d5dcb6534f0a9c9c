"""One case of a batch, as a worker process runs it: fill, and a plain row of what happened.
"""

from __future__ import annotations

import contextlib
import logging
import time
import traceback

from rotflow_cli.errors import RotflowError
from rotflow_cli.pipeline.batch.cases import Case, FillOptions, holes_apply, overlap_applies

__all__ = [
    "run_case",
]

log = logging.getLogger(__name__)


class _ListHandler(logging.Handler):
    def __init__(self):
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record):
        with contextlib.suppress(Exception):
            self.messages.append(record.getMessage())


def _structures_filled(result) -> tuple[int | None, int | None]:
    """(structures with filled slices, filled slices) of a label image, SEG or RTSTRUCT result."""
    report = getattr(result, "report", None)
    items, attr = getattr(report, "labels", None), "filled_slices"  # label image: per label
    if items is None:
        items, attr = getattr(result, "rois", None), "filled_planes"  # RTSTRUCT: per ROI
    if items is None:
        return None, None
    counts = [int(getattr(r, attr, 0) or 0) for r in items]
    return sum(1 for n in counts if n), sum(counts)


def _one_line(text: str, limit: int = 300) -> str:
    line = " ".join(str(text).split())
    return line if len(line) <= limit else line[: limit - 3] + "..."


def run_case(
    case: Case, options: FillOptions, *, force: bool = False, threads: int | None = None
) -> dict:
    """Fill one case; never raises for a bad case. Runs in a worker process.

    ``threads`` caps the processes the fill of one label image uses (its labels in
    parallel, ``workers`` of :func:`~rotflow_cli.pipeline.fill.fill_volume`; the result does
    not depend on it), so that parallel cases do not oversubscribe the cores.

    Returns
    -------
    dict
        Plain, picklable: ``input``, ``output``, ``status`` (``"done"`` or
        ``"failed"``), ``seconds``, ``structures_filled``, ``filled_slices``, ``error``
        (one line, empty when done), ``warnings`` (list of logged warnings).
    """
    from rotflow_cli.pipeline.dispatch import fill_any

    start = time.perf_counter()
    handler = _ListHandler()
    pkg = logging.getLogger("rotflow_cli")
    pkg.addHandler(handler)
    propagate, pkg.propagate = pkg.propagate, False
    row = {"case": case.name, "input": str(case.input), "output": str(case.output),
           "status": "failed",
           "structures_filled": None, "filled_slices": None, "error": "", "warnings": []}
    try:
        options = options.for_case(case)  # a manifest row's own options
        case.output.parent.mkdir(parents=True, exist_ok=True)
        result = fill_any(
            case.input, case.output, axis=options.axis, method=options.method,
            correspondence=options.correspondence,
            labels=list(options.labels) if options.labels is not None else None,
            ct_dir=str(case.ct) if case.ct else None, rois=[], force=force, every=options.every,
            order=options.order, spacing=options.spacing, fmt=options.fmt,
            holes=options.holes if holes_apply(case.input) else None,
            overlap=options.overlap if overlap_applies(case) else None,
            **({"workers": threads} if threads else {}),
        )
        row["structures_filled"], row["filled_slices"] = _structures_filled(result)
        row["status"] = "done"
    except RotflowError as exc:
        row["error"] = _one_line(exc)
    except MemoryError:
        row["error"] = "out of memory"
    except Exception as exc:  # a bug, but one case must not stop the batch
        log.debug("case %s failed:\n%s", case.name, traceback.format_exc())
        row["error"] = _one_line(f"internal error: {type(exc).__name__}: {exc}")
    finally:
        pkg.removeHandler(handler)
        pkg.propagate = propagate
    row["warnings"] = [_one_line(m) for m in handler.messages]
    row["seconds"] = round(time.perf_counter() - start, 3)
    return row
