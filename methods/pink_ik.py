"""pink: differential inverse kinematics of ``pin-pink`` (Caron et al.) at the velocity level.

Called as its users call it: a ``pink.Configuration`` on the ``urdf`` model's Pinocchio model, a
``FrameTask`` on the model's task frame and a ``PostureTask``, and per step
``solve_ik(configuration, tasks, dt, solver)``, which solves the weighted least-squares QP

    min_dq  sum_tasks || J_t dq + alpha_t e_t(q) ||^2_{W_t} + damping ||dq||^2
    s.t.    the configuration limits (q + dq within the joint limits, approached at rate 0.5)
            and the URDF's joint velocity limits, |dq / dt| <= v_max,

and returns the joint rates v = dq / dt [rad/s], which the framework integrates (7.103). The
frame task's target is the pose of the trajectory at the next instant,
x_d(t_k) + xd_d dt + xdd_d dt^2 / 2, with gain alpha = 1: dq moves the frame onto it to first
order, so the task is closed-loop by itself (``feedback_gain`` changes only the framework's own
A u = b rows, which pink does not read). Its error e is the body twist log(T_frame^-1 T_target)
weighted by ``position_cost`` [1/m] and ``orientation_cost`` [1/rad] (0 for a position task).
The redundancy resolution is the posture task, e = q - q_posture with the model's initial
configuration as q_posture (the middle of the joint ranges for ``urdf`` models), weighted by
``posture_cost`` [1/rad]: a soft pull that the frame task dominates. The tasks are soft: the
answer trades a little task error for posture, and the framework's verdict says how much. The
scenario's objective is not pink's criterion; the framework grades it anyway.

The QP backend is ``solver`` through ``qpsolvers``; the default ``daqp`` (Arnstrom, Bemporad and
Axehill 2022) is a dual active-set solver for small dense QPs: this QP has one variable per joint
and box-like constraints, which an active-set method solves exactly (the active limits are
found, not approximated to a tolerance as by OSQP's ADMM) and in microseconds, without sparse
factorisations or tuning. Any solver of ``qpsolvers.available_solvers`` can be named.

Velocity level only, ``urdf`` models only (pink needs the Pinocchio model), serial chains; pink
is no reference.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from rrbench.errors import ConfigError, Refused
from rrbench.manipulator import Manipulator
from rrbench.method import METHODS, Method, StepResult
from rrbench.methods._urdf_ik import has_orientation, missing_extra
from rrbench.params import NON_NEGATIVE, POSITIVE, Param, Text
from rrbench.problem import StepProblem


@METHODS.register
class PinkIK(Method):
    """pin-pink's differential IK: frame task + posture task as a QP, velocity level."""

    name = "pink"
    description = "pin-pink differential IK (frame task, posture task) as a QP, on urdf models"
    levels = ("velocity",)
    references: ClassVar[dict[str, tuple[str, ...]]] = {}
    #: Distributions of the robots extra it needs (daqp: the default QP solver).
    requirements: ClassVar[tuple[str, ...]] = ("pin-pink", "qpsolvers", "daqp", "pin")
    parameters = {
        "solver": Param("daqp", Text()),
        "position_cost": Param(1.0, POSITIVE),
        "orientation_cost": Param(1.0, NON_NEGATIVE),
        "posture_cost": Param(1e-3, NON_NEGATIVE),
        "damping": Param(1e-12, NON_NEGATIVE),
    }

    def setup(self, model: Manipulator) -> None:
        super().setup(model)
        chain = getattr(model, "chain", None)
        frame = getattr(model, "frame_name", None)
        pin_model = getattr(chain, "model", None)
        if pin_model is None or not isinstance(frame, str) or model.n_loops:
            raise Refused("pink", "needs a serial urdf model", model.identity)
        try:
            import pink
            import qpsolvers
            from pink.tasks import FrameTask, PostureTask
        except ImportError:
            raise missing_extra("pink", "pin-pink") from None
        solver = self.params["solver"]
        if solver not in qpsolvers.available_solvers:
            raise ConfigError(
                "pink[solver]",
                f"QP solver {solver!r} is not available",
                qpsolvers.available_solvers,
            )
        if pin_model.nq != model.n_joints or pin_model.nv != model.n_joints:
            raise Refused("pink", "Pinocchio's nq, nv differ from its joints", model.identity)
        self._pink: Any = pink
        self._pose = has_orientation(model)
        q0 = model.initial_configuration()
        self._configuration = pink.Configuration(pin_model, pin_model.createData(), q0)
        self._frame_task = FrameTask(
            frame,
            position_cost=self.params["position_cost"],
            orientation_cost=self.params["orientation_cost"] if self._pose else 0.0,
            gain=1.0,
        )
        self._posture_task = PostureTask(cost=self.params["posture_cost"])
        self._posture_task.set_target(q0)
        self._solver = solver

    def step(self, problem: StepProblem) -> StepResult:
        import pinocchio as pin
        from pink.exceptions import PinkError

        model = problem.model
        dt = problem.dt
        upcoming = problem.target + problem.target_rate * dt + 0.5 * problem.target_accel * dt**2
        configuration = self._configuration
        configuration.update(np.array(problem.q, dtype=float))
        if self._pose:
            frame = model.task_transform(upcoming)
        else:  # the orientation is free (cost 0): keep the current one
            frame = model.frame_transform(problem.q).copy()
            frame[:3, 3] = upcoming[:3]
        self._frame_task.set_target(pin.SE3(frame[:3, :3].copy(), frame[:3, 3].copy()))
        try:
            velocity = self._pink.solve_ik(
                configuration,
                [self._frame_task, self._posture_task],
                dt,
                solver=self._solver,
                damping=self.params["damping"],
                safety_break=True,
            )
        except PinkError as exc:  # no QP solution, or a state outside the limits
            return StepResult(
                np.zeros(problem.n),
                converged=False,
                iterations=1,
                message=f"pink: {type(exc).__name__}: {exc}",
            )
        return StepResult(
            np.asarray(velocity, dtype=float),
            converged=True,
            iterations=1,
            message=f"pink QP ({self._solver})",
        )
