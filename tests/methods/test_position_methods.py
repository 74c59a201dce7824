"""Position-level methods: lagrange-position, singularity-avoidance, slsqp-multistart.

The thesis model is the test bed for the Lagrange method (its (theta, phi) chart
gives an independent check of stationarity) and for the multistart (the
potential energy has several local minima at the published tip point). The
singularity-avoidance method is checked on a small serial R-P-R arm defined here,
which provides its manipulability as a model criterion; it is not registered.
"""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

from rrbench.errors import ConfigError
from rrbench.manipulator import Manipulator
from rrbench.method import METHODS
from rrbench.methods._position import random_feasible_starts, unwrap_revolute
from rrbench.methods.lagrange_position import (
    Pivot,
    choose_columns,
    projected_gradient,
    projection_matrix,
)
from rrbench.model import Body, Joint, ManipulatorSpec
from rrbench.objectives import OBJECTIVES
from rrbench.params import LENGTH, Param
from rrbench.problem import State, build_step
from rrbench.trajectory import TaskSample, TaskTrajectory

TIP = np.array([4.5775, 6.4999])  # the published initial tip point [m]


class SlidingArm(Manipulator):
    """Planar R-P-R arm: base angle q1, telescoping link d2 (active, limited), wrist angle q3.

    Tip P = d2 e(q1) + l3 e(q1 + q3); task (x, y); redundancy 1. Criterion: the
    manipulability sqrt(det(J J^T)) of the task Jacobian J = df/dq.
    """

    name = "test-sliding-arm"
    parameters = {
        "l3": Param(0.6, LENGTH),
        "d_min": Param(0.5, LENGTH),
        "d_max": Param(2.5, LENGTH),
    }
    criteria = ("manipulability",)

    def describe(self) -> ManipulatorSpec:
        q1, d2, q3 = sp.symbols("q1 d2 q3")
        l3 = self.params["l3"]

        def e(angle):
            return sp.Matrix([sp.cos(angle), sp.sin(angle)])

        tip = d2 * e(q1) + l3 * e(q1 + q3)
        return ManipulatorSpec(
            joints=(
                Joint("q1", "revolute", True),
                Joint("d2", "prismatic", True, self.params["d_min"], self.params["d_max"]),
                Joint("q3", "revolute", True, -2.5, 2.5),
            ),
            symbols=(q1, d2, q3),
            task_names=("x", "y"),
            task=tuple(tip),
            bodies=(
                Body("link2", 1.0, tuple(d2 / 2 * e(q1)), 0.1, angle=q1),
                Body("link3", 0.5, tuple(d2 * e(q1) + l3 / 2 * e(q1 + q3)), 0.02, angle=q1 + q3),
            ),
            gravity=(0.0, -9.81),
        )

    def initial_configuration(self) -> np.ndarray:
        return np.array([0.4, 1.2, 1.3])

    def criterion(self, name: str, q: np.ndarray) -> np.ndarray:
        if name != "manipulability":
            return super().criterion(name, q)
        jac = self.task_jacobian(q)
        return np.sqrt(np.linalg.det(jac @ np.swapaxes(jac, -1, -2)))


@pytest.fixture(scope="module")
def arm():
    return SlidingArm()


def _position_step(model, target, u0, objective="potential", dt=0.025):
    zeros = np.zeros(model.task_dim)
    return build_step(
        model,
        "position",
        OBJECTIVES.create(objective),
        TaskSample(0, 0.0, dt, np.asarray(target, float), zeros, zeros),
        State(np.asarray(u0, float)),
        np.asarray(u0, float),
    )


def _setup(method, model, objective="potential", seed=0):
    method.prepare(model, seed)
    return method


def _hold(target, steps, dt):
    """A trajectory that holds the task point ``target`` for ``steps`` samples."""
    x = np.tile(np.asarray(target, float), (steps, 1))
    return TaskTrajectory("hold", np.arange(steps) * dt, x, np.zeros_like(x), np.zeros_like(x))


def _chart_coordinates(thesis, q):
    """(theta, phi) of a thesis configuration, the chart's coordinates."""
    return np.array([q[0], thesis.platform_angle(q)])


def _wrapped(a):
    return np.mod(a + np.pi, 2 * np.pi) - np.pi


# -- lagrange-position -------------------------------------------------------------------


def test_column_pivoting_avoids_dependent_columns(rng):
    jac = rng.normal(size=(3, 7))
    jac[:, 1] = 2.0 * jac[:, 0]  # the first two columns are dependent
    jac[:, 2] = -jac[:, 0]
    pivot = choose_columns(jac)
    assert len(pivot.independent) == 3 and len(pivot.dependent) == 4
    assert len({0, 1, 2} & set(pivot.independent.tolist())) == 1
    assert np.linalg.matrix_rank(jac[:, pivot.independent]) == 3
    z = projection_matrix(jac, pivot)
    # Z = [J_{n-m} J_m^-1 : -I]: its rows span the null space of J (Z J^T = 0)
    np.testing.assert_allclose(z @ jac.T, 0.0, atol=1e-12)
    np.testing.assert_array_equal(z[:, pivot.dependent], -np.eye(4))
    assert choose_columns(np.outer([1.0, 2.0], rng.normal(size=5))) is None


def test_lagrange_solution_satisfies_z_h_and_is_stationary_on_the_chart(thesis):
    q0 = thesis.initial_configuration()
    problem = _position_step(thesis, TIP, q0)
    method = _setup(METHODS.create("lagrange-position"), thesis)
    out = method.step(problem)
    assert out.converged, out.message
    q = out.solution
    np.testing.assert_allclose(thesis.task(q), TIP, atol=1e-11)
    np.testing.assert_allclose(thesis.loop_closure(q), 0.0, atol=1e-11)
    h = problem.cost_gradient(q)
    # Z h = 0 to 1e-9, for the pivoted columns and for any other independent choice
    pivot = choose_columns(problem.equality_jacobian(q))
    assert np.max(np.abs(projected_gradient(problem, q, pivot))) <= 1e-9
    other = Pivot(np.arange(2, 8), np.arange(2))  # s2..theta08 are independent here
    assert np.linalg.matrix_rank(problem.equality_jacobian(q)[:, other.independent]) == 6
    assert np.max(np.abs(projected_gradient(problem, q, other))) <= 1e-9
    assert np.max(np.abs(h)) > 10.0  # while the gradient itself is large (gravity)
    # independent check: U(chart(tip, c)) is stationary in the chart coordinates
    coords = _chart_coordinates(thesis, q)
    np.testing.assert_allclose(_wrapped(thesis.chart(TIP, coords) - q), 0.0, atol=1e-9)
    step = 1e-5
    grad = [
        (
            thesis.potential_energy(thesis.chart(TIP, coords + step * e))
            - thesis.potential_energy(thesis.chart(TIP, coords - step * e))
        )
        / (2 * step)
        for e in np.eye(2)
    ]
    start = _chart_coordinates(thesis, thesis.assemble(q0, target=TIP).q)
    grad_start = [
        (
            thesis.potential_energy(thesis.chart(TIP, start + step * e))
            - thesis.potential_energy(thesis.chart(TIP, start - step * e))
        )
        / (2 * step)
        for e in np.eye(2)
    ]
    assert np.max(np.abs(grad)) < 1e-6
    assert np.max(np.abs(grad_start)) > 1.0  # the warm start was not stationary
    assert any(word in out.message for word in ("minimum", "saddle", "maximum"))


def test_lagrange_tracks_stationary_points_along_a_trajectory(thesis):
    from rrbench.trajectory import TRAJECTORIES

    traj = TRAJECTORIES.create("thesis-trajectory-1[steps=40,duration=4.0]").generate(None)
    objective = OBJECTIVES.create("potential")
    method = METHODS.create("lagrange-position")
    res = method.resolve(thesis, traj, "position", objective, thesis.initial_configuration())
    assert res.status == "ok", res.reason
    for k in range(res.steps_done):
        q = res.q[k]
        problem = _position_step(thesis, traj.x[k], q)
        assert np.max(np.abs(problem.equality(q))) <= 1e-10
        pivot = choose_columns(problem.equality_jacobian(q))
        assert np.max(np.abs(projected_gradient(problem, q, pivot))) <= 1e-9
    # warm-started: after the first step, Newton needs only a few iterations
    assert np.max(res.iterations[1:]) <= 5
    # continuation keeps to one branch: consecutive configurations are close
    assert np.max(np.abs(np.diff(res.q, axis=0))) < 0.2


def test_lagrange_on_a_serial_arm_zeroes_the_null_space_gradient(arm):
    q0 = arm.initial_configuration()
    target = arm.task(q0) + np.array([0.05, -0.03])
    problem = _position_step(arm, target, q0)
    out = _setup(METHODS.create("lagrange-position"), arm).step(problem)
    assert out.converged, out.message
    q = out.solution
    np.testing.assert_allclose(arm.task(q), target, atol=1e-11)
    # independent of Z: the gradient has no component along the SVD null space of f_q
    null = np.linalg.svd(arm.task_jacobian(q))[2][-1]
    grad = arm.gravity(q)
    assert abs(null @ grad) <= 1e-9 * np.max(np.abs(grad))
    assert abs(np.linalg.svd(arm.task_jacobian(q0))[2][-1] @ arm.gravity(q0)) > 1e-2


# -- singularity-avoidance ----------------------------------------------------------------


def test_singularity_avoidance_rejects_unknown_criteria(arm, thesis):
    method = METHODS.create("singularity-avoidance")  # default criterion det_A
    with pytest.raises(ConfigError) as info:
        _setup(method, arm)
    assert info.value.accepted == ["manipulability"]
    assert "det_A" in str(info.value) and "test-sliding-arm" in str(info.value)
    with pytest.raises(ConfigError) as info:
        _setup(METHODS.create("singularity-avoidance[criterion=manipulability]"), thesis)
    assert info.value.accepted == []
    with pytest.raises(ConfigError):
        _setup(METHODS.create("singularity-avoidance[criterion=manipulability,sense=up]"), arm)


@pytest.mark.parametrize("sense", ["auto", "min"])
def test_singularity_avoidance_moves_the_criterion_within_incremental_limits(arm, sense):
    dt, rate, steps = 0.05, 0.2, 25
    q0 = arm.initial_configuration()
    traj = _hold(arm.task(q0), steps, dt)
    method = METHODS.create(
        f"singularity-avoidance[criterion=manipulability,max_rate={rate},sense={sense}]"
    )
    res = method.resolve(arm, traj, "position", OBJECTIVES.create("potential"), q0)
    assert res.status == "ok", res.reason
    q = np.concatenate([q0[None], res.q])
    w = arm.criterion("manipulability", q)
    # the task is held and the active prismatic joint moves at most v T per step
    np.testing.assert_allclose(arm.task(res.q), traj.x, atol=1e-8)
    stroke = np.abs(np.diff(q[:, 1]))
    assert np.max(stroke) <= rate * dt + 1e-9
    assert np.all(q[:, 1] >= arm.lower[1] - 1e-12) and np.all(q[:, 1] <= arm.upper[1] + 1e-12)
    # manipulability > 0 at the start, so "auto" maximises it; "min" drives it down
    change = np.diff(w) if sense == "auto" else -np.diff(w)
    assert np.all(change >= -1e-9)
    assert w[-1] - w[0] > 0.05 if sense == "auto" else w[0] - w[-1] > 0.01
    # the incremental limit binds early on: the motion is rate-limited, not one jump
    assert stroke[0] == pytest.approx(rate * dt, rel=1e-6)


def test_singularity_avoidance_gradient_is_batched_central_differences(arm, rng):
    from rrbench.methods.singularity_avoidance import criterion_gradient

    q = arm.initial_configuration()
    grad = criterion_gradient(arm, "manipulability", q)
    for i in range(3):
        e = np.zeros(3)
        e[i] = 1e-5
        fd = (
            arm.criterion("manipulability", q + e) - arm.criterion("manipulability", q - e)
        ) / 2e-5
        assert grad[i] == pytest.approx(fd, rel=1e-5, abs=1e-8)


# -- slsqp-multistart ---------------------------------------------------------------------


def test_chart_starts_are_feasible_and_reproducible(thesis):
    q0 = thesis.initial_configuration()
    starts = random_feasible_starts(thesis, TIP, 30, np.random.default_rng(5), q0)
    assert starts.shape == (30, 8)
    np.testing.assert_allclose(thesis.task(starts), np.tile(TIP, (30, 1)), atol=1e-12)
    np.testing.assert_allclose(thesis.loop_closure(starts), 0.0, atol=1e-12)
    assert np.all((starts >= thesis.lower) & (starts <= thesis.upper))
    again = random_feasible_starts(thesis, TIP, 30, np.random.default_rng(5), q0)
    np.testing.assert_array_equal(starts, again)
    assert len(np.unique(np.round(starts[:, 0], 6))) == 30  # distinct draws


def test_assembled_starts_without_a_chart(arm):
    q0 = arm.initial_configuration()
    target = arm.task(q0)
    starts = random_feasible_starts(arm, target, 12, np.random.default_rng(1), q0)
    assert len(starts) == 12
    np.testing.assert_allclose(arm.task(starts), np.tile(target, (len(starts), 1)), atol=1e-9)
    assert np.all((starts >= arm.lower) & (starts <= arm.upper))


def test_multistart_escapes_a_local_minimum(thesis):
    """From a poor local minimum, plain SLSQP stays; the multistart finds the global one."""
    rng = np.random.default_rng(3)
    candidates = random_feasible_starts(thesis, TIP, 60, rng, thesis.initial_configuration())
    slsqp = METHODS.create("slsqp[ftol=1e-12]")
    local = None
    for start in candidates:
        out = slsqp.step(_position_step(thesis, TIP, start))
        if out.converged and thesis.potential_energy(out.solution) > 1100.0:
            local = out.solution
            break
    assert local is not None, "no start fell into a non-global basin"
    again = slsqp.step(_position_step(thesis, TIP, local))
    assert thesis.potential_energy(again.solution) > 1100.0  # stuck: it is a local minimum
    method = _setup(METHODS.create("slsqp-multistart[ftol=1e-12]"), thesis, seed=11)
    problem = _position_step(thesis, TIP, local)
    out = method.step(problem)
    assert out.converged, out.message
    value = float(thesis.potential_energy(out.solution))
    assert value < 1030.0
    assert np.max(np.abs(problem.equality(out.solution))) <= 1e-7
    assert np.all(out.solution >= thesis.lower) and np.all(out.solution <= thesis.upper)
    assert "random start" in out.message
    # unlimited revolute joints are on the turn nearest the warm start
    turn = [0, 4, 5, 6, 7]
    assert np.all(np.abs(out.solution[turn] - local[turn]) <= np.pi + 1e-12)


def test_unwrap_revolute_keeps_limited_and_prismatic_joints(thesis):
    q = np.array([7.0, 5.0, 6.0, 4.0, -3.5, 0.1, 8.0, 0.2])
    near = np.zeros(8)
    out = unwrap_revolute(thesis, q, near)
    np.testing.assert_allclose(out[[1, 2, 3]], q[[1, 2, 3]])
    np.testing.assert_allclose(out[[0, 4, 6]], [7.0 - 2 * np.pi, -3.5 + 2 * np.pi, 8.0 - 2 * np.pi])
    np.testing.assert_allclose(_wrapped(out - q), 0.0, atol=1e-12)
