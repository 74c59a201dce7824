"""One step of the peers and the IK built-in on `urdf[robot=panda]` (Pinocchio): `pink` at the
velocity level, `trac-ik` and `levenberg-marquardt` at the position level, beside
`levenberg-marquardt` on `panda-7dof` (generated code); `pseudoinverse` and `slsqp` on both
models are in test_bench_robots.py.

    python -m pytest benchmarks/test_bench_robot_steps.py --benchmark-only

The step is step 1 of a short line from the initial configuration (the flange pose task), the
position level warm-started at the previous configuration, as along a trajectory.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

pytest.importorskip("pinocchio", reason="the robots extra is not installed")

from rrbench.manipulator import MANIPULATORS  # noqa: E402
from rrbench.method import METHODS  # noqa: E402
from rrbench.objectives import OBJECTIVES  # noqa: E402
from rrbench.problem import State, StepProblem, build_step  # noqa: E402
from rrbench.trajectory import TRAJECTORIES  # noqa: E402

URDF = "urdf[robot=panda,task=pose]"
BUILTIN = "panda-7dof[task=pose]"
OBJECTIVE = {"position": "joint-limit", "velocity": "kinetic"}
CASES = [
    (URDF, "pink", "velocity"),
    (URDF, "levenberg-marquardt[refine=0]", "position"),
    (URDF, "trac-ik", "position"),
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
    method.prepare(model)
    k = 1
    u0 = q.copy() if level == "position" else np.zeros(model.n_joints)
    problem = build_step(model, level, objective, trajectory.sample(k), State(q), u0)
    return method, problem


@pytest.mark.parametrize("model_name, method_name, level", CASES)
def test_robot_method_step(benchmark: Any, model_name: str, method_name: str, level: str) -> None:
    method, problem = _problem(model_name, method_name, level)
    method.step(problem)  # warm-up: imports and caches are not timed
    benchmark.group = f"panda, one {level}-level step"
    result = benchmark(method.step, problem)
    assert result.converged, result.message
    assert np.asarray(result.solution).shape == (problem.n,)
