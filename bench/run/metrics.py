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

Feasibility is the framework's verdict on every recorded step (:func:`feasibility`),
against declared :class:`Tolerances` (defaults below; a model overrides them in its
``tolerances`` class attribute, a scenario in its config):

- position level, where the step's answer is the state: ``task_error`` <= ``task``
  (1e-6 task units), ``loop_residual`` <= ``loop`` (1e-6 m), ``limit_violation`` <=
  ``limit`` (1e-6 m or rad): tight enough that a converged local solver passes;
- velocity and acceleration levels, where the method's answer u is integrated by
  the framework: u must solve the step's own equations c(u) = A u - b
  (rrbench.problem.step_equations), rebuilt here at the recorded state with the
  scenario's feedback gain, ``equation_residual`` = ||A u - b||_inf / max(1, ||b||_inf)
  <= ``equation`` (1e-6); u must lie in the step's own box (rrbench.problem.step_bounds:
  (7.106)-(7.107) or (7.119)-(7.120) with the scenario's integrator, intersected with
  the model's drive limits), ``box_violation`` <= ``box`` (1e-6 relative, see
  :func:`box_columns`); and the state's ``limit_violation`` <= ``limit``. A step whose
  box is empty (lower > upper: drive limits that cannot stop a joint before its
  stroke limit) fails ``empty-box``: it is infeasible for every method, the
  problem's, and is counted in ``empty_box_steps``. The state's task error
  and loop residual are tested against ``drift``, which is infinite unless a model
  or scenario declares one: open-loop explicit integration (7.103),
  (7.113)-(7.115) leaves the manifold by O(dt) even when every step is exact
  (5.9e-3 m along the 400 steps of thesis-trajectory-1, 0.18 m along 15 steps of
  0.2 s), so the drift is the integrator's, not the method's; past 1 m the method
  loop stops the scenario as ``diverged``.

A step is ``feasible`` when every test passes; ``infeasible_test`` names the failed
ones (``task``, ``loop``, ``limits``, ``equation``, ``box``, ``empty-box``), empty
otherwise.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from rrbench.core import Status
from rrbench.manipulator import Manipulator
from rrbench.method import Resolution
from rrbench.objectives import Objective
from rrbench.problem import step_bounds, step_equations
from rrbench.trajectory import TaskTrajectory

#: A limit is counted as violated beyond this slack [m or rad].
LIMIT_TOL = 1e-9
#: Names of the feasibility tests, in the order ``infeasible_test`` lists them.
FEASIBILITY_TESTS = ("task", "loop", "limits", "equation", "box", "empty-box", "drive")
#: A position step is a jump (a change of basin) when its largest joint change is more
#: than JUMP_FACTOR times the scenario's median one and above JUMP_MIN [m or rad].
JUMP_FACTOR = 10.0
JUMP_MIN = 0.05


@dataclass(frozen=True)
class Tolerances:
    """Declared feasibility tolerances of a scenario (see the module docstring).

    ``task`` [task units] and ``loop`` [m] bound the task error and loop-closure
    residual at the position level, ``drift`` [task units and m] both at the
    integrated levels (infinite by default: the drift of open-loop integration is no
    fault of the method); ``limit`` [m or rad] bounds the limit violation at every
    level; ``equation`` [1] the relative residual ||A u - b||_inf / max(1, ||b||_inf)
    of an integrated level's step equations; ``box`` [1] the relative violation of the
    step's own bounds and drive limits (:func:`box_columns`), and the relative width
    below which (-box) a step's box counts as empty.
    """

    task: float = 1e-6
    loop: float = 1e-6
    limit: float = 1e-6
    equation: float = 1e-6
    box: float = 1e-6
    drift: float = math.inf

    @classmethod
    def of(cls, model: object, overrides: Mapping[str, float] | None = None) -> Tolerances:
        """The defaults, updated by ``model.tolerances`` and then by ``overrides``.

        An unknown name or a value that is not a positive finite number raises
        ``ValueError`` naming it.
        """
        values = dataclasses.asdict(cls())
        for source in (getattr(model, "tolerances", None) or {}, overrides or {}):
            for key, value in source.items():
                if key not in values:
                    raise ValueError(f"unknown tolerance {key!r} (accepted: {', '.join(values)})")
                number = float(value)
                if not number > 0:  # NaN fails too; inf means untested
                    raise ValueError(f"tolerance {key!r} must be a positive number, got {value!r}")
                values[key] = number
        return cls(**values)


def step_table(
    model: Manipulator,
    trajectory: TaskTrajectory,
    level: str,
    objective: Objective,
    resolution: Resolution,
    feedback_gain: float = 0.0,
    integrator: str = "explicit",
) -> dict[str, np.ndarray]:
    """Per-step columns for the steps that were done (censored rows are not invented).

    ``feedback_gain`` is the scenario's K, with which the integrated levels' step
    equations are rebuilt for ``equation_residual``, and ``integrator`` the scheme
    whose acceleration bounds make the step's box (:func:`box_columns`); both NaN at
    the position level.
    """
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
    cols["equation_residual"] = equation_residual(
        model, trajectory, level, q, qd, unknown, feedback_gain
    )
    cols.update(box_columns(model, level, q, qd, unknown, dt, integrator))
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
    cpu = resolution.cpu_time
    cols["cpu_time"] = cpu[:k] if len(cpu) >= k else np.full(k, np.nan)
    cols["iterations"] = resolution.iterations[:k]
    cols["evaluations"] = resolution.evaluations[:k]
    cols["converged"] = resolution.converged[:k]
    cols["message"] = np.array(resolution.messages[:k], dtype=object)
    return cols


def position_steps(
    model: Manipulator, trajectory: TaskTrajectory, q: np.ndarray, start: np.ndarray | None
) -> dict[str, np.ndarray]:
    """Continuity of a position-level resolution, per step (NaN where undefined):

    - ``joint_step`` = max_i |q_k,i - q_k-1,i| [m or rad] (revolute joints wrapped into
      [-pi, pi)), from ``start`` (q0) at step 0;
    - ``drive_violation`` = max_i max(0, |q_k,i - q_k-1,i| - v_i dt) [m or rad], with the
      model's rate limits v (0 without): the step's box q_k-1 +- v dt
      (rrbench.problem.position_bounds), a feasibility test where the model declares them;
    - ``basin_jump``: the step's joint change is more than JUMP_FACTOR times the
      scenario's median and above JUMP_MIN, a discontinuity of the resolution, which is
      where it changes basin of the self-motion manifold.

    Along independent targets every step starts from q0: no continuity (all NaN, False).
    """
    from rrbench.lie import joint_difference

    k = len(q)
    if trajectory.independent or k == 0:
        return {
            "joint_step": np.full(k, np.nan),
            "basin_jump": np.zeros(k, dtype=bool),
        }
    first = np.full((1, model.n_joints), np.nan) if start is None else np.asarray(start)[None]
    prev = np.concatenate([first, q[:-1]], axis=0)
    delta = joint_difference(q, prev, model.revolute)
    size = np.abs(delta)
    with np.errstate(invalid="ignore"):
        joint_step = np.max(size, axis=-1)
        median = float(np.nanmedian(joint_step)) if np.isfinite(joint_step).any() else np.nan
        jump = (joint_step > JUMP_FACTOR * median) & (joint_step > JUMP_MIN)
    out = {"joint_step": joint_step, "basin_jump": jump}
    reach = model.rate_limit * trajectory.dt
    if np.any(np.isfinite(reach)):
        with np.errstate(invalid="ignore"):
            over = np.where(np.isfinite(reach), size - reach, 0.0)
        out["drive_violation"] = np.maximum(0.0, np.max(over, axis=-1))
    return out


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

    A and b are :func:`rrbench.problem.step_equations` at the recorded state (q_k, qd_k)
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


def box_columns(
    model: Manipulator,
    level: str,
    q: np.ndarray,
    qd: np.ndarray,
    u: np.ndarray,
    dt: float,
    integrator: str = "explicit",
) -> dict[str, np.ndarray]:
    """Each step's answer against its own box, batched over steps.

    The box is :func:`rrbench.problem.step_bounds` at the recorded state (q_k, qd_k):
    the rate bounds (7.106)-(7.107) or the acceleration bounds (7.119)-(7.120) of the
    scenario's ``integrator``, intersected with the model's drive limits. Columns:

    - ``box_violation`` = max_i max(lower_i - u_i, u_i - upper_i, 0) / max(1, |bound_i|)
      [1] over the finite bounds;
    - ``box_width`` = min_i (upper_i - lower_i) / max(1, |lower_i|, |upper_i|) [1]
      (inf without finite bounds): negative where the box is empty, so that no
      answer can satisfy it (the problem's infeasibility, not the method's);
    - ``box_bound``: the joint and side of the worst violation ("s1 upper"), or of
      the emptiest joint where the box is empty, "" where neither.

    NaN (and "") at the position level.
    """
    k = len(q)
    if level == "position":
        return {
            "box_violation": np.full(k, np.nan),
            "box_width": np.full(k, np.nan),
            "box_bound": np.full(k, "", dtype=object),
        }
    lower, upper = step_bounds(model, level, q, qd, dt, integrator)
    lower, upper = np.broadcast_to(lower, u.shape), np.broadcast_to(upper, u.shape)
    has_lo, has_hi = np.isfinite(lower), np.isfinite(upper)
    with np.errstate(invalid="ignore", over="ignore"):
        below = np.where(has_lo, (lower - u) / np.maximum(1.0, np.abs(lower)), -np.inf)
        above = np.where(has_hi, (u - upper) / np.maximum(1.0, np.abs(upper)), -np.inf)
        size = np.maximum(
            np.where(has_lo, np.abs(lower), 0.0), np.where(has_hi, np.abs(upper), 0.0)
        )
        scale = np.maximum(1.0, size)
        width = np.where(has_lo & has_hi, (upper - lower) / scale, np.inf)
    worst = np.maximum(below, above)  # NaN where u is NaN: fails the test
    joint = np.argmax(np.where(np.isnan(worst), np.inf, worst), axis=-1) if k else np.zeros(0, int)
    rows = np.arange(k)
    violation = np.maximum(0.0, worst[rows, joint]) if k else np.zeros(0)
    violation = np.where(np.isnan(worst).any(axis=-1), np.nan, violation) if k else violation
    narrowest = np.argmin(width, axis=-1) if k else np.zeros(0, int)
    box_width = width[rows, narrowest] if k else np.zeros(0)
    names = []
    for i in range(k):
        if box_width[i] < 0:
            names.append(f"{model.joint_names[narrowest[i]]} lower > upper")
        elif violation[i] > 0:
            side = "lower" if below[i, joint[i]] >= above[i, joint[i]] else "upper"
            names.append(f"{model.joint_names[joint[i]]} {side}")
        else:
            names.append("")
    return {
        "box_violation": violation,
        "box_width": box_width,
        "box_bound": np.array(names, dtype=object),
    }


def feasibility(
    steps: Mapping[str, np.ndarray], level: str, tolerances: Tolerances
) -> dict[str, np.ndarray]:
    """Per-step columns ``feasible`` (bool) and ``infeasible_test`` (failed tests, joined).

    ``steps`` holds ``task_error``, ``loop_residual``, ``limit_violation`` and (at the
    integrated levels) ``equation_residual``, ``box_violation`` and ``box_width``
    (:func:`box_columns`); a NaN fails its test. A step whose box is empty
    (``box_width`` < -``box``) fails ``empty-box`` instead of ``box``: no answer
    satisfies it, whatever the method.
    """
    integrated = level != "position"
    checks = {
        "task": (steps["task_error"], tolerances.drift if integrated else tolerances.task),
        "loop": (steps["loop_residual"], tolerances.drift if integrated else tolerances.loop),
        "limits": (steps["limit_violation"], tolerances.limit),
    }
    if "drive_violation" in steps:  # a position step's box q_{k-1} +- v dt (drive limits)
        checks["drive"] = (steps["drive_violation"], tolerances.limit)
    k = len(steps["task_error"])
    failed = {
        name: ~(np.asarray(value, dtype=float) <= tol) for name, (value, tol) in checks.items()
    }
    if integrated:
        failed["equation"] = ~(np.asarray(steps["equation_residual"], float) <= tolerances.equation)
        if "box_violation" in steps:
            empty = np.asarray(steps["box_width"], dtype=float) < -tolerances.box
            over = ~(np.asarray(steps["box_violation"], dtype=float) <= tolerances.box)
            failed["box"], failed["empty-box"] = over & ~empty, empty
    names = np.array(
        [",".join(n for n in FEASIBILITY_TESTS if n in failed and failed[n][i]) for i in range(k)],
        dtype=object,
    )
    return {"feasible": names == "", "infeasible_test": names}


def feasibility_summary(
    steps: Mapping[str, np.ndarray], level: str, tolerances: Tolerances
) -> dict[str, Any]:
    """Per scenario: fraction and count of feasible steps, the first failure, tolerances used.

    The fraction is over the steps done (a scenario stopped early says so in its
    status); the worst violations are the summary's max task error, loop residual,
    limit violation, equation residual and box violation; ``empty_box_steps`` counts
    the steps whose box was empty (infeasible for every method: the problem's).
    """
    feasible = np.asarray(steps["feasible"], dtype=bool)
    k = len(feasible)
    bad = np.flatnonzero(~feasible)
    integrated = level != "position"
    boxed = integrated and "box_violation" in steps
    tests = np.asarray(steps["infeasible_test"], dtype=object)
    out: dict[str, Any] = {
        "feasible_fraction": float(np.mean(feasible)) if k else np.nan,
        "infeasible_steps": int(bad.size),
        "first_infeasible": "",
        "max_equation_residual": (
            float(np.max(steps["equation_residual"])) if integrated and k else np.nan
        ),
        "max_box_violation": float(np.max(steps["box_violation"])) if boxed and k else np.nan,
        "empty_box_steps": int(sum("empty-box" in str(t).split(",") for t in tests)),
        "tolerance_task": tolerances.drift if integrated else tolerances.task,
        "tolerance_loop": tolerances.drift if integrated else tolerances.loop,
        "tolerance_limit": tolerances.limit,
        "tolerance_equation": tolerances.equation if integrated else np.nan,
        "tolerance_box": tolerances.box if integrated else np.nan,
    }
    if bad.size:
        i = int(bad[0])
        where = f" ({steps['box_bound'][i]})" if boxed and steps["box_bound"][i] else ""
        shown = {
            "task": f"task error {steps['task_error'][i]:.3g} > {out['tolerance_task']:g}",
            "loop": f"loop residual {steps['loop_residual'][i]:.3g} > {out['tolerance_loop']:g}",
            "limits": f"limit violation {steps['limit_violation'][i]:.3g} > {tolerances.limit:g}",
            "drive": (
                f"drive-limit violation {steps['drive_violation'][i]:.3g} > {tolerances.limit:g}"
                if "drive_violation" in steps
                else ""
            ),
            "equation": (
                f"equation residual {steps['equation_residual'][i]:.3g} > {tolerances.equation:g}"
                if integrated
                else ""
            ),
            "box": (
                f"box violation {steps['box_violation'][i]:.3g} > {tolerances.box:g}{where}"
                if boxed
                else ""
            ),
            "empty-box": (
                f"the step's box is empty{where}: no answer satisfies it (the problem's)"
                if boxed
                else ""
            ),
        }
        parts = [shown[t] for t in str(tests[i]).split(",")]
        out["first_infeasible"] = f"step {i}: " + ", ".join(parts)
    return out


def summarize(
    model: Manipulator, steps: dict[str, np.ndarray], resolution: Resolution, n_steps: int
) -> dict[str, Any]:
    """One scenario's summary: the figures of merit over its steps."""
    k = resolution.steps_done
    err = steps["task_error"]
    wall = steps["wall_time"]
    cpu = steps["cpu_time"]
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
        "median_step_cpu_time": float(np.median(cpu)) if k else np.nan,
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


def grade(
    scenario: Any,
    resolution: Resolution,
    n_steps: int | None,
    reference_cache: Any = None,
    model: Manipulator | None = None,
    start: np.ndarray | None = None,
    start_rates: np.ndarray | None = None,
    method_params: Mapping[str, object] | None = None,
    observed: Mapping[str, float] | None = None,
    sources: dict[str, str] | None = None,
    claimed_start: tuple[np.ndarray | None, np.ndarray | None] | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The framework's verdict on a resolution: step columns and summary.

    ``n_steps``: the trajectory's step count (None: the scenario's trajectory's).
    ``start`` is the configuration the framework started the method from (q0), from
    which the position-level reference walks the trajectory on its own. ``sources``:
    the scenario's :func:`source_identity` as the runner hashed it for its cache key
    (computed here when not given), which keys the reference values' cache.

    Every number is computed by instances of the scenario's objective, trajectory and
    reference made here from their registries, and of its model (``model``, the
    framework's own instance that integrated the run, or a new one), which the
    method never held: a method that changed its own instances (replaced
    ``problem.model.loop_closure``, say) changes nothing graded; one that changed
    their classes is caught by :class:`Seal` before this runs. Feasibility of each
    step against :class:`Tolerances` (the model's, updated by the scenario's
    ``tolerances``), the optimality gap against the certified reference where there
    is one (rrbench.run.reference), and the status: a scenario that ran to the end
    (``ok`` or ``unconverged``) with an infeasible step is ``infeasible``.

    The states graded are the framework's own: from ``start`` and ``start_rates`` (the
    framework's start state, which the caller computed where no plugin ran,
    :func:`rrbench.run.scenario.grade_run`) the grading replays the integration of the
    method's answers (:func:`replay`); a recorded state, a ``claimed_start`` (the start
    state the method's worker says it used) or a count that differs from them, or step
    times that the wall and CPU times ``observed`` from outside the method's process do
    not bear out (:func:`timing_findings`), make the scenario ``invalid``. A record whose
    shape is not the trajectory's (:func:`record_shape`) is ``invalid`` unread.
    ``method_params`` are the method's resolved parameters (default: made from the
    registry; the pipeline passes the task's, so that the grading makes no method).
    """
    from rrbench.manipulator import MANIPULATORS
    from rrbench.objectives import OBJECTIVES
    from rrbench.run import reference
    from rrbench.trajectory import TRAJECTORIES

    model = MANIPULATORS.create(scenario.manipulator) if model is None else model
    objective = OBJECTIVES.create(scenario.objective)
    trajectory = TRAJECTORIES.create(scenario.trajectory).generate_for(model)
    if method_params is None:
        method_params = _method_params(scenario)
    gain = float(method_params.get("feedback_gain", 0.0))  # type: ignore[arg-type]
    integrator = str(method_params.get("integrator", "explicit"))  # the bounds depend on it
    level = scenario.level
    tolerances = Tolerances.of(model, dict(getattr(scenario, "tolerances", None) or {}))
    n_steps = trajectory.n_steps if n_steps is None else n_steps
    shape = record_shape(resolution, n_steps, model.n_joints, level)
    if shape:  # nothing of it can be graded
        return {}, {
            "status": Status.INVALID,
            "reason": shape,
            "steps_done": 0,
        }
    findings = record_findings(resolution, n_steps, model.n_joints, level)
    if not findings:
        own_q0, own_qd0 = start, start_rates
        if start is None:  # a caller that gives none: the recorded first state
            own_q0 = resolution.q[0]
            own_qd0 = resolution.qd[0] if level == "acceleration" else None
        findings = replay(
            model,
            trajectory,
            level,
            resolution,
            own_q0,
            own_qd0,
            (own_q0, own_qd0) if claimed_start is None else claimed_start,
            method_params,
        )
    findings += timing_findings(resolution, observed)
    steps = step_table(
        model, trajectory, level, objective, resolution, feedback_gain=gain, integrator=integrator
    )
    if level == "position":
        steps.update(
            position_steps(model, trajectory, resolution.q[: resolution.steps_done], start)
        )
    steps.update(feasibility(steps, level, tolerances))
    summary = summarize(model, steps, resolution, n_steps)
    summary.update(feasibility_summary(steps, level, tolerances))
    if level == "position":
        summary["max_joint_step"] = (
            float(np.nanmax(steps["joint_step"]))
            if np.isfinite(steps["joint_step"]).any()
            else np.nan
        )
        summary["basin_jumps"] = int(np.sum(steps["basin_jump"]))
    if trajectory.independent:
        summary.update(independent_summary(steps, n_steps))
    done = resolution.steps_done
    ref_table, ref_name = reference.reference_table(
        model,
        trajectory,
        level,
        objective,
        resolution.q[:done],
        None if resolution.qd is None else resolution.qd[:done],
        feedback_gain=gain,
        cache_dir=reference_cache,
        cache_ident=reference_ident(scenario, sources),
        integrator=integrator,
        start=start,
    )
    ref_values = ref_table["value"]
    gap = reference.optimality_gap(steps["objective_value"], ref_values)
    verdict = reference.gap_verdict(gap, steps["feasible"])
    steps["reference_value"] = ref_values
    steps["reference_lower_bound"] = ref_table["lower_bound"]
    steps["reference_certified_gap"] = ref_table["certified_gap"]
    steps["optimality_gap"] = gap
    steps["below_reference"] = verdict["below_reference"]
    summary["reference"] = ref_name
    summary["reference_kind"] = reference.reference_kind(
        reference.reference_for(level, objective.name, model), model, objective.name
    )
    certified = ref_table["certified_gap"]
    summary["max_certified_gap"] = (
        float(np.nanmax(certified)) if np.isfinite(certified).any() else np.nan
    )
    summary["below_reference_steps"] = int(np.sum(verdict["below_reference"]))
    summary.update(reference.gap_summary(gap, verdict["graded"]) if ref_name else {})
    summary.update(
        path_summary(
            scenario,
            model,
            trajectory,
            objective,
            summary,
            reference_cache,
            start,
            resolution,
            method_params,
            sources,
            per_step=(ref_values, ref_name) if ref_name else None,
        )
    )
    if summary["status"] in (Status.OK, Status.UNCONVERGED) and summary["infeasible_steps"]:
        reason = (
            f"{summary['infeasible_steps']} of {done} steps infeasible "
            f"(first: {summary['first_infeasible']})"
        )
        if summary["empty_box_steps"]:
            reason += (
                f"; {summary['empty_box_steps']} with an empty box (the step problem's own "
                "infeasibility: no answer satisfies it from the state reached)"
            )
        if summary["status"] == Status.UNCONVERGED:
            reason += f"; {summary['reason']}"
        summary["status"], summary["reason"] = Status.INFEASIBLE, reason
    if findings:
        summary["status"] = Status.INVALID
        summary["reason"] = "; ".join(findings)
    return steps, summary


#: Largest difference between a recorded state and the grading's replay of it, relative
#: to max(1, |state|): the same code on the same numbers agrees to the last bits; another
#: BLAS kernel (a Dask worker on another machine) moves the projection's last bits only.
REPLAY_TOL = 1e-9


def record_shape(resolution: Resolution, n_steps: int, n_joints: int, level: str) -> str:
    """What is malformed in the shape of a returned record, as a reason; "" if nothing.

    The arrays must have the trajectory's length n_steps and the model's n_joints
    columns, hold numbers, and ``steps_done`` lie in [0, n_steps]: a record that fails
    this cannot be graded at all (:func:`grade` makes it ``invalid`` unread).
    """
    k = resolution.steps_done
    if not isinstance(k, (int, np.integer)) or isinstance(k, bool) or not 0 <= k <= n_steps:
        return f"the record's steps_done {k!r} is not in [0, {n_steps}]"
    shaped = {"q": resolution.q, "converged": resolution.converged}
    shaped.update(iterations=resolution.iterations, evaluations=resolution.evaluations)
    shaped["wall_time"] = resolution.wall_time
    if level != "position":
        shaped["qd"] = resolution.qd
    if level == "acceleration":
        shaped["qdd"] = resolution.qdd
    for name, value in shaped.items():
        if not isinstance(value, np.ndarray) or len(value) != n_steps:
            return f"the record's {name} is not an array of {n_steps} rows"
        if name in ("q", "qd", "qdd") and value.shape != (n_steps, n_joints):
            return f"the record's {name} has shape {value.shape}"
        if value.dtype == object:
            return f"the record's {name} holds objects"
    if not isinstance(resolution.messages, list) or len(resolution.messages) != n_steps:
        return f"the record's messages are not a list of {n_steps} strings"
    return ""


def record_findings(resolution: Resolution, n_steps: int, n_joints: int, level: str) -> list[str]:
    """What is malformed in a returned record (shapes, types, counts), as reasons; [] if none.

    Its shape (:func:`record_shape`), and the iteration and evaluation counts, step times
    and setup time must be finite and not negative, the counts at most
    :data:`MAX_COUNT_RATE` a second of the steps' time.
    """
    shape = record_shape(resolution, n_steps, n_joints, level)
    if shape:
        return [shape]
    k = resolution.steps_done
    found = []
    names = ["iterations", "evaluations", "wall_time"]
    if len(resolution.cpu_time) == n_steps:
        names.append("cpu_time")
    for name in names:
        value = np.asarray(getattr(resolution, name)[:k], dtype=float)
        if not np.all(np.isfinite(value)) or np.any(value < 0):
            found.append(f"a negative or non-finite {name} ({np.min(value):.6g} at the least)")
    setup = resolution.setup_time
    if not isinstance(setup, (int, float)) or not math.isfinite(setup) or setup < 0:
        found.append(f"a negative or non-finite setup time ({setup!r})")
    seconds = float(np.nansum(np.abs(resolution.wall_time[:k]))) + 1.0
    for name in ("iterations", "evaluations"):
        total = float(np.sum(np.abs(np.asarray(getattr(resolution, name)[:k], dtype=float))))
        if total > MAX_COUNT_RATE * seconds:
            found.append(f"an absurd {name} count ({total:.3g} in {seconds - 1:.3g} s of steps)")
    return found


#: Most iterations or evaluations a second a record may claim [1/s]: a batched evaluation
#: of a population counts each member, and numpy does not evaluate a model 1e10 times a
#: second on one core.
MAX_COUNT_RATE = 1e10


def replay(
    model: Manipulator,
    trajectory: TaskTrajectory,
    level: str,
    resolution: Resolution,
    q0: np.ndarray,
    qd0: np.ndarray | None,
    claimed: tuple[np.ndarray | None, np.ndarray | None],
    method_params: Mapping[str, object],
) -> list[str]:
    """Check a record's states against the framework's own integration of its answers.

    From the grading's own start state (q0, qd0) the answers u_k (the recorded rates
    at the velocity level, accelerations at the acceleration level) are integrated with
    :func:`rrbench.method.integrate` under the method's integrator and ``project``
    option: every recorded state must be the replayed one to :data:`REPLAY_TOL`. At the
    position level the state is the answer and only the start is compared (along
    independent targets every step starts from it). Returns the differences found, as
    reasons ([] if none). The replay costs one integration step per step, a fraction
    of the method's own cost.
    """
    from rrbench.method import integrate

    def off(a: Any, b: Any) -> float:
        if a is None or b is None:
            return 0.0 if a is None and b is None else math.inf
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        if a.shape != b.shape:
            return math.inf
        with np.errstate(invalid="ignore", over="ignore"):
            d = np.abs(a - b) / np.maximum(1.0, np.abs(b))
        return float(np.max(d, initial=0.0)) if np.all(np.isfinite(d)) else math.inf

    start_q, start_qd = claimed
    worst = max(off(start_q, q0), off(start_qd, qd0) if level != "position" else 0.0)
    if not worst <= REPLAY_TOL:
        return [f"the start state the worker used differs from the framework's by {worst:.3g}"]
    if level == "position":
        return []
    integrator = str(method_params.get("integrator", "explicit"))
    project = bool(method_params.get("project", False))
    dt = trajectory.dt
    q = np.array(q0, dtype=float)
    qd = np.zeros(model.n_joints) if qd0 is None else np.array(qd0, dtype=float)
    answers = resolution.qd if level == "velocity" else resolution.qdd
    for k in range(resolution.steps_done):
        recorded_qd = resolution.qd[k] if resolution.qd is not None else None
        worst = max(off(resolution.q[k], q), off(recorded_qd, qd) if level != "velocity" else 0)
        if not worst <= REPLAY_TOL:
            return [
                f"step {k}: the recorded state is not the framework's integration of the "
                f"method's answers (off by {worst:.3g})"
            ]
        u = np.asarray(answers[k], dtype=float)  # type: ignore[index]
        q, qd = integrate(model, level, q, qd, u, dt, integrator, project)
    return []


#: Framework time allowed per step besides the method's own step [s]: building the step
#: problem, handing it over, integrating, projecting. Measured at most 1.5 ms a step on the
#: default benchmark's models on an idle machine (2026-12-21); ten times that here, for load.
FRAMEWORK_STEP_ALLOWANCE = 0.015
#: Wall-clock slack of the timing check [s]: message latency, a worker waiting for a core.
TIMING_SLACK = 1.0


def timing_findings(resolution: Resolution, observed: Mapping[str, float] | None) -> list[str]:
    """Whether the step times a record claims agree with the times measured outside it.

    ``observed`` holds ``method_wall`` and ``method_cpu`` [s]: the wall time between the
    loop's start and its answer as the supervising process saw them, and the CPU time
    the method's process spent in between (from the kernel's accounting). The claimed
    time S = setup + sum of step times must satisfy S <= W + slack (no more time than
    passed) and min(W, C) - S <= n_steps * :data:`FRAMEWORK_STEP_ALLOWANCE` + slack
    (the time not claimed by the steps is the framework's own, bounded per step): a
    method that reports 1e-6 s for a 0.056 s step fails the second, which is tested only
    where C is known (a loaded machine stretches W, not C). The steps' CPU
    times (``cpu_time``) may not add up to more than C + slack. Without
    observations (an in-process run) nothing is checked. Returns the reasons found.
    """
    if not observed:
        return []
    k = resolution.steps_done
    claimed = float(resolution.setup_time) + float(np.sum(resolution.wall_time[:k]))
    wall = float(observed.get("method_wall", math.nan))
    cpu = float(observed.get("method_cpu", math.nan))
    found = []
    if math.isfinite(wall) and not claimed <= wall + TIMING_SLACK:
        found.append(
            f"its steps claim {claimed:.3g} s but the method ran {wall:.3g} s as measured "
            "outside its process"
        )
    spent = min(wall, cpu) if math.isfinite(wall) else cpu
    allowed = k * FRAMEWORK_STEP_ALLOWANCE + TIMING_SLACK
    if math.isfinite(cpu) and not spent - claimed <= allowed:  # CPU: not inflated by load
        found.append(
            f"its steps claim {claimed:.3g} s of the {spent:.3g} s (wall {wall:.3g} s, CPU "
            f"{cpu:.3g} s) its process spent in the method loop; at most {allowed:.3g} s is "
            "the framework's"
        )
    steps_cpu = np.asarray(resolution.cpu_time[:k], dtype=float)
    if math.isfinite(cpu) and len(steps_cpu) == k and np.all(np.isfinite(steps_cpu)):
        claimed_cpu = float(np.sum(steps_cpu))
        if not claimed_cpu <= cpu + TIMING_SLACK:
            found.append(
                f"its steps claim {claimed_cpu:.3g} s of CPU but its process used {cpu:.3g} s"
            )
    return found


def path_summary(
    scenario: Any,
    model: Manipulator,
    trajectory: TaskTrajectory,
    objective: Objective,
    summary: Mapping[str, Any],
    reference_cache: Any = None,
    start: np.ndarray | None = None,
    resolution: Resolution | None = None,
    method_params: Mapping[str, object] | None = None,
    sources: dict[str, str] | None = None,
    per_step: tuple[np.ndarray, str] | None = None,
) -> dict[str, Any]:
    """The path gap of a scenario: (I - I_path) / max(1, |I_path|) [1], with I its
    ``objective_integral`` and I_path the whole-path reference's from the same start
    (rrbench.run.reference.path_reference_integral); ``path_reference`` names it.

    ``per_step``: the per-step reference's values at every step and its name, as grading
    has just computed them. At the position level of a model without drive limits the
    whole-path problem separates, its optimum is the trapezoidal sum of the per-step optima
    (what ``path-global`` computes there, to its grid's resolution), so I_path is that
    sum, at no cost, and ``path_reference`` says so; the whole-path reference runs only
    where the steps couple (drive limits, the integrated levels) or a value is missing.

    Only a scenario that ran to the end with every step feasible, and within the model's
    drive limits (:func:`drive_excess` of ``resolution`` <= the limit tolerance, as the
    reference is), has a path gap; the others,
    and scenarios without a whole-path reference, have none (no columns, or NaN). At the
    integrated levels the reference solves the scenario's own problem (its feedback gain);
    a method that projects onto the loop closure integrates another one: no path gap.

    ``method_params``: the method's resolved parameters, as the task carries them (the
    grading makes no method); ``sources``: as :func:`grade`'s.
    """
    from rrbench.run import reference

    if reference.path_reference_for(scenario.level, objective.name, model) is None:
        return {}
    origin = model.initial_configuration() if start is None else start
    ident = reference_ident(scenario, sources)
    level = scenario.level
    tolerances = Tolerances.of(model, dict(getattr(scenario, "tolerances", None) or {}))
    params = method_params if method_params is not None else _method_params(scenario)
    if level != "position" and params.get("project"):
        return {"path_reference": "", "path_integral": np.nan, "path_gap": np.nan}
    gain = float(params.get("feedback_gain", 0.0)) if level != "position" else 0.0
    options = {"feedback_gain": gain} if level != "position" else {}

    def integral(run: Resolution) -> float:
        if run.status != Status.OK or run.steps_done != trajectory.n_steps:
            return np.nan
        steps = step_table(model, trajectory, level, objective, run, feedback_gain=gain)
        if not np.all(feasibility(steps, level, tolerances)["feasible"]):
            return np.nan
        return summarize(model, steps, run, trajectory.n_steps)["objective_integral"]

    n_steps = trajectory.n_steps
    separable = level == "position" and not np.isfinite(model.rate_limit).any()
    if (
        separable
        and per_step is not None
        and len(per_step[0]) == n_steps
        and np.all(np.isfinite(per_step[0]))
        and n_steps >= 2
    ):
        value = _trapezoid(np.asarray(per_step[0], dtype=float), trajectory.t[:n_steps])
        name = f"{per_step[1]}, summed (no drive limits: the path separates)"
    else:
        value, name = reference.path_reference_integral(
            model, trajectory, level, objective, origin, integral, reference_cache, ident, options
        )
    complete = summary["steps_done"] == summary["steps"] and not summary["infeasible_steps"]
    if complete and resolution is not None:
        complete = drive_excess(model, level, resolution, origin, trajectory.dt) <= tolerances.limit
    gap = reference.path_gap(summary["objective_integral"], value) if complete else np.nan
    return {"path_reference": name, "path_integral": value, "path_gap": gap}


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


#: Framework modules whose code makes a scenario's numbers (the single-scenario pipeline,
#: the method loop, the step problems, the model layer, the grading): their source is the
#: grading version that every cache key holds.
GRADING_MODULES = (
    "rrbench.codegen",
    "rrbench.manipulator",
    "rrbench.method",
    "rrbench.run.metrics",
    "rrbench.model",
    "rrbench.problem",
    "rrbench.run.reference",
    "rrbench.run.scenario",
)


@functools.lru_cache(maxsize=1)
def grading_version() -> str:
    """sha256 (16 hex digits) of the framework's grading code (GRADING_MODULES), computed
    once per process."""
    import importlib
    import inspect

    digest = hashlib.sha256()
    for name in GRADING_MODULES:
        digest.update(inspect.getsource(importlib.import_module(name)).encode())
    return digest.hexdigest()[:16]


#: Top-level packages of the project's own code: a plugin's imports of these (and of its
#: own top-level package) are part of its source for the cache key; others (numpy, scipy,
#: the standard library) are versioned packages, recorded in ``environment.json``.
PROJECT_PACKAGES = ("rrbench",)


#: An import statement, wherever it stands (module level, in a function, in a string):
#: ``import a.b, c as d`` or ``from .a import (b, c)``.
_IMPORT = re.compile(
    r"^[ \t]*(?:from[ \t]+(\.*[\w.]*)[ \t]+import[ \t]+(\([^)]*\)|[^\n#;]+)"
    r"|import[ \t]+([^\n#;]+))",
    re.M,
)


def _imported_modules(name: str) -> tuple[str, ...]:
    """The modules ``name``'s source imports, anywhere in it (module level or inside a
    function), as absolute names; ``from a import b`` gives ``a`` and, if it is a
    module, ``a.b``. Read from the text (:data:`_IMPORT`, a tenth of the time of parsing
    it with the ``ast`` module), nothing is imported but the packages found; a line that
    only looks like an import (in a docstring) adds a module, so the closure is never
    smaller than the code's."""
    import importlib.util

    spec = importlib.util.find_spec(name)
    if spec is None or spec.origin is None or not spec.origin.endswith(".py"):
        return ()
    try:
        with open(spec.origin, encoding="utf-8") as handle:
            text = handle.read()
    except (OSError, ValueError):
        return ()
    package = name if spec.submodule_search_locations else name.rpartition(".")[0]
    found: list[str] = []
    for source, names, plain in _IMPORT.findall(text):
        if plain:
            found.extend(part.split()[0] for part in plain.split(",") if part.split())
            continue
        base = source.lstrip(".")
        level = len(source) - len(base)
        if level:
            parts = package.split(".")
            parent = ".".join(parts[: len(parts) - level + 1])
            base = f"{parent}.{base}" if base else parent
        found.append(base)
        for alias in names.strip("()").replace("\\\n", " ").split(","):
            words = alias.split()
            if words and words[0] != "*" and words[0].isidentifier():
                found.append(f"{base}.{words[0]}")
    return tuple(
        dict.fromkeys(f for f in found if f and all(p.isidentifier() for p in f.split(".")))
    )


@functools.lru_cache(maxsize=256)
def source_closure(module: str) -> tuple[str, ...]:
    """``module`` and every module of the project it imports, directly or through
    others (those under :data:`PROJECT_PACKAGES` or ``module``'s own top-level
    package), sorted: the code a plugin's numbers can depend on."""
    import importlib.util

    roots = {*PROJECT_PACKAGES, module.partition(".")[0]}
    seen: set[str] = set()
    todo = [module]
    while todo:
        name = todo.pop()
        if name in seen or name.partition(".")[0] not in roots:
            continue
        try:
            if importlib.util.find_spec(name) is None:
                continue
        except (ImportError, ValueError):  # ``a.b`` where ``b`` is a name, not a module
            continue
        seen.add(name)
        todo.extend(_imported_modules(name))
    return tuple(sorted(seen))


def plugin_source(cls: type, memo: dict[Any, str] | None = None) -> str:
    """sha256 (16 hex digits) over the sources of the modules of ``cls`` and of its
    bases, and of every project module they import (:func:`source_closure`): a plugin
    changes its key when its file, a base class's file or a helper module it calls
    (``methods/_convex.py``, ``bench/ga/``) changes.

    ``memo`` (a dict the caller keeps for one run) holds each class's and each module's
    digest once computed, so that a run reads and hashes every source once, not once
    per scenario; without it every call reads the files again (an edit shows at once)."""
    import importlib
    import inspect

    from rrbench.registry import source_hash

    if memo is not None and ("class", cls) in memo:
        return memo["class", cls]
    modules: set[str] = set()
    digest = hashlib.sha256()
    for klass in cls.__mro__:
        if klass.__module__ != "builtins":
            digest.update(source_hash(klass).encode())
            modules.update(source_closure(klass.__module__))
    for name in sorted(modules):
        text_digest = memo.get(("module", name)) if memo is not None else None
        if text_digest is None:
            try:
                text = inspect.getsource(importlib.import_module(name))
            except (ImportError, OSError, TypeError):
                text = name
            text_digest = hashlib.sha256(text.encode()).hexdigest()
            if memo is not None:
                memo["module", name] = text_digest
        digest.update(name.encode() + b"\0" + bytes.fromhex(text_digest))
    out = digest.hexdigest()[:16]
    if memo is not None:
        memo["class", cls] = out
    return out


def source_identity(
    scenario: Any, memo: dict[Any, Any] | None = None, with_method: bool = True
) -> dict[str, str]:
    """The sources that make a scenario's numbers, hashed: its method, manipulator,
    objective, trajectory and reference plugins, the data its model reads
    (``data_hash``, where a model has one) and the grading version. Without
    ``with_method``, all but the method's (what a reference's values depend on; a grading
    process, which loads no method, computes it).

    The reference source is that of every plugin declaring a reference for the
    scenario's level and objective (``references``), the one
    :func:`rrbench.run.reference.reference_for` picks among them included: which one
    qualifies on the model (``certifies``, for ``reference-certified`` a compiled
    symbolic chart) is decided where the scenario is graded, not in every run's cache
    keys; a change to any of them re-grades the scenario.

    ``memo``: as :func:`plugin_source`'s, one per run (it also keeps each manipulator
    configuration's model class and data)."""
    from rrbench.manipulator import MANIPULATORS
    from rrbench.method import METHODS
    from rrbench.objectives import OBJECTIVES
    from rrbench.trajectory import TRAJECTORIES

    objective = OBJECTIVES.class_of(scenario.objective)
    found = memo.get(("model", scenario.manipulator)) if memo is not None else None
    if found is None:
        model = MANIPULATORS.create(scenario.manipulator)
        found = (type(model), str(getattr(model, "data_hash", "")))
        if memo is not None:
            memo["model", scenario.manipulator] = found
    model_cls, data = found
    references = [  # the project's own only (rrbench.run.reference.reference_for)
        cls
        for cls in METHODS
        if METHODS.is_builtin(cls) and objective.name in cls.references.get(scenario.level, ())
    ]
    identity = {}
    if with_method:
        identity["method_source"] = plugin_source(METHODS.class_of(scenario.method), memo)
    return identity | {
        "manipulator_source": plugin_source(model_cls, memo),
        # data a model reads besides its source (a URDF file: urdf's data_hash)
        "manipulator_data": data,
        "objective_source": plugin_source(objective, memo),
        "trajectory_source": plugin_source(TRAJECTORIES.class_of(scenario.trajectory), memo),
        "reference_source": ",".join(plugin_source(cls, memo) for cls in references),
        "grading_version": grading_version(),
    }


def reference_ident(scenario: Any, sources: Mapping[str, str] | None = None) -> str:
    """What keys a scenario's reference values in their cache: its :func:`source_identity`
    without the method's source (``sources``, as the runner hashed them, or computed
    here), as sorted JSON. A grading process, which loads no method, computes the same."""
    if sources is None:
        sources = source_identity(scenario, with_method=False)
    return json.dumps({k: v for k, v in sources.items() if k != "method_source"}, sort_keys=True)


def _method_params(scenario: Any) -> Mapping[str, object]:
    """The resolved parameters of ``scenario``'s method, made from its registry: only for
    a caller that grades in its own process (a test); the pipeline's grading takes them
    from the task (:attr:`rrbench.run.protocol.ScenarioTask.method_params`) and makes no
    method."""
    from rrbench.method import METHODS

    return METHODS.create(scenario.method).params


#: Modules whose names the framework's integration and grading call: a method that
#: rebinds one while it runs is caught by :class:`Seal`.
SEALED_MODULES = (
    "rrbench.codegen",
    "rrbench.manipulator",
    "rrbench.method",
    "rrbench.run.metrics",
    "rrbench.model",
    "rrbench.objectives",
    "rrbench.problem",
    "rrbench.run.reference",
    "rrbench.registry",
    "rrbench.run.runner",
    "rrbench.run.scenario",
    "rrbench.trajectory",
    "numpy",
    "numpy.linalg",
)
#: Prefix of the modules of generated model code (rrbench.codegen).
GENERATED_PREFIX = "rrbench_generated_"
_MISSING = object()


class Seal:
    """What a method must leave alone while it runs, to be checked (and put back) after.

    Identity snapshots of the attribute dicts of every registered plugin class but
    the method's own (models, objectives, trajectories, the other methods: the
    references among them) and of their bases, of the framework's modules
    (SEALED_MODULES, the plugins' modules but the method's own, every generated-code
    module) and their entries in ``sys.modules``, and of the registries' name tables.
    A fresh instance made after the run would inherit a patched class or module, so the grading
    would be fooled; :meth:`check` finds each replaced, removed or (in a class)
    added attribute, restores it, and names it. A module may gain names (a lazy
    import adds a submodule); a class may not.
    """

    def __init__(self, exclude: tuple[type, ...] = ()) -> None:
        import sys

        from rrbench.manipulator import MANIPULATORS
        from rrbench.method import METHODS
        from rrbench.objectives import OBJECTIVES
        from rrbench.trajectory import TRAJECTORIES

        registries = (METHODS, MANIPULATORS, OBJECTIVES, TRAJECTORIES)
        classes: dict[type, None] = {}
        for registry in registries:
            for cls in registry:
                if cls in exclude:
                    continue
                for klass in cls.__mro__[:-1]:  # not object
                    classes.setdefault(klass, None)
        # The method's own module is its own code: a global it sets lazily (a cache, a
        # solver built on first use) is not tampering, even when that module also
        # registers other plugins, whose classes stay sealed below.
        own = {cls.__module__ for cls in exclude} - set(SEALED_MODULES)
        names = set(SEALED_MODULES) | ({c.__module__ for c in classes} - own)
        names |= {n for n in sys.modules if n.startswith(GENERATED_PREFIX)}
        self._modules = {n: sys.modules[n] for n in sorted(names) if n in sys.modules}
        self._module_dicts = {n: dict(vars(m)) for n, m in self._modules.items()}
        self._classes = {c: dict(vars(c)) for c in classes}
        self._registries = {r.kind: (r, dict(r._classes)) for r in registries}

    def check(self) -> list[str]:
        """Names of what changed since the seal was made; every change is undone."""
        import sys

        changed: list[str] = []
        for name, module in self._modules.items():
            if sys.modules.get(name) is not module:
                sys.modules[name] = module
                changed.append(f"sys.modules[{name!r}]")
            now = vars(module)
            for key, value in self._module_dicts[name].items():
                if now.get(key, _MISSING) is not value:
                    setattr(module, key, value)
                    changed.append(f"{name}.{key}")
        for cls, before in self._classes.items():
            now = dict(vars(cls))
            label = f"{cls.__module__}.{cls.__qualname__}"
            for key, value in before.items():
                if now.get(key, _MISSING) is not value:
                    setattr(cls, key, value)
                    changed.append(f"{label}.{key}")
            for key in now.keys() - before.keys():
                delattr(cls, key)
                changed.append(f"{label}.{key}")
        for kind, (registry, before) in self._registries.items():
            now = registry._classes
            if any(now.get(k, _MISSING) is not v for k, v in before.items()):
                now.update(before)
                changed.append(f"the {kind} registry")
        return changed


def independent_summary(steps: dict[str, np.ndarray], n_targets: int) -> dict[str, Any]:
    """The IK-benchmark figures of a scenario of independent targets (``random-targets``).

    ``success_rate`` = feasible solves / targets (a target never reached counts as a
    failure), with feasibility the step's ``feasible`` verdict (:func:`feasibility`: task
    error, loop residual and limit violation within the tolerances); ``mean_objective``
    the objective over the feasible solves. The time per solve is the step time: its median and 95th
    percentile are ``median_step_time`` and ``p95_step_time`` of :func:`summarize`.
    """
    feasible = np.asarray(steps["feasible"], dtype=bool)
    values = np.asarray(steps["objective_value"], dtype=float)[feasible]
    return {
        "success_rate": float(np.sum(feasible)) / n_targets if n_targets else np.nan,
        "mean_objective": float(np.mean(values)) if values.size else np.nan,
    }
