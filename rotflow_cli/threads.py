"""The command's process runs numpy with one BLAS thread.

Loading numpy starts OpenBLAS's thread pool, one thread per further core, and its idle
threads spin before they sleep: some 0.15 s of CPU on another core for each ``rotflow``
process, and again after a fork, where nothing of rotflow needs BLAS (benchmarks/RESULTS.md,
"Speed (25.3), third pass"). The command imports this module before anything imports numpy;
a value the user set is kept, and ``import rotflow_cli`` as a library changes nothing.
"""

from __future__ import annotations

import os
import sys

__all__ = ["one_blas_thread"]


def one_blas_thread() -> None:
    """Ask for one OpenBLAS thread, when numpy is not loaded yet and the user chose none."""
    if "numpy" not in sys.modules:
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


one_blas_thread()
