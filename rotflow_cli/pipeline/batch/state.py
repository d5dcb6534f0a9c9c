"""The resume state of a batch in its output folder, and which cases a rerun skips.

Resume rules (see docs/batch.md, *Resume*):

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
import json
import os
import re
import stat
from pathlib import Path

from rotflow_cli import __version__
from rotflow_cli.errors import OutputError
from rotflow_cli.io.atomic import atomic_path, compound_suffix
from rotflow_cli.pipeline.batch.cases import Case, FillOptions, holes_apply, overlap_applies

__all__ = [
    "SUMMARY_JSON",
    "SUMMARY_CSV",
    "STATE_FILE",
    "LOCK_FILE",
]

SUMMARY_JSON = "batch_summary.json"
SUMMARY_CSV = "batch_summary.csv"
STATE_FILE = ".rotflow_batch_state.jsonl"
LOCK_FILE = ".rotflow_batch.lock"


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
    opts = options.for_case(case).as_dict()
    if not holes_apply(case.input):
        opts.pop("holes")  # label images and SEGs ignore --holes: it must not redo them
    if not overlap_applies(case):
        opts.pop("overlap", None)  # nor do label images, or DICOM outputs, --overlap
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
