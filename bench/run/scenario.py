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
(:data:`rrbench.run.metrics.GRADING_MODULES`).
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rrbench.core import Status

if TYPE_CHECKING:
    from rrbench.run.config import Scenario


def scenario_key(scenario: Scenario, sources: dict[str, str] | None = None) -> str:
    """Cache key: the scenario's identity plus the hashes of every source that made it.

    Those are the method, manipulator, objective, trajectory and reference (if any)
    plugins' modules (and their bases') and the framework's grading version
    (:func:`rrbench.run.metrics.source_identity`, hashed here unless ``sources`` gives
    them), so that editing any of them invalidates the cached result.
    """
    from rrbench.run.metrics import source_identity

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


def run_scenario(
    scenario: Scenario,
    on_step: Callable[[int, int], None] | None = None,
    reference_cache: Path | None = None,
    on_phase: Callable[[str], None] | None = None,
    sources: dict[str, str] | None = None,
    motion: dict[str, Any] | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Run one scenario in this process; never raises for a failing method or model.

    Where the scenario's level and objective have a registered reference
    (rrbench.run.reference), each step is also graded against it: columns
    ``reference_value`` and ``optimality_gap``, and the gap summary.
    The summary's ``grading_time`` [s] is the wall time of that grading (the
    feasibility tests and the reference's re-solve of every step), to compare with
    the method's ``total_time``.
    ``on_phase`` is called with "method" when the method's loop begins (after the
    model, trajectory and start state are set up) and with "grading" when it is
    done and the framework's grading begins: a worker's time limit starts again at
    each. ``sources``: the scenario's source hashes as its cache key holds them
    (:func:`rrbench.run.metrics.source_identity`; hashed here when not given). ``motion``,
    if given, receives the mechanism's motion as the report draws it
    (:func:`rrbench.report.mechanism.motion_record`, from the framework's model, here
    where it is built; left empty when it cannot be drawn).
    """
    from rrbench.manipulator import MANIPULATORS
    from rrbench.method import METHODS, Method, Resolution
    from rrbench.objectives import OBJECTIVES
    from rrbench.run import metrics
    from rrbench.trajectory import TRAJECTORIES

    tic = time.perf_counter()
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
        return {}, {
            "status": Status.ERROR,
            "reason": f"setup: {type(exc).__name__}: {exc}",
            "total_time": time.perf_counter() - tic,
        }

    steps_total = trajectory.n_steps
    seal = metrics.Seal(exclude=(type(method),))
    if on_phase is not None:
        on_phase("method")
    # The base class's loop, whatever the plugin defines: the integration is the framework's.
    resolution: Resolution = Method.resolve(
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
    tampered = seal.check()  # and restored, before anything is graded
    if on_phase is not None:
        on_phase("grading")
    if resolution.steps_done == 0:  # stopped before its first step: nothing to grade
        return {}, {
            "status": resolution.status if resolution.status != Status.OK else Status.ERROR,
            "reason": resolution.reason or "no step was done",
            "steps_done": 0,
            "total_time": time.perf_counter() - tic,
        }
    try:
        # Graded by instances the method never held (rrbench.run.metrics.grade), ``model``
        # the framework's own.
        graded = time.perf_counter()
        steps, summary = metrics.grade(
            scenario,
            resolution,
            steps_total,
            reference_cache,
            model=model,
            start=q0,
            sources=sources,
        )
        # the framework's cost of the verdict (feasibility and the reference's re-solves),
        # beside the method's own total_time
        summary["grading_time"] = time.perf_counter() - graded
        if tampered:
            shown = ", ".join(tampered[:5]) + (" ..." if len(tampered) > 5 else "")
            summary["status"] = Status.INVALID
            summary["reason"] = (
                f"the method changed the framework's code while it ran ({shown}); restored "
                "before grading, but its answers were computed with it"
            )
    except Exception as exc:
        return {}, {
            "status": Status.ERROR,
            "reason": f"metrics: {type(exc).__name__}: {exc}",
            "total_time": time.perf_counter() - tic,
        }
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
