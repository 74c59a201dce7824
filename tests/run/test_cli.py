"""The command line: what a user types and sees."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from rrbench.cli import main

DATA = Path(__file__).parents[1] / "data"


def test_no_command_prints_help(capsys):
    assert main([]) == 2
    assert "list" in capsys.readouterr().out


def test_list_shows_plugins_levels_and_parameters(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    assert "slsqp  [position, velocity, acceleration]" in out
    assert "ftol=1e-09" in out
    assert "thesis-planar-4dof" in out
    assert "thesis-trajectory-1" in out
    assert "potential  [position]" in out


def test_run_writes_a_run_directory_and_prints_the_summary(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", str(DATA / "small.toml"), "--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "max task err" in text
    assert f"run directory: {out}" in text
    assert f"report: {out / 'report.html'}" in text
    assert (out / "report.html").stat().st_size > 10_000
    # the report's time is recorded beside the scenarios' and said as a ratio to it
    env = json.loads((out / "environment.json").read_text())
    assert env["report_time"] > 0
    ratio = env["report_time"] / env["wall_time"]
    assert f"{ratio:.2f} of the scenarios' {env['wall_time']:.1f} s" in text
    assert (out / "summary.parquet").exists()
    assert main(["show", str(out)]) == 0
    assert capsys.readouterr().out.count("slsqp") >= 4


def test_run_filter_selects_scenarios(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(
        [
            "run",
            str(DATA / "small.toml"),
            "--out",
            str(out),
            "--quiet",
            "--no-report",
            "--filter",
            "velocity",
        ]
    )
    assert code == 0
    import pandas as pd

    assert set(pd.read_parquet(out / "summary.parquet")["level"]) == {"velocity"}
    assert main(["run", str(DATA / "small.toml"), "--out", str(out), "--filter", "nothing"]) == 2
    assert "--filter" in capsys.readouterr().err


def test_unknown_plugin_in_config_exits_2_listing_registered(tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text((DATA / "small.toml").read_text().replace('"slsqp", ', '"slsq", '))
    assert main(["run", str(cfg), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert "unknown method 'slsq'" in err
    assert "slsqp" in err
    assert "Traceback" not in err


def test_show_on_a_non_run_directory_is_a_user_error(tmp_path, capsys):
    assert main(["show", str(tmp_path)]) == 2
    assert "not a run directory" in capsys.readouterr().err


def test_solve_json(capsys, thesis):
    args = ["solve", "--manipulator", "thesis-planar-4dof", "--method", "slsqp"]
    args += ["--level", "position", "--objective", "potential", "--target", "4.5775,6.4999"]
    assert main([*args, "--json"]) == 0
    record = json.loads(capsys.readouterr().out)
    assert record["status"] == "ok" and record["converged"]
    assert set(record["joints"]) == set(thesis.joint_names)  # (their names: test_thesis_*)
    assert record["task_residual"] < 1e-8
    assert record["loop_closure_residual"] < 1e-8
    assert record["joints"]["s1"] == pytest.approx(6.8, abs=1e-6)  # on its limit


def test_solve_velocity_level(capsys):
    code = main(["solve", "--level", "velocity", "--target", "0.1,0.0", "--json"])
    assert code == 0
    record = json.loads(capsys.readouterr().out)
    assert record["objective"] == "kinetic"
    assert record["task_residual"] < 1e-8


@pytest.mark.parametrize(
    "args, message",
    [
        (["solve", "--target", "1,2,3"], "2-dimensional task"),
        (["solve", "--target", "a,b"], "comma-separated numbers"),
        (["solve", "--target", "4,6", "--objective", "kinetic"], "not defined at the position"),
        (["solve", "--target", "4,6", "--manipulator", "nope"], "registered manipulators"),
    ],
)
def test_solve_bad_input(args, message, capsys):
    assert main(args) == 2
    err = capsys.readouterr().err
    assert message in err
    assert "Traceback" not in err


def test_console_script_is_installed():
    out = subprocess.run(
        [sys.executable, "-m", "rrbench.cli", "--help"], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0
    assert "rrbench" in out.stdout


def test_solve_json_carries_the_certified_lower_bound(capsys):
    args = ["solve", "--manipulator", "thesis-planar-4dof", "--method", "reference-certified"]
    assert main([*args, "--target", "4.1014,5.3679", "--json"]) == 0
    record = json.loads(capsys.readouterr().out)
    assert record["lower_bound"] <= record["objective_value"]
    assert 0 <= record["certified_gap"] <= 1e-8
