"""Metrics of a resolution, computed by the framework from the states a method returned.

A method cannot grade itself: every number here is recomputed from the joint
trajectory, with the model's own functions. Definitions (per step k):

- ``task_error`` = the model's ``task_error(q_k, x_d(t_k))``: ||f(q_k) - x_d(t_k)||_2
  [task units], with orientations compared by the rotation angle of R_d^T R;
- ``loop_residual`` = max_i |g_i(q_k)| [m];
- ``limit_violation`` = max(0, max_i(lower_i - q_i, q_i - upper_i)) [m or rad];
- joint rates and accelerations: the method's own where the level produces them,
  else second-order central differences of the joint trajectory (np.gradient), or
  zero for independent targets (each answer is a pose at rest, not a motion);
- ``objective_value``: the scenario's objective at the level's unknown;
- ``potential_energy``, ``kinetic_energy``, ``power`` and the actuator forces
  ``tau_<joint>`` = W^T (M qdd + C qd + G), whatever the level, so that
  resolutions of different levels can be compared (thesis ch. 9).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from bench.manipulator import Manipulator
from bench.method import Resolution
from bench.objectives import Objective
from bench.trajectory import TaskTrajectory

#: A limit is counted as violated beyond this slack [m or rad].
LIMIT_TOL = 1e-9


def step_table(
    model: Manipulator,
    trajectory: TaskTrajectory,
    level: str,
    objective: Objective,
    resolution: Resolution,
) -> dict[str, np.ndarray]:
    """Per-step columns for the steps that were done (censored rows are not invented)."""
    k = resolution.steps_done
    t = trajectory.t[:k]
    q = resolution.q[:k]
    dt = trajectory.dt
    if resolution.qd is not None:
        qd = resolution.qd[:k]
    else:
        moving = k >= 2 and not trajectory.independent
        qd = np.gradient(q, dt, axis=0) if moving else np.zeros_like(q)
    if resolution.qdd is not None:
        qdd = resolution.qdd[:k]
    else:
        qdd = np.gradient(qd, dt, axis=0) if k >= 2 else np.zeros_like(q)

    cols: dict[str, np.ndarray] = {"step": np.arange(k), "t": t}
    x = model.task(q) if k else np.zeros((0, model.task_dim))
    for i, name in enumerate(model.task_names):
        cols[f"{name}_desired"] = trajectory.x[:k, i]
        cols[name] = x[:, i]
    cols["task_error"] = model.task_error(q, trajectory.x[:k]) if k else np.zeros(0)
    loop = model.loop_closure(q) if k else np.zeros((0, model.n_loops))
    cols["loop_residual"] = np.max(np.abs(loop), axis=-1) if model.n_loops else np.zeros(k)
    over = np.maximum(model.lower - q, q - model.upper)
    cols["limit_violation"] = np.maximum(0.0, np.max(over, axis=-1)) if k else np.zeros(0)
    unknown = {"position": q, "velocity": qd, "acceleration": qdd}[level]
    cols["objective_value"] = (
        np.asarray(objective.value(model, level, q, qd, unknown)) if k else np.zeros(0)
    )
    cols["potential_energy"] = model.potential_energy(q) if k else np.zeros(0)
    cols["kinetic_energy"] = model.kinetic_energy(q, qd) if k else np.zeros(0)
    tau = model.actuator_forces(q, qd, qdd) if k else np.zeros((0, len(model.active)))
    cols["power"] = np.sum(tau * qd[:, model.active], axis=-1)
    for i, name in enumerate(model.joint_names):
        cols[f"q_{name}"] = q[:, i]
    for i, name in enumerate(model.joint_names):
        cols[f"qd_{name}"] = qd[:, i]
    for i, name in enumerate(model.joint_names):
        cols[f"qdd_{name}"] = qdd[:, i]
    for i, joint in enumerate(model.active):
        cols[f"tau_{model.joint_names[joint]}"] = tau[:, i]
    cols["wall_time"] = resolution.wall_time[:k]
    cols["iterations"] = resolution.iterations[:k]
    cols["evaluations"] = resolution.evaluations[:k]
    cols["converged"] = resolution.converged[:k]
    cols["message"] = np.array(resolution.messages[:k], dtype=object)
    return cols


def summarize(
    model: Manipulator, steps: dict[str, np.ndarray], resolution: Resolution, n_steps: int
) -> dict[str, Any]:
    """One scenario's summary: the figures of merit over its steps."""
    k = resolution.steps_done
    err = steps["task_error"]
    wall = steps["wall_time"]
    out: dict[str, Any] = {
        "status": resolution.status,
        "reason": resolution.reason,
        "steps": n_steps,
        "steps_done": k,
        "max_task_error": float(np.max(err)) if k else np.nan,
        "rms_task_error": float(np.sqrt(np.mean(err**2))) if k else np.nan,
        "max_loop_residual": float(np.max(steps["loop_residual"])) if k else np.nan,
        "limit_violations": int(np.sum(steps["limit_violation"] > LIMIT_TOL)),
        "worst_limit_violation": float(np.max(steps["limit_violation"])) if k else np.nan,
        "objective_integral": (
            _trapezoid(steps["objective_value"], steps["t"]) if k >= 2 else np.nan
        ),
        "objective_final": float(steps["objective_value"][-1]) if k else np.nan,
        "median_step_time": float(np.median(wall)) if k else np.nan,
        "p95_step_time": float(np.percentile(wall, 95)) if k else np.nan,
        "total_time": float(np.sum(wall) + resolution.setup_time),
        "setup_time": float(resolution.setup_time),
        "converged_fraction": float(np.mean(steps["converged"])) if k else 0.0,
        "evaluations": int(np.sum(steps["evaluations"])),
    }
    for joint in model.active:
        name = model.joint_names[joint]
        qd = steps[f"qd_{name}"]
        out[f"peak_rate_{name}"] = float(np.max(np.abs(qd))) if k else np.nan
    return out


def _trapezoid(y: np.ndarray, t: np.ndarray) -> float:
    """Integral of y dt by the trapezoidal rule [objective units x s]."""
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


#: Feasibility tolerances of independent targets [task units, m, m or rad] while the
#: steps carry no ``feasible`` verdict of their own: the position level's defaults.
TARGET_TOLERANCES = {"task": 1e-6, "loop": 1e-6, "limit": 1e-6}


def independent_summary(steps: dict[str, np.ndarray], n_targets: int) -> dict[str, Any]:
    """The IK-benchmark figures of a scenario of independent targets (``random-targets``).

    ``success_rate`` = feasible solves / targets (a target never reached counts as a
    failure), with feasibility the step's ``feasible`` verdict (task error, loop
    residual and limit violation within tolerance); ``mean_objective`` the objective
    over the feasible solves. The time per solve is the step time: its median and 95th
    percentile are ``median_step_time`` and ``p95_step_time`` of :func:`summarize`.
    """
    if "feasible" in steps:
        feasible = np.asarray(steps["feasible"], dtype=bool)
    else:
        feasible = (
            (np.asarray(steps["task_error"]) <= TARGET_TOLERANCES["task"])
            & (np.asarray(steps["loop_residual"]) <= TARGET_TOLERANCES["loop"])
            & (np.asarray(steps["limit_violation"]) <= TARGET_TOLERANCES["limit"])
        )
    values = np.asarray(steps["objective_value"], dtype=float)[feasible]
    return {
        "success_rate": float(np.sum(feasible)) / n_targets if n_targets else np.nan,
        "mean_objective": float(np.mean(values)) if values.size else np.nan,
    }
