"""TRAC-IK (Beeson and Ames, Humanoids 2015) through the ``pytracik`` bindings, on ``urdf`` models.

Called as its users call it: one ``TRAC_IK(base, tip, urdf, timeout, eps, solve_type)`` solver
per scenario, built from the model's URDF text (its root link to the model's task frame), then
per step ``ik(solver, seed, x, y, z, qx, qy, qz, qw)`` with the target frame's position [m] and
unit quaternion in x, y, z, w order; it returns the status first (negative: no solution within
``timeout`` seconds), then the joint values. TRAC-IK runs two solvers concurrently until the
first success (``Speed``) or the whole timeout: KDL's Newton-Raphson on the pose error with
random restarts when it stalls or leaves the limits, and an SQP (NLopt) on the same error
within the limits. ``solve_type`` chooses what it returns among the solutions found in the
timeout: ``Speed`` the first; ``Distance`` the one nearest the seed (sum of squared joint
differences); ``Manip1`` the largest manipulability sqrt(det(J J^T)); ``Manip2`` the smallest
ratio of the Jacobian's smallest to largest singular value, inverted (the best-conditioned):
the last three are TRAC-IK's own redundancy resolutions. The scenario's objective is not
TRAC-IK's criterion; the framework grades it anyway, from the configurations returned.
``tolerance`` is TRAC-IK's eps: every component of the pose error twist (position [m], rotation
[rad]) below it.

Facts about the bindings (pytracik 0.0.3), measured here:

- they read zero-width joint limits from the Panda URDF of example-robot-data (lower = upper =
  0 for most joints), so the model's limits are set with ``set_joint_limits`` after
  construction; a joint without limits (a continuous joint) gets [-2 pi, 2 pi], which TRAC-IK
  ignores for continuous joints (it samples restarts within 2 pi of the seed);
- the constructor prints KDL's warnings to the C stdout (the Panda's root link has an inertia),
  which is captured here so that a run's output stays clean; a tip frame that is not on a
  chain from the root gives a chain of 0 joints, on which ``ik`` aborts the process: refused
  here before any call;
- they expose no tolerance bounds (TRAC-IK's ``bounds`` twist, which frees the orientation),
  so a position task is solved as pose problems: first with the frame's orientation at the
  seed, then, while that fails, with the orientations at ``orientation_tries`` configurations
  drawn uniformly within the limits from the scenario's generator (each try up to
  ``timeout``); the answer is graded on the position task only.

Position level only, ``urdf`` models only (TRAC-IK needs the URDF), serial chains; TRAC-IK is
no reference (it certifies nothing about the objective). Its result depends on the timeout and
so on the machine's speed, like every time-budgeted solver.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from typing import Any, ClassVar

import numpy as np

from rrbench.errors import Refused
from rrbench.manipulator import Manipulator
from rrbench.method import METHODS, Method, StepResult
from rrbench.methods._urdf_ik import has_orientation, missing_extra
from rrbench.params import POSITIVE, Interval, Options, Param
from rrbench.problem import StepProblem

SOLVE_TYPES = ("Speed", "Distance", "Manip1", "Manip2")
#: Limits given to TRAC-IK for a joint without limits [rad] (ignored for continuous joints).
UNLIMITED = 2 * math.pi


@contextlib.contextmanager
def captured_stdout() -> Iterator[list[str]]:
    """Capture what C code writes to file descriptor 1; the text is in the yielded list after."""
    out: list[str] = []
    sys.stdout.flush()
    saved = os.dup(1)
    with tempfile.TemporaryFile(mode="w+b") as sink:
        os.dup2(sink.fileno(), 1)
        try:
            yield out
        finally:
            sys.stdout.flush()
            os.dup2(saved, 1)
            os.close(saved)
            sink.seek(0)
            out.append(sink.read().decode(errors="replace"))


def chain_joints(urdf: str, tip: str) -> tuple[str, list[str]]:
    """The root link of ``urdf`` and the movable joints from it to link ``tip``, root first."""
    root = ET.fromstring(urdf)
    parent_of: dict[str, tuple[str, str, str]] = {}
    for joint in root.iter("joint"):
        child, parent = joint.find("child"), joint.find("parent")
        if child is None or parent is None:
            continue
        parent_of[child.get("link", "")] = (
            parent.get("link", ""),
            joint.get("name", ""),
            joint.get("type", ""),
        )
    links = {link.get("name", "") for link in root.iter("link")}
    roots = sorted(links - set(parent_of))
    if tip not in links:
        raise Refused("trac-ik", f"the URDF has no link {tip!r} (TRAC-IK's tip)")
    joints, link = [], tip
    while link in parent_of:
        link, name, kind = parent_of[link]
        if kind != "fixed":
            joints.append(name)
    if link not in roots:
        raise Refused("trac-ik", f"link {tip!r} does not hang from a root link of the URDF")
    return link, joints[::-1]


def quaternion_xyzw(rot: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of the rotation matrix ``rot`` (Shepperd's method)."""
    r = np.asarray(rot, dtype=float)
    trace = r[0, 0] + r[1, 1] + r[2, 2]
    if trace > 0:
        s = 2.0 * math.sqrt(1.0 + trace)
        w, x, y, z = (
            0.25 * s,
            (r[2, 1] - r[1, 2]) / s,
            (r[0, 2] - r[2, 0]) / s,
            (r[1, 0] - r[0, 1]) / s,
        )
    elif r[0, 0] >= r[1, 1] and r[0, 0] >= r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        w, x, y, z = (
            (r[2, 1] - r[1, 2]) / s,
            0.25 * s,
            (r[0, 1] + r[1, 0]) / s,
            (r[0, 2] + r[2, 0]) / s,
        )
    elif r[1, 1] >= r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        w, x, y, z = (
            (r[0, 2] - r[2, 0]) / s,
            (r[0, 1] + r[1, 0]) / s,
            0.25 * s,
            (r[1, 2] + r[2, 1]) / s,
        )
    else:
        s = 2.0 * math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        w, x, y, z = (
            (r[1, 0] - r[0, 1]) / s,
            (r[0, 2] + r[2, 0]) / s,
            (r[1, 2] + r[2, 1]) / s,
            0.25 * s,
        )
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    return x / norm, y / norm, z / norm, w / norm


@METHODS.register
class TracIK(Method):
    """TRAC-IK's inverse kinematics (KDL-RR and SQP, concurrently) via pytracik."""

    name = "trac-ik"
    description = "TRAC-IK (pytracik): KDL Newton-Raphson with restarts and SQP, on urdf models"
    levels = ("position",)
    references: ClassVar[dict[str, tuple[str, ...]]] = {}
    #: Two solvers race in threads under a wall-clock timeout: the answer is not a
    #: function of the seed alone.
    deterministic: ClassVar[bool] = False
    #: Distributions of the robots extra it needs (a urdf model runs on Pinocchio).
    requirements: ClassVar[tuple[str, ...]] = ("pytracik", "pin")
    #: Its ``timeout`` is a wall-clock budget [s]: its scenarios run alone (rrbench.run.runner).
    wall_clock_budget: ClassVar[str] = "timeout"
    parameters = {
        "solve_type": Param("Speed", Options(SOLVE_TYPES)),
        "timeout": Param(0.005, POSITIVE),
        "tolerance": Param(1e-5, POSITIVE),
        "orientation_tries": Param(8, Interval(int, 0, None)),
    }

    def setup(self, model: Manipulator) -> None:
        super().setup(model)
        urdf = getattr(model, "urdf_text", None)
        tip = getattr(model, "frame_name", None)
        if not isinstance(urdf, str) or not isinstance(tip, str) or model.n_loops:
            raise Refused("trac-ik", "needs a serial urdf model", model.identity)
        try:
            import pytracik
        except ImportError:
            raise missing_extra("trac-ik", "pytracik") from None
        base, names = chain_joints(urdf, tip)
        if names != list(model.joint_names):
            raise Refused(
                "trac-ik",
                f"TRAC-IK's chain {base} -> {tip} has joints {names}, "
                f"the model {list(model.joint_names)}",
                model.identity,
            )
        solve_type = getattr(pytracik.SolveType, self.params["solve_type"])
        with captured_stdout() as printed:
            solver = pytracik.TRAC_IK(
                base,
                tip,
                urdf,
                self.params["timeout"],
                self.params["tolerance"],
                solve_type,
            )
            count = pytracik.get_num_joints(solver)
        if count != model.n_joints:
            raise Refused(
                "trac-ik",
                f"TRAC-IK built a chain of {count} joints for {model.n_joints}: "
                f"{printed[0].strip()}",
                model.identity,
            )
        lower = np.where(np.isfinite(model.lower), model.lower, -UNLIMITED)
        upper = np.where(np.isfinite(model.upper), model.upper, UNLIMITED)
        pytracik.set_joint_limits(solver, lower.tolist(), upper.tolist())
        self._lib: Any = pytracik
        self._solver = solver
        self._lower, self._upper = lower, upper
        self._pose = has_orientation(model)

    def _solve(self, seed: np.ndarray, position: np.ndarray, rot: np.ndarray) -> np.ndarray:
        """One ``ik`` call: (status, q_1 .. q_n)."""
        return np.asarray(
            self._lib.ik(self._solver, seed, *position.tolist(), *quaternion_xyzw(rot)),
            dtype=float,
        )

    def step(self, problem: StepProblem) -> StepResult:
        model = problem.model
        seed = np.clip(problem.u0, self._lower, self._upper)
        if self._pose:
            frame = model.task_transform(problem.target)
            orientations = [frame[:3, :3]]
            position = frame[:3, 3]
        else:
            # no free-orientation bounds in the bindings: the seed's orientation first, then
            # orientations reached at random configurations
            position = np.asarray(problem.target, dtype=float)[:3]
            orientations = [model.frame_transform(seed)[:3, :3]]
            tries = self.params["orientation_tries"]
            if tries:
                samples = self.rng.uniform(self._lower, self._upper, (tries, model.n_joints))
                orientations += list(model.frame_transform(samples)[..., :3, :3])
        status = -1.0
        for attempt, rot in enumerate(orientations):
            out = self._solve(seed, position, rot)
            status = float(out[0])
            if status >= 0:
                where = "" if self._pose else f" (orientation {attempt + 1} of {len(orientations)})"
                return StepResult(
                    out[1:].copy(),
                    converged=True,
                    iterations=attempt + 1,
                    message=f"TRAC-IK {self.params['solve_type']}: status {status:g}{where}",
                )
        return StepResult(
            seed,
            converged=False,
            iterations=len(orientations),
            message=(
                f"TRAC-IK found no solution within {self.params['timeout']:g} s "
                f"(status {status:g}, {len(orientations)} orientation(s) tried)"
            ),
        )
