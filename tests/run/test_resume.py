"""Resume: a run killed with SIGKILL and started again gives the tables of an uninterrupted run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
from run_tables import untimed_tables

from rrbench.core import FAILED
from rrbench.run import runner
from rrbench.run.config import load_config
from rrbench.run.local import ProcessExecutor, SerialExecutor

PLUGINS = Path(__file__).parents[1] / "plugins"
ROOT = Path(__file__).resolve().parents[2]

#: A slow scenario first, so that a kill after the first finished one lands inside the second.
CONFIG = """
[run]
name = "resume"
seeds = [0, 1]

[[grid]]
manipulators = ["thesis-planar-4dof"]
trajectories = ["thesis-trajectory-1[steps=12,duration=1.2]"]
levels = ["position"]
objectives = ["potential"]
methods = ["test-sleepy[seconds=0.05]", "test-fault"]

[[grid]]
manipulators = ["thesis-planar-4dof"]
trajectories = ["thesis-trajectory-1[steps=12,duration=1.2]"]
levels = ["velocity"]
objectives = ["kinetic"]
methods = ["slsqp"]
"""


@pytest.fixture
def test_plugins(monkeypatch):
    monkeypatch.syspath_prepend(str(PLUGINS))
    import rrbench_test_plugins

    with rrbench_test_plugins.registered():
        yield rrbench_test_plugins


#: The same scenarios, short and without the sleep: for what does not need a kill.
QUICK = CONFIG.replace("steps=12,duration=1.2", "steps=4,duration=0.4").replace(
    "seconds=0.05", "seconds=0.0"
)


@pytest.fixture
def config_path(tmp_path):
    path = tmp_path / "resume.toml"
    path.write_text(CONFIG)
    return path


@pytest.fixture
def quick_config(tmp_path):
    path = tmp_path / "quick.toml"
    path.write_text(QUICK)
    return load_config(path)


def _executed(out):
    return json.loads((out / "environment.json").read_text())["executed"]


def test_sigkill_in_the_middle_then_resume(test_plugins, config_path, tmp_path):
    out = tmp_path / "killed"
    env = dict(
        os.environ,
        PYTHONPATH=os.pathsep.join([str(PLUGINS), os.environ.get("PYTHONPATH", "")]),
        RRBENCH_PLUGIN_MODULES="rrbench_test_plugins",
    )
    args = [
        sys.executable,
        "-m",
        "rrbench.cli",
        "run",
        str(config_path),
        "--out",
        str(out),
        "--no-report",
    ]
    args += ["--executor", "serial"]
    total = len(load_config(config_path).scenarios)
    assert total == 6
    proc = subprocess.Popen(
        args,
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # its own process group: the CLI and its workers
    )
    try:
        deadline = time.monotonic() + 120
        while not list((out / "scenarios").glob("*.json")):
            assert proc.poll() is None, "the run ended before any scenario finished"
            assert time.monotonic() < deadline, "no scenario finished in 120 s"
            time.sleep(0.02)
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    finished = len(list((out / "scenarios").glob("*.json")))
    assert 1 <= finished < total  # killed in the middle
    assert not (out / "summary.parquet").exists()

    resumed = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 1, resumed.stderr  # test-fault errors, on purpose
    assert resumed.stderr.count("(cached)") == finished
    assert f"run directory: {out}" in resumed.stdout

    fresh = tmp_path / "uninterrupted"
    runner.run(load_config(config_path), fresh, progress=False, executor=SerialExecutor())
    summary, steps = untimed_tables(out)
    expected_summary, expected_steps = untimed_tables(fresh)
    # no row lost, none duplicated, every value the same
    assert summary["key"].is_unique and len(summary) == total
    assert not steps.duplicated(subset=["scenario", "step"]).any()
    pd.testing.assert_frame_equal(summary, expected_summary, check_exact=True)
    pd.testing.assert_frame_equal(steps, expected_steps, check_exact=True)
    # and the CSV copies agree with the Parquet tables
    assert len(pd.read_csv(out / "steps.csv")) == len(steps)


def test_rerun_skips_the_finished_reruns_failures_and_force_reruns_all(
    test_plugins, quick_config, tmp_path
):
    config = quick_config
    tmp_path = tmp_path / "run"  # beside the config file: a directory of its own
    pool = ProcessExecutor(workers=2)
    first = runner.run(config, tmp_path, progress=False, executor=pool)
    assert _executed(tmp_path) == 6
    failed = first["status"].isin(FAILED)  # not cached: run again
    assert failed.sum() == 2  # test-fault raises at step 1, for both seeds
    stamps = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "scenarios").iterdir()}

    second = runner.run(config, tmp_path, progress=False, executor=pool)
    assert _executed(tmp_path) == 2  # only the failures ran again
    for key, was_failed in zip(first["key"], failed, strict=True):
        for suffix in (".json", ".parquet"):
            name = key + suffix
            changed = (tmp_path / "scenarios" / name).stat().st_mtime_ns != stamps[name]
            assert changed == was_failed, name
    pd.testing.assert_frame_equal(
        first.drop(columns=list(runner.TIMING_COLUMNS), errors="ignore"),
        second.drop(columns=list(runner.TIMING_COLUMNS), errors="ignore"),
    )

    runner.run(config, tmp_path, progress=False, executor=pool, force=True)
    assert _executed(tmp_path) == 6


def test_damaged_scenario_files_are_run_again(test_plugins, quick_config, tmp_path):
    config = quick_config
    tmp_path = tmp_path / "run"
    runner.run(config, tmp_path, progress=False, executor=SerialExecutor())
    expected = untimed_tables(tmp_path)
    resolved = json.loads((tmp_path / "resolved.json").read_text())["scenarios"]
    scen = tmp_path / "scenarios"
    ok_keys = [s["key"] for s in resolved if s["method"] != "test-fault"]
    # a summary cut short by the kill, a step table missing, a temporary file left behind
    (scen / f"{ok_keys[0]}.json").write_text('{"status": "o')
    (scen / f"{ok_keys[1]}.parquet").unlink()
    stale = scen / f".{ok_keys[2]}.json.abc123.tmp"
    stale.write_text("partial")
    runner.run(config, tmp_path, progress=False, executor=SerialExecutor())
    assert _executed(tmp_path) == 2 + 2  # the two damaged ones and the two failures
    assert not stale.exists()
    for got, want in zip(untimed_tables(tmp_path), expected, strict=True):
        pd.testing.assert_frame_equal(got, want, check_exact=True)
