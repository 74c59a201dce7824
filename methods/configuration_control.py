"""Seraji's configuration control: weighted damped least squares over part-time tasks.

In actuator coordinates (J qd_a = rhs, J the closed-chain task Jacobian (5.26))
the rates minimise (5.38)

    F = (J qd_a - rhs)^T W_e (J qd_a - rhs) + (J_c qd - zdot_d)^T W_c (J_c qd - zdot_d)
        + qd_a^T W_v qd_a,        qd = W qd_a + offset,

that is (5.39), with J_c W in place of J_c and zdot_d - J_c offset in place of zdot_d:

    qd_a = (J^T W_e J + (J_c W)^T W_c (J_c W) + W_v)^-1 (J^T W_e rhs + (J_c W)^T W_c zdot_c)

solved as the equivalent stacked least-squares problem (same minimiser, better
conditioned than forming the normal matrix). W_e = ``we`` I and W_v = ``wv`` I
(W_v acts on the actuator rates). Returned rates: qd = W qd_a + offset.

Additional tasks, both part-time (their weights vanish away from trouble):

- Joint limits (the W_c formula after (5.39), (5.40)-(5.42)): z = q over the joints
  with finite limits (active or passive), J_c = I, zdot_d = 0, weight
  W_c,ii = cosine buffer rising from 0 to ``w0`` within tau_i of a limit, with
  tau_i = ``tau`` x (q_max - q_min): ``tau`` is a fraction of each joint's range,
  so one value serves revolute and prismatic joints. ``w0 = 0`` turns the task off.
  The thesis's task penalises a joint in its buffer whichever way it moves, also
  away from the limit, which can freeze a joint that starts in its buffer (the
  thesis manipulator's s3 does, on trajectory 1). ``one_sided = true`` keeps the
  weight only for joints whose previous rate pointed toward their nearer limit
  (the rule of Chan & Dubey, IEEE Trans. Robot. Autom. 11(2), 1995, for weighted
  least-norm); the default is the thesis's two-sided task.
- Obstacles (5.43)-(5.52): ``obstacles`` is a flat tuple of static surfaces of
  influence in the space of the model's link segments: (x, y, r, x, y, r, ...) for
  a planar model, (x, y, z, r, ...) for a spatial one [m]. For every link segment
  and obstacle the critical point x_c (closest point of the segment, clipped to it)
  gives z = r_o - d_c (5.48); while the segment is inside the surface of influence
  (d_c < r_o) the row J_c = -u^T J_xc (5.52), with zdot_d = 0 (5.50)-(5.51), enters
  with weight ``wo``. The rows are those of all joints (rrbench.velocity_tools);
  they act on the actuator rates through W and the offset like every other row.

Weights have the units that make F a sum of squared rates: W_e in 1/(task unit)^2
per (1/s)^2, W_c and W_v per (rad/s)^2 or (m/s)^2; with W_e = 1, W_v = ``wv`` is
lambda^2 of damped least squares (5.37).
"""

from __future__ import annotations

import numpy as np

from rrbench.errors import ConfigError, Refused
from rrbench.manipulator import Manipulator
from rrbench.method import METHODS, Method, StepResult
from rrbench.params import Flag, Interval, Param, TupleOf
from rrbench.problem import StepProblem
from rrbench.velocity_tools import (
    actuator_rows,
    cosine_buffer_weight,
    finite_limits,
    non_finite_step,
    obstacle_rows,
)


@METHODS.register
class ConfigurationControl(Method):
    """Weighted damped least squares with part-time joint-limit and obstacle tasks (5.38)-(5.52)."""

    name = "configuration-control"
    description = "Seraji's configuration control: joint-limit and obstacle part-time tasks"
    levels = ("velocity",)
    parameters = {
        "we": Param(1.0, Interval(float, 0.0, 1e9)),
        "wv": Param(1e-4, Interval(float, 0.0, 1e9)),
        "w0": Param(100.0, Interval(float, 0.0, 1e9)),
        "tau": Param(0.1, Interval(float, 0.0, 0.5, closed="right")),
        "one_sided": Param(False, Flag()),
        "obstacles": Param((), TupleOf(Interval(float, -1e3, 1e3), multiple_of=3)),
        "wo": Param(100.0, Interval(float, 0.0, 1e9)),
    }

    def __init__(self, **params: object) -> None:
        super().__init__(**params)  # the framework checked the domains
        self._obstacles: np.ndarray | None = None

    def setup(self, model: Manipulator) -> None:
        super().setup(model)
        self._obstacles = self.obstacle_array(model)

    def obstacle_array(self, model: Manipulator) -> np.ndarray:
        """The obstacles as rows (centre, radius), shape (n_obstacles, dim + 1) [m]."""
        values = np.asarray(self.params["obstacles"], dtype=float)
        dim = len(model.spec.gravity)
        key = f"{self.name}[obstacles]"
        if values.size % (dim + 1):
            layout = "(x, y, r, ...)" if dim == 2 else "(x, y, z, r, ...)"
            raise ConfigError(
                key, f"{model.name} has {dim}-D links: give {layout}, got {values.size} numbers"
            )
        obstacles = values.reshape(-1, dim + 1)
        if np.any(obstacles[:, -1] <= 0.0):
            raise ConfigError(key, f"radii must be > 0, got {tuple(obstacles[:, -1])}")
        if obstacles.size and not model.segment_names:
            raise Refused(self.name, "declares no link segments to check obstacles on", model.name)
        return obstacles

    def step(self, problem: StepProblem) -> StepResult:
        if self._obstacles is None:
            self._obstacles = self.obstacle_array(problem.model)
        model = problem.model
        form = problem.active_form()
        if (singular := non_finite_step(form)) is not None:
            return singular
        n_active = form.J.shape[1]
        blocks = [np.sqrt(self.params["we"]) * form.J]
        targets = [np.sqrt(self.params["we"]) * form.rhs]
        notes = []

        limited = finite_limits(model)
        w0 = self.params["w0"]
        if limited.size and w0 > 0.0:
            lower, upper = model.lower[limited], model.upper[limited]
            width = self.params["tau"] * (upper - lower)
            weight = cosine_buffer_weight(problem.q[limited], lower, upper, width, w0)
            if self.params["one_sided"]:
                # Only joints whose last rate pointed at their nearer limit (Chan & Dubey).
                centre = 0.5 * (lower + upper)
                toward = problem.u0[limited] * (problem.q[limited] - centre) > 0.0
                weight = np.where(toward, weight, 0.0)
            on = weight > 0.0
            if on.any():
                rows, rates = actuator_rows(
                    np.eye(model.n_joints)[limited[on]], np.zeros(int(on.sum())), form
                )  # z = q, J_c = I, zdot_d = 0 (5.40)-(5.42)
                scale = np.sqrt(weight[on])[:, None]
                blocks.append(scale * rows)
                targets.append(scale[:, 0] * rates)
                notes.append("joint limits: " + ",".join(model.joint_names[i] for i in limited[on]))

        wo = self.params["wo"]
        if self._obstacles.size and wo > 0.0:
            task = obstacle_rows(model, problem.q, self._obstacles)
            if task.active.any():
                # zdot_d = 0 (5.51): the link may not approach the obstacle any further.
                rows, rates = actuator_rows(
                    task.rows[task.active], np.zeros(int(task.active.sum())), form
                )
                blocks.append(np.sqrt(wo) * rows)
                targets.append(np.sqrt(wo) * rates)
                hit = sorted({model.segment_names[s] for s in task.segment[task.active]})
                notes.append("obstacles: " + ",".join(hit))

        wv = self.params["wv"]
        blocks.append(np.sqrt(wv) * np.eye(n_active))
        targets.append(np.zeros(n_active))
        stacked, desired = np.vstack(blocks), np.concatenate(targets)
        rates = np.linalg.lstsq(stacked, desired, rcond=None)[0]  # (5.39)
        return StepResult(form.full(rates), converged=True, iterations=1, message="; ".join(notes))
