"""Objectives (bench/objectives.py) and step problems (bench/problem.py) on the thesis model."""

from __future__ import annotations

import numpy as np
import pytest

from rrbench.core import LEVELS
from rrbench.errors import ConfigError
from rrbench.objectives import (
    OBJECTIVES,
    ActuatorForceNorm,
    JointLimitDistance,
    KineticEnergy,
    PotentialEnergy,
    TotalPower,
)
from rrbench.problem import State, StepProblem, acceleration_bounds, build_step, rate_bounds
from rrbench.trajectory import TaskSample

NAMES = ("potential", "kinetic", "power", "joint-limit", "force-norm", "inertia-force-norm")
CASES = [(name, level) for name in NAMES for level in OBJECTIVES.get(name).levels]


@pytest.fixture
def state(thesis, thesis_regular, rng):
    """A closed configuration, joint rates on its manifold, and a batch of five unknowns."""
    q = thesis_regular
    qd = thesis.velocity_map(q) @ rng.normal(scale=0.3, size=4)
    return q, qd


def _unknowns(thesis, level, q, qd, rng):
    if level == "position":
        return q + rng.normal(scale=0.05, size=(5, 8))
    return rng.normal(size=(5, 8))


def _central(func, u, h):
    grad = np.empty_like(u)
    for i in range(u.shape[-1]):
        du = np.zeros(u.shape[-1])
        du[i] = h
        grad[..., i] = (func(u + du) - func(u - du)) / (2 * h)
    return grad


def test_objectives_are_registered():
    assert set(NAMES) <= set(OBJECTIVES.names())
    levels = {name: OBJECTIVES.get(name).levels for name in NAMES}
    assert levels == {
        "potential": ("position",),
        "kinetic": ("velocity",),
        "power": ("acceleration",),
        "joint-limit": ("position",),
        "force-norm": ("position", "acceleration"),
        "inertia-force-norm": ("acceleration",),
    }


@pytest.mark.parametrize(("name", "level"), CASES)
def test_gradient_matches_finite_differences(thesis, state, rng, name, level):
    objective = OBJECTIVES.create(name)
    q, qd = state
    u = _unknowns(thesis, level, q, qd, rng)
    value = objective.value(thesis, level, q, qd, u)
    assert value.shape == (5,)
    assert np.all(np.isfinite(value))
    grad = objective.gradient(thesis, level, q, qd, u)
    assert grad.shape == (5, 8)
    # a different step from the one force-norm uses internally
    fd = _central(lambda x: objective.value(thesis, level, q, qd, x), u, h=1e-5)
    scale = np.max(np.abs(fd))
    assert scale > 0
    np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-7 * scale)
    # batch entries equal single evaluations
    assert objective.value(thesis, level, q, qd, u[2]) == pytest.approx(value[2], rel=1e-13)
    np.testing.assert_allclose(objective.gradient(thesis, level, q, qd, u[2]), grad[2], rtol=1e-7)


def test_power_equals_model_power(thesis, state, rng):
    q, qd = state
    u = rng.normal(size=(5, 8))
    value = TotalPower().value(thesis, "acceleration", q, qd, u)
    expected = [thesis.power(q, qd, ui) for ui in u]
    np.testing.assert_allclose(value, expected, rtol=1e-12)
    np.testing.assert_allclose(
        value, thesis.power(np.broadcast_to(q, u.shape), np.broadcast_to(qd, u.shape), u)
    )


def test_kinetic_equals_model_kinetic_energy(thesis, state, rng):
    q, _ = state
    u = rng.normal(size=(5, 8))
    value = KineticEnergy().value(thesis, "velocity", q, np.zeros(8), u)
    np.testing.assert_allclose(value, [thesis.kinetic_energy(q, ui) for ui in u], rtol=1e-13)
    assert np.all(value > 0)


def test_potential_equals_model_potential_energy(thesis, state, rng):
    q, qd = state
    u = q + rng.normal(scale=0.05, size=(5, 8))
    value = PotentialEnergy().value(thesis, "position", q, qd, u)
    np.testing.assert_allclose(value, thesis.potential_energy(u), rtol=1e-14)


def test_joint_limit_is_zero_at_mid_range(thesis, state):
    q, qd = state
    mid = q.copy()
    limited = [1, 2, 3]  # s1, s2, s3; the revolute joints are unlimited
    mid[limited] = 0.5 * (thesis.lower[limited] + thesis.upper[limited])
    mid[[0, 4, 5, 6, 7]] += 100.0  # unlimited joints do not count
    objective = JointLimitDistance()
    assert objective.value(thesis, "position", q, qd, mid) == 0.0
    np.testing.assert_array_equal(objective.gradient(thesis, "position", q, qd, mid), 0.0)


@pytest.mark.parametrize("p", [6.0, 2.0, 3.0])
def test_joint_limit_value_is_the_p_norm(thesis, state, p):
    q, qd = state
    u = q.copy()
    u[1:4] = [4.0, 8.0, 3.5]
    # by hand: centres 5.0, 6.5, 5.0; widths 3.6, 4.6, 3.6
    z = np.array([(4.0 - 5.0) / 3.6, (8.0 - 6.5) / 4.6, (3.5 - 5.0) / 3.6])
    expected = np.sum(np.abs(z) ** p) ** (1 / p)
    objective = JointLimitDistance(p=p)
    assert objective.value(thesis, "position", q, qd, u) == pytest.approx(expected, rel=1e-13)
    if p == 6.0:
        assert JointLimitDistance().value(thesis, "position", q, qd, u) == pytest.approx(expected)
    # moving an unlimited joint changes nothing
    u2 = u.copy()
    u2[[0, 4, 5, 6, 7]] -= 3.0
    assert objective.value(thesis, "position", q, qd, u2) == pytest.approx(expected, rel=1e-13)


def test_force_norm_at_position_level_is_static(thesis, state, rng):
    q, qd = state
    u = q + rng.normal(scale=0.05, size=(5, 8))
    value = ActuatorForceNorm().value(thesis, "position", q, qd, u)
    for ui, vi in zip(u, value, strict=True):
        tau = thesis.velocity_map(ui).T @ thesis.gravity(ui)
        assert vi == pytest.approx(tau @ tau, rel=1e-12)
    # qd of the state is irrelevant at the position level
    np.testing.assert_allclose(
        ActuatorForceNorm().value(thesis, "position", q, 10 * qd, u), value, rtol=1e-14
    )


def test_force_norm_at_acceleration_level_is_dynamic(thesis, state, rng):
    q, qd = state
    u = rng.normal(size=8)
    value = ActuatorForceNorm().value(thesis, "acceleration", q, qd, u)
    tau = thesis.actuator_forces(q, qd, u)
    assert value == pytest.approx(tau @ tau, rel=1e-12)


@pytest.mark.parametrize(("name", "level"), [(n, lv) for n in NAMES for lv in LEVELS])
def test_check_level(name, level):
    objective = OBJECTIVES.create(name)
    if level in objective.levels:
        objective.check(level)
    else:
        with pytest.raises(ConfigError) as info:
            objective.check(level)
        assert info.value.accepted == list(objective.levels)
        assert name in str(info.value) and level in str(info.value)


# -- bench/problem.py -------------------------------------------------------------------


def test_rate_bounds_by_hand(thesis, thesis_regular):
    q = thesis_regular.copy()
    q[1] = 4.0  # s1 in [3.2, 6.8]
    dt = 0.01
    lower, upper = rate_bounds(thesis, q, dt)
    # (7.106)-(7.107): (s1_min - s1)/dt <= s1dot <= (s1_max - s1)/dt
    assert lower[1] == pytest.approx(-80.0, rel=1e-12)
    assert upper[1] == pytest.approx(280.0, rel=1e-12)
    np.testing.assert_allclose(lower[2:4], (thesis.lower[2:4] - q[2:4]) / dt)
    np.testing.assert_allclose(upper[2:4], (thesis.upper[2:4] - q[2:4]) / dt)
    unlimited = [0, 4, 5, 6, 7]
    assert np.all(lower[unlimited] == -np.inf)
    assert np.all(upper[unlimited] == np.inf)
    # a step at a bound lands on the limit
    assert q[1] + upper[1] * dt == pytest.approx(6.8)


def test_acceleration_bounds_by_hand(thesis, thesis_regular):
    q = thesis_regular.copy()
    q[1] = 4.0
    qd = np.zeros(8)
    qd[1] = 1.5
    qd[[0, 4]] = 3.0
    dt = 0.01
    lower, upper = acceleration_bounds(thesis, q, qd, dt)
    # (7.119)-(7.120): (s1_min - s1 - 2 s1dot dt)/dt^2 <= s1ddot <= (s1_max - s1 - 2 s1dot dt)/dt^2
    assert lower[1] == pytest.approx((3.2 - 4.0 - 0.03) / 1e-4, rel=1e-12)  # -8300
    assert upper[1] == pytest.approx((6.8 - 4.0 - 0.03) / 1e-4, rel=1e-12)  # 27700
    assert lower[1] == pytest.approx(-8300.0, rel=1e-12)
    assert upper[1] == pytest.approx(27700.0, rel=1e-12)
    unlimited = [0, 4, 5, 6, 7]
    assert np.all(lower[unlimited] == -np.inf)
    assert np.all(upper[unlimited] == np.inf)
    # q_{k+2} = q + 2 qd dt + qdd dt^2 reaches the limit at the bound
    assert q[1] + 2 * qd[1] * dt + upper[1] * dt**2 == pytest.approx(6.8)


def _step(thesis, level, q, qd, target, rate, accel, gain=0.0, objective=None):
    return build_step(
        model=thesis,
        level=level,
        objective=objective or OBJECTIVES.create("kinetic"),
        sample=TaskSample(step=3, t=0.3, dt=0.01, x=target, xd=rate, xdd=accel),
        state=State(q, qd),
        u0=qd,
        feedback_gain=gain,
    )


def test_velocity_step_problem(thesis, state, rng):
    q, qd = state
    target = thesis.task(q) + np.array([0.01, -0.02])
    rate = rng.normal(size=2)
    problem = _step(thesis, "velocity", q, qd, target, rate, np.zeros(2))
    assert problem.linear
    expected_a = np.concatenate([thesis.task_jacobian(q), thesis.loop_closure_jacobian(q)])
    np.testing.assert_allclose(problem.A, expected_a, rtol=1e-14)
    np.testing.assert_allclose(problem.b, np.concatenate([rate, np.zeros(4)]), atol=1e-15)
    lower, upper = rate_bounds(thesis, q, 0.01)
    np.testing.assert_array_equal(problem.lower, lower)
    np.testing.assert_array_equal(problem.upper, upper)
    # on target and closed, the feedback gain has nothing to correct
    on_target = _step(thesis, "velocity", q, qd, thesis.task(q), rate, np.zeros(2), gain=5.0)
    np.testing.assert_allclose(on_target.b, np.concatenate([rate, np.zeros(4)]), atol=1e-10)
    # c(u) = A u - b, batched
    u = rng.normal(size=(3, 8))
    np.testing.assert_allclose(problem.equality(u), u @ expected_a.T - problem.b, rtol=1e-12)
    assert problem.equality_jacobian(u).shape == (3, 6, 8)


def test_acceleration_step_solution_gives_the_target_acceleration(thesis, state, rng):
    q, qd = state
    target_accel = rng.normal(size=2)
    problem = _step(
        thesis, "acceleration", q, qd, thesis.task(q), thesis.task_jacobian(q) @ qd, target_accel
    )
    np.testing.assert_allclose(problem.A, thesis.constraint_jacobian(q))
    u = np.linalg.lstsq(problem.A, problem.b, rcond=None)[0]
    np.testing.assert_allclose(problem.A @ u, problem.b, atol=1e-10)
    np.testing.assert_allclose(
        thesis.task_jacobian(q) @ u + thesis.task_bias(q, qd), target_accel, atol=1e-10
    )
    np.testing.assert_allclose(
        thesis.loop_closure_jacobian(q) @ u + thesis.loop_closure_bias(q, qd), 0.0, atol=1e-10
    )
    # integrate a tiny step either way: the tip accelerates as asked, the loops stay closed
    h = 1e-4

    def path(t):
        return q + qd * t + 0.5 * u * t**2

    xdd = (thesis.task(path(h)) - 2 * thesis.task(path(0.0)) + thesis.task(path(-h))) / h**2
    np.testing.assert_allclose(xdd, target_accel, rtol=1e-5, atol=1e-5)
    gdd = (thesis.loop_closure(path(h)) + thesis.loop_closure(path(-h))) / h**2
    np.testing.assert_allclose(gdd, 0.0, atol=1e-5)
    lower, upper = acceleration_bounds(thesis, q, qd, 0.01)
    np.testing.assert_array_equal(problem.lower, lower)
    np.testing.assert_array_equal(problem.upper, upper)


def test_position_step_problem(thesis, state):
    q, qd = state
    target = thesis.task(q)
    problem = _step(thesis, "position", q, qd, target, np.zeros(2), np.zeros(2))
    assert not problem.linear
    np.testing.assert_array_equal(problem.lower, thesis.lower)
    np.testing.assert_array_equal(problem.upper, thesis.upper)
    np.testing.assert_allclose(problem.equality(q), 0.0, atol=1e-12)
    assert problem.equality_jacobian(q).shape == (6, 8)


def test_step_problem_counts_evaluations(thesis, state, rng):
    q, qd = state
    problem = _step(thesis, "velocity", q, qd, thesis.task(q), np.zeros(2), np.zeros(2))
    assert isinstance(problem, StepProblem)
    assert problem.evaluations == 0 and problem.gradient_evaluations == 0
    batch = rng.normal(size=(4, 8))
    values = problem.cost(batch)
    assert values.shape == (4,)
    assert problem.evaluations == 4
    np.testing.assert_allclose(values, thesis.kinetic_energy(q, batch))
    problem.cost(batch[0])
    assert problem.evaluations == 5
    problem.cost(rng.normal(size=(2, 3, 8)))
    assert problem.evaluations == 11
    assert problem.gradient_evaluations == 0
    grad = problem.cost_gradient(batch)
    assert grad.shape == (4, 8)
    assert problem.gradient_evaluations == 4
    assert problem.evaluations == 11


def test_active_form_reproduces_every_solution(thesis, thesis_regular, rng):
    from rrbench.problem import build_step

    q = thesis_regular
    qd = thesis.velocity_map(q) @ rng.normal(size=4)
    objective = OBJECTIVES.create("kinetic")
    for level, gain in (("velocity", 0.0), ("velocity", 5.0), ("acceleration", 3.0)):
        q_off = q + 1e-3 * rng.normal(size=8)  # off the manifold: the offset matters
        problem = build_step(
            thesis,
            level,
            objective,
            TaskSample(0, 0.0, 0.01, thesis.task(q) + 0.01, rng.normal(size=2), rng.normal(size=2)),
            State(q_off, qd),
            np.zeros(8),
            feedback_gain=gain,
        )
        form = problem.active_form()
        assert form.J.shape == (2, 4)
        u_a = np.linalg.lstsq(form.J, form.rhs, rcond=None)[0]
        u = form.full(u_a)
        np.testing.assert_allclose(problem.A @ u, problem.b, atol=1e-9)
        np.testing.assert_allclose(form.J, thesis.active_task_jacobian(q_off), atol=1e-10)


def test_chart_closes_loops_over_the_target(thesis):
    tip = np.array([4.5, 6.0])
    coords = np.stack(np.meshgrid(np.linspace(0, 6, 7), np.linspace(0, 6, 5)), axis=-1)
    q = thesis.chart(tip, coords)
    assert q.shape == (5, 7, 8)
    np.testing.assert_allclose(thesis.loop_closure(q), 0.0, atol=1e-12)
    np.testing.assert_allclose(thesis.task(q), np.broadcast_to(tip, (5, 7, 2)), atol=1e-12)
    assert thesis.chart_bounds.shape == (2, 2)
