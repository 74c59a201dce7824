"""Tests that would catch a wrong thesis model: published data, derivatives, energy balance."""

from __future__ import annotations

import math

import numpy as np
import pytest
from dynamics_checks import energy_rate, manifold_task_jacobian, sinusoidal_motion


def _configurations(thesis, base, rng, count=16):
    """Closed configurations around ``base`` (random actuator offsets)."""
    out = []
    while len(out) < count:
        q = base.copy()
        q[thesis.active] += rng.normal(scale=[0.1, 0.2, 0.2, 0.1])
        assembly = thesis.assemble(q, free=thesis.passive)
        # an actuator draw outside the assembly region does not close: draw again
        if assembly.converged and np.max(np.abs(assembly.q - base)) < 1.0:
            out.append(assembly.q)
    return np.array(out)


def test_structure(thesis):
    assert thesis.joint_names == (
        "theta",
        "s1",
        "s2",
        "s3",
        "theta12",
        "theta3p",
        "theta06",
        "theta08",
    )
    assert [thesis.joint_names[i] for i in thesis.active] == ["theta", "s1", "s2", "s3"]
    assert thesis.task_names == ("x_c", "y_c")
    assert thesis.n_loops == 4
    assert thesis.redundancy == 2
    np.testing.assert_array_equal(thesis.lower[1:4], [3.2, 4.2, 3.2])
    np.testing.assert_array_equal(thesis.upper[1:4], [6.8, 8.8, 6.8])
    assert np.all(np.isinf(thesis.lower[[0, 4, 5, 6, 7]]))


def test_published_initial_configuration(thesis):
    q0 = thesis.initial_configuration()
    assert np.max(np.abs(thesis.loop_closure(q0))) < 3e-4
    np.testing.assert_allclose(thesis.task(q0), [4.5775, 6.4999], atol=1e-4)
    assert thesis.platform_angle(q0) == pytest.approx(math.pi / 12, abs=1e-5)


def test_masses_match_thesis(thesis):
    m = thesis.masses()
    expected = {
        "link1": 2.0,  # (7.38) L1 mu
        "cylinder1": 3.0,  # (7.39) 2 LC1 mu
        "piston1": 4.0,  # (7.40) 2 LP1 mu
        "piston2": 5.0,  # (7.41) 2 LP2 mu
        "cylinder2": 4.0,  # (7.42) 2 LC2 mu
        "piston3": 4.0,  # (7.43) 2 LP3 mu
        "cylinder3": 3.0,  # (7.44) 2 LC3 mu
        "platform": math.sqrt(3) / (2 * math.pi) * 2.0**2,  # (7.48)
    }
    for name, value in expected.items():
        assert m[name] == pytest.approx(value, rel=1e-12), name


def test_assembled_configuration_is_closed(thesis, thesis_closed):
    assert np.max(np.abs(thesis.loop_closure(thesis_closed))) < 1e-12
    np.testing.assert_allclose(thesis_closed, thesis.initial_configuration(), atol=5e-4)


def _central(fun, q, h=1e-6):
    cols = []
    for i in range(q.shape[-1]):
        dq = np.zeros(q.shape[-1])
        dq[i] = h
        cols.append((fun(q + dq) - fun(q - dq)) / (2 * h))
    return np.stack(cols, axis=-1)


def test_jacobians_match_finite_differences(thesis, thesis_closed, rng):
    q = thesis_closed + rng.normal(scale=0.3, size=(10, 8))  # off the manifold too
    np.testing.assert_allclose(
        thesis.task_jacobian(q), _central(thesis.task, q), rtol=1e-7, atol=1e-8
    )
    np.testing.assert_allclose(
        thesis.loop_closure_jacobian(q), _central(thesis.loop_closure, q), rtol=1e-7, atol=1e-8
    )
    grad = _central(lambda x: thesis.potential_energy(x)[..., None], q)[..., 0, :]
    np.testing.assert_allclose(thesis.gravity(q), grad, rtol=1e-7, atol=1e-7)


def test_bias_terms_match_finite_differences(thesis, thesis_closed, rng):
    q = thesis_closed + rng.normal(scale=0.3, size=(10, 8))
    qd = rng.normal(size=(10, 8))
    h = 1e-6
    for jac, bias in (
        (thesis.task_jacobian, thesis.task_bias),
        (thesis.loop_closure_jacobian, thesis.loop_closure_bias),
    ):
        jdot = (jac(q + h * qd) - jac(q - h * qd)) / (2 * h)
        expected = np.einsum("...ij,...j->...i", jdot, qd)
        np.testing.assert_allclose(bias(q, qd), expected, rtol=1e-6, atol=1e-7)


def test_kinetic_energy_from_link_velocities(thesis, thesis_closed, rng):
    """KE (7.66) rebuilt from finite-difference mass-centre velocities and (7.81)-(7.88)."""
    q = thesis_closed + rng.normal(scale=0.2, size=(6, 8))
    qd = rng.normal(size=(6, 8))
    h = 1e-6
    v = (thesis.body_com(q + h * qd) - thesis.body_com(q - h * qd)) / (2 * h)
    th, th12, th3p, th06, th08 = qd[:, 0], qd[:, 4], qd[:, 5], qd[:, 6], qd[:, 7]
    omega = np.stack([th, th + th12, th + th12, th + th12 + th3p, th06, th06, th08, th08], axis=-1)
    m = thesis.masses()
    p = thesis.params
    order = [
        "link1",
        "cylinder1",
        "piston1",
        "platform",
        "piston2",
        "cylinder2",
        "piston3",
        "cylinder3",
    ]
    lengths = [p["L1"], 2 * p["LC1"], 2 * p["LP1"], None, 2 * p["LP2"], 2 * p["LC2"]]
    lengths += [2 * p["LP3"], 2 * p["LC3"]]
    mass = np.array([m[k] for k in order])
    inertia = np.array(
        [
            m[k] * (L**2 if L is not None else p["Lp"] ** 2) / 12
            for k, L in zip(order, lengths, strict=False)
        ]
    )
    expected = 0.5 * np.sum(mass * np.sum(v**2, axis=-1) + inertia * omega**2, axis=-1)
    np.testing.assert_allclose(thesis.kinetic_energy(q, qd), expected, rtol=1e-8)
    mm = thesis.mass_matrix(q)
    np.testing.assert_allclose(mm, np.swapaxes(mm, -1, -2), atol=1e-12)
    assert np.all(np.linalg.eigvalsh(mm) > 0)


def test_platform_inertia_is_the_corrected_one(thesis, thesis_closed):
    """Spin the platform alone (only theta3p moves): KE = 1/2 (m d^2 + m Lp^2/12) w^2."""
    qd = np.zeros(8)
    qd[5] = 1.0
    m4 = thesis.masses()["platform"]
    lp = thesis.params["Lp"]
    arm = lp / math.sqrt(3)  # the centroid turns about vertex B1 at distance Lp/sqrt(3)
    expected = 0.5 * (m4 * arm**2 + m4 * lp**2 / 12)
    assert thesis.kinetic_energy(thesis_closed, qd) == pytest.approx(expected, rel=1e-12)


def test_closed_chain_maps(thesis, thesis_regular, rng):
    q = _configurations(thesis, thesis_regular, rng, count=5)
    w = thesis.velocity_map(q)
    np.testing.assert_allclose(thesis.loop_closure_jacobian(q) @ w, 0.0, atol=1e-10)
    # J (5.26) against finite differences along the manifold: move one actuator,
    # re-close the loops with the passive joints, watch the tip.
    jac = thesis.active_task_jacobian(q)
    np.testing.assert_allclose(jac, manifold_task_jacobian(thesis, q), rtol=1e-6, atol=1e-7)


def test_static_actuator_forces_are_the_energy_gradient(thesis, thesis_regular, rng):
    """At rest tau_a = dU/dq_a along the manifold (virtual work)."""
    q = _configurations(thesis, thesis_regular, rng, count=3)
    zero = np.zeros_like(q)
    tau = thesis.actuator_forces(q, zero, zero)
    h = 1e-6
    for b in range(len(q)):
        for col, joint in enumerate(thesis.active):
            plus, minus = q[b].copy(), q[b].copy()
            plus[joint] += h
            minus[joint] -= h
            plus = thesis.assemble(plus, free=thesis.passive, tol=1e-14).q
            minus = thesis.assemble(minus, free=thesis.passive, tol=1e-14).q
            fd = (thesis.potential_energy(plus) - thesis.potential_energy(minus)) / (2 * h)
            assert tau[b, col] == pytest.approx(fd, rel=1e-6, abs=1e-6)


def test_power_equals_rate_of_total_energy(thesis, thesis_regular, rng):
    """Along a smooth closed-chain motion, tau_a . qd_a = d(KE + PE)/dt (frictionless)."""
    amp = rng.uniform(0.05, 0.2, size=4)
    freq = rng.uniform(0.5, 1.5, size=4)
    phase = rng.uniform(0, 2 * np.pi, size=4)
    state = sinusoidal_motion(thesis, thesis_regular, amp, freq, phase)
    for t in rng.uniform(0, 5, size=5):
        power = float(thesis.power(*state(t)))
        assert power == pytest.approx(energy_rate(thesis, state, t), rel=1e-6, abs=1e-8)


def test_batch_evaluation_matches_pointwise(thesis, thesis_closed, rng):
    q = thesis_closed + rng.normal(scale=0.3, size=(4, 3, 8))
    qd = rng.normal(size=(4, 3, 8))
    batch = thesis.coriolis(q, qd)
    assert batch.shape == (4, 3, 8)
    np.testing.assert_allclose(batch[2, 1], thesis.coriolis(q[2, 1], qd[2, 1]), rtol=1e-13)
    assert thesis.mass_matrix(q).shape == (4, 3, 8, 8)
    assert thesis.potential_energy(q).shape == (4, 3)


def test_segments_draw_the_closed_mechanism(thesis, thesis_closed, rng):
    pts = thesis.segment_points(thesis_closed)
    names = thesis.segment_names
    assert pts.shape == (len(names), 2, 2)
    seg = dict(zip(names, pts, strict=True))
    np.testing.assert_allclose(seg["link1"][0], [0.0, 0.0])
    # the pistons end on the platform's vertices, and the platform closes
    np.testing.assert_allclose(seg["piston2"][1], seg["platform12"][1], atol=1e-12)
    np.testing.assert_allclose(seg["piston3"][1], seg["platform23"][1], atol=1e-12)
    np.testing.assert_allclose(seg["platform31"][1], seg["platform12"][0], atol=1e-12)
    # the platform's centroid is the tip
    centroid = np.mean([seg["platform12"][0], seg["platform12"][1], seg["platform23"][1]], axis=0)
    np.testing.assert_allclose(centroid, thesis.task(thesis_closed), atol=1e-12)
    # cylinder lengths are 2 LC_i, pistons 2 LP_i
    assert np.linalg.norm(np.diff(seg["cylinder2"], axis=0)) == pytest.approx(4.0)
    assert np.linalg.norm(np.diff(seg["piston2"], axis=0)) == pytest.approx(5.0)
    q = thesis_closed + rng.normal(scale=0.2, size=(3, 8))
    jac = thesis.segment_jacobians(q)
    h = 1e-6
    for i in range(8):
        dq = np.zeros(8)
        dq[i] = h
        fd = (thesis.segment_points(q + dq) - thesis.segment_points(q - dq)) / (2 * h)
        np.testing.assert_allclose(jac[..., i], fd, rtol=1e-7, atol=1e-8)
