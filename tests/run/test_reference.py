"""Optimality gaps: the framework grades a method against a registered reference."""

from __future__ import annotations

import numpy as np
import pytest

from rrbench.method import METHODS, Method, StepResult
from rrbench.run import reference, runner
from rrbench.run.config import parse_config
from rrbench.run.scenario import scenario_key


class LeastSquares(Method):
    name = "test-least-squares"
    levels = ("velocity",)

    def step(self, problem):
        return StepResult(np.linalg.lstsq(problem.A, problem.b, rcond=None)[0], converged=True)


@pytest.fixture
def registered(monkeypatch):
    METHODS.names()
    monkeypatch.setitem(METHODS._classes, LeastSquares.name, LeastSquares)


def test_gap_formula_and_summary():
    values = np.array([1.0, 2.0, 10.0, 0.5, np.nan])
    ref = np.array([1.0, 1.0, 5.0, 0.5 - 1e-5, np.nan])
    gap = reference.optimality_gap(values, ref)
    np.testing.assert_allclose(gap[:4], [0.0, 1.0, 1.0, 1e-5])
    assert np.isnan(gap[4])
    summary = reference.gap_summary(gap)
    assert summary["gap_within_1e-06"] == pytest.approx(1 / 5)
    assert summary["gap_within_0.0001"] == pytest.approx(2 / 5)
    assert summary["max_gap"] == pytest.approx(1.0)


def test_runner_grades_methods_against_the_reference(tmp_path, registered):
    # the built-in exact kinetic-energy reference (only the project's own references grade)
    assert reference.reference_for("velocity", "kinetic") is METHODS.get("qp-velocity")
    assert reference.reference_for("velocity", "no-such-objective") is None
    config = parse_config(
        {
            "grid": [
                {
                    "manipulators": ["thesis-planar-4dof"],
                    "trajectories": ["thesis-trajectory-1[steps=15,duration=3.0]"],
                    "levels": ["velocity"],
                    "objectives": ["kinetic"],
                    "methods": ["slsqp[ftol=1e-12]", "test-least-squares"],
                }
            ]
        }
    )
    summary = runner.run(config, tmp_path, progress=False).set_index("method")
    assert (summary["reference"] == "qp-velocity").all()
    # SLSQP solves the same convex QP: at the optimum to solver tolerance
    assert summary.loc["slsqp[ftol=1e-12]", "gap_within_1e-06"] == 1.0
    # least-squares rates are not the kinetic-energy optimum once the arm moves
    assert summary.loc["test-least-squares", "max_gap"] > 1e-3
    assert summary.loc["test-least-squares", "gap_within_1e-06"] < 1.0
    import pandas as pd

    steps = pd.read_parquet(tmp_path / "steps.parquet")
    assert {"reference_value", "optimality_gap"} <= set(steps)
    assert steps["reference_value"].notna().all()


def test_a_reference_grades_only_where_it_certifies(thesis):
    from rrbench.manipulator import MANIPULATORS

    assert reference.reference_for("position", "potential", thesis).name == "reference-certified"
    assert reference.reference_for("position", "force-norm", thesis).name == "reference-global"
    rprr = MANIPULATORS.create("3-rprr")
    assert not rprr.chart_names
    # without a chart the global search is an uncertified multistart: no grade
    assert reference.reference_for("position", "potential", rprr) is None


def test_the_grading_reference_is_part_of_the_cache_key(monkeypatch):
    from rrbench.run.config import Scenario

    scenario = Scenario(
        "thesis-planar-4dof", "thesis-trajectory-1", "velocity", "kinetic", "slsqp", 0
    )
    graded = scenario_key(scenario)
    METHODS.names()
    monkeypatch.delitem(METHODS._classes, "qp-velocity")
    assert scenario_key(scenario) != graded


def test_position_references_never_depend_on_the_graded_answers(thesis):
    """The reference walks the trajectory from the framework's start, not from the graded
    method's answers: a method whose revolute angles sit 1000 turns away (the same poses)
    once shifted the reference's unwrapped angles and so the last bits of its values, and
    the first method graded set the cached values for all. Now every answer gives the
    same values, whichever is graded first."""
    import math

    from rrbench.objectives import OBJECTIVES
    from rrbench.trajectory import TRAJECTORIES

    trajectory = TRAJECTORIES.create("thesis-trajectory-1[steps=6,duration=1.5]").generate_for(
        thesis
    )
    potential = OBJECTIVES.create("potential")
    q0 = thesis.initial_configuration()
    turns = np.array(
        [
            j.kind == "revolute" and math.isinf(j.lower) and math.isinf(j.upper)
            for j in thesis.joints
        ]
    )
    assert turns.any()  # else the shifted answers below would be the same answers
    steps = trajectory.n_steps
    sensible = np.tile(q0, (steps, 1))
    shifted = sensible + np.where(turns, 2000 * np.pi, 0.0)
    hostile = np.full((steps, thesis.n_joints), 1e6)
    tables = [
        reference.reference_table(thesis, trajectory, "position", potential, q, None, start=q0)
        for q in (sensible, shifted, hostile)
    ]
    values = [(table["value"], name) for table, name in tables]
    assert values[0][1].startswith("reference-certified")
    assert np.all(np.isfinite(values[0][0]))
    for other, _ in values[1:]:
        np.testing.assert_array_equal(values[0][0], other)


def test_a_reference_entry_being_computed_is_locked(tmp_path):
    """While one process reads or computes a cache entry (reference.computing), another
    cannot take its lock: it waits for the entry instead of computing it again."""
    fcntl = pytest.importorskip("fcntl")
    import multiprocessing

    entry = tmp_path / "references" / "abc.npz"

    def try_lock(answers):
        with open(entry.parent / ".abc.lock", "r+") as handle:
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
                answers.put("taken")
            except BlockingIOError:
                answers.put("held")

    ctx = multiprocessing.get_context("fork")
    answers = ctx.Queue()
    with reference.computing(entry):
        child = ctx.Process(target=try_lock, args=(answers,))
        child.start()
        child.join(30)
        assert answers.get(timeout=30) == "held"
    child = ctx.Process(target=try_lock, args=(answers,))
    child.start()
    child.join(30)
    assert answers.get(timeout=30) == "taken"
