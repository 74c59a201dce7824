"""One step of methods on `urdf[robot=panda]` (Pinocchio): `pseudoinverse` and `pink` at the
velocity level, `slsqp`, `levenberg-marquardt` and `trac-ik` at the position level, beside
`pseudoinverse`, `slsqp` and `levenberg-marquardt` on `panda-7dof` (generated code).

    python -m pytest benchmarks/test_bench_robot_steps.py --benchmark-only

The step is step 1 of a short line from the initial configuration (the flange pose task), the
position level warm-started at the previous configuration, as along a trajectory.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

pytest.importorskip("pinocchio", reason="the robots extra is not installed")

from bench.manipulator import MANIPULATORS  # noqa: E402
from bench.method import METHODS  # noqa: E402
from bench.objectives import OBJECTIVES  # noqa: E402
from bench.problem import StepProblem, build_step  # noqa: E402
from bench.trajectory import TRAJECTORIES  # noqa: E402

URDF = "urdf[robot=panda,task=pose]"
BUILTIN = "panda-7dof[task=pose]"
OBJECTIVE = {"position": "joint-limit", "velocity": "kinetic"}
CASES = [
    (URDF, "pseudoinverse", "velocity"),
    (URDF, "pink", "velocity"),
    (URDF, "slsqp", "position"),
    (URDF, "levenberg-marquardt[refine=0]", "position"),
    (URDF, "trac-ik", "position"),
    (BUILTIN, "pseudoinverse", "velocity"),
    (BUILTIN, "slsqp", "position"),
    (BUILTIN, "levenberg-marquardt[refine=0]", "position"),
]


def _problem(model_name: str, method_name: str, level: str) -> tuple[Any, StepProblem]:
    model = MANIPULATORS.create(model_name)
    method = METHODS.create(method_name)
    objective = OBJECTIVES.create(OBJECTIVE[level])
    q = model.initial_configuration()
    trajectory = TRAJECTORIES.create("line[dx=0.1,dy=0.05,steps=50,duration=2.0]").generate(
        model.task(q)
    )
    method.setup(model, level, objective, trajectory, np.random.default_rng(0))
    k = 1
    u0 = q.copy() if level == "position" else np.zeros(model.n_joints)
    problem = build_step(
        model,
        level,
        objective,
        k,
        float(trajectory.t[k]),
        trajectory.dt,
        q,
        np.zeros(model.n_joints),
        trajectory.x[k],
        trajectory.xd[k],
        trajectory.xdd[k],
        u0,
    )
    return method, problem


@pytest.mark.parametrize("model_name, method_name, level", CASES)
def test_robot_method_step(benchmark: Any, model_name: str, method_name: str, level: str) -> None:
    method, problem = _problem(model_name, method_name, level)
    method.step(problem)  # warm-up: imports and caches are not timed
    benchmark.group = f"panda, one {level}-level step"
    result = benchmark(method.step, problem)
    assert result.converged, result.message
    assert np.asarray(result.solution).shape == (problem.n,)
