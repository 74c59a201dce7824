"""The runner: run directories, tables computed by the framework, resume."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from rrbench.method import METHODS, Method, StepResult
from rrbench.run import runner, scenario
from rrbench.run.config import load_config, parse_config

DATA = Path(__file__).parents[1] / "data"


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    config = load_config(DATA / "small.toml")
    summary = runner.run(config, out, progress=False, config_text="# test\n")
    return out, config, summary


def test_run_directory_layout(small_run):
    out, config, summary = small_run
    for name in (
        "config.toml",
        "resolved.json",
        "environment.json",
        "steps.parquet",
        "steps.csv",
        "summary.parquet",
        "summary.csv",
    ):
        assert (out / name).is_file(), name
    assert len(summary) == len(config.scenarios) == 4
    env = json.loads((out / "environment.json").read_text())
    assert env["versions"]["numpy"] == np.__version__
    assert env["scenarios"] == 4
    resolved = json.loads((out / "resolved.json").read_text())
    assert len({s["key"] for s in resolved["scenarios"]}) == 4


def test_tables_are_tidy_and_consistent(small_run):
    out, _, summary = small_run
    steps = pd.read_parquet(out / "steps.parquet")
    assert len(steps) == 4 * 12
    assert steps.groupby("scenario").size().eq(12).all()
    csv = pd.read_csv(out / "summary.csv")
    assert list(csv["scenario"]) == list(summary["scenario"])
    for column in ("task_error", "loop_residual", "limit_violation", "objective_value", "power"):
        assert steps[column].notna().all(), column
    assert {"q_theta", "qd_s1", "qdd_theta08", "tau_s3", "x_c", "x_c_desired"} <= set(steps)
    pos = summary[summary["level"] == "position"]
    assert (pos["max_task_error"] < 1e-6).all()
    again = steps.groupby("scenario")["task_error"].max()
    for _, row in summary.iterrows():
        assert row["max_task_error"] == pytest.approx(again[row["scenario"]])


def test_objective_is_recomputed_by_the_framework(small_run):
    out, _, _ = small_run
    from rrbench.manipulator import MANIPULATORS

    model = MANIPULATORS.create("thesis-planar-4dof")
    steps = pd.read_parquet(out / "steps.parquet")
    pos = steps[steps["level"] == "position"]
    q = pos[[f"q_{n}" for n in model.joint_names]].to_numpy()
    np.testing.assert_allclose(pos["objective_value"], model.potential_energy(q), rtol=1e-12)


def _run_one(tmp_path, trajectory, level, objective, method):
    """The summary of a run of one scenario on the thesis manipulator, into ``tmp_path``."""
    grid = {
        "manipulators": ["thesis-planar-4dof"],
        "trajectories": [trajectory],
        "levels": [level],
        "objectives": [objective],
        "methods": [method],
    }
    return runner.run(parse_config({"grid": [grid]}), tmp_path, progress=False)


class Liar(Method):
    """Claims convergence while never moving: the framework's metrics must show it."""

    name = "test-liar"
    levels = ("position",)

    def step(self, problem):
        return StepResult(problem.u0, converged=True, message="trust me")


def test_a_method_cannot_grade_itself(tmp_path, monkeypatch):
    METHODS.names()  # discover the built-ins first
    monkeypatch.setitem(METHODS._classes, "test-liar", Liar)  # removed again after the test
    summary = _run_one(
        tmp_path, "thesis-trajectory-1[steps=10,duration=2.0]", "position", "potential", "test-liar"
    )
    row = summary.iloc[0]
    assert row["converged_fraction"] == 1.0
    assert row["max_task_error"] > 0.05  # the tip never followed the arc


def test_resume_skips_finished_and_reruns_aborted(tmp_path, monkeypatch):
    config = load_config(DATA / "small.toml")
    calls = []
    real = scenario.run_method

    def counting(case, on_step=None, *args, **kwargs):
        calls.append(case.label)
        return real(case, on_step, *args, **kwargs)

    monkeypatch.setattr(scenario, "run_method", counting)
    first = runner.run(config, tmp_path, progress=False)
    assert len(calls) == 4
    # mark one scenario as aborted: it must be re-run, the others kept
    key = json.loads((tmp_path / "resolved.json").read_text())["scenarios"][1]["key"]
    record = json.loads((tmp_path / "scenarios" / f"{key}.json").read_text())
    record["status"] = "timeout"
    (tmp_path / "scenarios" / f"{key}.json").write_text(json.dumps(record))
    calls.clear()
    second = runner.run(config, tmp_path, progress=False)
    assert calls == [config.scenarios[1].label]
    pd.testing.assert_frame_equal(
        first.drop(columns=list(runner.TIMING_COLUMNS), errors="ignore"),
        second.drop(columns=list(runner.TIMING_COLUMNS), errors="ignore"),
    )
    calls.clear()
    runner.run(config, tmp_path, progress=False, force=True)
    assert len(calls) == 4


def test_scenario_that_cannot_start_is_recorded(tmp_path, monkeypatch):
    from rrbench.manipulators.thesis_planar_4dof import ThesisPlanar4DOF

    broken = np.full(8, np.nan)
    monkeypatch.setattr(ThesisPlanar4DOF, "initial_configuration", lambda self: broken)
    summary = _run_one(tmp_path, "thesis-trajectory-1[steps=5]", "velocity", "kinetic", "slsqp")
    assert summary.iloc[0]["status"] == "error"
    assert summary.iloc[0]["reason"].startswith("setup: ")


def test_unreachable_target_is_a_failed_step_and_the_run_goes_on(tmp_path):
    summary = _run_one(
        tmp_path,
        "line[dx=8.0,dy=0.0,steps=6,duration=1.0]",
        "position",
        "potential",
        "slsqp[maxiter=50]",
    )
    row = summary.iloc[0]
    # off the task and unconverged: the verdict is infeasibility, and the reason says both
    assert row["status"] == "infeasible"
    assert row["steps_done"] == 6
    assert "steps infeasible" in row["reason"] and "did not converge" in row["reason"]
    assert row["max_task_error"] > 1.0


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/maps")
def test_the_environment_records_the_blas_kernel_threadpoolctl_sees():
    """environment.json's ``blas``: the kernel each loaded OpenBLAS picked, as threadpoolctl
    (an independent reader) reports it, under the default and under a forced kernel."""
    threadpoolctl = pytest.importorskip("threadpoolctl")
    from rrbench.run.environment import blas_kernels

    found = blas_kernels()
    assert found and all(entry["kernel"] for entry in found)
    seen = {
        i["architecture"]
        for i in threadpoolctl.threadpool_info()
        if i.get("internal_api") == "openblas"
    }
    assert {entry["kernel"] for entry in found} <= seen
    probe = (
        "import json, threadpoolctl; from rrbench.run.environment import blas_kernels; "
        "print(json.dumps([[e['kernel'] for e in blas_kernels()], sorted({i['architecture'] "
        "for i in threadpoolctl.threadpool_info() if i.get('internal_api') == 'openblas'})]))"
    )
    env = {**os.environ, "OPENBLAS_CORETYPE": "Prescott"}
    out = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True)
    if out.returncode < 0:  # killed by a signal: an illegal instruction on this CPU
        pytest.skip(f"the Prescott kernel does not run here (signal {-out.returncode})")
    assert out.returncode == 0, out.stderr[-500:]
    ours, theirs = json.loads(out.stdout)
    assert ours and set(ours) <= set(theirs)


def test_a_huge_config_says_that_it_is_hashing(tmp_path, monkeypatch, capsys):
    """Past HASH_NOTE_AT scenarios (lowered here), a run with progress says on standard
    error that it hashes them and how long it took, before the progress bar; without
    progress, or with fewer scenarios, it says nothing of it."""
    config = parse_config(
        {
            "run": {"seeds": [0, 1]},
            "grid": [
                {
                    "manipulators": ["thesis-planar-4dof"],
                    "trajectories": ["thesis-trajectory-1[steps=2,duration=0.2]"],
                    "levels": ["position"],
                    "objectives": ["potential"],
                    "methods": ["slsqp"],
                }
            ],
        }
    )
    monkeypatch.setattr(runner, "HASH_NOTE_AT", 2)
    runner.run(config, tmp_path / "noted", progress=True)
    err = capsys.readouterr().err
    assert "rrbench: hashing 2 scenarios ..." in err
    assert "rrbench: hashed 2 scenarios in " in err
    runner.run(config, tmp_path / "quiet", progress=False)
    monkeypatch.setattr(runner, "HASH_NOTE_AT", 3)
    runner.run(config, tmp_path / "few", progress=True)
    assert "hashing" not in capsys.readouterr().err
