"""Augmented Jacobian: r = n_a - m additional tasks make the step square (5.34)-(5.35).

In actuator coordinates (J qd_a = rhs, J the closed-chain task Jacobian (5.26))
the r additional tasks z = (q_j1, ..., q_jr) of the chosen joints, with
zdot = J_c qd over all joints (J_c: unit rows), become J_c W qd_a = zdot_d - J_c offset
(rrbench.velocity_tools.actuator_rows), and

    J_a qd_a = [J; J_c W] qd_a = [rhs; zdot_d - J_c offset] = ydot_d     (5.35)

is solved exactly (J_a is n_a x n_a). Returned rates: qd = W qd_a + offset.

``tasks`` chooses zdot_d for the chosen joints, with gain K_z = ``task_gain`` [1/s]:

- ``"hold"``: hold them at their values at the first step, zdot_d = -K_z (q_j - q_j,start);
- ``"mid-range"``: drive them to the middle of their range, zdot_d = -K_z (q_j - q_cj)
  (joints with finite limits only).

``joints`` names the r joints (any joints of the model, active or passive). Left
empty it is, for ``hold``, the first r active joints; for ``mid-range``, the first
r active joints with finite limits, completed with passive ones with finite
limits if there are too few. Names are checked in ``setup`` (ConfigError).

Algorithmic singularities (5.35 and after): J_a can be singular where J is not,
when the rows of J and J_c become dependent. The condition number is taken after
scaling the task block and the additional-task block of J_a each to unit largest
singular value, so that the threshold does not depend on their units (m/s against
rad/s) while a singular direction inside either block stays singular. When
cond(J_a) = s_max/s_min exceeds ``max_condition`` the step is ``converged=False``
with the message ``algorithmic singularity: cond(J_a)=...`` (or ``kinematic
singularity: cond(J)=...`` when J itself is that ill-conditioned), and the rates
are the damped solution (J_a^T J_a + lambda^2 I)^-1 J_a^T ydot_d of the scaled
system with lambda = s_max / max_condition, not the exploding exact inverse: each
of its gains s/(s^2 + lambda^2) is at most max_condition / (2 s_max), no more than
the exact inverse's largest gain at the threshold. A threshold tested at the
samples can miss a singularity that a step jumps across.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from rrbench.errors import ConfigError, Refused
from rrbench.manipulator import Manipulator
from rrbench.method import METHODS, Method, StepResult
from rrbench.params import Interval, Options, Param, Text, TupleOf
from rrbench.problem import StepProblem
from rrbench.velocity_tools import (
    actuator_rows,
    damped_least_squares,
    finite_limits,
    non_finite_step,
)


@METHODS.register
class AugmentedJacobian(Method):
    """qd_a = J_a^-1 [rhs; zdot_d] with r joint tasks stacked under J (5.34)-(5.35)."""

    name = "augmented-jacobian"
    description = "augmented Jacobian [J; J_c] with joint-hold or mid-range additional tasks"
    levels = ("velocity",)
    TASKS: ClassVar[tuple[str, ...]] = ("hold", "mid-range")
    parameters = {
        "tasks": Param("hold", Options(TASKS)),
        "joints": Param((), TupleOf(Text())),
        "task_gain": Param(1.0, Interval(float, 0.0, 1e6)),
        "max_condition": Param(1e3, Interval(float, 1.0, 1e16, closed="right")),
    }

    def __init__(self, **params: object) -> None:
        super().__init__(**params)
        self._joints: np.ndarray | None = None
        self._start: np.ndarray | None = None

    def setup(self, model: Manipulator) -> None:
        super().setup(model)
        self._joints = self.choose_joints(model)
        self._start = None

    def choose_joints(self, model: Manipulator) -> np.ndarray:
        """Indices of the r = n_a - m joints whose tasks augment J; see the module docstring."""
        r = len(model.active) - model.task_dim
        key = f"{self.name}[joints]"
        if r < 0:
            raise Refused(
                self.name, f"fewer actuators than task coordinates (n_a - m = {r})", model.name
            )
        limited = set(finite_limits(model).tolist())
        names = self.params["joints"]
        if not names:
            if self.params["tasks"] == "hold":
                chosen = list(model.active[:r])
            else:
                candidates = [i for i in model.active if i in limited]
                candidates += [i for i in model.passive if i in limited]
                chosen = candidates[:r]
                if len(chosen) < r:
                    raise ConfigError(
                        key,
                        f"mid-range needs {r} joints with finite limits; {model.name} has "
                        f"{len(chosen)}",
                        [model.joint_names[i] for i in candidates],
                    )
            return np.array(chosen, dtype=int)
        for joint in names:
            if joint not in model.joint_names:
                raise ConfigError(
                    key, f"unknown joint {joint!r} of {model.name}", model.joint_names
                )
        if len(set(names)) != len(names):
            raise ConfigError(key, f"joints repeat: {names}")
        if len(names) != r:
            raise ConfigError(
                key, f"{model.name} needs exactly {r} additional tasks (n_a - m), got {len(names)}"
            )
        chosen = [model.joint_names.index(joint) for joint in names]
        if self.params["tasks"] == "mid-range":
            for i in chosen:
                if i not in limited:
                    raise ConfigError(
                        key,
                        f"joint {model.joint_names[i]!r} has no finite limits for mid-range",
                        [model.joint_names[j] for j in sorted(limited)],
                    )
        return np.array(chosen, dtype=int)

    def desired_task_rates(self, problem: StepProblem, joints: np.ndarray) -> np.ndarray:
        """zdot_d of the chosen joints: -K_z (q_j - q_j,start) or -K_z (q_j - q_cj)."""
        gain = self.params["task_gain"]
        if self.params["tasks"] == "hold":
            if self._start is None:
                self._start = problem.q[joints].copy()
            goal = self._start
        else:
            goal = 0.5 * (problem.model.lower[joints] + problem.model.upper[joints])
        return -gain * (problem.q[joints] - goal)

    def step(self, problem: StepProblem) -> StepResult:
        if self._joints is None:
            self._joints = self.choose_joints(problem.model)
        joints = self._joints
        form = problem.active_form()
        if (singular := non_finite_step(form)) is not None:
            return singular
        selector = np.eye(problem.n)[joints]  # J_c = dz/dq: unit rows (5.34)
        rows, rates_c = actuator_rows(selector, self.desired_task_rates(problem, joints), form)
        augmented = np.vstack([form.J, rows])  # J_a (5.35)
        desired = np.concatenate([form.rhs, rates_c])
        # The task rows (m/s, say) and the additional-task rows (rad/s) are scaled, block by
        # block, to unit largest singular value, so that the threshold does not depend on
        # units; scaling a block as a whole keeps a singular direction within it singular.
        m = form.J.shape[0]
        scale = np.concatenate(
            [np.full(m, _inverse_norm(form.J)), np.full(len(joints), _inverse_norm(rows))]
        )
        sigma = np.linalg.svd(scale[:, None] * augmented, compute_uv=False)
        condition = sigma[0] / sigma[-1] if sigma[-1] > 0.0 else np.inf
        limit = self.params["max_condition"]
        if not condition <= limit:
            sigma_j = np.linalg.svd(scale[:m, None] * form.J, compute_uv=False)
            cond_j = sigma_j[0] / sigma_j[-1] if sigma_j[-1] > 0.0 else np.inf
            if cond_j > limit:
                message = f"kinematic singularity: cond(J)={cond_j:.3g} > {limit:g}"
            else:
                message = f"algorithmic singularity: cond(J_a)={condition:.3g} > {limit:g}"
            lam = sigma[0] / limit
            rates = damped_least_squares(scale[:, None] * augmented, scale * desired, lam**2)
            return StepResult(form.full(rates), converged=False, iterations=1, message=message)
        rates = np.linalg.solve(augmented, desired)
        return StepResult(form.full(rates), converged=True, iterations=1)


def _inverse_norm(block: np.ndarray) -> float:
    """1 / sigma_max(block), or 1 for a zero block."""
    norm = float(np.linalg.norm(block, 2)) if block.size else 0.0
    return 1.0 / norm if norm > 0.0 else 1.0
