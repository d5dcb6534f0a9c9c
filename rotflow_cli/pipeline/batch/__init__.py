"""Fill many cases: discovery (folder or CSV manifest), resume, parallel executors, summary.

A *case* is one input and its output. :func:`discover_cases` builds the list,
:func:`run_batch` decides which cases are already complete, runs the others in worker
processes (:class:`concurrent.futures.ProcessPoolExecutor`) or on a Dask distributed
cluster, records each finished case in a state file, and writes ``batch_summary.json``
and ``batch_summary.csv`` to the output folder.

Modules, in the order a batch uses them: :mod:`.cases` (cases and their shared fill
options), :mod:`.state` (the resume state and which cases a rerun skips; the resume
rules are in its docstring), :mod:`.executors` (local processes, Dask), :mod:`.worker`
(one case in a worker), :mod:`.run` (the run loop and the summary). The public names are
re-exported here; code that replaces one for a test patches it in the module that uses it
(``run.run_case``, ``state.__version__``).
"""

from rotflow_cli.pipeline.batch.cases import (
    Case,
    FillOptions,
    discover_cases,
    find_cases,
    read_manifest,
)
from rotflow_cli.pipeline.batch.run import BatchResult, run_batch
from rotflow_cli.pipeline.batch.state import STATE_FILE, SUMMARY_CSV, SUMMARY_JSON
from rotflow_cli.pipeline.batch.worker import run_case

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
