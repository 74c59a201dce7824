"""The `urdf` manipulator on Pinocchio: the kit, the Panda against `panda-7dof`, loading rules."""

from __future__ import annotations

import math
import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from conftest import registered_model

from rrbench.errors import ConfigError, Refused
from rrbench.manipulator import MANIPULATORS
from rrbench.testing import check_manipulator, parametrize_with_checks

pin = pytest.importorskip("pinocchio", reason="the robots extra is not installed")

from rrbench.manipulators.urdf import (  # noqa: E402
    ROBOTS,
    Urdf,
    pose_error,
    robots_root,
    zyx_angles,
    zyx_rotation,
)

#: The Panda's hand, fingers and tool point: what example-robot-data's URDF adds to the arm
#: of Gaz et al.'s identification, which ends at the flange (panda_link8).
HAND = {"panda_hand", "panda_leftfinger", "panda_rightfinger", "panda_hand_tcp"}


def _panda_xml():
    return ET.parse(robots_root() / ROBOTS["panda"][0]).getroot()


def _write(root, path):
    ET.ElementTree(root).write(path)
    return path


urdf_panda = registered_model("urdf[robot=panda,frame=panda_link8]", "urdf_panda")
urdf_panda_pose = registered_model(
    "urdf[robot=panda,frame=panda_link8,task=pose]", "urdf_panda_pose"
)


@pytest.fixture(scope="module")
def arm_only(tmp_path_factory):
    """example-robot-data's Panda without the hand: the arm Gaz et al. identified."""
    root = _panda_xml()
    for element in list(root):
        child = element.find("child")
        if (element.tag == "link" and element.get("name") in HAND) or (
            element.tag == "joint" and child is not None and child.get("link") in HAND
        ):
            root.remove(element)
    path = _write(root, tmp_path_factory.mktemp("arm") / "panda_arm.urdf")
    return MANIPULATORS.create(f"urdf[path={path},frame=panda_link8]")


def _inside(model, rng, count):
    return rng.uniform(model.lower + 0.05, model.upper - 0.05, size=(count, model.n_joints))


# -- the kit -----------------------------------------------------------------------------------


#: The kit on the default Panda and a robot of each kind of chain.
KIT_VARIANTS = (
    "urdf",
    "urdf[task=pose]",
    "urdf[robot=ur5,task=pose]",
    "urdf[robot=kinova,task=pose]",  # continuous joints
    "urdf[robot=tiago,task=pose]",  # a prismatic torso, a mobile base locked
    "urdf[robot=baxter]",  # a tree: the other arm and the head locked
)


@parametrize_with_checks(*KIT_VARIANTS)
def test_kit(check):
    check()


def test_every_listed_robot_loads_with_its_default_frame():
    for robot in ROBOTS:
        model = MANIPULATORS.create(f"urdf[robot={robot}]")
        q0 = model.initial_configuration()
        assert model.n_joints >= 5 and model.task(q0).shape == (3,), robot
        assert np.all(np.isfinite(model.mass_matrix(q0))), robot


# -- the Panda of example-robot-data against panda-7dof ------------------------------------------


def test_forward_kinematics_and_jacobian_equal_panda_7dof(urdf_panda, rng):
    """The URDF's joint origins are Franka's modified DH frames: the flange agrees to 1e-9."""
    panda = MANIPULATORS.create("panda-7dof")
    q = _inside(panda, rng, 50)
    assert urdf_panda.joint_names == tuple(f"panda_joint{i}" for i in range(1, 8))
    np.testing.assert_array_equal(urdf_panda.lower, panda.lower)
    np.testing.assert_array_equal(urdf_panda.upper, panda.upper)
    np.testing.assert_allclose(urdf_panda.task(q), panda.task(q), rtol=0, atol=1e-9)
    np.testing.assert_allclose(
        urdf_panda.task_jacobian(q), panda.task_jacobian(q), rtol=0, atol=1e-9
    )
    qd = rng.normal(size=q.shape)
    np.testing.assert_allclose(
        urdf_panda.task_bias(q, qd), panda.task_bias(q, qd), rtol=0, atol=1e-9
    )


def test_pose_equals_panda_7dof(urdf_panda_pose, rng):
    """The same flange rotation, and the same angular velocity Jacobian, from either model.

    The two pose tasks use the same ZYX angles, each relative to its own initial
    flange rotation, so the rotations R_ref R_zyx(angles) are compared.
    """
    panda = MANIPULATORS.create("panda-7dof[task=pose]")
    ref7 = np.diag([1.0, -1.0, -1.0])  # panda-7dof's R_ref = Rot_x(pi)
    q = _inside(panda, rng, 50)
    x_urdf, x_7 = urdf_panda_pose.task(q), panda.task(q)
    np.testing.assert_allclose(x_urdf[:, :3], x_7[:, :3], rtol=0, atol=1e-9)
    rot_urdf = urdf_panda_pose.reference_rotation @ zyx_rotation(x_urdf[:, 3:])
    np.testing.assert_allclose(rot_urdf, ref7 @ zyx_rotation(x_7[:, 3:]), rtol=0, atol=1e-9)
    np.testing.assert_allclose(
        urdf_panda_pose.frame_transform(q)[:, :3, :3], rot_urdf, rtol=0, atol=1e-12
    )

    def omega_jacobian(ref, x, jac):
        """omega = R_ref E(angles) (angle rates): the angular rows in base axes."""
        yaw, pitch = x[:, 3], x[:, 4]
        cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
        zero, one = np.zeros_like(yaw), np.ones_like(yaw)
        e = np.stack(
            [
                np.stack([zero, -sy, cy * cp], -1),
                np.stack([zero, cy, sy * cp], -1),
                np.stack([one, zero, -sp], -1),
            ],
            -2,
        )
        return ref @ e @ jac[:, 3:, :]

    ref = urdf_panda_pose.reference_rotation
    w_urdf = omega_jacobian(ref, x_urdf, urdf_panda_pose.task_jacobian(q))
    w_7 = omega_jacobian(ref7, x_7, panda.task_jacobian(q))
    np.testing.assert_allclose(w_urdf, w_7, rtol=0, atol=1e-9)
    # and Pinocchio's geometric Jacobian [v; omega] is the same
    geometric = urdf_panda_pose.frame_jacobian(q)
    np.testing.assert_allclose(geometric[:, 3:], w_7, rtol=0, atol=1e-9)
    np.testing.assert_allclose(geometric[:, :3], panda.task_jacobian(q)[:, :3], rtol=0, atol=1e-9)


def test_dynamics_differ_from_panda_7dof_by_the_hand_alone(urdf_panda, arm_only, rng):
    """example-robot-data's Panda carries Gaz et al.'s link inertials plus a 0.73 kg hand
    and two 0.015 kg fingers (locked), rigidly on link 7. Without the hand, M, C qd
    and G equal panda-7dof's to 1e-9; U differs by a constant, link 1's centre of mass
    height (0 in Gaz et al.: not identifiable, link 1 turns about its own axis; -0.04762 m
    in the URDF), m_1 g 0.04762 m = 2.32 J."""
    panda = MANIPULATORS.create("panda-7dof")
    q = _inside(panda, rng, 30)
    qd = rng.normal(size=q.shape)
    for model, same in ((arm_only, True), (urdf_panda, False)):
        diffs = [
            np.max(np.abs(model.mass_matrix(q) - panda.mass_matrix(q))),
            np.max(np.abs(model.coriolis(q, qd) - panda.coriolis(q, qd))),
            np.max(np.abs(model.gravity(q) - panda.gravity(q))),
        ]
        if same:
            assert max(diffs) < 1e-9
        else:  # the hand is felt: about 0.5 kg m^2 in M and 6 N m in G
            assert min(diffs) > 1e-2
    offset = arm_only.potential_energy(q) - panda.potential_energy(q)
    np.testing.assert_allclose(offset, -4.970684 * 9.81 * 0.04762, rtol=1e-9)
    # the hand's mass: 0.73 + 2 x 0.015 kg beyond the arm's (0.629769 kg of link 0 is fixed)
    hand_mass = sum(b.mass for b in urdf_panda.chain.model.inertias) - sum(
        b.mass for b in arm_only.chain.model.inertias
    )
    assert hand_mass == pytest.approx(0.76, abs=1e-12)


# -- task and task error -----------------------------------------------------------------------


def test_task_error_uses_the_rotation_angle(urdf_panda_pose, rng):
    q = _inside(urdf_panda_pose, rng, 20)
    x = urdf_panda_pose.task(q)
    np.testing.assert_allclose(urdf_panda_pose.task_error(q, x), 0.0, atol=1e-12)
    # a rotation by 0.3 rad about a random axis, and a 4 mm shift: error sqrt(0.3^2 + 0.004^2)
    axis = rng.normal(size=3)
    turn = pin.exp3(0.3 * axis / np.linalg.norm(axis))
    pose = urdf_panda_pose.frame_transform(q[0])
    target_rot = urdf_panda_pose.reference_rotation.T @ pose[:3, :3] @ turn
    target = np.concatenate([pose[:3, 3] + [0.004, 0, 0], zyx_angles(target_rot)])
    assert float(urdf_panda_pose.task_error(q[0], target)) == pytest.approx(math.hypot(0.3, 0.004))
    # the angles wrap at +-pi: yaw pi - 1e-3 against -pi + 1e-3 is 2e-3 apart, not 2 pi
    a, b = np.array([math.pi - 1e-3, 0.2, 0.1]), np.array([-math.pi + 1e-3, 0.2, 0.1])
    assert float(pose_error(np.zeros(3), a, np.zeros(3), b)) == pytest.approx(2e-3, rel=1e-6)


def test_frame_state_is_the_transform_and_jacobian_in_one_call(urdf_panda_pose, rng):
    for q in _inside(urdf_panda_pose, rng, 4):
        frame, jac = urdf_panda_pose.frame_state(q)
        np.testing.assert_allclose(frame, urdf_panda_pose.frame_transform(q), atol=1e-14)
        np.testing.assert_allclose(jac, urdf_panda_pose.frame_jacobian(q), atol=1e-14)
        again, jac_again = urdf_panda_pose.frame_state(q + 0.1)
        assert not np.shares_memory(frame, again) and not np.shares_memory(jac, jac_again)
    # the base class's default: the same two functions
    base = MANIPULATORS.create("panda-7dof[task=pose]")
    q = base.initial_configuration() + 0.1
    frame, jac = base.frame_state(q)
    np.testing.assert_array_equal(frame, base.frame_transform(q))
    np.testing.assert_array_equal(jac, base.frame_jacobian(q))
    with pytest.raises(ValueError, match="one configuration"):
        urdf_panda_pose.frame_state(np.zeros((2, 7)))


def test_task_transform_inverts_the_task(urdf_panda_pose, urdf_panda, rng):
    q = _inside(urdf_panda_pose, rng, 5)
    np.testing.assert_allclose(
        urdf_panda_pose.task_transform(urdf_panda_pose.task(q)),
        urdf_panda_pose.frame_transform(q),
        atol=1e-12,
    )
    with pytest.raises(ValueError, match="no orientation"):
        urdf_panda.task_transform(urdf_panda.task(q))


# -- what is loaded ----------------------------------------------------------------------------


def test_fingers_are_locked_and_the_chain_is_the_arm(urdf_panda):
    assert urdf_panda.n_joints == 7 and urdf_panda.redundancy == 4
    assert urdf_panda.n_loops == 0
    np.testing.assert_allclose(
        urdf_panda.initial_configuration(), (urdf_panda.lower + urdf_panda.upper) / 2
    )


def test_continuous_joints_are_unlimited_angles():
    kinova = MANIPULATORS.create("urdf[robot=kinova]")
    kinds = {j.name: (j.lower, j.upper) for j in kinova.joints}
    assert kinova.n_joints == 6
    assert kinds["j2s6s200_joint_1"] == (-math.inf, math.inf)
    assert kinova.initial_configuration()[0] == 0.0
    assert math.isfinite(kinds["j2s6s200_joint_2"][0])


def test_a_zero_width_joint_is_locked(tmp_path):
    root = _panda_xml()
    for joint in root.iter("joint"):
        if joint.get("name") == "panda_joint7":
            joint.find("limit").set("lower", "0.5")
            joint.find("limit").set("upper", "0.5")
    path = _write(root, tmp_path / "stiff.urdf")
    model = MANIPULATORS.create(f"urdf[path={path},frame=panda_link8]")
    assert model.joint_names == tuple(f"panda_joint{i}" for i in range(1, 7))
    full = MANIPULATORS.create("urdf")
    q6 = _inside(model, np.random.default_rng(0), 3)
    q7 = np.concatenate([q6, np.zeros((3, 1))], axis=1)  # locked at 0 clipped into [0.5, 0.5]
    q7[:, 6] = 0.5
    np.testing.assert_allclose(model.task(q6), full.task(q7), atol=1e-12)


def test_a_mimic_joint_on_the_chain_is_refused(tmp_path):
    root = _panda_xml()
    for joint in root.iter("joint"):
        if joint.get("name") == "panda_joint7":
            ET.SubElement(joint, "mimic", joint="panda_joint6")
    path = _write(root, tmp_path / "mimic.urdf")
    with pytest.raises(Refused, match="mimic joints on the chain"):
        MANIPULATORS.create(f"urdf[path={path},frame=panda_link8]").initial_configuration()
    # the Panda's own mimic joint, a finger, is off the chain and locked
    assert MANIPULATORS.create("urdf").n_joints == 7


def test_configuration_errors(tmp_path):
    cases = {
        "urdf[robot=nope]": "urdf[robot]",
        "urdf[task=orientation]": "urdf[task]",
        f"urdf[path={tmp_path / 'missing.urdf'},frame=a]": "urdf[path]",
        "urdf[g=-1.0]": "urdf[g]",
    }
    for name, key in cases.items():
        with pytest.raises(ConfigError) as info:
            MANIPULATORS.create(name)
        assert info.value.key == key
    path = _write(_panda_xml(), tmp_path / "panda.urdf")
    with pytest.raises(ConfigError, match="needs its task frame"):
        MANIPULATORS.create(f"urdf[path={path}]")
    model = MANIPULATORS.create(f"urdf[path={path},frame=panda_link99]")
    with pytest.raises(ConfigError) as info:
        model.task(np.zeros(7))
    assert info.value.key == "urdf[frame]" and "panda_link8" in info.value.accepted


def test_the_urdf_text_is_part_of_the_cache_key(tmp_path):
    from rrbench.run.config import Scenario
    from rrbench.run.scenario import scenario_key

    root = _panda_xml()
    path = _write(root, tmp_path / "a.urdf")
    name = f"urdf[path={path},frame=panda_link8]"
    scenario = Scenario(name, "random-targets[n=5]", "position", "joint-limit", "slsqp", 0)
    first = MANIPULATORS.create(name).data_hash, scenario_key(scenario)
    next(root.iter("mass")).set("value", "1.0")
    _write(root, path)
    second = MANIPULATORS.create(name).data_hash, scenario_key(scenario)
    assert first[0] != second[0] and first[1] != second[1]


def test_listing_and_creating_do_not_import_pinocchio():
    """`rrbench list` and the quick start stay light: Pinocchio is imported on first use."""
    code = (
        "import sys\n"
        "from rrbench.manipulator import MANIPULATORS\n"
        "MANIPULATORS.names(); model = MANIPULATORS.create('urdf[robot=panda,task=pose]')\n"
        "assert 'pinocchio' not in sys.modules, 'imported on listing'\n"
        "model.task(model.initial_configuration())\n"
        "assert 'pinocchio' in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_models_pickle_and_copy(urdf_panda_pose, rng):
    """A model crosses process boundaries and copies whole: the Pinocchio data is rebuilt."""
    import copy
    import pickle

    q = _inside(urdf_panda_pose, rng, 3)
    urdf_panda_pose.mass_matrix(q)  # the chain is loaded
    panda = MANIPULATORS.create("panda-7dof[task=pose]")
    panda.mass_matrix(q)
    for model in (urdf_panda_pose, panda):
        for other in (pickle.loads(pickle.dumps(model)), copy.deepcopy(model)):
            assert other.chain.data is not model.chain.data
            np.testing.assert_array_equal(other.mass_matrix(q), model.mass_matrix(q))
            np.testing.assert_array_equal(other.task(q), model.task(q))


def test_initial_configuration_can_be_given(rng):
    q0 = (0.0, -0.785398, 0.0, -2.35619, 0.0, 1.5707, 0.785398)  # the SRDF's "default"
    name = "urdf[q0=(0,-0.785398,0,-2.35619,0,1.5707,0.785398),task=pose]"
    model = MANIPULATORS.create(name)
    np.testing.assert_array_equal(model.initial_configuration(), q0)
    np.testing.assert_allclose(model.task(np.array(q0))[3:], 0.0, atol=1e-12)  # R_ref is its own
    again = MANIPULATORS.create(model.identity)
    assert again.params == model.params and again.identity == model.identity
    check_manipulator(Urdf, {"q0": q0, "task": "pose"})
    for bad, match in (("(1,2)", "7 joints"), ("(9,0,0,-1,0,1,0)", "outside"), ("(a)", "float")):
        with pytest.raises(ConfigError, match=match):
            MANIPULATORS.create(f"urdf[q0={bad}]").initial_configuration()


def test_without_the_extra_the_scenario_fails_not_the_run(monkeypatch):
    """No example-robot-data: the cache key still forms, and the scenario ends as an error."""
    import rrbench.manipulators.urdf as module
    from rrbench.run.config import Scenario
    from rrbench.run.scenario import run_scenario, scenario_key

    def missing():
        raise ConfigError("urdf[robot]", "example-robot-data is not installed")

    monkeypatch.setattr(module, "robots_root", missing)
    scenario = Scenario("urdf", "random-targets[n=3]", "position", "joint-limit", "slsqp", 0)
    assert MANIPULATORS.create("urdf").data_hash == "missing"
    assert scenario_key(scenario)
    steps, summary = run_scenario(scenario)
    assert summary["status"] == "error" and "example-robot-data" in summary["reason"]
