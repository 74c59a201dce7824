"""rrbench.lie: rotations and angles, checked against scipy's independent implementation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rrbench.lie import (
    joint_difference,
    pose_error,
    rotation_angle,
    rotation_log,
    wrap_angle,
    zyx_angles,
    zyx_rotation,
)


def _exp(w: np.ndarray) -> np.ndarray:
    return Rotation.from_rotvec(w).as_matrix()


def test_zyx_rotation_is_scipys_intrinsic_zyx_and_zyx_angles_inverts_it():
    angles = np.random.default_rng(3).uniform([-3, -1.5, -3], [3, 1.5, 3], size=(10, 3))
    expected = Rotation.from_euler("ZYX", angles).as_matrix()
    np.testing.assert_allclose(zyx_rotation(angles), expected, atol=1e-14)
    np.testing.assert_allclose(zyx_angles(zyx_rotation(angles)), angles, atol=1e-12)


def test_one_rotation_is_the_batch_formula():
    angles = np.random.default_rng(5).uniform([-3, -1.5, -3], [3, 1.5, 3], size=(6, 3))
    batch = zyx_rotation(angles)
    for row, rot in zip(angles, batch, strict=True):
        np.testing.assert_allclose(zyx_rotation(row), rot, atol=1e-15)


@pytest.mark.parametrize("theta", [0.0, 1e-9, 0.7, math.pi - 1e-7, math.pi])
def test_rotation_angle_keeps_its_digits_near_zero_and_pi(theta):
    rot = _exp(theta * np.array([0.6, 0.0, 0.8]))
    assert float(rotation_angle(rot)) == pytest.approx(theta, abs=1e-12)


def test_rotation_log_inverts_the_exponential_up_to_pi():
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
    np.testing.assert_allclose(np.linalg.norm(got, axis=-1), rotation_angle(_exp(w)), atol=1e-7)


def test_pose_error_is_the_distance_and_the_relative_angle():
    rng = np.random.default_rng(7)
    p, p_t = rng.normal(size=(2, 5, 3))
    a, a_t = rng.uniform(-1, 1, size=(2, 5, 3))
    rel = Rotation.from_euler("ZYX", a_t).inv() * Rotation.from_euler("ZYX", a)
    expected = np.hypot(np.linalg.norm(p - p_t, axis=-1), rel.magnitude())
    np.testing.assert_allclose(pose_error(p, a, p_t, a_t), expected, atol=1e-12)


def test_wrap_angle_and_the_joint_difference_go_the_short_way_round():
    x = np.array([0.0, 3.0, 3.3, -3.3, 7.0, -20.0])
    w = wrap_angle(x)
    assert np.all((w >= -np.pi) & (w < np.pi))
    np.testing.assert_allclose(np.cos(w), np.cos(x), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(x), atol=1e-12)
    q = np.array([3.1, 3.1, 0.5])
    q0 = np.array([-3.1, -3.1, 0.2])
    d = joint_difference(q, q0, np.array([True, False, True]))
    np.testing.assert_allclose(d, [6.2 - 2 * np.pi, 6.2, 0.3], atol=1e-12)
