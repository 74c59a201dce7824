"""The conformance checks of a method plugin.

Method checks (:func:`iter_method_checks`):

- ``declaration``: a :class:`~rrbench.method.Method` subclass with a valid name, ``levels``
  a non-empty subset of :data:`~rrbench.core.LEVELS`, ``parameters`` with identifier
  keys and defaults of the supported types, ``references`` naming registered objectives
  at declared levels, and a ``step``;
- ``identity`` and ``identity[key]``: the parametrized name of the default and of a
  changed value of each parameter round-trips through a registry (``name[key=value]`` ->
  the same parameters and the same name);
- ``step[level]``: at each declared level, along a short piece of ``thesis-trajectory-1``
  on ``thesis-planar-4dof`` (or a short line on the given model; a method that refuses
  the thesis model in ``setup``, with :class:`~rrbench.errors.Refused` or with a
  ``ConfigError`` for lack of a criterion it needs, say, is run on the first registered
  model it accepts), every step returns a
  :class:`~rrbench.method.StepResult` (a typed record: a finite solution of shape (n,),
  ``converged`` a bool, counts non-negative integers, ``message`` a string), and the
  scenario ends ``ok`` or ``unconverged`` (or ``diverged``, when the integrated state
  leaves the manifold);
- ``no mutation[level]``: ``step`` writes into none of the problem's arrays (the kit
  hands it writeable copies, where a scenario hands read-only ones, so that the check
  can name the array), and neither ``setup`` nor ``step`` changes the model's limits,
  replaces an attribute of the model or objective instance it was handed (say
  ``model.loop_closure``) or of their classes, or writes into the trajectory;
- ``determinism[level]``: two runs under the same seed give identical states and counts
  (a method that declares ``deterministic = False``, e.g. one under a wall-clock budget:
  the same statuses).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from rrbench.core import LEVELS, Status
from rrbench.manipulator import Manipulator
from rrbench.method import HANDED_ARRAYS, Method
from rrbench.testing.checks import Check, _fail, _require, run_checks
from rrbench.testing.declarations import (
    _check_declaration,
    _identity_checks,
    _label,
    _needs_requirements,
)

#: The trajectory of the method checks on the thesis model: the first 0.01 rad of the
#: arc of thesis-trajectory-1, rest to rest, in five steps of the thesis's 0.025 s.
KIT_TRAJECTORY = "thesis-trajectory-1[sweep=-0.01,duration=0.1,steps=5]"
#: On another model: a 7 mm line from its initial task point, in five steps of 0.025 s.
KIT_LINE = "line[dx=0.005,dy=0.005,duration=0.1,steps=5]"
#: The objective of each level in the method checks (the thesis's, chapter 7).
KIT_OBJECTIVES = {"position": "potential", "velocity": "kinetic", "acceleration": "power"}
KIT_MODEL = "thesis-planar-4dof"


def _snapshot(problem: Any) -> dict[str, np.ndarray]:
    return {
        k: np.array(getattr(problem, k), copy=True)
        for k in HANDED_ARRAYS
        if getattr(problem, k) is not None
    }


def _result_failure(level: str, k: int, out: object, n: int) -> str | None:
    """What is wrong with the StepResult ``out`` of step ``k`` (None: nothing): the
    framework's own rules (:func:`rrbench.method.check_result`, which the run applies to
    every step), and, for the kit, a finite solution."""
    from rrbench.method import check_result

    where = f"{level} step {k}"
    checked = check_result(out, n)
    if isinstance(checked, str):
        return f"{where}: {checked}"
    if not np.all(np.isfinite(checked[0])):
        return f"{where}: the solution is not a finite real vector"
    return None


@dataclasses.dataclass
class _Run:
    """One kit run of a method at a level: its resolution and what the checks saw."""

    resolution: Any
    model: Manipulator
    trajectory: Any
    spec: str
    step_failures: list[str]
    mutations: list[str]


def _resolve(
    cls: type[Method], model: Manipulator, level: str, trajectory: Any, watch: bool
) -> tuple[Any, list[str], list[str]]:
    """A fresh instance of ``cls`` along ``trajectory`` under seed 0, from the state a
    scenario starts from (:func:`rrbench.run.scenario.start_state`).

    With ``watch``, every step's result and the problem's arrays are inspected; returns
    the resolution, the step failures and the mutations seen.
    """
    from rrbench.objectives import OBJECTIVES
    from rrbench.run.scenario import start_state

    method = cls()
    step_failures: list[str] = []
    mutations: list[str] = []
    if watch:
        inner = method.step

        def step(handed: Any) -> object:
            # writeable copies of the read-only arrays a scenario hands over, so that a
            # write is seen here and named rather than refused by numpy
            problem = dataclasses.replace(
                handed, **{k: np.array(v) for k, v in _snapshot(handed).items()}
            )
            before = _snapshot(problem)
            limits = (model.lower.copy(), model.upper.copy())
            out = inner(problem)
            handed.evaluations = problem.evaluations
            handed.gradient_evaluations = problem.gradient_evaluations
            failure = _result_failure(level, problem.step, out, model.n_joints)
            if failure:
                step_failures.append(failure)
            for key, value in before.items():
                if not np.array_equal(getattr(problem, key), value, equal_nan=True):
                    mutations.append(f"{level} step {problem.step} changed problem.{key} in place")
            if not (
                np.array_equal(model.lower, limits[0]) and np.array_equal(model.upper, limits[1])
            ):
                mutations.append(f"{level} step {problem.step} changed the model's joint limits")
            return out

        method.step = step  # type: ignore[method-assign]
    objective = OBJECTIVES.create(KIT_OBJECTIVES[level])
    q0, qd0 = start_state(model, level, trajectory)
    sealed = _seal(model, objective, trajectory)
    try:
        res = method.resolve(model, trajectory, level, objective, q0, qd0, seed=0)
    finally:
        changed = _unseal(sealed)
    if changed:
        mutations.append(f"{level} level: setup or step changed {', '.join(changed)}")
    return res, step_failures, mutations


def _seal(model: Manipulator, objective: Any, trajectory: Any) -> list[tuple[str, Any, dict]]:
    """What a method must leave alone: its model's, objective's and their classes' attributes.

    Shallow copies of the attribute dicts (compared by identity) and copies of the
    trajectory's arrays (compared by value).
    """
    sealed: list[tuple[str, Any, dict]] = [
        ("model", model, dict(vars(model))),
        ("objective", objective, dict(vars(objective))),
    ]
    for label, obj in (("model", model), ("objective", objective)):
        for klass in type(obj).__mro__[:-1]:  # not object
            sealed.append((f"{label} class {klass.__name__}", klass, dict(vars(klass))))
    arrays = {k: np.array(v) for k, v in vars(trajectory).items() if isinstance(v, np.ndarray)}
    sealed.append(("trajectory", trajectory, arrays))
    return sealed


def _unseal(sealed: list[tuple[str, Any, dict]]) -> list[str]:
    """What changed since :func:`_seal` (restoring the replaced attributes), as names."""
    changed = []
    for label, obj, before in sealed:
        now = vars(obj)
        if label == "trajectory":
            changed += [
                f"trajectory.{k}"
                for k, v in before.items()
                if not np.array_equal(now.get(k), v, equal_nan=True)
            ]
            continue
        # an instance may fill its functools.cached_property caches; nothing else is added
        cached = {
            k
            for klass in (type(obj).__mro__ if label in ("model", "objective") else ())
            for k, v in vars(klass).items()
            if isinstance(v, functools.cached_property)
        }
        added = [k for k in now if k not in before and k not in cached]
        replaced = [k for k, v in before.items() if now.get(k, _MISSING) is not v]
        for key in replaced:
            setattr(obj, key, before[key])
        for key in added:
            delattr(obj, key)
        changed += [f"{label}.{k}" for k in replaced + added]
    return changed


_MISSING = object()


class _MethodUnderTest:
    """What the checks of one method share: its label and its kit runs, made on first use."""

    def __init__(self, cls: type[Method], model: Manipulator | None) -> None:
        self.cls, self.given_model = cls, model
        self.label = _label(cls, "method")
        self._runs: dict[str, _Run] = {}

    def candidates(self) -> Iterator[Manipulator]:
        from rrbench.manipulator import MANIPULATORS

        if self.given_model is not None:
            yield self.given_model
            return
        yield MANIPULATORS.create(KIT_MODEL)
        for name in MANIPULATORS.names():
            if name != KIT_MODEL:
                yield MANIPULATORS.create(name)

    def run(self, level: str) -> _Run:
        """The watched run at ``level``, on the first model the method accepts."""
        if level in self._runs:
            return self._runs[level]
        from rrbench.trajectory import TRAJECTORIES

        refused: list[str] = []
        for candidate in self.candidates():
            spec = KIT_TRAJECTORY if candidate.name == KIT_MODEL else KIT_LINE
            start = candidate.task(candidate.initial_configuration())
            trajectory = TRAJECTORIES.create(spec).generate(start)
            res, failures, mutations = _resolve(self.cls, candidate, level, trajectory, True)
            # A Refused in setup is the method refusing the model (a serial-URDF solver
            # given a closed chain), a ConfigError one of its keys on it (a criterion the
            # model lacks): try the next registered one.
            refusals = ("setup: Refused", "setup: ConfigError")
            if self.given_model is None and res.reason.startswith(refusals):
                refused.append(f"{candidate.name} ({res.reason})")
                continue
            self._runs[level] = _Run(res, candidate, trajectory, spec, failures, mutations)
            return self._runs[level]
        _fail(self.label, "step", f"{level} level: every registered model refused: {refused}")
        raise AssertionError  # unreachable: _fail raises


def _method_declaration(cls: type[Method], label: str) -> None:
    from rrbench.objectives import OBJECTIVES

    _check_declaration(cls, Method, label)
    levels = getattr(cls, "levels", None)
    _require(isinstance(levels, tuple) and levels, label, "declaration", "`levels` is not a tuple")
    _require(
        set(levels) <= set(LEVELS) and len(set(levels)) == len(levels),
        label,
        "declaration",
        f"levels {levels} are not distinct members of {LEVELS}",
    )
    _require(cls.step is not Method.step, label, "declaration", "no `step` method")
    references = getattr(cls, "references", {})
    _require(isinstance(references, dict), label, "declaration", "`references` is not a dict")
    for ref_level, names in references.items():
        _require(
            ref_level in levels,
            label,
            "declaration",
            f"a reference at the {ref_level} level, which it does not support",
        )
        for objective in names:
            _require(
                objective in OBJECTIVES and ref_level in OBJECTIVES.get(objective).levels,
                label,
                "declaration",
                f"reference objective {objective!r} is not an objective of the {ref_level} level",
            )


def _method_step(under: _MethodUnderTest, level: str) -> None:
    label = under.label
    _require(
        level in getattr(under.cls, "levels", ()),
        label,
        "step",
        f"it does not support the {level} level",
    )
    run = under.run(level)
    if run.step_failures:
        more = len(run.step_failures) - 1
        _fail(label, "step", run.step_failures[0] + (f" (and {more} more)" if more else ""))
    first, trajectory = run.resolution, run.trajectory
    # Diverged is a result here, not a defect: every answer was a finite vector of the
    # right shape (checked above), and open-loop integration may still leave the
    # manifold (the thesis's power objective is linear in the accelerations).
    _require(
        first.status in (Status.OK, Status.UNCONVERGED, Status.DIVERGED),
        label,
        "step",
        f"{level} level along {run.spec}: status {first.status} ({first.reason})",
    )
    _require(
        first.steps_done == trajectory.n_steps or first.status == Status.DIVERGED,
        label,
        "step",
        f"{level} level: {first.steps_done} of {trajectory.n_steps} steps done",
    )


def _method_no_mutation(under: _MethodUnderTest, level: str) -> None:
    mutations = under.run(level).mutations
    _require(not mutations, under.label, "no mutation", "; ".join(mutations[:3]))


def _method_determinism(under: _MethodUnderTest, level: str) -> None:
    label, cls = under.label, under.cls
    run = under.run(level)
    first = run.resolution
    second, _, _ = _resolve(cls, run.model, level, run.trajectory, False)
    if not getattr(cls, "deterministic", True):
        _require(
            (second.status, second.steps_done) == (first.status, first.steps_done),
            label,
            "determinism",
            f"{level} level: a declared non-deterministic method ended {first.status} after "
            f"{first.steps_done} steps, then {second.status} after {second.steps_done}",
        )
        return
    for field in ("q", "qd", "qdd", "converged", "iterations", "evaluations"):
        a, b = getattr(first, field), getattr(second, field)
        same = (a is None and b is None) or (
            a is not None and b is not None and np.array_equal(a, b, equal_nan=True)
        )
        _require(
            same, label, "determinism", f"{level} level: two runs under seed 0 differ in {field}"
        )


def iter_method_checks(
    cls: type[Method], model: Manipulator | None = None, level: str | None = None
) -> Iterator[Check]:
    """The named checks of the method ``cls`` (see the module docstring), in order.

    ``model`` (default: ``thesis-planar-4dof``, or the first registered model the method
    accepts) and ``level`` (default: every declared level) narrow the step checks. The
    step, no-mutation and determinism checks of a level share one watched run.
    """
    label = _label(cls, "method")
    plugin_name = str(getattr(cls, "name", cls.__qualname__))
    under = _MethodUnderTest(cls, model)

    def guard() -> None:
        _needs_requirements(cls)

    def declaration() -> None:
        guard()
        _method_declaration(cls, label)

    yield Check(label, "declaration", declaration, plugin_name)
    yield from _identity_checks(cls, label, plugin_name, guard)
    declared = getattr(cls, "levels", ())
    if level is not None:
        levels = [level]
    else:
        levels = [lv for lv in declared if lv in LEVELS] if isinstance(declared, tuple) else []
    for lv in levels:
        for name, fun in (
            ("step", _method_step),
            ("no mutation", _method_no_mutation),
            ("determinism", _method_determinism),
        ):

            def run(fun: Callable = fun, lv: str = lv) -> None:
                guard()
                fun(under, lv)

            yield Check(label, f"{name}[{lv}]", run, plugin_name)


def check_method(
    cls: type[Method], model: Manipulator | None = None, level: str | None = None
) -> dict[str, str]:
    """Run every method check (see :func:`iter_method_checks`); one AssertionError lists
    all the failures. Returns the skipped checks with their reasons."""
    return run_checks(iter_method_checks(cls, model=model, level=level))
