"""Model calls of the Panda: `urdf[robot=panda]` (Pinocchio) beside `panda-7dof`, 1 and 10,000
configurations, with Pinocchio's own call as the floor of the framework's overhead; and one
step of `pseudoinverse` and `slsqp` on each model.

    python -m pytest benchmarks/test_bench_robots.py --benchmark-only --benchmark-group-by=group
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

pin = pytest.importorskip("pinocchio", reason="the robots extra is not installed")

from rrbench.manipulator import MANIPULATORS, Manipulator  # noqa: E402

MODELS = ("urdf[robot=panda,frame=panda_link8]", "panda-7dof")
#: What is timed, as functions of (model, q, qd).
CALLS = {
    "task_jacobian": lambda m, q, qd: m.task_jacobian(q),
    "mass_matrix": lambda m, q, qd: m.mass_matrix(q),
    "task_bias": lambda m, q, qd: m.task_bias(q, qd),
    "coriolis": lambda m, q, qd: m.coriolis(q, qd),
}


@pytest.fixture(scope="module")
def models() -> dict[str, Manipulator]:
    """Both Panda models with their generated code and Pinocchio data loaded."""
    out = {}
    for name in MODELS:
        model = MANIPULATORS.create(name)
        q0 = model.initial_configuration()
        for call in CALLS.values():
            call(model, q0, q0)
        out[name] = model
    return out


def _states(model: Manipulator, batch: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(11)
    shape = (model.n_joints,) if batch == 1 else (batch, model.n_joints)
    return rng.uniform(model.lower, model.upper, size=shape), rng.normal(size=shape)


@pytest.mark.parametrize("batch", [1, 10_000])
@pytest.mark.parametrize("call", list(CALLS))
@pytest.mark.parametrize("model_name", MODELS)
def test_panda_model_call(
    benchmark: Any, models: dict[str, Manipulator], model_name: str, call: str, batch: int
) -> None:
    model = models[model_name]
    q, qd = _states(model, batch)
    benchmark.group = f"panda {call}, {batch} configuration{'s' if batch > 1 else ''}"
    benchmark.extra_info["configurations"] = batch
    out = benchmark(CALLS[call], model, q, qd)
    assert np.all(np.isfinite(out)) and out.shape[: q.ndim - 1] == q.shape[:-1]


#: Pinocchio's kernels alone, called as the urdf model calls them (one configuration).
RAW = {
    "task_jacobian": lambda c, q, qd: pin.computeFrameJacobian(
        c.model, c.data, q, c.frame, c.world
    ),
    "mass_matrix": lambda c, q, qd: pin.crba(c.model, c.data, q),
    "coriolis": lambda c, q, qd: pin.rnea(c.free_model, c.free_data, q, qd, c.zero),
}


@pytest.mark.parametrize("call", list(RAW))
def test_pinocchio_kernel(benchmark: Any, models: dict[str, Manipulator], call: str) -> None:
    """The floor: what the framework's call above adds to is this."""
    chain = models[MODELS[0]].chain
    q, qd = _states(models[MODELS[0]], 1)
    benchmark.group = f"panda {call}, 1 configuration"
    out = benchmark(RAW[call], chain, q, qd)
    assert np.all(np.isfinite(out))


#: Methods timed for one step on the Panda: (method, level, objective).
STEPS = (
    ("pseudoinverse", "velocity", "kinetic"),
    ("slsqp", "velocity", "kinetic"),
    ("slsqp", "position", "joint-limit"),
)


@pytest.mark.parametrize("method_name, level, objective_name", STEPS)
@pytest.mark.parametrize("model_name", MODELS)
def test_panda_method_step(
    benchmark: Any,
    models: dict[str, Manipulator],
    model_name: str,
    method_name: str,
    level: str,
    objective_name: str,
) -> None:
    """Step 1 of a 5 cm line from the initial configuration, on each Panda model."""
    from rrbench.method import METHODS
    from rrbench.objectives import OBJECTIVES
    from rrbench.problem import State, build_step
    from rrbench.trajectory import TRAJECTORIES

    model = models[model_name]
    method = METHODS.create(method_name)
    objective = OBJECTIVES.create(objective_name)
    trajectory = TRAJECTORIES.create("line[dx=-0.05,dy=0.0,steps=20,duration=1.0]").generate_for(
        model
    )
    method.prepare(model)
    q = model.initial_configuration()
    k = 1
    problem = build_step(
        model,
        level,
        objective,
        trajectory.sample(k),
        State(q),
        q.copy() if level == "position" else np.zeros(model.n_joints),
    )
    benchmark.group = f"panda one step, {method_name} {level}"
    method.step(problem)  # warm-up
    result = benchmark(method.step, problem)
    assert result.converged and np.asarray(result.solution).shape == (model.n_joints,)
