"""levenberg-marquardt: SE(3) error, convergence within the limits, self-motion descent, grading.

Small sizes: a handful of random reachable Panda poses (targets = forward kinematics of joint
samples uniform within the limits, seed = mid-range), as in the IK benchmark protocol.
"""

from __future__ import annotations

import numpy as np
import pytest

from bench.errors import ConfigError
from bench.manipulator import MANIPULATORS, Manipulator
from bench.method import METHODS
from bench.objectives import OBJECTIVES
from bench.problem import State, build_step
from bench.run.config import Scenario
from bench.run.scenario import run_scenario
from bench.testing import check_method
from bench.trajectory import TaskSample
from methods.levenberg_marquardt import LevenbergMarquardt, Residual, rotation_log


def _exp(w: np.ndarray) -> np.ndarray:
    """Rodrigues: exp([w]x), shape (..., 3, 3) (independent of the code under test)."""
    w = np.asarray(w, dtype=float)
    theta = np.linalg.norm(w, axis=-1)[..., None, None]
    k = np.zeros(w.shape[:-1] + (3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    k = k - np.swapaxes(k, -1, -2)
    with np.errstate(invalid="ignore", divide="ignore"):
        a = np.where(theta > 0, np.sin(theta) / theta, 1.0)
        b = np.where(theta > 0, (1 - np.cos(theta)) / theta**2, 0.5)
    return np.eye(3) + a * k + b * (k @ k)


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


def test_rotation_log_inverts_rodrigues_up_to_pi():
    rng = np.random.default_rng(0)
    axes = rng.normal(size=(500, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    angles = np.concatenate(
        [rng.uniform(0, np.pi, 494), [0.0, 1e-7, 3.0, np.pi - 1e-4, np.pi - 1e-8, np.pi - 1e-12]]
    )
    w = axes * angles[:, None]
    got = rotation_log(_exp(w))
    # exact inverse below pi; at pi - eps the sign is still determined (to ~sqrt(eps))
    assert np.abs(got[:-2] - w[:-2]).max() < 1e-8
    assert np.abs(np.abs(got[-2:]) - np.abs(w[-2:])).max() < 1e-5
    np.testing.assert_allclose(np.linalg.norm(got, axis=-1), angles, atol=1e-7)
    np.testing.assert_allclose(_exp(got), _exp(w), atol=1e-7)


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
    # at the end, the objective's gradient has no component along the self-motion
    # (or the descent stopped at a limit)
    jac = model.task_jacobian(better.solution)
    grad = objective.gradient(model, "position", seed, 0 * seed, better.solution)
    free = (better.solution > model.lower + 1e-6) & (better.solution < model.upper - 1e-6)
    projected = grad - np.linalg.pinv(jac) @ (jac @ grad)
    assert "stationary" in better.message or not free.all() or np.abs(projected).max() < 1e-3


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
    # descent holds it there (the active set) and reaches the global reference's value.
    scenario = Scenario(
        "thesis-planar-4dof",
        "thesis-trajectory-1[steps=8]",
        "position",
        "potential",
        "levenberg-marquardt[refine=300]",
        0,
    )
    steps, summary = run_scenario(scenario)
    assert summary["status"] == "ok", summary["reason"]
    assert summary["reference"]
    assert np.max(np.abs(steps["optimality_gap"])) < 1e-5
