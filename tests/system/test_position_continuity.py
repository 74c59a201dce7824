"""Continuity at the position level: the step's box under drive limits (rrbench.problem
position_bounds), the framework's columns (rrbench.run.metrics.position_steps: largest
joint step, drive-limit violation, basin jumps) and the verdict that uses them."""

from __future__ import annotations

import numpy as np
import pytest

from rrbench.manipulator import MANIPULATORS
from rrbench.objectives import OBJECTIVES
from rrbench.problem import State, build_step, position_bounds
from rrbench.run import metrics
from rrbench.trajectory import TRAJECTORIES


@pytest.fixture(scope="module")
def limited():
    return MANIPULATORS.create("thesis-planar-4dof[drive_limits=true]")


def test_the_position_box_is_the_limits_without_drive_limits(thesis):
    q = thesis.initial_configuration()
    lower, upper = position_bounds(thesis, q, 0.1)
    np.testing.assert_array_equal(lower, thesis.lower)
    np.testing.assert_array_equal(upper, thesis.upper)


def test_with_drive_limits_each_position_step_is_boxed(limited):
    q = limited.initial_configuration()
    dt = 0.05
    lower, upper = position_bounds(limited, q, dt)
    reach = limited.rate_limit * dt
    driven = np.isfinite(reach)
    np.testing.assert_allclose(lower[driven], np.maximum(limited.lower, q - reach)[driven])
    np.testing.assert_allclose(upper[driven], np.minimum(limited.upper, q + reach)[driven])
    assert np.all(np.isinf(lower[~driven]) | (lower[~driven] == limited.lower[~driven]))
    trajectory = TRAJECTORIES.create("thesis-trajectory-1").generate_for(limited)
    potential = OBJECTIVES.create("potential")
    problem = build_step(limited, "position", potential, trajectory.sample(3), State(q), q)
    expected = position_bounds(limited, q, trajectory.dt)
    np.testing.assert_array_equal(problem.lower, expected[0])
    np.testing.assert_array_equal(problem.upper, expected[1])


def _walk(model, steps=12, jump_at=None, size=0.0):
    q0 = model.initial_configuration()
    q = np.repeat(q0[None, :], steps, axis=0)
    q[:, 0] += 0.001 * np.arange(1, steps + 1)  # a slow drift of theta
    if jump_at is not None:
        q[jump_at:, 1] += size  # s1 jumps once and stays
    return q0, q


def test_the_columns_give_the_largest_joint_step_and_mark_a_jump(thesis):
    trajectory = TRAJECTORIES.create("thesis-trajectory-1[steps=12]").generate_for(thesis)
    q0, q = _walk(thesis, jump_at=6, size=0.8)
    cols = metrics.position_steps(thesis, trajectory, q, q0)
    np.testing.assert_allclose(cols["joint_step"][:6], 0.001)
    assert cols["joint_step"][6] == pytest.approx(0.8)
    assert np.flatnonzero(cols["basin_jump"]).tolist() == [6]
    assert "drive_violation" not in cols  # no drive limits: no test
    turned = q.copy()
    turned[3:, 0] += 2 * np.pi  # a whole turn of a revolute joint is no step
    again = metrics.position_steps(thesis, trajectory, turned, q0)
    np.testing.assert_allclose(again["joint_step"], cols["joint_step"], atol=1e-12)


def test_a_step_beyond_the_drive_limits_is_infeasible(limited):
    trajectory = TRAJECTORIES.create("thesis-trajectory-1[steps=12]").generate_for(limited)
    reach = limited.rate_limit[1] * trajectory.dt
    q0, q = _walk(limited, jump_at=6, size=3 * reach)
    cols = metrics.position_steps(limited, trajectory, q, q0)
    assert cols["drive_violation"][6] == pytest.approx(2 * reach)
    assert np.all(cols["drive_violation"][np.arange(12) != 6] == 0)
    k = len(q)
    steps = {
        "task_error": np.zeros(k),
        "loop_residual": np.zeros(k),
        "limit_violation": np.zeros(k),
        **cols,
    }
    tolerances = metrics.Tolerances.of(limited, {})
    verdict = metrics.feasibility(steps, "position", tolerances)
    assert verdict["feasible"].tolist() == [i != 6 for i in range(k)]
    assert verdict["infeasible_test"][6] == "drive"
    summary = metrics.feasibility_summary({**steps, **verdict}, "position", tolerances)
    assert summary["first_infeasible"].startswith("step 6: drive-limit violation")
