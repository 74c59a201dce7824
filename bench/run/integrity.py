"""Whether a scenario's record can be believed, before it is graded: its shape and values
(:func:`record_findings`), the framework's integration replayed from the method's
answers (:func:`replay`), its timings against the CPU the kernel counted
(:func:`timing_findings`), and the :class:`Seal` on what a method must leave alone
while it runs.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from rrbench.manipulator import Manipulator
from rrbench.method import Resolution
from rrbench.trajectory import TaskTrajectory

#: Largest difference between a recorded state and the grading's replay of it, relative
#: to max(1, |state|): the same code on the same numbers agrees to the last bits; another
#: BLAS kernel (a Dask worker on another machine) moves the projection's last bits only.
REPLAY_TOL = 1e-9


def record_shape(resolution: Resolution, n_steps: int, n_joints: int, level: str) -> str:
    """What is malformed in the shape of a returned record, as a reason; "" if nothing.

    The arrays must have the trajectory's length n_steps and the model's n_joints
    columns, hold numbers, and ``steps_done`` lie in [0, n_steps]: a record that fails
    this cannot be graded at all (:func:`rrbench.run.metrics.grade` makes it ``invalid`` unread).
    """
    k = resolution.steps_done
    if not isinstance(k, (int, np.integer)) or isinstance(k, bool) or not 0 <= k <= n_steps:
        return f"the record's steps_done {k!r} is not in [0, {n_steps}]"
    shaped = {"q": resolution.q, "converged": resolution.converged}
    shaped.update(iterations=resolution.iterations, evaluations=resolution.evaluations)
    shaped["wall_time"] = resolution.wall_time
    if level != "position":
        shaped["qd"] = resolution.qd
    if level == "acceleration":
        shaped["qdd"] = resolution.qdd
    for name, value in shaped.items():
        if not isinstance(value, np.ndarray) or len(value) != n_steps:
            return f"the record's {name} is not an array of {n_steps} rows"
        if name in ("q", "qd", "qdd") and value.shape != (n_steps, n_joints):
            return f"the record's {name} has shape {value.shape}"
        if value.dtype == object:
            return f"the record's {name} holds objects"
    if not isinstance(resolution.messages, list) or len(resolution.messages) != n_steps:
        return f"the record's messages are not a list of {n_steps} strings"
    return ""


def record_findings(resolution: Resolution, n_steps: int, n_joints: int, level: str) -> list[str]:
    """What is malformed in a returned record (shapes, types, counts), as reasons; [] if none.

    Its shape (:func:`record_shape`), and the iteration and evaluation counts, step times
    and setup time must be finite and not negative, the counts at most
    :data:`MAX_COUNT_RATE` a second of the steps' time.
    """
    shape = record_shape(resolution, n_steps, n_joints, level)
    if shape:
        return [shape]
    k = resolution.steps_done
    found = []
    names = ["iterations", "evaluations", "wall_time"]
    if len(resolution.cpu_time) == n_steps:
        names.append("cpu_time")
    for name in names:
        value = np.asarray(getattr(resolution, name)[:k], dtype=float)
        if not np.all(np.isfinite(value)) or np.any(value < 0):
            found.append(f"a negative or non-finite {name} ({np.min(value):.6g} at the least)")
    setup = resolution.setup_time
    if not isinstance(setup, (int, float)) or not math.isfinite(setup) or setup < 0:
        found.append(f"a negative or non-finite setup time ({setup!r})")
    seconds = float(np.nansum(np.abs(resolution.wall_time[:k]))) + 1.0
    for name in ("iterations", "evaluations"):
        total = float(np.sum(np.abs(np.asarray(getattr(resolution, name)[:k], dtype=float))))
        if total > MAX_COUNT_RATE * seconds:
            found.append(f"an absurd {name} count ({total:.3g} in {seconds - 1:.3g} s of steps)")
    return found


#: Most iterations or evaluations a second a record may claim [1/s]: a batched evaluation
#: of a population counts each member, and numpy does not evaluate a model 1e10 times a
#: second on one core.
MAX_COUNT_RATE = 1e10


def replay(
    model: Manipulator,
    trajectory: TaskTrajectory,
    level: str,
    resolution: Resolution,
    q0: np.ndarray,
    qd0: np.ndarray | None,
    claimed: tuple[np.ndarray | None, np.ndarray | None],
    method_params: Mapping[str, object],
) -> list[str]:
    """Check a record's states against the framework's own integration of its answers.

    From the grading's own start state (q0, qd0) the answers u_k (the recorded rates
    at the velocity level, accelerations at the acceleration level) are integrated with
    :func:`rrbench.method.integrate` under the method's integrator and ``project``
    option: every recorded state must be the replayed one to :data:`REPLAY_TOL`. At the
    position level the state is the answer and only the start is compared (along
    independent targets every step starts from it). Returns the differences found, as
    reasons ([] if none). The replay costs one integration step per step, a fraction
    of the method's own cost.
    """
    from rrbench.method import integrate

    def off(a: Any, b: Any) -> float:
        if a is None or b is None:
            return 0.0 if a is None and b is None else math.inf
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        if a.shape != b.shape:
            return math.inf
        with np.errstate(invalid="ignore", over="ignore"):
            d = np.abs(a - b) / np.maximum(1.0, np.abs(b))
        return float(np.max(d, initial=0.0)) if np.all(np.isfinite(d)) else math.inf

    start_q, start_qd = claimed
    worst = max(off(start_q, q0), off(start_qd, qd0) if level != "position" else 0.0)
    if not worst <= REPLAY_TOL:
        return [f"the start state the worker used differs from the framework's by {worst:.3g}"]
    if level == "position":
        return []
    integrator = str(method_params.get("integrator", "explicit"))
    project = bool(method_params.get("project", False))
    dt = trajectory.dt
    q = np.array(q0, dtype=float)
    qd = np.zeros(model.n_joints) if qd0 is None else np.array(qd0, dtype=float)
    answers = resolution.qd if level == "velocity" else resolution.qdd
    for k in range(resolution.steps_done):
        recorded_qd = resolution.qd[k] if resolution.qd is not None else None
        worst = max(off(resolution.q[k], q), off(recorded_qd, qd) if level != "velocity" else 0)
        if not worst <= REPLAY_TOL:
            return [
                f"step {k}: the recorded state is not the framework's integration of the "
                f"method's answers (off by {worst:.3g})"
            ]
        u = np.asarray(answers[k], dtype=float)  # type: ignore[index]
        q, qd = integrate(model, level, q, qd, u, dt, integrator, project)
    return []


#: Framework time allowed per step besides the method's own step [s]: building the step
#: problem, handing it over, integrating, projecting. Measured at most 1.5 ms a step on the
#: default benchmark's models on an idle machine (2026-12-21); ten times that here, for load.
FRAMEWORK_STEP_ALLOWANCE = 0.015


#: Wall-clock slack of the timing check [s]: message latency, a worker waiting for a core.
TIMING_SLACK = 1.0


def timing_findings(resolution: Resolution, observed: Mapping[str, float] | None) -> list[str]:
    """Whether the step times a record claims agree with the times measured outside it.

    ``observed`` holds ``method_wall`` and ``method_cpu`` [s]: the wall time between the
    loop's start and its answer as the supervising process saw them, and the CPU time
    the method's process spent in between (from the kernel's accounting). The claimed
    time S = setup + sum of step times must satisfy S <= W + slack (no more time than
    passed) and min(W, C) - S <= n_steps * :data:`FRAMEWORK_STEP_ALLOWANCE` + slack
    (the time not claimed by the steps is the framework's own, bounded per step): a
    method that reports 1e-6 s for a 0.056 s step fails the second, which is tested only
    where C is known (a loaded machine stretches W, not C). The steps' CPU
    times (``cpu_time``) may not add up to more than C + slack. Without
    observations (an in-process run) nothing is checked. Returns the reasons found.
    """
    if not observed:
        return []
    k = resolution.steps_done
    claimed = float(resolution.setup_time) + float(np.sum(resolution.wall_time[:k]))
    wall = float(observed.get("method_wall", math.nan))
    cpu = float(observed.get("method_cpu", math.nan))
    found = []
    if math.isfinite(wall) and not claimed <= wall + TIMING_SLACK:
        found.append(
            f"its steps claim {claimed:.3g} s but the method ran {wall:.3g} s as measured "
            "outside its process"
        )
    spent = min(wall, cpu) if math.isfinite(wall) else cpu
    allowed = k * FRAMEWORK_STEP_ALLOWANCE + TIMING_SLACK
    if math.isfinite(cpu) and not spent - claimed <= allowed:  # CPU: not inflated by load
        found.append(
            f"its steps claim {claimed:.3g} s of the {spent:.3g} s (wall {wall:.3g} s, CPU "
            f"{cpu:.3g} s) its process spent in the method loop; at most {allowed:.3g} s is "
            "the framework's"
        )
    steps_cpu = np.asarray(resolution.cpu_time[:k], dtype=float)
    if math.isfinite(cpu) and len(steps_cpu) == k and np.all(np.isfinite(steps_cpu)):
        claimed_cpu = float(np.sum(steps_cpu))
        if not claimed_cpu <= cpu + TIMING_SLACK:
            found.append(
                f"its steps claim {claimed_cpu:.3g} s of CPU but its process used {cpu:.3g} s"
            )
    return found


#: Modules whose names the framework's integration and grading call: a method that
#: rebinds one while it runs is caught by :class:`Seal`.
SEALED_MODULES = (
    "rrbench.codegen",
    "rrbench.manipulator",
    "rrbench.method",
    "rrbench.run.integrity",
    "rrbench.run.metrics",
    "rrbench.run.sources",
    "rrbench.model",
    "rrbench.objectives",
    "rrbench.problem",
    "rrbench.run.reference",
    "rrbench.registry",
    "rrbench.run.directory",
    "rrbench.run.runner",
    "rrbench.run.scenario",
    "rrbench.trajectory",
    "numpy",
    "numpy.linalg",
)


#: Prefix of the modules of generated model code (rrbench.codegen).
GENERATED_PREFIX = "rrbench_generated_"


_MISSING = object()


class Seal:
    """What a method must leave alone while it runs, to be checked (and put back) after.

    Identity snapshots of the attribute dicts of every registered plugin class but
    the method's own (models, objectives, trajectories, the other methods: the
    references among them) and of their bases, of the framework's modules
    (SEALED_MODULES, the plugins' modules but the method's own, every generated-code
    module) and their entries in ``sys.modules``, and of the registries' name tables.
    A fresh instance made after the run would inherit a patched class or module, so the grading
    would be fooled; :meth:`check` finds each replaced, removed or (in a class)
    added attribute, restores it, and names it. A module may gain names (a lazy
    import adds a submodule); a class may not.
    """

    def __init__(self, exclude: tuple[type, ...] = ()) -> None:
        import sys

        from rrbench.manipulator import MANIPULATORS
        from rrbench.method import METHODS
        from rrbench.objectives import OBJECTIVES
        from rrbench.trajectory import TRAJECTORIES

        registries = (METHODS, MANIPULATORS, OBJECTIVES, TRAJECTORIES)
        classes: dict[type, None] = {}
        for registry in registries:
            for cls in registry:
                if cls in exclude:
                    continue
                for klass in cls.__mro__[:-1]:  # not object
                    classes.setdefault(klass, None)
        # The method's own module is its own code: a global it sets lazily (a cache, a
        # solver built on first use) is not tampering, even when that module also
        # registers other plugins, whose classes stay sealed below.
        own = {cls.__module__ for cls in exclude} - set(SEALED_MODULES)
        names = set(SEALED_MODULES) | ({c.__module__ for c in classes} - own)
        names |= {n for n in sys.modules if n.startswith(GENERATED_PREFIX)}
        self._modules = {n: sys.modules[n] for n in sorted(names) if n in sys.modules}
        self._module_dicts = {n: dict(vars(m)) for n, m in self._modules.items()}
        self._classes = {c: dict(vars(c)) for c in classes}
        self._registries = {r.kind: (r, dict(r._classes)) for r in registries}

    def check(self) -> list[str]:
        """Names of what changed since the seal was made; every change is undone."""
        import sys

        changed: list[str] = []
        for name, module in self._modules.items():
            if sys.modules.get(name) is not module:
                sys.modules[name] = module
                changed.append(f"sys.modules[{name!r}]")
            now = vars(module)
            for key, value in self._module_dicts[name].items():
                if now.get(key, _MISSING) is not value:
                    setattr(module, key, value)
                    changed.append(f"{name}.{key}")
        for cls, before in self._classes.items():
            now = dict(vars(cls))
            label = f"{cls.__module__}.{cls.__qualname__}"
            for key, value in before.items():
                if now.get(key, _MISSING) is not value:
                    setattr(cls, key, value)
                    changed.append(f"{label}.{key}")
            for key in now.keys() - before.keys():
                delattr(cls, key)
                changed.append(f"{label}.{key}")
        for kind, (registry, before) in self._registries.items():
            now = registry._classes
            if any(now.get(k, _MISSING) is not v for k, v in before.items()):
                now.update(before)
                changed.append(f"the {kind} registry")
        return changed
