"""levenberg-marquardt: SE(3) error, convergence within the limits, self-motion descent, grading.

Small sizes: a handful of random reachable Panda poses (targets = forward kinematics of joint
samples uniform within the limits, seed = mid-range), as in the IK benchmark protocol.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from rrbench.errors import ConfigError
from rrbench.manipulator import MANIPULATORS, Manipulator
from rrbench.method import METHODS
from rrbench.methods.levenberg_marquardt import LevenbergMarquardt, Residual
from rrbench.objectives import OBJECTIVES
from rrbench.problem import State, build_step
from rrbench.run.config import Scenario
from rrbench.run.reference import BELOW_REFERENCE_TOL, GAP_TARGETS
from rrbench.run.scenario import run_scenario
from rrbench.testing import check_method
from rrbench.trajectory import TaskSample


def _panda(task: str = "pose") -> Manipulator:
    return MANIPULATORS.create(f"panda-7dof[task={task}]")


def _problem(
    model: Manipulator, target: np.ndarray, seed: np.ndarray, objective: str = "joint-limit"
):
    n = model.n_joints
    return build_step(
        model,
        "position",
        OBJECTIVES.create(objective),
        TaskSample(0, 0.0, 0.01, target, np.zeros_like(target), np.zeros_like(target)),
        State(seed, np.zeros(n)),
        seed.copy(),
    )


def _rotation_angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle of a^T b [rad]: atan2(|vee(r - r^T)| / 2, (tr r - 1) / 2), accurate near 0."""
    r = a.T @ b
    vee = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return float(np.arctan2(0.5 * np.linalg.norm(vee), 0.5 * (np.trace(r) - 1.0)))


def _kkt_residual(model: Manipulator, objective, q: np.ndarray) -> tuple[float, float]:
    """(||g - J^T lambda - mu||_2 minimised over the KKT multipliers, its bound) at q.

    Independent of the method's code: J = [f_q; g_q] from the model, the joints within 1e-9
    of a limit on it, and the multipliers by bounded least squares (scipy's lsq_linear), mu_i
    >= 0 at a lower limit and <= 0 at an upper one, each sign relaxed by the method's tolerance
    eps = optimality max(1, ||g||_inf). The method's own multipliers are among those, with
    ||r||_inf <= eps, so the minimum is at most sqrt(n) eps: the bound returned.
    """
    n = model.n_joints
    grad = objective.gradient(model, "position", q, 0 * q, q)
    jac = model.task_jacobian(q)
    if model.n_loops:
        jac = np.concatenate([jac, model.loop_closure_jacobian(q)], axis=0)
    eps = LevenbergMarquardt.parameters["optimality"].default * max(1.0, float(np.abs(grad).max()))
    at_lower, at_upper = q <= model.lower + 1e-9, q >= model.upper - 1e-9
    rows = np.concatenate([jac, np.eye(n)[at_lower | at_upper]], axis=0)
    m = jac.shape[0]
    low = np.full(rows.shape[0], -np.inf)
    high = np.full(rows.shape[0], np.inf)
    low[m:] = np.where(at_lower, -eps, -np.inf)[at_lower | at_upper]
    high[m:] = np.where(at_upper, eps, np.inf)[at_lower | at_upper]
    fit = lsq_linear(rows.T, grad, bounds=(low, high), method="bvls", tol=1e-14)
    return float(np.linalg.norm(rows.T @ fit.x - grad)), float(np.sqrt(n) * eps)


def test_panda_pose_transform_and_geometric_jacobian():
    model = _panda()
    rng = np.random.default_rng(1)
    q = rng.uniform(model.lower, model.upper, size=(4, 7))
    frame = model.frame_transform(q)
    rot = frame[..., :3, :3]
    np.testing.assert_allclose(
        rot @ np.swapaxes(rot, -1, -2), np.broadcast_to(np.eye(3), rot.shape), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-12)
    np.testing.assert_allclose(frame[..., :3, 3], model.task(q)[..., :3], atol=1e-15)
    # the initial configuration's flange frame is R_ref = Rot_x(pi)
    np.testing.assert_allclose(
        model.frame_transform(model.initial_configuration())[:3, :3],
        np.diag([1.0, -1.0, -1.0]),
        atol=1e-12,
    )
    jac = model.frame_jacobian(q)
    # the analytic Euler-rate map equals the base class's finite-difference default
    np.testing.assert_allclose(jac, Manipulator.frame_jacobian(model, q), atol=1e-8)
    # and the angular rows are the angular velocity: vee(dR/dq_j R^T), by central differences
    h = 1e-6
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = h
        spin = (model.frame_transform(q + dq) - model.frame_transform(q - dq))[..., :3, :3] / (
            2 * h
        )
        spin = spin @ np.swapaxes(rot, -1, -2)
        omega = np.stack([spin[..., 2, 1], spin[..., 0, 2], spin[..., 1, 0]], axis=-1)
        np.testing.assert_allclose(jac[..., 3:, j], omega, atol=1e-8)
    # the position task names no orientation, but its flange is the same frame
    position = _panda("position")
    with pytest.raises(ValueError):
        position.task_transform(np.zeros(6))
    np.testing.assert_allclose(position.frame_transform(q), frame, atol=1e-9)


def test_residual_is_the_se3_error_and_vanishes_at_the_target():
    model = _panda()
    rng = np.random.default_rng(2)
    q_goal = rng.uniform(model.lower, model.upper)
    target = model.task(q_goal)
    residual = Residual(model, target)
    assert residual.pose
    np.testing.assert_allclose(residual.error(q_goal), 0.0, atol=1e-12)
    q = q_goal + 0.05
    e = residual.error(q)
    frame = model.frame_transform(q)
    goal = model.frame_transform(q_goal)
    np.testing.assert_allclose(e[:3], goal[:3, 3] - frame[:3, 3], atol=1e-14)
    # its rotation part has the length of the rotation angle of R_target^T R
    assert abs(np.linalg.norm(e[3:]) - _rotation_angle(goal[:3, :3], frame[:3, :3])) < 1e-10
    # a batch gives the rows of single evaluations
    both = residual.error(np.stack([q, q_goal]))
    np.testing.assert_allclose(both[0], e, atol=1e-14)


def test_one_configuration_is_the_batch_formula_at_every_angle():
    """The float-arithmetic error of one configuration (the search's) equals the batch's
    (rrbench.lie.rotation_log), at relative rotations from 0 to pi."""
    model = _panda()
    rng = np.random.default_rng(8)
    q = rng.uniform(model.lower, model.upper, size=(300, model.n_joints))
    residual = Residual(model, model.task(q[0]))
    batch = residual.error(q)
    angles = np.linalg.norm(batch[:, 3:], axis=-1)
    assert angles.max() > 3.0  # the near-pi branch is exercised
    for row, expected in zip(q, batch, strict=True):
        np.testing.assert_allclose(residual.error(row), expected, rtol=0, atol=1e-9)


@pytest.mark.parametrize("task", ["pose", "position"])
def test_converges_on_random_reachable_targets_within_limits(task):
    model = _panda(task)
    rng = np.random.default_rng(3)
    goals = rng.uniform(model.lower, model.upper, size=(6, 7))
    seed = 0.5 * (model.lower + model.upper)
    method = LevenbergMarquardt(refine=0, timeout=5.0, max_searches=40)
    method.rng = np.random.default_rng(0)
    for goal in goals:
        target = model.task(goal)
        out = method.step(_problem(model, target, seed))
        assert out.converged, out.message
        q = out.solution
        assert np.all(q >= model.lower) and np.all(q <= model.upper)
        frame, want = model.task(q), target
        assert np.linalg.norm(frame[:3] - want[:3]) <= 1e-9
        if task == "pose":
            angle = _rotation_angle(
                model.frame_transform(q)[:3, :3], model.task_transform(target)[:3, :3]
            )
            assert angle <= 1e-9


def test_self_motion_descent_lowers_the_objective_and_stays_on_the_target():
    model = _panda("position")
    rng = np.random.default_rng(4)
    goal = rng.uniform(model.lower, model.upper)
    target = model.task(goal)
    seed = 0.5 * (model.lower + model.upper)
    plain = LevenbergMarquardt(refine=0, timeout=5.0)
    refined = LevenbergMarquardt(refine=200, timeout=5.0)
    plain.rng = np.random.default_rng(0)
    refined.rng = np.random.default_rng(0)
    first = plain.step(_problem(model, target, seed))
    problem = _problem(model, target, seed)
    better = refined.step(problem)
    assert first.converged and better.converged
    objective = OBJECTIVES.create("joint-limit")
    phi = lambda q: float(objective.value(model, "position", seed, 0 * seed, q))  # noqa: E731
    assert phi(better.solution) < phi(first.solution) - 1e-3
    assert np.linalg.norm(model.task(better.solution) - target) <= 1e-9
    assert np.all(better.solution >= model.lower) and np.all(better.solution <= model.upper)
    # converged means its KKT test held: checked here independently of its code
    assert "KKT test held" in better.message
    residual, bound = _kkt_residual(model, objective, better.solution)
    assert residual <= bound, (residual, bound)
    # and the first solution, with no descent, is not such a point (the test can fail)
    assert _kkt_residual(model, objective, first.solution)[0] > bound


def test_an_unreachable_target_is_an_unconverged_step_inside_the_limits():
    model = _panda("position")
    seed = 0.5 * (model.lower + model.upper)
    method = LevenbergMarquardt(timeout=0.05, max_searches=3)
    method.rng = np.random.default_rng(0)
    out = method.step(_problem(model, np.array([3.0, 0.0, 0.5]), seed))
    assert not out.converged and "no solution" in out.message
    assert np.all(out.solution >= model.lower) and np.all(out.solution <= model.upper)


def test_graded_by_the_framework_along_a_trajectory():
    pytest.importorskip("pinocchio", reason="panda-7dof's dynamics need the robots extra")
    scenario = Scenario(
        "panda-7dof[task=pose]",
        "line[dx=0.1,dy=0.05,steps=8,duration=1.0]",
        "position",
        "joint-limit",
        "levenberg-marquardt",
        0,
    )
    steps, summary = run_scenario(scenario)
    assert summary["status"] == "ok", summary["reason"]
    assert summary["max_task_error"] <= 1e-6
    assert summary["limit_violations"] == 0


def test_closed_chain_and_conformance_kit():
    # thesis-planar-4dof (the kit's model) has loop closures: they are part of the residual
    check_method(LevenbergMarquardt)
    model = MANIPULATORS.create("thesis-planar-4dof")
    q0 = model.initial_configuration()
    target = model.task(q0) + np.array([0.05, -0.05])
    method = LevenbergMarquardt(timeout=5.0)
    method.rng = np.random.default_rng(0)
    out = method.step(_problem(model, target, q0, objective="potential"))
    assert out.converged, out.message
    assert np.abs(model.loop_closure(out.solution)).max() <= 1e-9
    assert np.linalg.norm(model.task(out.solution) - target) <= 1e-9


@pytest.mark.parametrize(
    "spec",
    [
        "levenberg-marquardt[tolerance=0.0]",
        "levenberg-marquardt[timeout=-1.0]",
        "levenberg-marquardt[timeout=inf]",
        "levenberg-marquardt[max_searches=0]",
        "levenberg-marquardt[batch=0]",
        "levenberg-marquardt[refine=-1]",
        "levenberg-marquardt[damping=-1.0]",
        "levenberg-marquardt[max_step=nan]",
    ],
)
def test_bad_parameters_are_refused(spec):
    with pytest.raises(ConfigError):
        METHODS.create(spec)


def test_lockstep_batches_solve_like_single_searches():
    model = _panda()
    rng = np.random.default_rng(5)
    target = model.task(rng.uniform(model.lower, model.upper))
    seed = 0.5 * (model.lower + model.upper)
    method = LevenbergMarquardt(refine=0, batch=4, timeout=5.0, max_searches=41)
    method.rng = np.random.default_rng(0)
    out = method.step(_problem(model, target, seed))
    assert out.converged, out.message
    residual = Residual(model, target)
    starts = np.stack([seed, seed])
    rows, ok, _ = method._search(residual, starts, deadline=np.inf)
    single, single_ok, _ = method._search_one(residual, seed, deadline=np.inf)
    assert ok[0] == single_ok
    np.testing.assert_allclose(rows[0], single, atol=1e-12)


def test_self_motion_descent_reaches_the_certified_optimum_on_the_thesis_model():
    # The potential-energy optimum of the thesis model has s1 on its limit (README): the
    # descent holds it there (the active set) until its KKT test holds, at every step.
    scenario = Scenario(
        "thesis-planar-4dof",
        "thesis-trajectory-1[steps=8]",
        "position",
        "potential",
        "levenberg-marquardt[refine=300]",
        0,
    )
    steps, summary = run_scenario(scenario)
    # the framework's verdict: every step converged (= its KKT test held) and feasible
    assert summary["status"] == "ok", summary["reason"]
    assert summary["reference"]
    model = MANIPULATORS.create("thesis-planar-4dof")
    objective = OBJECTIVES.create("potential")
    names = [f"q_{joint.name}" for joint in model.joints]
    for k in range(len(steps["step"])):
        q = np.array([steps[name][k] for name in names])
        residual, bound = _kkt_residual(model, objective, q)
        assert residual <= bound, (k, residual, bound)
        assert q[names.index("q_s1")] >= model.upper[names.index("q_s1")] - 1e-9
        # the scales the gap bound below uses
        assert np.abs(objective.gradient(model, "position", q, 0 * q, q)).max() < 300
        assert steps["objective_value"][k] > 700
    # Graded against the certified reference: never below it (that would be a failed
    # certificate), and within the framework's tightest gap target. A KKT point to eps =
    # 1e-6 max(1, ||g||_inf) lies, near a minimum of reduced curvature c, at most
    # ||r||^2 / (2 c) <= (sqrt(n) eps)^2 / (2 c) above it: with ||g||_inf < 300 J per rad
    # or m and phi > 700 J here (asserted above), below 1e-6 relative for any c above
    # 5e-4 J per rad^2; the rest of the gap is this answer's and the reference's offsets
    # from the manifold (<= 1e-9 m), worth ||lambda|| 1e-9, also far below.
    gap = np.asarray(steps["optimality_gap"])
    assert np.all(gap >= -BELOW_REFERENCE_TOL), gap
    assert np.all(gap <= GAP_TARGETS[0]), gap
    assert summary[f"gap_within_{GAP_TARGETS[0]:g}"] == 1.0


def test_the_float_clip_and_the_spd_solve():
    from rrbench.methods.levenberg_marquardt import _clip, _solve_spd

    q, on_limit = _clip([-2.0, 0.5, 3.0], [-1.0, 0.0, -math.inf], [1.0, 1.0, math.inf])
    np.testing.assert_array_equal(q, [-1.0, 0.5, 3.0])
    assert on_limit
    assert not _clip([0.5], [0.0], [1.0])[1]
    rng = np.random.default_rng(0)
    jac = rng.normal(size=(6, 7))
    normal = jac.T @ jac + 1e-3 * np.eye(7)
    rhs = rng.normal(size=7)
    np.testing.assert_allclose(normal @ _solve_spd(normal.copy(), rhs), rhs, atol=1e-9)
