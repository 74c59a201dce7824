"""The 3-PRRR (triangle) model: the kit's checks, and its limb geometry, inertias and reach."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import registered_model

from rrbench.errors import ConfigError
from rrbench.manipulator import MANIPULATORS
from rrbench.testing import BUILTIN_TOLERANCES, follow_path, parametrize_with_checks
from rrbench.trajectory import TRAJECTORIES

prrr = registered_model("3-prrr", "prrr")


def _kit_bases(model):
    q0 = model.initial_configuration()
    return np.vstack([q0, _closed_configurations(model, np.random.default_rng(0), count=3)])


def _closed_configurations(model, rng, count=8):
    """Closed configurations near the initial one: pose and sliders perturbed."""
    q0 = model.initial_configuration()
    pose = model.task(q0) + rng.normal(scale=[0.15, 0.15, 0.1], size=(4 * count, 3))
    sliders = q0[[0, 2, 4]] + rng.normal(scale=0.1, size=(4 * count, 3))
    q = model.from_sliders(pose, sliders, np.ones(3))
    q = q[np.all(np.isfinite(q), axis=-1)][:count]  # every limb reaches its vertex
    assert len(q) == count
    return q


#: The kit's manifold checks at the initial configuration (the power check moves it, as
#: far as 0.15) and three closed configurations about it; the others 0.3 about it.
KIT = dict(amplitude=0.3, samples=8, manifold_samples=4, motion=(0.05, 0.15), motions=1, times=4)


@parametrize_with_checks("3-prrr", base=_kit_bases, tolerances=BUILTIN_TOLERANCES, **KIT)
def test_kit(check):
    check()


@pytest.fixture(scope="module")
def regular(prrr):
    return prrr.initial_configuration()


def _limb_ends(q, side=4.0, l1=0.8, l2=0.8):
    """Independent forward kinematics of every limb: B_i = A_i + l1 e(.) + l2 e(phi_i)."""
    vertices = np.array([[0.0, 0.0], [side, 0.0], [side / 2, math.sqrt(3) * side / 2]])
    ends = []
    for i in range(3):
        guide = 2 * math.pi * i / 3
        s, theta, phi = q[..., 2 * i], q[..., 2 * i + 1], q[..., 6 + i]
        x = vertices[i, 0] + s * math.cos(guide) + l1 * np.cos(guide + theta) + l2 * np.cos(phi)
        y = vertices[i, 1] + s * math.sin(guide) + l1 * np.sin(guide + theta) + l2 * np.sin(phi)
        ends.append(np.stack([x, y], axis=-1))
    return np.stack(ends, axis=-2)


def _platform_vertices(pose, l3=0.5):
    gamma = np.array([-math.pi / 2, math.pi / 6, 5 * math.pi / 6])
    angle = pose[..., 2:3] + gamma
    return pose[..., None, :2] + l3 * np.stack([np.cos(angle), np.sin(angle)], axis=-1)


def test_structure(prrr):
    assert prrr.joint_names == tuple("s1 theta1 s2 theta2 s3 theta3 phi1 phi2 phi3 alpha".split())
    assert list(prrr.active) == [0, 1, 2, 3, 4, 5]
    assert prrr.task_names == ("x", "y", "alpha")
    assert prrr.n_loops == 4 and prrr.redundancy == 3
    np.testing.assert_array_equal(prrr.lower[:6], [0.2, 0.0] * 3)
    np.testing.assert_array_equal(prrr.upper[:6], [3.8, math.pi] * 3)
    assert np.all(np.isinf(prrr.lower[6:])) and np.all(np.isinf(prrr.upper[6:]))
    with pytest.raises(ConfigError, match="slider_margin"):
        MANIPULATORS.create("3-prrr[slider_margin=2.5]")


def test_closed_configurations_are_the_limb_kinematics(prrr, regular, rng):
    """Every limb ends at its platform vertex, computed independently of the model."""
    for q in (regular[None], _closed_configurations(prrr, rng)):
        assert np.max(np.abs(prrr.loop_closure(q))) < 1e-13
        np.testing.assert_allclose(_limb_ends(q), _platform_vertices(prrr.task(q)), atol=1e-12)
    centroid = np.array([2.0, 2.0 / math.sqrt(3)])
    np.testing.assert_allclose(prrr.task(regular), [*(centroid + [0.5, 0.25]), 0.0], atol=1e-14)
    assert np.all((regular >= prrr.lower + 0.2) & (regular <= prrr.upper - 0.2))
    # right-angled elbows: A_i D_i perpendicular to D_i B_i
    seg = dict(zip(prrr.segment_names, prrr.segment_points(regular), strict=True))
    for i in (1, 2, 3):
        proximal = np.diff(seg[f"proximal{i}"], axis=0)[0]
        distal = np.diff(seg[f"distal{i}"], axis=0)[0]
        assert proximal @ distal == pytest.approx(0.0, abs=1e-12)
    assert np.linalg.svd(prrr.active_task_jacobian(regular), compute_uv=False)[-1] > 0.5


def test_off_manifold_limb_kinematics(prrr, regular, rng):
    """Off the manifold the residuals are the gaps between limbs 2, 3 and the platform."""
    q = regular + rng.normal(scale=0.3, size=(6, 10))
    gap = _limb_ends(q) - _platform_vertices(prrr.task(q))
    np.testing.assert_allclose(gap[:, 0], 0.0, atol=1e-12)  # limb 1 defines the task point
    np.testing.assert_allclose(prrr.loop_closure(q), gap[:, 1:].reshape(6, 4), atol=1e-12)


def test_kinetic_energy_from_link_velocities(prrr, regular, rng):
    q = regular + rng.normal(scale=0.2, size=(5, 10))
    qd = rng.normal(size=(5, 10))
    h = 1e-6
    v = (prrr.body_com(q + h * qd) - prrr.body_com(q - h * qd)) / (2 * h)
    m = prrr.masses()
    mass, inertia, omega = [], [], []
    for body in prrr.spec.bodies:
        kind = body.name.rstrip("123")
        i = int(body.name[-1]) - 1 if kind != "platform" else None
        mass.append(m[kind])
        if kind == "slider":  # translates without turning
            inertia.append(0.0)
            omega.append(np.zeros(5))
        elif kind == "proximal":  # turns with the actuated joint on a translating slider
            inertia.append(m[kind] * 0.8**2 / 12)
            omega.append(qd[:, 2 * i + 1])
        elif kind == "distal":
            inertia.append(m[kind] * 0.8**2 / 12)
            omega.append(qd[:, 6 + i])
        else:
            inertia.append(m[kind] * 0.5**2 / 4)
            omega.append(qd[:, 9])
    mass, inertia, omega = np.array(mass), np.array(inertia), np.stack(omega, axis=-1)
    expected = 0.5 * np.sum(mass * np.sum(v**2, axis=-1) + inertia * omega**2, axis=-1)
    np.testing.assert_allclose(prrr.kinetic_energy(q, qd), expected, rtol=1e-8)


@pytest.mark.parametrize("trajectory", ["line", "circle"])
def test_default_trajectories_are_reachable(prrr, regular, trajectory):
    """Minimum-norm Newton continuation along the path stays closed, inside the limits,
    well conditioned and continuous."""
    path = TRAJECTORIES.create(trajectory).generate(prrr.task(regular))
    q = follow_path(prrr, path.x, regular)
    assert np.all((q >= prrr.lower + 0.1) & (q <= prrr.upper - 0.1))
    assert np.min(np.linalg.svd(prrr.active_task_jacobian(q), compute_uv=False)) > 0.5
