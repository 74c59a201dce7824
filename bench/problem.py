"""One step of a redundancy-resolution problem, as a method sees it.

At step k the unknown u of the level must satisfy equality constraints c(u) = 0
and bounds lower <= u <= upper, and should minimise the objective:

- position:      u = q_k;   c(u) = [f(u) - x_d(t_k); g(u)] (7.49)-(7.54);
                 bounds: the joint limits (7.55)-(7.60), with drive limits
                 intersected with q_{k-1} - v dt <= q_k <= q_{k-1} + v dt.
- velocity:      u = qd_k at q_k;  c(u) = A u - b with A = [f_q; g_q] (5.23)-(5.24),
                 b = [xd_d + K (x_d - f(q_k)); -K g(q_k)];
                 bounds (7.106)-(7.107): (q_min - q_k)/dt <= qd <= (q_max - q_k)/dt.
- acceleration:  u = qdd_k at (q_k, qd_k);  c(u) = A u - b with the same A and
                 b = [xdd_d - fdot_q qd + 2K (xd_d - f_q qd) + K^2 (x_d - f(q));
                      -gdot_q qd - 2K g_q qd - K^2 g(q)]  (Appendix D, derived);
                 bounds (7.119)-(7.120):
                 (q_min - q_k - 2 qd_k dt)/dt^2 <= qdd <= (q_max - q_k - 2 qd_k dt)/dt^2
                 with the thesis's explicit scheme (they keep q_{k+2} inside the
                 limits); with the semi-implicit scheme q_{k+1} = q_k + qd_k dt +
                 qdd_k dt^2 is the next position they bound:
                 (q_min - q_k - qd_k dt)/dt^2 <= qdd <= (q_max - q_k - qd_k dt)/dt^2,
                 and with the trapezoidal one q_{k+1} = q_k + qd_k dt + qdd_k dt^2/2.

Drive limits the model declares (Manipulator.drive_limits: |qd| <= v, |qdd| <= a)
intersect these bounds: at the velocity level -v <= qd <= v; at the acceleration
level -a <= qdd <= a and (-v - qd_k)/dt <= qdd <= (v - qd_k)/dt, which keeps the
next rates qd_{k+1} = qd_k + qdd_k dt within v. Without them (the thesis's
problem) the acceleration bounds, divided by dt^2, are far wider than any
physical acceleration.

K [1/s] is the feedback gain: K = 0 is the thesis's open-loop formulation, whose
errors, once made by the integration, are never corrected; K > 0 closes the loop
on the task error (closed-loop inverse kinematics) and on the loop-closure
residual (Baumgarte stabilisation, critically damped at the acceleration level).

The framework, not the method, evaluates the objective; the counters here are
what the results report as evaluations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from rrbench.manipulator import Manipulator
from rrbench.objectives import Objective
from rrbench.trajectory import TaskSample

if TYPE_CHECKING:
    from rrbench.method import Resolution
    from rrbench.trajectory import TaskTrajectory

#: Integration schemes of the acceleration level (rrbench.method): the thesis's explicit
#: Euler (7.113)-(7.115), the semi-implicit (symplectic) Euler and the trapezoidal step.
INTEGRATORS: tuple[str, ...] = ("explicit", "semi-implicit", "trapezoidal")


def position_bounds(model: Manipulator, q: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The position step's box [m or rad]: the joint limits (7.55)-(7.60), intersected
    with q_k +- v dt for the model's rate limits v (drive limits), so that a position-level
    resolution can move no joint faster than its drive from one step to the next."""
    reach = model.rate_limit * dt
    with np.errstate(invalid="ignore"):
        lo = np.where(np.isfinite(reach), q - reach, -np.inf)
        hi = np.where(np.isfinite(reach), q + reach, np.inf)
    return np.maximum(model.lower, lo), np.minimum(model.upper, hi)


def rate_bounds(model: Manipulator, q: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Joint-rate bounds that keep q + qd dt inside the limits (7.103)-(7.107) [units/s],
    intersected with the model's rate limits -v <= qd <= v."""
    with np.errstate(invalid="ignore"):
        lo, hi = (model.lower - q) / dt, (model.upper - q) / dt
    return np.maximum(lo, -model.rate_limit), np.minimum(hi, model.rate_limit)


def acceleration_bounds(
    model: Manipulator, q: np.ndarray, qd: np.ndarray, dt: float, integrator: str = "explicit"
) -> tuple[np.ndarray, np.ndarray]:
    """Acceleration bounds [units/s^2]: position limits, then the drive limits.

    Explicit scheme: keep q_{k+2} = q + 2 qd dt + qdd dt^2 inside the limits
    (7.113)-(7.120); semi-implicit: keep q_{k+1} = q + qd dt + qdd dt^2 inside them;
    trapezoidal: q_{k+1} = q + qd dt + qdd dt^2 / 2.
    Intersected with -a <= qdd <= a and (-v - qd)/dt <= qdd <= (v - qd)/dt, the
    model's acceleration and rate limits.
    """
    if integrator not in INTEGRATORS:
        raise ValueError(f"unknown integrator {integrator!r}; accepted: {INTEGRATORS}")
    # q_next = q + lead qd dt + curve qdd dt^2 is the position the bounds keep inside
    lead, curve = {"explicit": (2.0, 1.0), "semi-implicit": (1.0, 1.0)}.get(integrator, (1.0, 0.5))
    with np.errstate(invalid="ignore"):
        lo = (model.lower - q - lead * qd * dt) / (curve * dt**2)
        hi = (model.upper - q - lead * qd * dt) / (curve * dt**2)
    lo = np.where(np.isfinite(model.lower), lo, -np.inf)
    hi = np.where(np.isfinite(model.upper), hi, np.inf)
    v, a = model.rate_limit, model.acceleration_limit
    with np.errstate(invalid="ignore"):
        rate_lo = np.where(np.isfinite(v), (-v - qd) / dt, -np.inf)
        rate_hi = np.where(np.isfinite(v), (v - qd) / dt, np.inf)
    return np.maximum(np.maximum(lo, rate_lo), -a), np.minimum(np.minimum(hi, rate_hi), a)


def step_bounds(
    model: Manipulator,
    level: str,
    q: np.ndarray,
    qd: np.ndarray,
    dt: float,
    integrator: str = "explicit",
) -> tuple[np.ndarray, np.ndarray]:
    """The box lower <= u <= upper of an integrated level's step, batched over leading axes.

    Velocity level: :func:`rate_bounds` (7.106)-(7.107) [units/s]; acceleration level:
    :func:`acceleration_bounds` (7.119)-(7.120) with ``integrator`` [units/s^2]; both
    intersected with the model's drive limits. ``q``, ``qd`` have shape (..., n).
    """
    if level == "velocity":
        return rate_bounds(model, q, dt)
    if level == "acceleration":
        return acceleration_bounds(model, q, qd, dt, integrator)
    raise ValueError(f"no step box at level {level!r}; accepted: velocity, acceleration")


def step_equations(
    model: Manipulator,
    level: str,
    q: np.ndarray,
    qd: np.ndarray,
    x: np.ndarray,
    xd: np.ndarray,
    xdd: np.ndarray,
    feedback_gain: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """A u = b of an integrated level's step, batched over the leading axes of ``q``.

    A = [f_q; g_q] (..., m + l, n) at q; with K = ``feedback_gain`` [1/s]:

    - velocity (5.23)-(5.24): b = [xd_d + K (x_d - f(q)); -K g(q)] [units/s];
    - acceleration (Appendix D, derived):
      b = [xdd_d - fdot_q qd + 2K (xd_d - f_q qd) + K^2 (x_d - f(q));
      -gdot_q qd - 2K g_q qd - K^2 g(q)] [units/s^2].

    ``q``, ``qd`` (..., n) are the state, ``x``, ``xd``, ``xdd`` (..., m) the target
    and its derivatives; the one home of these equations, for the step problems
    (:func:`build_step`) and for the framework's verdict (rrbench.run.metrics).
    """
    q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
    batch = q.shape[:-1]
    a = model.constraint_jacobian(q)
    k = float(feedback_gain)
    task_err = np.asarray(x, dtype=float) - model.task(q)
    loop = model.loop_closure(q) if model.n_loops else np.zeros(batch + (0,))
    if level == "velocity":
        b = np.concatenate([xd + k * task_err, -k * loop], axis=-1)
    elif level == "acceleration":
        task_rate = np.einsum("...ij,...j->...i", model.task_jacobian(q), qd)
        if model.n_loops:
            loop_rate = np.einsum("...ij,...j->...i", model.loop_closure_jacobian(q), qd)
            loop_bias = model.loop_closure_bias(q, qd)
        else:
            loop_rate = loop_bias = np.zeros(batch + (0,))
        b = np.concatenate(
            [
                xdd - model.task_bias(q, qd) + 2 * k * (xd - task_rate) + k**2 * task_err,
                -loop_bias - 2 * k * loop_rate - k**2 * loop,
            ],
            axis=-1,
        )
    else:
        raise ValueError(f"no step equations at level {level!r}; accepted: velocity, acceleration")
    return a, b


@dataclass(frozen=True)
class State:
    """The state a step starts from: the configuration q (n,) and joint rates qd (n,)
    [units/s]; ``qd`` None is rest (zero rates), as at the position level."""

    q: np.ndarray
    qd: np.ndarray | None = None


@dataclass(frozen=True)
class ActiveForm:
    """A velocity- or acceleration-level step in actuator coordinates.

    Every u with A u = b is u = W u_a + offset, where W = dq/dq_a (velocity_map)
    and offset has zero active part and passive part g_p^-1 b_loop; the task rows
    become J u_a = rhs with J = f_q W the closed-chain task Jacobian (5.26) and
    rhs = b_task - f_q offset. For a serial chain W = I, offset = 0, J = f_q.
    """

    J: np.ndarray
    rhs: np.ndarray
    W: np.ndarray
    offset: np.ndarray

    def full(self, u_active: np.ndarray) -> np.ndarray:
        """All joints' rates (or accelerations) from the actuators' ones."""
        return self.W @ np.asarray(u_active, dtype=float) + self.offset


@dataclass
class StepProblem:
    """The problem of one step: minimise objective(u) s.t. c(u) = 0, lower <= u <= upper."""

    model: Manipulator
    level: str
    objective: Objective
    step: int
    t: float
    dt: float
    q: np.ndarray
    qd: np.ndarray
    target: np.ndarray
    target_rate: np.ndarray
    target_accel: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    u0: np.ndarray
    A: np.ndarray | None = None
    b: np.ndarray | None = None
    evaluations: int = field(default=0, init=False)
    gradient_evaluations: int = field(default=0, init=False)

    @property
    def n(self) -> int:
        return self.model.n_joints

    @property
    def linear(self) -> bool:
        """True at the velocity and acceleration levels, where c(u) = A u - b."""
        return self.A is not None

    def cost(self, u: np.ndarray) -> np.ndarray:
        """Objective at ``u`` (batched over leading axes); each point counts as one evaluation."""
        u = np.asarray(u, dtype=float)
        self.evaluations += int(np.prod(u.shape[:-1], dtype=int))
        return self.objective.value(self.model, self.level, self.q, self.qd, u)

    def cost_gradient(self, u: np.ndarray) -> np.ndarray:
        """Gradient of the objective with respect to ``u``."""
        u = np.asarray(u, dtype=float)
        self.gradient_evaluations += int(np.prod(u.shape[:-1], dtype=int))
        return self.objective.gradient(self.model, self.level, self.q, self.qd, u)

    def equality(self, u: np.ndarray) -> np.ndarray:
        """Equality-constraint residual c(u), shape (..., m + k)."""
        u = np.asarray(u, dtype=float)
        if self.A is not None:
            return np.einsum("ij,...j->...i", self.A, u) - self.b
        task = self.model.task(u) - self.target
        return np.concatenate([task, self.model.loop_closure(u)], axis=-1)

    def active_form(self) -> ActiveForm:
        """This (linear) step in actuator coordinates; see :class:`ActiveForm`."""
        if self.A is None or self.b is None:
            raise ValueError("active_form() exists at the velocity and acceleration levels only")
        model = self.model
        m = model.task_dim
        w = model.velocity_map(self.q)
        offset = np.zeros(model.n_joints)
        if model.n_loops:
            g_q = self.A[m:]
            offset[model.passive] = np.linalg.solve(g_q[:, model.passive], self.b[m:])
        f_q = self.A[:m]
        return ActiveForm(J=f_q @ w, rhs=self.b[:m] - f_q @ offset, W=w, offset=offset)

    def equality_jacobian(self, u: np.ndarray) -> np.ndarray:
        """dc/du, shape (..., m + k, n)."""
        if self.A is not None:
            return np.broadcast_to(self.A, np.shape(u)[:-1] + self.A.shape)
        return self.model.constraint_jacobian(u)


def build_step(
    model: Manipulator,
    level: str,
    objective: Objective,
    sample: TaskSample,
    state: State,
    u0: np.ndarray,
    *,
    feedback_gain: float = 0.0,
    integrator: str = "explicit",
) -> StepProblem:
    """Assemble the step problem of ``level`` towards ``sample`` from ``state``, with the
    warm start ``u0``; see the module docstring.

    The problem's ``step``, ``t``, ``dt``, ``target``, ``target_rate`` and
    ``target_accel`` are the sample's k, t, dt, x, xd and xdd; its ``q`` and ``qd``
    the state's (zeros where ``state.qd`` is None). ``feedback_gain`` is K [1/s];
    ``integrator`` (one of :data:`INTEGRATORS`) is the scheme that will advance the
    state, which the acceleration bounds depend on.
    """
    q = state.q
    qd = np.zeros(model.n_joints) if state.qd is None else state.qd
    dt = sample.dt
    target, target_rate, target_accel = sample.x, sample.xd, sample.xdd
    args = dict(
        model=model,
        level=level,
        objective=objective,
        step=sample.step,
        t=sample.t,
        dt=dt,
        q=q,
        qd=qd,
        target=target,
        target_rate=target_rate,
        target_accel=target_accel,
        u0=u0,
    )
    if level == "position":
        lower, upper = position_bounds(model, q, dt)
        return StepProblem(lower=lower, upper=upper, **args)
    if level not in ("velocity", "acceleration"):
        raise ValueError(f"unknown level {level!r}")
    a, b = step_equations(
        model, level, q, qd, target, target_rate, target_accel, feedback_gain=feedback_gain
    )
    lower, upper = step_bounds(model, level, q, qd, dt, integrator)
    return StepProblem(lower=lower, upper=upper, A=a, b=b, **args)


def drive_excess(
    model: Manipulator, level: str, resolution: Resolution, start: np.ndarray, dt: float
) -> float:
    """How far a resolution exceeds the model's rate limits v, at most [m or rad (per s)].

    Position level: max_k,i |q_k,i - q_k-1,i| - v_i dt with q_-1 = ``start``; the integrated
    levels: max_k,i |qd_k,i| - v_i. -inf without drive limits.
    """
    driven = np.isfinite(model.rate_limit)
    k = resolution.steps_done
    if not driven.any() or k == 0:
        return -math.inf
    v = model.rate_limit[driven]
    if level == "position":
        q = np.vstack([np.asarray(start, dtype=float)[None], resolution.q[:k]])
        return float(np.max(np.abs(np.diff(q, axis=0))[:, driven] - v * dt))
    return float(np.max(np.abs(resolution.qd[:k][:, driven]) - v))


def equation_residual(
    model: Manipulator,
    trajectory: TaskTrajectory,
    level: str,
    q: np.ndarray,
    qd: np.ndarray,
    u: np.ndarray,
    feedback_gain: float = 0.0,
) -> np.ndarray:
    """||A u - b||_inf / max(1, ||b||_inf) of each step's equations, batched over steps [1].

    A and b are :func:`step_equations` at the recorded state (q_k, qd_k)
    with the scenario's feedback gain K, the very equations the step problems hold.
    NaN at the position level, whose equations are the task and loop residuals.
    """
    k = len(q)
    if level == "position":
        return np.full(k, np.nan)
    if k == 0:
        return np.zeros(0)
    x, xd, xdd = trajectory.x[:k], trajectory.xd[:k], trajectory.xdd[:k]
    a, b = step_equations(model, level, q, qd, x, xd, xdd, feedback_gain=feedback_gain)
    residual = np.einsum("kij,kj->ki", a, u) - b
    with np.errstate(invalid="ignore", over="ignore"):
        return np.max(np.abs(residual), axis=-1) / np.maximum(1.0, np.max(np.abs(b), axis=-1))
