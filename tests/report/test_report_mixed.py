"""The report of a run with several manipulators: each scenario's figures use its own
manipulator's task coordinates and units (thesis-planar-4dof: x_c, y_c in m; 3-rprr: x, y
in m and alpha in rad), never the union of the run's columns."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rrbench.report import contents, encoding, load
from rrbench.report import figures as figs


@pytest.fixture(scope="module")
def mixed_run(tmp_path_factory):
    from rrbench.run.config import parse_config
    from rrbench.run.runner import run

    data = {
        "run": {"name": "mixed", "seeds": [0]},
        "grid": [
            {
                "manipulators": ["thesis-planar-4dof"],
                "trajectories": ["thesis-trajectory-1[steps=6,duration=0.6]"],
                "levels": ["velocity"],
                "objectives": ["kinetic"],
                "methods": ["pseudoinverse", "damped-least-squares"],
            },
            {
                "manipulators": ["3-rprr"],
                "trajectories": ["line[dx=0.1,dy=0.05,steps=6,duration=0.6]"],
                "levels": ["velocity"],
                "objectives": ["kinetic"],
                "methods": ["pseudoinverse"],
            },
        ],
    }
    out = tmp_path_factory.mktemp("mixed")
    run(parse_config(data), out, progress=False, config_text=json.dumps(data))
    return load.load_run(out)


def _path_figure(run, index):
    for figure in contents.scenario_figures(run, index):
        if figure.name.endswith("-path"):
            return figure
        encoding.close(figure.figure)
    raise AssertionError("no tip-path figure")


def test_each_scenario_draws_its_own_task(mixed_run):
    expected = {"thesis-planar-4dof": ("x_c", "y_c"), "3-rprr": ("x", "y", "alpha")}
    for index, row in mixed_run.summary.iterrows():
        steps = mixed_run.steps[str(row["scenario"])]
        model = mixed_run.model(str(row["manipulator"]))
        names = contents.scenario_task_names(steps, model)
        assert tuple(names) == expected[str(row["manipulator"])]
        figure = _path_figure(mixed_run, int(index))
        panels = figure.figure.panels
        assert len(panels) == (2 if len(names) > 2 else 1)
        for panel in panels:  # every panel holds finite data: none is empty
            assert any(np.isfinite(s.points()).any() for s in panel.series)
        labels = [p.xlabel for p in panels] + [p.ylabel for p in panels]
        if len(names) > 2:
            assert panels[0].xlabel == "x [m]" and panels[0].ylabel == "y [m]"
            assert "rad" in panels[1].ylabel
            assert [s.label for s in panels[1].series if s.label] == ["alpha [rad]"]
        else:
            assert labels[:1] == ["x_c [m]"] and not any("alpha" in lab for lab in labels)
        encoding.close(figure.figure)


def test_task_units_of_an_undeclared_orientation_are_rad():
    assert figs.task_units(None, ["x", "y", "z", "yaw", "pitch", "roll"]) == (
        ("m",) * 3 + ("rad",) * 3
    )
