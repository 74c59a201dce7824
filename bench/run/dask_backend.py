"""The ``dask`` executor: scenarios as tasks of a Dask distributed cluster.

Each Dask task runs its scenario's method in a fresh worker process of its own, forked
on the Dask worker (:func:`rrbench.run.local.run_in_worker`), under the same timeout as a
local worker, and returns the method's run as bytes; the run reads them as data only
(:func:`rrbench.run.protocol.loads`) and grades them on this machine, in grading
processes where no plugin code ran (:class:`rrbench.run.local.Graders`). A task whose
run is gone (the client was killed, so the scheduler released its futures) kills its
worker process within half a second. Needs the optional dependency
``pip install 'rrbench[dask]'``. (The module is not named ``dask`` so that it never
shadows the library.)
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

from rrbench.core import Status
from rrbench.run.local import run_in_worker
from rrbench.run.protocol import (
    Executor,
    ExecutorError,
    Listener,
    ScenarioOutcome,
    ScenarioTask,
    loads,
)

#: Seconds to connect to a Dask scheduler before the run gives up.
SCHEDULER_TIMEOUT = 3.0


def _dask_run(task: ScenarioTask) -> bytes:
    """The function a Dask worker runs for one scenario (importable by reference): the
    pickled outcome of the scenario's method, with the Dask worker's host name."""
    import pickle
    import socket

    outcome = run_in_worker(task, sys.path, cancelled=_cancelled_check())
    outcome.worker = f"{socket.gethostname()} {outcome.worker}"
    return pickle.dumps(outcome, protocol=pickle.HIGHEST_PROTOCOL)


def _cancelled_check() -> Any:
    """A function telling whether the Dask task running in this thread is still wanted
    (the scheduler cancels it when its client goes away), or None outside a Dask task."""
    try:
        from distributed.worker import get_worker, thread_state

        worker, key = get_worker(), thread_state.key
    except (ImportError, ValueError, AttributeError):
        return None

    def cancelled() -> bool:
        state = worker.state.tasks.get(key)
        return state is None or state.state not in ("executing", "long-running")

    return cancelled


@dataclass
class DaskExecutor(Executor):
    """Scenarios as tasks of a Dask distributed cluster (``scheduler``: its address).

    Without an address, a local cluster of ``workers`` processes is started on
    the loopback interface for the run. Progress is reported per scenario.
    """

    scheduler: str | None = None
    workers: int | None = None
    name: ClassVar[str] = "dask"

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "scheduler": self.scheduler, "workers": self.workers}

    def execute(self, tasks: Sequence[ScenarioTask], listener: Listener) -> None:
        if not tasks:
            return
        try:
            from distributed import Client, LocalCluster, as_completed
        except ImportError:
            raise ExecutorError(
                "the dask executor needs Dask distributed: pip install 'rrbench[dask]'"
            ) from None
        cluster = None
        try:
            if self.scheduler is None:
                cluster = LocalCluster(
                    n_workers=self.workers or os.cpu_count() or 1,
                    threads_per_worker=1,
                    processes=True,
                    host="127.0.0.1",
                    dashboard_address=None,
                )
                client = Client(cluster)
            else:
                client = Client(self.scheduler, timeout=SCHEDULER_TIMEOUT)
        except Exception as exc:  # OSError, TimeoutError, ValueError for a bad address...
            if cluster is not None:
                cluster.close()
            where = self.scheduler or "(a local cluster)"
            raise ExecutorError(
                f"--scheduler: cannot reach the Dask scheduler {where}: "
                f"{type(exc).__name__}: {exc} (an address like tcp://HOST:8786)"
            ) from None
        import queue

        from rrbench.run.local import Graders

        events: queue.Queue = queue.Queue()
        graders = Graders(events, os.cpu_count() or 1)
        by_future = {}
        try:
            for task in tasks:
                future = client.submit(_dask_run, task, pure=False, retries=0)
                by_future[future] = task
            running = as_completed(list(by_future))
            while not running.is_empty() or graders.pending:
                for future in running.next_batch(block=False) if not running.is_empty() else []:
                    task = by_future[future]
                    listener.started(task)
                    try:
                        outcome = loads(future.result())
                        if not isinstance(outcome, ScenarioOutcome):
                            raise TypeError(f"a {type(outcome).__name__}, not an outcome")
                    except Exception as exc:  # a lost Dask worker, a task that could not run
                        summary = {
                            "status": Status.ERROR,
                            "reason": f"dask: {type(exc).__name__}: {exc}",
                        }
                        outcome = ScenarioOutcome(task.index, {}, summary, 0.0, "dask")
                    graders.submit(task, outcome)
                try:
                    _, message = events.get(timeout=0.05)
                except queue.Empty:
                    continue
                graders.pending -= 1
                listener.finished(message[1], message[2])
        finally:
            for future in by_future:
                future.cancel()
            client.close()
            if cluster is not None:
                cluster.close()
