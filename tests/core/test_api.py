"""The Python API (rrbench.api): README's example runs as written on a tiny config, the
command line's run and show go through the same functions, and ``import rrbench`` stays
light."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

TINY = """
[run]
name = "tiny"

[[grid]]
manipulators = ["planar-nr"]
trajectories = ["line[steps=4]"]
levels = ["velocity"]
objectives = ["kinetic"]
methods = ["pseudoinverse", "damped-least-squares"]
"""


def _readme_example() -> str:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    section = readme.split("\n## Python API\n", 1)[1].split("\n## ", 1)[0]
    block = re.search(r"```python\n(.*?)```", section, re.S)
    assert block, "README's Python API section has no python example"
    return block.group(1)


def test_the_readme_example_runs_on_a_tiny_config(tmp_path, monkeypatch):
    code = _readme_example()
    assert len([line for line in code.splitlines() if line.strip()]) <= 6  # import + five
    (tmp_path / "my-benchmark.toml").write_text(TINY)
    monkeypatch.chdir(tmp_path)
    scope: dict[str, object] = {}
    exec(compile(code, "README.md", "exec"), scope)
    result, again = scope["result"], scope["again"]
    summary = result.summary
    assert list(summary["method"]) == ["pseudoinverse", "damped-least-squares"]
    assert "error" not in set(summary["status"]), summary["reason"]
    assert result.directory == Path("runs/mine")
    assert len(result.steps) == 2 * 4 and set(result.steps["scenario"]) == set(summary["scenario"])
    assert (tmp_path / "runs" / "mine" / "report.html").is_file()
    assert list(again.summary["scenario"]) == list(summary["scenario"])
    assert again.steps.shape == result.steps.shape and not again.partial
    # the same call again keeps the finished scenarios: nothing is run twice
    import rrbench

    repeated = rrbench.run("my-benchmark.toml", out="runs/mine", progress=False)
    assert list(repeated.summary["total_time"]) == list(summary["total_time"])


def test_a_config_mapping_and_a_bad_option(tmp_path):
    import tomllib

    import rrbench
    from rrbench.errors import ConfigError, RunDirectoryError

    data = tomllib.loads(TINY)
    result = rrbench.run(data, out=tmp_path / "r", progress=False)
    assert len(result.summary) == 2 and "BenchmarkRun" in repr(result)
    with pytest.raises(TypeError):
        rrbench.run(data, out=tmp_path / "r", no_such_option=True)
    data["grid"][0]["methods"] = ["pseudoinverse[k=-1]"]
    with pytest.raises(ConfigError, match="pseudoinverse's parameter k must be"):
        rrbench.run(data, out=tmp_path / "s")
    with pytest.raises(RunDirectoryError, match="not a run directory"):
        rrbench.load(tmp_path / "nothing-here")


def test_the_command_line_runs_and_shows_through_the_api(tmp_path, monkeypatch, capsys):
    from rrbench import api
    from rrbench.cli import main

    calls: list[str] = []
    run, load = api.run, api.load
    monkeypatch.setattr(api, "run", lambda *a, **k: calls.append("run") or run(*a, **k))
    monkeypatch.setattr(api, "load", lambda *a, **k: calls.append("load") or load(*a, **k))
    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    out = tmp_path / "r"
    assert main(["run", str(config), "--out", str(out), "--quiet", "--no-report"]) == 0
    assert main(["show", str(out)]) == 0
    assert calls == ["run", "load"]
    assert "damped-least-squares" in capsys.readouterr().out


def test_import_rrbench_is_light():
    """``import rrbench`` gives run and load without numpy, pandas or the model layer."""
    probe = (
        "import sys, rrbench; "
        "assert callable(rrbench.run) and callable(rrbench.load); "
        "heavy = [m for m in ('numpy', 'pandas', 'sympy', 'rrbench.api', 'rrbench.method') "
        "if m in sys.modules]; "
        "print(heavy)"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def test_rrbench_run_stays_callable_once_its_package_is_imported():
    """rrbench.run is both the running package and the API's function."""
    import rrbench
    import rrbench.run.runner  # noqa: F401 - binds the package to rrbench.run

    assert callable(rrbench.run) and rrbench.run.directory.read_run is not None


def test_load_reads_the_step_table_only_when_its_steps_are_asked_for(tmp_path):
    """The summary of a run (``rrbench show``) reads none of the step table's columns: a
    run of a million steps is not loaded whole to show its summary. Its file is still
    checked at load, and its columns read, and checked, on the first ``steps``."""
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq
    import tomllib

    import rrbench
    from rrbench.errors import RunDirectoryError

    out = tmp_path / "r"
    rrbench.run(tomllib.loads(TINY), out=out, progress=False)
    steps = out / "steps.parquet"
    meta = pq.read_schema(steps).metadata
    # a step table whose columns the summary does not need, and the steps cannot be read from
    frame = pd.DataFrame({"scenario": ["x"], "not_a_step": [1.0]})
    table = pa.Table.from_pandas(frame, preserve_index=False).replace_schema_metadata(meta)
    pq.write_table(table, steps)
    result = rrbench.load(out)
    assert len(result.summary) == 2 and not result.partial and result.missing == []
    with pytest.raises(RunDirectoryError, match="no column 'step'"):
        result.steps  # noqa: B018 - read now
    steps.write_bytes(b"not parquet")
    with pytest.raises(RunDirectoryError, match="not a readable Parquet file"):
        rrbench.load(out)
