"""The thesis model: the kit's checks, and the published data no generic check knows.

The kit checks the derivatives off the manifold (offsets of 0.3 about the published
configuration) and along it (closed configurations about a well-conditioned one,
:func:`conftest.regular_configuration`), as tightly as these tests did before it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import regular_configuration

from rrbench.manipulators.thesis_planar_4dof import ThesisPlanar4DOF
from rrbench.testing import BUILTIN_TOLERANCES, parametrize_with_checks

#: Off the manifold 0.3 about the published configuration; on it, five closed
#: configurations 0.15 about the regular one, whose power motion reaches 0.2.
KIT = dict(amplitude=0.3, samples=10, manifold_amplitude=0.15, manifold_samples=5, motions=1)
TOLERANCES = {**BUILTIN_TOLERANCES, "batches": (1e-13, 0.0), "velocity map": (1e-6, 1e-10)}


@parametrize_with_checks(
    ThesisPlanar4DOF,
    base=regular_configuration,
    motion=(0.05, 0.2),
    times=5,
    tolerances=TOLERANCES,
    **KIT,
)
def test_kit(check):
    check()


def test_structure(thesis):
    assert thesis.joint_names == tuple("theta s1 s2 s3 theta12 theta3p theta06 theta08".split())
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


def test_platform_inertia_is_the_corrected_one(thesis, thesis_closed):
    """Spin the platform alone (only theta3p moves): KE = 1/2 (m d^2 + m Lp^2/12) w^2."""
    qd = np.zeros(8)
    qd[5] = 1.0
    m4 = thesis.masses()["platform"]
    lp = thesis.params["Lp"]
    arm = lp / math.sqrt(3)  # the centroid turns about vertex B1 at distance Lp/sqrt(3)
    expected = 0.5 * (m4 * arm**2 + m4 * lp**2 / 12)
    assert thesis.kinetic_energy(thesis_closed, qd) == pytest.approx(expected, rel=1e-12)


def test_segments_draw_the_closed_mechanism(thesis, thesis_closed):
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
