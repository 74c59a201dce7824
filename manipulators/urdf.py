"""Any serial arm described by a URDF, on Pinocchio's rigid-body algorithms.

``urdf[robot=panda,frame=panda_link8,task=pose]`` loads a robot of the
``example-robot-data`` package (its wheel ships the URDFs; nothing is downloaded),
``urdf[path=arm.urdf,frame=tool0]`` any URDF file. Everything else comes from
Pinocchio (``pip install 'rrbench[robots]'``), evaluated per configuration, with the
batches of the framework's API (``(..., n)`` arrays) looped over in Python:

- task: forward kinematics of the frame ``frame`` (Pinocchio frame placement);
- ``task_jacobian``: the frame Jacobian in world-aligned axes (LOCAL_WORLD_ALIGNED),
  the angular rows mapped to the orientation coordinates below;
- ``task_bias``: the frame's classical acceleration at qdd = 0 (forwardKinematics
  with zero accelerations), so that xdd = f_q qdd + task_bias;
- ``mass_matrix``: CRBA; ``coriolis``: RNEA of the gravity-free model at qdd = 0,
  which is C(q, qd) qd; ``gravity``: RNEA's generalized gravity; ``potential_energy``:
  U = -sum m_i g . c_i of the moving bodies [J]; ``actuator_forces``: RNEA,
  tau = M qdd + C qd + G (a serial chain: every joint is an actuator, W = I).

Task (parameter ``task``):

- ``"position"``: the origin (x, y, z) of ``frame`` in the base frame [m].
- ``"pose"``: the origin and the ZYX Euler angles (yaw, pitch, roll) [rad] of the
  frame's rotation R relative to its rotation R_ref at the initial configuration,
  R_ref^T R = Rot_z(yaw) Rot_y(pitch) Rot_x(roll) -- the parametrisation of
  ``panda-7dof[task=pose]``, whose reference is the same frame's at its own
  initial configuration. Singular at pitch = +-pi/2 (gimbal lock), wrapping at
  yaw, roll = +-pi; the initial configuration sits at (0, 0, 0). Task errors
  (:meth:`task_error`, hence the framework's verdict) do not difference the angles:
  they use the rotation angle of R_target^T R, the norm of its SO(3) logarithm.

The chain: the joints that move ``frame`` (its support in the kinematic tree) are the
model's joints, in the URDF's order. Every other joint (the Panda's fingers, the
other arm of a two-armed robot, a mobile base's wheels) is locked at 0 clipped into
its limits (``pin.buildReducedModel``), its bodies carried rigidly by their parent.
A joint of the chain whose limits have zero width (lower = upper) is locked the
same way; continuous joints become revolute joints without limits (one angle, not
Pinocchio's (cos, sin) pair). Prismatic and revolute joints only; a free-floating or
planar root, or a mimic joint on the chain, is refused. The base is fixed.

Closed chains are not handled yet: a URDF describes a tree, and Pinocchio's
constraint models (``RigidConstraintModel``) would supply the loop closures
g(q) = 0 and their Jacobians; this model has no loop closure (k = 0).

The Panda of example-robot-data (``robot=panda``, frame ``panda_link8``, the flange)
has the joint frames of Franka's modified DH table and Gaz et al.'s identified link
inertials, so its kinematics equal ``panda-7dof``'s (tests: 1e-9); its dynamics add
the hand (0.73 kg) and two fingers (0.015 kg each), locked, on link 7: about
0.5 kg m^2 in M and 6 N m in G. Without them M, C qd and G equal ``panda-7dof``'s to
1e-9, and U differs by a constant (link 1's unidentifiable centre-of-mass height).

Initial configuration: ``q0`` (joint values in the chain's order), or by default the
middle of every joint's range (0 for a joint without limits), the seed configuration
of the classical IK benchmarks.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Callable
from functools import cached_property
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from rrbench.errors import ConfigError, Refused
from rrbench.lie import pose_error, zyx_angles, zyx_rotation
from rrbench.manipulator import MANIPULATORS, Manipulator
from rrbench.model import Joint, ManipulatorSpec
from rrbench.params import GRAVITY, Interval, Options, Param, Text, TupleOf

#: Robots of example-robot-data by name: the URDF under its ``robots/`` directory and
#: the default task frame (the flange or tool frame of the arm).
ROBOTS: dict[str, tuple[str, str]] = {
    "panda": ("panda_description/urdf/panda.urdf", "panda_link8"),
    "ur3": ("ur_description/urdf/ur3_robot.urdf", "tool0"),
    "ur5": ("ur_description/urdf/ur5_robot.urdf", "tool0"),
    "ur10": ("ur_description/urdf/ur10_robot.urdf", "tool0"),
    "xarm7": ("xarm_description/urdf/xarm7.urdf", "link_eef"),
    "kinova": ("kinova_description/robots/kinova.urdf", "j2s6s200_end_effector"),
    "z1": ("z1_description/urdf/z1.urdf", "link06"),
    "so101": ("so_arm_description/urdf/so101.urdf", "gripper_frame_link"),
    "baxter": ("baxter_description/urdf/baxter.urdf", "left_gripper"),
    "tiago": ("tiago_description/robots/tiago_no_hand.urdf", "arm_tool_link"),
}
TASKS = ("position", "pose")
#: Where example-robot-data's wheel puts its robots, inside its installation prefix.
ROBOTS_DIR = "cmeel.prefix/share/example-robot-data/robots"
EXTRA_HINT = "install the robots extra: pip install 'rrbench[robots]'"


def robots_root() -> Path:
    """The ``robots/`` directory of the installed example-robot-data wheel (no network)."""
    from importlib import metadata

    try:
        dist = metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError:
        raise ConfigError(
            "urdf[robot]", f"example-robot-data is not installed: {EXTRA_HINT}"
        ) from None
    root = Path(str(dist.locate_file(ROBOTS_DIR)))
    if not root.is_dir():
        raise ConfigError("urdf[robot]", f"example-robot-data has no {ROBOTS_DIR} directory")
    return root


def _pinocchio(plugin: str = "urdf") -> Any:
    """The pinocchio module, or a :class:`Refused` naming ``plugin`` and the extra to install."""
    try:
        import pinocchio
    except ImportError:
        raise Refused(plugin, f"Pinocchio is not installed: {EXTRA_HINT}") from None
    return pinocchio


# -- rotations ---------------------------------------------------------------------------------


def euler_rates(angles: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """ZYX Euler angle rates from the angular velocity omega in the reference axes.

    omega = E(yaw, pitch) (yaw', pitch', roll') with
    E = [[0, -s_y, c_y c_p], [0, c_y, s_y c_p], [1, 0, -s_p]]; the inverse:
    roll' = (c_y w_x + s_y w_y) / c_p, pitch' = -s_y w_x + c_y w_y,
    yaw' = w_z + s_p roll'. Shape (..., 3) [rad/s] (any trailing column axis of
    ``omega`` after the 3 is carried along, e.g. a Jacobian's joint columns).
    """
    yaw, pitch = angles[..., 0], angles[..., 1]
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    axis = angles.ndim - 1  # the component axis of omega
    if omega.ndim > angles.ndim:  # columns after the components: broadcast the angles
        cy, sy, cp, sp = (a[..., None] for a in (cy, sy, cp, sp))
    wx, wy, wz = (np.take(omega, i, axis=axis) for i in range(3))
    roll_rate = (cy * wx + sy * wy) / cp
    return np.stack([wz + sp * roll_rate, -sy * wx + cy * wy, roll_rate], axis=axis)


def euler_accelerations(angles: np.ndarray, rates: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """ZYX Euler angle accelerations from the angular acceleration alpha (reference axes).

    Differentiating omega = E phi': alpha = E phi'' + Edot phi', so
    phi'' = E^-1 (alpha - Edot phi'), with Edot phi' = yaw' dE/dyaw phi' + pitch' dE/dpitch phi'.
    """
    yaw, pitch = angles[..., 0], angles[..., 1]
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    yd, pd, rd = rates[..., 0], rates[..., 1], rates[..., 2]
    edot = np.stack(
        [
            yd * (-cy * pd - sy * cp * rd) + pd * (-cy * sp * rd),
            yd * (-sy * pd + cy * cp * rd) + pd * (-sy * sp * rd),
            pd * (-cp * rd),
        ],
        axis=-1,
    )
    return euler_rates(angles, alpha - edot)


# -- Pinocchio, batched ------------------------------------------------------------------------


class PinocchioChain:
    """A fixed-base Pinocchio model with its scratch data, evaluated over (..., n) batches.

    One ``data`` per model: the calls are not thread-safe, like Pinocchio's own.
    ``frame`` is the Pinocchio frame id of the task frame.
    """

    def __init__(self, model: Any, frame: int) -> None:
        pin = _pinocchio()
        self.pin = pin
        self.model = model
        self.data = model.createData()
        self.frame = frame
        self.n = model.nv
        #: The same chain without gravity: its RNEA at qdd = 0 is C(q, qd) qd alone.
        self.free_model = model.copy()
        self.free_model.gravity = pin.Motion.Zero()
        self.free_data = self.free_model.createData()
        self.zero = np.zeros(self.n)
        self.world = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        #: The joints that carry a body (every joint of a reduced serial chain), 1..n.
        self.bodies = tuple(range(1, model.njoints))
        # frame_state's callables, looked up once (the frame placements: a live view of data's)
        self._frame_jacobian = pin.computeFrameJacobian
        self._placements = self.data.oMf
        self._one = (self.n,)

    def __reduce__(self) -> tuple[type, tuple[Any, int]]:
        """Pickled (and deep-copied) as its model and frame; the scratch data is rebuilt."""
        return (type(self), (self.model, self.frame))

    def batched(
        self, fun: Callable[..., Any], shape: tuple[int, ...], *arrays: np.ndarray
    ) -> np.ndarray:
        """fun(row, ...) over the broadcast leading axes of ``arrays`` [(..., n) each].

        One Python call per configuration: the loop is the framework's overhead
        around Pinocchio's kernel, about a microsecond a call (benchmarks/).
        """
        arrays = tuple(np.asarray(a, dtype=float) for a in arrays)
        if all(a.ndim == 1 for a in arrays):
            return np.array(fun(*arrays), dtype=float).reshape(shape)
        arrays = np.broadcast_arrays(*arrays)
        lead = arrays[0].shape[:-1]
        flat = [np.ascontiguousarray(a.reshape(-1, a.shape[-1])) for a in arrays]
        out = np.empty((flat[0].shape[0],) + shape)
        if len(flat) == 1:
            for i, x in enumerate(flat[0]):
                out[i] = fun(x)
        elif len(flat) == 2:
            for i, (x, v) in enumerate(zip(*flat, strict=True)):
                out[i] = fun(x, v)
        else:
            for i, rows in enumerate(zip(*flat, strict=True)):
                out[i] = fun(*rows)
        return out.reshape(lead + shape)

    # per-configuration kernels ------------------------------------------------------------
    def _placement(self, q: np.ndarray) -> np.ndarray:
        pin = self.pin
        pin.forwardKinematics(self.model, self.data, q)
        return pin.updateFramePlacement(self.model, self.data, self.frame).homogeneous

    def _jacobian(self, q: np.ndarray) -> np.ndarray:
        return self.pin.computeFrameJacobian(self.model, self.data, q, self.frame, self.world)

    def frame_state(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(transform (4, 4), Jacobian (6, n)) of the frame at one q: one Pinocchio call.

        ``computeFrameJacobian`` runs the forward kinematics and sets the frame's placement
        on its way to the Jacobian (world-aligned axes at the frame origin); both arrays
        returned are new.
        """
        jac = self._frame_jacobian(self.model, self.data, q, self.frame, self.world)
        return self._placements[self.frame].homogeneous, jac

    def _bias(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Classical acceleration (6) at qdd = 0, angular velocity (3), rotation (9)."""
        pin, model, data = self.pin, self.model, self.data
        pin.forwardKinematics(model, data, q, qd, self.zero)
        rot = pin.updateFramePlacement(model, data, self.frame).rotation
        acc = pin.getFrameClassicalAcceleration(model, data, self.frame, self.world)
        omega = pin.getFrameVelocity(model, data, self.frame, self.world).angular
        return np.concatenate([acc.linear, acc.angular, omega, rot.ravel()])

    def _body_com(self, q: np.ndarray) -> np.ndarray:
        pin, model, data = self.pin, self.model, self.data
        pin.forwardKinematics(model, data, q)
        return np.array([data.oMi[i].act(model.inertias[i].lever) for i in self.bodies])

    def _joint_origins(self, q: np.ndarray) -> np.ndarray:
        """Origins of the joints 1..n and of the task frame, (n + 1, 3) [m]."""
        pin, model, data = self.pin, self.model, self.data
        pin.forwardKinematics(model, data, q)
        frame = pin.updateFramePlacement(model, data, self.frame).translation
        return np.array([*(data.oMi[i].translation for i in self.bodies), frame])

    def _joint_origin_jacobians(self, q: np.ndarray) -> np.ndarray:
        """d(origin)/dq of the joints 1..n and of the task frame, (n + 1, 3, n)."""
        pin, model, data = self.pin, self.model, self.data
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacement(model, data, self.frame)
        rows = [pin.getJointJacobian(model, data, i, self.world)[:3] for i in self.bodies]
        rows.append(pin.getFrameJacobian(model, data, self.frame, self.world)[:3])
        return np.array(rows)

    # batched functions --------------------------------------------------------------------
    def placement(self, q: np.ndarray) -> np.ndarray:
        """Homogeneous transform of the task frame in the base frame, (..., 4, 4)."""
        return self.batched(self._placement, (4, 4), q)

    def frame_jacobian(self, q: np.ndarray) -> np.ndarray:
        """[v; omega] = J qd, world-aligned axes at the frame origin, (..., 6, n)."""
        q = np.asarray(q, dtype=float)
        if q.ndim == 1:
            return self._jacobian(q).copy()
        return self.batched(self._jacobian, (6, self.n), q)

    def _linear_bias(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        pin, model, data = self.pin, self.model, self.data
        pin.forwardKinematics(model, data, q, qd, self.zero)
        return pin.getFrameClassicalAcceleration(model, data, self.frame, self.world).linear

    def linear_bias(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Classical acceleration of the frame origin at qdd = 0 [m/s^2], (..., 3)."""
        return self.batched(self._linear_bias, (3,), q, qd)

    def frame_bias(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """(classical acceleration at qdd = 0 (6), omega (3), R (9)), shape (..., 18)."""
        return self.batched(self._bias, (18,), q, qd)

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """CRBA: M(q), (..., n, n)."""
        q = np.asarray(q, dtype=float)
        if q.ndim == 1:  # the common call of a step, without the batch machinery
            return self.pin.crba(self.model, self.data, q).copy()
        pin, model, data = self.pin, self.model, self.data
        return self.batched(lambda x: pin.crba(model, data, x), (self.n, self.n), q)

    def coriolis(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """RNEA without gravity at qdd = 0: C(q, qd) qd, (..., n)."""
        pin, model, data, zero = self.pin, self.free_model, self.free_data, self.zero
        return self.batched(lambda x, v: pin.rnea(model, data, x, v, zero), (self.n,), q, qd)

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """G(q) = dU/dq, (..., n)."""
        pin, model, data = self.pin, self.model, self.data
        fun = pin.computeGeneralizedGravity
        return self.batched(lambda x: fun(model, data, x), (self.n,), q)

    def potential_energy(self, q: np.ndarray) -> np.ndarray:
        """U(q) = -sum m_i g . c_i over the moving bodies [J], (...)."""
        pin, model, data = self.pin, self.model, self.data
        fun = pin.computePotentialEnergy
        return self.batched(lambda x: fun(model, data, x), (), q)

    def inverse_dynamics(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """RNEA: tau = M qdd + C qd + G, (..., n)."""
        pin, model, data = self.pin, self.model, self.data
        fun = pin.rnea
        return self.batched(lambda x, v, a: fun(model, data, x, v, a), (self.n,), q, qd, qdd)

    def body_com(self, q: np.ndarray) -> np.ndarray:
        """Mass centre of the body of every joint [m], (..., n, 3)."""
        return self.batched(self._body_com, (len(self.bodies), 3), q)

    def joint_origins(self, q: np.ndarray) -> np.ndarray:
        """Origins of the joints and of the task frame [m], (..., n + 1, 3)."""
        return self.batched(self._joint_origins, (len(self.bodies) + 1, 3), q)

    def joint_origin_jacobians(self, q: np.ndarray) -> np.ndarray:
        """Their Jacobians, (..., n + 1, 3, n)."""
        return self.batched(self._joint_origin_jacobians, (len(self.bodies) + 1, 3, self.n), q)


class PinocchioDynamics:
    """Dynamics of a serial Manipulator from its :class:`PinocchioChain` ``chain``.

    Mixed into ``urdf`` and ``panda-7dof`` (whose chain is built from its DH table and
    Gaz et al.'s inertials): every joint is an actuator (W = I), so the actuator forces
    are the inverse dynamics. Requires Pinocchio (the robots extra).
    """

    chain: PinocchioChain
    #: Distributions it needs beyond rrbench's own dependencies (the robots extra).
    requirements: ClassVar[tuple[str, ...]] = ("pin",)

    def potential_energy(self, q: np.ndarray) -> np.ndarray:
        """U(q) = -sum m_i g . c_i of the moving bodies [J] (7.1), (...)."""
        return self.chain.potential_energy(q)

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """G(q) = dU/dq (Pinocchio's generalized gravity) [N m, N], (..., n)."""
        return self.chain.gravity(q)

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """M(q) by CRBA [kg m^2, kg m, kg] (7.66), (..., n, n)."""
        return self.chain.mass_matrix(q)

    def coriolis(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """C(q, qd) qd: RNEA of the gravity-free chain at qdd = 0, (..., n)."""
        return self.chain.coriolis(q, qd)

    def actuator_forces(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """tau = M qdd + C qd + G by RNEA [N m, N], (..., n): every joint is an actuator."""
        return self.chain.inverse_dynamics(q, qd, qdd)

    def body_com(self, q: np.ndarray) -> np.ndarray:
        """Mass centre of the body each joint moves (locked bodies merged) [m], (..., n, 3)."""
        return self.chain.body_com(q)


# -- loading a URDF ----------------------------------------------------------------------------


def _unlimited_continuous(xml: str) -> tuple[str, set[str]]:
    """The URDF with continuous joints made revolute (one angle); their names.

    Pinocchio models a continuous joint by (cos, sin), two coordinates for one
    degree of freedom; the framework's q has one coordinate per joint. The added
    limits are placeholders: the model's limits of these joints are -inf, inf.
    """
    root = ET.fromstring(xml)
    names = set()
    for joint in root.iter("joint"):
        if joint.get("type") == "continuous":
            joint.set("type", "revolute")
            limit = joint.find("limit")
            if limit is None:
                limit = ET.SubElement(joint, "limit", effort="0", velocity="0")
            limit.set("lower", "-1e10")
            limit.set("upper", "1e10")
            names.add(joint.get("name", ""))
    return ET.tostring(root, encoding="unicode"), names


def load_chain(xml: str, frame: str, source: str) -> tuple[Any, list[Joint], int]:
    """Pinocchio model of the chain that moves ``frame``, its joints and the frame id.

    Joints off the chain, and chain joints with zero-width limits, are locked at
    0 clipped into their limits. ``source`` names the URDF in error messages.
    """
    pin = _pinocchio()
    xml, continuous = _unlimited_continuous(xml)
    # Pinocchio reads a mimic joint as an independent one: find them in the URDF itself.
    joints = ET.fromstring(xml).iter("joint")
    mimics = {j.get("name") for j in joints if j.find("mimic") is not None}
    try:
        full = pin.buildModelFromXML(xml)
    except Exception as exc:
        raise Refused("urdf", f"Pinocchio cannot read {source}: {exc}") from None
    frame_id = _frame_id(pin, full, frame)
    if frame_id is None:
        frames = [f.name for f in full.frames if f.type == pin.FrameType.BODY]
        raise ConfigError("urdf[frame]", f"{source} has no frame {frame!r}", frames)
    support = set(full.supports[full.frames[frame_id].parentJoint])
    lower, upper = full.lowerPositionLimit, full.upperPositionLimit
    locked, keep = [], []
    for jid in range(1, full.njoints):
        joint = full.joints[jid]
        name = full.names[jid]
        kind = joint.shortname()
        if joint.nq != 1 or joint.nv != 1:
            raise Refused("urdf", f"{source}: joint {name!r} ({kind}) is not 1-DOF")
        lo, hi = lower[joint.idx_q], upper[joint.idx_q]
        if jid not in support or name not in continuous and not lo < hi:
            locked.append(jid)
        else:
            keep.append(jid)
    if not keep:
        raise ConfigError("urdf[frame]", f"no joint of {source} moves frame {frame!r}")
    mimic = [full.names[j] for j in keep if full.names[j] in mimics]
    if mimic:
        raise Refused("urdf", f"{source}: mimic joints on the chain: {mimic}")
    q_lock = np.clip(np.zeros(full.nq), lower, upper)
    model = pin.buildReducedModel(full, locked, q_lock) if locked else full
    joints = []
    for jid in range(1, model.njoints):
        name = model.names[jid]
        kind = model.joints[jid].shortname()
        prismatic = "JointModelP" in kind
        if not (prismatic or "JointModelR" in kind):
            raise Refused("urdf", f"{source}: joint {name!r} is a {kind}")
        idx = model.joints[jid].idx_q
        lo, hi = float(model.lowerPositionLimit[idx]), float(model.upperPositionLimit[idx])
        if name in continuous:
            lo, hi = -math.inf, math.inf
        joints.append(Joint(name, "prismatic" if prismatic else "revolute", True, lo, hi))
    return model, joints, _frame_id(pin, model, frame)


def _frame_id(pin: Any, model: Any, name: str) -> int | None:
    """The id of the frame ``name``, a link's (BODY) first where a joint has the same name."""
    ids = [i for i, f in enumerate(model.frames) if f.name == name]
    links = [i for i in ids if model.frames[i].type == pin.FrameType.BODY]
    return (links or ids or [None])[0]


@MANIPULATORS.register
class Urdf(PinocchioDynamics, Manipulator):
    """A serial arm from a URDF (example-robot-data's or a file), on Pinocchio."""

    name = "urdf"
    description = "a URDF arm (example-robot-data or a file) on Pinocchio, position or pose task"
    parameters = {
        "robot": Param("panda", Options(tuple(sorted(ROBOTS)))),
        # a URDF file instead of the robot's, and its task frame (the robot's flange if "")
        "path": Param("", Text()),
        "frame": Param("", Text()),
        "task": Param("position", Options(TASKS)),
        "g": Param(9.81, GRAVITY),
        # the initial configuration [rad or m] (the model's neutral one if empty)
        "q0": Param((), TupleOf(Interval(float, -1e6, 1e6))),
    }
    #: Distributions it needs beyond rrbench's own dependencies (the robots extra).
    requirements: ClassVar[tuple[str, ...]] = ("pin", "example-robot-data")
    #: Segments shorter than this [m] (coincident joint origins) are not drawn.
    MIN_SEGMENT: ClassVar[float] = 1e-9

    def __init__(self, **params: object) -> None:
        super().__init__(**params)
        path, frame = self.params["path"], self.params["frame"]
        if path and not Path(path).is_file():
            raise ConfigError("urdf[path]", f"no URDF file {path!r}")
        if path and not frame:
            raise ConfigError("urdf[frame]", "a URDF given by path needs its task frame")

    # -- the model -----------------------------------------------------------------------------
    @property
    def urdf_path(self) -> Path:
        """The URDF file: ``path``, or the robot's in example-robot-data."""
        if self.params["path"]:
            return Path(self.params["path"])
        return robots_root() / ROBOTS[self.params["robot"]][0]

    @property
    def frame_name(self) -> str:
        """The task frame: ``frame``, or the robot's flange."""
        return self.params["frame"] or ROBOTS[self.params["robot"]][1]

    @cached_property
    def urdf_text(self) -> str:
        """The URDF as read (part of what identifies the model: see ``data_hash``)."""
        return self.urdf_path.read_text()

    @property
    def data_hash(self) -> str:
        """sha256 (16 hex digits) of the URDF text: the data the plugin's source does not hold.

        "missing" where the file cannot be read (example-robot-data not installed, say):
        the scenario then fails at its setup with the reason, not the run at its keys.
        """
        import hashlib

        try:
            text = self.urdf_text
        except (ConfigError, OSError):
            return "missing"
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    @cached_property
    def _loaded(self) -> tuple[PinocchioChain, list[Joint]]:
        """The chain and its joints, built on first use (Pinocchio is imported here)."""
        model, joints, frame = load_chain(self.urdf_text, self.frame_name, str(self.urdf_path))
        model.gravity.linear = np.array([0.0, 0.0, -self.params["g"]])
        return PinocchioChain(model, frame), joints

    @cached_property
    def chain(self) -> PinocchioChain:
        """The batched Pinocchio model of the chain."""
        return self._loaded[0]

    def describe(self) -> ManipulatorSpec:
        """Joints and limits from the URDF; no symbolic expressions (Pinocchio evaluates)."""
        joints = self._loaded[1]
        names = ("x", "y", "z") + (("yaw", "pitch", "roll") if self.pose else ())
        return ManipulatorSpec(
            joints=tuple(joints),
            symbols=tuple(j.name for j in joints),
            task_names=names,
            task=(),
            gravity=(0.0, 0.0, -self.params["g"]),
        )

    @property
    def pose(self) -> bool:
        return self.params["task"] == "pose"

    def initial_configuration(self) -> np.ndarray:
        """``q0`` if given, else the middle of every joint's range (0 without limits) [rad, m].

        Mid-range is the seed of the classical IK benchmarks, but not always a regular
        configuration: the UR arms' (q5 = 0) and the Kinova's (upright) are singular
        for the pose task; ``q0`` names another.
        """
        lo, hi = self.lower, self.upper
        if self.params["q0"]:
            q0 = np.array(self.params["q0"], dtype=float)
            if q0.shape != lo.shape:
                raise ConfigError(
                    "urdf[q0]", f"{q0.size} values for the {lo.size} joints {self.joint_names}"
                )
            if np.any((q0 < lo) | (q0 > hi)):
                raise ConfigError("urdf[q0]", f"{tuple(q0)} is outside the joint limits")
            return q0
        finite = np.isfinite(lo) & np.isfinite(hi)
        return np.where(finite, 0.5 * (np.where(finite, lo, 0) + np.where(finite, hi, 0)), 0.0)

    @cached_property
    def reference_rotation(self) -> np.ndarray:
        """R_ref: the task frame's rotation at the initial configuration, (3, 3)."""
        return self.chain.placement(self.initial_configuration())[:3, :3]

    # -- kinematics ----------------------------------------------------------------------------
    def frame_transform(self, q: np.ndarray) -> np.ndarray:
        """Homogeneous transform of the task frame in the base frame, (..., 4, 4) [m]."""
        return self.chain.placement(q)

    def frame_jacobian(self, q: np.ndarray) -> np.ndarray:
        """[v; omega] = J qd of the task frame, world-aligned axes at its origin, (..., 6, n)."""
        return self.chain.frame_jacobian(q)

    def frame_state(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(frame_transform(q), frame_jacobian(q)) of one configuration, in one Pinocchio call."""
        chain = self.chain
        q = np.asarray(q, dtype=float)
        if q.shape != chain._one:
            raise ValueError(
                f"frame_state takes one configuration ({self.n_joints},), got {q.shape}"
            )
        return chain.frame_state(q)

    def task_transform(self, x: np.ndarray) -> np.ndarray:
        """The frame transform that the pose-task coordinates ``x`` stand for, (..., 4, 4)."""
        if not self.pose:
            raise ValueError(f"{self.identity}: a position task has no orientation")
        x = np.asarray(x, dtype=float)
        out = np.zeros(x.shape[:-1] + (4, 4))
        out[..., :3, :3] = self.reference_rotation @ zyx_rotation(x[..., 3:])
        out[..., :3, 3] = x[..., :3]
        out[..., 3, 3] = 1.0
        return out

    def task(self, q: np.ndarray) -> np.ndarray:
        """Frame origin [m], then (pose task) its ZYX angles relative to R_ref [rad]."""
        t = self.chain.placement(q)
        if not self.pose:
            return t[..., :3, 3]
        angles = zyx_angles(self.reference_rotation.T @ t[..., :3, :3])
        return np.concatenate([t[..., :3, 3], angles], axis=-1)

    def task_jacobian(self, q: np.ndarray) -> np.ndarray:
        """df/dq: the frame Jacobian, angular rows mapped to Euler rates, (..., m, n)."""
        jac = self.chain.frame_jacobian(q)
        if not self.pose:
            return jac[..., :3, :]
        angles = self.task(q)[..., 3:]
        omega = self.reference_rotation.T @ jac[..., 3:, :]
        return np.concatenate([jac[..., :3, :], euler_rates(angles, omega)], axis=-2)

    def task_bias(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """(d f_q / dt) qd: the classical acceleration of the frame at qdd = 0, (..., m)."""
        if not self.pose:
            return self.chain.linear_bias(q, qd)
        out = self.chain.frame_bias(q, qd)
        ref = self.reference_rotation
        rot = ref.T @ out[..., 9:].reshape(out.shape[:-1] + (3, 3))
        angles = zyx_angles(rot)
        omega = np.einsum("ji,...j->...i", ref, out[..., 6:9])
        alpha = np.einsum("ji,...j->...i", ref, out[..., 3:6])
        rates = euler_rates(angles, omega)
        return np.concatenate([out[..., :3], euler_accelerations(angles, rates, alpha)], axis=-1)

    def task_error(self, q: np.ndarray, target: np.ndarray) -> np.ndarray:
        """||p - p_t|| [m] (position), or sqrt(|p - p_t|^2 + angle(R_t^T R)^2) (pose)."""
        x, target = self.task(q), np.asarray(target, dtype=float)
        if not self.pose:
            return np.linalg.norm(x - target, axis=-1)
        return pose_error(x[..., :3], x[..., 3:], target[..., :3], target[..., 3:])

    def loop_closure(self, q: np.ndarray) -> np.ndarray:
        """No loop closure: shape (..., 0)."""
        return np.zeros(np.shape(q)[:-1] + (0,))

    def loop_closure_jacobian(self, q: np.ndarray) -> np.ndarray:
        return np.zeros(np.shape(q)[:-1] + (0, self.n_joints))

    def loop_closure_bias(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        return np.zeros(np.broadcast_shapes(np.shape(q), np.shape(qd))[:-1] + (0,))

    # -- link geometry -------------------------------------------------------------------------
    @cached_property
    def _segment_ends(self) -> tuple[tuple[int, int], ...]:
        """Point index pairs of the segments: base origin, joint origins, frame origin."""
        origins = self.chain.joint_origins(self.initial_configuration())
        points = np.vstack([np.zeros((1, 3)), origins])
        pairs = []
        for i in range(len(points) - 1):
            if np.linalg.norm(points[i + 1] - points[i]) > self.MIN_SEGMENT:
                pairs.append((i, i + 1))
        return tuple(pairs)

    @cached_property
    def segment_names(self) -> tuple[str, ...]:
        """Segment i ends at the origin of joint i (the last at the task frame)."""
        names = ("base", *self.joint_names, self.frame_name)
        return tuple(f"{names[a]}-{names[b]}" for a, b in self._segment_ends)

    def segment_points(self, q: np.ndarray) -> np.ndarray:
        """Segment end points [m], (..., n_segments, 2, 3): joint origin to joint origin."""
        origins = self.chain.joint_origins(q)
        points = np.concatenate([np.zeros(origins.shape[:-2] + (1, 3)), origins], axis=-2)
        index = np.array(self._segment_ends, dtype=int).reshape(-1, 2)
        return points[..., index, :]

    def segment_jacobians(self, q: np.ndarray) -> np.ndarray:
        """d p / dq of the segment end points, (..., n_segments, 2, 3, n)."""
        jac = self.chain.joint_origin_jacobians(q)
        zero = np.zeros(jac.shape[:-3] + (1, 3, self.n_joints))
        points = np.concatenate([zero, jac], axis=-3)
        index = np.array(self._segment_ends, dtype=int).reshape(-1, 2)
        return points[..., index, :, :]
