"""One step of every registered method at each level it supports, on thesis-planar-4dof."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pytest

from rrbench.errors import ConfigError
from rrbench.manipulator import Manipulator
from rrbench.method import METHODS, Method
from rrbench.problem import State, StepProblem

OBJECTIVE = {"position": "potential", "velocity": "kinetic", "acceleration": "power"}
CASES = [(name, level) for name in METHODS.names() for level in METHODS.get(name).levels]


def _problem(model: Manipulator, level: str, method: Method) -> StepProblem:
    """Step 1 of thesis-trajectory-1 from the closed start, warm-started at the start."""
    from rrbench.objectives import OBJECTIVES
    from rrbench.problem import build_step
    from rrbench.trajectory import TRAJECTORIES

    trajectory = TRAJECTORIES.create("thesis-trajectory-1").generate(None)
    objective = OBJECTIVES.create(OBJECTIVE[level])
    q = model.assemble(model.initial_configuration(), target=trajectory.x[0]).q
    qd = np.zeros(model.n_joints)
    k = 1
    try:
        method.prepare(model)
    except ConfigError as exc:  # the method refuses this model (a criterion it lacks, say)
        pytest.skip(f"{method.identity} does not run on {model.name}: {exc}")
    u0 = q.copy() if level == "position" else np.zeros(model.n_joints)
    return build_step(
        model,
        level,
        objective,
        trajectory.sample(k),
        State(q, qd),
        u0,
        feedback_gain=float(method.params.get("feedback_gain", 0.0)),
    )


@pytest.mark.parametrize("name, level", CASES, ids=[f"{n}-{lv}" for n, lv in CASES])
def test_method_step(benchmark: Any, thesis: Manipulator, name: str, level: str) -> None:
    method = METHODS.create(name)
    problem = _problem(thesis, level, method)
    benchmark.group = f"one step, {level} level"
    tic = time.perf_counter()
    method.step(problem)  # warm-up: first-call imports and caches are not timed
    once = time.perf_counter() - tic
    if once > 0.2:  # a global search: a few rounds are enough
        result = benchmark.pedantic(method.step, args=(problem,), rounds=3, iterations=1)
    else:
        result = benchmark(method.step, problem)
    assert np.asarray(result.solution).shape == (thesis.n_joints,)
