"""Where the cases of a batch run: worker processes on this machine, or a Dask cluster.

Both have the same small interface (``jobs``, ``threads``, ``window``, ``submit``,
``wait``, ``is_lost_worker``, ``settle``, ``abort``, ``close``) that the run loop uses.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading
import time

from rotflow_cli.errors import InputError

__all__ = [
    "CONNECT_TIMEOUT",
]

log = logging.getLogger(__name__)

#: how long to try to reach a Dask scheduler before giving up
CONNECT_TIMEOUT = "20s"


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


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - macOS, Windows
        return os.cpu_count() or 1
