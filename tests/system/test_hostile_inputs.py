"""Crafted inputs and odd plugins of issue 21, point 9: each gives a status or a one-line
error with the real reason, never a traceback, a crash or a misleading message."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from rrbench import cli

PLUGINS = Path(__file__).parents[1] / "plugins"


@pytest.fixture
def hostile(monkeypatch):
    monkeypatch.syspath_prepend(str(PLUGINS))
    import rrbench_fault_plugins

    with rrbench_fault_plugins.registered():
        yield rrbench_fault_plugins


def _write_config(path: Path, methods: list[str], steps: int = 3) -> Path:
    listed = ", ".join(f'"{m}"' for m in methods)
    path.write_text(
        '[[grid]]\nmanipulators = ["thesis-planar-4dof"]\n'
        f'trajectories = ["thesis-trajectory-1[steps={steps},duration=0.3]"]\n'
        f'levels = ["position"]\nobjectives = ["potential"]\nmethods = [{listed}]\n'
    )
    return path


def test_a_run_where_no_scenario_did_a_step_says_why_and_can_be_shown(hostile, tmp_path, capsys):
    config = _write_config(tmp_path / "c.toml", ["fault-stop[where=setup]", "fault-stop"])
    out = tmp_path / "run"
    code = cli.main(["run", str(config), "--out", str(out), "--executor", "inline", "--quiet"])
    captured = capsys.readouterr()
    assert code == 1  # scenarios errored: a result, not a user error
    assert "RUN_DIR" not in captured.err and "no column" not in captured.err
    assert "setup: RuntimeError: cannot set up" in captured.out
    assert "warning: no report" not in captured.err
    assert (out / "report.html").is_file()
    assert cli.main(["show", str(out)]) == 0
    shown = capsys.readouterr().out
    assert "cannot set up" in shown
    assert cli.main(["report", str(out)]) == 0


@pytest.fixture
def odd(monkeypatch):
    monkeypatch.syspath_prepend(str(PLUGINS))
    import rrbench_odd_plugins

    with rrbench_odd_plugins.registered():
        yield rrbench_odd_plugins


def _executor(name: str):
    from rrbench.run.local import InlineExecutor, ProcessExecutor

    return ProcessExecutor(workers=1) if name == "processes" else InlineExecutor()


def _statuses(methods, tmp_path, executor):
    from rrbench.run import runner
    from rrbench.run.config import parse_config

    grid = {
        "manipulators": ["thesis-planar-4dof"],
        "trajectories": ["thesis-trajectory-1[steps=3,duration=0.3]"],
        "levels": ["position"],
        "objectives": ["potential"],
        "methods": list(methods),
    }
    config = parse_config({"run": {"seeds": [0]}, "grid": [grid]})
    summary = runner.run(config, tmp_path / executor, progress=False, executor=_executor(executor))
    return {row.method: (row.status, row.reason) for row in summary.itertuples()}


@pytest.mark.parametrize("executor", ["inline", "processes"])
def test_a_lazily_set_global_of_a_module_with_several_plugins_is_not_tampering(
    odd, tmp_path, executor
):
    got = _statuses(["odd-lazy-global", "odd-patch-sibling"], tmp_path, executor)
    assert got["odd-lazy-global"][0] == "ok", got
    status, reason = got["odd-patch-sibling"]
    assert status == "invalid" and "rrbench_odd_plugins.Sibling.description" in reason


@pytest.mark.parametrize("executor", ["inline", "processes"])
def test_absurd_counts_and_a_hostile_str_message_are_statuses_not_crashes(odd, tmp_path, executor):
    got = _statuses(
        ["odd-counts", "odd-counts[iterations=0,evaluations=-8000]", "odd-message"],
        tmp_path,
        executor,
    )
    status, reason = got["odd-counts"]
    assert status == "invalid" and "iterations must be a count" in reason and "1e+30" in reason
    status, reason = got["odd-counts[iterations=0,evaluations=-8000]"]
    assert status == "invalid" and "evaluations must be a count" in reason and "-8000" in reason
    assert got["odd-message"][0] == "ok"


def test_terminal_escapes_in_reasons_and_messages_are_shown_inert(odd, tmp_path, capsys):
    import pandas as pd

    config = _write_config(tmp_path / "c.toml", ["odd-escapes", "odd-message"])
    out = tmp_path / "run"
    args = ["run", str(config), "--out", str(out), "--executor", "inline", "--no-report"]
    code = cli.main(args)
    printed = capsys.readouterr()
    assert code == 1
    for stream in (printed.out, printed.err):
        assert not any(c in stream for c in "\x1b\x07\x9b\u202e"), stream
    assert "\\x1b]0;owned\\x07" in printed.out  # shown, as escapes
    steps = pd.read_parquet(out / "steps.parquet")
    said = steps[steps["method"] == "odd-message"]["message"]
    assert said.iloc[0].startswith("said \x1b[2J")  # the data keeps the text as it was
    assert cli.main(["show", str(out), "--all-columns"]) == 0
    shown = capsys.readouterr().out
    assert "\x1b" not in shown and "\\x1b" in shown


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished run directory of one honest scenario."""
    from rrbench.run import runner
    from rrbench.run.config import parse_config

    grid = {
        "manipulators": ["thesis-planar-4dof"],
        "trajectories": ["thesis-trajectory-1[steps=3,duration=0.3]"],
        "levels": ["position"],
        "objectives": ["potential"],
        "methods": ["slsqp"],
    }
    out = tmp_path_factory.mktemp("finished") / "run"
    runner.run(parse_config({"grid": [grid]}), out, progress=False, config_text="[run]\n")
    return out


def _zero_columns(d: Path) -> None:
    import pandas as pd

    pd.DataFrame().to_parquet(d / "summary.parquet")


CRAFTED = {
    "binary environment.json": (
        "environment.json",
        lambda d: d.joinpath("environment.json").write_bytes(b"\x00\xff\xfe{"),
    ),  # fmt: skip
    "list environment.json": (
        "environment.json",
        lambda d: d.joinpath("environment.json").write_text("[1, 2]"),
    ),  # fmt: skip
    "binary config.toml": (
        "config.toml",
        lambda d: d.joinpath("config.toml").write_bytes(b"\xff\xfe\x00"),
    ),  # fmt: skip
    "zero-column summary": ("summary.parquet", _zero_columns),
}


@pytest.mark.parametrize("case", sorted(CRAFTED))
@pytest.mark.parametrize("command", ["show", "report"])
def test_crafted_run_files_are_one_line_errors(case, command, finished, tmp_path, capsys):
    import shutil

    named, craft = CRAFTED[case]
    run_dir = tmp_path / "run"
    shutil.copytree(finished, run_dir)
    craft(run_dir)
    code = cli.main([command, str(run_dir)])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    if command == "show" and named != "summary.parquet":
        assert code == 0, err  # show reads the tables only: the file is the report's
        return
    assert code == 2 and err.count("\n") == 1, err
    assert f"{run_dir / named}:" in err


def test_a_deeply_nested_config_is_a_one_line_error(tmp_path, capsys):
    config = tmp_path / "deep.toml"
    config.write_text("[[grid]]\nmethods = " + "[" * 100_000 + "]" * 100_000 + "\n")
    code = cli.main(["run", str(config), "--out", str(tmp_path / "run"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "nested too deeply" in err, err
    assert str(config) in err


def test_a_non_utf8_out_path_is_a_one_line_error(tmp_path, capsys):
    config = _write_config(tmp_path / "c.toml", ["slsqp"])
    out = os.fsdecode(os.fsencode(tmp_path) + b"/bad\xffname")
    code = cli.main(["run", str(config), "--out", out, "--executor", "inline", "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "not valid UTF-8" in err, err
    assert not os.path.exists(out)
    assert cli.main(["show", out]) == 2
    assert "not valid UTF-8" in capsys.readouterr().err


def test_workers_are_capped_by_cores_and_memory_with_the_reason(monkeypatch):
    from rrbench.errors import ConfigError
    from rrbench.run import executors

    monkeypatch.setattr(executors.os, "cpu_count", lambda: 2)
    monkeypatch.setattr(executors, "_available_memory", lambda: 1 * 2**30)  # 1 GB free
    assert executors.max_workers() == 5  # 1024 MB / 200 MB, under 4 per core (8)
    assert executors.make_executor("processes", 5).workers == 5
    with pytest.raises(ConfigError, match="--workers.*20 workers: at most 5 here") as info:
        executors.make_executor("processes", 20)
    assert "4 per core on 2 cores" in str(info.value) and "\n" not in str(info.value)
    monkeypatch.setattr(executors, "_available_memory", lambda: None)  # no /proc/meminfo
    assert executors.max_workers() == 8


def test_a_huge_record_is_drawn_from_evenly_spaced_steps(finished):
    import numpy as np

    from rrbench.report import contents, load

    run = load.load_run(finished)
    label = str(run.summary["scenario"].iloc[0])
    steps = run.steps[label]
    n = 3 * contents.MAX_DRAWN_STEPS + 7
    huge = steps.iloc[np.arange(n) % len(steps)].reset_index(drop=True)
    huge["step"], huge["t"] = np.arange(n), np.arange(n) * 1e-3
    run.steps[label] = huge
    drawn = contents.drawn_steps(huge)
    assert len(drawn) == contents.MAX_DRAWN_STEPS
    assert drawn["step"].iloc[0] == 0 and drawn["step"].iloc[-1] == n - 1
    assert np.all(np.diff(drawn["step"]) > 0)
    assert contents.drawn_steps(steps) is steps  # a short record is drawn whole
    captions = [figure.caption for figure in contents.scenario_figures(run, 0)]
    assert captions and all(
        f"Drawn from {contents.MAX_DRAWN_STEPS} of its {n} steps" in c for c in captions
    )
