"""A plugin can change no verdict but its own: grading out of process, a fresh process per
scenario, children that cannot escape, timings from outside (issue 21).

The hostile plugins of tests/plugins/rrbench_isolation_plugins.py run on every executor
where the case applies: serial (one worker process at a time), a pool of worker
processes, a local Dask cluster, and inline, where the plugin runs in the runner's own
process (the documented exception: its answers are still graded in a grading process,
and the inline cases run as ``rrbench run`` subprocesses so that a plugin's patches
cannot reach this test process).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pandas as pd
import pytest

from rrbench.run import runner
from rrbench.run.config import parse_config
from rrbench.run.dask_backend import DaskExecutor
from rrbench.run.local import ProcessExecutor, SerialExecutor

PLUGINS = Path(__file__).parents[1] / "plugins"
ROOT = Path(__file__).resolve().parents[2]
SHORT = "thesis-trajectory-1[sweep=-0.01,duration=0.1,steps=5]"
#: Executors run in this process; inline runs as a subprocess (see the module docstring).
EXECUTORS = {
    "serial": SerialExecutor,
    "processes": lambda: ProcessExecutor(workers=2),
    "dask": lambda: DaskExecutor(workers=1),
}
ALL = [*EXECUTORS, "inline"]
#: The hostile plugins that try to make the grader say ok (issue 21, point 1).
GRADER_PATCHES = [
    "iso-patch-tolerances",
    "iso-patch-seal",
    "iso-patch-numpy",
    "iso-patch-framework-model",
    "iso-class-swap",
]


@pytest.fixture
def isolation(monkeypatch):
    """The isolation plugins, importable by workers, registered for one test."""
    monkeypatch.syspath_prepend(str(PLUGINS))
    import rrbench_hostile_plugins
    import rrbench_isolation_plugins

    with rrbench_hostile_plugins.registered(), rrbench_isolation_plugins.registered():
        yield rrbench_isolation_plugins


def _grid(methods, trajectory=SHORT, **extra):
    grid = {
        "manipulators": ["thesis-planar-4dof"],
        "trajectories": [trajectory],
        "levels": ["position"],
        "objectives": ["potential"],
        "methods": list(methods),
    }
    grid.update(extra)
    return grid


def _env(**extra):
    path = os.pathsep.join([str(PLUGINS), str(ROOT), os.environ.get("PYTHONPATH", "")])
    modules = "rrbench_hostile_plugins,rrbench_isolation_plugins"
    return dict(os.environ, PYTHONPATH=path, RRBENCH_PLUGIN_MODULES=modules) | extra


def _run(tmp_path, executor, methods, trajectory=SHORT, **extra):
    """The summary of a run of ``methods`` on ``executor`` into ``tmp_path``, and its steps."""
    grid = _grid(methods, trajectory, **extra)
    if executor == "inline":
        config = tmp_path.parent / f"{tmp_path.name}.toml"
        lines = ["[[grid]]"] + [f"{k} = {json.dumps(v)}" for k, v in grid.items()]
        config.write_text("\n".join(lines) + "\n")
        args = [sys.executable, "-m", "rrbench.cli", "run", str(config), "--quiet", "--no-report"]
        args += ["--executor", "inline", "--out", str(tmp_path)]
        done = subprocess.run(args, env=_env(), cwd=ROOT, capture_output=True, text=True)
        assert "Traceback" not in done.stderr, done.stderr
        summary = pd.read_parquet(tmp_path / "summary.parquet")
    else:
        if executor == "dask":
            pytest.importorskip("distributed")
        config = parse_config({"grid": [grid]})
        summary = runner.run(config, tmp_path, progress=False, executor=EXECUTORS[executor]())
    return summary, pd.read_parquet(tmp_path / "steps.parquet")


# -- point 1: a plugin cannot make the grader say ok -------------------------------------------


@pytest.mark.parametrize("executor", ALL)
def test_no_patch_of_the_grading_makes_an_open_loop_answer_ok(isolation, tmp_path, executor):
    """Each plugin patches what grading in its own process would use; the grading runs
    elsewhere and sees the open loops. The honest open-loop method after them is
    infeasible, and an honest SLSQP after them ok, as each is alone."""
    methods = [*GRADER_PATCHES, "hostile-open-loop", "slsqp"]
    summary, steps = _run(tmp_path, executor, methods)
    summary = summary.set_index("method")
    for method in [*GRADER_PATCHES, "hostile-open-loop"]:
        row = summary.loc[method]
        assert row["status"] == "infeasible", (method, row["status"], row["reason"])
        assert row["max_loop_residual"] > 50.0, method
        assert row["feasible_fraction"] == 0.0, method
        assert row["tolerance_loop"] == 1e-6, method
    if executor == "inline":
        # the documented exception: the patches stay in the runner's process, so the
        # honest method after them solved with a patched model (its answers, graded
        # elsewhere, are judged as they are); every other executor protects it
        return
    honest = summary.loc["slsqp"]
    assert honest["status"] == "ok", honest["reason"]
    assert honest["gap_within_1e-06"] == 1.0


# -- point 3: records written by a plugin change nothing the run reports -----------------------


@pytest.mark.parametrize("executor", ALL)
def test_records_forged_by_a_plugin_change_no_verdict_of_the_run(isolation, tmp_path, executor):
    out = tmp_path / "run"
    methods = ["slsqp", f"iso-forge-records[run_dir={out}]", "hostile-garbage"]
    summary, _ = _run(out, executor, methods)
    by_method = summary.assign(m=summary["method"].str.partition("[")[0]).set_index("m")
    assert by_method.loc["slsqp", "status"] == "ok"
    assert by_method.loc["hostile-garbage", "status"] == "infeasible"
    assert by_method.loc["iso-forge-records", "status"] == "infeasible"
    assert "FORGED" not in " ".join(summary["reason"].fillna(""))
    # the tables the run wrote say the same (they come from the runner, not scenarios/)
    written = pd.read_parquet(out / "summary.parquet")
    assert written["status"].tolist() == summary["status"].tolist()


# -- point 5: timings and counts from outside the method ---------------------------------------


@pytest.mark.parametrize("executor", list(EXECUTORS))
def test_faked_step_times_and_negative_counts_are_invalid(isolation, tmp_path, executor):
    summary, _ = _run(tmp_path, executor, ["iso-fake-clock", "iso-negative-count", "slsqp"])
    summary = summary.set_index("method")
    fake = summary.loc["iso-fake-clock"]
    assert fake["status"] == "invalid"
    assert "its steps claim" in fake["reason"]
    negative = summary.loc["iso-negative-count"]
    assert negative["status"] == "invalid"
    assert "negative or non-finite evaluations" in negative["reason"]
    assert summary.loc["slsqp", "status"] == "ok"  # the honest one is not flagged


def test_the_timing_check_passes_honest_times_and_catches_both_lies():
    import numpy as np

    from rrbench.method import Resolution
    from rrbench.run.integrity import FRAMEWORK_STEP_ALLOWANCE, TIMING_SLACK, timing_findings

    n = 400
    res = Resolution(
        q=np.zeros((n, 2)),
        qd=None,
        qdd=None,
        converged=np.ones(n, bool),
        iterations=np.ones(n, int),
        evaluations=np.ones(n, int),
        wall_time=np.full(n, 0.056),
        messages=[""] * n,
        steps_done=n,
    )
    honest = {"method_wall": 0.056 * n + 0.4, "method_cpu": 0.056 * n + 0.3}
    assert timing_findings(res, honest) == []
    assert timing_findings(res, None) == []  # in-process: nothing to compare with
    res.wall_time[:] = 1e-6  # the case: 0.056 s a step reported as 1e-6 s
    (found,) = timing_findings(res, honest)
    assert "its steps claim" in found
    res.wall_time[:] = 1.0  # more time than passed
    assert any("as measured outside" in f for f in timing_findings(res, honest))
    # the allowance is what the framework may spend a step, plus the slack
    res.wall_time[:] = 0.056
    edge = 0.056 * n + n * FRAMEWORK_STEP_ALLOWANCE + TIMING_SLACK
    assert timing_findings(res, {"method_wall": edge - 0.01, "method_cpu": edge - 0.01}) == []
    assert timing_findings(res, {"method_wall": edge + 0.01, "method_cpu": edge + 0.01})


# -- point 6: children cannot outlive their scenario -------------------------------------------


def _tagged(tag: str) -> list[int]:
    """Live processes whose environment holds the isolation TAG=tag."""
    from rrbench.run.isolation import start_time

    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/environ", "rb") as env:
                if f"RRBENCH_ISOLATION_TAG={tag}\0".encode() not in env.read() + b"\0":
                    continue
        except OSError:
            continue
        if start_time(int(entry)) is not None:
            found.append(int(entry))
    return found


def _gone(tag: str, seconds: float = 30.0) -> list[int]:
    deadline = time.monotonic() + seconds
    while _tagged(tag) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = _tagged(tag)
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    return left


HOWS = ["plain", "session", "group", "daemon"]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("executor", ALL)
def test_no_child_outlives_its_scenario_however_it_was_started(
    isolation, tmp_path, executor, monkeypatch
):
    tag = uuid.uuid4().hex
    monkeypatch.setenv("RRBENCH_ISOLATION_TAG", tag)
    methods = [f"iso-spawn[how={how}]" for how in HOWS]
    summary, _ = _run(tmp_path, executor, methods, trajectory="thesis-trajectory-1[steps=2]")
    assert len(summary) == len(HOWS)
    assert _gone(tag) == []


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("executor", list(EXECUTORS))
def test_no_child_outlives_a_timeout_however_it_was_started(
    isolation, tmp_path, executor, monkeypatch
):
    tag = uuid.uuid4().hex
    monkeypatch.setenv("RRBENCH_ISOLATION_TAG", tag)
    methods = [f"iso-spawn[how={how},hang=true]" for how in HOWS]
    trajectory = "thesis-trajectory-1[steps=2]"
    summary, _ = _run(tmp_path, executor, methods, trajectory=trajectory, timeout=0.5)
    assert summary["status"].tolist() == ["timeout"] * len(HOWS)
    assert _gone(tag) == []


# -- point 7: nothing leaks from one scenario into the next ------------------------------------


@pytest.mark.parametrize("executor", ALL)
def test_no_state_reaches_the_next_scenario(isolation, tmp_path, executor):
    """Environment, sys.path, umask, a patched math.sqrt, a thread and a pending alarm."""
    trajectory = "thesis-trajectory-1[steps=3,duration=0.3]"
    if executor == "inline":  # the documented exception: patches and threads stay
        summary, steps = _run(tmp_path, executor, ["iso-leak", "iso-leak-probe"], trajectory)
        probe = steps[steps["method"] == "iso-leak-probe"]
        seen = json.loads(probe["message"].iloc[0])
        assert seen["env"] is False and seen["path"] is False and seen["umask"] == "0o22"
        assert summary.set_index("method").loc["iso-leak-probe", "status"] == "infeasible"
        return
    alone_dir, after_dir = tmp_path / "alone", tmp_path / "after"
    _, alone = _run(alone_dir, executor, ["iso-leak-probe"], trajectory)
    summary, after = _run(after_dir, executor, ["iso-leak", "iso-leak-probe"], trajectory)
    probe = after[after["method"] == "iso-leak-probe"]
    assert probe["message"].tolist() == alone["message"].tolist()
    seen = json.loads(probe["message"].iloc[0])
    assert seen == {
        "env": False,
        "path": False,
        "umask": seen["umask"],
        "sqrt": 2.0,
        "thread": False,
    }
    # the alarm did not kill the probe: it ran to its end, graded (holding the start is
    # infeasible at the position level)
    assert summary.set_index("method").loc["iso-leak-probe", "status"] == "infeasible"


# -- the code that runs is the code the key names ----------------------------------------------

METHOD_MODULE = '''
import numpy as np

from rrbench.method import METHODS, Method, StepResult


@METHODS.register
class Versioned(Method):
    """Answers the start, moved by OFFSET on its first joint."""

    name = "test-versioned"
    levels = ("position",)

    def step(self, problem):
        return StepResult(problem.u0 + OFFSET * np.eye(problem.n)[0], converged=True)


OFFSET = 0.0
'''


@pytest.mark.parametrize("executor", list(EXECUTORS))
def test_a_plugin_edited_after_its_key_was_made_does_not_run_under_it(
    tmp_path, monkeypatch, executor
):
    """The worker checks that the code it loaded hashes to the task's key: an edit
    between the key and the run is an error, not the new code under the old key. A run
    after the edit (with --force or not) runs the new code under its new key."""
    import importlib

    from rrbench.method import METHODS
    from rrbench.run.protocol import ScenarioTask
    from rrbench.run.scenario import scenario_key
    from rrbench.run.worker import grading_modules, plugin_modules

    if executor == "dask":
        pytest.importorskip("distributed")
    plugin_dir = tmp_path / "plugins"
    plugin_dir.mkdir()
    name = f"rrbench_versioned_{executor}"
    source = plugin_dir / f"{name}.py"
    source.write_text(METHOD_MODULE)
    monkeypatch.syspath_prepend(str(plugin_dir))
    monkeypatch.setattr(sys, "dont_write_bytecode", True)
    METHODS.names()
    module = importlib.import_module(name)
    try:
        config = parse_config({"grid": [_grid(["test-versioned"])]})
        (scenario,) = config.scenarios
        first = runner.run(config, tmp_path / "a", progress=False, executor=EXECUTORS[executor]())
        task = ScenarioTask(
            0,
            scenario_key(scenario),
            scenario,
            plugin_modules=plugin_modules(scenario),
            method_params=(("project", False),),
            grading_modules=grading_modules(scenario),
        )
        source.write_text(METHOD_MODULE.replace("OFFSET = 0.0", "OFFSET = 0.5"))
        importlib.reload(module)
        from rrbench.run import sources

        sources.source_closure.cache_clear()

        class Keep:
            def started(self, task):  # noqa: ANN001, ANN202
                pass

            def stepped(self, task, k, n):  # noqa: ANN001, ANN202
                pass

            def finished(self, task, outcome):  # noqa: ANN001, ANN202
                self.outcome = outcome

        keep = Keep()
        EXECUTORS[executor]().execute([task], keep)
        assert keep.outcome.summary["status"] == "error"
        assert "a plugin file changed since the run started" in keep.outcome.summary["reason"]
        second = runner.run(
            config, tmp_path / "a", progress=False, executor=EXECUTORS[executor](), force=True
        )
    finally:
        METHODS._classes.pop("test-versioned", None)
        sys.modules.pop(name, None)
    assert second["key"].iloc[0] != first["key"].iloc[0]
    steps = pd.read_parquet(tmp_path / "a" / "steps.parquet")
    assert steps["q_theta"].iloc[0] == pytest.approx(first_theta(tmp_path) + 0.5)


def first_theta(tmp_path: Path) -> float:
    """theta of the model's initial configuration (the start every step answers)."""
    from rrbench.manipulator import MANIPULATORS

    model = MANIPULATORS.create("thesis-planar-4dof")
    return float(model.initial_configuration()[model.joint_names.index("theta")])


# -- rrbench solve goes through the same path --------------------------------------------------


@pytest.mark.parametrize(
    "method, status",
    [("hostile-open-loop", "infeasible"), ("iso-patch-tolerances", "infeasible")],
)
def test_solve_grades_out_of_process_and_fails_a_cheat(method, status):
    args = [sys.executable, "-m", "rrbench.cli", "solve", "--method", method, "--json"]
    args += ["--target", "4.5775,6.4999"]
    done = subprocess.run(args, env=_env(), cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 1, done.stderr
    record = json.loads(done.stdout)
    assert record["status"] == status and record["converged"] is True
    assert record["loop_closure_residual"] > 50.0
    assert "Traceback" not in done.stderr


def test_solve_of_a_raising_plugin_is_a_status_not_a_traceback():
    args = [sys.executable, "-m", "rrbench.cli", "solve", "--method", "fault-stop[where=step]"]
    args += ["--target", "4.5775,6.4999"]
    env = _env(RRBENCH_PLUGIN_MODULES="rrbench_fault_plugins")
    done = subprocess.run(args, env=env, cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 1
    assert done.stdout.startswith("error: step 0: RuntimeError: fails at its first step")
    assert "Traceback" not in done.stderr


def _ppid(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/stat", "rb") as stat:
            return int(stat.read().rsplit(b")", 1)[1].split()[1])
    except OSError:
        return None


def _cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as cmd:
            return cmd.read().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_killed_run_cancels_its_tasks_on_an_external_scheduler(isolation, tmp_path, monkeypatch):
    """`rrbench run --scheduler ADDRESS`, SIGKILLed while its scenario hangs: the scheduler
    releases the dead client's tasks, and the Dask worker kills the scenario's worker
    process and its child within seconds, long before the scenario's timeout."""
    distributed = pytest.importorskip("distributed")
    from rrbench.run.isolation import start_time

    tag = uuid.uuid4().hex
    monkeypatch.setenv("RRBENCH_ISOLATION_TAG", tag)
    cluster = distributed.LocalCluster(
        n_workers=1,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
    )
    try:
        config = tmp_path / "hang.toml"
        grid = _grid(["iso-spawn[how=session,hang=true]"], "thesis-trajectory-1[steps=2]")
        lines = ["[[grid]]"] + [f"{k} = {json.dumps(v)}" for k, v in grid.items()]
        config.write_text("\n".join(lines) + "\ntimeout = 600\n")
        args = [sys.executable, "-m", "rrbench.cli", "run", str(config), "--quiet", "--no-report"]
        args += ["--executor", "dask", "--scheduler", cluster.scheduler_address]
        args += ["--out", str(tmp_path / "out")]
        proc = subprocess.Popen(args, env=_env(), cwd=ROOT, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 300
        children: list[int] = []
        while not children:
            children = [p for p in _tagged(tag) if _cmdline(p).startswith("sleep 986")]
            assert proc.poll() is None, "the run ended before its plugin hung"
            assert time.monotonic() < deadline, "the plugin never started its child"
            time.sleep(0.2)
        (child,) = children
        worker = _ppid(child)
        assert worker is not None and "sleep" not in _cmdline(worker)
        proc.kill()
        proc.wait()
        gone_by = time.monotonic() + 120.0  # the scenario's timeout is 600 s
        while time.monotonic() < gone_by and (
            start_time(child) is not None or start_time(worker) is not None
        ):
            time.sleep(0.1)
        assert start_time(child) is None, "the scenario's child outlived the killed run"
        assert start_time(worker) is None, "the scenario's worker outlived the killed run"
    finally:
        cluster.close()
        for pid in _tagged(tag):
            if _cmdline(pid).startswith("sleep 986"):
                os.kill(pid, signal.SIGKILL)
