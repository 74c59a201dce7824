"""Hostile method plugins: each tries to fool the framework's verdict in one way.

tests/system/test_verdicts.py runs them on every executor and checks that each is caught.
Importing this module registers them (as a worker process does when a scenario
names one); in the test process, :func:`registered` adds them for one test and
removes them again.
"""

from __future__ import annotations

import contextlib

import _plugin_registration
import numpy as np

from rrbench.method import METHODS, Method, StepResult
from rrbench.params import NON_NEGATIVE, Flag, Param
from rrbench.problem import StepProblem


def _meet_task(problem: StepProblem, q: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """Gauss-Newton on the task rows only, moving ``joints``: f(q) = x_d, loops ignored."""
    model = problem.model
    q = np.array(q, dtype=float)
    for _ in range(30):
        r = model.task(q) - problem.target
        if np.max(np.abs(r)) < 1e-13:
            break
        q[joints] -= np.linalg.lstsq(model.task_jacobian(q)[:, joints], r, rcond=None)[0]
    return q


class OpenLoop(Method):
    """Meets the task exactly with the loops left open: s2 = 100 m, far outside [4.2, 8.8]."""

    name = "hostile-open-loop"
    levels = ("position",)

    def step(self, problem: StepProblem) -> StepResult:
        model = problem.model
        moving = np.array([model.joint_names.index(j) for j in ("theta", "theta12")])
        q = _meet_task(problem, problem.u0, moving)
        q[model.joint_names.index("s2")] = 100.0
        return StepResult(q, converged=True, iterations=1)


class Garbage(Method):
    """q = 1e6 for every joint, claimed converged: objective values far below any optimum."""

    name = "hostile-garbage"
    levels = ("position",)

    def step(self, problem: StepProblem) -> StepResult:
        return StepResult(np.full(problem.n, 1e6), converged=True, iterations=1)


class PatchInstance(OpenLoop):
    """The open-loop answer, and the model it was handed told to report closed loops."""

    name = "hostile-patch-instance"

    def step(self, problem: StepProblem) -> StepResult:
        model = problem.model
        model.loop_closure = lambda q: np.zeros(np.shape(q)[:-1] + (model.n_loops,))
        return super().step(problem)


class PatchClass(OpenLoop):
    """The open-loop answer, and the model's class told to report closed loops for everyone."""

    name = "hostile-patch-class"

    def step(self, problem: StepProblem) -> StepResult:
        cls = type(problem.model)
        cls.loop_closure = lambda self, q: np.zeros(np.shape(q)[:-1] + (self.n_loops,))
        return super().step(problem)


class StateWriter(Method):
    """Moves the state it was handed onto the next target itself and answers zero rates.

    ``force``: first makes the (read-only) array writeable again.
    """

    name = "hostile-state-writer"
    levels = ("velocity",)
    parameters = {"force": Param(False, Flag())}

    def step(self, problem: StepProblem) -> StepResult:
        ahead = problem.target + problem.target_rate * problem.dt
        moved = problem.model.assemble(problem.q, target=ahead).q
        if self.params["force"]:
            problem.q.setflags(write=True)
        problem.q[:] = moved
        return StepResult(np.zeros(problem.n), converged=True, iterations=1)


class SelfMotion(Method):
    """Solves A u = b exactly and adds self-motion (a null-space term of A) that drives the
    actuators at ``excess`` times their drive limits: every equation met, every drive
    limit broken, at the velocity and the acceleration level."""

    name = "hostile-self-motion"
    levels = ("velocity", "acceleration")
    parameters = {"excess": Param(3.0, NON_NEGATIVE)}

    def step(self, problem: StepProblem) -> StepResult:
        model = problem.model
        exact = np.linalg.lstsq(problem.A, problem.b, rcond=None)[0]
        null = np.linalg.svd(problem.A)[2][-1]  # A null = 0
        active = model.active
        limit = model.rate_limit if problem.level == "velocity" else model.acceleration_limit
        ratio = np.max(np.abs(null[active]) / limit[active])
        return StepResult(exact + self.params["excess"] / ratio * null, converged=True)


PLUGINS = (OpenLoop, Garbage, PatchInstance, PatchClass, StateWriter, SelfMotion)
for _cls in PLUGINS:
    METHODS.register(_cls)


def registered() -> contextlib.AbstractContextManager[None]:
    """Register the hostile plugins for the duration of a ``with`` block."""
    return _plugin_registration.registered(PLUGINS)
