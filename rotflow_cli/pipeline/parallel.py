"""The labels of one fill shared among forked processes (``workers``).

Labels are filled independently, so each process computes the fills of its share of
them and sends them back; the caller applies them in label order, so the result is the
same for any number of processes. Threads do not help (the work is many small numpy
calls that hold the GIL: 0.8 s with one thread, 1.6-1.9 s with two on the speed
reference case); processes do, on free cores (benchmarks/RESULTS.md).

Processes are forked (they start with the caller's memory, copy-on-write, nothing to
pickle but the results); where fork is not available the labels are filled in this
process. A share that fails (an error in its labels, a process that dies) is filled
again here, so the error raised is the one a fill in one process raises.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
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
    if workers <= 1 or "fork" not in multiprocessing.get_all_start_methods():
        return [job(item) for item in items]
    mine, *theirs = shares(list(items), list(costs), workers)
    ctx = multiprocessing.get_context("fork")
    children = []
    for share in theirs:
        recv, send = ctx.Pipe(duplex=False)
        proc = ctx.Process(target=_child, args=(job, share, send), daemon=True)
        proc.start()
        send.close()
        children.append((proc, recv, share))
    results = {}
    try:
        for item in mine:
            try:
                results[item] = job(item)
            except Exception:  # raised again below, in the order of items
                break
    finally:
        for proc, recv, share in children:
            try:
                status, value = recv.recv()
            except EOFError:  # the process died (killed, out of memory)
                status, value = "lost", None
            recv.close()
            proc.join()
            if status == "ok":
                results.update(zip(share, value))
            else:
                log.debug("a fill process %s; its share is filled here", "failed" if status == "error" else "died")
    # what is missing (a failed share) is filled here, in order: the first error raised is
    # that of one process
    return [results[item] if item in results else job(item) for item in items]


def _child(job, share, conn) -> None:
    try:
        out = ("ok", [job(item) for item in share])
    except BaseException:  # raised again by the parent, which fills this share itself
        out = ("error", None)
    try:
        conn.send(out)
    finally:
        conn.close()
