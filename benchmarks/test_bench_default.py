"""The whole default benchmark (`rrbench run`), once per round, with each local executor."""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import pytest

from rrbench.run.config import RunConfig


@pytest.fixture(scope="module")
def default_config() -> RunConfig:
    from rrbench.run.config import load_config

    return load_config(None)


@pytest.fixture(scope="module")
def warm_fork_server() -> None:
    """Start the workers' fork server once, before anything is timed, for both executors."""
    import queue
    import sys

    from rrbench.run.local import WorkerProcess

    events: queue.Queue = queue.Queue()
    worker = WorkerProcess(events, sys.path)
    assert events.get(timeout=300)[1][0] == "ready"
    worker.close()


@pytest.mark.parametrize("executor", ["serial", "processes"])
def test_default_benchmark(
    benchmark: Any,
    request: pytest.FixtureRequest,
    default_config: RunConfig,
    warm_fork_server: None,
    tmp_path: Path,
    executor: str,
) -> None:
    from rrbench.run.executors import make_executor
    from rrbench.run.runner import run

    rounds = request.config.getoption("--default-rounds")
    counter = itertools.count()

    def fresh_run_directory() -> tuple[tuple, dict]:
        out = tmp_path / f"round-{next(counter)}"
        return (default_config, out), {"progress": False, "executor": make_executor(executor)}

    benchmark.group = "default benchmark"
    benchmark.extra_info["scenarios"] = len(default_config.scenarios)
    benchmark.extra_info["executor"] = executor
    summary = benchmark.pedantic(run, setup=fresh_run_directory, rounds=rounds, iterations=1)
    assert len(summary) == len(default_config.scenarios)
