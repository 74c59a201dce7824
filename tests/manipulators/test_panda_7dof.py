"""The Panda: the kit's checks (both tasks), and the published DH chain and inertials."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import registered_model

from rrbench.errors import ConfigError
from rrbench.manipulator import MANIPULATORS
from rrbench.manipulators.panda_7dof import LINK_COMS
from rrbench.testing import BUILTIN_TOLERANCES, follow_path, parametrize_with_checks
from rrbench.trajectory import TRAJECTORIES

#: The dynamics are Pinocchio's (the robots extra); the kinematics need no extra.
needs_pinocchio = pytest.mark.skipif(
    importlib.util.find_spec("pinocchio") is None, reason="the robots extra is not installed"
)

#: Franka Emika's modified DH table (a_{i-1} [m], d_i [m], alpha_{i-1} [rad]), flange last,
#: typed here independently of the model module.
DH = (
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -math.pi / 2),
    (0.0, 0.316, math.pi / 2),
    (0.0825, 0.0, math.pi / 2),
    (-0.0825, 0.384, -math.pi / 2),
    (0.0, 0.0, math.pi / 2),
    (0.088, 0.0, math.pi / 2),
    (0.0, 0.107, 0.0),
)


#: Configurations uniform 0.1 inside the limits; motions of up to 0.5 rad.
KIT = dict(margin=0.1, samples=20, motion=(0.2, 0.5), motions=1, times=4)
TOLERANCES = {
    **BUILTIN_TOLERANCES,
    "task bias": (1e-6, 1e-6),
    "mass matrix": (0.0, 1e-14),
    "coriolis": (1e-6, 1e-7),
    "power": (1e-6, 1e-7),
}


@parametrize_with_checks("panda-7dof", "panda-7dof[task=pose]", tolerances=TOLERANCES, **KIT)
def test_kit(check):
    check()


panda = registered_model("panda-7dof", "panda")
panda_pose = registered_model("panda-7dof[task=pose]", "panda_pose")


def _craig(a, d, alpha, theta):
    """T = Rot_x(alpha) Trans_x(a) Rot_z(theta) Trans_z(d) as a 4 x 4 numpy matrix."""
    ca, sa, ct, st = math.cos(alpha), math.sin(alpha), math.cos(theta), math.sin(theta)
    return np.array(
        [
            [ct, -st, 0.0, a],
            [st * ca, ct * ca, -sa, -d * sa],
            [st * sa, ct * sa, ca, d * ca],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def _frames(q):
    """Homogeneous transforms of the frames 1..7 and the flange."""
    out, t = [], np.eye(4)
    for (a, d, alpha), theta in zip(DH, (*q, 0.0), strict=True):
        t = t @ _craig(a, d, alpha, theta)
        out.append(t)
    return out


def _zyx(rot):
    """ZYX Euler angles (yaw, pitch, roll) of R = Rot_z(yaw) Rot_y(pitch) Rot_x(roll)."""
    return np.array(
        [
            math.atan2(rot[1, 0], rot[0, 0]),
            math.asin(-rot[2, 0]),
            math.atan2(rot[2, 1], rot[2, 2]),
        ]
    )


def _inside(panda, rng, count):
    """Random configurations at least 0.1 rad inside the joint limits."""
    return rng.uniform(panda.lower + 0.1, panda.upper - 0.1, size=(count, 7))


def test_structure_and_limits(panda, panda_pose):
    assert panda.joint_names == tuple(f"q{i}" for i in range(1, 8))
    assert panda.task_names == ("x", "y", "z") and panda.redundancy == 4
    assert panda_pose.task_names == ("x", "y", "z", "yaw", "pitch", "roll")
    assert panda_pose.redundancy == 1
    np.testing.assert_allclose(
        panda.lower, [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973]
    )
    np.testing.assert_allclose(
        panda.upper, [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973]
    )


def test_unknown_task_is_a_config_error():
    with pytest.raises(ConfigError) as info:
        MANIPULATORS.create("panda-7dof[task=orientation]")
    assert info.value.key == "panda-7dof[task]"
    assert info.value.accepted == ["position", "pose"]


def test_flange_at_the_zero_configuration(panda):
    """Published: at q = 0 the flange is at (a7, 0, d1 + d3 + d5 - d_F) = (0.088, 0, 0.926) m."""
    np.testing.assert_allclose(panda.task(np.zeros(7)), [0.088, 0.0, 0.926], atol=1e-12)


def test_forward_kinematics_match_the_dh_chain(panda, panda_pose, rng):
    q = np.vstack([np.zeros(7), panda.initial_configuration(), _inside(panda, rng, 6)])
    for qi, x, pose in zip(q, panda.task(q), panda_pose.task(q), strict=True):
        flange = _frames(qi)[-1]
        np.testing.assert_allclose(x, flange[:3, 3], atol=1e-12)
        np.testing.assert_allclose(pose[:3], flange[:3, 3], atol=1e-12)
        reference = np.diag([1.0, -1.0, -1.0])  # R_ref = Rot_x(pi)
        np.testing.assert_allclose(pose[3:], _zyx(reference.T @ flange[:3, :3]), atol=1e-12)


@needs_pinocchio
def test_mass_centres_at_their_offsets_in_the_dh_frames(panda, rng):
    """Every mass centre sits at its identified offset in its own link's DH frame."""
    q = np.vstack([panda.initial_configuration(), _inside(panda, rng, 3)])
    for qi in q:
        frames = _frames(qi)
        links = zip(frames, LINK_COMS, strict=False)  # the flange frame has no body
        expected = [t[:3, :3] @ np.array(c) + t[:3, 3] for t, c in links]
        np.testing.assert_allclose(panda.body_com(qi), expected, atol=1e-12)


def test_initial_configuration(panda, panda_pose):
    q0 = panda.initial_configuration()
    assert np.all((q0 > panda.lower + 1.0) & (q0 < panda.upper - 1.0))
    np.testing.assert_allclose(panda_pose.task(q0), [0.5906, 0.0, 0.3600, 0, 0, 0], atol=5e-5)
    for model in (panda, panda_pose):
        sigma = np.linalg.svd(model.task_jacobian(q0), compute_uv=False)
        assert sigma[-1] > 0.15


@needs_pinocchio
def test_potential_energy_of_the_published_masses(panda, rng):
    """U = sum m_i g z_ci with the Gaz et al. masses (16.06 kg without hand)."""
    q = _inside(panda, rng, 6)
    masses = np.array([b.mass for b in panda.spec.bodies])
    assert masses.sum() == pytest.approx(16.062132, abs=1e-6)
    np.testing.assert_allclose(
        panda.potential_energy(q), 9.81 * panda.body_com(q)[..., 2] @ masses, rtol=1e-12
    )


@needs_pinocchio
def test_kinetic_energy_from_body_velocities(panda, rng):
    """KE = sum 1/2 m |v_c|^2 + 1/2 w_b^T I w_b with v_c and skew(w_b) = R^T Rdot by finite
    differences of the independent DH chain and the Gaz et al. inertias."""
    inertias = [np.array(b.inertia, dtype=float) for b in panda.spec.bodies]
    masses = [b.mass for b in panda.spec.bodies]
    h = 1e-6
    for _ in range(4):
        q = _inside(panda, rng, 1)[0]
        qd = rng.normal(size=7)
        expected = 0.0
        v = (panda.body_com(q + h * qd) - panda.body_com(q - h * qd)) / (2 * h)
        plus, minus, here = _frames(q + h * qd), _frames(q - h * qd), _frames(q)
        for i in range(7):
            spin = here[i][:3, :3].T @ (plus[i][:3, :3] - minus[i][:3, :3]) / (2 * h)
            omega = np.array([spin[2, 1], spin[0, 2], spin[1, 0]])
            expected += 0.5 * masses[i] * v[i] @ v[i] + 0.5 * omega @ inertias[i] @ omega
        assert float(panda.kinetic_energy(q, qd)) == pytest.approx(expected, rel=1e-8)


@needs_pinocchio
def test_mass_matrix_is_well_conditioned(panda, rng):
    """The kit sees M symmetric positive definite; the inertials keep it above 1e-4."""
    q = _inside(panda, rng, 20)
    assert np.all(np.linalg.eigvalsh(panda.mass_matrix(q)) > 1e-4)


@pytest.mark.parametrize("variant", ["panda", "panda_pose"])
@pytest.mark.parametrize("trajectory", ["line[dx=-0.3,dy=-0.15]", "circle[radius=0.15]"])
def test_suggested_trajectories_are_reachable(variant, trajectory, request):
    model = request.getfixturevalue(variant)
    path = TRAJECTORIES.create(trajectory).generate(model.task(model.initial_configuration()))
    q = follow_path(model, path.x)
    assert np.all((q > model.lower + 0.1) & (q < model.upper - 0.1))
    assert np.min(np.linalg.svd(model.task_jacobian(q), compute_uv=False)) > 0.1


def test_pose_task_error_is_the_rotation_angle(panda_pose, rng):
    """Orientation errors are angles between rotations, not differences of Euler angles."""
    q = _inside(panda_pose, rng, 1)[0]
    x = panda_pose.task(q)
    assert float(panda_pose.task_error(q, x)) == pytest.approx(0.0, abs=1e-12)
    # the flange turned by 0.25 rad about its own z axis: roll changes, and the error is 0.25
    reference = np.diag([1.0, -1.0, -1.0])
    flange = _frames(q)[-1][:3, :3]
    c, s = math.cos(0.25), math.sin(0.25)
    turned = reference.T @ flange @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    target = np.concatenate([x[:3], _zyx(turned)])
    assert float(panda_pose.task_error(q, target)) == pytest.approx(0.25, rel=1e-9)
    # angles a turn apart are the same rotation: no error, where a difference would say 2 pi
    wrapped = x + np.array([0, 0, 0, 2 * math.pi, 0, -2 * math.pi])
    assert float(panda_pose.task_error(q, wrapped)) == pytest.approx(0.0, abs=1e-9)


@needs_pinocchio
def test_dynamics_equal_the_hand_assembled_jacobian_form(panda):
    """Pinocchio's M, C qd, G, U, mass centres and forces on the DH chain with Gaz et al.'s
    inertials equal what the Jacobian-form assembly (M = sum m J_v^T J_v + J_b^T I J_b,
    C qd from the body-frame Lagrange equations) gave before it was replaced."""
    data = json.loads((Path(__file__).parents[1] / "data" / "panda_7dof_dynamics.json").read_text())
    q, qd, qdd = (np.array(data[k]) for k in ("q", "qd", "qdd"))
    for name, value in (
        ("mass_matrix", panda.mass_matrix(q)),
        ("coriolis", panda.coriolis(q, qd)),
        ("gravity", panda.gravity(q)),
        ("potential_energy", panda.potential_energy(q)),
        ("body_com", panda.body_com(q)),
        ("actuator_forces", panda.actuator_forces(q, qd, qdd)),
    ):
        np.testing.assert_allclose(value, data[name], rtol=0, atol=1e-9, err_msg=name)


@needs_pinocchio
def test_flange_transform_of_both_tasks(panda, panda_pose, rng):
    """The pose task's frame (from its ZYX coordinates) is the Pinocchio chain's flange,
    and both are the independent DH product."""
    q = _inside(panda, rng, 5)
    np.testing.assert_allclose(panda_pose.frame_transform(q), panda.frame_transform(q), atol=1e-12)
    for qi, t in zip(q, panda.frame_transform(q), strict=True):
        np.testing.assert_allclose(t, _frames(qi)[-1], atol=1e-12)
