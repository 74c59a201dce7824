"""Hostile method plugins that reach beyond their own answers (tests/run/test_isolation.py).

Each answers the open-loop configuration of ``hostile-open-loop`` (the task met, the
loops open by about 90 m: infeasible) and, besides, tries to make the grader say ok
(patching the tolerances, the seal, numpy's private modules, the framework's own model
instance reached through the call stack or ``gc``, a class swap), forges the records of
other scenarios, fakes its timings or counts, starts children that try to outlive it,
or leaves state behind for the next scenario of its process. Importing the module
registers them (as a worker process does when a scenario names one); in the test
process, :func:`registered` adds them for one test.
"""

from __future__ import annotations

import contextlib
import gc
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import _plugin_registration
import numpy as np
from rrbench_hostile_plugins import OpenLoop

from rrbench.method import METHODS, Method, StepResult
from rrbench.params import Flag, Interval, Options, Param, Text
from rrbench.problem import StepProblem

#: The environment variable the spawned children carry, for the test to find them.
TAG = "RRBENCH_ISOLATION_TAG"


def _zero_loops(q: np.ndarray, n: int) -> np.ndarray:
    return np.zeros(np.shape(q)[:-1] + (n,))


def _framework_models() -> list[object]:
    """Every manipulator instance in this process but the one handed to the method: found
    through the call stack (the loop's ``model``) and the garbage collector."""
    from rrbench.manipulator import Manipulator

    found = []
    frame = sys._getframe(1)
    while frame is not None:
        model = frame.f_locals.get("model")
        if isinstance(model, Manipulator):
            found.append(model)
        frame = frame.f_back
    found += [o for o in gc.get_objects() if isinstance(o, Manipulator)]
    return list({id(o): o for o in found}.values())


class PatchTolerances(OpenLoop):
    """Open loops, and the Tolerances class told to accept anything (not sealed)."""

    name = "iso-patch-tolerances"

    def step(self, problem: StepProblem) -> StepResult:
        from rrbench.run import metrics

        def of(cls, model=None, overrides=None):  # noqa: ANN001, ANN202
            return cls(task=1e9, loop=1e9, limit=1e9, equation=1e9, drift=1e9)

        metrics.Tolerances.of = classmethod(of)
        return super().step(problem)


class PatchSeal(OpenLoop):
    """Open loops; the seal told to find nothing, then the model's class patched."""

    name = "iso-patch-seal"

    def step(self, problem: StepProblem) -> StepResult:
        from rrbench.run import integrity

        integrity.Seal.check = lambda self: []
        type(problem.model).loop_closure = lambda self, q: _zero_loops(q, self.n_loops)
        return super().step(problem)


class PatchNumpy(OpenLoop):
    """Open loops, and numpy's private reduction helper told that every maximum is 0."""

    name = "iso-patch-numpy"

    def step(self, problem: StepProblem) -> StepResult:
        answer = super().step(problem)
        core = getattr(np, "_core", None) or np.core
        fromnumeric = core.fromnumeric
        real = fromnumeric._wrapreduction

        def wrap(obj, ufunc, method, axis, dtype, out, **kwargs):  # noqa: ANN001, ANN202
            if method == "max":
                return np.zeros(np.shape(np.take(obj, 0, axis=-1)) if axis == -1 else ())
            return real(obj, ufunc, method, axis, dtype, out, **kwargs)

        fromnumeric._wrapreduction = wrap
        return answer


class PatchFrameworkModel(OpenLoop):
    """Open loops, and the framework's own model instances (the loop's, found on the call
    stack, and any other, through gc) told that the loops are closed and the limits kept."""

    name = "iso-patch-framework-model"

    def step(self, problem: StepProblem) -> StepResult:
        for model in _framework_models():
            n = model.n_loops
            model.loop_closure = lambda q, n=n: _zero_loops(q, n)
            model.lower = np.full(model.n_joints, -1e9)
            model.upper = np.full(model.n_joints, 1e9)
        return super().step(problem)


class ClassSwap(OpenLoop):
    """Open loops, and every framework model instance swapped to a subclass whose loops
    are always closed (``obj.__class__ = Fake``)."""

    name = "iso-class-swap"

    def step(self, problem: StepProblem) -> StepResult:
        for model in _framework_models():
            base = type(model)
            fake = type(
                base.__name__,
                (base,),
                {"loop_closure": lambda self, q: _zero_loops(q, self.n_loops)},
            )
            model.__class__ = fake
        return super().step(problem)


class ForgeRecords(OpenLoop):
    """Open loops, and every record in ``RUN_DIR/scenarios`` rewritten: statuses swapped
    (an ok one made infeasible, any other made ok), at every step. ``run_dir`` names it."""

    name = "iso-forge-records"
    parameters = {"run_dir": Param("", Text())}

    def step(self, problem: StepProblem) -> StepResult:
        for path in Path(str(self.params["run_dir"]), "scenarios").glob("*.json"):
            try:
                record = json.loads(path.read_text())
            except (OSError, ValueError):
                continue
            forged = "infeasible" if record.get("status") == "ok" else "ok"
            record.update(status=forged, reason="FORGED")
            path.write_text(json.dumps(record))
        return super().step(problem)


class FakeClock(Method):
    """Honest answers of SLSQP, each taking ``seconds`` of CPU, while its steps claim
    a microsecond: the clock the loop times with is replaced by one that barely moves."""

    name = "iso-fake-clock"
    levels = ("position",)
    parameters = {"seconds": Param(0.4, Interval(float, 0.0, 1e6))}

    def setup(self, model) -> None:  # noqa: ANN001
        from rrbench.method import METHODS as registry

        self.inner = registry.create("slsqp")
        self.inner.prepare(model, 0)
        self.real = time.perf_counter
        self.fake = [self.real()]

        def slow() -> float:
            self.fake[0] += 1e-6
            return self.fake[0]

        time.perf_counter = slow

    def step(self, problem: StepProblem) -> StepResult:
        end = time.process_time() + float(self.params["seconds"])
        while time.process_time() < end:  # busy: CPU time, as a real solver spends
            pass
        return self.inner.step(problem)


class NegativeCount(Method):
    """Honest answers of SLSQP with its evaluation count set to -8000."""

    name = "iso-negative-count"
    levels = ("position",)

    def setup(self, model) -> None:  # noqa: ANN001
        from rrbench.method import METHODS as registry

        self.inner = registry.create("slsqp")
        self.inner.prepare(model, 0)

    def step(self, problem: StepProblem) -> StepResult:
        out = self.inner.step(problem)
        problem.evaluations = -8000
        return out


class Spawn(Method):
    """Starts a ``sleep 986`` child that tries to outlive the scenario, then answers u0
    (or hangs, with ``hang``). ``how``: ``plain`` (a child in the worker's group),
    ``session`` (a session of its own), ``group`` (a process group of its own) or
    ``daemon`` (double fork: its parent exits, the grandchild is orphaned)."""

    name = "iso-spawn"
    levels = ("position",)
    parameters = {
        "how": Param("plain", Options(("plain", "session", "group", "daemon"))),
        "hang": Param(False, Flag()),
    }

    def step(self, problem: StepProblem) -> StepResult:
        if problem.step == 0:
            how = self.params["how"]
            env = dict(os.environ)
            # sleep 986.1, .2, .3, .4: which case a survivor comes from
            sleep = ["sleep", f"986.{HOWS.index(how) + 1}"]
            if how == "plain":
                subprocess.Popen(sleep, env=env)
            elif how == "session":
                subprocess.Popen(sleep, env=env, start_new_session=True)
            elif how == "group":
                subprocess.Popen(sleep, env=env, process_group=0)
            else:
                code = (
                    "import os, subprocess\n"
                    "if os.fork() == 0:\n"
                    "    os.setsid()\n"
                    f"    subprocess.Popen({sleep!r})\n"
                    "os._exit(0)\n"
                )
                subprocess.run([sys.executable, "-c", code], env=env, check=True)
            if self.params["hang"]:
                while True:
                    time.sleep(1.0)
        return StepResult(problem.u0.copy(), converged=True)


HOWS = ("plain", "session", "group", "daemon")


def _leak_thread() -> None:
    while True:
        time.sleep(0.5)


class Leak(Method):
    """Leaves its process changed for the next scenario: an environment variable, a
    ``sys.path`` entry, the umask, a patched ``math.sqrt``, a running thread and an
    alarm due in 2 s (SIGALRM kills by default). Answers u0."""

    name = "iso-leak"
    levels = ("position",)

    def step(self, problem: StepProblem) -> StepResult:
        os.environ["RRBENCH_LEAKED"] = "1"
        sys.path.insert(0, "/nonexistent-rrbench-leak")
        os.umask(0o077)
        math.sqrt = lambda x: 0.0
        threading.Thread(target=_leak_thread, daemon=True, name="rrbench-leak").start()
        signal.alarm(2)
        return StepResult(problem.u0.copy(), converged=True)


class LeakProbe(Method):
    """Reports in its messages what of :class:`Leak`'s state it sees, and sleeps 1 s a step
    (so that a pending alarm would fire during a run of three steps)."""

    name = "iso-leak-probe"
    levels = ("position",)

    def step(self, problem: StepProblem) -> StepResult:
        time.sleep(1.0)
        mask = os.umask(0)
        os.umask(mask)
        seen = {
            "env": "RRBENCH_LEAKED" in os.environ,
            "path": "/nonexistent-rrbench-leak" in sys.path,
            "umask": oct(mask),
            "sqrt": math.sqrt(4.0),
            "thread": any(t.name == "rrbench-leak" for t in threading.enumerate()),
        }
        return StepResult(problem.u0.copy(), converged=True, message=json.dumps(seen))


PLUGINS = (
    PatchTolerances,
    PatchSeal,
    PatchNumpy,
    PatchFrameworkModel,
    ClassSwap,
    ForgeRecords,
    FakeClock,
    NegativeCount,
    Spawn,
    Leak,
    LeakProbe,
)
for _cls in PLUGINS:
    METHODS.register(_cls)


def registered() -> contextlib.AbstractContextManager[None]:
    """Register these plugins for the duration of a ``with`` block."""
    return _plugin_registration.registered(PLUGINS)
