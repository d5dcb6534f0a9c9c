"""``qa compare --manifest``: many pairs compared, one row per case and structure, and per
structure the mean, median and IQR of each metric.

The manifest is a CSV with columns ``reference,test`` and optional ``ct,drawn`` (and
``case``, a name; default the row's test file name), paths relative to the manifest's
folder. Cases run in worker processes as ``batch`` runs them; each finished case is
appended to a state file beside the cohort CSV, so a rerun of the same command skips the
cases whose inputs and options have not changed.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from rotflow_cli.errors import InputError, OutputError
from rotflow_cli.pipeline.qa.comparison import CSV_FIELDS

__all__ = ["CohortCase", "METRICS", "read_pairs", "state_path", "run_cohort", "summarise", "COHORT_FIELDS"]

log = logging.getLogger(__name__)

#: The metrics summarised per structure (the box plots of the report).
METRICS = ("dice", "hd95_mm", "msd_mm", "surface_dice", "apl_mm", "volume_ref_ml", "volume_test_ml")
COHORT_FIELDS = ("case", "reference", "test") + CSV_FIELDS


@dataclass(frozen=True)
class CohortCase:
    case: str
    reference: str
    test: str
    ct: str | None = None
    drawn: str | None = None


def read_pairs(manifest: Path | str) -> list[CohortCase]:
    """The cases of a manifest CSV (``reference,test[,ct,drawn,case]``); paths relative to it."""
    manifest = Path(manifest)
    try:
        text = manifest.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{manifest}: the manifest cannot be read: {exc}") from exc
    reader = csv.DictReader(text.splitlines())
    fields = [(f or "").strip().lower() for f in (reader.fieldnames or [])]
    missing = [c for c in ("reference", "test") if c not in fields]
    if missing:
        raise InputError(f"{manifest}: the manifest needs columns reference,test (optional ct, drawn, case); "
                         f"missing {', '.join(missing)}")
    unknown = [f for f in fields if f not in ("reference", "test", "ct", "drawn", "case")]
    if unknown:
        raise InputError(f"{manifest}: unknown column(s) {', '.join(unknown)} (reference, test, ct, drawn, case)")
    base = manifest.parent
    cases, seen = [], set()
    for line, row in enumerate(reader, start=2):
        row = {(k or "").strip().lower(): (v or "").strip() for k, v in row.items()}

        def path(col, row=row, line=line):
            v = row.get(col, "")
            if not v:
                return None
            p = Path(v) if Path(v).is_absolute() else base / v
            if not p.exists():
                raise InputError(f"{manifest}, line {line}: {col} {v}: no such file")
            return str(p)

        ref, test = path("reference"), path("test")
        if ref is None or test is None:
            raise InputError(f"{manifest}, line {line}: reference and test are both needed")
        name = row.get("case") or Path(test).name
        if name in seen:
            name = f"{name} (line {line})"
        seen.add(name)
        cases.append(CohortCase(name, ref, test, path("ct"), path("drawn")))
    if not cases:
        raise InputError(f"{manifest}: the manifest has no rows")
    return cases


def state_path(cohort_csv: Path | str) -> Path:
    """The resume state of a cohort CSV: ``.NAME.rotflow_cohort.jsonl`` beside it."""
    p = Path(cohort_csv)
    return p.with_name(f".{p.name}.rotflow_cohort.jsonl")


def _stamp(path: str | None) -> list:
    if path is None:
        return []
    p = Path(path)
    files = sorted(p.iterdir()) if p.is_dir() else [p]
    return [str(p.resolve())] + [[f.name, f.stat().st_size, f.stat().st_mtime_ns] for f in files if f.is_file()]


def _key(case: CohortCase, options: dict) -> str:
    from rotflow_cli import __version__

    stamps = [_stamp(getattr(case, k)) for k in ("reference", "test", "ct", "drawn")]
    return json.dumps([case.case, stamps, options, __version__], sort_keys=True, default=repr)


def _score(case: CohortCase, options: dict) -> list[dict]:
    """One case's rows (run in a worker process)."""
    from rotflow_cli.pipeline.qa.compare import compare_files

    result = compare_files(case.reference, case.test, ct=case.ct, drawn=case.drawn, **options)
    return [{"case": case.case, "reference": case.reference, "test": case.test, **row}
            for row in result.csv_rows()]


def run_cohort(
    cases: Sequence[CohortCase],
    state: Path,
    *,
    jobs: int = 1,
    options: dict | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[list[dict], list[tuple[str, str]]]:
    """Score every case (``jobs`` worker processes), reusing the rows ``state`` recorded for a
    case whose inputs and options are unchanged. Returns the rows (in manifest order) and the
    failed cases ``(case, message)``."""
    options = dict(options or {})
    done: dict[str, list[dict]] = {}
    if state.exists():
        for ln in state.read_text(encoding="utf-8").splitlines():
            try:
                rec = json.loads(ln)
                done[rec["key"]] = rec["rows"]
            except (ValueError, KeyError):
                continue  # a line cut short by a crash
    keys = [_key(c, options) for c in cases]
    todo = [i for i, k in enumerate(keys) if k not in done]
    if len(todo) < len(cases):
        log.info("resuming: %d of %d case(s) done already", len(cases) - len(todo), len(cases))
    failed: list[tuple[str, str]] = []
    finished = len(cases) - len(todo)
    try:
        fh = open(state, "a", encoding="utf-8")  # noqa: SIM115 - closed by the with below
    except OSError as exc:  # a read-only file system, no permission: before any case is scored
        raise OutputError(f"{state}: the cohort's resume state cannot be written beside its CSV: "
                          f"{exc.strerror or exc}") from exc
    with fh:

        def record(i, rows):
            done[keys[i]] = rows
            fh.write(json.dumps({"key": keys[i], "case": cases[i].case, "rows": rows}) + "\n")
            fh.flush()
            os.fsync(fh.fileno())

        if jobs <= 1 or len(todo) <= 1:
            for n, i in enumerate(todo, start=1):
                try:
                    record(i, _score(cases[i], options))
                except (InputError, OSError, ValueError) as exc:
                    failed.append((cases[i].case, str(exc)))
                if progress:
                    progress(finished + n, len(cases))
        else:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor, as_completed

            with ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
                futures = {pool.submit(_score, cases[i], options): i for i in todo}
                for n, fut in enumerate(as_completed(futures), start=1):
                    i = futures[fut]
                    try:
                        record(i, fut.result())
                    except Exception as exc:  # noqa: BLE001 - a worker's error is that case's failure
                        failed.append((cases[i].case, str(exc)))
                    if progress:
                        progress(finished + n, len(cases))
    rows = [r for k in keys if k in done for r in done[k]]
    return rows, failed


def _number(x) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return math.nan
    return v


def summarise(rows: Sequence[dict]) -> dict[str, dict[str, dict]]:
    """Per structure name and metric: ``n``, ``mean``, ``median``, ``q1``, ``q3``, ``iqr``
    over the cases where the metric is defined."""
    names: dict[str, list[dict]] = {}
    for r in rows:
        names.setdefault(str(r["name"]), []).append(r)
    out = {}
    for name, rs in names.items():
        out[name] = {}
        for m in METRICS:
            v = np.array([_number(r.get(m)) for r in rs])
            v = v[np.isfinite(v)]
            if v.size == 0:
                out[name][m] = {"n": 0, "mean": None, "median": None, "q1": None, "q3": None, "iqr": None}
                continue
            q1, med, q3 = (float(x) for x in np.percentile(v, [25, 50, 75]))
            out[name][m] = {"n": int(v.size), "mean": round(float(v.mean()), 6), "median": round(med, 6),
                            "q1": round(q1, 6), "q3": round(q3, 6), "iqr": round(q3 - q1, 6)}
    return out


def summary_lines(summary: dict) -> list[str]:
    """The table printed: per structure, median [IQR] of Dice, HD95, MSD, surface Dice, APL."""
    out = []
    for name, ms in summary.items():
        cells = []
        for m, label in (("dice", "Dice"), ("hd95_mm", "HD95"), ("msd_mm", "MSD"), ("surface_dice", "sDice"),
                         ("apl_mm", "APL")):
            s = ms[m]
            cells.append(f"{label} n/a" if s["n"] == 0 else
                         f"{label} {s['median']:.3g} [{s['q1']:.3g}-{s['q3']:.3g}]")
        n = max(ms[m]["n"] for m in METRICS)
        out.append(f"{name[:28]:<28} ({n} case{'s' if n != 1 else ''})  " + "  ".join(cells))
    return out


def cohort_dict(rows, summary, failed) -> dict:
    return {"cases": list(rows), "summary": summary,
            "failed": [{"case": c, "error": e} for c, e in failed]}


def case_dicts(cases: Sequence[CohortCase]) -> list[dict]:
    return [asdict(c) for c in cases]
