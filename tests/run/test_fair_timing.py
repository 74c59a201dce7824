"""Fair timing: CPU time beside wall time, the load average, wall-clock budgets run alone."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from rrbench.run.config import parse_config
from rrbench.run.environment import load_warning
from rrbench.run.runner import run, runs_alone

PLUGINS = Path(__file__).parents[1] / "plugins"


@pytest.fixture
def test_plugins(monkeypatch):
    monkeypatch.syspath_prepend(str(PLUGINS))
    monkeypatch.setenv("RRBENCH_PLUGIN_MODULES", "rrbench_test_plugins")
    import rrbench_test_plugins

    with rrbench_test_plugins.registered():
        yield rrbench_test_plugins


def _config(methods, seeds=(0, 1, 2)):
    grid = {
        "manipulators": ["thesis-planar-4dof"],
        "trajectories": ["thesis-trajectory-1[steps=5,duration=1.0]"],
        "levels": ["position"],
        "objectives": ["potential"],
        "methods": list(methods),
    }
    return parse_config({"run": {"seeds": list(seeds)}, "grid": [grid]})


def test_budgeted_scenarios_run_with_nothing_beside_them(test_plugins, tmp_path):
    log = tmp_path / "steps.log"
    config = _config(
        [f"test-budgeted[budget=1.0,log={log}]", f"test-budgeted[budget=0.0,log={log}]"]
    )
    assert [runs_alone(s) for s in config.scenarios].count(True) == 3
    out = tmp_path / "run"
    summary = run(config, out, progress=False, executor="processes", workers=2)
    assert (summary["steps_done"] == 5).all(), summary["reason"].tolist()
    assert summary["ran_alone"].tolist() == [runs_alone(s) for s in config.scenarios]
    steps = np.loadtxt(log, ndmin=2)
    assert len(steps) == 6 * 5
    alone, shared = steps[steps[:, 0] > 0], steps[steps[:, 0] == 0]
    for _, start, end in alone:
        others = steps[(steps[:, 1] != start)]
        overlap = (others[:, 1] < end) & (others[:, 2] > start)
        assert not overlap.any(), "a step ran beside a budgeted one"
    assert len(alone) == len(shared) == 15
    load = json.loads((out / "environment.json").read_text())["load_average"]
    for key in ("start", "alone_start", "alone_end", "end"):
        assert len(load[key]) == 3 and all(v >= 0 for v in load[key])


def test_every_step_records_cpu_time_beside_wall_time(test_plugins, tmp_path):
    config = _config(["test-budgeted[seconds=0.02]", "test-sleepy[seconds=0.02]"], seeds=(0,))
    run(config, tmp_path / "run", progress=False)
    steps = pd.read_parquet(tmp_path / "run" / "steps.parquet")
    spin = steps[steps["method"].str.startswith("test-budgeted")]
    sleep = steps[steps["method"].str.startswith("test-sleepy")]
    # the spinner waits for 0.02 s of its own CPU time; the sleeper uses less than it waits.
    # (Not wall >= cpu for the spinner: process_time counts every thread of the worker and is
    # read just outside the wall clock's interval, so a busy step's CPU may exceed its wall
    # time by a few microseconds.)
    assert (spin["cpu_time"] >= 0.02).all()
    assert (sleep["cpu_time"] < sleep["wall_time"]).all() and (sleep["wall_time"] >= 0.02).all()
    summary = pd.read_parquet(tmp_path / "run" / "summary.parquet")
    assert summary["median_step_cpu_time"].notna().all()


def test_the_load_warning_says_when_the_load_exceeded_the_cores():
    quiet = {"cpu_count": 2, "load_average": {"start": [1.5, 1, 1], "end": [1.9, 1, 1]}}
    assert load_warning(quiet) == ""
    busy = {"cpu_count": 2, "load_average": {"start": [1.5, 1, 1], "end": [4.2, 3, 2]}}
    assert "4.20" in load_warning(busy) and "2 cores" in load_warning(busy)
    # with scenarios run alone, the samples around them are the ones that count
    alone = dict(busy["load_average"], alone_start=[1.0, 1, 1], alone_end=[1.2, 1, 1])
    assert load_warning({"cpu_count": 2, "load_average": alone}) == ""
    assert load_warning({"cpu_count": 2}) == load_warning({}) == ""
