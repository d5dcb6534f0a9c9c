"""The labels of one fill shared among forked processes (``workers``).

Labels are filled independently, so each process computes the fills of its share of
them and sends them back; the caller applies them in label order, so the result is the
same for any number of processes. Threads do not help (the work is many small numpy
calls that hold the GIL: 0.8 s with one thread, 1.6-1.9 s with two on the speed
reference case); processes do, on free cores (benchmarks/RESULTS.md).

Processes are forked (they start with the caller's memory, copy-on-write, nothing to
pickle but the results, sent back through a pipe); where fork is not available the labels
are filled in this process. A share that fails (an error in its labels, a process that
dies) is filled again here, so the error raised is the one a fill in one process raises.
``os.fork`` and a pipe, not :mod:`multiprocessing`: importing that costs 30 ms of CPU a
``rotflow fill``, for what two system calls do here (benchmarks/RESULTS.md, "Speed
(25.3), third pass").
"""

from __future__ import annotations

import logging
import os
import pickle
import sys
from collections.abc import Callable, Sequence

__all__ = ["available_cores", "default_workers", "run_shared"]

log = logging.getLogger(__name__)


def available_cores() -> int:
    """Cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def shares(items: Sequence, costs: Sequence[float], n: int) -> list[list]:
    """``items`` in ``n`` shares of about equal cost (largest first, each to the cheapest
    share so far), each share in the order of ``items``."""
    load = [0.0] * n
    member: list[list[int]] = [[] for _ in range(n)]
    for i in sorted(range(len(items)), key=lambda i: (-costs[i], i)):
        s = min(range(n), key=lambda s: (load[s], s))
        load[s] += costs[i]
        member[s].append(i)
    return [[items[i] for i in sorted(m)] for m in member if m]


def default_workers() -> int:
    """Processes of a ``rotflow fill``: 2 on 2 cores or more (measured there), else 1."""
    return min(2, available_cores())


def run_shared(job: Callable, items: Sequence, costs: Sequence[float], workers: int, *, min_share: float = 0.0) -> list:
    """``[job(item) for item in items]``, the items shared among ``workers`` processes
    (this one and ``workers - 1`` forked ones) by ``costs``; fewer processes when a share
    would cost less than ``min_share`` (starting a process costs too)."""
    workers = min(int(workers), len(items), max(1, int(sum(costs) // min_share)) if min_share > 0 else len(items))
    if workers <= 1 or not hasattr(os, "fork"):
        return [job(item) for item in items]
    mine, *theirs = shares(list(items), list(costs), workers)
    children = [(_fork(job, share), share) for share in theirs]
    results = {}
    try:
        for item in mine:
            try:
                results[item] = job(item)
            except Exception:  # raised again below, in the order of items
                break
    finally:
        for (pid, fd), share in children:
            status, value = _collect(pid, fd)
            if status == "ok":
                results.update(zip(share, value))
            else:
                log.debug("a fill process %s; its share is filled here", "failed" if status == "error" else "died")
    # what is missing (a failed share) is filled here, in order: the first error raised is
    # that of one process
    return [results[item] if item in results else job(item) for item in items]


def _fork(job, share) -> tuple[int, int]:
    """A process doing ``job`` on each of ``share``: its pid and the pipe it answers on."""
    for stream in (sys.stdout, sys.stderr):  # what is buffered is written once, by us
        try:
            stream.flush()
        except (AttributeError, OSError, ValueError):
            pass
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: never returns
        os.close(r)
        code = 0
        try:
            try:
                out = ("ok", [job(item) for item in share])
            except BaseException:  # raised again by the parent, which fills this share itself
                out = ("error", None)
            with os.fdopen(w, "wb") as pipe:
                pipe.write(pickle.dumps(out, protocol=pickle.HIGHEST_PROTOCOL))
        except BaseException:
            code = 1
        finally:
            os._exit(code)  # no teardown, no exit handlers of the parent's, no buffers flushed twice
    os.close(w)
    return pid, r


def _collect(pid: int, fd: int) -> tuple[str, object]:
    """What the process ``pid`` answered on ``fd``: ``("ok", results)``, ``("error", None)``
    or ``("lost", None)`` when it died before answering; the process is waited for."""
    chunks = []
    try:
        with os.fdopen(fd, "rb") as pipe:
            while chunk := pipe.read(1 << 20):
                chunks.append(chunk)
    finally:
        os.waitpid(pid, 0)
    try:
        return pickle.loads(b"".join(chunks)) if chunks else ("lost", None)
    except Exception:  # a partial answer: it died while writing
        return "lost", None
