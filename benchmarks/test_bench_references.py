"""Per-step cost of the exact convex references, the numpy active-set solve beside
cvxpy + Clarabel (``solver=clarabel``, the path before it), in the same run; and of the
position-level references (``reference-certified`` beside ``reference-global``) along
``thesis-trajectory-1``.

Each case is a scenario of the default benchmark whose steps a reference re-solves
when it grades: the method's own run gives the states, and every 4th step's problem
(100 of the 400) is solved by the reference, once per round. The benchmark's time is
for the 100 steps; ``extra_info["steps"]`` says how many, so that the per-step cost
is the median divided by it. ``--benchmark-timer=time.process_time`` gives CPU seconds.
"""

from __future__ import annotations

from functools import cache
from typing import Any

import numpy as np
import pytest

from rrbench.manipulator import MANIPULATORS
from rrbench.method import METHODS, Method
from rrbench.objectives import OBJECTIVES
from rrbench.problem import State, StepProblem, build_step
from rrbench.run.scenario import start_state
from rrbench.trajectory import TRAJECTORIES

#: (reference, manipulator, trajectory, level, objective, the scenario's method)
CASES = {
    "qp-velocity": (
        "qp-velocity",
        "thesis-planar-4dof",
        "thesis-trajectory-1",
        "velocity",
        "kinetic",
        "qp-velocity",
    ),
    "lp-acceleration-drive-limits": (
        "lp-acceleration",
        "thesis-planar-4dof[drive_limits=true]",
        "thesis-trajectory-1",
        "acceleration",
        "power",
        "lp-acceleration[feedback_gain=10.0,project=true,integrator=trapezoidal]",
    ),
    "qp-force-drive-limits": (
        "qp-force",
        "thesis-planar-4dof[drive_limits=true]",
        "thesis-trajectory-1",
        "acceleration",
        "force-norm",
        "qp-force[feedback_gain=10.0,project=true,integrator=trapezoidal,null_damping=20.0]",
    ),
    "qp-force-inertia": (
        "qp-force",
        "thesis-planar-4dof",
        "thesis-trajectory-1",
        "acceleration",
        "inertia-force-norm",
        "qp-force[feedback_gain=10.0,project=true,integrator=trapezoidal,null_damping=20.0]",
    ),
    "qp-acceleration": (
        "qp-acceleration",
        "thesis-planar-4dof",
        "thesis-trajectory-1",
        "acceleration",
        "power",
        "qp-acceleration",
    ),
}
SOLVERS = ("active-set", "clarabel")


@cache
def _problems(case: str) -> tuple[Any, tuple[StepProblem, ...]]:
    """The model and every 4th step problem of ``case``'s scenario, at its method's states."""
    _, manipulator, trajectory_name, level, objective_name, method = CASES[case]
    model = MANIPULATORS.create(manipulator)
    trajectory = TRAJECTORIES.create(trajectory_name).generate_for(model)
    objective = OBJECTIVES.create(objective_name)
    q0, qd0 = start_state(model, level, trajectory, objective)
    runner = METHODS.create(method)
    res = Method.resolve(runner, model, trajectory, level, objective, q0, qd0)
    gain = float(runner.params.get("feedback_gain", 0.0))
    integrator = str(runner.params.get("integrator", "explicit"))
    problems = tuple(
        build_step(
            model,
            level,
            objective,
            trajectory.sample(k),
            State(res.q[k], res.qd[k]),
            np.zeros(model.n_joints),
            feedback_gain=gain,
            integrator=integrator,
        )
        for k in range(0, res.steps_done, 4)
    )
    return model, problems


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("case", list(CASES))
def test_reference_steps(benchmark: Any, case: str, solver: str) -> None:
    model, problems = _problems(case)
    reference = METHODS.create(f"{CASES[case][0]}[solver={solver}]")
    reference.prepare(model)
    reference.step(problems[0])  # warm-up: cvxpy canonicalises at its first solve

    def solve_all() -> list[Any]:
        return [reference.step(problem) for problem in problems]

    benchmark.group = f"reference steps: {case}"
    benchmark.extra_info["steps"] = len(problems)
    out = benchmark.pedantic(solve_all, rounds=5, iterations=1)
    assert all(np.shape(result.solution) == (model.n_joints,) for result in out)


#: Steps of thesis-trajectory-1 the position-level references walk per round (after the
#: first, which starts from nothing and is set up outside the timing).
POSITION_STEPS = 40


@pytest.mark.parametrize("name", ["reference-certified", "reference-global"])
def test_position_reference_steps(benchmark: Any, name: str) -> None:
    """Each round: a new reference solves step 0 (untimed), then steps 1..POSITION_STEPS,
    each warm-started at its own previous answer, as the framework's grading walks a
    trajectory (rrbench.run.reference.reference_table); potential energy."""
    model = MANIPULATORS.create("thesis-planar-4dof")
    trajectory = TRAJECTORIES.create("thesis-trajectory-1").generate_for(model)
    objective = OBJECTIVES.create("potential")

    def problem(k: int, u: np.ndarray) -> StepProblem:
        return build_step(model, "position", objective, trajectory.sample(k), State(u), u)

    def setup() -> tuple[tuple[Method, np.ndarray], dict[str, Any]]:
        reference = METHODS.create(name)
        reference.prepare(model)
        first = reference.step(problem(0, model.initial_configuration()))
        return (reference, np.asarray(first.solution, dtype=float)), {}

    def walk(reference: Method, u: np.ndarray) -> list[Any]:
        out = []
        for k in range(1, POSITION_STEPS + 1):
            out.append(reference.step(problem(k, u)))
            u = np.asarray(out[-1].solution, dtype=float)
        return out

    benchmark.group = "reference steps: position, potential, thesis-trajectory-1"
    benchmark.extra_info["steps"] = POSITION_STEPS
    out = benchmark.pedantic(walk, setup=setup, rounds=5, iterations=1)
    assert len(out) == POSITION_STEPS and all(r.converged for r in out)
