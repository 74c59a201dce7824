"""Executors: the same tables whichever ran them; hung, crashing and faulty plugins."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from run_tables import untimed_tables

from rrbench.errors import ConfigError
from rrbench.method import METHODS
from rrbench.run import runner
from rrbench.run.config import load_config, parse_config
from rrbench.run.dask_backend import DaskExecutor
from rrbench.run.executors import make_executor
from rrbench.run.local import ProcessExecutor, SerialExecutor, kill_grace
from rrbench.run.reference import GAP_TARGETS

PLUGINS = Path(__file__).parents[1] / "plugins"
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def test_plugins(monkeypatch):
    """The misbehaving plugins of tests/plugins, importable by workers, registered for one test."""
    monkeypatch.syspath_prepend(str(PLUGINS))
    import rrbench_test_plugins

    with rrbench_test_plugins.registered():
        yield rrbench_test_plugins


def _config(methods, levels=("position", "velocity"), timeout=None, steps=6, seeds=(0, 1)):
    grid = {
        "manipulators": ["thesis-planar-4dof"],
        "trajectories": [f"thesis-trajectory-1[steps={steps},duration=1.2]"],
        "levels": list(levels),
        "objectives": ["potential", "kinetic"],
        "methods": list(methods),
    }
    if timeout is not None:
        grid["timeout"] = timeout
    return parse_config({"run": {"seeds": list(seeds)}, "grid": [grid]})


IDENTITY_CONFIG = """
[run]
name = "identity"
seeds = [0]

[[grid]]
manipulators = ["thesis-planar-4dof"]
trajectories = ["thesis-trajectory-1[steps=6,duration=1.2]"]
levels = ["position", "velocity"]
objectives = ["potential", "kinetic"]
methods = ["slsqp", "slsqp[feedback_gain=5.0]"]
"""


@pytest.fixture(scope="module")
def identity_config(tmp_path_factory):
    path = tmp_path_factory.mktemp("config") / "identity.toml"
    path.write_text(IDENTITY_CONFIG)
    return path


@pytest.fixture(scope="module")
def serial_tables(identity_config, tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    config = load_config(identity_config)
    runner.run(config, out, progress=False, executor=SerialExecutor())
    summary, steps = untimed_tables(out)
    assert len(summary) == len(config.scenarios) == 4
    assert set(summary["status"]) <= {"ok", "unconverged"}
    assert len(steps) == 4 * 6
    return summary, steps


def _assert_same_tables(out, expected):
    """Bit for bit: an exact comparison of every column but the timings."""
    summary, steps = untimed_tables(out)
    pd.testing.assert_frame_equal(summary, expected[0], check_exact=True)
    pd.testing.assert_frame_equal(steps, expected[1], check_exact=True)


def test_process_pool_gives_identical_tables(identity_config, serial_tables, tmp_path):
    executor = ProcessExecutor(workers=2)
    runner.run(load_config(identity_config), tmp_path, progress=False, executor=executor)
    _assert_same_tables(tmp_path, serial_tables)
    env = json.loads((tmp_path / "environment.json").read_text())
    assert env["executor"] == {"name": "processes", "workers": 2}


def test_inline_run_of_the_cli_gives_identical_tables(identity_config, serial_tables, tmp_path):
    """In a process of its own, as `rrbench run` starts it (one BLAS thread, like workers)."""
    args = [
        sys.executable,
        "-m",
        "rrbench.cli",
        "run",
        str(identity_config),
        "--out",
        str(tmp_path),
        "--no-report",
    ]
    done = subprocess.run(
        [*args, "--executor", "inline", "--quiet"],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )
    assert done.returncode == 0, done.stderr
    _assert_same_tables(tmp_path, serial_tables)


_KERNEL = """import numpy, scipy.linalg, threadpoolctl
print(",".join(sorted({i["architecture"] for i in threadpoolctl.threadpool_info()
                       if i.get("internal_api") == "openblas"})))"""


def _kernel(coretype: str | None) -> str:
    """The OpenBLAS kernels numpy and scipy run with OPENBLAS_CORETYPE=coretype, by name."""
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_CORETYPE"}
    if coretype is not None:
        env["OPENBLAS_CORETYPE"] = coretype
    done = subprocess.run(
        [sys.executable, "-c", _KERNEL], env=env, capture_output=True, text=True, timeout=120
    )
    return done.stdout.strip() if done.returncode == 0 else ""


def _other_kernel() -> tuple[str, str] | None:
    """(OPENBLAS_CORETYPE, kernel name) of a kernel this CPU runs other than this process's."""
    pytest.importorskip("threadpoolctl")
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return None
    try:
        flags = set(Path("/proc/cpuinfo").read_text().split())
    except OSError:
        flags = set()
    here = _kernel(os.environ.get("OPENBLAS_CORETYPE"))
    # Prescott (SSE3) runs on every x86-64 CPU; Haswell needs AVX2 and FMA
    candidates = ["Prescott"] + (["Haswell"] if {"avx2", "fma"} <= flags else [])
    for coretype in candidates:
        name = _kernel(coretype)
        if name and name != here:
            return coretype, name
    return None


#: Summary and step columns the verdict tests, and the declared tolerance each is held to
#: across BLAS kernels (a column of tolerances, or the tightest gap target).
_WITHIN = {
    "max_task_error": "tolerance_task",
    "rms_task_error": "tolerance_task",
    "max_loop_residual": "tolerance_loop",
    "worst_limit_violation": "tolerance_limit",
    "max_equation_residual": "tolerance_equation",
    "max_box_violation": "tolerance_box",
    "median_gap": GAP_TARGETS[0],
    "max_gap": GAP_TARGETS[0],
    "task_error": "tolerance_task",
    "loop_residual": "tolerance_loop",
    "limit_violation": "tolerance_limit",
    "equation_residual": "tolerance_equation",
    "box_violation": "tolerance_box",
    "optimality_gap": GAP_TARGETS[0],
}
#: The verdicts themselves, which must agree exactly.
_VERDICTS = (
    "status",
    "steps_done",
    "limit_violations",
    "infeasible_steps",
    "below_reference_steps",
    "empty_box_steps",
    "feasible_fraction",
    "converged_fraction",
    "graded_fraction",
    *(f"gap_within_{target:g}" for target in GAP_TARGETS),
    "converged",
    "feasible",
    "infeasible_test",
    "below_reference",
)


def test_another_blas_kernel_gives_the_same_verdicts_within_the_tolerances(
    identity_config, serial_tables, tmp_path
):
    """Bit for bit holds on one kernel; across kernels (OPENBLAS_CORETYPE) the last bits of
    every linear solve move, so the verdicts must agree and the numbers they test be within
    the declared tolerances, objective values within the tightest gap target."""
    other = _other_kernel()
    if other is None:
        pytest.skip("no second OpenBLAS kernel runs on this machine")
    coretype, name = other
    done = subprocess.run(
        [sys.executable, "-m", "rrbench.cli", "run", str(identity_config), "--out", str(tmp_path)]
        + ["--no-report", "--executor", "inline", "--quiet"],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
        env={**os.environ, "OPENBLAS_CORETYPE": coretype},
    )
    assert done.returncode == 0, done.stderr
    for got, want in zip(untimed_tables(tmp_path), serial_tables, strict=True):
        assert list(got.columns) == list(want.columns)
        for column in [c for c in _VERDICTS if c in want]:
            assert got[column].tolist() == want[column].tolist(), (name, column)
        for column, tolerance in _WITHIN.items():
            if column not in want:
                continue
            if isinstance(tolerance, str):  # the run's declared tolerance
                tolerance = float(serial_tables[0][tolerance].max())
            a, b = got[column].to_numpy(float), want[column].to_numpy(float)
            assert np.array_equal(np.isnan(a), np.isnan(b)), (name, column)
            diff = np.abs(a - b)[~np.isnan(b)]
            assert np.all(diff <= tolerance), (name, column, diff.max(), tolerance)
        for column in ("objective_value", "reference_value", "objective_final"):
            if column in want:
                a, b = got[column].to_numpy(float), want[column].to_numpy(float)
                scale = np.maximum(1.0, np.abs(b))
                assert np.all(np.abs(a - b) <= GAP_TARGETS[0] * scale), (name, column)


def test_dask_cluster_gives_identical_tables(identity_config, serial_tables, tmp_path):
    pytest.importorskip("distributed")
    from distributed import LocalCluster

    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        executor = make_executor("dask", scheduler=cluster.scheduler_address)
        assert isinstance(executor, DaskExecutor)
        runner.run(load_config(identity_config), tmp_path, progress=False, executor=executor)
    _assert_same_tables(tmp_path, serial_tables)


def test_a_hung_step_is_killed_and_the_run_goes_on(test_plugins, tmp_path):
    timeout = 1.0
    hang, rest = (
        _config(methods, levels=("position",), timeout=limit).raw["grid"][0]
        for methods, limit in (
            (["test-hang[at=2]"], timeout),  # a grid's own time limit
            (["test-fault[mode=exit]", "slsqp", "test-sleepy"], 300.0),
        )
    )
    config = parse_config({"run": {"seeds": [0]}, "grid": [hang, rest]})
    summary = runner.run(config, tmp_path, progress=False, executor=ProcessExecutor(workers=2))
    by_method = summary.groupby("method")["status"].agg(set).to_dict()
    assert by_method == {
        "test-hang[at=2]": {"timeout"},
        "test-fault[mode=exit]": {"error"},
        "slsqp": {"ok"},
        "test-sleepy": {"infeasible"},  # it holds its first answer: off the moving task
    }
    hung = summary[summary["method"] == "test-hang[at=2]"]
    assert hung["reason"].str.contains("killed after").all()
    assert hung["reason"].str.contains("the method was still running").all()
    # killed no earlier than the time limit plus its grace, and counted as the scenario's time
    assert (hung["total_time"] >= timeout + kill_grace(timeout)).all()
    died = summary[summary["method"] == "test-fault[mode=exit]"]
    assert died["reason"].str.contains("worker process died").all()
    assert died["reason"].str.contains("exit code 7").all()
    # the scenarios after the kills ran in replacement workers, to the end
    assert (summary.loc[summary["method"] != "test-fault[mode=exit]", "steps_done"] != 6).sum() == 1
    assert (summary.loc[summary["method"] == "slsqp", "steps_done"] == 6).all()


FAULTS = {
    "raise": ("error", "step 1: RuntimeError: solver exploded"),
    "nan": ("diverged", "step 1: non-finite solution"),
    "inf": ("diverged", "step 1: non-finite solution"),
    "shape": ("invalid", "step 1: solution has shape (9,), expected (8,)"),
}


def test_faults_in_a_worker_become_statuses(test_plugins, tmp_path):
    config = _config([f"test-fault[mode={m}]" for m in FAULTS], levels=("position",), seeds=(0,))
    summary = runner.run(config, tmp_path, progress=False, executor=SerialExecutor())
    got = {row.method: (row.status, row.reason) for row in summary.itertuples()}
    names = [METHODS.create(f"test-fault[mode={m}]").identity for m in FAULTS]  # raise: default
    assert got == dict(zip(names, FAULTS.values(), strict=True))
    steps = pd.read_parquet(tmp_path / "steps.parquet")
    assert list(steps["step"]) == [0] * len(FAULTS)  # the step done before the fault is kept


def test_cli_timeout_override_exit_status_and_progress(tmp_path):
    """`rrbench run --timeout` kills a hang whatever the config says; exit status 1."""
    cfg = tmp_path / "hang.toml"
    cfg.write_text(
        "[run]\nname = 'hang'\ntimeout = 600\n\n[[grid]]\n"
        "manipulators = ['thesis-planar-4dof']\n"
        "trajectories = ['thesis-trajectory-1[steps=4,duration=0.8]']\n"
        "levels = ['position']\nobjectives = ['potential']\n"
        "methods = ['test-hang', 'test-sleepy[seconds=0.01]', 'slsqp']\ntimeout = 600\n"
    )
    env = dict(
        os.environ,
        PYTHONPATH=os.pathsep.join([str(PLUGINS), os.environ.get("PYTHONPATH", "")]),
        RRBENCH_PLUGIN_MODULES="rrbench_test_plugins",
    )
    out = tmp_path / "run"
    args = [sys.executable, "-m", "rrbench.cli", "run", str(cfg), "--out", str(out), "--no-report"]
    args += ["--executor", "processes", "--workers", "2", "--timeout", "1"]
    done = subprocess.run(args, capture_output=True, text=True, env=env, timeout=180, cwd=ROOT)
    assert done.returncode == 1, done.stderr
    assert f"run directory: {out}" in done.stdout
    assert "timeout" in done.stdout
    lines = [line for line in done.stderr.splitlines() if line.startswith("[")]
    assert sorted(line.split("]")[0] for line in lines) == ["[1/3", "[2/3", "[3/3"]
    assert any(line.split()[1] == "timeout" and "test-hang" in line for line in lines)
    summary = pd.read_parquet(out / "summary.parquet").set_index("method")
    assert summary.loc["test-hang", "status"] == "timeout"
    assert "timeout 1 s" in summary.loc["test-hang", "reason"]
    assert summary.loc["slsqp", "status"] == "ok"


def test_exit_status_is_documented():
    out = subprocess.run(
        [sys.executable, "-m", "rrbench.cli", "run", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0
    for text in ("exit status:", "timeout", "--executor", "--scheduler", "RRBENCH_PLUGIN_MODULES"):
        assert text in out.stdout


@pytest.mark.parametrize(
    "args, key",
    [
        (("threads",), "--executor"),
        (("processes", 0), "--workers"),
        (("serial", None, "tcp://127.0.0.1:8786"), "--scheduler"),
    ],
)
def test_bad_executor_options_are_config_errors(args, key):
    with pytest.raises(ConfigError) as err:
        make_executor(*args)
    assert err.value.key == key


def test_kill_grace_grows_with_the_timeout():
    assert kill_grace(1.0) == 1.0
    assert kill_grace(600.0) == pytest.approx(30.0)


def test_a_broken_plugin_module_is_skipped_with_a_warning(monkeypatch, tmp_path):
    from rrbench.run.worker import import_plugin_modules

    monkeypatch.setenv("RRBENCH_PLUGIN_MODULES", "no_such_module_xyz, json")
    with pytest.warns(RuntimeWarning, match="no_such_module_xyz"):
        failed = import_plugin_modules()
    assert list(failed) == ["no_such_module_xyz"]
