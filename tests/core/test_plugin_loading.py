"""Plugins load the same way in every command: RRBENCH_PLUGIN_MODULES is honoured by
``list``, ``solve`` and ``run``; a module that cannot be imported is an error naming it;
a plugin that reuses a built-in name is refused, naming both definitions; one with the old
``setup`` signature is refused, naming the new one."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

PLUGIN = '''
import numpy as np
from rrbench.method import METHODS, Method, StepResult


@METHODS.register
class UxMinNorm(Method):
    """Least-squares joint rates qd = A^+ b."""

    name = "ux-min-norm"
    levels = ("velocity",)

    def step(self, problem):
        u = np.linalg.lstsq(problem.A, problem.b, rcond=None)[0]
        return StepResult(u, converged=True, iterations=1, message="least squares")
'''

CLASH = """
from rrbench.method import METHODS, Method


@METHODS.register
class MySlsqp(Method):
    name = "slsqp"
    levels = ("position",)
"""

# the class is refused when it is defined, before any registration
OLD_SETUP = """
from rrbench.method import Method

class UxOldSetup(Method):
    def setup(self, model, level, objective, trajectory, rng):
        super().setup(model, level, objective, trajectory, rng)
"""


@pytest.fixture(scope="module")
def plugin_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("plugins")
    (root / "rrbench_ux_plugin.py").write_text(textwrap.dedent(PLUGIN))
    (root / "rrbench_ux_clash.py").write_text(textwrap.dedent(CLASH))
    (root / "rrbench_ux_old_setup.py").write_text(textwrap.dedent(OLD_SETUP))
    return root


def rrbench(plugin_dir, modules, *args, cwd=ROOT):
    env = dict(
        os.environ,
        PYTHONPATH=os.pathsep.join([str(plugin_dir), str(ROOT), os.environ.get("PYTHONPATH", "")]),
        RRBENCH_PLUGIN_MODULES=modules,
    )
    return subprocess.run(
        [sys.executable, "-m", "rrbench.cli", *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=240,
        cwd=cwd,
    )


def test_list_solve_and_run_see_the_plugin(plugin_dir, tmp_path):
    listed = rrbench(plugin_dir, "rrbench_ux_plugin", "list", "methods")
    assert listed.returncode == 0, listed.stderr
    assert "ux-min-norm  [velocity]" in listed.stdout

    solved = rrbench(
        plugin_dir,
        "rrbench_ux_plugin",
        "solve",
        "--method",
        "ux-min-norm",
        "--level",
        "velocity",
        "--target",
        "0.1,-0.2",
        "--json",
    )
    assert solved.returncode == 0, solved.stderr
    record = json.loads(solved.stdout)
    assert record["method"] == "ux-min-norm" and record["task_residual"] < 1e-9

    config = tmp_path / "mine.toml"
    config.write_text(
        '[run]\nname = "mine"\n\n[[grid]]\nmanipulators = ["thesis-planar-4dof"]\n'
        'trajectories = ["thesis-trajectory-1[steps=3,duration=0.3]"]\n'
        'levels = ["velocity"]\nobjectives = ["kinetic"]\nmethods = ["ux-min-norm"]\n'
    )
    out = tmp_path / "run"
    ran = rrbench(
        plugin_dir, "rrbench_ux_plugin", "run", str(config), "--out", str(out), "--no-report"
    )
    assert ran.returncode == 0, ran.stderr
    env = json.loads((out / "environment.json").read_text())
    files = env["plugin_files"]
    assert Path(files["rrbench_ux_plugin.UxMinNorm"]) == plugin_dir / "rrbench_ux_plugin.py"
    assert Path(env["config_file"]) == config


@pytest.mark.parametrize("command", [["list"], ["solve", "--target", "4.5,6.0"], ["run"]])
def test_a_misspelt_module_is_an_error_naming_it(plugin_dir, command):
    done = rrbench(plugin_dir, "rrbench_ux_plugni", *command)
    assert done.returncode == 2
    assert "rrbench_ux_plugni" in done.stderr and "RRBENCH_PLUGIN_MODULES" in done.stderr
    assert "Traceback" not in done.stderr


def test_a_plugin_reusing_a_builtin_name_is_refused_naming_both(plugin_dir):
    done = rrbench(plugin_dir, "rrbench_ux_clash", "list", "methods")
    assert done.returncode == 2
    assert "rrbench_ux_clash.MySlsqp" in done.stderr and "rrbench_ux_clash.py" in done.stderr
    assert (
        "rrbench.methods.slsqp" in done.stderr and str(Path("methods") / "slsqp.py") in done.stderr
    )


def test_a_plugin_with_the_old_setup_signature_is_refused_naming_the_new_one(plugin_dir):
    done = rrbench(plugin_dir, "rrbench_ux_old_setup", "list", "methods")
    assert done.returncode == 2
    assert "rrbench_ux_old_setup.UxOldSetup" in done.stderr
    assert "setup(self, model, level, objective, trajectory, rng)" in done.stderr
    assert "def setup(self, model: Manipulator) -> None" in done.stderr
    assert "Traceback" not in done.stderr
