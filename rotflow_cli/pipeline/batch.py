"""Fill many cases: discovery (folder or CSV manifest), resume, parallel executors, summary.

A *case* is one input and its output. :func:`discover_cases` builds the list,
:func:`run_batch` decides which cases are already complete, runs the others in worker
processes (:class:`concurrent.futures.ProcessPoolExecutor`) or on a Dask distributed
cluster, records each finished case in a state file, and writes ``batch_summary.json``
and ``batch_summary.csv`` to the output folder.

Resume rules (see README, *Batch*):

- An output that exists was renamed into place whole (every output is written to a
  temporary name beside it first), so it is complete.
- Every finished case is appended to ``OUTPUT_DIR/.rotflow_batch_state.jsonl`` with the
  input's size and mtime (and the CT folder's, for RTSTRUCT rows) and the fill options.
  A rerun skips a case whose output exists and whose record matches; when the input or
  the options changed, the case is redone and its output replaced.
- An output that exists without a record (written by something else, or by a run killed
  between the rename and the record) is kept and the case skipped: batch never replaces
  a file it has no record of writing unless ``force`` is given.
- ``force`` redoes every case.
- Leftover temporary files ``.<name>.<hex8>.tmp.<ext>`` beside an output, from an
  interrupted run, are removed before the case runs.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import logging
import os
import re
import signal
import stat
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from rotflow_cli import __version__
from rotflow_cli.errors import InputError, OutputError, RotflowError
from rotflow_cli.geometry.correspondence import Correspondence
from rotflow_cli.geometry.interpolate import Method
from rotflow_cli.io.atomic import atomic_path, compound_suffix, is_dicom
from rotflow_cli.io.images import READ_SUFFIXES
from rotflow_cli.io.labelnames import sidecar_path

__all__ = [
    "Case",
    "FillOptions",
    "BatchResult",
    "discover_cases",
    "read_manifest",
    "find_cases",
    "run_case",
    "run_batch",
    "SUMMARY_JSON",
    "SUMMARY_CSV",
    "STATE_FILE",
]

log = logging.getLogger(__name__)

SUMMARY_JSON = "batch_summary.json"
SUMMARY_CSV = "batch_summary.csv"
STATE_FILE = ".rotflow_batch_state.jsonl"
LOCK_FILE = ".rotflow_batch.lock"
SUMMARY_FIELDS = (
    "input", "output", "status", "seconds", "structures_filled", "filled_slices", "error",
    "note",
)
#: input extension -> output extension for formats that are read but not written
_OUTPUT_SUFFIX = {".mhd": ".mha", ".nhdr": ".nrrd"}
_POLL = 0.1
#: how long to try to reach a Dask scheduler before giving up
CONNECT_TIMEOUT = "20s"


@dataclass(frozen=True)
class Case:
    """One input to fill and where its output goes.

    Attributes
    ----------
    input : Path
        Label image or RTSTRUCT, absolute.
    output : Path
        Output file, absolute.
    ct : Path or None
        CT series folder, for an RTSTRUCT input.
    name : str
        Short name for messages: the path relative to the input folder, or the
        manifest's input cell.
    """

    input: Path
    output: Path
    ct: Path | None = None
    name: str = ""

    def __post_init__(self):
        object.__setattr__(self, "input", Path(self.input))
        object.__setattr__(self, "output", Path(self.output))
        if self.ct is not None:
            object.__setattr__(self, "ct", Path(self.ct))
        if not self.name:
            object.__setattr__(self, "name", self.input.name)


@dataclass(frozen=True)
class FillOptions:
    """The fill options shared by every case of a batch (those of ``rotflow fill``)."""

    axis: str = "auto"
    method: Method = Method.ROTATIONAL
    correspondence: Correspondence = Correspondence.SHIFT
    labels: tuple[int, ...] | None = None
    every: int | None = None
    #: RTSTRUCT cases only: how generated contours write holes ("xor" or "keyhole").
    holes: str | None = None

    def __post_init__(self):
        from rotflow_cli.pipeline.images import parse_axis

        axis = str(self.axis).lower()
        parse_axis(axis)  # raises AxisError on a bad value
        object.__setattr__(self, "axis", axis)
        try:
            object.__setattr__(self, "method", Method(self.method))
        except ValueError as exc:
            raise ValueError(
                f"method must be one of {[m.value for m in Method]}, not {self.method!r}"
            ) from exc
        try:
            object.__setattr__(self, "correspondence", Correspondence(self.correspondence))
        except ValueError as exc:
            raise ValueError(
                "correspondence must be one of "
                f"{[c.value for c in Correspondence]}, not {self.correspondence!r}"
            ) from exc
        if self.labels is not None:
            object.__setattr__(self, "labels", tuple(sorted({int(v) for v in self.labels})))
        if self.holes not in (None, "xor", "keyhole"):
            raise ValueError(f"holes must be 'xor' or 'keyhole', not {self.holes!r}")
        object.__setattr__(self, "holes", self.holes or "xor")  # the default, said or not

    def as_dict(self) -> dict:
        """Plain JSON-able form, as recorded in the state file."""
        return {
            "axis": self.axis,
            "method": self.method.value,
            "correspondence": self.correspondence.value,
            "labels": list(self.labels) if self.labels is not None else None,
            "every": self.every,
            "holes": self.holes,
        }


# --------------------------------------------------------------------------- discovery


def _output_name(rel: Path) -> Path:
    suffix = compound_suffix(rel)
    if suffix in _OUTPUT_SUFFIX:
        return rel.with_name(rel.name[: -len(suffix)] + _OUTPUT_SUFFIX[suffix])
    return rel


def find_cases(folder: Path | str, output_dir: Path | str, *, pattern: str | None = None) -> list[Case]:
    """Every label image in ``folder`` that matches ``pattern``, one case each.

    Parameters
    ----------
    folder : Path
        Folder of label images.
    output_dir : Path
        Outputs get the same path relative to ``output_dir`` as the input has relative to
        ``folder`` (``.mhd`` becomes ``.mha`` and ``.nhdr`` becomes ``.nrrd``, which
        rotflow reads but does not write).
    pattern : str, optional
        Glob relative to ``folder``; ``**`` recurses (``**/*.nii.gz``). Default ``*``.
        Only files with a label image extension are taken; hidden files (names starting
        with ``.``, such as temporary files) and files inside ``output_dir`` never are.

    Raises
    ------
    InputError
        The folder does not exist, the pattern is invalid, or nothing matches.
    """
    folder = Path(folder).resolve()
    output_dir = Path(output_dir).resolve()
    pattern = pattern or "*"
    if not folder.is_dir():
        raise InputError(f"{folder}: no such folder")
    if folder == output_dir:
        raise InputError(f"{folder}: the output folder is the input folder; choose another")
    try:
        matches = sorted(folder.glob(pattern))
    except (ValueError, NotImplementedError) as exc:
        raise InputError(f"--pattern {pattern!r}: {exc}") from exc
    cases = []
    for path in matches:
        rel = path.relative_to(folder)
        if any(part.startswith(".") for part in rel.parts) or not path.is_file():
            continue
        if compound_suffix(path) not in READ_SUFFIXES:
            continue
        if output_dir in path.parents or output_dir in path.resolve().parents:
            continue
        cases.append(Case(input=path, output=output_dir / _output_name(rel), name=str(rel)))
    if not cases:
        raise InputError(
            f"{folder}: no label images ({', '.join(READ_SUFFIXES)}) match --pattern {pattern!r}"
        )
    return cases


def read_manifest(manifest: Path | str, output_dir: Path | str) -> list[Case]:
    """Cases from a CSV manifest with rows ``input,output[,ct]``.

    An optional header row starting with ``input`` is skipped, as are blank rows and
    rows whose first cell starts with ``#``. Relative ``input`` and ``ct`` paths are
    relative to the manifest's folder; relative ``output`` paths are relative to
    ``output_dir``.

    Raises
    ------
    InputError
        The manifest cannot be read, a row has the wrong number of cells or an empty
        cell, two rows write the same output, or there are no rows.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> _ = (d / "m.csv").write_text("input,output\\na.nii.gz,filled/a.nii.gz\\n")
    >>> [c.output.relative_to(d / "out").as_posix() for c in read_manifest(d / "m.csv", d / "out")]
    ['filled/a.nii.gz']
    """
    manifest = Path(manifest).resolve()
    output_dir = Path(output_dir).resolve()
    try:
        text = manifest.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{manifest}: cannot be read as a CSV manifest: {exc}") from exc
    base = manifest.parent
    cases: list[Case] = []
    seen: dict[Path, int] = {}
    for lineno, row in enumerate(csv.reader(io.StringIO(text)), start=1):
        cells = [c.strip() for c in row]
        if not any(cells) or cells[0].startswith("#"):
            continue
        if lineno == 1 and cells[0].lower() == "input":
            continue
        while cells and not cells[-1] and len(cells) > 2:
            cells.pop()
        if len(cells) not in (2, 3) or not cells[0] or not cells[1]:
            raise InputError(
                f"{manifest}, line {lineno}: expected 'input,output[,ct]', got {','.join(row)!r}"
            )
        inp = base / cells[0]
        out = output_dir / cells[1]
        ct = base / cells[2] if len(cells) == 3 and cells[2] else None
        out = Path(os.path.normpath(out))
        if out in seen:
            raise InputError(
                f"{manifest}, line {lineno}: output {out} is also the output of line {seen[out]}"
            )
        seen[out] = lineno
        cases.append(Case(input=Path(os.path.normpath(inp)), output=out,
                          ct=Path(os.path.normpath(ct)) if ct else None, name=cells[0]))
    if not cases:
        raise InputError(f"{manifest}: the manifest has no cases")
    return cases


def discover_cases(
    input: Path | str, output_dir: Path | str, *, pattern: str | None = None
) -> list[Case]:
    """Cases from a folder (:func:`find_cases`) or a ``.csv`` manifest (:func:`read_manifest`)."""
    path = Path(input)
    if path.is_dir():
        return find_cases(path, output_dir, pattern=pattern)
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    if path.suffix.lower() != ".csv":
        raise InputError(f"{path}: batch input is a folder of label images or a .csv manifest")
    if pattern is not None:
        raise InputError("--pattern applies to a folder input, not a manifest")
    return read_manifest(path, output_dir)


# --------------------------------------------------------------------------- one case


class _ListHandler(logging.Handler):
    def __init__(self):
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record):
        with contextlib.suppress(Exception):
            self.messages.append(record.getMessage())


def _structures_filled(result) -> tuple[int | None, int | None]:
    """(structures with filled slices, filled slices) of a label image or RTSTRUCT result."""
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

    ``threads`` caps the threads the fill of one label image uses (labels in parallel;
    the result does not depend on it), so that parallel cases do not oversubscribe the
    cores.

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
        case.output.parent.mkdir(parents=True, exist_ok=True)
        result = fill_any(
            case.input, case.output, axis=options.axis, method=options.method,
            correspondence=options.correspondence,
            labels=list(options.labels) if options.labels is not None else None,
            ct_dir=str(case.ct) if case.ct else None, rois=[], force=force, every=options.every,
            holes=options.holes if is_dicom(case.input) else None,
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


# --------------------------------------------------------------------------- resume state


def _stat(path: Path | None, exclude: frozenset[str] = frozenset()) -> dict | None:
    """Size and modification time of a file; of a folder (a CT series), over its files, so
    that a slice edited, added or removed in place is seen. Files a batch writes there
    (``exclude``: outputs and their sidecars, given as real paths; hidden, temporary and
    summary files) are not the series and are left out."""
    if path is None:
        return None
    try:
        st = os.stat(path)
        if not stat.S_ISDIR(st.st_mode):
            return {"size": st.st_size, "mtime_ns": st.st_mtime_ns}
        files = [
            e.stat() for e in os.scandir(path)
            if e.is_file() and not e.name.startswith(".") and ".tmp" not in e.name
            and e.name not in (SUMMARY_JSON, SUMMARY_CSV) and os.path.realpath(e.path) not in exclude
        ]
    except OSError:
        return None
    return {
        "files": len(files),
        "size": sum(f.st_size for f in files),
        "mtime_ns": max((f.st_mtime_ns for f in files), default=st.st_mtime_ns),
    }


def _identity(path: Path) -> tuple | None:
    """Which file is at ``path`` now (inode, size, mtime), or None."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return (st.st_ino, st.st_size, st.st_mtime_ns)


def _fingerprint(case: Case, options: FillOptions, exclude: frozenset[str] = frozenset()) -> dict:
    opts = options.as_dict()
    if not is_dicom(case.input):
        opts.pop("holes")  # label images ignore --holes: it must not redo them
    return {
        "input": str(case.input),
        "input_stat": _stat(case.input),
        "ct": str(case.ct) if case.ct else None,
        "ct_stat": _stat(case.ct, exclude),
        "options": opts,
        "rotflow": __version__,  # another version may fill differently: redo
    }


def _read_state(path: Path) -> dict[str, dict]:
    """Latest record per output; a torn last line (killed mid-write) is ignored."""
    records: dict[str, dict] = {}
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        return records
    except OSError as exc:
        raise OutputError(f"{path}: cannot read the batch state: {exc}") from exc
    for line in lines:
        try:
            rec = json.loads(line)
            records[rec["output"]] = rec
        except (ValueError, KeyError, TypeError):
            continue
    return records


class _StateLog:
    """Append-only record of finished cases, flushed and synced after each."""

    def __init__(self, path: Path):
        self.path = path
        self.records = _read_state(path)
        self._fh = open(path, "a", encoding="utf-8")

    def add(self, rec: dict) -> None:
        self.records[rec["output"]] = rec
        self._fh.write(json.dumps(rec, sort_keys=True) + "\n")
        self._fh.flush()
        with contextlib.suppress(OSError):
            os.fsync(self._fh.fileno())

    def close(self, *, compact: bool) -> None:
        self._fh.close()
        if compact:
            with atomic_path(self.path) as tmp:
                tmp.write_text(
                    "".join(json.dumps(r, sort_keys=True) + "\n" for r in self.records.values()),
                    encoding="utf-8",
                )


def _temp_files(output: Path) -> list[Path]:
    """Leftover temporary files of :func:`atomic_path` for ``output``."""
    pat = re.compile(
        rf"^\.{re.escape(output.name)}\.[0-9a-f]{{8}}\.tmp{re.escape(compound_suffix(output))}$"
    )
    try:
        return [p for p in output.parent.iterdir() if pat.match(p.name)]
    except OSError:
        return []


def _remove_temp_files(output: Path) -> int:
    n = 0
    for tmp in _temp_files(output):
        with contextlib.suppress(OSError):
            tmp.unlink()
            n += 1
    return n


@contextlib.contextmanager
def _lock(output_dir: Path):
    """One batch at a time per output folder (advisory lock, where the OS has one)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows
        yield
        return
    fh = open(output_dir / LOCK_FILE, "a")
    try:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            raise OutputError(
                f"{output_dir}: another rotflow batch is writing to this folder"
            ) from exc
        yield
    finally:
        fh.close()


# --------------------------------------------------------------------------- executors


def _init_worker(level: int) -> None:
    # Ctrl-C reaches the whole process group; the parent decides what stops.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    logging.basicConfig(level=level, format="rotflow: %(levelname)s: %(message)s")
    threading.Thread(target=_exit_with_parent, args=(os.getppid(),), daemon=True).start()


def _exit_with_parent(parent: int) -> None:
    """Stop this worker when the batch process is gone (killed with SIGKILL, say).

    A case cut short leaves only its hidden temporary file, which the next run removes.
    """
    while os.getppid() == parent:
        time.sleep(0.5)
    os._exit(1)


class _LocalExecutor:
    """Worker processes on this machine (spawned, so no state leaks from the parent)."""

    def __init__(self, jobs: int):
        self.jobs = jobs
        #: threads per case: one. Threads inside a fill measured slower than one (the
        #: GIL; see fill_volume), so the cores are used by worker processes only.
        self.threads = 1
        #: cases in flight at once: a worker process that dies takes only these with it
        self.window = jobs + 1
        self._pool = None
        self._new_pool()

    @staticmethod
    def wait(futures: list, timeout: float) -> list:
        from concurrent.futures import FIRST_COMPLETED
        from concurrent.futures import wait as wait_futures

        if not futures:
            return []
        return list(wait_futures(futures, timeout=timeout, return_when=FIRST_COMPLETED).done)

    def _new_pool(self):
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self._pool = ProcessPoolExecutor(
            max_workers=self.jobs, mp_context=multiprocessing.get_context("spawn"),
            initializer=_init_worker, initargs=(logging.getLogger().getEffectiveLevel(),),
        )

    def settle(self) -> None:
        """After a worker process died: wait until the broken pool's other workers are
        gone too (the pool fails their futures first and terminates them after), so
        that no worker of it can still rename an output into place; then start a new
        pool."""
        if getattr(self._pool, "_broken", False):
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._new_pool()

    def submit(self, fn, *args, **kwargs):
        from concurrent.futures.process import BrokenProcessPool

        try:
            return self._pool.submit(fn, *args, **kwargs)
        except BrokenProcessPool:
            self.settle()
            return self._pool.submit(fn, *args, **kwargs)

    @staticmethod
    def is_lost_worker(exc: BaseException) -> bool:
        from concurrent.futures.process import BrokenProcessPool

        return isinstance(exc, BrokenProcessPool)

    def abort(self) -> None:
        """Cancel what has not started and stop the workers now."""
        pool = self._pool
        for p in list(getattr(pool, "_processes", {}).values()):
            with contextlib.suppress(Exception):
                p.terminate()
        pool.shutdown(wait=True, cancel_futures=True)

    def close(self) -> None:
        self._pool.shutdown(wait=True)


class _DaskExecutor:
    """Cases as tasks on a Dask distributed cluster (``dask scheduler`` / ``dask worker``)."""

    def __init__(self, address: str):
        try:
            from dask.distributed import Client
        except ImportError as exc:
            raise InputError(
                "--scheduler needs Dask distributed: pip install 'rotflow_cli[distributed]'"
            ) from exc
        try:
            self.client = Client(address, timeout=CONNECT_TIMEOUT, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            raise InputError(f"--scheduler {address}: cannot connect: {exc}") from exc
        self.jobs = max(1, sum(self.client.nthreads().values()))
        #: one thread per case: workers are meant to run one process per core
        self.threads = 1
        #: every case is submitted at once; the scheduler feeds its workers
        self.window = float("inf")

    @staticmethod
    def wait(futures: list, timeout: float) -> list:
        done = [f for f in futures if f.done()]
        if not done:
            time.sleep(timeout)
        return done

    def submit(self, fn, *args, **kwargs):
        return self.client.submit(fn, *args, pure=False, **kwargs)

    @staticmethod
    def is_lost_worker(exc: BaseException) -> bool:
        return False  # the scheduler already reschedules tasks of lost workers

    def settle(self) -> None:
        return None

    def abort(self) -> None:
        # Tasks already running on a worker finish (their output is renamed into place
        # whole, or not at all); the others are dropped.
        return None

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.client.close()


# --------------------------------------------------------------------------- batch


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


def _plan(
    case: Case, options: FillOptions, records: dict, force: bool, exclude: frozenset[str] = frozenset()
) -> tuple[str, str, dict | None]:
    """``("run", note, None)`` with force flag in note, or ``("skip", note, record)``."""
    out = case.output
    if force:
        return "run-force", "", None
    if not out.exists():
        return "run", "", None
    rec = records.get(str(out))
    if rec is None:
        return "skip", "output exists without a batch record; kept (--force to redo)", None
    fp = _fingerprint(case, options, exclude)
    if rec.get("fingerprint") == fp:
        return "skip", "", rec
    changed = [k for k in ("input", "input_stat", "ct", "ct_stat", "options", "rotflow")
               if rec.get("fingerprint", {}).get(k) != fp[k]]
    return "run-force", f"redone: {', '.join(changed)} changed", None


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
    output_dir.mkdir(parents=True, exist_ok=True)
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


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - macOS, Windows
        return os.cpu_count() or 1
