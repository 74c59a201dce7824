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
ones (of :data:`FEASIBILITY_TESTS`, ``drive`` included), empty otherwise.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from rrbench.core import Status
from rrbench.manipulator import Manipulator
from rrbench.method import Resolution
from rrbench.objectives import Objective
from rrbench.problem import drive_excess, equation_residual, step_bounds
from rrbench.run.integrity import record_findings, record_shape, replay, timing_findings
from rrbench.run.sources import reference_ident, scenario_method_params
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
    which the position-level reference walks the trajectory on its own. ``sources``: the
    scenario's :func:`~rrbench.run.sources.source_identity` as the runner hashed it (computed
    here when not given), which keys the reference values' cache.

    Every number is computed by instances of the scenario's objective, trajectory and
    reference made here from their registries, and of its model (``model``, the
    framework's own instance that integrated the run, or a new one), which the
    method never held: a method that changed its own instances (replaced
    ``problem.model.loop_closure``, say) changes nothing graded; one that changed
    their classes is caught by the :class:`~rrbench.run.integrity.Seal` before this runs.
    Feasibility of each step against :class:`Tolerances` (the model's, updated by the scenario's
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
        method_params = scenario_method_params(scenario)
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
    rest = (reference_cache, start, resolution, method_params, sources)
    per_step = (ref_values, ref_name) if ref_name else None
    summary.update(path_summary(scenario, model, trajectory, objective, summary, *rest, per_step))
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

    ``per_step``: the per-step reference's values and name, as grading computed them;
    without drive limits (position level) I_path is their trapezoidal sum, at no cost.

    Only a scenario that ran to the end with every step feasible, and within the model's
    drive limits (:func:`drive_excess` of ``resolution`` <= the limit tolerance, as the
    reference is), has a path gap; the others, and scenarios without a whole-path
    reference, have none (no columns, or NaN). At the integrated levels the reference
    solves the scenario's own problem (its feedback gain); a method that projects onto
    the loop closure integrates another one: no path gap.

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
    params = method_params if method_params is not None else scenario_method_params(scenario)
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
    values = np.asarray(per_step[0], dtype=float) if per_step and separable else None
    if values is not None and len(values) == n_steps >= 2 and np.all(np.isfinite(values)):
        value = _trapezoid(values, trajectory.t[:n_steps])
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
