"""The fork server's preload: the framework and the project's own plugins, no third party."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_warm_loads_the_builtins_and_no_entry_point():
    code = (
        "import sys\n"
        "import importlib.metadata as md\n"
        "calls = []\n"
        "real = md.entry_points\n"
        "md.entry_points = lambda **kw: calls.append(kw) or real(**kw)\n"
        "import rrbench.registry\n"
        "rrbench.registry.entry_points = md.entry_points\n"
        "import rrbench.run.warm\n"
        "from rrbench.method import METHODS\n"
        "from rrbench.manipulator import MANIPULATORS\n"
        "assert METHODS._builtins_discovered and MANIPULATORS._builtins_discovered\n"
        "assert not METHODS._discovered  # the entry points are still to be loaded\n"
        "assert 'slsqp' in METHODS._classes and 'thesis-planar-4dof' in MANIPULATORS._classes\n"
        "assert 'scipy.optimize' in sys.modules and 'rrbench.run.metrics' in sys.modules\n"
        "assert calls == [], calls\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stderr


def test_a_grading_process_loads_no_entry_point(monkeypatch):
    """After builtins_only(), discovery imports the package modules only."""
    from rrbench import registry

    seen = []
    monkeypatch.setattr(registry, "entry_points", lambda **kw: seen.append(kw) or [])
    monkeypatch.setattr(registry, "_BUILTINS_ONLY", True)
    assert registry.Registry("thing", entry_point_group="rrbench.methods").names() == []
    assert seen == []
    monkeypatch.setattr(registry, "_BUILTINS_ONLY", False)
    registry.Registry("thing", entry_point_group="rrbench.methods").names()
    assert seen == [{"group": "rrbench.methods"}]
