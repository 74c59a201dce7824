"""The velocity-level resolvers of thesis chapter 5 and their shared tools.

Models: the thesis's closed-chain 4-DOF manipulator and a planar 3R serial arm
defined here (links 1.0, 0.8, 0.6 m), whose singular and algorithmically
singular configurations are known in closed form.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rrbench.errors import ConfigError
from rrbench.manipulator import Manipulator
from rrbench.method import METHODS
from rrbench.model import Body, Joint, ManipulatorSpec, Segment
from rrbench.objectives import OBJECTIVES
from rrbench.params import LENGTH, MASS, POSITIVE, Interval, Param, TupleOf
from rrbench.problem import State, build_step
from rrbench.trajectory import TRAJECTORIES, TaskSample
from rrbench.velocity_tools import (
    cosine_buffer_weight,
    critical_points,
    damped_least_squares,
    joint_limit_cost,
    joint_range_cost,
    manipulability,
    null_space_projector,
    obstacle_rows,
    pseudo_inverse,
)

VELOCITY_METHODS = ("pseudoinverse", "augmented-jacobian", "configuration-control")
VELOCITY_METHODS += ("damped-least-squares",)
KINETIC = OBJECTIVES.create("kinetic")


class Planar3R(Manipulator):
    """Planar serial arm with three revolute joints; task: the tip (x, y) [m]."""

    name = "test-velocity-planar-3r"
    parameters = {
        "l1": Param(1.0, LENGTH),
        "l2": Param(0.8, LENGTH),
        "l3": Param(0.6, LENGTH),
        "mass": Param(1.0, MASS),
        "q2_limit": Param(2.6, POSITIVE),
        "q3_limit": Param(2.6, POSITIVE),
        "q0": Param((0.3, 0.7, 1.1), TupleOf(Interval(float, -10.0, 10.0), length=3)),
    }

    def describe(self) -> ManipulatorSpec:
        import sympy as sp

        p = self.params
        symbols = sp.symbols("q1 q2 q3")
        lengths = (p["l1"], p["l2"], p["l3"])
        angle, base, bodies, segments = sp.Integer(0), sp.Matrix([0, 0]), [], []
        for i, (qi, length) in enumerate(zip(symbols, lengths, strict=True)):
            angle = angle + qi
            axis = sp.Matrix([sp.cos(angle), sp.sin(angle)])
            end = base + length * axis
            com = tuple(base + length / 2 * axis)
            inertia = p["mass"] * length**2 / 12
            bodies.append(Body(f"link{i + 1}", p["mass"], com, inertia, angle=angle))
            segments.append(Segment(f"link{i + 1}", tuple(base), tuple(end)))
            base = end
        joints = (
            Joint("q1", "revolute", True, -math.pi, math.pi),
            Joint("q2", "revolute", True, -p["q2_limit"], p["q2_limit"]),
            Joint("q3", "revolute", True, -p["q3_limit"], p["q3_limit"]),
        )
        return ManipulatorSpec(
            joints=joints,
            symbols=symbols,
            task_names=("x", "y"),
            task=tuple(base),
            bodies=tuple(bodies),
            segments=tuple(segments),
            gravity=(0.0, -9.81),
        )

    def initial_configuration(self) -> np.ndarray:
        return np.array(self.params["q0"], dtype=float)


@pytest.fixture(scope="module")
def arm():
    return Planar3R()


def _trajectory(model, spec, q0):
    return TRAJECTORIES.create(spec).generate(model.task(q0))


def _resolve(spec, model, trajectory, q0, **params):
    configured = METHODS.create(spec)
    method = type(configured)(**{**configured.params, **params})
    start = model.assemble(q0, target=trajectory.x[0]).q
    return method.resolve(model, trajectory, "velocity", KINETIC, start)


def _task_error(model, trajectory, res):
    k = res.steps_done
    return np.linalg.norm(model.task(res.q[:k]) - trajectory.x[:k], axis=-1)


def _step_problem(model, q, rng, feedback_gain=0.0):
    """A velocity step at q with a random desired tip velocity and a small task error."""
    x = model.task(q)
    target = x + 1e-3 * rng.standard_normal(x.shape)
    rate = rng.standard_normal(x.shape)
    return build_step(
        model,
        "velocity",
        KINETIC,
        TaskSample(0, 0.0, 0.01, target, rate, np.zeros_like(x)),
        State(q),
        np.zeros(model.n_joints),
        feedback_gain=feedback_gain,
    )


def _segment_distance(model, q, centre, samples=401):
    """Smallest distance from ``centre`` to the link segments, by dense sampling [m]."""
    pts = model.segment_points(q)  # (steps, segments, 2, dim)
    s = np.linspace(0.0, 1.0, samples)[:, None]
    along = pts[..., None, 0, :] * (1 - s) + pts[..., None, 1, :] * s
    return float(np.linalg.norm(along - np.asarray(centre), axis=-1).min())


def _thesis_states(thesis, rng, count=6):
    """Closed configurations at the published tip, inside the limits, well away from
    direct-kinematic singularities (smallest singular value of dg/dq_p above 0.2)."""
    tip = thesis.task(thesis.initial_configuration())
    coords = rng.uniform(0.0, 2 * np.pi, size=(400, 2))
    q = thesis.from_chart(tip, coords[:, 0], coords[:, 1])
    inside = np.all((q > thesis.lower + 0.1) & (q < thesis.upper - 0.1), axis=-1)
    sigma = np.linalg.svd(thesis.loop_closure_jacobian(q)[:, :, thesis.passive])[1][:, -1]
    good = q[inside & (sigma > 0.2)]
    assert len(good) >= count
    return good[:count]


# -- plugins -----------------------------------------------------------------------


@pytest.mark.parametrize("name", VELOCITY_METHODS)
def test_registered_velocity_plugins(name):
    cls = METHODS.get(name)
    assert cls.levels == ("velocity",)
    assert cls.defaults()["feedback_gain"] == 0.0 and cls.defaults()["project"] is False
    assert METHODS.create(name).identity == name


@pytest.mark.parametrize(
    "spec, key, accepted",
    [
        ("pseudoinverse[cost=manipulability]", "pseudoinverse[cost]", "objective"),
        ("damped-least-squares[damping=variable]", "damped-least-squares[damping]", "adaptive"),
        ("augmented-jacobian[tasks=track]", "augmented-jacobian[tasks]", "mid-range"),
    ],
)
def test_unknown_choice_is_a_config_error_naming_the_choices(spec, key, accepted):
    with pytest.raises(ConfigError) as err:
        METHODS.create(spec)
    assert err.value.key == key
    assert accepted in err.value.accepted


def test_bad_joint_names_and_obstacles_fail_in_setup(arm, thesis):
    rng = np.random.default_rng(0)
    bad = METHODS.create("augmented-jacobian[joints=(q9)]")
    with pytest.raises(ConfigError) as err:
        bad.prepare(arm, rng)
    assert "q9" in str(err.value) and err.value.accepted == ["q1", "q2", "q3"]
    with pytest.raises(ConfigError, match="exactly 1"):
        METHODS.create("augmented-jacobian[joints=(q1,q2)]").prepare(arm, rng)
    with pytest.raises(ConfigError, match="no finite limits") as err:
        METHODS.create("augmented-jacobian[tasks=mid-range,joints=(theta,s1)]").prepare(thesis, rng)
    assert err.value.accepted == ["s1", "s2", "s3"]
    with pytest.raises(ConfigError, match=r"obstacles must be a tuple of a multiple of 3"):
        METHODS.create("configuration-control[obstacles=(1.0,2.0)]").prepare(arm, rng)
    with pytest.raises(ConfigError, match="radii"):
        METHODS.create("configuration-control[obstacles=(1.0,2.0,-0.1)]").prepare(arm, rng)
    with pytest.raises(ConfigError, match="expected a float"):  # the declared element type
        METHODS.create("configuration-control[obstacles=(1.0,a,0.1)]")
    # Parsed from text, obstacles become floats: the identity round-trips.
    method = METHODS.create("configuration-control[obstacles=(1,2,0.5)]")
    assert method.identity == "configuration-control[obstacles=(1.0,2.0,0.5)]"
    assert METHODS.create(method.identity).identity == method.identity


# -- shared tools ------------------------------------------------------------------


def test_pseudo_inverse_is_moore_penrose_with_a_relative_rank_tolerance(rng):
    for shape in ((2, 3), (3, 7), (4, 4)):
        a = rng.standard_normal(shape)
        pinv, rank = pseudo_inverse(a)
        assert rank == min(shape)
        np.testing.assert_allclose(pinv, np.linalg.pinv(a), atol=1e-12)
        np.testing.assert_allclose(a @ pinv @ a, a, atol=1e-12)
        np.testing.assert_allclose(pinv @ a @ pinv, pinv, atol=1e-12)
        np.testing.assert_allclose((a @ pinv).T, a @ pinv, atol=1e-12)
        np.testing.assert_allclose((pinv @ a).T, pinv @ a, atol=1e-12)
    # A singular value 1e-10 of the largest is below the default tolerance, above 1e-12.
    u, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    v, _ = np.linalg.qr(rng.standard_normal((5, 5)))
    a = u @ np.diag([2.0, 1.0, 2e-10]) @ v[:3]
    pinv, rank = pseudo_inverse(a)
    assert rank == 2 and np.abs(pinv).max() < 10
    pinv, rank = pseudo_inverse(a, rcond=1e-12)
    assert rank == 3 and np.abs(pinv).max() > 1e8
    assert pseudo_inverse(np.zeros((2, 3)))[1] == 0


def test_damped_least_squares_is_5_37_and_bounded(rng):
    a = rng.standard_normal((2, 4))
    b = rng.standard_normal(2)
    lam = 0.3
    expected = np.linalg.solve(a.T @ a + lam**2 * np.eye(4), a.T @ b)
    np.testing.assert_allclose(damped_least_squares(a, b, lam**2), expected, atol=1e-12)
    np.testing.assert_allclose(damped_least_squares(a, b, 0.0), np.linalg.pinv(a) @ b)
    singular = np.array([[1.0, 0.0, 0.0], [1e-9, 0.0, 0.0]])
    bound = np.linalg.norm(b) / (2 * lam)
    assert np.linalg.norm(damped_least_squares(singular, b, lam**2)) <= bound
    assert np.all(np.isfinite(damped_least_squares(np.zeros((2, 3)), b, 0.0)))
    np.testing.assert_allclose(manipulability(a), np.sqrt(np.linalg.det(a @ a.T)))


def test_null_space_term_leaves_the_task_velocity_unchanged(arm, thesis, rng):
    """||J (I - J# J) v|| ~ 0 on both models, and every cost's null-space term moves the
    joints without changing the task or loop-closure rows A qd = b."""
    states = [(arm, q) for q in rng.uniform(-2.0, 2.0, size=(5, 3))]
    states += [(thesis, q) for q in _thesis_states(thesis, rng)]
    for model, q in states:
        problem = _step_problem(model, q, rng, feedback_gain=5.0)
        form = problem.active_form()
        pinv, _ = pseudo_inverse(form.J)
        null = null_space_projector(form.J, pinv)
        v = rng.standard_normal((form.J.shape[1], 8))
        scale = np.linalg.norm(form.J, 2) * np.linalg.norm(v, axis=0).max()
        assert np.abs(form.J @ null @ v).max() < 1e-12 * scale
        plain = METHODS.create("pseudoinverse[k=0.0]").step(problem).solution
        for cost in ("joint-range", "joint-limit", "objective"):
            k = 0.01 if cost == "objective" else 1.0
            out = METHODS.get("pseudoinverse")(cost=cost, k=k).step(problem)
            assert out.converged
            np.testing.assert_allclose(problem.A @ out.solution, problem.b, atol=1e-9)
            assert np.linalg.norm(out.solution - plain) > 1e-6, cost


def test_joint_range_costs_of_section_5_3(arm, thesis, rng):
    q = rng.uniform(-2.0, 2.0, size=3)
    value, grad = joint_range_cost(arm, q)
    z = (q - 0.0) / (arm.upper - arm.lower)
    assert value == pytest.approx(np.sum(z**2))
    h = 1e-6
    numeric = [
        (joint_range_cost(arm, q + h * e)[0] - joint_range_cost(arm, q - h * e)[0]) / (2 * h)
        for e in np.eye(3)
    ]
    np.testing.assert_allclose(grad, numeric, rtol=1e-6)
    value, grad = joint_limit_cost(arm, q, p=6.0)
    assert value == pytest.approx(np.sum(np.abs(z) ** 6) ** (1 / 6))
    numeric = [
        (joint_limit_cost(arm, q + h * e)[0] - joint_limit_cost(arm, q - h * e)[0]) / (2 * h)
        for e in np.eye(3)
    ]
    np.testing.assert_allclose(grad, numeric, rtol=1e-5)
    # Joints without limits (the thesis's revolute joints) do not count.
    grad = joint_range_cost(thesis, thesis.initial_configuration())[1]
    assert np.all(grad[[0, 4, 5, 6, 7]] == 0.0) and np.all(grad[1:4] != 0.0)


def test_objective_cost_is_one_descent_step_on_the_kinetic_energy(arm, thesis, rng):
    """cost=objective with 0 < k < 2 / lambda_max(projected Hessian) lowers phi(qd)."""
    for model, q in ((arm, np.array([0.3, 0.7, 1.1])), (thesis, _thesis_states(thesis, rng)[0])):
        problem = _step_problem(model, q, rng)
        form = problem.active_form()
        pinv, _ = pseudo_inverse(form.J)
        null = null_space_projector(form.J, pinv)
        hessian = null @ form.W.T @ model.mass_matrix(q) @ form.W @ null
        k = 1.0 / np.linalg.eigvalsh(hessian).max()
        plain = METHODS.create("pseudoinverse[k=0.0]").step(problem).solution
        step = METHODS.get("pseudoinverse")(cost="objective", k=k).step(problem).solution
        assert problem.cost(step) < problem.cost(plain) - 1e-9
        assert problem.gradient_evaluations > 0


def test_cosine_buffer_weight_after_5_39():
    lower, upper, width, w0 = np.full(7, -1.0), np.full(7, 1.0), np.full(7, 0.4), 50.0
    q = np.array([-1.5, -1.0, -0.8, -0.6, 0.0, 0.8, 1.2])
    w = cosine_buffer_weight(q, lower, upper, width, w0)
    np.testing.assert_allclose(w, [w0, w0, w0 / 2, 0.0, 0.0, w0 / 2, w0], atol=1e-12)
    ramp = cosine_buffer_weight(np.linspace(0.6, 1.0, 50), -1.0, 1.0, 0.4, w0)
    assert np.all(np.diff(ramp) >= 0.0)
    assert cosine_buffer_weight(np.array([5.0]), -np.inf, np.inf, np.inf, w0)[0] == 0.0


def test_critical_points_and_obstacle_rows(arm, thesis, rng):
    """(5.43)-(5.47) against dense sampling; (5.49), (5.52) against finite differences."""
    for model, q in (
        (arm, rng.uniform(-2.0, 2.0, size=3)),
        (thesis, _thesis_states(thesis, rng)[1]),
    ):
        pts = model.segment_points(q)
        centres = pts.reshape(-1, 2).mean(axis=0) + rng.standard_normal((3, 2))
        crit = critical_points(pts, model.segment_jacobians(q), centres)
        for o, c in enumerate(centres):
            for s in range(len(model.segment_names)):
                sampled = _segment_distance_one(pts[s], c)
                assert crit.distance[o, s] == pytest.approx(sampled, abs=1e-4)
        obstacles = np.column_stack([centres, crit.distance.min(axis=1) + 0.05])
        task = obstacle_rows(model, q, obstacles)
        assert task.active.reshape(3, -1).any(axis=1).all()
        qd = model.velocity_map(q) @ rng.standard_normal(len(model.active))
        h = 1e-6
        plus = _exact_distances(model.segment_points(q + h * qd), centres)
        minus = _exact_distances(model.segment_points(q - h * qd), centres)
        zdot = -(plus - minus).reshape(-1) / (2 * h)  # (5.49)
        np.testing.assert_allclose(task.rows @ qd, zdot, rtol=1e-5, atol=1e-6)


def test_critical_points_in_space(rng):
    """Spatial segments and spheres: the same closest points, by dense sampling."""
    pts = rng.standard_normal((4, 2, 3))
    jac = rng.standard_normal((4, 2, 3, 5))
    centres = rng.standard_normal((2, 3))
    crit = critical_points(pts, jac, centres)
    for o, c in enumerate(centres):
        for s in range(4):
            assert crit.distance[o, s] == pytest.approx(_segment_distance_one(pts[s], c), abs=1e-4)
            frac = crit.fraction[o, s]
            np.testing.assert_allclose(crit.point[o, s], (1 - frac) * pts[s, 0] + frac * pts[s, 1])
            np.testing.assert_allclose(
                crit.jacobian[o, s], (1 - frac) * jac[s, 0] + frac * jac[s, 1]
            )
    np.testing.assert_allclose(np.linalg.norm(crit.direction, axis=-1), 1.0)


def _exact_distances(pts, centres):
    """Distance of every centre to every segment, (n_centres, n_segments) [m]."""
    a, b = pts[:, 0], pts[:, 1]
    t = np.einsum("osd,sd->os", centres[:, None] - a, b - a) / np.sum((b - a) ** 2, axis=-1)
    closest = a + np.clip(t, 0.0, 1.0)[..., None] * (b - a)
    return np.linalg.norm(closest - centres[:, None], axis=-1)


def _segment_distance_one(segment, centre, samples=20001):
    s = np.linspace(0.0, 1.0, samples)[:, None]
    return float(np.linalg.norm(segment[0] * (1 - s) + segment[1] * s - centre, axis=-1).min())


# -- every method tracks ----------------------------------------------------------

PATHS = {
    "arm": (
        "line[dx=0.5,dy=-0.8,steps=150,duration=3.0]",
        "circle[radius=0.2,start_angle=1.5707963267948966,steps=150,duration=4.0]",
    ),
    "thesis": (
        "line[dx=0.5,dy=-0.5,steps=150,duration=4.0]",
        "circle[radius=0.3,start_angle=3.141592653589793,steps=150,duration=4.0]",
    ),
}
#: (model fixture, method, extra parameters). The additional tasks of the augmented
#: Jacobian are chosen per model: on the thesis manipulator its default (hold theta and
#: s1) and mid-range strokes steer it into direct-kinematic singularities on these paths
#: (measured: the loop closure breaks down), so there it holds theta12 and theta3p.
TRACKERS = [
    (which, spec, {})
    for which in ("arm", "thesis")
    for spec in (
        "pseudoinverse",
        "pseudoinverse[cost=joint-range]",
        "damped-least-squares",
        "damped-least-squares[damping=adaptive]",
        "configuration-control",
    )
]
TRACKERS += [
    ("arm", "augmented-jacobian", {}),
    ("arm", "augmented-jacobian[tasks=mid-range]", {"joints": ("q2",)}),
    ("thesis", "augmented-jacobian", {"joints": ("theta12", "theta3p")}),
]


@pytest.mark.parametrize("which, spec, params", TRACKERS, ids=[f"{w}-{s}" for w, s, _ in TRACKERS])
def test_every_method_tracks_a_line_and_a_circle(which, spec, params, request):
    model = request.getfixturevalue(which)
    q0 = model.initial_configuration()
    for path in PATHS[which]:
        trajectory = _trajectory(model, path, q0)
        for gain, bound in ((0.0, 3e-2), (10.0, 5e-3)):
            res = _resolve(spec, model, trajectory, q0, feedback_gain=gain, **params)
            assert res.status == "ok", (path, gain, res.reason)
            error = _task_error(model, trajectory, res)
            assert error.max() < bound, (path, gain, error.max())
            if model.n_loops:
                assert np.abs(model.loop_closure(res.q)).max() < 5e-2


def test_feedback_and_projection_are_separate_configurations(thesis):
    q0 = thesis.initial_configuration()
    trajectory = _trajectory(thesis, PATHS["thesis"][1], q0)
    plain = _resolve("damped-least-squares", thesis, trajectory, q0)
    projected = _resolve("damped-least-squares[project=true]", thesis, trajectory, q0)
    loop_plain = np.abs(thesis.loop_closure(plain.q)).max()
    loop_projected = np.abs(thesis.loop_closure(projected.q)).max()
    assert loop_plain > 1e-4 and loop_projected < 1e-10
    fed = _resolve("damped-least-squares[feedback_gain=10.0]", thesis, trajectory, q0)
    assert (
        _task_error(thesis, trajectory, fed).max()
        < _task_error(thesis, trajectory, plain).max() / 3
    )


# -- what each method is for -----------------------------------------------------


def test_joint_limit_variants_keep_a_joint_inside_that_the_pseudoinverse_drives_out():
    """Folding the 3R arm: the minimum-norm rates push q3 past its 1.5 rad limit."""
    arm = Planar3R(q3_limit=1.5)
    q0 = arm.initial_configuration()
    trajectory = _trajectory(arm, "line[dx=-0.6,dy=-1.0,steps=150,duration=3.0]", q0)
    plain = _resolve("pseudoinverse[k=0.0]", arm, trajectory, q0)
    assert plain.q[:, 2].max() > 1.5 + 0.3
    keepers = ("pseudoinverse[cost=joint-limit,k=2.0]", "configuration-control")
    for spec in keepers + ("configuration-control[one_sided=true]",):
        for gain in (0.0, 10.0):
            res = _resolve(spec, arm, trajectory, q0, feedback_gain=gain)
            assert res.status == "ok", res.reason
            assert np.all(res.q <= arm.upper) and np.all(res.q >= arm.lower), spec
            assert _task_error(arm, trajectory, res).max() < (2e-2 if gain == 0 else 2e-3)


def test_one_sided_joint_limit_task_lets_a_joint_leave_its_buffer():
    """q3 starts in its buffer (1.4 of 1.5 rad) and the path unfolds the arm: the thesis's
    two-sided task freezes q3; the one-sided one lets it move away like the free solution."""
    arm = Planar3R(q3_limit=1.5, q0=(0.3, 0.7, 1.4))
    q0 = arm.initial_configuration()
    trajectory = _trajectory(arm, "line[dx=0.4,dy=0.3,steps=100,duration=2.0]", q0)
    free = _resolve("pseudoinverse[k=0.0]", arm, trajectory, q0).q[-1, 2]
    frozen = _resolve("configuration-control", arm, trajectory, q0).q[-1, 2]
    released = _resolve("configuration-control[one_sided=true]", arm, trajectory, q0).q[-1, 2]
    assert free < 1.0 and abs(frozen - 1.4) < 0.05 and abs(released - free) < 0.05


def test_configuration_control_keeps_links_outside_a_surface_of_influence(arm):
    q0 = arm.initial_configuration()
    trajectory = _trajectory(arm, "line[dx=0.5,dy=-0.8,steps=150,duration=3.0]", q0)
    centre, radius = (1.0405, -0.0473), 0.1
    assert np.linalg.norm(trajectory.x - centre, axis=-1).min() > 3 * radius  # tip stays clear
    plain = _resolve("pseudoinverse[k=0.0,feedback_gain=10.0]", arm, trajectory, q0)
    assert _segment_distance(arm, plain.q, centre) < 0.5 * radius  # a link crosses it
    spec = f"configuration-control[obstacles=({centre[0]},{centre[1]},{radius})]"
    for gain in (0.0, 10.0):
        res = _resolve(spec, arm, trajectory, q0, feedback_gain=gain)
        assert res.status == "ok", res.reason
        assert _segment_distance(arm, res.q, centre) > 0.9 * radius
        assert _task_error(arm, trajectory, res).max() < (2e-2 if gain == 0 else 2e-3)
        assert any("obstacles: link1" in m for m in res.messages)


def test_damped_least_squares_stays_bounded_through_full_extension():
    """A radial line to 1 cm beyond the reach drives the 3R arm into full extension."""
    arm = Planar3R(q0=(0.2, -0.4, -0.5))
    q0 = arm.initial_configuration()
    start = arm.task(q0)
    reach = sum(arm.params[k] for k in ("l1", "l2", "l3"))
    d = (reach + 0.01 - np.linalg.norm(start)) * start / np.linalg.norm(start)
    trajectory = _trajectory(arm, f"line[dx={d[0]},dy={d[1]},steps=100,duration=2.0]", q0)
    plain = _resolve("pseudoinverse[k=0.0,feedback_gain=10.0]", arm, trajectory, q0)
    plain_peak = np.abs(plain.qd[: plain.steps_done]).max()
    for spec, peak in (
        ("damped-least-squares", 1.0),
        ("damped-least-squares[damping=adaptive]", 2.0),
    ):
        res = _resolve(spec, arm, trajectory, q0, feedback_gain=10.0)
        assert res.status == "ok"
        sigma = np.linalg.svd(arm.task_jacobian(res.q), compute_uv=False)[:, -1]
        assert sigma.min() < 1e-2  # it does pass (close to) the singular configuration
        assert np.abs(res.qd).max() < peak < plain_peak / 10
        assert _task_error(arm, trajectory, res).max() < 2e-2
    # One step at the singularity's doorstep: 1/sigma_min against 1/(2 lambda).
    problem = _step_problem(arm, np.array([0.0, 1e-3, -1e-3]), np.random.default_rng(1))
    pinv_rates = METHODS.create("pseudoinverse[k=0.0]").step(problem).solution
    dls_rates = METHODS.create("damped-least-squares[lam=0.05]").step(problem).solution
    assert np.linalg.norm(pinv_rates) > 100
    assert np.linalg.norm(dls_rates) <= np.linalg.norm(problem.b) / (2 * 0.05) + 1e-12


def test_adaptive_damping_vanishes_away_from_singularities(arm, rng):
    method = METHODS.create("damped-least-squares[damping=adaptive,lam_max=0.2,w0=0.1]")
    assert method.damping_squared(0.1) == 0.0 and method.damping_squared(1.0) == 0.0
    assert method.damping_squared(0.05) == pytest.approx(0.04 * 0.75)
    assert method.damping_squared(0.0) == pytest.approx(0.04)
    problem = _step_problem(arm, np.array([0.3, 0.7, 1.1]), rng)
    exact = METHODS.create("pseudoinverse[k=0.0]").step(problem).solution
    np.testing.assert_allclose(method.step(problem).solution, exact, atol=1e-12)


def test_augmented_jacobian_solves_the_square_system(arm, thesis, rng):
    """Away from singularities: task rows exact, chosen joints at their desired rates."""
    regular = _thesis_states(thesis, rng)[2]
    for model, q, spec, joints in (
        (arm, np.array([0.3, 0.7, 1.1]), "augmented-jacobian[task_gain=2.0]", [0]),
        (arm, np.array([0.3, 0.7, 1.1]), "augmented-jacobian[tasks=mid-range,joints=(q3)]", [2]),
        (thesis, regular, "augmented-jacobian[joints=(theta12,theta3p)]", [4, 5]),
        (thesis, regular, "augmented-jacobian[tasks=mid-range,joints=(s1,s2)]", [1, 2]),
    ):
        method = METHODS.create(spec)
        method.prepare(model, rng)
        first = method.step(_step_problem(model, q, rng))  # records the values to hold
        assert first.converged, first.message
        q_next = q + 0.01 * model.velocity_map(q) @ rng.standard_normal(len(model.active))
        problem = _step_problem(model, q_next, rng)
        out = method.step(problem)
        assert out.converged, out.message
        np.testing.assert_allclose(problem.A @ out.solution, problem.b, atol=1e-9)
        gain = float(method.params["task_gain"])
        if method.params["tasks"] == "hold":
            goal = q[joints]
        else:
            goal = 0.5 * (model.lower[joints] + model.upper[joints])
        np.testing.assert_allclose(out.solution[joints], -gain * (q_next[joints] - goal))


def test_augmented_jacobian_reports_algorithmic_singularities(arm, thesis, rng):
    """Holding q1 of the 3R arm, J_a is singular where links 2 and 3 align (q3 = 0),
    though the arm's own Jacobian is regular there. Holding the thesis manipulator's
    strokes s2 and s3 leaves its platform a four-bar with one degree of freedom: J_a is
    singular everywhere."""
    method = METHODS.create("augmented-jacobian")
    method.prepare(arm, rng)
    q = np.array([0.3, 0.8, 0.0])
    assert np.linalg.cond(arm.task_jacobian(q)) < 10
    problem = _step_problem(arm, q, rng)
    out = method.step(problem)
    assert not out.converged
    assert out.message.startswith("algorithmic singularity: cond(J_a)=")
    assert np.all(np.isfinite(out.solution))
    assert np.linalg.norm(out.solution) < 1e3 * np.linalg.norm(problem.b)
    straight = method.step(_step_problem(arm, np.zeros(3), rng))
    assert not straight.converged and straight.message.startswith("kinematic singularity")
    strokes = METHODS.create("augmented-jacobian[joints=(s2,s3)]")
    strokes.prepare(thesis, rng)
    for q in _thesis_states(thesis, rng, count=3):
        out = strokes.step(_step_problem(thesis, q, rng))
        assert not out.converged and out.message.startswith("algorithmic singularity")
    # Along a path, the 2R sub-arm reaches full extension: reported at the steps concerned.
    q0 = arm.initial_configuration()
    trajectory = _trajectory(arm, "line[dx=-0.5,dy=0.3,steps=100,duration=3.0]", q0)
    res = _resolve("augmented-jacobian", arm, trajectory, q0)
    assert res.status == "unconverged"
    assert "algorithmic singularity: cond(J_a)=" in res.reason
    assert np.all(np.isfinite(res.qd[: res.steps_done]))
