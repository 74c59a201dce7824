"""The ``dask`` executor: scenarios as tasks of a Dask distributed cluster.

Each Dask task runs its scenario in a worker process of its own
(:func:`rrbench.run.local.run_in_worker`), under the same timeout as a local worker.
Needs the optional dependency ``pip install 'rrbench[dask]'``. (The module is not named
``dask`` so that it never shadows the library.)
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

from rrbench.core import Status
from rrbench.run.local import run_in_worker
from rrbench.run.protocol import Executor, ExecutorError, Listener, ScenarioOutcome, ScenarioTask

#: Seconds to connect to a Dask scheduler before the run gives up.
SCHEDULER_TIMEOUT = 3.0


def _dask_run(task: ScenarioTask) -> ScenarioOutcome:
    """The function a Dask worker runs for one scenario (importable by reference)."""
    import socket

    outcome = run_in_worker(task, sys.path)
    outcome.worker = f"{socket.gethostname()} {outcome.worker}"
    return outcome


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
        by_future = {}
        try:
            for task in tasks:
                future = client.submit(_dask_run, task, pure=False, retries=0)
                by_future[future] = task
            for future in as_completed(list(by_future)):
                task = by_future[future]
                try:
                    outcome = future.result()
                except Exception as exc:  # a lost Dask worker, a task that could not run
                    summary = {
                        "status": Status.ERROR,
                        "reason": f"dask: {type(exc).__name__}: {exc}",
                    }
                    outcome = ScenarioOutcome(task.index, {}, summary, 0.0, "dask")
                listener.started(task)
                listener.finished(task, outcome)
        finally:
            for future in by_future:
                future.cancel()
            client.close()
            if cluster is not None:
                cluster.close()
