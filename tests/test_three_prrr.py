"""Tests that would catch a wrong 3-PRRR (triangle) model: geometry, derivatives, energy, reach."""

from __future__ import annotations

import math

import numpy as np
import pytest
from dynamics_checks import energy_rate, manifold_task_jacobian, sinusoidal_motion

from bench.errors import ConfigError
from bench.manipulator import MANIPULATORS
from bench.trajectory import TRAJECTORIES


@pytest.fixture(scope="module")
def prrr():
    return MANIPULATORS.create("3-prrr")


@pytest.fixture(scope="module")
def regular(prrr):
    return prrr.initial_configuration()


def _closed_configurations(model, rng, count=8):
    """Closed configurations near the initial one: pose and sliders perturbed."""
    q0 = model.initial_configuration()
    pose = model.task(q0) + rng.normal(scale=[0.15, 0.15, 0.1], size=(4 * count, 3))
    sliders = q0[[0, 2, 4]] + rng.normal(scale=0.1, size=(4 * count, 3))
    q = model.from_sliders(pose, sliders, np.ones(3))
    q = q[np.all(np.isfinite(q), axis=-1)][:count]  # every limb reaches its vertex
    assert len(q) == count
    return q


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


def _central(fun, q, h=1e-6):
    cols = []
    for i in range(q.shape[-1]):
        dq = np.zeros(q.shape[-1])
        dq[i] = h
        cols.append((fun(q + dq) - fun(q - dq)) / (2 * h))
    return np.stack(cols, axis=-1)


def test_structure(prrr):
    assert prrr.joint_names == (
        "s1",
        "theta1",
        "s2",
        "theta2",
        "s3",
        "theta3",
        "phi1",
        "phi2",
        "phi3",
        "alpha",
    )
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


def test_jacobians_match_finite_differences(prrr, regular, rng):
    q = regular + rng.normal(scale=0.3, size=(8, 10))
    np.testing.assert_allclose(prrr.task_jacobian(q), _central(prrr.task, q), rtol=1e-7, atol=1e-8)
    np.testing.assert_allclose(
        prrr.loop_closure_jacobian(q), _central(prrr.loop_closure, q), rtol=1e-7, atol=1e-8
    )
    grad = _central(lambda x: prrr.potential_energy(x)[..., None], q)[..., 0, :]
    np.testing.assert_allclose(prrr.gravity(q), grad, rtol=1e-7, atol=1e-7)
    qd = rng.normal(size=(8, 10))
    h = 1e-6
    for jac, bias in (
        (prrr.task_jacobian, prrr.task_bias),
        (prrr.loop_closure_jacobian, prrr.loop_closure_bias),
    ):
        jdot = (jac(q + h * qd) - jac(q - h * qd)) / (2 * h)
        expected = np.einsum("...ij,...j->...i", jdot, qd)
        np.testing.assert_allclose(bias(q, qd), expected, rtol=1e-6, atol=1e-7)
    seg_jac = prrr.segment_jacobians(q)
    for i in range(10):
        dq = np.zeros(10)
        dq[i] = h
        fd = (prrr.segment_points(q + dq) - prrr.segment_points(q - dq)) / (2 * h)
        np.testing.assert_allclose(seg_jac[..., i], fd, rtol=1e-7, atol=1e-8)


def test_closed_chain_jacobian_along_the_manifold(prrr, rng):
    q = _closed_configurations(prrr, rng, count=3)
    jac = prrr.active_task_jacobian(q)
    np.testing.assert_allclose(jac, manifold_task_jacobian(prrr, q), rtol=1e-6, atol=1e-7)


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
    mm = prrr.mass_matrix(q)
    np.testing.assert_allclose(mm, np.swapaxes(mm, -1, -2), atol=1e-12)
    assert np.all(np.linalg.eigvalsh(mm) > 0)


def test_power_equals_rate_of_total_energy(prrr, regular, rng):
    amp = rng.uniform(0.05, 0.15, size=6)
    freq = rng.uniform(0.5, 1.5, size=6)
    phase = rng.uniform(0, 2 * np.pi, size=6)
    state = sinusoidal_motion(prrr, regular, amp, freq, phase)
    for t in rng.uniform(0, 5, size=4):
        power = float(prrr.power(*state(t)))
        assert power == pytest.approx(energy_rate(prrr, state, t), rel=1e-6, abs=1e-8)


@pytest.mark.parametrize("trajectory", ["line", "circle"])
def test_default_trajectories_are_reachable(prrr, regular, trajectory):
    """Minimum-norm Newton continuation along the path stays closed, inside the limits,
    well conditioned and continuous."""
    path = TRAJECTORIES.create(trajectory).generate(prrr.task(regular))
    q = regular
    for x in path.x:
        assembly = prrr.assemble(q, target=x)
        assert assembly.converged
        assert np.max(np.abs(assembly.q - q)) < 0.1
        q = assembly.q
        assert np.all((q >= prrr.lower + 0.1) & (q <= prrr.upper - 0.1))
        assert np.linalg.svd(prrr.active_task_jacobian(q), compute_uv=False)[-1] > 0.5
