"""Rotations and angles, one home for each formula: the ZYX Euler rotation, the angle
and the logarithm of a rotation, the pose error, and the wrap-aware difference of joint
coordinates. Every function takes numpy batches (leading axes broadcast)."""

from __future__ import annotations

import math

import numpy as np


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """``angle`` [rad] brought into [-pi, pi) by a whole number of turns, shape kept."""
    return np.mod(np.asarray(angle, dtype=float) + np.pi, 2 * np.pi) - np.pi


def joint_difference(q: np.ndarray, q0: np.ndarray, revolute: np.ndarray) -> np.ndarray:
    """q - q0 [rad or m], the revolute coordinates (mask ``revolute``, shape (n,)) the
    shorter way round: wrapped into [-pi, pi), so that two configurations one turn apart
    are the same pose."""
    delta = np.asarray(q, dtype=float) - np.asarray(q0, dtype=float)
    return np.where(revolute, wrap_angle(delta), delta)


def zyx_rotation(angles: np.ndarray) -> np.ndarray:
    """R = Rot_z(yaw) Rot_y(pitch) Rot_x(roll) of (yaw, pitch, roll) [rad], shape (..., 3, 3)."""
    angles = np.asarray(angles, dtype=float)
    if angles.shape == (3,):  # one rotation (a step's target): floats, not array stacking
        (cy, sy), (cp, sp), (cr, sr) = ((math.cos(a), math.sin(a)) for a in angles.tolist())
        return np.array(
            [
                [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                [-sp, cp * sr, cp * cr],
            ]
        )
    cy, cp, cr = (np.cos(angles[..., i]) for i in range(3))
    sy, sp, sr = (np.sin(angles[..., i]) for i in range(3))
    rows = [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def zyx_angles(rot: np.ndarray) -> np.ndarray:
    """(yaw, pitch, roll) [rad] of R = Rot_z(yaw) Rot_y(pitch) Rot_x(roll), shape (..., 3).

    yaw = atan2(r_21, r_11), pitch = asin(-r_31) in [-pi/2, pi/2], roll = atan2(r_32, r_33).
    """
    rot = np.asarray(rot, dtype=float)
    return np.stack(
        [
            np.arctan2(rot[..., 1, 0], rot[..., 0, 0]),
            np.arcsin(np.clip(-rot[..., 2, 0], -1.0, 1.0)),
            np.arctan2(rot[..., 2, 1], rot[..., 2, 2]),
        ],
        axis=-1,
    )


def rotation_angle(rot: np.ndarray) -> np.ndarray:
    """The angle [rad] in [0, pi] of the rotation R, |log(R)|, shape (...).

    atan2(|vee(R - R^T)| / 2, (tr R - 1) / 2): accurate near 0 and near pi, where
    arccos((tr R - 1) / 2) alone loses half the digits.
    """
    rot = np.asarray(rot, dtype=float)
    axis = np.stack(
        [
            rot[..., 2, 1] - rot[..., 1, 2],
            rot[..., 0, 2] - rot[..., 2, 0],
            rot[..., 1, 0] - rot[..., 0, 1],
        ],
        axis=-1,
    )
    trace = rot[..., 0, 0] + rot[..., 1, 1] + rot[..., 2, 2]
    return np.arctan2(0.5 * np.linalg.norm(axis, axis=-1), 0.5 * (trace - 1.0))


def rotation_log(rot: np.ndarray) -> np.ndarray:
    """Rotation vector w (axis times angle in [0, pi]) with exp([w]x) = R, shape (..., 3) [rad].

    w = theta / (2 sin theta) vee(R - R^T), theta = arccos((tr R - 1) / 2); near theta = 0 the
    factor is 1/2 + theta^2 / 12; near pi (theta > 3) the axis a comes from
    (R + R^T) / 2 = cos theta I + (1 - cos theta) a a^T, its sign from vee(R - R^T).
    """
    rot = np.asarray(rot, dtype=float)
    cos = np.clip((rot[..., 0, 0] + rot[..., 1, 1] + rot[..., 2, 2] - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(cos)
    vee = np.stack(
        [
            rot[..., 2, 1] - rot[..., 1, 2],
            rot[..., 0, 2] - rot[..., 2, 0],
            rot[..., 1, 0] - rot[..., 0, 1],
        ],
        axis=-1,
    )
    small = theta < 1e-4
    sine = np.where(small, 1.0, np.sin(theta))
    factor = np.where(small, 0.5 + theta**2 / 12.0, theta / (2.0 * sine))
    out = factor[..., None] * vee
    near_pi = theta > 3.0
    if np.any(near_pi):
        # sin theta -> 0 loses the axis in vee: take it from the symmetric part instead
        outer = 0.5 * (rot + np.swapaxes(rot, -1, -2)) - cos[..., None, None] * np.eye(3)
        outer = outer / np.where(near_pi, 1.0 - cos, 1.0)[..., None, None]
        diagonal = np.diagonal(outer, axis1=-2, axis2=-1)
        i = np.argmax(diagonal, axis=-1)[..., None]
        row = np.take_along_axis(outer, i[..., None].repeat(3, axis=-1), axis=-2)[..., 0, :]
        axis = row / np.sqrt(np.maximum(np.take_along_axis(diagonal, i, axis=-1), 1e-300))
        axis = np.where(np.sum(axis * vee, axis=-1, keepdims=True) < 0, -axis, axis)
        out = np.where(near_pi[..., None], theta[..., None] * axis, out)
    return out


def pose_error(
    position: np.ndarray, angles: np.ndarray, target_position: np.ndarray, target_angles: np.ndarray
) -> np.ndarray:
    """sqrt(|p - p_t|^2 + theta^2) with theta the angle of R_t^T R [m, rad], shape (...).

    R and R_t are the ZYX Euler rotations of ``angles`` and ``target_angles``
    (relative to the same reference, which cancels in R_t^T R).
    """
    rel = np.swapaxes(zyx_rotation(target_angles), -1, -2) @ zyx_rotation(angles)
    distance = np.linalg.norm(np.asarray(position) - np.asarray(target_position), axis=-1)
    return np.hypot(distance, rotation_angle(rel))
