"""The derivation (bench/model.py) and the plugin maps (bench/manipulator.py) on small models.

A planar 2R arm of thin uniform rods is checked against its textbook closed forms;
a four-bar linkage (one loop) runs the kit's closed-chain checks along its manifold at
five crank angles a turn apart. Neither class is registered in the global registry.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp

from rrbench.manipulator import MANIPULATORS, Manipulator
from rrbench.model import Body, Joint, ManipulatorSpec
from rrbench.params import GRAVITY, LENGTH, MASS, Param
from rrbench.testing import check_params, iter_manipulator_checks, parametrize_with_checks


class Arm2R(Manipulator):
    """Planar serial 2R arm; joint 2 is relative to link 1; tip task (x, y)."""

    name = "test-2r"
    parameters = {
        "l1": Param(1.3, LENGTH),
        "l2": Param(0.8, LENGTH),
        "m1": Param(2.0, MASS),
        "m2": Param(1.5, MASS),
        "g": Param(9.81, GRAVITY),
    }

    def describe(self) -> ManipulatorSpec:
        p = self.params
        q1, q2 = sp.symbols("q1 q2")
        l1, l2, m1, m2 = (p[k] for k in ("l1", "l2", "m1", "m2"))

        def e(angle):
            return sp.Matrix([sp.cos(angle), sp.sin(angle)])

        elbow = l1 * e(q1)
        tip = elbow + l2 * e(q1 + q2)
        bodies = (
            Body("link1", m1, tuple(l1 / 2 * e(q1)), m1 * l1**2 / 12, angle=q1),
            Body("link2", m2, tuple(elbow + l2 / 2 * e(q1 + q2)), m2 * l2**2 / 12, angle=q1 + q2),
        )
        return ManipulatorSpec(
            joints=(
                Joint("q1", "revolute", True),
                Joint("q2", "revolute", True, -3.0, 3.0),
            ),
            symbols=(q1, q2),
            task_names=("x", "y"),
            task=tuple(tip),
            bodies=bodies,
            gravity=(0.0, -p["g"]),
        )

    def initial_configuration(self) -> np.ndarray:
        return np.array([0.3, 0.9])


class Arm2RX(Arm2R):
    """The same arm with only the tip's x coordinate as task: redundancy 1."""

    name = "test-2r-x"

    def describe(self) -> ManipulatorSpec:
        spec = super().describe()
        return ManipulatorSpec(
            joints=spec.joints,
            symbols=spec.symbols,
            task_names=("x",),
            task=(spec.task[0],),
            bodies=spec.bodies,
            gravity=spec.gravity,
        )


class FourBar(Manipulator):
    """Crank-rocker four-bar: ground O-D, crank O-A (active q1), coupler A-B, rocker D-B.

    q1 is the crank angle, q2 the coupler angle relative to the crank and q3 the
    rocker angle at D; the task is a coupler point P (off the coupler line).
    """

    name = "test-four-bar"
    parameters = {
        "a": Param(1.0, LENGTH),
        "b": Param(3.5, LENGTH),
        "c": Param(3.0, LENGTH),
        "d": Param(4.0, LENGTH),
        "m": Param(1.0, MASS),
        "g": Param(9.81, GRAVITY),
    }

    def describe(self) -> ManipulatorSpec:
        p = self.params
        q1, q2, q3 = sp.symbols("q1 q2 q3")
        a, b, c, d, m = (p[k] for k in ("a", "b", "c", "d", "m"))

        def e(angle):
            return sp.Matrix([sp.cos(angle), sp.sin(angle)])

        pa = a * e(q1)
        coupler = q1 + q2
        pb = pa + b * e(coupler)
        ground = sp.Matrix([d, 0])
        point = pa + b / 2 * e(coupler) + 0.7 * e(coupler + sp.pi / 2)
        loop = pb - ground - c * e(q3)

        def rod(name, com, angle, length):
            return Body(name, m * length, tuple(com), m * length**3 / 12, angle=angle)

        return ManipulatorSpec(
            joints=(
                Joint("q1", "revolute", True),
                Joint("q2", "revolute", False),
                Joint("q3", "revolute", False),
            ),
            symbols=(q1, q2, q3),
            task_names=("x_p", "y_p"),
            task=tuple(point),
            loop_closure=tuple(loop),
            bodies=(
                rod("crank", a / 2 * e(q1), q1, a),
                rod("coupler", pa + b / 2 * e(coupler), coupler, b),
                rod("rocker", ground + c / 2 * e(q3), q3, c),
            ),
            gravity=(0.0, -p["g"]),
        )

    def initial_configuration(self) -> np.ndarray:
        return np.array([1.0, 1.0, 1.9])


@pytest.fixture(scope="module")
def arm():
    return Arm2R()


@pytest.fixture(scope="module")
def four_bar():
    return FourBar()


CRANKS = (0.3, 1.0, 2.0, 3.5, 5.0)


def closed_four_bar(four_bar):
    """Closed configurations of the four-bar at the crank angles ``CRANKS``: the closed
    form of one assembly branch, perturbed, then re-closed by ``assemble``."""
    p = four_bar.params
    out = []
    for crank in CRANKS:
        pa = p["a"] * np.array([math.cos(crank), math.sin(crank)])
        to_ground = np.array([p["d"], 0.0]) - pa
        r = np.hypot(*to_ground)
        gamma = math.acos((p["b"] ** 2 + r**2 - p["c"] ** 2) / (2 * p["b"] * r))
        alpha = math.atan2(to_ground[1], to_ground[0]) + gamma
        pb = pa + p["b"] * np.array([math.cos(alpha), math.sin(alpha)])
        rocker = math.atan2(pb[1], pb[0] - p["d"])
        q = np.array([crank, alpha - crank + 0.05, rocker - 0.05])
        assert np.max(np.abs(four_bar.loop_closure(q))) > 1e-2
        assembly = four_bar.assemble(q, free=four_bar.passive)
        assert assembly.converged
        assert abs(assembly.q[1] - (alpha - crank)) < 1e-9
        out.append(assembly.q)
    return np.array(out)


@pytest.fixture(scope="module")
def four_bar_closed(four_bar):
    return closed_four_bar(four_bar)


@parametrize_with_checks(Arm2R, Arm2RX)
def test_kit(check):
    check()


#: The four-bar is no plugin (a 2-D task on one degree of freedom, an initial
#: configuration that does not close): every kit check but those two.
FOUR_BAR_CHECKS = [
    check
    for check in iter_manipulator_checks(
        FourBar,
        base=closed_four_bar,
        manifold_samples=len(CRANKS),
        tolerances={
            "velocity map": (1e-6, 1e-12),
            "active task jacobian": (1e-6, 1e-8),
            "static forces": (1e-6, 1e-7),
        },
    )
    if check.name not in ("joints", "loop closure")
]


@pytest.mark.parametrize("check", check_params(FOUR_BAR_CHECKS))
def test_kit_four_bar(check):
    check()


def _arm_states(rng, shape=(4,)):
    q = rng.uniform(-math.pi, math.pi, size=shape + (2,))
    qd = rng.normal(size=shape + (2,))
    qdd = rng.normal(size=shape + (2,))
    return q, qd, qdd


# -- 2R arm against closed forms -------------------------------------------------------


def test_test_models_are_not_registered():
    assert "test-2r" not in MANIPULATORS
    assert "test-four-bar" not in MANIPULATORS


def test_arm_structure(arm):
    assert arm.joint_names == ("q1", "q2")
    assert arm.task_names == ("x", "y")
    assert arm.n_joints == 2 and arm.task_dim == 2 and arm.n_loops == 0
    np.testing.assert_array_equal(arm.active, [0, 1])
    assert arm.passive.size == 0
    np.testing.assert_array_equal(arm.lower, [-math.inf, -3.0])
    np.testing.assert_array_equal(arm.upper, [math.inf, 3.0])


def test_redundancy():
    assert Arm2R().redundancy == 0
    assert Arm2RX().redundancy == 1
    assert FourBar().redundancy == 3 - 2 - 2


def test_arm_task_and_jacobian(arm, rng):
    p = arm.params
    l1, l2 = p["l1"], p["l2"]
    q, _, _ = _arm_states(rng, shape=(3, 2))
    q1, q2 = q[..., 0], q[..., 1]
    c1, s1 = np.cos(q1), np.sin(q1)
    c12, s12 = np.cos(q1 + q2), np.sin(q1 + q2)
    x = np.stack([l1 * c1 + l2 * c12, l1 * s1 + l2 * s12], axis=-1)
    jac = np.empty((3, 2, 2, 2))
    jac[..., 0, 0] = -l1 * s1 - l2 * s12
    jac[..., 0, 1] = -l2 * s12
    jac[..., 1, 0] = l1 * c1 + l2 * c12
    jac[..., 1, 1] = l2 * c12
    np.testing.assert_allclose(arm.task(q), x, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(arm.task_jacobian(q), jac, rtol=1e-13, atol=1e-14)


def test_arm_task_bias(arm, rng):
    """xdd = J qdd + Jdot qd, with Jdot qd in closed form."""
    p = arm.params
    l1, l2 = p["l1"], p["l2"]
    q, qd, _ = _arm_states(rng)
    q1, q2 = q[..., 0], q[..., 1]
    w1, w12 = qd[..., 0], qd[..., 0] + qd[..., 1]
    bias = np.stack(
        [
            -l1 * np.cos(q1) * w1**2 - l2 * np.cos(q1 + q2) * w12**2,
            -l1 * np.sin(q1) * w1**2 - l2 * np.sin(q1 + q2) * w12**2,
        ],
        axis=-1,
    )
    np.testing.assert_allclose(arm.task_bias(q, qd), bias, rtol=1e-12, atol=1e-13)


def _closed_form_mass_matrix(p, q):
    l1, l2, m1, m2 = p["l1"], p["l2"], p["m1"], p["m2"]
    c2 = np.cos(q[..., 1])
    m = np.empty(q.shape[:-1] + (2, 2))
    m[..., 0, 0] = m1 * l1**2 / 3 + m2 * (l1**2 + l2**2 / 3 + l1 * l2 * c2)
    m[..., 0, 1] = m[..., 1, 0] = m2 * (l2**2 / 3 + l1 * l2 * c2 / 2)
    m[..., 1, 1] = m2 * l2**2 / 3
    return m


def _closed_form_gravity(p, q):
    l1, l2, m1, m2, g = p["l1"], p["l2"], p["m1"], p["m2"], p["g"]
    c1, c12 = np.cos(q[..., 0]), np.cos(q[..., 0] + q[..., 1])
    return np.stack(
        [(m1 * l1 / 2 + m2 * l1) * g * c1 + m2 * l2 / 2 * g * c12, m2 * l2 / 2 * g * c12], axis=-1
    )


def _closed_form_coriolis(p, q, qd):
    h = p["m2"] * p["l1"] * p["l2"] * np.sin(q[..., 1])
    qd1, qd2 = qd[..., 0], qd[..., 1]
    return np.stack([-h * (qd1 * qd2 + qd2**2 / 2), h * qd1**2 / 2], axis=-1)


def test_arm_mass_matrix(arm, rng):
    q, _, _ = _arm_states(rng, shape=(3, 2))
    np.testing.assert_allclose(
        arm.mass_matrix(q), _closed_form_mass_matrix(arm.params, q), rtol=1e-13, atol=1e-14
    )


def test_arm_gravity_and_potential(arm, rng):
    p = arm.params
    q, _, _ = _arm_states(rng)
    np.testing.assert_allclose(arm.gravity(q), _closed_form_gravity(p, q), rtol=1e-13, atol=1e-13)
    height = (p["m1"] * p["l1"] / 2 + p["m2"] * p["l1"]) * np.sin(q[..., 0])
    height += p["m2"] * p["l2"] / 2 * np.sin(q[..., 0] + q[..., 1])
    np.testing.assert_allclose(arm.potential_energy(q), p["g"] * height, rtol=1e-13, atol=1e-13)


def test_arm_coriolis(arm, rng):
    q, qd, _ = _arm_states(rng, shape=(3, 2))
    np.testing.assert_allclose(
        arm.coriolis(q, qd), _closed_form_coriolis(arm.params, q, qd), rtol=1e-12, atol=1e-13
    )


def test_arm_kinetic_energy_and_body_coms(arm, rng):
    p = arm.params
    q, qd, _ = _arm_states(rng)
    ke = 0.5 * np.einsum("...i,...ij,...j->...", qd, _closed_form_mass_matrix(p, q), qd)
    np.testing.assert_allclose(arm.kinetic_energy(q, qd), ke, rtol=1e-13)
    com = arm.body_com(q)
    assert com.shape == (4, 2, 2)
    np.testing.assert_allclose(
        com[:, 0], p["l1"] / 2 * np.stack([np.cos(q[:, 0]), np.sin(q[:, 0])], -1)
    )


def test_serial_chain_maps(arm, rng):
    q, qd, qdd = _arm_states(rng)
    w = arm.velocity_map(q)
    assert w.shape == (4, 2, 2)
    np.testing.assert_array_equal(w, np.broadcast_to(np.eye(2), w.shape))
    np.testing.assert_array_equal(arm.active_task_jacobian(q), arm.task_jacobian(q))
    assert arm.loop_closure(q).shape == (4, 0)
    assert arm.loop_closure_jacobian(q).shape == (4, 0, 2)
    assert arm.loop_closure_bias(q, qd).shape == (4, 0)
    np.testing.assert_array_equal(arm.constraint_jacobian(q), arm.task_jacobian(q))


def test_serial_actuator_forces_and_power(arm, rng):
    p = arm.params
    q, qd, qdd = _arm_states(rng)
    m = _closed_form_mass_matrix(p, q)
    tau = (
        np.einsum("...ij,...j->...i", m, qdd)
        + _closed_form_coriolis(p, q, qd)
        + _closed_form_gravity(p, q)
    )
    np.testing.assert_allclose(arm.actuator_forces(q, qd, qdd), tau, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(arm.power(q, qd, qdd), np.sum(tau * qd, axis=-1), rtol=1e-12)


def test_actuator_forces_at_rest_are_the_static_ones(four_bar, four_bar_closed, rng, monkeypatch):
    """At rest tau_a = W^T G exactly (M qdd + C qd = 0 is not evaluated), with the shape of
    the broadcast states; a batch with one moving state takes the whole formula."""
    model, q = four_bar, four_bar_closed[:3]
    zero = np.zeros_like(q)
    static = np.einsum("...ji,...j->...i", model.velocity_map(q), model.gravity(q))
    np.testing.assert_array_equal(model.actuator_forces(q, zero, zero), static)
    assert model.actuator_forces(q[0], zero, zero).shape == static.shape
    qdd = zero.copy()
    qdd[1] = rng.normal(size=q.shape[1])
    moving = model.actuator_forces(q, zero, qdd)
    np.testing.assert_array_equal(moving[[0, 2]], static[[0, 2]])
    assert not np.allclose(moving[1], static[1])
    monkeypatch.setattr(type(model), "mass_matrix", lambda self, q: 1 / 0)
    monkeypatch.setattr(type(model), "coriolis", lambda self, q, qd: 1 / 0)
    np.testing.assert_array_equal(model.actuator_forces(q, zero, zero), static)


def test_arm_assemble_reaches_a_task_point(arm):
    target = np.array([1.2, 0.9])  # |target| = 1.5, inside the annulus [0.5, 2.1]
    assembly = arm.assemble(arm.initial_configuration(), target=target)
    assert assembly.converged
    assert assembly.residual <= 1e-12
    np.testing.assert_allclose(arm.task(assembly.q), target, atol=1e-12)
    # elbow angle from the law of cosines (same branch as the start, q2 > 0)
    l1, l2 = arm.params["l1"], arm.params["l2"]
    c2 = (target @ target - l1**2 - l2**2) / (2 * l1 * l2)
    assert math.cos(assembly.q[1]) == pytest.approx(c2, abs=1e-10)
    # from a configuration already there it takes no iteration
    again = arm.assemble(assembly.q, target=target)
    assert again.converged and again.iterations == 0


def test_arm_assemble_unreachable_point_does_not_converge(arm):
    assembly = arm.assemble(arm.initial_configuration(), target=np.array([5.0, 0.0]))
    assert not assembly.converged
    assert assembly.residual > 1.0


# -- ManipulatorSpec and Joint validation ----------------------------------------------


def _joints(names=("q1", "q2", "q3"), actuated=(True, False, False)):
    kinds = ("revolute", "revolute", "prismatic")
    return tuple(Joint(*j) for j in zip(names, kinds, actuated, strict=True))


def _spec(**overrides):
    q1, q2, q3 = sp.symbols("q1 q2 q3")
    args = dict(
        joints=(
            Joint("q1", "revolute", True),
            Joint("q2", "revolute", False),
            Joint("q3", "prismatic", False),
        ),
        symbols=(q1, q2, q3),
        task_names=("x",),
        task=(q1 + q2,),
        loop_closure=(q2 - q3, q1 - q3),
    )
    args.update(overrides)
    return ManipulatorSpec(**args)


def test_valid_spec():
    spec = _spec()
    assert len(spec.joints) == 3


def test_spec_mobility_mismatch():
    with pytest.raises(ValueError, match="mobility"):
        _spec(loop_closure=(sp.Symbol("q2"),))
    with pytest.raises(ValueError, match="mobility"):
        _spec(joints=_joints(actuated=(True, True, False)))


def test_spec_duplicate_joint_names():
    with pytest.raises(ValueError, match="unique"):
        _spec(joints=_joints(names=("q1", "q2", "q2")))


def test_spec_symbol_count_and_body_dimension():
    with pytest.raises(ValueError, match="symbol"):
        _spec(symbols=sp.symbols("q1 q2"))
    q1 = sp.Symbol("q1")
    body = Body("b", 1.0, (q1, 0.0, 0.0), 1.0, angle=q1)
    with pytest.raises(ValueError, match="dimension"):
        _spec(bodies=(body,))


@pytest.mark.parametrize(
    ("lower", "upper"), [(1.0, 1.0), (2.0, 1.0), (math.inf, math.inf), (0.0, -math.inf)]
)
def test_joint_limits_must_be_ordered(lower, upper):
    with pytest.raises(ValueError, match="lower limit"):
        Joint("j", "revolute", True, lower, upper)


def test_joint_limits_nan_is_rejected():
    with pytest.raises(ValueError):
        Joint("j", "prismatic", True, math.nan, 1.0)


@pytest.mark.parametrize("kind", ["spherical", "Revolute", "", "prism"])
def test_joint_kind_is_checked(kind):
    with pytest.raises(ValueError, match="kind"):
        Joint("j", kind, True)


def test_joint_defaults_are_unlimited():
    joint = Joint("j", "prismatic", False)
    assert joint.lower == -math.inf and joint.upper == math.inf


# -- four-bar: a closed chain ----------------------------------------------------------


def test_four_bar_structure(four_bar):
    assert four_bar.n_loops == 2
    np.testing.assert_array_equal(four_bar.active, [0])
    np.testing.assert_array_equal(four_bar.passive, [1, 2])


def test_four_bar_assembly_closes_the_loop(four_bar, four_bar_closed):
    np.testing.assert_allclose(four_bar.loop_closure(four_bar_closed), 0.0, atol=1e-12)
    # free=passive keeps the crank where it was put
    np.testing.assert_array_equal(four_bar_closed[:, 0], CRANKS)


# -- known bug -------------------------------------------------------------------------


class OneJoint(Manipulator):
    """A single revolute joint whose tip is the task: the smallest serial chain."""

    name = "test-1r"

    def describe(self) -> ManipulatorSpec:
        q = sp.Symbol("q")
        return ManipulatorSpec(
            joints=(Joint("q", "revolute", True),),
            symbols=(q,),
            task_names=("x", "y"),
            task=(sp.cos(q), sp.sin(q)),
        )

    def initial_configuration(self) -> np.ndarray:
        return np.array([0.3])


def test_single_joint_jacobian_keeps_its_joint_axis():
    model = OneJoint()
    q = np.array([[0.3], [1.1]])
    assert model.task_jacobian(q).shape == (2, 2, 1)
    np.testing.assert_allclose(
        model.active_task_jacobian(q)[:, :, 0], np.stack([-np.sin(q[:, 0]), np.cos(q[:, 0])], -1)
    )
