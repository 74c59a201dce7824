"""branch-tracking: its pieces, and a basin switch that warm-started SLSQP misses.

The kit's checks run on it with every built-in method (tests/testing/test_testing_kit.py).

The path below is a straight line on ``thesis-planar-4dof`` found by a search with
``reference-global`` over the workspace: along it the global optimum of the potential
energy moves to another basin, and warm-started ``slsqp`` (started, like
branch-tracking, at the global optimum of the first point) ends more than 1 % above
it. Both are graded by the framework's own reference (rrbench.run.reference).
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import position_problem

from rrbench.chart import ChartGrid
from rrbench.manipulator import MANIPULATORS
from rrbench.method import METHODS
from rrbench.methods._position import joint_distance
from rrbench.methods.branch_tracking import on_limit
from rrbench.objectives import OBJECTIVES
from rrbench.run import reference
from rrbench.trajectory import path_trajectory

START, END = np.array([3.9456, 4.9464]), np.array([5.8224, 5.1915])  # tip points [m]
STEPS = 16


@pytest.fixture(scope="module")
def model(thesis):
    return thesis


_problem = position_problem


def test_joint_distance_wraps_revolute_joints_only(model):
    q = np.linspace(0.1, 0.8, 8) + 4.0
    turned = q.copy()
    turned[[0, 4, 7]] += 2 * np.pi  # revolute joints: the same configuration
    assert joint_distance(model, q, turned) == pytest.approx(0.0, abs=1e-12)
    moved = q.copy()
    moved[2] += 0.25  # s2, prismatic
    assert joint_distance(model, q, moved) == pytest.approx(0.25)
    batch = joint_distance(model, np.stack([q, moved]), q)
    np.testing.assert_allclose(batch, [0.0, 0.25], atol=1e-12)


def test_first_step_finds_the_reference_optimum_and_keeps_the_other_branches(model, potential):
    q0 = model.initial_configuration()
    target = model.task(q0)
    method = METHODS.create("branch-tracking")
    method.prepare(model)
    out = method.step(_problem(model, potential, target, q0))
    ref = METHODS.create("reference-global")
    ref.prepare(model)
    best = ref.step(_problem(model, potential, target, q0))
    value = float(potential.value(model, "position", q0, None, out.solution))
    ref_value = float(potential.value(model, "position", q0, None, best.solution))
    assert out.converged
    assert value <= ref_value + 1e-6 * max(1.0, abs(ref_value))
    branches = method._branches
    assert len(branches) >= 2
    assert branches[0].value == pytest.approx(value)
    for i, branch in enumerate(branches):
        np.testing.assert_allclose(model.task(branch.q), target, atol=1e-7)
        np.testing.assert_allclose(model.loop_closure(branch.q), 0.0, atol=1e-7)
        assert np.all(branch.q >= model.lower - 1e-9) and np.all(branch.q <= model.upper + 1e-9)
        for other in branches[i + 1 :]:
            assert joint_distance(model, branch.q, other.q) > 1e-4  # distinct optima


def test_on_limit(model):
    q = model.initial_configuration().copy()
    assert not on_limit(model, q)
    q[1] = model.upper[1]
    assert on_limit(model, q)


def test_prediction_keeps_a_limit_that_is_active(model, potential):
    """A branch in a corner of the feasible set is moved to the next point in that corner."""
    q0 = model.initial_configuration()
    grid = ChartGrid(_problem(model, potential, model.task(q0), q0), 64)
    coords = np.stack(np.meshgrid(*grid.axes, indexing="ij"), -1).reshape(-1, 2)
    # a closed configuration with s1 exactly on its upper limit: bisect along theta
    target = model.task(q0)
    q = None
    for theta, phi in coords:
        lo, hi = theta, theta + grid.axes[0][1]
        a = model.chart(target, np.array([lo, phi]))
        b = model.chart(target, np.array([hi, phi]))
        if (a[1] - model.upper[1]) * (b[1] - model.upper[1]) < 0 and all(
            np.all((x[2:4] > model.lower[2:4]) & (x[2:4] < model.upper[2:4])) for x in (a, b)
        ):
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                m = model.chart(target, np.array([mid, phi]))
                if (a[1] - model.upper[1]) * (m[1] - model.upper[1]) <= 0:
                    hi = mid
                else:
                    lo, a = mid, m
            q = model.chart(target, np.array([hi, phi]))
            q[1] = model.upper[1]
            break
    assert q is not None
    method = METHODS.create("branch-tracking")
    method.prepare(model)
    nearby = target + np.array([0.01, -0.01])
    start = method._predict(_problem(model, potential, nearby, q), q)
    assert start[1] == model.upper[1]
    np.testing.assert_allclose(model.task(start), nearby, atol=1e-9)
    np.testing.assert_allclose(model.loop_closure(start), 0.0, atol=1e-9)


def _line(name, start, end, duration, steps):
    """The straight path from ``start`` to ``end``, at constant rate, in ``steps`` steps."""
    d = end - start
    return path_trajectory(
        name,
        lambda s: (start + s[:, None] * d, np.tile(d, (s.size, 1)), np.zeros((s.size, 2))),
        duration,
        steps,
    )


def _global_optimum(model, potential, target):
    """reference-global's configuration at ``target``, from the initial configuration."""
    ref = METHODS.create("reference-global")
    ref.prepare(model)
    return ref.step(_problem(model, potential, target, model.initial_configuration())).solution


@pytest.fixture(scope="module")
def basin_switch(model, potential):
    """The path, the global optimum at its start, and the framework's reference values."""
    trajectory = _line("basin-switch-test", START, END, 4.0, STEPS)
    q0 = _global_optimum(model, potential, START)
    q_any = np.tile(q0, (STEPS, 1))  # position-level references depend on the task point only
    table, name = reference.reference_table(model, trajectory, "position", potential, q_any, None)
    ref_values = table["value"]
    assert name.startswith("reference-certified") and np.all(np.isfinite(ref_values))
    return trajectory, q0, ref_values


def _gaps(model, potential, method_name, basin_switch):
    trajectory, q0, ref_values = basin_switch
    resolution = METHODS.create(method_name).resolve(model, trajectory, "position", potential, q0)
    assert resolution.steps_done == STEPS
    q = resolution.q
    values = potential.value(model, "position", q, None, q)
    return reference.optimality_gap(values, ref_values), resolution


def test_warm_started_slsqp_misses_the_basin_switch(model, potential, basin_switch):
    gap, _ = _gaps(model, potential, "slsqp", basin_switch)
    assert np.nanmax(gap) > 0.01


def test_branch_tracking_follows_the_global_optimum(model, potential, basin_switch):
    gap, resolution = _gaps(model, potential, "branch-tracking", basin_switch)
    assert resolution.status == "ok"
    assert np.all(gap <= 1e-6), gap
    trajectory = basin_switch[0]
    q = resolution.q
    np.testing.assert_allclose(model.task(q), trajectory.x, atol=1e-6)
    np.testing.assert_allclose(model.loop_closure(q), 0.0, atol=1e-6)
    assert np.all(q >= model.lower - 1e-9) and np.all(q <= model.upper + 1e-9)
    # unlimited revolute joints do not jump by whole turns between steps
    assert np.max(np.abs(np.diff(q[:, [0, 4, 5, 6, 7]], axis=0))) < np.pi


def test_lazy_tracking_changes_nothing_here(model, potential, basin_switch):
    eager, _ = _gaps(model, potential, "branch-tracking", basin_switch)
    lazy, _ = _gaps(model, potential, "branch-tracking[lazy=true]", basin_switch)
    np.testing.assert_allclose(lazy, eager, atol=1e-6)


def test_model_without_a_chart_uses_random_starts():
    model = MANIPULATORS.create("planar-nr")
    objective = OBJECTIVES.create("potential") if "potential" in OBJECTIVES else None
    method = METHODS.create("branch-tracking[seeds=4]")
    q0 = model.initial_configuration()
    x0 = model.task(q0)
    trajectory = _line("short", x0, x0 + np.array([-0.05, 0.05]), 1.0, 5)
    resolution = method.resolve(model, trajectory, "position", objective, q0)
    assert resolution.status == "ok"
    np.testing.assert_allclose(model.task(resolution.q), trajectory.x, atol=1e-6)


class _Toy:
    """A duck-typed step problem in R^3: phi = sum w_i (q_i - a_i)^2, c(q) = q_0 - q_1 = 0."""

    def __init__(self, centre, weights=(1.0, 1.0, 1.0), upper=(np.inf, np.inf, np.inf)):
        from types import SimpleNamespace

        self.model = SimpleNamespace(n_joints=3)
        self.centre, self.w = np.array(centre, float), np.array(weights, float)
        self.lower, self.upper = np.full(3, -np.inf), np.array(upper, float)

    def cost(self, q):
        return np.sum(self.w * (np.asarray(q) - self.centre) ** 2, axis=-1)

    def cost_gradient(self, q):
        return 2 * self.w * (np.asarray(q) - self.centre)

    def equality(self, q):
        q = np.asarray(q)
        return (q[..., 0] - q[..., 1])[..., None]

    def equality_jacobian(self, q):
        return np.broadcast_to(np.array([[1.0, -1.0, 0.0]]), np.shape(q)[:-1] + (1, 3))


def test_newton_kkt_interior_minimum():
    from rrbench.methods._position import newton_kkt

    out = newton_kkt(_Toy([2.0, 0.0, -1.0]), np.array([5.0, -3.0, 4.0]))
    assert out.converged, out.message
    np.testing.assert_allclose(out.q, [1.0, 1.0, -1.0], atol=1e-9)


def test_newton_kkt_pins_the_bound_it_reaches_with_the_right_multiplier():
    from rrbench.methods._position import newton_kkt

    # the unconstrained-by-bounds optimum x = y = 2 lies beyond x <= 1: it ends on the bound
    out = newton_kkt(_Toy([2.0, 2.0, 0.0], upper=(1.0, np.inf, np.inf)), np.zeros(3))
    assert out.converged, out.message
    np.testing.assert_allclose(out.q, [1.0, 1.0, 0.0], atol=1e-9)


def test_newton_kkt_frees_a_bound_with_the_wrong_multiplier():
    from rrbench.methods._position import newton_kkt

    # started on the bound x = 1, but the optimum x = y = 0.5 is inside
    out = newton_kkt(_Toy([0.5, 0.5, 0.0], upper=(1.0, np.inf, np.inf)), np.array([1.0, 1.0, 0.0]))
    assert out.converged, out.message
    np.testing.assert_allclose(out.q, [0.5, 0.5, 0.0], atol=1e-9)


def test_newton_kkt_refuses_a_saddle():
    from rrbench.methods._position import newton_kkt

    # phi = (x-1)^2 + (y-1)^2 - z^2 on x = y: a KKT point at (1, 1, 0), a maximum in z
    toy = _Toy([1.0, 1.0, 0.0], weights=(1.0, 1.0, -1.0))
    out = newton_kkt(toy, np.array([0.0, 0.0, 0.0]))
    assert not out.converged and "saddle" in out.message


def test_newton_kkt_agrees_with_slsqp_on_the_model(model, potential):
    from dataclasses import replace

    from rrbench.methods._position import newton_kkt
    from rrbench.methods.slsqp import SLSQP

    q0 = model.initial_configuration()
    start = SLSQP().step(_problem(model, potential, model.task(q0), q0)).solution
    target = model.task(q0) + np.array([0.02, -0.01])
    problem = _problem(model, potential, target, start)
    out = newton_kkt(problem, start)
    assert out.converged, out.message
    tight = SLSQP(ftol=1e-14, constraint_tol=1e-12).step(replace(problem, u0=start))
    assert tight.converged
    np.testing.assert_allclose(out.q, tight.solution, atol=1e-6)
    assert float(problem.cost(out.q)) <= float(problem.cost(tight.solution)) + 1e-9
    np.testing.assert_allclose(problem.equality(out.q), 0.0, atol=1e-10)
    # first-order optimality: the gradient is orthogonal to the manifold's tangent space
    # (on the joints that are not on a limit)
    free = ~((out.q - model.lower <= 1e-7) | (model.upper - out.q <= 1e-7))
    jac = problem.equality_jacobian(out.q)[:, free]
    tangent = np.linalg.svd(jac)[2][jac.shape[0] :].T
    assert np.max(np.abs(tangent.T @ problem.cost_gradient(out.q)[free])) < 1e-6


def test_penalized_grid_is_phi_plus_m_times_violation(model, potential):
    q0 = model.initial_configuration()
    problem = _problem(model, potential, model.task(q0), q0)
    grid = ChartGrid(problem, 32, penalty=100.0)
    q = grid.q.reshape(32, 32, -1)
    violation = np.sum(np.maximum(0.0, np.maximum(model.lower - q, q - model.upper)), axis=-1)
    phi = model.potential_energy(q)
    feasible = violation == 0
    assert feasible.any() and (~feasible).any()
    np.testing.assert_allclose(grid.values[feasible], phi[feasible])
    assert np.all(np.isinf(grid.values[~feasible]))
    np.testing.assert_allclose(grid.search, phi + 100.0 * violation)
    masked = ChartGrid(problem, 32)
    assert masked.search is masked.values
    np.testing.assert_array_equal(masked.values, grid.values)


def test_a_basin_opening_as_a_sliver_between_two_limits_is_found(model, potential):
    """Along this short line (from the basin-switch suite) the optimum jumps, at step 3,
    into a corner of the feasible set (s1 and s2 on their limits) too thin for the 48^2
    scan to hold a feasible cell; the l1-penalized scan sees it, the masked one does not."""
    start, end, steps = np.array([4.5542, 4.8828]), np.array([4.6232, 5.2784]), 6
    trajectory = _line("sliver", start, end, 1.0, steps)
    q0 = _global_optimum(model, potential, start)
    table, _ = reference.reference_table(
        model, trajectory, "position", potential, np.tile(q0, (steps, 1)), None
    )
    ref_values = table["value"]
    gaps = {}
    for name in ("branch-tracking", "branch-tracking[penalty=0]"):
        q = METHODS.create(name).resolve(model, trajectory, "position", potential, q0).q
        values = potential.value(model, "position", q, None, q)
        gaps[name] = reference.optimality_gap(values, ref_values)
    assert np.all(gaps["branch-tracking"] <= 1e-6), gaps
    assert np.max(gaps["branch-tracking[penalty=0]"]) > 0.01


def test_the_global_claim_config_runs_every_method_on_the_basin_switch_suite():
    from rrbench.run.config import DEFAULT_CONFIG, load_config

    config = load_config(DEFAULT_CONFIG.parent / "global-claim.toml")
    methods = {s.method for s in config.scenarios}
    assert methods == {
        "branch-tracking",
        "slsqp",
        "reference-global",
        "slsqp-multistart",
        "hybrid-ga",
    }
    trajectories = {s.trajectory for s in config.scenarios}
    assert len(trajectories) >= 10 and all(t.startswith("line[") for t in trajectories)
    assert {s.level for s in config.scenarios} == {"position"}
