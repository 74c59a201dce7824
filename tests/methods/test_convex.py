"""The exact convex machinery of methods/_convex.py: the numpy active-set solve, its KKT
certificate, the empty box, and agreement with cvxpy + Clarabel (the independent check)."""

from __future__ import annotations

import numpy as np
import pytest

from rrbench.manipulator import MANIPULATORS
from rrbench.method import METHODS, Method
from rrbench.methods._convex import (
    BoxQP,
    active_set_polish,
    kkt_residuals,
    mass_factor,
    solve_box_qp,
    solved,
)
from rrbench.objectives import OBJECTIVES
from rrbench.problem import State, build_step
from rrbench.run.scenario import start_state
from rrbench.trajectory import TRAJECTORIES

SHORT = "thesis-trajectory-1[sweep=-0.2,duration=1.0,steps=20]"
#: Fast enough that the rate limits of drive_limits=true bind at the velocity level.
FAST = "thesis-trajectory-1[sweep=-0.5,duration=0.5,steps=20]"


def test_the_two_variable_empty_box_is_never_certified():
    """H = I2, A = [1 1], b = 0, lower = (1, -inf), upper = (0, inf): no point satisfies
    both bounds of joint 0, and (1, -1), on its lower bound, is no certificate."""
    hessian, linear = np.eye(2), np.zeros(2)
    a, b = np.array([[1.0, 1.0]]), np.zeros(1)
    lower, upper = np.array([1.0, -np.inf]), np.array([0.0, np.inf])
    for start in (np.array([1.0, -1.0]), np.zeros(2)):
        polished = active_set_polish(hessian, linear, a, b, lower, upper, start)
        assert not polished.certified and "empty box" in polished.note
    exact = solve_box_qp(hessian, linear, a, b, lower, upper)
    assert not exact.certified and "empty box" in exact.note
    assert np.all(np.isnan(exact.u))
    # the residuals of the old answer show it: the upper bound of joint 0 is broken by 1
    residuals, _ = kkt_residuals(
        hessian, linear, a, b, lower, upper, np.array([1.0, -1.0]), ((0, "lower"),)
    )
    assert residuals.primal == pytest.approx(1.0) and not residuals.certifies()
    # with a box (upper 2), the same problem is certified at (1, -1)
    upper[0] = 2.0
    exact = solve_box_qp(hessian, linear, a, b, lower, upper)
    assert exact.certified and exact.active == ((0, "lower"),)
    np.testing.assert_allclose(exact.u, [1.0, -1.0], atol=1e-15)
    assert exact.residuals.certifies()


def _random_problem(rng, n, rows, kind):
    a = rng.normal(size=(rows, n))
    b = a @ rng.uniform(-0.4, 0.4, size=n) if rng.random() < 0.8 else rng.normal(size=rows)
    lower, upper = np.full(n, -0.5), np.full(n, 0.5)
    lower[rng.random(n) < 0.2] = -np.inf
    upper[rng.random(n) < 0.2] = np.inf
    linear = rng.normal(scale=3.0, size=n)
    if kind == "lp":
        return np.zeros((n, n)), linear, a, b, lower, upper
    factor = rng.normal(size=(n if kind == "pd" else n - rows + 1, n))
    return factor.T @ factor, linear, a, b, lower, upper


@pytest.mark.parametrize("kind", ["pd", "semidefinite", "lp"])
def test_active_set_solve_is_clarabels_optimum_on_random_problems(rng, kind):
    """Positive definite H, H singular but definite on null(A) (the force norms), and LPs,
    with tight boxes: a certified point is Clarabel's optimum (value within 1e-8), and
    the active-set solve certifies every problem Clarabel solves to optimality."""
    n, rows = 8, 5
    qp = BoxQP(n, rows, quadratic=kind != "lp", linear=True)
    solved_count = 0
    for _ in range(40):
        hessian, linear, a, b, lower, upper = _random_problem(rng, n, rows, kind)
        exact = solve_box_qp(hessian, linear, a, b, lower, upper)
        root = None if kind == "lp" else mass_factor(hessian)
        answer = qp.solve(a, b, lower, upper, R=root, c=linear)
        if answer.status != "optimal":
            assert not exact.certified or solved(answer.status), (answer.status, exact.note)
            continue
        solved_count += 1
        assert exact.certified, exact.note
        assert exact.residuals.certifies()
        value = 0.5 * exact.u @ hessian @ exact.u + linear @ exact.u
        ref = 0.5 * answer.u @ hessian @ answer.u + linear @ answer.u
        assert value <= ref + 1e-8 * max(1.0, abs(ref))
        assert value >= ref - 1e-6 * max(1.0, abs(ref))  # Clarabel's point is feasible to 1e-10
        if kind != "lp":  # a unique optimum
            np.testing.assert_allclose(exact.u, answer.u, atol=1e-6)
    assert solved_count >= 10


def test_kkt_residuals_reject_what_is_not_an_optimum(rng):
    hessian, linear, a, b, lower, upper = _random_problem(rng, 6, 3, "pd")
    lower[:], upper[:] = -0.3, 0.3
    exact = solve_box_qp(hessian, linear, a, b, lower, upper)
    assert exact.certified and exact.active
    # a point moved along the null space of A: feasible, not stationary
    null = np.linalg.svd(a)[2][-1]
    moved = exact.u + 1e-4 * null
    residuals, _ = kkt_residuals(hessian, linear, a, b, lower, upper, moved, exact.active)
    assert not residuals.certifies()
    # the optimum with one active bound's side flipped: a wrong-signed multiplier or infeasible
    (j, side), *rest = exact.active
    flipped = ((j, "upper" if side == "lower" else "lower"), *rest)
    residuals, _ = kkt_residuals(hessian, linear, a, b, lower, upper, exact.u, flipped)
    assert not residuals.certifies()


def _states(method: str, manipulator: str, level: str, objective: str):
    """The states a run of ``method`` visits along FAST (velocity) or SHORT, and the step
    problems there."""
    model = MANIPULATORS.create(manipulator)
    trajectory = TRAJECTORIES.create(FAST if level == "velocity" else SHORT).generate_for(model)
    goal = OBJECTIVES.create(objective)
    q0, qd0 = start_state(model, level, trajectory, goal)
    runner = METHODS.create(method)
    res = Method.resolve(runner, model, trajectory, level, goal, q0, qd0)
    assert res.steps_done == trajectory.n_steps, res.reason
    params = runner.params
    problems = []
    for k in range(res.steps_done):
        problems.append(
            build_step(
                model,
                level,
                goal,
                trajectory.sample(k),
                State(res.q[k], res.qd[k]),
                np.zeros(model.n_joints),
                feedback_gain=float(params.get("feedback_gain", 0.0)),
                integrator=str(params.get("integrator", "explicit")),
            )
        )
    return model, problems


@pytest.mark.parametrize(
    ("method", "manipulator", "level", "objective"),
    [
        ("qp-velocity", "thesis-planar-4dof[drive_limits=true]", "velocity", "kinetic"),
        (
            "lp-acceleration[feedback_gain=10.0,project=true,integrator=trapezoidal]",
            "thesis-planar-4dof[drive_limits=true]",
            "acceleration",
            "power",
        ),
        (
            "qp-force[feedback_gain=10.0,project=true,integrator=trapezoidal,null_damping=20.0]",
            "thesis-planar-4dof[drive_limits=true]",
            "acceleration",
            "force-norm",
        ),
        ("qp-acceleration", "thesis-planar-4dof", "acceleration", "power"),
    ],
)
def test_real_steps_agree_with_clarabel(method, manipulator, level, objective):
    """Along a piece of thesis-trajectory-1 (drive limits: bounds active at the optimum),
    the active-set answer of each step is certified and is Clarabel's (polished) one."""
    model, problems = _states(method, manipulator, level, objective)
    base = method.split("[")[0]
    exact = METHODS.create(method)
    exact.prepare(model)
    check = METHODS.create(f"{base}[solver=clarabel]")
    check.prepare(model)
    active_steps = solved_steps = 0
    for problem in problems:
        mine, theirs = exact.step(problem), check.step(problem)
        if not theirs.converged:  # infeasible (too fast for the drive limits): both say so
            assert not mine.converged and "infeasible" in theirs.message, theirs.message
            continue
        solved_steps += 1
        assert mine.converged, mine.message
        assert "KKT-certified" in mine.message and "fallback" not in mine.message, mine.message
        value = float(problem.cost(mine.solution))
        ref = float(problem.cost(theirs.solution))
        assert value <= ref + 1e-8 * max(1.0, abs(ref))
        if base != "lp-acceleration":  # unique optima
            np.testing.assert_allclose(mine.solution, theirs.solution, rtol=1e-6, atol=1e-8)
        active_steps += "no bound active" not in mine.message
    assert solved_steps >= len(problems) // 2
    if "drive_limits" in manipulator:
        assert active_steps > 0  # the box mattered somewhere


def test_an_empty_step_box_is_infeasible_for_the_exact_references():
    """s1 0.01 m below its stroke limit at its rate limit: the acceleration box is empty;
    qp-force and lp-acceleration say so, and certify nothing."""
    model = MANIPULATORS.create("thesis-planar-4dof[drive_limits=true]")
    trajectory = TRAJECTORIES.create(SHORT).generate_for(model)
    q0, _ = start_state(model, "acceleration", trajectory)
    s1 = model.joint_names.index("s1")
    q = q0.copy()
    q[s1] = model.upper[s1] - 0.01
    qd = np.zeros(model.n_joints)
    qd[s1] = 0.5
    for method, objective in (("qp-force", "force-norm"), ("lp-acceleration", "power")):
        problem = build_step(
            model,
            "acceleration",
            OBJECTIVES.create(objective),
            trajectory.sample(0),
            State(q, qd),
            np.zeros(model.n_joints),
        )
        assert problem.lower[s1] > problem.upper[s1]
        solver = METHODS.create(method)
        solver.prepare(model)
        out = solver.step(problem)
        assert not out.converged
        assert "box is empty (s1" in out.message and "certified" not in out.message
