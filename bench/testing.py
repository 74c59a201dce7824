"""The plugin kit: the conformance checks that define a valid method or manipulator plugin.

:func:`check_method` and :func:`check_manipulator` run the checks every
built-in plugin passes (a test parametrizes them over the registries) and any
third-party plugin can call from its own tests::

    from bench.testing import check_method
    check_method(MyMethod)

A failed check raises ``AssertionError`` whose message starts with the plugin's
name and the check's name, e.g. ``method 'mine': no mutation: step 0 changed
problem.q in place``.

Method checks:

- declaration: a :class:`~bench.method.Method` subclass with a valid name,
  ``levels`` a non-empty subset of :data:`~bench.core.LEVELS`,
  ``parameters`` with identifier keys and defaults of the supported types,
  ``references`` naming registered objectives at declared levels, and a ``step``;
- identity: the parametrized name of the default and of a changed value of each
  parameter round-trips through a registry (``name[key=value]`` -> the same
  parameters and the same name);
- step: at each declared level, along a short piece of ``thesis-trajectory-1``
  on ``thesis-planar-4dof`` (or a short line on the given model; a method that
  refuses the thesis model in ``setup`` with a ``ConfigError``, for lack of a
  criterion it needs, say, is run on the first registered model it accepts), every step
  returns a :class:`~bench.method.StepResult` (a typed record: a finite
  solution of shape (n,), ``converged`` a bool, counts non-negative integers,
  ``message`` a string), and the scenario ends ``ok`` or ``unconverged`` (or
  ``diverged``, when the integrated state leaves the manifold);
- no mutation: ``step`` writes into none of the problem's arrays (the kit hands it
  writeable copies, where a scenario hands read-only ones, so that the check can
  name the array), and neither ``setup`` nor ``step`` changes the model's limits,
  replaces an attribute of the model or objective instance it was handed (say
  ``model.loop_closure``) or of their classes, or writes into the trajectory;
- determinism: two runs under the same seed give identical states and counts (a method that
  declares `deterministic = False`, e.g. one under a wall-clock budget: the same statuses).

Manipulator checks:

- declaration and identity, as for methods;
- joints: unique names, one actuator per degree of freedom, limits that agree
  with the joints, an initial configuration of shape (n,) inside them, a
  non-negative degree of redundancy;
- loop closure: the initial configuration closes (``assemble`` converges) after
  a small correction;
- batches: every derived function accepts a batch of configurations and agrees
  with its pointwise values;
- Jacobians: task and loop-closure Jacobians, gravity G = dU/dq, the bias terms
  (d/dt J) qd and the segment Jacobians against central finite differences;
- mass matrix: symmetric positive definite;
- power: along a smooth motion on the loop-closure manifold, the actuator power
  tau_a . qd_a (7.108) equals d(KE + PE)/dt (a fourth-order difference in time),
  which checks M, C, G and the velocity map W together.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from bench.core import LEVELS, Status
from bench.manipulator import Manipulator
from bench.method import HANDED_ARRAYS, Method, StepResult
from bench.params import parse_name
from bench.registry import Plugin, Registry

#: The trajectory of the method checks on the thesis model: the first 0.01 rad of the
#: arc of thesis-trajectory-1, rest to rest, in five steps of the thesis's 0.025 s.
KIT_TRAJECTORY = "thesis-trajectory-1[sweep=-0.01,duration=0.1,steps=5]"
#: On another model: a 7 mm line from its initial task point, in five steps of 0.025 s.
KIT_LINE = "line[dx=0.005,dy=0.005,duration=0.1,steps=5]"
#: The objective of each level in the method checks (the thesis's, chapter 7).
KIT_OBJECTIVES = {"position": "potential", "velocity": "kinetic", "acceleration": "power"}
KIT_MODEL = "thesis-planar-4dof"

_SUPPORTED_DEFAULTS = (bool, int, float, str, tuple, type(None))


def _fail(plugin: str, check: str, detail: str) -> None:
    raise AssertionError(f"{plugin}: {check}: {detail}")


class _StepCheckFailed(BaseException):
    """Carries a failed check out of the method loop, which turns exceptions into statuses."""


def _require(ok: object, plugin: str, check: str, detail: str) -> None:
    if not ok:
        _fail(plugin, check, detail)


# -- declarations shared by every plugin ------------------------------------------------------


def _check_declaration(cls: type, base: type, kind: str) -> str:
    """Name, description and parameters; returns the label used in messages."""
    name = getattr(cls, "name", None)
    label = f"{kind} {name!r}" if isinstance(name, str) else f"{kind} {cls.__qualname__}"
    _require(
        isinstance(cls, type) and issubclass(cls, base),
        label,
        "declaration",
        f"not a subclass of {base.__name__}",
    )
    _require(isinstance(name, str) and name, label, "declaration", "no string `name`")
    try:
        ok = parse_name(name) == (name, {})
    except Exception:
        ok = False
    _require(ok, label, "declaration", f"{name!r} is not a valid plugin name")
    _require(
        isinstance(getattr(cls, "description", ""), str),
        label,
        "declaration",
        "`description` is not a string",
    )
    params = getattr(cls, "parameters", None)
    _require(isinstance(params, dict), label, "declaration", "`parameters` is not a dict")
    for key, default in params.items():
        _require(
            isinstance(key, str) and key.isidentifier(),
            label,
            "declaration",
            f"parameter name {key!r} is not an identifier",
        )
        _require(
            isinstance(default, _SUPPORTED_DEFAULTS),
            label,
            "declaration",
            f"parameter {key}={default!r}: the default must be a bool, int, float, str, tuple "
            "or None",
        )
        if isinstance(default, tuple):
            _require(
                all(isinstance(e, _SUPPORTED_DEFAULTS[:4]) for e in default),
                label,
                "declaration",
                f"parameter {key}={default!r}: tuple elements must be bool, int, float or str",
            )
    return label


def _changed(default: object) -> object:
    """A value of the same type as ``default`` that differs from it."""
    if isinstance(default, bool):
        return not default
    if isinstance(default, int):
        return default + 1
    if isinstance(default, float):
        return default * 2.0 + 1.0 if np.isfinite(default) else 1.0
    if isinstance(default, str):
        return default + "x" if default else "x"
    if isinstance(default, tuple):
        return default[:-1] if default else ("x",)
    return 1.5  # None: "optional", a float is accepted


def _check_identity(cls: type[Plugin], label: str) -> None:
    """Parametrized names round-trip through a registry: name[key=value] -> same params."""
    registry: Registry[Any] = Registry("plugin")
    try:
        registry.register(cls)
    except (TypeError, ValueError) as exc:
        _fail(label, "declaration", f"the registry refuses it: {exc}")
    default = cls()
    _require(
        default.identity == cls.name,
        label,
        "identity",
        f"the default configuration is named {default.identity!r}, not {cls.name!r}",
    )
    from bench.errors import ConfigError

    for key, value in cls.parameters.items():
        try:
            plugin = cls(**{key: _changed(value)})
        except (ConfigError, ValueError):
            continue  # a value the plugin validates and refuses: nothing to name
        name = plugin.identity
        try:
            again = registry.create(name)
        except Exception as exc:
            _fail(label, "identity", f"{name!r} does not parse back: {type(exc).__name__}: {exc}")
        _require(
            again.params == plugin.params,
            label,
            "identity",
            f"{name!r} gives the parameters {again.params}, not {plugin.params}",
        )
        _require(
            again.identity == name,
            label,
            "identity",
            f"{name!r} is named {again.identity!r} once parsed",
        )


# -- methods -----------------------------------------------------------------------------------


def _snapshot(problem: Any) -> dict[str, np.ndarray]:
    return {
        k: np.array(getattr(problem, k), copy=True)
        for k in HANDED_ARRAYS
        if getattr(problem, k) is not None
    }


def _check_result(label: str, level: str, k: int, out: object, n: int) -> None:
    where = f"{level} step {k}"
    _require(
        isinstance(out, StepResult),
        label,
        "step",
        f"{where} returned {type(out).__name__}, not a StepResult",
    )
    assert isinstance(out, StepResult)
    u = np.asarray(out.solution)
    _require(
        u.shape == (n,), label, "step", f"{where}: solution has shape {u.shape}, expected ({n},)"
    )
    _require(
        np.issubdtype(u.dtype, np.number) and np.all(np.isfinite(u.astype(float))),
        label,
        "step",
        f"{where}: the solution is not a finite real vector",
    )
    _require(
        isinstance(out.converged, (bool, np.bool_)),
        label,
        "step",
        f"{where}: converged is {type(out.converged).__name__}, not a bool",
    )
    for field in ("iterations", "evaluations"):
        value = getattr(out, field)
        _require(
            isinstance(value, (int, np.integer))
            and not isinstance(value, (bool, np.bool_))
            and value >= 0,
            label,
            "step",
            f"{where}: {field} = {value!r} is not a non-negative integer",
        )
    _require(isinstance(out.message, str), label, "step", f"{where}: message is not a string")


def _resolve(
    cls: type[Method],
    model: Manipulator,
    level: str,
    trajectory: Any,
    inspect_step: Callable[[Any, object], None] | None = None,
) -> Any:
    """A fresh instance of ``cls`` along ``trajectory`` under seed 0 (step wrapped if asked),
    from the state a scenario starts from (:func:`bench.run.scenario.start_state`)."""
    from bench.objectives import OBJECTIVES
    from bench.run.scenario import start_state

    method = cls()
    if inspect_step is not None:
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
            try:
                inspect_step(problem, out)
                for key, value in before.items():
                    _require(
                        np.array_equal(getattr(problem, key), value, equal_nan=True),
                        f"method {cls.name!r}",
                        "no mutation",
                        f"{level} step {problem.step} changed problem.{key} in place",
                    )
                _require(
                    np.array_equal(model.lower, limits[0])
                    and np.array_equal(model.upper, limits[1]),
                    f"method {cls.name!r}",
                    "no mutation",
                    f"{level} step {problem.step} changed the model's joint limits",
                )
            except AssertionError as exc:
                raise _StepCheckFailed(str(exc)) from None
            return out

        method.step = step  # type: ignore[method-assign]
    objective = OBJECTIVES.create(KIT_OBJECTIVES[level])
    q0, qd0 = start_state(model, level, trajectory)
    sealed = _seal(model, objective, trajectory)
    try:
        res = method.resolve(model, trajectory, level, objective, q0, qd0, seed=0)
    except _StepCheckFailed as exc:
        raise AssertionError(str(exc)) from None
    finally:
        changed = _unseal(sealed)
    _require(
        not changed,
        f"method {cls.name!r}",
        "no mutation",
        f"{level} level: setup or step changed {', '.join(changed)}",
    )
    return res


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
        # an instance may cache new attributes (functools.cached_property); a class may not
        added = [] if label in ("model", "objective") else [k for k in now if k not in before]
        replaced = [k for k, v in before.items() if now.get(k, _MISSING) is not v]
        for key in replaced:
            setattr(obj, key, before[key])
        for key in added:
            delattr(obj, key)
        changed += [f"{label}.{k}" for k in replaced + added]
    return changed


_MISSING = object()


def check_method(
    cls: type[Method], model: Manipulator | None = None, level: str | None = None
) -> None:
    """Run the method conformance checks (see the module docstring); AssertionError on failure.

    ``model`` (default: ``thesis-planar-4dof``) and ``level`` (default: every declared
    level) narrow the step checks.
    """
    from bench.manipulator import MANIPULATORS
    from bench.objectives import OBJECTIVES
    from bench.trajectory import TRAJECTORIES

    label = _check_declaration(cls, Method, "method")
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
    _check_identity(cls, label)

    if level is not None:
        _require(level in levels, label, "step", f"it does not support the {level} level")

    def candidates() -> Iterator[Manipulator]:
        if model is not None:
            yield model
            return
        yield MANIPULATORS.create(KIT_MODEL)
        for name in MANIPULATORS.names():
            if name != KIT_MODEL:
                yield MANIPULATORS.create(name)

    for lv in (level,) if level is not None else levels:
        refused: list[str] = []
        for candidate in candidates():
            spec = KIT_TRAJECTORY if candidate.name == KIT_MODEL else KIT_LINE
            start = candidate.task(candidate.initial_configuration())
            trajectory = TRAJECTORIES.create(spec).generate(start)

            def inspect_step(
                problem: Any, out: object, lv: str = lv, n: int = candidate.n_joints
            ) -> None:
                _check_result(label, lv, problem.step, out, n)

            first = _resolve(cls, candidate, lv, trajectory, inspect_step)
            # A ConfigError in setup is the method refusing the model (one without the
            # criterion it needs, say): try the next registered one.
            if model is None and first.reason.startswith("setup: ConfigError"):
                refused.append(f"{candidate.name} ({first.reason})")
                continue
            break
        else:
            _fail(label, "step", f"{lv} level: every registered model refused: {refused}")
        model_used = candidate
        # Diverged is a result here, not a defect: every answer was a finite vector of the
        # right shape (checked above), and open-loop integration may still leave the
        # manifold (the thesis's power objective is linear in the accelerations).
        _require(
            first.status in (Status.OK, Status.UNCONVERGED, Status.DIVERGED),
            label,
            "step",
            f"{lv} level along {spec}: status {first.status} ({first.reason})",
        )
        _require(
            first.steps_done == trajectory.n_steps or first.status == Status.DIVERGED,
            label,
            "step",
            f"{lv} level: {first.steps_done} of {trajectory.n_steps} steps done",
        )
        second = _resolve(cls, model_used, lv, trajectory)
        if not getattr(cls, "deterministic", True):
            _require(
                (second.status, second.steps_done) == (first.status, first.steps_done),
                label,
                "determinism",
                f"{lv} level: a declared non-deterministic method ended {first.status} after "
                f"{first.steps_done} steps, then {second.status} after {second.steps_done}",
            )
            continue
        for field in ("q", "qd", "qdd", "converged", "iterations", "evaluations"):
            a, b = getattr(first, field), getattr(second, field)
            same = (a is None and b is None) or (
                a is not None and b is not None and np.array_equal(a, b, equal_nan=True)
            )
            _require(
                same,
                label,
                "determinism",
                f"{lv} level: two runs under seed 0 differ in {field}",
            )


# -- manipulators ------------------------------------------------------------------------------


def _central(fun: Callable[[np.ndarray], np.ndarray], q: np.ndarray, h: float) -> np.ndarray:
    """d fun / dq by central differences, stacked on a last axis: shape fun(q).shape + (n,)."""
    cols = []
    for i in range(q.shape[-1]):
        dq = np.zeros(q.shape[-1])
        dq[i] = h
        cols.append((fun(q + dq) - fun(q - dq)) / (2 * h))
    return np.stack(cols, axis=-1)


def _close(
    got: np.ndarray, want: np.ndarray, label: str, check: str, what: str, rtol: float = 1e-6
) -> None:
    got, want = np.asarray(got, dtype=float), np.asarray(want, dtype=float)
    _require(
        got.shape == want.shape, label, check, f"{what}: shape {got.shape}, expected {want.shape}"
    )
    scale = 1.0 + float(np.max(np.abs(want))) if want.size else 1.0
    err = np.abs(got - want)
    bad = ~(err <= rtol * np.abs(want) + rtol * 1e-1 * scale)
    if np.any(bad):
        worst = float(np.max(np.where(np.isfinite(err), err, np.inf)))
        _fail(label, check, f"{what} differs from finite differences by up to {worst:.3g}")


def _closed_states(
    model: Manipulator, q_closed: np.ndarray, rng: np.random.Generator, count: int
) -> np.ndarray:
    """Closed configurations near ``q_closed``: random actuator offsets, passive joints solved."""
    out, tries = [], 0
    while len(out) < count and tries < 50 * count:
        tries += 1
        q = q_closed.copy()
        q[model.active] += rng.normal(scale=0.02, size=len(model.active))
        assembly = model.assemble(q, free=model.passive if model.n_loops else None)
        if assembly.converged and np.max(np.abs(assembly.q - q_closed)) < 0.5:
            out.append(assembly.q)
    return np.array(out)


def check_manipulator(cls: type[Manipulator]) -> None:
    """Run the manipulator conformance checks (see the module docstring); AssertionError."""
    from bench.model import ManipulatorSpec

    label = _check_declaration(cls, Manipulator, "manipulator")
    _check_identity(cls, label)
    model = cls()
    spec = model.spec
    _require(
        isinstance(spec, ManipulatorSpec),
        label,
        "declaration",
        "describe() does not return a ManipulatorSpec",
    )
    n, m, k = model.n_joints, model.task_dim, model.n_loops

    # joints and limits
    names = model.joint_names
    _require(n >= 1 and len(set(names)) == n, label, "joints", f"joint names {names}")
    _require(
        len(model.active) == n - k,
        label,
        "joints",
        f"{len(model.active)} actuators for mobility {n - k}",
    )
    _require(model.redundancy >= 0, label, "joints", f"degree of redundancy {model.redundancy}")
    _require(
        np.array_equal(model.lower, [j.lower for j in model.joints])
        and np.array_equal(model.upper, [j.upper for j in model.joints])
        and np.all(model.lower < model.upper),
        label,
        "joints",
        "the limits disagree with the joints",
    )
    q0 = np.asarray(model.initial_configuration(), dtype=float)
    _require(q0.shape == (n,), label, "joints", f"initial configuration of shape {q0.shape}")
    _require(np.all(np.isfinite(q0)), label, "joints", "initial configuration not finite")
    outside = [names[i] for i in np.flatnonzero((q0 < model.lower) | (q0 > model.upper))]
    _require(not outside, label, "limits", f"initial configuration outside the limits at {outside}")
    _require(model.task(q0).shape == (m,), label, "joints", "task(q0) is not of shape (m,)")

    # loop closure at the initial configuration
    assembly = model.assemble(q0)
    _require(
        assembly.converged,
        label,
        "loop closure",
        f"the initial configuration does not close (residual {assembly.residual:.3g})",
    )
    shift = float(np.max(np.abs(assembly.q - q0))) if n else 0.0
    _require(
        shift < 0.05,
        label,
        "loop closure",
        f"closing the initial configuration moves a joint by {shift:.3g}",
    )
    q_closed = assembly.q

    # batches agree with points
    rng = np.random.default_rng(0)
    q = q_closed + rng.normal(scale=0.05, size=(2, 3, n))
    qd = rng.normal(size=(2, 3, n))
    for fname in (
        "task",
        "task_jacobian",
        "loop_closure",
        "loop_closure_jacobian",
        "potential_energy",
        "gravity",
        "mass_matrix",
        "body_com",
        "segment_points",
    ):
        fun = getattr(model, fname)
        batch, point = np.asarray(fun(q)), np.asarray(fun(q[1, 2]))
        _require(
            batch.shape == (2, 3) + point.shape,
            label,
            "batches",
            f"{fname} of a (2, 3, n) batch has shape {batch.shape}",
        )
        _require(
            np.allclose(batch[1, 2], point, rtol=1e-12, atol=1e-12),
            label,
            "batches",
            f"{fname} of a batch differs from its pointwise value",
        )
    for fname in ("task_bias", "loop_closure_bias", "coriolis"):
        fun = getattr(model, fname)
        batch, point = np.asarray(fun(q, qd)), np.asarray(fun(q[1, 2], qd[1, 2]))
        _require(
            batch.shape == (2, 3) + point.shape
            and np.allclose(batch[1, 2], point, rtol=1e-12, atol=1e-12),
            label,
            "batches",
            f"{fname} of a batch differs from its pointwise value",
        )

    # Jacobians against finite differences (off the manifold too)
    q, qd = q.reshape(-1, n), qd.reshape(-1, n)
    h = 1e-6
    _close(model.task_jacobian(q), _central(model.task, q, h), label, "jacobians", "task_jacobian")
    if k:
        _close(
            model.loop_closure_jacobian(q),
            _central(model.loop_closure, q, h),
            label,
            "jacobians",
            "loop_closure_jacobian",
        )
    grad = _central(lambda x: model.potential_energy(x)[..., None], q, h)[..., 0, :]
    _close(model.gravity(q), grad, label, "jacobians", "gravity (dU/dq)")
    for jac, bias, what in (
        (model.task_jacobian, model.task_bias, "task_bias"),
        (model.loop_closure_jacobian, model.loop_closure_bias, "loop_closure_bias"),
    ):
        if what == "loop_closure_bias" and not k:
            continue
        jdot = (jac(q + h * qd) - jac(q - h * qd)) / (2 * h)
        _close(
            bias(q, qd),
            np.einsum("...ij,...j->...i", jdot, qd),
            label,
            "jacobians",
            what,
            rtol=1e-5,
        )
    if model.segment_names:
        _close(
            model.segment_jacobians(q),
            _central(model.segment_points, q, h),
            label,
            "jacobians",
            "segment_jacobians",
        )

    # mass matrix
    mm = model.mass_matrix(q)
    scale = float(np.max(np.abs(mm)))
    _require(
        np.allclose(mm, np.swapaxes(mm, -1, -2), rtol=0, atol=1e-12 * max(scale, 1.0)),
        label,
        "mass matrix",
        "M(q) is not symmetric",
    )
    smallest = float(np.min(np.linalg.eigvalsh(mm)))
    _require(smallest > 0, label, "mass matrix", f"M(q) is not positive definite ({smallest:.3g})")

    # power = d(KE + PE)/dt along a smooth motion on the manifold
    _check_power(model, label, q_closed, rng)


def _check_power(
    model: Manipulator, label: str, q_closed: np.ndarray, rng: np.random.Generator
) -> None:
    """tau_a . qd_a (7.108) = d(KE + PE)/dt at random closed states (frictionless)."""
    n, act, pas = model.n_joints, model.active, model.passive
    bases = _closed_states(model, q_closed, rng, 2)
    _require(
        len(bases) == 2,
        label,
        "power",
        "no closed configuration could be assembled near the initial one",
    )
    for base in bases:
        amp = rng.uniform(0.005, 0.02, size=len(act))
        freq = rng.uniform(0.5, 1.5, size=len(act))
        phase = rng.uniform(0, 2 * np.pi, size=len(act))

        def state(
            t: float,
            base: np.ndarray = base,
            amp: np.ndarray = amp,
            freq: np.ndarray = freq,
            phase: np.ndarray = phase,
        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            q = base.copy()
            q[act] = base[act] + amp * np.sin(freq * t + phase)
            qda = amp * freq * np.cos(freq * t + phase)
            qdda = -amp * freq**2 * np.sin(freq * t + phase)
            if model.n_loops:
                assembly = model.assemble(q, free=pas, tol=1e-13)
                _require(assembly.converged, label, "power", "the motion left the assembly region")
                q = assembly.q
            qd = model.velocity_map(q) @ qda
            qdd = np.zeros(n)
            qdd[act] = qdda
            if model.n_loops:
                gq = model.loop_closure_jacobian(q)
                rhs = -(gq[:, act] @ qdda + model.loop_closure_bias(q, qd))
                qdd[pas] = np.linalg.solve(gq[:, pas], rhs)
            return q, qd, qdd

        def energy(t: float, state: Callable = state) -> float:
            q, qd, _ = state(t)
            return float(model.kinetic_energy(q, qd) + model.potential_energy(q))

        dt = 1e-3
        for t in rng.uniform(0, 5, size=2):
            q, qd, qdd = state(t)
            power = float(model.power(q, qd, qdd))
            rate = (
                -energy(t + 2 * dt) + 8 * energy(t + dt) - 8 * energy(t - dt) + energy(t - 2 * dt)
            ) / (12 * dt)
            gq = model.loop_closure_jacobian(q) if model.n_loops else np.zeros((0, n))
            w = model.velocity_map(q)
            _require(
                np.allclose(gq @ w, 0.0, atol=1e-9),
                label,
                "power",
                "the velocity map W does not satisfy g_q W = 0",
            )
            scale = (
                abs(power)
                + abs(rate)
                + float(np.max(np.abs(model.gravity(q)))) * float(np.max(np.abs(qd)))
            )
            _require(
                abs(power - rate) <= 1e-6 * scale + 1e-9,
                label,
                "power",
                f"actuator power {power:.9g} W but d(KE+PE)/dt = {rate:.9g} W",
            )


__all__ = ["check_manipulator", "check_method", "KIT_TRAJECTORY", "KIT_OBJECTIVES"]
