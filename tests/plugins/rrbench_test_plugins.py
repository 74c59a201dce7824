"""Misbehaving method plugins for the executor, resume and plugin-kit tests.

Importing this module registers them (as a worker process does when a scenario
names one); in the test process, :func:`registered` adds them for one test and
removes them again, so that the built-in registry seen by other tests is intact.
"""

from __future__ import annotations

import contextlib
import os
import time

import _plugin_registration
import numpy as np

from rrbench.method import METHODS, Method, StepResult
from rrbench.params import NON_NEGATIVE, Interval, Param, Text
from rrbench.problem import StepProblem


class Hang(Method):
    """Never returns from step ``at``: a solver stuck in compiled code, for the kill timeout."""

    name = "test-hang"
    levels = ("position", "velocity")
    parameters = {"at": Param(0, Interval(int, 0, None))}

    def step(self, problem: StepProblem) -> StepResult:
        while problem.step >= self.params["at"]:
            time.sleep(1.0)
        return StepResult(problem.u0.copy(), converged=True)


class Fault(Method):
    """Fails at step ``at`` in the way ``mode`` says: raise, nan, inf, shape or exit."""

    name = "test-fault"
    levels = ("position",)
    parameters = {"mode": Param("raise", Text()), "at": Param(1, Interval(int, 0, None))}

    def step(self, problem: StepProblem) -> StepResult:
        if problem.step < self.params["at"]:
            return StepResult(problem.u0.copy(), converged=True)
        mode = self.params["mode"]
        if mode == "raise":
            raise RuntimeError("solver exploded")
        if mode == "nan":
            return StepResult(np.full(problem.n, np.nan), converged=True)
        if mode == "inf":
            return StepResult(np.full(problem.n, np.inf), converged=True)
        if mode == "shape":
            return StepResult(np.zeros(problem.n + 1), converged=True)
        if mode == "exit":
            os._exit(7)  # the worker process dies without a word
        raise ValueError(f"unknown mode {mode!r}")


class Sleepy(Method):
    """Holds the previous answer, sleeping ``seconds`` per step: a slow but sane method."""

    name = "test-sleepy"
    levels = ("position",)
    parameters = {"seconds": Param(0.05, Interval(float, 0.0, 60.0))}

    def step(self, problem: StepProblem) -> StepResult:
        time.sleep(self.params["seconds"])
        return StepResult(problem.u0.copy(), converged=True, iterations=1)


class Budgeted(Method):
    """Spins ``seconds`` of CPU time per step; ``budget`` > 0 declares a wall-clock budget
    (its ``wall_clock_budget``). With ``log``, appends "budget start end" (``time.time()``)
    of each step to that file, so that a test can see what ran beside what."""

    name = "test-budgeted"
    levels = ("position",)
    wall_clock_budget = "budget"
    parameters = {
        "seconds": Param(0.02, Interval(float, 0.0, 60.0)),
        "budget": Param(0.0, NON_NEGATIVE),
        "log": Param("", Text()),
    }

    def step(self, problem: StepProblem) -> StepResult:
        start, cpu = time.time(), time.process_time()
        while time.process_time() - cpu < self.params["seconds"]:
            pass
        if self.params["log"]:
            with open(self.params["log"], "a") as log:
                log.write(f"{self.params['budget']} {start} {time.time()}\n")
        return StepResult(problem.u0.copy(), converged=True, iterations=1)


PLUGINS = (Hang, Fault, Sleepy, Budgeted)
for _cls in PLUGINS:
    METHODS.register(_cls)


def registered() -> contextlib.AbstractContextManager[None]:
    """Register the test plugins for the duration of a ``with`` block."""
    return _plugin_registration.registered(PLUGINS)
