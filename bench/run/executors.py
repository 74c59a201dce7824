"""Where the scenarios of a run execute: this process, local worker processes, or a Dask cluster.

Executors (``rrbench run --executor NAME``):

- ``processes`` (the default of ``rrbench run``): worker processes, one per core at
  a time unless ``--workers`` says otherwise;
- ``serial``: one worker process at a time, the scenarios in config order;
- ``dask``: a Dask distributed cluster (``--scheduler tcp://HOST:PORT``; without an
  address, a local cluster on the loopback interface); each Dask task runs its
  scenario in a worker process of its own on the Dask worker, under the same
  timeout, and a task whose run is gone is killed. Needs the optional dependency
  ``pip install 'rrbench[dask]'``;
- ``inline``: the methods in the calling process, with no worker and no hard timeout
  (the method loop checks the timeout between steps only). For a debugger or a
  profiler, and for tests that patch plugins in memory; the default of the
  Python API :func:`rrbench.run.runner.run`. The documented exception to the isolation
  below: a plugin runs in the runner's own process.

Isolation, on every executor but ``inline``: each scenario's method runs in a fresh
worker process (a fork of a server that loaded the framework once, so it costs
milliseconds; see ``benchmarks/test_bench_isolation.py``), which checks that the
plugin code it loaded hashes to the scenario's key, and which is a child subreaper
whose every descendant is killed when the scenario ends or times out. The worker
returns the method's answers and what it said about them, read as data only; the
verdict (feasibility, references, metrics, the replay of the integration, the
timing check against the wall and CPU times measured outside the worker) is
computed in a grading process where no plugin code ran (on every executor,
``inline`` included), and the runner alone writes the records.

Timeouts: a scenario with ``timeout`` T [s] gives its method loop T seconds
(checked between steps, keeping the steps done); a worker still in the method
``T + kill_grace(T)`` seconds after the loop began (a step that does not return)
is killed, the scenario is recorded as ``timeout``, and a fresh worker takes
its place. The set-up before it (building the model, which may derive and
compile its code on a first run, closing the start state) and the framework's
grading after it (metrics, optimality gaps against a reference) have limits of
their own, the same T each, so that neither a first derivation nor a slow
reference turns a method's run into a timeout.
A worker that dies (a crash in compiled code, ``os._exit``) records its
scenario as ``error``. The run goes on either way.

Results are the same, bit for bit except the timing columns, whichever executor
ran them, on one machine with the same BLAS kernel and thread count: a scenario is a
pure function of its description and seed (:func:`rrbench.run.scenario.run_method`,
:func:`rrbench.run.scenario.grade_run`), and the runner writes every file. Another BLAS
kernel (``OPENBLAS_CORETYPE``) moves the last bits of the linear algebra; the verdicts
agree and the numbers they test stay within the declared tolerances.

The parts, each a module of this package, none of which imports the runner:

- :mod:`rrbench.run.protocol`: what passes between the runner, an executor and a worker
  (tasks, outcomes, the :class:`~rrbench.run.protocol.Executor` interface, framed messages);
- :mod:`rrbench.run.worker`: inside a worker process (one scenario's method, or its
  grading);
- :mod:`rrbench.run.warm`: what the fork server loads once;
- :mod:`rrbench.run.isolation`: nothing a run starts outlives it (subreapers, reapers,
  tree kills);
- :mod:`rrbench.run.local`: the ``inline``, ``processes`` and ``serial`` executors, their
  worker and grading processes and the fork server they are forked from;
- :mod:`rrbench.run.dask_backend`: the ``dask`` executor.

This module is their public face, :data:`EXECUTORS` and :func:`make_executor`; the
command line imports it, so none of them imports numpy at module level.
"""

from __future__ import annotations

import os

from rrbench.errors import OptionError
from rrbench.run.dask_backend import DaskExecutor
from rrbench.run.local import InlineExecutor, ProcessExecutor, SerialExecutor
from rrbench.run.protocol import Executor

#: Names accepted by ``--executor``, in the order ``--help`` lists them.
EXECUTORS = ("processes", "serial", "dask", "inline")


DEFAULT_EXECUTOR = "processes"

#: Resident memory of one worker process [bytes]: the framework, numpy, scipy, cvxpy and a
#: model loaded (issue 21 measured 20 workers holding 3.9 GB, about 195 MB each).
WORKER_MEMORY = 200 * 2**20
#: Workers per core at most: a scenario is one CPU-bound thread (one BLAS thread), so more
#: workers than cores only share them; a few per core still overlap the waits.
WORKERS_PER_CORE = 4


def _available_memory() -> int | None:
    """Bytes of memory available to new processes (Linux ``MemAvailable``), else None."""
    try:
        with open("/proc/meminfo") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def max_workers() -> int:
    """The most ``--workers`` accepted: :data:`WORKERS_PER_CORE` per core, and no more
    than the available memory holds at :data:`WORKER_MEMORY` each (at least 1)."""
    cap = WORKERS_PER_CORE * (os.cpu_count() or 1)
    memory = _available_memory()
    if memory is not None:
        cap = min(cap, memory // WORKER_MEMORY)
    return max(1, int(cap))


def max_workers_reason() -> str:
    """Why :func:`max_workers` is what it is, for the one-line error."""
    cores = os.cpu_count() or 1
    memory = _available_memory()
    text = f"at most {max_workers()} here ({WORKERS_PER_CORE} per core on {cores} cores"
    if memory is not None:
        text += (
            f", and {WORKER_MEMORY // 2**20} MB each of the {memory / 2**30:.1f} GB of memory "
            "available"
        )
    return text + "); more would only share the cores or run out of memory"


def make_executor(
    name: str | None = None, workers: int | None = None, scheduler: str | None = None
) -> Executor:
    """The executor called ``name`` (default ``processes``); ConfigError for a bad option."""
    name = name or DEFAULT_EXECUTOR
    if name not in EXECUTORS:
        raise OptionError("--executor", f"unknown executor {name!r}", accepted=EXECUTORS)
    if workers is not None and (
        isinstance(workers, bool) or not isinstance(workers, int) or workers < 1
    ):
        raise OptionError("--workers", f"expected a positive number of workers, got {workers!r}")
    if workers is not None and workers > max_workers():
        raise OptionError("--workers", f"{workers} workers: {max_workers_reason()}")
    if scheduler is not None and name != "dask":
        raise OptionError("--scheduler", "a scheduler address is for --executor dask only")
    if name == "inline":
        return InlineExecutor()
    if name == "serial":
        return SerialExecutor()
    if name == "processes":
        return ProcessExecutor(workers or os.cpu_count() or 1)
    return DaskExecutor(scheduler, workers)
