"""The step problem's assembly from a trajectory sample and a state (rrbench.problem.build_step)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rrbench.objectives import OBJECTIVES
from rrbench.problem import State, build_step
from rrbench.trajectory import TRAJECTORIES


@pytest.fixture(scope="module")
def arc():
    return TRAJECTORIES.create("thesis-trajectory-1[steps=6,duration=0.5]").generate(None)


@pytest.mark.parametrize("level", ["position", "velocity", "acceleration"])
def test_the_problem_carries_the_sample_and_the_state(thesis, thesis_regular, arc, level):
    objective = OBJECTIVES.create("kinetic" if level == "velocity" else "potential")
    qd = np.linspace(-0.2, 0.2, 8)
    u0 = np.full(8, 0.5)
    problem = build_step(thesis, level, objective, arc.sample(3), State(thesis_regular, qd), u0)
    assert (problem.step, problem.t, problem.dt) == (3, float(arc.t[3]), arc.dt)
    for name, row in (("target", arc.x[3]), ("target_rate", arc.xd[3])):
        np.testing.assert_array_equal(getattr(problem, name), row)
    np.testing.assert_array_equal(problem.target_accel, arc.xdd[3])
    assert problem.q is thesis_regular and problem.qd is qd and problem.u0 is u0
    assert problem.linear == (level != "position")


def test_a_state_without_rates_is_at_rest(thesis, thesis_regular, arc):
    objective = OBJECTIVES.create("power")
    rest = build_step(thesis, "acceleration", objective, arc.sample(2), State(thesis_regular), 0)
    zeros = State(thesis_regular, np.zeros(8))
    same = build_step(thesis, "acceleration", objective, arc.sample(2), zeros, 0)
    np.testing.assert_array_equal(rest.qd, np.zeros(8))
    for field in ("lower", "upper", "A", "b"):
        np.testing.assert_array_equal(getattr(rest, field), getattr(same, field))
    with pytest.raises(dataclasses.FrozenInstanceError):
        zeros.q = thesis_regular


def test_gain_and_integrator_are_keywords(thesis, thesis_regular, arc):
    objective = OBJECTIVES.create("kinetic")
    with pytest.raises(TypeError):
        build_step(thesis, "velocity", objective, arc.sample(1), State(thesis_regular), 0, 2.0)
    closed = build_step(
        thesis, "velocity", objective, arc.sample(1), State(thesis_regular), 0, feedback_gain=2.0
    )
    task_error = arc.x[1] - thesis.task(thesis_regular)
    np.testing.assert_allclose(closed.b[:2], arc.xd[1] + 2.0 * task_error, rtol=1e-14)
