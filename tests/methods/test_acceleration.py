"""The acceleration level: effort objectives as quadratics, drive limits, integrators,
self-motion damping, the exact effort QP (qp-force), and the Hollerbach-Suh instability."""

from __future__ import annotations

import numpy as np
import pytest

from rrbench.errors import ConfigError
from rrbench.manipulator import MANIPULATORS
from rrbench.method import METHODS, Method, StepResult, damp_self_motion, null_space_projector
from rrbench.objectives import OBJECTIVES
from rrbench.problem import INTEGRATORS, State, acceleration_bounds, build_step, rate_bounds
from rrbench.run.config import Scenario
from rrbench.run.reference import reference_for
from rrbench.run.scenario import run_scenario
from rrbench.testing import energy_rate, manifold_motion
from rrbench.trajectory import TRAJECTORIES, TaskSample

QUADRATIC = ("power", "force-norm", "inertia-force-norm")


@pytest.fixture
def state(thesis, thesis_regular, rng):
    q = thesis_regular
    qd = thesis.velocity_map(q) @ rng.normal(scale=0.3, size=4)
    return q, qd


def _problem(model, q, qd, integrator="explicit", objective="force-norm", gain=0.0):
    """A step problem at (q, qd) with a target on the manifold's current task point."""
    x = model.task(q)
    xd = model.task_jacobian(q) @ qd
    return build_step(
        model,
        "acceleration",
        OBJECTIVES.create(objective),
        TaskSample(0, 0.0, 0.025, x, xd, np.array([0.1, -0.2])),
        State(q, qd),
        np.zeros(model.n_joints),
        feedback_gain=gain,
        integrator=integrator,
    )


@pytest.mark.parametrize("name", QUADRATIC)
def test_quadratic_form_reproduces_the_objective(thesis, state, rng, name):
    objective = OBJECTIVES.create(name)
    q, qd = state
    hessian, linear = objective.quadratic(thesis, "acceleration", q, qd)
    np.testing.assert_allclose(hessian, hessian.T, atol=1e-10 * np.max(np.abs(hessian)) + 1e-300)
    zero = float(objective.value(thesis, "acceleration", q, qd, np.zeros(8)))
    for u in rng.normal(size=(4, 8)):
        value = float(objective.value(thesis, "acceleration", q, qd, u))
        model = 0.5 * u @ hessian @ u + linear @ u + zero
        assert model == pytest.approx(value, rel=1e-10, abs=1e-10 * abs(zero))
        # and the gradient is H u + c
        np.testing.assert_allclose(
            objective.gradient(thesis, "acceleration", q, qd, u),
            hessian @ u + linear,
            rtol=1e-9,
            atol=1e-9 * np.max(np.abs(linear)),
        )
    assert OBJECTIVES.create("force-norm").quadratic(thesis, "position", q, qd) is None


def test_inertia_force_norm_is_the_least_constraint_and_power_balance(thesis, thesis_regular):
    """On a manifold motion: tau^T M_a^-1 tau computed by hand, and tau . qd_a = d(KE+PE)/dt."""
    amp, freq, phase = np.array([0.05, 0.1, 0.08, 0.06]), np.array([1.0, 1.3, 0.7, 1.9]), 0.3
    motion = manifold_motion(thesis, thesis_regular, amp, freq, np.full(4, phase))
    for t in (0.2, 0.9):
        q, qd, qdd = motion(t)
        tau = thesis.actuator_forces(q, qd, qdd)
        w = thesis.velocity_map(q)
        mass_a = w.T @ thesis.mass_matrix(q) @ w
        value = OBJECTIVES.create("inertia-force-norm").value(thesis, "acceleration", q, qd, qdd)
        assert float(value) == pytest.approx(float(tau @ np.linalg.solve(mass_a, tau)), rel=1e-12)
        power = float(tau @ qd[thesis.active])
        assert power == pytest.approx(energy_rate(thesis, motion, t), rel=1e-6, abs=1e-6)


@pytest.mark.parametrize("metric", ["inertia", "identity"])
def test_null_space_projector(thesis, state, metric):
    q, _ = state
    null = null_space_projector(thesis, q, metric)
    jac = thesis.active_task_jacobian(q)
    np.testing.assert_allclose(jac @ null, 0.0, atol=1e-12)
    np.testing.assert_allclose(null @ null, null, atol=1e-12)
    assert np.linalg.matrix_rank(null, tol=1e-9) == 2  # redundancy 2
    if metric == "identity":
        np.testing.assert_allclose(null, null.T, atol=1e-12)
    else:
        w = thesis.velocity_map(q)
        m_null = w.T @ thesis.mass_matrix(q) @ w @ null
        np.testing.assert_allclose(m_null, m_null.T, atol=1e-10 * np.max(np.abs(m_null)))


def test_damping_keeps_the_constraints_and_dissipates_self_motion_power(thesis, state):
    q, qd = state
    problem = _problem(thesis, q, qd)
    u = np.linalg.lstsq(problem.A, problem.b, rcond=None)[0]
    damped, scale = damp_self_motion(thesis, q, qd, problem.lower, problem.upper, u, 5.0, "inertia")
    assert scale == 1.0
    np.testing.assert_allclose(problem.A @ damped, problem.b, atol=1e-10)
    assert np.linalg.norm(damped - u) > 1e-3
    # the actuator power of the damping term is -K_v |N qd_a|_{M_a}^2 <= 0
    extra_tau = thesis.actuator_forces(q, qd, damped) - thesis.actuator_forces(q, qd, u)
    qda = qd[thesis.active]
    w = thesis.velocity_map(q)
    mass_a = w.T @ thesis.mass_matrix(q) @ w
    nqd = null_space_projector(thesis, q, "inertia") @ qda
    assert float(extra_tau @ qda) == pytest.approx(-5.0 * float(nqd @ mass_a @ nqd), rel=1e-9)
    assert float(extra_tau @ qda) < 0


def test_damping_is_scaled_to_stay_inside_the_bounds(thesis, state):
    q, qd = state
    problem = _problem(thesis, q, qd)
    u = np.linalg.lstsq(problem.A, problem.b, rcond=None)[0]
    full, _ = damp_self_motion(thesis, q, qd, problem.lower, problem.upper, u, 5.0)
    delta = full - u
    # squeeze the bounds of the most-moved joint to half of the damping step
    j = int(np.argmax(np.abs(delta)))
    lower, upper = np.full(8, -np.inf), np.full(8, np.inf)
    if delta[j] > 0:
        upper[j] = u[j] + 0.5 * delta[j]
    else:
        lower[j] = u[j] + 0.5 * delta[j]
    damped, scale = damp_self_motion(thesis, q, qd, lower, upper, u, 5.0)
    assert scale == pytest.approx(0.5, rel=1e-12)
    np.testing.assert_allclose(damped, u + 0.5 * delta, rtol=1e-12)
    np.testing.assert_allclose(problem.A @ damped, problem.b, atol=1e-10)


def test_drive_limits_are_declared_and_bound_the_steps():
    plain = MANIPULATORS.create("thesis-planar-4dof")
    limited = MANIPULATORS.create("thesis-planar-4dof[drive_limits=true]")
    assert np.all(np.isinf(plain.rate_limit)) and np.all(np.isinf(plain.acceleration_limit))
    np.testing.assert_array_equal(limited.rate_limit[:4], [0.5, 0.5, 0.5, 0.5])
    np.testing.assert_array_equal(limited.acceleration_limit[:4], [1.0, 1.0, 1.0, 1.0])
    assert np.all(np.isinf(limited.rate_limit[4:]))  # passive joints
    arm = MANIPULATORS.create("planar-nr[drive_limits=true,rate_limit=2.0]")
    np.testing.assert_array_equal(arm.rate_limit, [2.0, 2.0, 2.0])
    np.testing.assert_array_equal(arm.acceleration_limit, [10.0, 10.0, 10.0])

    q = limited.initial_configuration()
    qd = np.array([0.49, -0.2, 0.0, 0.1, 0.3, 0.0, 0.0, 0.0])
    dt = 0.025
    lo, hi = acceleration_bounds(limited, q, qd, dt)
    plain_lo, plain_hi = acceleration_bounds(plain, q, qd, dt)
    assert np.all(lo >= plain_lo) and np.all(hi <= plain_hi)
    assert np.all(hi[:4] <= 1.0) and np.all(lo[:4] >= -1.0)
    # theta at 0.49 rad/s: the next rate may reach 0.5 but no more
    assert hi[0] == pytest.approx((0.5 - 0.49) / dt)
    # the next rates stay inside the limits at either end of the box
    for edge in (lo, hi):
        assert np.all(np.abs((qd + edge * dt)[:4]) <= 0.5 + 1e-12)
    vlo, vhi = rate_bounds(limited, q, dt)
    assert np.all(vhi[:4] <= 0.5) and np.all(vlo[:4] >= -0.5)


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_acceleration_bounds_keep_the_next_position_inside(thesis, integrator, rng):
    q = thesis.initial_configuration().copy()
    q[1] = thesis.upper[1] - 1e-3  # s1 near its upper limit
    qd = rng.normal(scale=0.2, size=8)
    dt = 0.025
    lo, hi = acceleration_bounds(thesis, q, qd, dt, integrator)
    limited = np.isfinite(thesis.lower)
    for edge, limit in ((lo, thesis.lower), (hi, thesis.upper)):
        qdd = np.where(np.isfinite(edge), edge, 0.0)
        if integrator == "explicit":  # q_{k+2} with qdd_{k+1} = 0 (7.113)-(7.120)
            nxt = q + 2 * qd * dt + qdd * dt**2
        elif integrator == "semi-implicit":
            nxt = q + (qd + qdd * dt) * dt
        else:
            nxt = q + qd * dt + 0.5 * qdd * dt**2
        np.testing.assert_allclose(nxt[limited], limit[limited], atol=1e-12)
    with pytest.raises(ValueError, match="integrator"):
        acceleration_bounds(thesis, q, qd, dt, "rk4")


class LeastSquares(Method):
    name = "test-accel-least-squares"
    levels = ("acceleration",)

    def step(self, problem):
        return StepResult(np.linalg.lstsq(problem.A, problem.b, rcond=None)[0], True, 1)


def _start(model, trajectory):
    q0 = model.assemble(model.initial_configuration(), target=trajectory.x[0]).q
    return q0, np.zeros(model.n_joints)


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_integrators_follow_their_formulas(thesis, integrator):
    arc = TRAJECTORIES.create("thesis-trajectory-1[steps=30,duration=1.0]").generate()
    q0, qd0 = _start(thesis, arc)
    res = LeastSquares(integrator=integrator).resolve(
        thesis, arc, "acceleration", OBJECTIVES.create("power"), q0, qd0
    )
    assert res.status == "ok"
    dt = arc.dt
    q, qd, qdd = res.q, res.qd, res.qdd
    np.testing.assert_allclose(qd[1:], qd[:-1] + qdd[:-1] * dt, atol=1e-14)
    expected = {
        "explicit": q[:-1] + qd[:-1] * dt,
        "semi-implicit": q[:-1] + qd[1:] * dt,
        "trapezoidal": q[:-1] + 0.5 * (qd[:-1] + qd[1:]) * dt,
    }[integrator]
    np.testing.assert_allclose(q[1:], expected, atol=1e-13)


def test_drift_removed_by_each_scheme(thesis):
    """Least-squares accelerations along a 200-step trajectory 1 (measured: open loop, the
    semi-implicit step halves the explicit drift; with feedback K = 10 the Euler schemes
    are alike and the trapezoidal step leaves a thirtieth of their task error)."""
    arc = TRAJECTORIES.create("thesis-trajectory-1[steps=200]").generate()
    q0, qd0 = _start(thesis, arc)
    error = {}
    for integrator in INTEGRATORS:
        for gain in (0.0, 10.0):
            res = LeastSquares(integrator=integrator, feedback_gain=gain).resolve(
                thesis, arc, "acceleration", OBJECTIVES.create("power"), q0, qd0
            )
            assert res.status == "ok"
            task = np.linalg.norm(thesis.task(res.q) - arc.x, axis=1)
            error[integrator, gain] = float(np.max(task))
    assert error["semi-implicit", 0.0] < 0.6 * error["explicit", 0.0]
    assert error["explicit", 10.0] < 0.1 * error["explicit", 0.0]
    assert error["trapezoidal", 10.0] < 0.1 * error["explicit", 10.0]
    assert error["trapezoidal", 10.0] < 0.1 * error["semi-implicit", 10.0]


def test_bad_acceleration_options_are_errors(thesis):
    arc = TRAJECTORIES.create("thesis-trajectory-1[steps=5]").generate()
    q0, qd0 = _start(thesis, arc)
    for params, text in [
        ({"integrator": "rk4"}, "integrator"),
        ({"null_damping": -1.0}, "null_damping"),
        ({"null_metric": "euclid"}, "null_metric"),
    ]:
        # refused by the framework's parameter domains when the method is created
        with pytest.raises(ConfigError, match=f"parameter {text} must be"):
            LeastSquares(**params)
    res = LeastSquares().resolve(thesis, arc, "acceleration", OBJECTIVES.create("power"), q0, qd0)
    assert res.status != "error"
    assert "integrator" in LeastSquares.parameters
    assert "integrator" not in METHODS.get("qp-velocity").parameters


def test_qp_force_is_the_reference_and_matches_a_general_solver(thesis, state):
    from scipy.optimize import minimize

    assert reference_for("acceleration", "force-norm", thesis).name == "qp-force"
    assert reference_for("acceleration", "inertia-force-norm", thesis).name == "qp-force"
    q, qd = state
    for name in ("force-norm", "inertia-force-norm"):
        problem = _problem(thesis, q, qd, objective=name)
        solver = METHODS.create("qp-force")
        solver.prepare(thesis)
        free = solver.step(problem)
        assert free.converged and "KKT-certified" in free.message
        # a bound that cuts the free optimum becomes active
        j = int(np.argmax(np.abs(free.solution[:4])))
        problem.lower, problem.upper = problem.lower.copy(), problem.upper.copy()
        if free.solution[j] > 0:
            problem.upper[j] = 0.5 * free.solution[j]
        else:
            problem.lower[j] = 0.5 * free.solution[j]
        out = solver.step(problem)
        assert out.converged and "KKT-certified" in out.message
        np.testing.assert_allclose(problem.A @ out.solution, problem.b, atol=1e-9)
        assert np.all(out.solution >= problem.lower - 1e-12)
        assert np.all(out.solution <= problem.upper + 1e-12)
        ref = minimize(
            lambda u, p=problem: float(p.cost(u)),
            out.solution + 0.01,
            jac=lambda u, p=problem: p.cost_gradient(u),
            constraints=[{"type": "eq", "fun": lambda u, p=problem: p.A @ u - p.b}],
            bounds=list(zip(problem.lower, problem.upper, strict=True)),
            method="SLSQP",
            options={"ftol": 1e-14, "maxiter": 500},
        )
        best = float(problem.cost(out.solution))
        assert best <= float(ref.fun) + 1e-8 * max(1.0, abs(best))
    power = _problem(thesis, q, qd, objective="power")
    assert not solver.step(power).converged  # linear: the LP's business


def _run(method, manipulator, objective, trajectory):
    scenario = Scenario(manipulator, trajectory, "acceleration", objective, method, 0, 600.0)
    steps, summary = run_scenario(scenario)
    model = MANIPULATORS.create(manipulator)
    rates = np.stack([steps[f"qd_{model.joint_names[i]}"] for i in model.active], axis=1)
    summary["graded_steps"] = int(np.sum(np.isfinite(steps["reference_value"])))
    return summary, float(np.max(np.linalg.norm(rates, axis=1)))


def test_hollerbach_suh_instability_and_its_fixes_on_the_planar_3r():
    """Horizontal 3R arm, three turns of a circle: the local torque norm blows the rates up;
    inverse-inertia weighting and null-space damping keep them bounded."""
    arm, path = "planar-nr[g=0.0]", "circle[sweep=18.85,duration=20.0,steps=800]"
    plain = "qp-force[feedback_gain=10.0,integrator=trapezoidal]"
    torque, torque_peak = _run(plain, arm, "force-norm", path)
    # the rates blow up and the task error passes 0.1 m; whether the run then leaves the path
    # by the 1 m that stops it as diverged depends on rounding (README, the BLAS kernel)
    assert torque_peak > 20.0 and torque["max_task_error"] > 0.1
    weighted, weighted_peak = _run(plain, arm, "inertia-force-norm", path)
    damped, damped_peak = _run(
        "qp-force[feedback_gain=10.0,integrator=trapezoidal,null_damping=10.0]",
        arm,
        "force-norm",
        path,
    )
    for summary, peak in ((weighted, weighted_peak), (damped, damped_peak)):
        assert summary["status"] == "ok" and summary["steps_done"] == 800
        assert peak < 0.2 * torque_peak
    assert weighted["max_gap"] <= 1e-9  # the exact optimum of its own criterion
    assert damped["max_gap"] > 1e-3  # damping costs torque: the grading shows it


GOAL = [
    ("thesis-planar-4dof[drive_limits=true]", "power", "lp-acceleration"),
    ("thesis-planar-4dof[drive_limits=true]", "force-norm", "qp-force"),
    ("thesis-planar-4dof", "inertia-force-norm", "qp-force"),
]


@pytest.mark.parametrize(("manipulator", "objective", "method"), GOAL)
def test_every_acceleration_objective_has_a_scheme_that_stays_on_the_manifold(
    manipulator, objective, method
):
    options = "feedback_gain=10.0,project=true,integrator=trapezoidal"
    if method == "qp-force":
        options += ",null_damping=20.0"
    summary, _ = _run(f"{method}[{options}]", manipulator, objective, "thesis-trajectory-1")
    assert summary["status"] == "ok" and summary["steps_done"] == 400
    assert summary["max_task_error"] <= 1e-4
    assert summary["max_loop_residual"] <= 1e-8
    assert summary["reference"] and summary["graded_steps"] == 400  # at every visited state
    if method == "lp-acceleration":  # the exact optimum of the drive-limited LP
        assert summary["max_gap"] <= 1e-9
    else:  # the damped torque: within a factor of about 2.5 of the exact undamped optimum
        assert summary["median_gap"] <= 1.0


def test_projection_keeps_the_joint_limits(thesis_closed):
    from rrbench.method import project_onto_loops

    # a model whose s1 limit lies just below the closed configuration's s1
    limit = float(thesis_closed[1]) - 1e-5
    model = MANIPULATORS.create(f"thesis-planar-4dof[s1_max={limit!r}]")
    q = thesis_closed.copy()
    q[1] = limit  # on its limit, the loops opened by 1e-5
    plain = model.assemble(q).q
    assert plain[1] > model.upper[1] + 1e-7  # the bare projection pushes s1 outside
    projected = project_onto_loops(model, q)
    assert projected[1] == model.upper[1]
    assert np.all(projected >= model.lower) and np.all(projected <= model.upper)
    assert np.max(np.abs(model.loop_closure(projected))) < 1e-11


def test_active_set_enumeration_matches_clarabel(rng):
    """Random strictly convex QPs on the null space of A with tight boxes (several bounds
    active): the enumerated KKT point is Clarabel's optimum."""
    from rrbench.methods._convex import BoxQP, mass_factor, solve_box_qp, solved

    n, rows = 8, 5
    qp = BoxQP(n, rows, quadratic=True, linear=True)
    hits = 0
    for _ in range(20):
        a = rng.normal(size=(rows, n))
        b_mat = rng.normal(size=(4, n))
        hessian = 2 * b_mat.T @ b_mat  # rank 4 < n, PD on null(A) (dimension 3) generically
        linear = rng.normal(scale=3.0, size=n)
        b = rng.normal(size=rows)
        lower, upper = np.full(n, -0.5), np.full(n, 0.5)
        exact = solve_box_qp(hessian, linear, a, b, lower, upper)
        found = exact.u if exact.certified else None
        answer = qp.solve(a, b, lower, upper, R=mass_factor(hessian), c=linear)
        if not solved(answer.status):
            assert found is None  # infeasible box
            continue
        hits += 1
        assert found is not None
        np.testing.assert_allclose(found, answer.u, atol=1e-6)
        value = 0.5 * found @ hessian @ found + linear @ found
        ref = 0.5 * answer.u @ hessian @ answer.u + linear @ answer.u
        assert value <= ref + 1e-9 * max(1.0, abs(ref))
    assert hits >= 5


def test_drive_limit_parameters_are_checked():
    from rrbench.errors import ConfigError

    for name in (
        "thesis-planar-4dof[rate_s=0.0]",
        "thesis-planar-4dof[accel_theta=-1.0]",
        "planar-nr[accel_limit=0.0]",
    ):
        with pytest.raises(ConfigError):
            MANIPULATORS.create(name)


def test_damping_applies_to_any_method(thesis):
    """The loop adds -K_v W N qd_a to whatever the method answered (here least squares)."""
    arc = TRAJECTORIES.create("thesis-trajectory-1[steps=40,duration=1.0]").generate()
    q0, qd0 = _start(thesis, arc)
    power = OBJECTIVES.create("power")
    res = LeastSquares(null_damping=5.0).resolve(thesis, arc, "acceleration", power, q0, qd0)
    assert res.status == "ok"
    moved = 0.0
    for k in range(arc.n_steps):
        q, qd = res.q[k], res.qd[k]
        p = build_step(thesis, "acceleration", power, arc.sample(k), State(q, qd), np.zeros(8))
        plain = np.linalg.lstsq(p.A, p.b, rcond=None)[0]
        null = null_space_projector(thesis, q, "inertia")
        expected = plain - 5.0 * thesis.velocity_map(q) @ (null @ qd[thesis.active])
        np.testing.assert_allclose(res.qdd[k], expected, rtol=1e-9, atol=1e-12)
        moved = max(moved, float(np.max(np.abs(res.qdd[k] - plain))))
    assert moved > 1e-4
