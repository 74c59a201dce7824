"""The planar nR arm: the kit's checks (n = 3 and 7), and its kinematics, rods and reach."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import registered_model

from rrbench.errors import ConfigError
from rrbench.manipulator import MANIPULATORS
from rrbench.testing import BUILTIN_TOLERANCES, follow_path, parametrize_with_checks
from rrbench.trajectory import TRAJECTORIES

#: Configurations uniform inside the limits (|q| <= 2.5 rad); motions of up to 0.6 rad.
KIT = dict(margin=0.1, samples=6, motion=(0.2, 0.6), motions=1, times=4)


@parametrize_with_checks("planar-nr", "planar-nr[n=7]", tolerances=BUILTIN_TOLERANCES, **KIT)
def test_kit(check):
    check()


arm3 = registered_model("planar-nr", "arm3")
arm7 = registered_model("planar-nr[n=7]", "arm7")


def _tip(q, length=1.0):
    """Independent forward kinematics: sum of l e(q_1 + ... + q_i)."""
    phi = np.cumsum(q, axis=-1)
    return length * np.stack([np.cos(phi).sum(-1), np.sin(phi).sum(-1)], axis=-1)


def test_structure_and_parameters(arm3, arm7):
    assert arm3.identity == "planar-nr"
    assert arm3.joint_names == ("q1", "q2", "q3")
    assert arm3.task_names == ("x", "y")
    assert arm3.redundancy == 1 and arm7.redundancy == 5
    assert arm7.identity == "planar-nr[n=7]" and arm7.n_joints == 7
    np.testing.assert_array_equal(arm3.lower, [-2.6] * 3)
    np.testing.assert_array_equal(arm3.upper, [2.6] * 3)
    unlimited = MANIPULATORS.create("planar-nr[joint_limit=inf]")
    assert np.all(np.isinf(unlimited.lower)) and np.all(np.isinf(unlimited.upper))


@pytest.mark.parametrize("spec", ["planar-nr[n=1]", "planar-nr[n=11]", "planar-nr[link_mass=0.0]"])
def test_bad_parameters_are_config_errors(spec):
    with pytest.raises(ConfigError):
        MANIPULATORS.create(spec)


def test_joint_limit_must_admit_the_initial_configuration():
    with pytest.raises(ConfigError, match="joint_limit"):
        MANIPULATORS.create("planar-nr[n=2,joint_limit=1.5]")


@pytest.mark.parametrize("n", range(2, 11))
def test_every_n_describes_and_starts_well_inside(n):
    arm = MANIPULATORS.create(f"planar-nr[n={n}]")
    spec = arm.spec
    assert len(spec.joints) == n and len(spec.bodies) == n and len(spec.segments) == n
    q0 = arm.initial_configuration()
    assert np.all(np.abs(q0) < arm.upper - 0.2)
    tip = _tip(q0)
    # the designed arc: chord 0.55 n l at 70 deg, relative angles equal
    assert np.hypot(*tip) == pytest.approx(0.55 * n, rel=1e-12)
    assert math.atan2(tip[1], tip[0]) == pytest.approx(math.radians(70.0), abs=1e-12)
    np.testing.assert_allclose(q0[1:], q0[1], rtol=1e-15)


def test_forward_kinematics_and_segments(arm3, arm7, rng):
    for arm in (arm3, arm7):
        q = rng.uniform(-2.5, 2.5, size=(8, arm.n_joints))
        np.testing.assert_allclose(arm.task(q), _tip(q), atol=1e-12)
        pts = arm.segment_points(q)
        np.testing.assert_allclose(pts[:, 0, 0], 0.0, atol=1e-15)  # base at the origin
        np.testing.assert_allclose(pts[:, 1:, 0], pts[:, :-1, 1], atol=1e-12)  # a chain
        np.testing.assert_allclose(pts[:, -1, 1], _tip(q), atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(pts[..., 1, :] - pts[..., 0, :], axis=-1), 1.0)
    custom = MANIPULATORS.create("planar-nr[n=4,link_length=0.4]")
    q = rng.uniform(-2, 2, size=(3, 4))
    np.testing.assert_allclose(custom.task(q), _tip(q, 0.4), atol=1e-12)


def test_potential_energy_of_uniform_rods(arm3, rng):
    """U = m g sum_i y_ci with the rod centres (p_{i-1} + p_i)/2."""
    q = rng.uniform(-2.5, 2.5, size=(5, 3))
    phi = np.cumsum(q, axis=-1)
    joints_y = np.concatenate([np.zeros((5, 1)), np.cumsum(np.sin(phi), axis=-1)], axis=-1)
    centres_y = (joints_y[:, :-1] + joints_y[:, 1:]) / 2
    np.testing.assert_allclose(arm3.potential_energy(q), 9.81 * centres_y.sum(-1), atol=1e-12)


def test_kinetic_energy_from_link_velocities(arm3, arm7, rng):
    """KE = sum 1/2 m |v_c|^2 + 1/2 (m l^2/12) phidot^2, with v_c by finite differences."""
    for arm in (arm3, arm7):
        n = arm.n_joints
        q = rng.uniform(-2.5, 2.5, size=(5, n))
        qd = rng.normal(size=(5, n))
        h = 1e-6
        v = (arm.body_com(q + h * qd) - arm.body_com(q - h * qd)) / (2 * h)
        omega = np.cumsum(qd, axis=-1)
        expected = 0.5 * np.sum(np.sum(v**2, axis=-1) + omega**2 / 12.0, axis=-1)
        np.testing.assert_allclose(arm.kinetic_energy(q, qd), expected, rtol=1e-8)


@pytest.mark.parametrize("spec", ["planar-nr", "planar-nr[n=7]"])
@pytest.mark.parametrize("trajectory", ["line", "circle"])
def test_default_trajectories_are_reachable(spec, trajectory):
    """Following the path by minimum-norm Newton steps stays inside the limits, away from
    singularity, and moves the joints continuously."""
    arm = MANIPULATORS.create(spec)
    q = arm.initial_configuration()
    path = TRAJECTORIES.create(trajectory).generate(arm.task(q))
    np.testing.assert_allclose(path.x[0], arm.task(q), atol=1e-15)
    q = follow_path(arm, path.x)
    assert np.all((q > arm.lower + 0.5) & (q < arm.upper - 0.5))
    assert np.min(np.linalg.svd(arm.task_jacobian(q), compute_uv=False)) > 0.5
