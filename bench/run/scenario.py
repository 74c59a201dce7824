"""One scenario, from its description to its graded step table: the pipeline every caller shares.

The runner (:mod:`rrbench.run.runner`), every executor's worker
(:mod:`rrbench.run.worker`) and the plugin kit (:mod:`rrbench.testing`) run a
scenario through this module, so a scenario starts from the same state and is
graded the same way wherever it runs:

- :func:`scenario_key`: the scenario's cache key (its identity and the hashes of
  the sources that make its numbers);
- :func:`start_state`: the state (q0, qd0) a scenario starts from, by a documented
  rule that does not depend on the method;
- :func:`run_scenario`: build the model, trajectory, objective and method, run the
  base class's loop from the start state, and grade the answer with instances the
  method never held (:func:`rrbench.run.metrics.grade`).

The source of this module is part of the grading version every cache key holds
(:data:`rrbench.run.sources.GRADING_MODULES`).
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rrbench.core import Status
from rrbench.method import Resolution

if TYPE_CHECKING:
    from rrbench.run.config import Scenario


def scenario_key(scenario: Scenario, sources: dict[str, str] | None = None) -> str:
    """Cache key: the scenario's identity plus the hashes of every source that made it.

    Those are the method, manipulator, objective, trajectory and reference (if any)
    plugins' modules (and their bases') and the framework's grading version
    (:func:`rrbench.run.sources.source_identity`, hashed here unless ``sources`` gives
    them), so that editing any of them invalidates the cached result.
    """
    from rrbench.run.sources import source_identity

    ident = {k: v for k, v in scenario.as_dict().items() if k != "timeout"}
    ident.update(source_identity(scenario) if sources is None else sources)
    text = json.dumps(ident, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def start_state(
    model: Any,
    level: str,
    trajectory: Any,
    objective: Any = None,
    anywhere: bool = False,
) -> tuple[np.ndarray, np.ndarray | None]:
    """The state (q0, qd0) a scenario starts from; qd0 is None at the position level.

    Relative trajectories (``anywhere`` false: they begin at the model's initial tip) start
    from the model's initial configuration: as given at the position level; at the
    integrated levels closed onto the trajectory's first point x_0 by minimum-norm
    Gauss-Newton (:meth:`~rrbench.manipulator.Manipulator.assemble`).

    Trajectories that begin anywhere (absolute coordinates) start at x_0 in the
    configuration a documented rule picks, independent of the method:

    - position level: the global optimum of the scenario's objective over the
      self-motion manifold at x_0, as the certified position-level reference
      (:func:`rrbench.run.reference.reference_for`, e.g. ``reference-global``) finds it;
    - velocity and acceleration levels: the rest pose of least potential energy at
      x_0 (the same reference with the ``potential`` objective);
    - where no certified reference exists (e.g. a serial arm without a chart of its
      self-motion manifold), or it fails: the initial configuration closed onto x_0
      as for a relative trajectory.

    The configuration must lie within the joint limits. At the integrated levels the
    rates are the minimum-norm solution of [f_q; g_q] qd = [xd_0; 0] (zero from rest).
    Raises RuntimeError when no start configuration can be assembled.
    """
    q_init = np.asarray(model.initial_configuration(), dtype=float)
    x0 = np.asarray(trajectory.x[0], dtype=float)
    if level == "position" and not anywhere:
        return q_init, None
    assembly = model.assemble(q_init, target=x0, tol=1e-12)
    q0 = assembly.q if assembly.converged else None
    if anywhere:
        optimum = _optimal_start(model, level, trajectory, objective, q0)
        q0 = optimum if optimum is not None else q0
        if q0 is not None:
            q0 = np.asarray(q0, dtype=float)
            over = np.maximum(model.lower - q0, q0 - model.upper)
            if np.max(over) > 1e-9:
                raise RuntimeError(
                    f"the start configuration at {x0.tolist()} violates a joint limit by "
                    f"{float(np.max(over)):.3g}"
                )
    if q0 is None:
        what = "trajectory start" if not anywhere else f"trajectory start {x0.tolist()}"
        raise RuntimeError(
            f"the initial configuration cannot be closed onto the {what} "
            f"(residual {assembly.residual:.3g})"
        )
    if level == "position":
        return q0, None
    a = model.constraint_jacobian(q0)
    rhs = np.concatenate([trajectory.xd[0], np.zeros(model.n_loops)])
    return q0, np.linalg.lstsq(a, rhs, rcond=None)[0]


def _optimal_start(
    model: Any, level: str, trajectory: Any, objective: Any, guess: np.ndarray | None
) -> np.ndarray | None:
    """The certified reference's optimum at the trajectory's first point, or None.

    The objective is the scenario's at the position level and ``potential`` (the rest
    pose) at the integrated levels; ``guess`` (or the initial configuration) is the warm
    start, which the certified answer does not depend on but which its revolute angles
    are unwrapped next to.
    """
    from rrbench.objectives import OBJECTIVES
    from rrbench.problem import State, build_step
    from rrbench.run.reference import reference_for

    if level != "position" or objective is None or "position" not in objective.levels:
        objective = OBJECTIVES.create("potential")
    cls = reference_for("position", objective.name, model)
    if cls is None:
        return None
    guess = np.asarray(model.initial_configuration() if guess is None else guess, dtype=float)
    reference = cls()
    zeros = np.zeros(model.n_joints)
    reference.prepare(model)
    problem = build_step(
        model, "position", objective, trajectory.sample(0), State(guess, zeros), guess.copy()
    )
    # the start is chosen before any step: no drive limit boxes it around the guess (an
    # assembled guess can lie outside the joint limits, and the box be empty)
    problem.lower, problem.upper = model.lower.copy(), model.upper.copy()
    try:
        out = reference.step(problem)
    except Exception:  # a failing reference falls back to the assembled configuration
        return None
    u = np.asarray(out.solution, dtype=float)
    if not out.converged or u.shape != (model.n_joints,) or not np.all(np.isfinite(u)):
        return None
    return u


@dataclass
class MethodRun:
    """The method's half of a scenario, as the process that ran it hands it on: data only.

    ``resolution`` holds the states, the method's answers and what it said about them
    (convergence, counts, messages, its step times); ``q0``, ``qd0`` the start state the
    worker computed; ``tampered`` what the :class:`~rrbench.run.integrity.Seal` found changed
    after the loop; ``failure`` the summary of a scenario that never got to a step (set-up
    failed, or it stopped before its first step), which has nothing to grade;
    ``setup_seconds`` and ``loop_seconds`` the wall times [s] of the framework's set-up and
    of the method loop as the worker measured them, ``setup_cpu`` the CPU time [s] of the
    set-up (what the worker says: for measurements, never for a verdict).
    """

    resolution: Resolution | None = None
    q0: np.ndarray | None = None
    qd0: np.ndarray | None = None
    tampered: list[str] = field(default_factory=list)
    failure: dict[str, Any] | None = None
    setup_seconds: float = 0.0
    loop_seconds: float = 0.0
    setup_cpu: float = 0.0


def run_method(
    scenario: Scenario,
    on_step: Callable[[int, int], None] | None = None,
    on_phase: Callable[[str], None] | None = None,
) -> MethodRun:
    """The method's half of a scenario, in this process; never raises for a failing plugin.

    Builds the model, trajectory, objective and method, computes the start state, and
    runs the base class's loop (:meth:`rrbench.method.Method.resolve`), with the method
    handed an instance of the model of its own. ``on_phase`` is called with "method" when
    the method's loop begins (a worker's time limit starts again there).
    """
    from rrbench.manipulator import MANIPULATORS
    from rrbench.method import METHODS, Method
    from rrbench.objectives import OBJECTIVES
    from rrbench.run import integrity
    from rrbench.trajectory import TRAJECTORIES

    tic, cpu = time.perf_counter(), time.process_time()
    try:
        model = MANIPULATORS.create(scenario.manipulator)
        generator = TRAJECTORIES.create(scenario.trajectory)
        trajectory = generator.generate_for(model)
        objective = OBJECTIVES.create(scenario.objective)
        method = METHODS.create(scenario.method)
        # The method's own instance of the model; ``model`` integrates and is never its.
        handed = MANIPULATORS.create(scenario.manipulator)
        q0, qd0 = start_state(
            model, scenario.level, trajectory, objective, anywhere=generator.starts_anywhere()
        )
    except Exception as exc:  # the scenario could not even start: record it
        failure = {
            "status": Status.ERROR,
            "reason": f"setup: {type(exc).__name__}: {exc}",
            "total_time": time.perf_counter() - tic,
        }
        return MethodRun(failure=failure, setup_seconds=time.perf_counter() - tic)

    steps_total = trajectory.n_steps
    seal = integrity.Seal(exclude=(type(method),))
    setup_seconds = time.perf_counter() - tic
    setup_cpu = time.process_time() - cpu
    if on_phase is not None:
        on_phase("method")
    loop = time.perf_counter()
    # The base class's loop, whatever the plugin defines: the integration is the framework's.
    resolution = Method.resolve(
        method,
        model,
        trajectory,
        scenario.level,
        objective,
        q0,
        qd0,
        seed=scenario.seed,
        timeout=scenario.timeout,
        on_step=(lambda k: on_step(k + 1, steps_total)) if on_step else None,
        method_model=handed,
    )
    loop_seconds = time.perf_counter() - loop
    tampered = seal.check()  # and restored, before anything is graded in this process
    resolution.diagnostics = {}  # plugin objects: they never leave the method's process
    run = MethodRun(resolution, q0, qd0, tampered, None, setup_seconds, loop_seconds, setup_cpu)
    if resolution.steps_done == 0:  # stopped before its first step: nothing to grade
        run.failure = {
            "status": resolution.status if resolution.status != Status.OK else Status.ERROR,
            "reason": resolution.reason or "no step was done",
            "steps_done": 0,
            "total_time": time.perf_counter() - tic,
        }
    return run


def grade_run(
    scenario: Scenario,
    run: MethodRun,
    reference_cache: Path | None = None,
    method_params: Mapping[str, object] | None = None,
    observed: Mapping[str, float] | None = None,
    sources: dict[str, str] | None = None,
    motion: dict[str, Any] | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The framework's verdict on a method's run: its step columns and summary.

    Graded by :func:`rrbench.run.metrics.grade` with instances made here, in the calling
    process (a worker's answers are graded in a process where no plugin code ran, see
    :mod:`rrbench.run.worker`); never raises. ``method_params`` are the method's resolved
    parameters (the runner's; else made from the registry), ``observed`` the wall and
    CPU times of the method's process as seen from outside it
    (:func:`rrbench.run.integrity.timing_findings`). The summary's ``grading_time`` [s] is
    the wall time of the grading. ``sources``: the scenario's source hashes as its cache
    key holds them (:func:`rrbench.run.sources.source_identity`; hashed here when not
    given). ``motion``, if given, receives the mechanism's motion as the report draws it
    (:func:`rrbench.report.mechanism.motion_record`, from the grading's model; left empty
    when it cannot be drawn).
    """
    from rrbench.manipulator import MANIPULATORS
    from rrbench.objectives import OBJECTIVES
    from rrbench.run import metrics
    from rrbench.trajectory import TRAJECTORIES

    if run.failure is not None or run.resolution is None:
        return {}, dict(run.failure or {"status": Status.ERROR, "reason": "no result"})
    resolution = run.resolution
    try:
        model = MANIPULATORS.create(scenario.manipulator)
        generator = TRAJECTORIES.create(scenario.trajectory)
        trajectory = generator.generate_for(model)
        objective = OBJECTIVES.create(scenario.objective)
        q0, qd0 = start_state(  # the framework's own, whatever the worker says it used
            model, scenario.level, trajectory, objective, anywhere=generator.starts_anywhere()
        )
        graded = time.perf_counter()
        steps, summary = metrics.grade(
            scenario,
            resolution,
            trajectory.n_steps,
            reference_cache,
            model=model,
            start=q0,
            start_rates=qd0,
            method_params=method_params,
            observed=observed,
            sources=sources,
            claimed_start=(run.q0, run.qd0),
        )
        # the framework's cost of the verdict (the replay, feasibility and the reference's
        # re-solves), beside the method's own total_time
        summary["grading_time"] = time.perf_counter() - graded
        summary.setdefault("total_time", float(run.setup_seconds + run.loop_seconds))
    except Exception as exc:
        return {}, {
            "status": Status.ERROR,
            "reason": f"metrics: {type(exc).__name__}: {exc}",
            "total_time": float(run.setup_seconds + run.loop_seconds),
        }
    if run.tampered and summary["status"] != Status.INVALID:
        shown = ", ".join(run.tampered[:5]) + (" ..." if len(run.tampered) > 5 else "")
        summary["status"] = Status.INVALID
        summary["reason"] = (
            f"the method changed the framework's code while it ran ({shown}); its answers "
            "were computed with it"
        )
    if motion is not None:
        motion.update(_motion(model, resolution, steps))
    return steps, summary


def _motion(model: Any, resolution: Any, steps: dict[str, np.ndarray]) -> dict[str, Any]:
    """The motion record of a graded resolution (JSON values); empty if it cannot be made
    (a drawing never costs a result)."""
    from rrbench.report.mechanism import motion_record

    try:
        done = resolution.steps_done
        return motion_record(model, resolution.q[:done], steps["t"][:done]).to_json()
    except Exception:
        return {}


def run_scenario(
    scenario: Scenario,
    on_step: Callable[[int, int], None] | None = None,
    reference_cache: Path | None = None,
    on_phase: Callable[[str], None] | None = None,
    sources: dict[str, str] | None = None,
    motion: dict[str, Any] | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Run one scenario and grade it, both in this process; never raises for a failing method.

    :func:`run_method`, then :func:`grade_run`: the plugin kit's and the tests' way to run
    one scenario of trusted plugins. It isolates nothing (a method that patches the
    grading in this process is graded with the patch): the executors of
    :mod:`rrbench.run.executors` grade in a process of their own. Where the scenario's level
    and objective have a registered reference (rrbench.run.reference), each step is also
    graded against it: columns ``reference_value`` and ``optimality_gap``, and the gap
    summary; the summary's ``grading_time`` [s] is the wall time of that grading, to
    compare with the method's ``total_time``. ``on_phase`` is called with "method" when
    the method's loop begins and with "grading" when the grading begins. ``sources`` and
    ``motion``: as :func:`grade_run`'s.
    """
    run = run_method(scenario, on_step, on_phase)
    if on_phase is not None and run.failure is None:
        on_phase("grading")
    return grade_run(scenario, run, reference_cache, sources=sources, motion=motion)
