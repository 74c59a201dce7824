"""The 3-RPRR model: the kit's checks, and (5.12)-(5.15), Appendix A and its singularities."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import registered_model

from rrbench.errors import ConfigError
from rrbench.manipulator import MANIPULATORS
from rrbench.testing import BUILTIN_TOLERANCES, central_difference, parametrize_with_checks
from rrbench.trajectory import TRAJECTORIES

BETA = math.pi / 6


rprr = registered_model("3-rprr", "rprr")


@pytest.fixture(scope="module")
def regular(rprr):
    return rprr.initial_configuration()


def _kit_bases(model):
    q0 = model.initial_configuration()
    return np.vstack([q0, _closed_configurations(model, np.random.default_rng(0), count=3)])


def _closed_configurations(model, rng, count=8):
    """Closed configurations near the initial one: pose and link angles perturbed."""
    q0 = model.initial_configuration()
    pose = model.task(q0) + rng.normal(scale=[0.2, 0.2, 0.1], size=(count, 3))
    links = model.tangential_link_angles(pose) + rng.normal(scale=0.3, size=(count, 3))
    return model.from_chart(pose, links)


#: The kit's manifold checks at the initial configuration (the power check moves it, as
#: far as 0.15) and three closed configurations about it; the others 0.3 about it.
KIT = dict(amplitude=0.3, samples=8, manifold_samples=4, motion=(0.05, 0.15), motions=1, times=4)


@parametrize_with_checks("3-rprr", base=_kit_bases, tolerances=BUILTIN_TOLERANCES, **KIT)
def test_kit(check):
    check()


def _thesis_leg_constraints(p, qa, side=4.0, l2=0.8, l3=0.5):
    """(5.12)-(5.14) as printed, halved: F_i = ([..]^2 + [..]^2 - l_i2^2) / 2."""
    x, y, alpha = p[..., 0], p[..., 1], p[..., 2]
    l11, t11, l21, t21, l31, t31 = (qa[..., i] for i in range(6))
    f1 = (x - l11 * np.cos(t11) - l3 * np.cos(alpha + BETA)) ** 2 + (
        y - l11 * np.sin(t11) - l3 * np.sin(alpha + BETA)
    ) ** 2
    f2 = (x - side - l21 * np.cos(t21) + l3 * np.cos(BETA - alpha)) ** 2 + (
        y - l21 * np.sin(t21) - l3 * np.sin(BETA - alpha)
    ) ** 2
    f3 = (x - side / 2 - l31 * np.cos(t31) + l3 * np.cos(alpha + 3 * BETA)) ** 2 + (
        y - math.sqrt(3) * side / 2 - l31 * np.sin(t31) + l3 * np.sin(alpha + 3 * BETA)
    ) ** 2
    return (np.stack([f1, f2, f3], axis=-1) - l2**2) / 2


def test_structure(rprr):
    names = "l11 theta11 l21 theta21 l31 theta31 theta12 theta22 theta32 alpha"
    assert rprr.joint_names == tuple(names.split())
    assert list(rprr.active) == [0, 1, 2, 3, 4, 5]
    assert rprr.task_names == ("x", "y", "alpha")
    assert rprr.n_loops == 4 and rprr.redundancy == 3
    np.testing.assert_array_equal(rprr.lower[[0, 2, 4]], 0.8)
    np.testing.assert_array_equal(rprr.upper[[0, 2, 4]], 2.8)
    assert np.all(np.isinf(rprr.lower[[1, 3, 5, 6, 7, 8, 9]]))
    assert rprr.criteria == ("det_A",)
    with pytest.raises(ConfigError, match="piston"):
        MANIPULATORS.create("3-rprr[piston_length=1.5]")


def test_initial_configuration(rprr, regular):
    assert np.max(np.abs(rprr.loop_closure(regular))) < 1e-14
    centroid = np.array([2.0, 2.0 / math.sqrt(3)])
    np.testing.assert_allclose(rprr.task(regular), [*(centroid + [0.5, 0.25]), 0.0], atol=1e-14)
    assert np.all((regular >= rprr.lower + 0.3) & (regular <= rprr.upper - 0.3))
    assert rprr.criterion("det_A", regular) > 0.5
    sigma = np.linalg.svd(rprr.active_task_jacobian(regular), compute_uv=False)
    assert sigma[-1] > 1.0


def test_chart_covers_closed_configurations(rprr, rng):
    q = _closed_configurations(rprr, rng)
    assert np.max(np.abs(rprr.loop_closure(q))) < 1e-13
    np.testing.assert_allclose(rprr.leg_constraints(q), 0.0, atol=1e-13)
    again = rprr.from_chart(rprr.task(q), q[:, 6:9])
    np.testing.assert_allclose(again, q, atol=1e-12)


def test_leg_constraints_are_the_printed_kinematics(rprr, rng):
    """(5.12)-(5.14) as printed vanish on closed configurations and agree everywhere."""
    q = _closed_configurations(rprr, rng)
    p, qa = rprr.task(q), q[:, :6]
    np.testing.assert_allclose(_thesis_leg_constraints(p, qa), 0.0, atol=1e-13)
    q_off = q + rng.normal(scale=0.2, size=q.shape)  # off the manifold
    np.testing.assert_allclose(
        rprr.leg_constraints(q_off),
        _thesis_leg_constraints(rprr.task(q_off), q_off[:, :6]),
        atol=1e-12,
    )


def test_a_and_b_are_the_derivatives_of_the_leg_constraints(rprr, rng):
    q = _closed_configurations(rprr, rng) + rng.normal(scale=0.1, size=(8, 10))
    p, qa = rprr.task(q), q[:, :6]
    a, b = rprr.singularity_matrices(q)
    assert a.shape == (8, 3, 3) and b.shape == (8, 3, 6)
    np.testing.assert_allclose(
        a, central_difference(lambda pp: _thesis_leg_constraints(pp, qa), p), rtol=1e-7, atol=1e-8
    )
    np.testing.assert_allclose(
        b, central_difference(lambda qq: _thesis_leg_constraints(p, qq), qa), rtol=1e-7, atol=1e-8
    )


def test_a_and_b_read_like_appendix_a(rprr, rng):
    """On closed configurations a_i1 = l_i2 cos theta_i2, a_i2 = l_i2 sin theta_i2 and the
    printed a_i3, b_ij of Appendix A."""
    q = _closed_configurations(rprr, rng)
    a, b = rprr.singularity_matrices(q)
    l2, l3 = 0.8, 0.5
    theta2, alpha = q[:, 6:9], q[:, 9]
    np.testing.assert_allclose(a[:, :, 0], l2 * np.cos(theta2), atol=1e-12)
    np.testing.assert_allclose(a[:, :, 1], l2 * np.sin(theta2), atol=1e-12)
    a1, a2 = a[:, :, 0], a[:, :, 1]
    a13 = l3 * (a1[:, 0] * np.sin(alpha + BETA) - a2[:, 0] * np.cos(alpha + BETA))
    a23 = l3 * (a1[:, 1] * np.sin(BETA - alpha) + a2[:, 1] * np.cos(BETA - alpha))
    a33 = -l3 * (a1[:, 2] * np.sin(alpha + 3 * BETA) - a2[:, 2] * np.cos(alpha + 3 * BETA))
    np.testing.assert_allclose(a[:, :, 2], np.stack([a13, a23, a33], axis=-1), atol=1e-12)
    for i in range(3):
        stroke, angle = q[:, 2 * i], q[:, 2 * i + 1]
        b_stroke = -(a1[:, i] * np.cos(angle) + a2[:, i] * np.sin(angle))
        b_angle = stroke * (a1[:, i] * np.sin(angle) - a2[:, i] * np.cos(angle))
        np.testing.assert_allclose(b[:, i, 2 * i], b_stroke, atol=1e-12)
        np.testing.assert_allclose(b[:, i, 2 * i + 1], b_angle, atol=1e-12)
        others = [c for c in range(6) if c not in (2 * i, 2 * i + 1)]
        np.testing.assert_array_equal(b[:, i, others], 0.0)


def test_velocity_relation_5_15_matches_the_closed_chain_jacobian(rprr, rng):
    """A pdot + B qdot_a = 0 with pdot = J qdot_a: J = -A^-1 B (5.15) equals f_q W (5.26)."""
    q = _closed_configurations(rprr, rng)
    a, b = rprr.singularity_matrices(q)
    np.testing.assert_allclose(
        rprr.active_task_jacobian(q), -np.linalg.solve(a, b), rtol=1e-9, atol=1e-10
    )


def _singular_configuration(rprr, pose, point):
    """Legs whose links A_i B_i all lie on lines through ``point`` (type II, det A = 0)."""
    offsets = np.array(rprr.platform_vertex_offsets(pose[2]))
    vertices = pose[:2] + offsets
    links = np.arctan2(vertices[:, 1] - point[1], vertices[:, 0] - point[0])
    return rprr.from_chart(pose, links)


def test_det_a_vanishes_at_a_type_two_singularity(rprr, rng):
    for _ in range(4):
        pose = np.array([2.0, 1.2, 0.0]) + rng.normal(scale=[0.3, 0.3, 0.3])
        point = pose[:2] + rng.normal(scale=0.3, size=2)  # where the three lines meet
        q = _singular_configuration(rprr, pose, point)
        assert np.max(np.abs(rprr.loop_closure(q))) < 1e-13
        assert abs(rprr.criterion("det_A", q)) < 1e-12
        # the same singularity seen by the model layer: dg/dq_p loses rank
        gp = rprr.loop_closure_jacobian(q)[:, rprr.passive]
        assert np.linalg.svd(gp, compute_uv=False)[-1] < 1e-10
        # and turning one link off the common point makes the platform determinate again
        q_moved = rprr.from_chart(pose, q[6:9] + [0.0, 0.0, 0.4])
        assert abs(rprr.criterion("det_A", q_moved)) > 1e-3
    # parallel links (the meeting point at infinity) are singular too
    pose = np.array([2.0, 1.2, 0.2])
    q = rprr.from_chart(pose, np.full(3, 0.7))
    assert abs(rprr.criterion("det_A", q)) < 1e-12


def test_criterion_api(rprr, rng):
    q = _closed_configurations(rprr, rng).reshape(2, 4, 10)
    det = rprr.criterion("det_A", q)
    assert det.shape == (2, 4)
    np.testing.assert_allclose(det[1, 2], np.linalg.det(rprr.singularity_matrices(q[1, 2])[0]))
    with pytest.raises(ConfigError, match="det_A"):
        rprr.criterion("manipulability", q)


def test_kinetic_energy_from_link_velocities(rprr, regular, rng):
    q = regular + rng.normal(scale=0.2, size=(5, 10))
    qd = rng.normal(size=(5, 10))
    h = 1e-6
    v = (rprr.body_com(q + h * qd) - rprr.body_com(q - h * qd)) / (2 * h)
    names = [b.name for b in rprr.spec.bodies]
    m = rprr.masses()
    lengths = {"cylinder": 2.0, "piston": 0.8, "link": 0.8}
    mass, inertia, omega = [], [], []
    for name in names:
        kind, leg = name.rstrip("123"), name[-1]
        if kind == "platform":
            mass.append(m["platform"])
            inertia.append(m["platform"] * 3 * 0.5**2 / 12)  # equilateral plate, side sqrt(3) l3
            omega.append(qd[:, 9])
        else:
            i = int(leg) - 1
            mass.append(m[kind])
            inertia.append(m[kind] * lengths[kind] ** 2 / 12)
            omega.append(qd[:, 6 + i] if kind == "link" else qd[:, 2 * i + 1])
    mass, inertia, omega = np.array(mass), np.array(inertia), np.stack(omega, axis=-1)
    expected = 0.5 * np.sum(mass * np.sum(v**2, axis=-1) + inertia * omega**2, axis=-1)
    np.testing.assert_allclose(rprr.kinetic_energy(q, qd), expected, rtol=1e-8)


def test_segments_draw_the_closed_mechanism(rprr, regular):
    seg = dict(zip(rprr.segment_names, rprr.segment_points(regular), strict=True))
    pivots = rprr.base_pivots()
    for i in (1, 2, 3):
        np.testing.assert_allclose(seg[f"cylinder{i}"][0], pivots[i - 1], atol=1e-15)
        np.testing.assert_allclose(seg[f"piston{i}"][1], seg[f"link{i}"][0], atol=1e-12)
        assert np.linalg.norm(np.diff(seg[f"link{i}"], axis=0)) == pytest.approx(0.8)
        assert np.linalg.norm(np.diff(seg[f"cylinder{i}"], axis=0)) == pytest.approx(2.0)
        # stroke l_i1 = |O_i A_i|
        assert np.linalg.norm(seg[f"link{i}"][0] - pivots[i - 1]) == pytest.approx(
            regular[2 * (i - 1)]
        )
    vertices = [seg["platform12"][0], seg["platform23"][0], seg["platform31"][0]]
    for i in (1, 2, 3):
        np.testing.assert_allclose(seg[f"link{i}"][1], vertices[i - 1], atol=1e-12)
    np.testing.assert_allclose(np.mean(vertices, axis=0), rprr.task(regular)[:2], atol=1e-12)


@pytest.mark.parametrize("trajectory", ["line", "circle"])
def test_default_trajectories_are_reachable(rprr, regular, trajectory):
    """Every point of the default line and circle has a closed configuration (the
    tangential links of the initial one) inside the limits and far from det A = 0."""
    path = TRAJECTORIES.create(trajectory).generate(rprr.task(regular))
    q = rprr.from_chart(path.x, rprr.tangential_link_angles(path.x))
    np.testing.assert_allclose(q[0], regular, atol=1e-12)
    assert np.max(np.abs(rprr.loop_closure(q))) < 1e-13
    np.testing.assert_allclose(rprr.task(q), path.x, atol=1e-12)
    assert np.all((q >= rprr.lower + 0.1) & (q <= rprr.upper - 0.1))
    assert np.min(np.abs(rprr.criterion("det_A", q))) > 0.5
    # and the configurations move continuously along the path (angles modulo 2 pi)
    step = np.diff(q, axis=0)
    angles = [1, 3, 5, 6, 7, 8, 9]
    step[:, angles] = np.angle(np.exp(1j * step[:, angles]))
    assert np.max(np.abs(step)) < 0.05
