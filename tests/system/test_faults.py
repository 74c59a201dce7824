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

from rrbench.run import runner
from rrbench.run.config import parse_config
from rrbench.run.dask_backend import DaskExecutor
from rrbench.run.local import InlineExecutor, ProcessExecutor, SerialExecutor

PLUGINS = Path(__file__).parents[1] / "plugins"
ROOT = Path(__file__).resolve().parents[2]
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
        args = [sys.executable, "-m", "rrbench.cli", "run", str(config), "--quiet", "--no-report"]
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
            gone_by = time.monotonic() + 30.0  # the reapers look every 0.2 s; a loaded machine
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
    deadline = time.monotonic() + 30.0  # killed at once; 30 s for a loaded machine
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
    # holding the start is infeasible at the position level: a verdict, not a crash
    assert list(after["status"]) == ["infeasible", "infeasible"]
    assert alone["status"].tolist() == ["infeasible"]

    def messages(out):
        steps = pd.read_parquet(out / "steps.parquet")
        return steps.loc[steps["method"] == "fault-probe", "message"].tolist()

    assert messages(tmp_path / "after") == messages(tmp_path / "alone")
    assert "('divide', 'warn')" in messages(tmp_path / "alone")[0]


# -- odd answers, leaving the interpreter, floods, stops before the first step ---------------

ODD = {
    "string": "step 1: solution must be real numbers, got dtype <U12",
    "iterations": "step 1: iterations must be an integer, got str",
    "converged": "step 1: converged must be a bool, got ndarray",
    "message": "step 1: message must be a string, got _Unprintable",
    "complex": "step 1: solution must be real numbers, got dtype complex128",
}


@pytest.mark.parametrize("executor", EXECUTORS)
def test_odd_step_results_are_invalid_with_the_reason_on_every_executor(
    executor, hostile, tmp_path
):
    methods = [f"fault-odd[field={f}]" for f in ODD]
    leave = ["fault-leave[how=sysexit]"]
    if executor != "inline":  # inline, a KeyboardInterrupt is the user's: it stops the run
        leave += ["fault-leave[how=keyboard]", "fault-leave[how=osexit]", "fault-leave[how=segv]"]
    config = _config(_grid(methods + leave))
    summary = runner.run(config, tmp_path / "out", progress=False, executor=_executor(executor))
    pairs = zip(summary["status"], summary["reason"], strict=True)
    got = dict(zip(summary["method"], pairs, strict=True))
    for field, reason in ODD.items():
        name = "fault-odd" if field == "string" else f"fault-odd[field={field}]"
        assert got[name] == ("invalid", reason)
    steps = pd.read_parquet(tmp_path / "out" / "steps.parquet")
    kept = steps[steps["method"].str.startswith("fault-odd")].groupby("method")["step"].max()
    assert (kept == 0).all()  # the step before the odd answer is kept, on every executor
    assert got["fault-leave"][0] == "error"
    assert "sys.exit(3) (SystemExit)" in got["fault-leave"][1]
    if executor != "inline":
        assert got["fault-leave[how=keyboard]"][0] == "error"
        assert "KeyboardInterrupt" in got["fault-leave[how=keyboard]"][1]
        assert got["fault-leave[how=osexit]"][0] == "error"
        assert "exit code 3: the plugin called os._exit" in got["fault-leave[how=osexit]"][1]
        assert "after step" in got["fault-leave[how=osexit]"][1] or executor == "dask"
        segv = got["fault-leave[how=segv]"]
        assert segv[0] == "error" and "killed by SIGSEGV: a crash in compiled code" in segv[1]


@pytest.mark.parametrize("executor", ["inline", "serial"])
def test_a_scenario_that_stops_before_its_first_step_keeps_its_reason(executor, hostile, tmp_path):
    config = _config(
        _grid(["fault-stop[where=setup]", "fault-stop[where=step]", "fault-stop[where=nan]"])
    )
    summary = runner.run(config, tmp_path / "a", progress=False, executor=_executor(executor))
    assert list(zip(summary["status"], summary["reason"], strict=True)) == [
        ("error", "setup: RuntimeError: cannot set up"),
        ("error", "step 0: RuntimeError: fails at its first step"),
        ("diverged", "step 0: non-finite solution"),
    ]
    timed = runner.run(
        _config(_grid(["slsqp"])),
        tmp_path / "b",
        progress=False,
        executor=_executor(executor),
        timeout=1e-9,
    )
    got = list(zip(timed["status"], timed["reason"], strict=True))
    assert got == [("timeout", "step 0: exceeded 1e-09 s")]


def test_messages_are_capped_and_result_files_share_one_mode(hostile, tmp_path):
    out = tmp_path / "out"
    runner.run(_config(_grid(["fault-chatty[kilobytes=1000]"])), out, progress=False)
    steps = pd.read_parquet(out / "steps.parquet")
    lengths = steps["message"].str.len()
    assert (lengths < 2100).all() and (lengths > 2000).all()
    assert steps["message"].str.endswith("more characters]").all()
    assert (out / "steps.csv").stat().st_size < 100_000  # 3 steps of 1 MB each, cut
    modes = {
        p.relative_to(out).as_posix(): p.stat().st_mode & 0o777
        for p in out.rglob("*")
        if p.is_file()
    }
    assert len(set(modes.values())) == 1, modes


def test_diverged_is_cached_like_ok_and_failures_are_not(hostile, tmp_path):
    config = _config(_grid(["fault-stop[where=nan]", "fault-stop[where=step]", "slsqp"]))
    first = runner.run(config, tmp_path, progress=False)
    assert list(first["status"]) == ["diverged", "error", "ok"]
    runner.run(config, tmp_path, progress=False)
    import json

    env = json.loads((tmp_path / "environment.json").read_text())
    assert env["executed"] == 1  # only the error ran again


# -- the run directory: lock, marker, damaged records --------------------------------------


def test_a_second_run_into_a_directory_in_use_is_refused_naming_the_holder(tmp_path, capsys):
    from rrbench.cli import main

    out = tmp_path / "out"
    config = _config(_grid(["slsqp"]))
    runner.run(config, out, progress=False)
    with runner.RunLock(out):
        with pytest.raises(runner.RunDirectoryError, match=rf"in use .*\(pid {os.getpid()}\)"):
            runner.run(config, out, progress=False)
        cfg = tmp_path / "c.toml"
        cfg.write_text(HANG_CONFIG.replace("fault-hang-child[megabytes=64]", "slsqp"))
        assert main(["run", str(cfg), "--out", str(out), "--quiet", "--executor", "inline"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and f"pid {os.getpid()}" in err and "--wait" in err
    runner.run(config, out, progress=False)  # the lock went with its holder


@pytest.mark.parametrize("out", [".", ""])
def test_a_users_directory_is_never_overwritten(out, tmp_path, capsys, monkeypatch):
    from rrbench.cli import main

    mine = {"config.toml": "mine = 1\n", "summary.csv": "a,b\n1,2\n", "report.html": "<p>mine"}
    for name, text in mine.items():
        (tmp_path / name).write_text(text)
    monkeypatch.chdir(tmp_path)
    cfg = tmp_path.parent / f"{tmp_path.name}-valid.toml"
    cfg.write_text(HANG_CONFIG.replace("fault-hang-child[megabytes=64]", "slsqp"))
    assert main(["run", str(cfg), "--out", out, "--quiet", "--executor", "inline"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not an rrbench run directory" in err
    assert {p.name: p.read_text() for p in tmp_path.iterdir()} == mine


def _finished_run(out):
    config = _config(_grid(["slsqp", "lagrange-position"]))
    runner.run(config, out, progress=False)
    return config


def test_a_damaged_or_copied_record_is_run_again_and_the_run_says_so(tmp_path, capsys):
    out = tmp_path / "out"
    config = _finished_run(out)
    expected = pd.read_parquet(out / "steps.parquet").drop(
        columns=list(runner.TIMING_COLUMNS), errors="ignore"
    )
    keys = [
        s["key"] for s in __import__("json").loads((out / "resolved.json").read_text())["scenarios"]
    ]
    table = out / "scenarios" / f"{keys[0]}.parquet"
    table.write_bytes(table.read_bytes()[:200])  # truncated
    record = out / "scenarios" / f"{keys[1]}.json"
    record.write_text((out / "scenarios" / f"{keys[0]}.json").read_text())  # copied over
    capsys.readouterr()
    runner.run(config, out, progress=False)
    err = capsys.readouterr().err
    assert f"{keys[0]}.parquet: unreadable" in err and "running it again" in err
    assert f"{keys[1]}.json: holds the record of key '{keys[0]}'" in err
    got = pd.read_parquet(out / "steps.parquet").drop(
        columns=list(runner.TIMING_COLUMNS), errors="ignore"
    )
    pd.testing.assert_frame_equal(got, expected)


def _cli(*args):
    done = subprocess.run(
        [sys.executable, "-m", "rrbench.cli", *args],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
        env=dict(
            os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
        ),
    )
    return done.returncode, done.stdout, done.stderr


def test_damaged_run_files_are_one_line_errors_for_show_and_report(tmp_path):
    from rrbench.cli import main

    good = tmp_path / "good"
    _finished_run(good)
    cases = {
        "summary.parquet": lambda d: (d / "summary.parquet").write_bytes(
            (d / "summary.parquet").read_bytes()[:300]
        ),
        "steps.parquet": lambda d: (d / "steps.parquet").write_bytes(
            (d / "steps.parquet").read_bytes()[:300]
        ),
        "foreign": lambda d: pd.DataFrame({"x": [1.0]}).to_parquet(d / "summary.parquet"),
        "resolved.json": lambda d: (d / "resolved.json").write_text('"just a string"'),
        "no steps": lambda d: (d / "steps.parquet").unlink(),
    }
    named = {
        "summary.parquet": "summary.parquet",
        "steps.parquet": "steps.parquet",
        "foreign": "summary.parquet",
        "resolved.json": "resolved.json",
        "no steps": "steps.parquet: missing",
    }
    import contextlib
    import io
    import shutil

    for case, damage in cases.items():
        run_dir = tmp_path / case.replace(" ", "-")
        shutil.copytree(good, run_dir)
        damage(run_dir)
        for command in ("show", "report"):
            err = io.StringIO()
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                code = main([command, str(run_dir)])
            text = err.getvalue()
            assert code == 2, (case, command, text)
            assert text.count("\n") == 1 and named[case] in text, (case, command, text)
            assert "Traceback" not in text
        assert not (run_dir / "report.html").exists()


def test_show_and_report_both_read_an_interrupted_run_and_say_it_is_partial(tmp_path, capsys):
    from rrbench.cli import main

    out = tmp_path / "out"
    _finished_run(out)
    for name in ("summary.parquet", "summary.csv", "steps.parquet", "steps.csv"):
        (out / name).unlink()
    key = __import__("json").loads((out / "resolved.json").read_text())["scenarios"][1]["key"]
    (out / "scenarios" / f"{key}.json").unlink()  # the second one never finished
    assert main(["show", str(out)]) == 0
    shown = capsys.readouterr().out
    assert "partial run (interrupted): 1 of 2 scenarios finished" in shown
    target = tmp_path / "report.html"
    assert main(["report", str(out), "--out", str(target)]) == 0
    assert target.exists()


def test_report_out_onto_a_directory_is_refused_without_leftovers(tmp_path, capsys):
    from rrbench.cli import main

    out = tmp_path / "out"
    _finished_run(out)
    target = tmp_path / "existing"
    target.mkdir()
    assert main(["report", str(out), "--out", str(target)]) == 2
    assert "is a directory" in capsys.readouterr().err
    assert list(tmp_path.glob(".*tmp")) == [] and list(target.iterdir()) == []


# -- bad input: one line, exit 2, before any scenario runs ---------------------------------


CONFIG_ERRORS = {
    "seeds = [99999999999999999999]": "run.seeds",
    "timeout = nan": "run.timeout",
    "timeout = inf": "run.timeout",
    'name = "a\\u0000b"': "run.name",
}


@pytest.mark.parametrize("line", list(CONFIG_ERRORS))
def test_bad_config_values_are_one_line_errors_before_any_scenario(line, tmp_path, capsys):
    from rrbench.cli import main

    cfg = tmp_path / "bad.toml"
    cfg.write_text(
        HANG_CONFIG.replace('name = "hang"', line).replace(
            "fault-hang-child[megabytes=64]", "slsqp"
        )
    )
    out = tmp_path / "out"
    assert main(["run", str(cfg), "--out", str(out), "--quiet", "--executor", "inline"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and CONFIG_ERRORS[line] in err
    assert not out.exists()


def test_a_binary_config_is_a_one_line_error(tmp_path, capsys):
    from rrbench.cli import main

    cfg = tmp_path / "bad.toml"
    cfg.write_bytes(b"\xff\xfe\x00binary\x80")
    assert main(["run", str(cfg), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a UTF-8 text file" in err


@pytest.mark.parametrize(
    "args, key",
    [
        (["--target", "nan,nan"], "--target"),
        (["--target", "inf,1"], "--target"),
        (["--target", "4.5,6.0", "--seed", "-1"], "--seed"),
    ],
)
def test_bad_solve_input_is_a_one_line_error(args, key, capsys):
    from rrbench.cli import main

    assert main(["solve", *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"'{key}'" in err


@pytest.mark.parametrize("address", ["garbage://x", "tcp://127.0.0.1:1"])
def test_a_bad_or_unreachable_dask_scheduler_is_a_one_line_error(address, tmp_path, capsys):
    pytest.importorskip("distributed")
    from rrbench.cli import main
    from rrbench.run import dask_backend

    assert dask_backend.SCHEDULER_TIMEOUT <= 5.0
    cfg = tmp_path / "c.toml"
    cfg.write_text(HANG_CONFIG.replace("fault-hang-child[megabytes=64]", "slsqp"))
    args = ["run", str(cfg), "--out", str(tmp_path / "o"), "--quiet", "--executor", "dask"]
    assert main([*args, "--scheduler", address]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot reach the Dask scheduler" in err


def test_a_plugin_that_raises_systemexit_at_import_is_skipped(monkeypatch):
    from rrbench import registry as registry_module
    from rrbench.method import Method

    class EntryPoint:
        name = "exits"
        value = "somewhere:thing"

        def load(self):
            raise SystemExit(4)

    monkeypatch.setattr(registry_module, "entry_points", lambda group: [EntryPoint()])
    reg = registry_module.Registry("method", entry_point_group="rrbench.methods")
    with pytest.warns(RuntimeWarning, match="skipping method plugin 'exits'.*SystemExit"):
        assert reg.names() == []
    assert "exits" in reg.broken
    assert issubclass(Method, registry_module.Plugin)


STRICT_CONFIG = """
[run]
name = "strict"

[[grid]]
manipulators = ["thesis-planar-4dof"]
trajectories = ["thesis-trajectory-1[steps=3,duration=0.3]"]
levels = ["position"]
objectives = ["potential"]
methods = ["fault-stop[where=nan]", "slsqp"]
"""


def test_strict_exits_1_on_any_non_ok(tmp_path):
    """A NaN answer is diverged (exit 0); with --strict, exit 1."""
    cfg = tmp_path / "strict.toml"
    cfg.write_text(STRICT_CONFIG)
    env = dict(
        os.environ,
        PYTHONPATH=os.pathsep.join([str(PLUGINS), str(ROOT), os.environ.get("PYTHONPATH", "")]),
        RRBENCH_PLUGIN_MODULES="rrbench_fault_plugins",
    )
    base = [sys.executable, "-m", "rrbench.cli", "run", str(cfg), "--quiet", "--no-report"]
    base += ["--executor", "processes", "--workers", "2"]
    runs = {}
    for strict in (False, True):
        args = [*base, "--out", str(tmp_path / f"out-{strict}")] + (["--strict"] if strict else [])
        runs[strict] = subprocess.run(
            args, env=env, cwd=ROOT, capture_output=True, text=True, timeout=180
        )
    assert runs[False].returncode == 0, runs[False].stderr
    assert runs[True].returncode == 1, runs[True].stderr
