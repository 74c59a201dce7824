"""Batch evaluation of the thesis model: one configuration, and 10,000 at once."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from rrbench.manipulator import Manipulator

#: What is timed, as functions of (model, q, qd, qdd).
FUNCTIONS = {
    "task": lambda m, q, qd, qdd: m.task(q),
    "task_jacobian": lambda m, q, qd, qdd: m.task_jacobian(q),
    "task_bias": lambda m, q, qd, qdd: m.task_bias(q, qd),
    "loop_closure": lambda m, q, qd, qdd: m.loop_closure(q),
    "loop_closure_jacobian": lambda m, q, qd, qdd: m.loop_closure_jacobian(q),
    "loop_closure_bias": lambda m, q, qd, qdd: m.loop_closure_bias(q, qd),
    "potential_energy": lambda m, q, qd, qdd: m.potential_energy(q),
    "kinetic_energy": lambda m, q, qd, qdd: m.kinetic_energy(q, qd),
    "gravity": lambda m, q, qd, qdd: m.gravity(q),
    "mass_matrix": lambda m, q, qd, qdd: m.mass_matrix(q),
    "coriolis": lambda m, q, qd, qdd: m.coriolis(q, qd),
    "velocity_map": lambda m, q, qd, qdd: m.velocity_map(q),
    "actuator_forces": lambda m, q, qd, qdd: m.actuator_forces(q, qd, qdd),
}


@pytest.mark.parametrize("batch", [1, 10_000])
@pytest.mark.parametrize("function", list(FUNCTIONS))
def test_model_function(
    benchmark: Any,
    thesis: Manipulator,
    thesis_closed: np.ndarray,
    rng: np.random.Generator,
    function: str,
    batch: int,
) -> None:
    shape = (thesis.n_joints,) if batch == 1 else (batch, thesis.n_joints)
    q = thesis_closed + rng.normal(scale=0.05, size=shape)
    qd, qdd = rng.normal(size=shape), rng.normal(size=shape)
    benchmark.group = f"model, {batch} configuration{'s' if batch > 1 else ''}"
    benchmark.extra_info["configurations"] = batch
    fun = FUNCTIONS[function]
    out = benchmark(fun, thesis, q, qd, qdd)
    assert np.all(np.isfinite(out))
    assert np.shape(out)[: len(shape) - 1] == shape[:-1]
