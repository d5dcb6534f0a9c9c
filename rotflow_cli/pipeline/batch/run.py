"""The run loop of a batch: plan, run the cases not complete, survive lost workers and
signals, record each finished case, and write ``batch_summary.json`` and ``.csv``.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import logging
import os
import signal
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from rotflow_cli import __version__
from rotflow_cli.errors import InputError, OutputError
from rotflow_cli.io.atomic import atomic_path
from rotflow_cli.io.labelnames import sidecar_path
from rotflow_cli.pipeline.batch.cases import Case, FillOptions
from rotflow_cli.pipeline.batch.executors import _cores, _DaskExecutor, _LocalExecutor
from rotflow_cli.pipeline.batch.state import (
    STATE_FILE,
    SUMMARY_CSV,
    SUMMARY_JSON,
    _fingerprint,
    _identity,
    _lock,
    _plan,
    _remove_temp_files,
    _StateLog,
)
from rotflow_cli.pipeline.batch.worker import _one_line, run_case

__all__ = [
    "BatchResult",
    "run_batch",
    "SUMMARY_FIELDS",
]

log = logging.getLogger(__name__)

SUMMARY_FIELDS = (
    "input", "output", "status", "seconds", "structures_filled", "filled_slices", "error",
    "note",
)
_POLL = 0.1


@dataclass
class BatchResult:
    """What a batch did.

    Attributes
    ----------
    rows : list of dict
        One per case, in case order: ``input``, ``output``, ``status`` (``done``,
        ``skipped``, ``failed``, or ``cancelled`` for cases not finished when the run
        was interrupted), ``seconds``, ``structures_filled``, ``filled_slices``,
        ``error``, ``note``, ``warnings``.
    interrupted : int or None
        The signal number (``SIGINT``, ``SIGTERM``) that stopped the run, if one did.
    summary_json, summary_csv : Path
    seconds : float
    """

    rows: list[dict]
    interrupted: int | None
    summary_json: Path
    summary_csv: Path
    seconds: float
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def failed(self) -> list[dict]:
        return [r for r in self.rows if r["status"] == "failed"]


class _Stop:
    """Turn SIGINT/SIGTERM into a flag the batch loop polls (main thread only)."""

    def __init__(self):
        self.signum: int | None = None
        self._old: dict[int, object] = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.signum is None:
            log.warning("%s: stopping; cases in progress are abandoned",
                        signal.Signals(signum).name)
        self.signum = signum

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        return False


def _write_summary(output_dir: Path, rows: list[dict], meta: dict) -> tuple[Path, Path]:
    jpath, cpath = output_dir / SUMMARY_JSON, output_dir / SUMMARY_CSV
    doc = dict(meta)
    doc["cases"] = [{k: r.get(k) for k in (*SUMMARY_FIELDS, "warnings")} for r in rows]
    with atomic_path(jpath) as tmp:
        tmp.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=SUMMARY_FIELDS, extrasaction="ignore",
                            lineterminator="\n")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in SUMMARY_FIELDS})
    with atomic_path(cpath) as tmp:
        tmp.write_text(buf.getvalue(), encoding="utf-8")
    return jpath, cpath


def run_batch(
    cases: Iterable[Case],
    output_dir: Path | str,
    *,
    options: FillOptions | None = None,
    jobs: int | None = None,
    scheduler: str | None = None,
    force: bool = False,
    progress: Callable[[dict, int, int], None] | None = None,
) -> BatchResult:
    """Fill ``cases`` in parallel, skipping complete ones, and write the summary.

    Parameters
    ----------
    cases : iterable of Case
    output_dir : Path
        Where ``batch_summary.json``/``.csv`` and the state file go (created if missing).
    options : FillOptions
    jobs : int, optional
        Worker processes on this machine (default: the usable cores). Ignored with
        ``scheduler``.
    scheduler : str, optional
        Address of a Dask distributed scheduler (``tcp://host:8786``): cases run as tasks
        on its workers, which must have rotflow installed and see the same paths.
    force : bool
        Redo every case, replacing existing outputs.
    progress : callable, optional
        ``progress(row, n_finished, n_total)`` after each case finishes or is skipped.

    Returns
    -------
    BatchResult
        Per-case rows and whether a signal interrupted the run. Never raises for a bad
        case; a failed case has ``status == "failed"`` and its ``error``.
    """
    cases = list(cases)
    options = options or FillOptions()
    output_dir = Path(output_dir).resolve()
    if output_dir.exists() and not output_dir.is_dir():
        raise OutputError(f"{output_dir}: output folder is a file")
    try:
        output_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:  # a parent that is a file, a read-only file system, no permission
        raise OutputError(f"{output_dir}: output folder cannot be created: {exc.strerror or exc}") from exc
    seen: dict[Path, str] = {}
    for c in cases:
        if c.output in seen:
            raise InputError(f"{c.name} and {seen[c.output]} would both write {c.output}")
        seen[c.output] = c.name
    started = datetime.now(timezone.utc)
    t0 = time.perf_counter()
    rows: list[dict | None] = [None] * len(cases)
    total, finished = len(cases), 0

    def report(i: int, row: dict) -> None:
        nonlocal finished
        rows[i] = row
        finished += 1
        if progress is not None:
            progress(row, finished, total)

    # What this batch writes, which a CT folder's fingerprint must not count.
    written = frozenset(
        os.path.realpath(p) for c in cases for p in (c.output, sidecar_path(c.output))
    )
    with _lock(output_dir), _Stop() as stop:
        state = _StateLog(output_dir / STATE_FILE)
        todo: list[tuple[int, bool, str]] = []
        for i, case in enumerate(cases):
            _remove_temp_files(case.output)
            if os.path.realpath(case.output) == os.path.realpath(case.input):
                report(i, _row(case, "failed", error=f"{case.output}: output is the input"))
                continue
            action, note, rec = _plan(case, options, state.records, force, written)
            if action == "skip":
                report(i, _row(case, "skipped", note=note,
                               structures_filled=(rec or {}).get("structures_filled"),
                               filled_slices=(rec or {}).get("filled_slices")))
            else:
                todo.append((i, action == "run-force", note))

        def record(i: int, row: dict) -> None:
            if row["status"] == "done":
                state.add({
                    "output": str(cases[i].output),
                    "fingerprint": _fingerprint(cases[i], options, written),
                    "structures_filled": row.get("structures_filled"),
                    "filled_slices": row.get("filled_slices"),
                    "seconds": row.get("seconds"),
                    "rotflow": __version__,
                    "finished": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                })

        executor = None
        running: dict = {}
        before: dict[int, tuple | None] = {}
        queue = deque(i for i, _, _ in todo)
        suspects: deque[int] = deque()  # were running when a worker process died
        alone: set[int] = set()  # suspects re-run with nothing else in flight
        # lost their worker once the run was stopping (SIGTERM reaches the workers
        # too): settled with the cases still running, after the workers are gone
        stopped: list[int] = []
        notes = {i: note for i, _, note in todo}
        forces = {i: f for i, f, _ in todo}

        def renamed(i: int) -> bool:
            """The case's output was renamed into place (whole) since it was submitted."""
            return _identity(cases[i].output) not in (None, before.get(i))

        try:
            if todo and stop.signum is None:
                executor = _DaskExecutor(scheduler) if scheduler else _LocalExecutor(
                    max(1, jobs or _cores())
                )
                log.info("batch: %d case(s) to fill, %d skipped, %d worker(s)",
                         len(todo), total - len(todo), executor.jobs)

            def collect(fut) -> None:
                i = running.pop(fut)
                try:
                    row = fut.result()
                except BaseException as exc:  # the worker, not the case, failed
                    if executor.is_lost_worker(exc) and stop.signum is not None:
                        # most likely killed by the signal that stops the run; whether
                        # it renamed its output first is known once every worker is gone
                        stopped.append(i)
                        return
                    if executor.is_lost_worker(exc) and i not in alone:
                        # which of the running cases killed it is unknown: re-run each
                        # of them on its own
                        suspects.append(i)
                        return
                    what = ("the worker process died while running this case (crash, "
                            "killed, or out of memory)" if i in alone
                            else f"worker lost: {type(exc).__name__}: {exc}")
                    row = _row(cases[i], "failed", error=_one_line(what))
                row["note"] = notes[i]
                record(i, row)
                report(i, row)

            def submit(i: int) -> None:
                before.setdefault(i, _identity(cases[i].output))
                running[executor.submit(run_case, cases[i], options, force=forces[i],
                                        threads=executor.threads)] = i

            while (queue or suspects or running) and stop.signum is None:
                if suspects:
                    if not running:
                        i = suspects.popleft()
                        executor.settle()
                        if renamed(i):
                            # its worker renamed the output into place, then died
                            # before the result came back: done, nothing to re-run
                            _remove_temp_files(cases[i].output)
                            row = _row(cases[i], "done", note=_join(
                                notes[i], "finished just before its worker process died"))
                            record(i, row)
                            report(i, row)
                            continue
                        _remove_temp_files(cases[i].output)  # its dead worker's
                        alone.add(i)
                        submit(i)
                else:
                    while queue and len(running) < executor.window and stop.signum is None:
                        submit(queue.popleft())
                for fut in executor.wait(list(running), _POLL):
                    collect(fut)
        finally:
            if executor is not None:
                if stop.signum is not None or running:
                    for fut in [f for f in running if f.done() and not f.cancelled()]:
                        with contextlib.suppress(Exception):
                            collect(fut)  # finished before the signal was seen
                    for fut in list(running):
                        with contextlib.suppress(Exception):
                            fut.cancel()
                    executor.abort()
                executor.close()
            # every worker is gone now: what is still unsettled was running (or lost its
            # worker) when the run stopped
            for i in [*running.values(), *stopped, *suspects]:
                _remove_temp_files(cases[i].output)
                # renamed into place (whole) by a worker before it stopped, but its
                # result never came back: it is this run's output
                if renamed(i):
                    row = _row(cases[i], "done", note=_join(
                        notes.get(i, ""), "finished while the run was stopping"))
                    record(i, row)
                    report(i, row)
            state.close(compact=stop.signum is None)

        for i, row in enumerate(rows):
            if row is None:
                rows[i] = _row(cases[i], "cancelled", note="interrupted before it finished")
        counts = {s: sum(r["status"] == s for r in rows)
                  for s in ("done", "skipped", "failed", "cancelled")}
        seconds = round(time.perf_counter() - t0, 3)
        meta = {
            "rotflow": __version__,
            "started": started.isoformat(timespec="seconds"),
            "seconds": seconds,
            "options": options.as_dict(),
            "force": force,
            "scheduler": scheduler,
            "interrupted": signal.Signals(stop.signum).name if stop.signum else None,
            "counts": counts,
        }
        jpath, cpath = _write_summary(output_dir, rows, meta)
    return BatchResult(rows=rows, interrupted=stop.signum, summary_json=jpath,
                       summary_csv=cpath, seconds=seconds, counts=counts)


def _row(case: Case, status: str, *, error: str = "", note: str = "",
         structures_filled=None, filled_slices=None) -> dict:
    return {"case": case.name, "input": str(case.input), "output": str(case.output),
            "status": status,
            "seconds": 0.0, "structures_filled": structures_filled,
            "filled_slices": filled_slices, "error": error, "note": note, "warnings": []}


def _join(*notes: str) -> str:
    return "; ".join(n for n in notes if n)
