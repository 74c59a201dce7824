"""Robotics Toolbox's numerical IK (Haviland and Corke 2023), its C++ solvers, on ``urdf`` models.

Called as its users call it: the model's URDF read by ``roboticstoolbox-python``'s own parser
(``URDF_file``) into a ``Robot``, the elementary transform sequence (ETS) of its chain from the
root link to the model's task frame, ``robot.ets(end=frame)``, then per step
``ets.ik_LM(T_target, q0, ilimit, slimit, tol, mask, joint_limits, k, method)`` (or ``ik_GN``,
``ik_NR``). Every solver iterates, in C++, on the error e = [p_t - p; a] [m, rad], a the rotation
vector of R_t R^T (axis times angle), with the weighted squared error
E = 1/2 e^T W_e e, W_e = diag(mask):

- ``solver=LM``: dq = (J^T W_e J + W_n)^-1 J^T W_e e, the damping W_n by ``damping``:
  ``chan`` W_n = k E I, ``wampler`` W_n = k I, ``sugihara`` W_n = E I + k I (k = ``k``);
- ``solver=GN``: dq = (J^T W_e J)^+ J^T W_e e (Gauss-Newton);
- ``solver=NR``: dq = J^+ e (Newton-Raphson);

(J the geometric Jacobian in base axes), each search at most ``iterations`` steps, then a
restart at a configuration drawn uniformly within the limits, at most ``searches`` searches.
A search succeeds once E < tol; with ``joint_limits`` (the default) an answer outside the
limits is rejected and the search restarts.

The tolerance mapping: ``tolerance`` is the bound on the framework's pose error
sqrt(|p_t - p|^2 + theta^2) [m, rad] (theta the angle of R_t^T R), and the solver is given
tol = tolerance^2 / 2, since E = 1/2 |e|^2 with W_e = I and |a| = theta: E < tol holds exactly
when |e| < tolerance. (A position task masks the rotation: W_e = diag(1, 1, 1, 0, 0, 0) and
E = 1/2 |p_t - p|^2.) Robotics Toolbox's default tol = 1e-6 only bounds |e| by
sqrt(2e-6) = 1.4e-3: measured, 0-1.4 % of its answers then pass the 1e-6 verdict. The default
``tolerance`` 9.9e-7 leaves 1e-8 [m, rad] below the verdict's 1e-6 for the difference between
the toolbox's forward kinematics and Pinocchio's (a 1e-15 difference, checked at set-up to 1e-9).

The chain's joints are renumbered 0 .. n-1: on a tree (Baxter's two arms, TIAGo's wheels and
head) the ETS of one branch keeps the robot-wide joint indices, and the C++ solvers would read
q out of range (residual NaN, no success). The set-up then checks the chain against the model:
the same number of joints, and its forward kinematics equal to the ``urdf`` model's to 1e-9 at
the initial configuration and at configurations drawn within the limits. The ETS's limits are
the model's (a joint without limits gets [-2 pi, 2 pi], where restarts are drawn). The
restarts draw from the C library's ``rand``, which the set-up seeds from the scenario's
generator (``srand``), so that a scenario's answers are a function of its seed.

Visual and collision elements are dropped from the URDF before the toolbox reads it: they
name meshes by ``package://`` URIs that its xacro pass cannot resolve, and kinematics does not
need them. Position level only, ``urdf`` models only, serial chains; no reference.
"""

from __future__ import annotations

import ctypes
import io
import math
import xml.etree.ElementTree as ET
from typing import Any, ClassVar

import numpy as np

from rrbench.errors import Refused
from rrbench.manipulator import Manipulator
from rrbench.method import METHODS, Method, StepResult
from rrbench.methods._urdf_ik import has_orientation, missing_extra
from rrbench.params import NON_NEGATIVE, POSITIVE, Flag, Interval, Options, Param
from rrbench.problem import StepProblem

SOLVERS = ("LM", "GN", "NR")
DAMPINGS = ("chan", "wampler", "sugihara")
#: Limits given to the toolbox for a joint without limits [rad] (restarts are drawn there).
UNLIMITED = 2 * math.pi
#: Largest difference [m] between the toolbox's and the model's frame transforms accepted.
KINEMATICS_TOLERANCE = 1e-9


def solver_tolerance(tolerance: float) -> float:
    """The toolbox's ``tol`` on E = 1/2 e^T W_e e for a bound ``tolerance`` on |e| [m, rad]:
    tolerance^2 / 2 (E < tol exactly when |e| < tolerance, W_e = I)."""
    return 0.5 * float(tolerance) ** 2


def kinematic_urdf(text: str) -> str:
    """The URDF ``text`` without its links' ``visual`` and ``collision`` elements."""
    root = ET.fromstring(text)
    for link in root.iter("link"):
        for tag in ("visual", "collision"):
            for element in link.findall(tag):
                link.remove(element)
    return ET.tostring(root, encoding="unicode")


def chain_ets(urdf: str, frame: str, lower: np.ndarray, upper: np.ndarray) -> Any:
    """The toolbox's ETS from the root link of ``urdf`` to link ``frame``, joints renumbered.

    Its joints get the indices 0 .. n-1 in chain order and the limits ``lower``, ``upper``
    (an infinite one replaced by -+2 pi); Refused when the toolbox cannot read the URDF,
    has no link ``frame``, or finds another number of joints than ``lower`` has.
    """
    import roboticstoolbox as rtb
    from roboticstoolbox.models.URDF.URDFRobot import URDF_file

    try:
        links, name, _ = URDF_file(io.StringIO(kinematic_urdf(urdf)))
        robot = rtb.Robot(links, name=name)
        ets = robot.ets(end=frame)
    except Exception as exc:
        raise Refused(
            "rtb-ik", f"Robotics Toolbox cannot build the chain to {frame!r}: {exc}"
        ) from None
    joints = [et for et in ets if et.isjoint]
    if len(joints) != len(lower):
        raise Refused(
            "rtb-ik",
            f"Robotics Toolbox's chain to {frame!r} has {len(joints)} joints, "
            f"the model {len(lower)} (a joint the model locks?)",
        )
    lo = np.where(np.isfinite(lower), lower, -UNLIMITED)
    hi = np.where(np.isfinite(upper), upper, UNLIMITED)
    for index, et in enumerate(joints):
        et.jindex = index
        et.qlim = np.array([lo[index], hi[index]])
    return rtb.ETS(list(ets))  # a new sequence: its C++ copy reads the new indices and limits


def kinematics_gap(ets: Any, model: Manipulator, q: np.ndarray) -> float:
    """max |T_toolbox(q) - T_model(q)| over the rows of ``q`` [m; rotation entries]."""
    rows = np.atleast_2d(np.asarray(q, dtype=float))
    ours = model.frame_transform(rows)
    gaps = [np.abs(np.asarray(ets.fkine(r)) - t).max() for r, t in zip(rows, ours, strict=True)]
    return float(max(gaps))


@METHODS.register
class RoboticsToolboxIK(Method):
    """Robotics Toolbox's C++ IK (``ik_LM``, ``ik_GN``, ``ik_NR``) on the chain's ETS."""

    name = "rtb-ik"
    description = "Robotics Toolbox's C++ IK (LM Chan/Wampler/Sugihara, GN, NR), on urdf models"
    levels = ("position",)
    references: ClassVar[dict[str, tuple[str, ...]]] = {}
    #: Distributions of the robots extra it needs (a urdf model runs on Pinocchio).
    requirements: ClassVar[tuple[str, ...]] = ("roboticstoolbox-python", "pin")
    parameters = {
        "solver": Param("LM", Options(SOLVERS)),
        "damping": Param("chan", Options(DAMPINGS)),
        "k": Param(1.0, POSITIVE),
        "tolerance": Param(9.9e-7, POSITIVE),
        "iterations": Param(30, Interval(int, 1, None)),
        "searches": Param(100, Interval(int, 1, None)),
        "joint_limits": Param(True, Flag()),
        "pinv": Param(True, Flag()),
        "pinv_damping": Param(0.0, NON_NEGATIVE),
    }

    def setup(self, model: Manipulator) -> None:
        super().setup(model)
        urdf = getattr(model, "urdf_text", None)
        frame = getattr(model, "frame_name", None)
        if not isinstance(urdf, str) or not isinstance(frame, str) or model.n_loops:
            raise Refused("rtb-ik", "needs a serial urdf model", model.identity)
        try:
            import roboticstoolbox  # noqa: F401
        except ImportError:
            raise missing_extra("rtb-ik", "roboticstoolbox-python") from None
        ets = chain_ets(urdf, frame, model.lower, model.upper)
        lower = np.array([et.qlim[0] for et in ets if et.isjoint])
        upper = np.array([et.qlim[1] for et in ets if et.isjoint])
        probes = np.vstack(
            [model.initial_configuration(), self.rng.uniform(lower, upper, (8, model.n_joints))]
        )
        gap = kinematics_gap(ets, model, probes)
        if not gap <= KINEMATICS_TOLERANCE:
            raise Refused(
                "rtb-ik",
                f"Robotics Toolbox's forward kinematics of {frame!r} differ from the model's "
                f"by {gap:.3g} (> {KINEMATICS_TOLERANCE:g})",
                model.identity,
            )
        # the restarts' generator: C's rand, seeded from the scenario's
        ctypes.CDLL(None).srand(int(self.rng.integers(0, 2**31 - 1)))
        self._ets = ets
        self._lower, self._upper = lower, upper
        self._pose = has_orientation(model)
        self._mask = np.array([1.0, 1, 1, 1, 1, 1] if self._pose else [1.0, 1, 1, 0, 0, 0])
        p = self.params
        common = {
            "ilimit": p["iterations"],
            "slimit": p["searches"],
            "tol": solver_tolerance(p["tolerance"]),
            "mask": self._mask,
            "joint_limits": p["joint_limits"],
        }
        if p["solver"] == "LM":
            self._solve = ets.ik_LM
            self._options = dict(common, k=p["k"], method=p["damping"])
        else:
            self._solve = ets.ik_GN if p["solver"] == "GN" else ets.ik_NR
            self._options = dict(common, pinv=p["pinv"], pinv_damping=p["pinv_damping"])

    def step(self, problem: StepProblem) -> StepResult:
        model = problem.model
        seed = np.clip(problem.u0, self._lower, self._upper)
        if self._pose:
            target = model.task_transform(problem.target)
        else:  # the rotation rows are masked: any orientation, the seed's
            target = model.frame_transform(seed).copy()
            target[:3, 3] = np.asarray(problem.target, dtype=float)[:3]
        out = self._solve(target, q0=seed, **self._options)
        label = f"ik_{self.params['solver']}"
        if self.params["solver"] == "LM":
            label += f" ({self.params['damping']})"
        text = f"{label}: {out.searches} searches, {out.iterations} iterations"
        text += f", E {out.residual:.3g}"
        return StepResult(
            np.asarray(out.q, dtype=float).copy() if out.success else seed,
            converged=bool(out.success),
            iterations=int(out.iterations),
            message=text if out.success else f"{label} found no solution; {text}",
        )
