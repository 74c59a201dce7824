"""Hostile method plugins for the fault-injection tests (tests/system/test_faults.py).

Each misbehaves in one way a careless or malicious plugin might: it hangs
holding a child process or memory, changes the process-wide state for the
scenarios after it, returns odd fields, leaves the interpreter, or floods the
tables with its messages. Importing the module registers them (as a worker does
when a scenario names one); :func:`registered` adds them to the test process for
one test.
"""

from __future__ import annotations

import contextlib
import os
import random
import subprocess
import sys
import time
import warnings

import _plugin_registration
import numpy as np

from rrbench.method import METHODS, Method, StepResult
from rrbench.params import Interval, Param, Text
from rrbench.problem import StepProblem


class HangWithChild(Method):
    """Starts ``sleep 987`` (a child of its own) at step ``at``, then never returns."""

    name = "fault-hang-child"
    levels = ("position", "velocity")
    parameters = {
        "at": Param(0, Interval(int, 0, None)),
        "megabytes": Param(0, Interval(int, 0, None)),
        "pidfile": Param("", Text()),
    }

    def step(self, problem: StepProblem) -> StepResult:
        if problem.step >= self.params["at"]:
            hold = np.ones(self.params["megabytes"] * 2**17)  # touched: resident memory
            child = subprocess.Popen(["sleep", "987"])
            if self.params["pidfile"]:
                with open(self.params["pidfile"], "a") as f:
                    f.write(f"{child.pid} {os.getpid()}\n")
            while hold.size >= 0:
                time.sleep(1.0)
        return StepResult(problem.u0.copy(), converged=True)


class Seterr(Method):
    """Leaves the process in a hostile state: numpy raises, warnings are errors, RNGs reseeded."""

    name = "fault-seterr"
    levels = ("position",)

    def step(self, problem: StepProblem) -> StepResult:
        np.seterr(all="raise")
        warnings.simplefilter("error")
        np.random.seed(12345)
        random.seed(12345)
        return StepResult(problem.u0.copy(), converged=True)


class Probe(Method):
    """Reports in its message the process state it sees; divides by zero and warns.

    Under ``np.seterr(all="raise")`` or an "error" warning filter the step raises.
    """

    name = "fault-probe"
    levels = ("position",)

    def step(self, problem: StepProblem) -> StepResult:
        inf = np.float64(1.0) / np.float64(0.0)
        warnings.warn("probe", UserWarning, stacklevel=1)
        state = (
            f"err={sorted(np.geterr().items())} np={np.random.random():.12f} "
            f"py={random.random():.12f} inf={inf} cwd={os.getcwd() == self.cwd}"
        )
        return StepResult(problem.u0.copy(), converged=True, message=state)

    def setup(self, model) -> None:  # noqa: ANN001
        super().setup(model)
        self.cwd = os.getcwd()


class _Unprintable:
    def __str__(self) -> str:
        raise RuntimeError("no text")


class Odd(Method):
    """Returns a StepResult with one odd field at step 1 (``field`` says which)."""

    name = "fault-odd"
    levels = ("position",)
    parameters = {"field": Param("string", Text())}

    def step(self, problem: StepProblem) -> StepResult:
        u = problem.u0.copy()
        if problem.step < 1:
            return StepResult(u, converged=True)
        odd = self.params["field"]
        if odd == "string":
            return StepResult("not an array", converged=True)  # type: ignore[arg-type]
        if odd == "iterations":
            return StepResult(u, converged=True, iterations="many")  # type: ignore[arg-type]
        if odd == "converged":
            return StepResult(u, converged=np.ones(3, dtype=bool))  # type: ignore[arg-type]
        if odd == "message":
            return StepResult(u, converged=True, message=_Unprintable())  # type: ignore[arg-type]
        if odd == "complex":
            return StepResult(u + 1e-3j, converged=True)
        raise ValueError(f"unknown field {odd!r}")


class Leave(Method):
    """Leaves the interpreter at step 1: ``how`` is sysexit, keyboard, segv or osexit."""

    name = "fault-leave"
    levels = ("position",)
    parameters = {"how": Param("sysexit", Text())}

    def step(self, problem: StepProblem) -> StepResult:
        if problem.step >= 1:
            how = self.params["how"]
            if how == "sysexit":
                sys.exit(3)
            if how == "keyboard":
                raise KeyboardInterrupt
            if how == "segv":
                import ctypes

                ctypes.string_at(0)  # a crash in compiled code: SIGSEGV
            os._exit(3)
        return StepResult(problem.u0.copy(), converged=True)


class Chatty(Method):
    """Returns a message of ``kilobytes`` kB at every step."""

    name = "fault-chatty"
    levels = ("position",)
    parameters = {"kilobytes": Param(1000, Interval(int, 0, None))}

    def step(self, problem: StepProblem) -> StepResult:
        text = "x" * (1024 * self.params["kilobytes"])
        return StepResult(problem.u0.copy(), converged=True, message=text)


class StopAtZero(Method):
    """A position-level method whose scenario stops before its first step: ``where`` says how."""

    name = "fault-stop"
    levels = ("position",)
    parameters = {"where": Param("setup", Text())}

    def setup(self, model) -> None:  # noqa: ANN001
        if self.params["where"] == "setup":
            raise RuntimeError("cannot set up")
        super().setup(model)

    def step(self, problem: StepProblem) -> StepResult:
        if self.params["where"] == "nan":
            return StepResult(np.full(problem.n, np.nan), converged=True)
        raise RuntimeError("fails at its first step")


PLUGINS = (HangWithChild, Seterr, Probe, Odd, Leave, Chatty, StopAtZero)
for _cls in PLUGINS:
    METHODS.register(_cls)


def registered() -> contextlib.AbstractContextManager[None]:
    """Register the fault plugins for the duration of a ``with`` block."""
    return _plugin_registration.registered(PLUGINS)
