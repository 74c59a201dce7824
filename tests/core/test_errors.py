"""Each kind of user error says what it is, from its class, never from its key's spelling:
a run directory that cannot be read, a plugin that refuses a model, a bad config key, a
bad option, a bad environment variable (rrbench.errors)."""

from __future__ import annotations

import pytest

from rrbench.cli import main
from rrbench.errors import (
    ConfigError,
    EnvironmentVariableError,
    OptionError,
    Refused,
    RRBenchError,
    RunDirectoryError,
)


def _one_line_error(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    return err


def test_show_on_an_empty_directory_is_a_run_directory_error(tmp_path, capsys):
    """The issue's case: it printed "environment variable 'RUN_DIR': ... not a run
    directory"."""
    assert main(["show", str(tmp_path)]) == 2
    err = _one_line_error(capsys)
    assert f"{tmp_path}: not a run directory" in err
    assert "environment variable" not in err and "config key" not in err


def test_show_on_a_damaged_directory_names_the_file(tmp_path, capsys):
    (tmp_path / "summary.parquet").write_bytes(b"not parquet at all")
    assert main(["show", str(tmp_path)]) == 2
    err = _one_line_error(capsys)
    assert f"{tmp_path / 'summary.parquet'}: not a readable Parquet file" in err
    assert "environment variable" not in err and "config key" not in err
    (tmp_path / "summary.parquet").unlink()
    (tmp_path / "resolved.json").write_text("{ not json")
    assert main(["show", str(tmp_path)]) == 2
    assert f"{tmp_path / 'resolved.json'}: not readable JSON" in _one_line_error(capsys)


def test_every_run_directory_fault_is_one_type(tmp_path):
    from rrbench.report.compare import compared_run as compare_tables
    from rrbench.report.load import load_run
    from rrbench.run.directory import read_run
    from rrbench.run.runner import prepare_run_dir

    (tmp_path / "mine.txt").write_text("a user's file")
    faults = [
        lambda: read_run(tmp_path),
        lambda: load_run(tmp_path),
        lambda: compare_tables(tmp_path / "absent"),
        lambda: compare_tables(tmp_path),
        lambda: prepare_run_dir(tmp_path),
        lambda: prepare_run_dir(tmp_path / "mine.txt"),
    ]
    for fault in faults:
        with pytest.raises(RunDirectoryError) as err:
            fault()
        assert not isinstance(err.value, ConfigError)
        assert str(err.value).startswith(f"{err.value.path}: ")
        assert err.value.path.startswith(str(tmp_path))
    assert (tmp_path / "mine.txt").read_text() == "a user's file"


def test_a_plugin_that_cannot_run_on_a_model_is_refused_not_a_config_key():
    """trac-ik on a closed chain said "config key 'trac-ik'"."""
    from rrbench.manipulator import MANIPULATORS
    from rrbench.method import METHODS

    model = MANIPULATORS.create("thesis-planar-4dof")
    for name in ("trac-ik", "rtb-ik", "pink"):
        method = METHODS.create(name)
        with pytest.raises(Refused) as err:
            method.prepare(model, 0)
        assert (
            str(err.value) == f"{name} cannot run on thesis-planar-4dof: needs a serial urdf model"
        )
        assert (err.value.plugin, err.value.model) == (name, "thesis-planar-4dof")
        assert not isinstance(err.value, ConfigError) and isinstance(err.value, RRBenchError)
    assert str(Refused("trac-ik", "pytracik is not installed")) == (
        "trac-ik cannot run: pytracik is not installed"
    )


def test_a_refusal_is_the_scenarios_reason(tmp_path):
    from rrbench.run.config import Scenario
    from rrbench.run.scenario import run_scenario

    scenario = Scenario("planar-nr", "line[steps=3]", "position", "joint-limit", "trac-ik", 0)
    _, summary = run_scenario(scenario)
    assert summary["status"] == "error"
    assert (
        "Refused: trac-ik cannot run on planar-nr: needs a serial urdf model" in (summary["reason"])
    )


def test_a_bad_parameter_is_a_config_key(capsys):
    from rrbench.method import METHODS

    with pytest.raises(ConfigError) as err:
        METHODS.create("slsqp[ftol=-1]")
    assert type(err.value) is ConfigError
    assert str(err.value).startswith("config key 'slsqp[ftol]': ")


def test_a_bad_option_is_an_option(tmp_path, capsys):
    config = tmp_path / "c.toml"
    config.write_text("")
    assert main(["run", str(config), "--timeout", "-1", "--out", str(tmp_path / "r")]) == 2
    err = _one_line_error(capsys)
    assert err.startswith("rrbench: option '--timeout': ") or "option '--timeout': " in err
    assert "config key" not in err
    assert isinstance(OptionError("--x", "bad"), ConfigError)  # caught where a ConfigError is


def test_a_bad_environment_variable_is_an_environment_variable(monkeypatch, capsys):
    from rrbench.registry import load_plugin_modules

    monkeypatch.setenv("RRBENCH_PLUGIN_MODULES", "no_such_module_of_rrbench")
    with pytest.raises(EnvironmentVariableError) as err:
        load_plugin_modules()
    assert str(err.value).startswith(
        "environment variable 'RRBENCH_PLUGIN_MODULES': cannot import plugin module "
        "'no_such_module_of_rrbench'"
    )
    assert main(["list"]) == 2
    assert "environment variable 'RRBENCH_PLUGIN_MODULES'" in _one_line_error(capsys)
