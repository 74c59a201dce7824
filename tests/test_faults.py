"""Fault injection: hostile plugins (tests/plugins/rrbench_fault_plugins.py) on every executor.

Kills of the run, hangs with child processes, leaked process state, odd answers,
damaged run directories and bad input: each ends in a status or a one-line
error, never in an orphan process, a traceback or lost data. Time limits are
short so that the module stays fast.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pandas as pd
import pytest

from bench import runner
from bench.config import parse_config
from bench.executors import DaskExecutor, InlineExecutor, ProcessExecutor, SerialExecutor

PLUGINS = Path(__file__).parent / "plugins"
ROOT = Path(__file__).resolve().parents[1]
TAG = "RRBENCH_FAULT_TAG"
EXECUTORS = ("processes", "serial", "dask", "inline")


@pytest.fixture
def hostile(monkeypatch):
    """The hostile plugins, importable by workers, registered for one test."""
    monkeypatch.syspath_prepend(str(PLUGINS))
    import rrbench_fault_plugins

    with rrbench_fault_plugins.registered():
        yield rrbench_fault_plugins


def _executor(name: str):
    if name == "dask":
        pytest.importorskip("distributed")
        return DaskExecutor(workers=1)
    return {"processes": ProcessExecutor(workers=1), "serial": SerialExecutor()}.get(
        name, InlineExecutor()
    )


def _grid(methods, steps=3, **extra):
    grid = {
        "manipulators": ["thesis-planar-4dof"],
        "trajectories": [f"thesis-trajectory-1[steps={steps},duration=0.3]"],
        "levels": ["position"],
        "objectives": ["potential"],
        "methods": list(methods),
    }
    grid.update(extra)
    return grid


def _config(*grids, **run):
    return parse_config({"run": {"seeds": [0], **run}, "grid": list(grids)})


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat", "rb") as stat:
            return stat.read().rsplit(b")", 1)[1].split()[0] not in (b"Z", b"X")
    except OSError:
        return False


def _tagged(tag: str) -> dict[int, str]:
    """Live processes whose environment holds TAG=tag: pid -> command line."""
    found = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/environ", "rb") as env:
                if f"{TAG}={tag}\0".encode() not in env.read() + b"\0":
                    continue
            with open(f"/proc/{entry}/cmdline", "rb") as cmd:
                line = cmd.read().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if _alive(int(entry)):
            found[int(entry)] = line
    return found


def _kill_all(tag: str) -> None:
    for pid in _tagged(tag):
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass


HANG_CONFIG = """
[run]
name = "hang"

[[grid]]
manipulators = ["thesis-planar-4dof"]
trajectories = ["thesis-trajectory-1[steps=4,duration=0.4]"]
levels = ["position"]
objectives = ["potential"]
methods = ["fault-hang-child[megabytes=64]"]
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_a_killed_run_leaves_no_process_on_any_executor(sig, tmp_path):
    """`rrbench run`, killed while its plugin hangs holding memory and a `sleep 987` child.

    The four executors run at once (one run each); within 5 s of each run's death no
    process it started is left: no fork server, no worker, no reaper, no `sleep`.
    """
    config = tmp_path / "hang.toml"
    config.write_text(HANG_CONFIG)
    executors = [e for e in EXECUTORS if e != "dask" or _has_dask()]
    runs = {}
    for name in executors:
        tag = uuid.uuid4().hex
        env = dict(
            os.environ,
            **{TAG: tag},
            PYTHONPATH=os.pathsep.join([str(PLUGINS), str(ROOT), os.environ.get("PYTHONPATH", "")]),
            RRBENCH_PLUGIN_MODULES="rrbench_fault_plugins",
        )
        args = [sys.executable, "-m", "bench.cli", "run", str(config), "--quiet", "--no-report"]
        args += ["--out", str(tmp_path / name), "--executor", name, "--workers", "1"]
        if name in ("serial", "inline"):
            args.remove("--workers")
            args.remove("1")
        proc = subprocess.Popen(args, env=env, cwd=ROOT, stderr=subprocess.DEVNULL)
        runs[name] = (proc, tag)
    try:
        left = {}
        for name, (proc, tag) in runs.items():
            deadline = time.monotonic() + 90
            while not any(cmd.startswith("sleep 987") for cmd in _tagged(tag).values()):
                assert proc.poll() is None, f"{name}: the run ended before its plugin hung"
                assert time.monotonic() < deadline, f"{name}: the plugin never started its child"
                time.sleep(0.1)
            proc.send_signal(sig)
            proc.wait(timeout=30)
            gone_by = time.monotonic() + 5.0
            while _tagged(tag) and time.monotonic() < gone_by:
                time.sleep(0.1)
            left[name] = sorted(_tagged(tag).values())
        assert left == {name: [] for name in runs}
    finally:
        for proc, tag in runs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            _kill_all(tag)


def _has_dask() -> bool:
    try:
        import distributed  # noqa: F401
    except ImportError:
        return False
    return True


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("executor", ["processes", "serial", "dask"])
def test_a_timeout_kills_the_workers_whole_process_group(executor, hostile, tmp_path):
    pidfile = tmp_path / "pids"
    config = _config(_grid([f"fault-hang-child[pidfile={pidfile}]"], timeout=0.2))
    summary = runner.run(config, tmp_path / "out", progress=False, executor=_executor(executor))
    assert list(summary["status"]) == ["timeout"]
    child, worker = (int(p) for p in pidfile.read_text().split())
    deadline = time.monotonic() + 5.0
    while (_alive(child) or _alive(worker)) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(child), "the plugin's own child outlived the timeout kill"
    assert not _alive(worker)


# -- every scenario starts from the same process state ---------------------------------------


@pytest.mark.parametrize("executor", EXECUTORS)
def test_a_plugin_that_changes_process_state_does_not_reach_the_next_scenario(
    executor, hostile, tmp_path
):
    """np.seterr(all="raise"), an "error" warning filter and reseeded RNGs stay in one scenario.

    The probe divides by zero and warns (both raise under the hostile state) and
    records the state it sees: after the hostile plugin, on the same worker, it
    sees what it sees alone.
    """
    alone = runner.run(
        _config(_grid(["fault-probe"])),
        tmp_path / "alone",
        progress=False,
        executor=_executor(executor),
    )
    after = runner.run(
        _config(_grid(["fault-seterr", "fault-probe"])),
        tmp_path / "after",
        progress=False,
        executor=_executor(executor),
    )
    assert list(after["status"]) == ["ok", "ok"]
    assert alone["status"].tolist() == ["ok"]

    def messages(out):
        steps = pd.read_parquet(out / "steps.parquet")
        return steps.loc[steps["method"] == "fault-probe", "message"].tolist()

    assert messages(tmp_path / "after") == messages(tmp_path / "alone")
    assert "('divide', 'warn')" in messages(tmp_path / "alone")[0]
