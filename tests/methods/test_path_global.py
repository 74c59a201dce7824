"""The whole-path reference ``path-global`` and the path gap it grades."""

from __future__ import annotations

import numpy as np
import pytest

from rrbench.manipulator import MANIPULATORS
from rrbench.methods._path_plan import FEASIBILITY, trapezoid_weights
from rrbench.methods._path_position import drive_route, plan_position
from rrbench.methods._path_sqp import PathProblem
from rrbench.methods.path_global import PathGlobal
from rrbench.methods.reference_global import ReferenceGlobal
from rrbench.methods.slsqp import SLSQP
from rrbench.objectives import OBJECTIVES
from rrbench.problem import State, build_step
from rrbench.run import metrics, reference
from rrbench.run.config import parse_config
from rrbench.trajectory import TRAJECTORIES

STEPS = 8


def _setup(drive: bool, steps: int = STEPS):
    model = MANIPULATORS.create(f"thesis-planar-4dof[drive_limits={str(drive).lower()}]")
    trajectory = TRAJECTORIES.create(f"thesis-trajectory-1[steps={steps}]").generate_for(model)
    return model, trajectory


def _drive_excess(model, path: np.ndarray, start: np.ndarray, dt: float) -> float:
    """Largest |q_k - q_{k-1}|_i - v_i dt over the driven joints, q_{-1} = start (wrapped)."""
    previous = np.vstack([start[None], path[:-1]])
    revolute = np.array([j.kind == "revolute" for j in model.joints])
    delta = path - previous
    delta = np.where(revolute, np.mod(delta + np.pi, 2 * np.pi) - np.pi, delta)
    driven = np.isfinite(model.rate_limit)
    return float(np.max(np.abs(delta[:, driven]) - model.rate_limit[driven] * dt))


def _integral(model, objective, trajectory, path: np.ndarray) -> float:
    values = objective.value(model, "position", path, np.zeros_like(path), path)
    return float(trapezoid_weights(trajectory.t) @ values)


def test_trapezoid_weights_are_the_summary_integral():
    t = np.array([0.0, 0.5, 1.5, 1.75])
    y = np.array([2.0, -1.0, 4.0, 3.0])
    assert trapezoid_weights(t) @ y == pytest.approx(np.trapezoid(y, t), rel=1e-14)


def test_without_drive_limits_it_is_the_sum_of_the_per_step_optima(potential):
    """Separable problem: the whole-path optimum is the weighted sum of per-step optima,
    here those of the grid reference at four times the planner's resolution."""
    model, trajectory = _setup(drive=False)
    start = model.initial_configuration()
    plan = plan_position(model, trajectory, potential, start)
    ref = ReferenceGlobal()
    ref.prepare(model)
    per_step = []
    for k in range(trajectory.n_steps):
        problem = build_step(
            model, "position", potential, trajectory.sample(k), State(start), start.copy()
        )
        out = ref.step(problem)
        assert out.converged
        per_step.append(float(problem.cost(out.solution)))
    expected = float(trapezoid_weights(trajectory.t) @ np.array(per_step))
    assert plan.integral == pytest.approx(expected, rel=1e-8)
    assert plan.certified
    assert np.max(model.task_error(plan.solution, trajectory.x)) < 1e-9
    assert np.max(np.abs(model.loop_closure(plan.solution))) < 1e-9


def test_with_drive_limits_no_feasible_path_is_below_it(potential):
    """The plan keeps the drive limits; a per-step-optimal path (the hostile one: it jumps)
    is lower only by breaking them; warm-started local paths that keep them, and feasible
    perturbations of the plan itself, are not lower."""
    model, trajectory = _setup(drive=True)
    start = model.initial_configuration()
    plan = plan_position(model, trajectory, potential, start)
    dt = trajectory.dt
    assert _drive_excess(model, plan.solution, start, dt) <= FEASIBILITY
    assert not plan.certified and "best known" in plan.message
    best = plan.integral
    tol = 1e-9 * abs(best)

    # hostile: every step at its own optimum, whatever the drives can do
    free_model, _ = _setup(drive=False)
    jumping = plan_position(free_model, trajectory, potential, start).solution
    assert _integral(model, potential, trajectory, jumping) < best - tol
    assert _drive_excess(model, jumping, start, dt) > 0

    # a local method inside the step box q_{k-1} +- v dt, as every drive-limited method is
    solver = SLSQP()
    solver.prepare(model)
    q, path = start.copy(), []
    driven = np.isfinite(model.rate_limit)
    for k in range(trajectory.n_steps):
        problem = build_step(model, "position", potential, trajectory.sample(k), State(q), q.copy())
        lower, upper = problem.lower.copy(), problem.upper.copy()
        lower[driven] = np.maximum(lower[driven], q[driven] - model.rate_limit[driven] * dt)
        upper[driven] = np.minimum(upper[driven], q[driven] + model.rate_limit[driven] * dt)
        problem.lower, problem.upper = lower, upper
        out = solver.step(problem)
        q = np.clip(out.solution, lower, upper)
        path.append(q)
    path = np.array(path)
    assert _drive_excess(model, path, start, dt) <= 1e-9
    assert np.max(model.task_error(path, trajectory.x)) < 1e-6
    assert _integral(model, potential, trajectory, path) >= best - tol

    # feasible perturbations of the plan in chart coordinates are never lower
    problem = PathProblem(
        model, potential, trajectory.x, trapezoid_weights(trajectory.t), start, dt
    )
    coords = np.stack([plan.solution[:, 0], model.platform_angle(plan.solution)], axis=-1)
    rng = np.random.default_rng(0)
    tried = 0
    for _ in range(300):  # one step at a time: at most steps some limit is active
        moved = coords.copy()
        moved[rng.integers(len(coords))] += rng.normal(scale=1e-4, size=coords.shape[1])
        q = problem.configurations(moved)
        if np.max(problem.constraints(q)) <= 0:
            tried += 1
            assert _integral(model, potential, trajectory, q) >= best - tol
    assert tried > 0


def test_the_per_sample_drive_dp_finds_a_feasible_path_where_the_macro_steps_do_not(potential):
    """A basin-switch line on which the macro-step route and holding the start both end
    infeasible after the SQP: the per-sample DP's route is within the joint and drive limits
    at every sample, starts within v dt of q0, and the plan is no worse than it."""
    from rrbench.run.scenario import start_state

    model = MANIPULATORS.create("thesis-planar-4dof[drive_limits=true]")
    generator = TRAJECTORIES.create("line[steps=50,start=(0.214,1.756),end=(0.333,4.083)]")
    trajectory = generator.generate_for(model)
    start, _ = start_state(model, "position", trajectory, potential, anywhere=True)
    problem = PathProblem(
        model, potential, trajectory.x, trapezoid_weights(trajectory.t), start, trajectory.dt
    )
    origin = np.array([start[0], model.platform_angle(start)])
    route, reached = drive_route(problem, 128, origin)
    assert route is not None and reached == trajectory.n_steps
    q = problem.configurations(route)
    assert np.max(problem.constraints(q)) <= 0.0  # exact at the grid points
    assert _drive_excess(model, q, start, trajectory.dt) <= 0.0
    assert np.max(model.task_error(q, trajectory.x)) < 1e-9
    plan = plan_position(model, trajectory, potential, start)
    assert "per-sample DP" in plan.message
    assert _drive_excess(model, plan.solution, start, trajectory.dt) <= FEASIBILITY
    assert plan.integral <= _integral(model, potential, trajectory, q) * (1 + 1e-12)


def test_the_path_gap_column(potential):
    """The framework's path gap: zero for path-global itself, the reference found and cached."""
    model, trajectory = _setup(drive=False, steps=4)
    start = model.initial_configuration()
    assert reference.path_reference_for("position", "potential", model) is PathGlobal
    assert reference.path_reference_for("velocity", "power", model) is None
    value, name = reference.path_reference_integral(
        model, trajectory, "position", potential, start, lambda run: float(run.steps_done)
    )
    assert name == "path-global"
    assert value == trajectory.n_steps  # it ran to the end, through the framework's loop
    grid = {
        "manipulators": ["thesis-planar-4dof"],
        "trajectories": ["thesis-trajectory-1[steps=4]"],
        "levels": ["position"],
        "objectives": ["potential"],
        "methods": ["slsqp"],
    }
    scenario = parse_config({"grid": [grid]}).scenarios[0]
    plan = plan_position(model, trajectory, potential, start)
    summary = {"steps_done": 4, "steps": 4, "infeasible_steps": 0}
    summary["objective_integral"] = plan.integral
    out = metrics.path_summary(scenario, model, trajectory, potential, summary, start=start)
    assert out["path_reference"] == "path-global"
    assert out["path_integral"] == pytest.approx(plan.integral, rel=1e-12)
    assert out["path_gap"] == pytest.approx(0.0, abs=1e-12)
    summary["infeasible_steps"] = 1  # an infeasible resolution has no path gap
    assert np.isnan(
        metrics.path_summary(scenario, model, trajectory, potential, summary)["path_gap"]
    )
    value = out["path_integral"]
    assert reference.path_gap(value + 2 * abs(value), value) == pytest.approx(2.0)


def test_without_drive_limits_grading_sums_the_per_step_optima_it_has(potential, monkeypatch):
    """The separable case costs grading nothing more: I_path is the trapezoidal sum of the
    per-step reference values it was handed (the whole-path reference is not run); with
    drive limits, or a value missing, the whole-path reference is."""
    model, trajectory = _setup(drive=False, steps=4)
    start = model.initial_configuration()
    grid = {
        "manipulators": ["thesis-planar-4dof"],
        "trajectories": ["thesis-trajectory-1[steps=4]"],
        "levels": ["position"],
        "objectives": ["potential"],
        "methods": ["slsqp"],
    }
    scenario = parse_config({"grid": [grid]}).scenarios[0]
    plan = plan_position(model, trajectory, potential, start)
    values = potential.value(model, "position", plan.solution, 0 * plan.solution, plan.solution)
    summary = {"steps_done": 4, "steps": 4, "infeasible_steps": 0}
    summary["objective_integral"] = plan.integral
    calls = []
    real = reference.path_reference_integral
    monkeypatch.setattr(
        reference, "path_reference_integral", lambda *a, **k: calls.append(1) or real(*a, **k)
    )
    out = metrics.path_summary(
        scenario, model, trajectory, potential, summary, start=start, per_step=(values, "ref")
    )
    assert not calls and out["path_reference"].startswith("ref, summed")
    assert out["path_integral"] == pytest.approx(float(np.trapezoid(values, trajectory.t)))
    assert out["path_gap"] == pytest.approx(0.0, abs=1e-12)
    missing = values.copy()
    missing[1] = np.nan
    out = metrics.path_summary(
        scenario, model, trajectory, potential, summary, start=start, per_step=(missing, "ref")
    )
    assert calls and out["path_reference"] == "path-global"
    drive_model, _ = _setup(drive=True, steps=4)
    calls.clear()
    metrics.path_summary(
        scenario, drive_model, trajectory, potential, summary, start=start, per_step=(values, "r")
    )
    assert calls


def _velocity_integral(model, trajectory, q, qd) -> float:
    return float(trapezoid_weights(trajectory.t) @ model.kinetic_energy(q, qd))


def test_the_velocity_level_beats_qp_velocity_and_matches_an_independent_solve():
    """On a short path: no worse than the greedy exact per-step QP (qp-velocity, through the
    framework's loop), and equal to SciPy SLSQP on the whole path (all rates at once, the
    states by the explicit scheme, every step's equations as constraints)."""
    from scipy.optimize import minimize

    from rrbench.methods._path_velocity import plan_velocity
    from rrbench.methods.qp_velocity import QPVelocity

    model, trajectory = _setup(drive=False, steps=6)
    kinetic = OBJECTIVES.create("kinetic")
    start = model.assemble(model.initial_configuration(), target=trajectory.x[0], tol=1e-12).q
    plan = plan_velocity(model, trajectory, start)
    greedy = QPVelocity().resolve(model, trajectory, "velocity", kinetic, start)
    assert greedy.steps_done == trajectory.n_steps
    greedy_value = _velocity_integral(model, trajectory, greedy.q, greedy.qd)
    assert plan.integral <= greedy_value + 1e-12 * greedy_value

    ours = PathGlobal().resolve(model, trajectory, "velocity", kinetic, start)
    assert ours.status == "ok"
    assert _velocity_integral(model, trajectory, ours.q, ours.qd) == pytest.approx(
        plan.integral, rel=1e-12
    )

    n, dt = model.n_joints, trajectory.dt

    def states(flat):
        qd = flat.reshape(-1, n)
        return start + dt * np.vstack([np.zeros(n), np.cumsum(qd, axis=0)[:-1]]), qd

    def objective(flat):
        return _velocity_integral(model, trajectory, *states(flat))

    def equations(flat):
        q, qd = states(flat)
        rows = np.einsum("kij,kj->ki", model.constraint_jacobian(q), qd)
        rhs = np.concatenate([trajectory.xd, np.zeros((len(q), model.n_loops))], axis=1)
        return (rows - rhs).ravel()

    out = minimize(
        objective,
        greedy.qd.ravel(),
        method="SLSQP",
        constraints=[{"type": "eq", "fun": equations}],
        options={"ftol": 1e-14, "maxiter": 500},
    )
    assert out.success
    assert np.max(np.abs(equations(out.x))) < 1e-8
    assert plan.integral == pytest.approx(out.fun, rel=1e-6)
    assert plan.integral < greedy_value  # the whole path gains: the problem is not separable


def test_the_cumulative_figure_and_the_suite_path_gaps():
    """The report's running-integral difference ends at the integrals' difference; the suite
    table's path gaps are the median and max of the runs that have one."""
    import pandas as pd

    from rrbench.report import comparison, statistics
    from rrbench.report.suites import _path_gaps

    t = np.linspace(0.0, 2.0, 5)
    base = pd.DataFrame({"t": t, "objective_value": np.full(5, 3.0)})
    other = pd.DataFrame({"t": t, "objective_value": 3.0 + t})
    running = statistics.cumulative_integral(t, other["objective_value"].to_numpy())
    assert running[-1] == pytest.approx(np.trapezoid(3.0 + t, t))
    chart = comparison.path_excess_figure([("slsqp", "#123456", other)], base, "J")
    ends = chart.panels[0].series[0].y
    assert ends[0] == 0.0 and ends[-1] == pytest.approx(np.trapezoid(t, t))
    assert "slsqp" in chart.svg()
    rows = pd.DataFrame({"path_gap": [0.1, np.nan, 0.3, 0.0]})
    assert _path_gaps(rows) == {"path_gap_runs": 3, "path_gap_median": 0.1, "path_gap_max": 0.3}
