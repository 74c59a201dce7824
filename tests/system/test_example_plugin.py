"""The example plugin package: installed from its own files, found through its entry point."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "rrbench-example-plugin"
NAME = "example-weighted-least-norm"


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """A directory the example is pip-installed into (not the environment: nothing to undo)."""
    work = tmp_path_factory.mktemp("example")
    source = work / "source"
    shutil.copytree(EXAMPLE, source, ignore=shutil.ignore_patterns("build", "*.egg-info"))
    target = work / "site"
    done = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "--quiet"]
        + ["--disable-pip-version-check", "--target", str(target), str(source)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr
    assert list(target.glob("rrbench_example_plugin-*.dist-info"))
    return target


def _env(site):
    path = os.pathsep.join(p for p in (str(site), os.environ.get("PYTHONPATH", "")) if p)
    return dict(os.environ, PYTHONPATH=path)


def test_the_entry_point_registers_the_method_and_it_passes_the_kit(site):
    code = (
        "from rrbench.method import METHODS\n"
        "from rrbench.testing import check_method\n"
        f"cls = METHODS.get({NAME!r})\n"
        "assert cls.__module__ == 'rrbench_example_plugin', cls.__module__\n"
        "check_method(cls)\n"
        "print('kit passed')\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=_env(site), timeout=300
    )
    assert done.returncode == 0, done.stderr
    assert "kit passed" in done.stdout
    listed = subprocess.run(
        [sys.executable, "-m", "rrbench.cli", "list", "methods"],
        capture_output=True,
        text=True,
        env=_env(site),
        timeout=300,
    )
    assert listed.returncode == 0, listed.stderr
    assert f"{NAME}  [velocity]" in listed.stdout
    assert "damping=0.0" in listed.stdout


def test_rrbench_runs_it_in_worker_processes(site, tmp_path):
    closed_loop = f"{NAME}[feedback_gain=10.0]"
    damped = f"{NAME}[damping=0.5,feedback_gain=10.0]"
    config = tmp_path / "example.toml"
    config.write_text(
        "[run]\nname = 'example'\n\n[[grid]]\n"
        "manipulators = ['thesis-planar-4dof']\n"
        "trajectories = ['thesis-trajectory-1[steps=20,duration=2.0]']\n"
        "levels = ['velocity']\nobjectives = ['kinetic']\n"
        f"methods = ['{closed_loop}', '{damped}']\n"
    )
    out = tmp_path / "run"
    done = subprocess.run(
        [sys.executable, "-m", "rrbench.cli", "run", str(config), "--out", str(out), "--no-report"]
        + ["--executor", "processes", "--workers", "2", "--quiet"],
        capture_output=True,
        text=True,
        env=_env(site),
        timeout=300,
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stderr
    summary = pd.read_parquet(out / "summary.parquet").set_index("method")
    assert list(summary.index) == [closed_loop, damped]
    assert (summary["status"] == "ok").all(), summary["reason"]
    assert (summary["max_task_error"] < 0.05).all()
    assert (summary["max_loop_residual"] < 0.05).all()
    # The closed form is the kinetic-energy optimum of each step: no gap to a certified
    # reference, where one is registered; a different weight (damping) is not.
    if summary.loc[closed_loop, "reference"]:
        assert summary.loc[closed_loop, "max_gap"] < 1e-6
        assert summary.loc[damped, "max_gap"] > 1e-6


def test_the_walkthrough_shows_the_example_as_it_is():
    """docs/writing-a-method.md quotes the example module whole, and it is under 40 lines."""
    text = (ROOT / "docs" / "writing-a-method.md").read_text()
    block = text.split("```python\n", 1)[1].split("```", 1)[0]
    module = (EXAMPLE / "rrbench_example_plugin.py").read_text()
    assert block == module
    assert len(module.splitlines()) < 40
    assert f"({len(module.splitlines())} lines)" in text
