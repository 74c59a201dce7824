"""The plugin kit: the conformance checks that define a valid method or manipulator plugin.

The kit is a list of small named checks. :func:`iter_method_checks` and
:func:`iter_manipulator_checks` yield them as :class:`Check` objects, each run by
calling it; :func:`parametrize_with_checks` gives each its own pytest id, so that one
failure hides none of the others::

    from bench.testing import parametrize_with_checks

    @parametrize_with_checks(MyModel, amplitude=0.3, rtol=1e-7)
    def test_kit(check):
        check()

:func:`check_method` and :func:`check_manipulator` run every check in a loop, for a
plugin's own tests or a quick look, and raise one ``AssertionError`` that lists all the
failures::

    from bench.testing import check_method
    check_method(MyMethod)

Each failure reads ``<plugin>: <check>: <detail>``, e.g. ``method 'mine': no mutation:
velocity step 0 changed problem.q in place``. A check that cannot run says why by
raising :class:`CheckSkipped` (a :class:`unittest.SkipTest`, so pytest reports it as a
skip with its reason): a value of a parameter that the plugin refuses (nothing to name),
a distribution of an optional extra that is not installed. :func:`check_method` and
:func:`check_manipulator` return the skipped checks with their reasons.

Method checks (:func:`iter_method_checks`):

- ``declaration``: a :class:`~bench.method.Method` subclass with a valid name, ``levels``
  a non-empty subset of :data:`~bench.core.LEVELS`, ``parameters`` with identifier
  keys and defaults of the supported types, ``references`` naming registered objectives
  at declared levels, and a ``step``;
- ``identity`` and ``identity[key]``: the parametrized name of the default and of a
  changed value of each parameter round-trips through a registry (``name[key=value]`` ->
  the same parameters and the same name);
- ``step[level]``: at each declared level, along a short piece of ``thesis-trajectory-1``
  on ``thesis-planar-4dof`` (or a short line on the given model; a method that refuses
  the thesis model in ``setup`` with a ``ConfigError``, for lack of a criterion it needs,
  say, is run on the first registered model it accepts), every step returns a
  :class:`~bench.method.StepResult` (a typed record: a finite solution of shape (n,),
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

Manipulator checks (:func:`iter_manipulator_checks`; the options of
:class:`ManipulatorOptions` choose the configurations and the tolerances):

- ``declaration``, ``identity`` and ``identity[key]``, as for methods;
- ``joints``: unique names, one actuator per degree of freedom, limits that agree with
  the joints, an initial configuration of shape (n,), a non-negative degree of
  redundancy; ``limits``: the initial configuration inside the limits;
- ``loop closure``: the initial configuration closes (``assemble`` converges) after a
  small correction;
- ``batches``: every derived function accepts a batch of configurations (and a single
  configuration against a batch of rates) and agrees with its pointwise values;
- ``task jacobian``, ``loop-closure jacobian``, ``gravity`` (G = dU/dq), ``segment
  jacobians``, ``task bias`` and ``loop-closure bias`` ((d/dt J) qd): against central
  finite differences (:func:`central_difference`), off the manifold too;
- ``mass matrix``: symmetric positive definite;
- ``coriolis``: C qd = Mdot qd - 1/2 d(qd^T M qd)/dq (Lagrange's equations), M by
  finite differences;
- ``velocity map``: on closed configurations, W = dq/dq_a has the identity in its active
  rows, g_q W = 0, and equals the motion of the joints when one actuator moves and the
  passive joints re-close the loops (:func:`manifold_difference`);
- ``active task jacobian``: J = f_q W (5.26) against the same motion along the manifold;
- ``static forces``: at rest the actuator forces are the gradient of the potential
  energy along the manifold, tau_a = dU/dq_a (virtual work);
- ``power``: along smooth motions on the loop-closure manifold
  (:func:`manifold_motion`), the actuator power tau_a . qd_a (7.108) equals
  d(KE + PE)/dt (:func:`energy_rate`), which checks M, C, G and W together.
"""

from __future__ import annotations

import dataclasses
import functools
import unittest
from collections.abc import Callable, Iterable, Iterator, Mapping
from typing import Any

import numpy as np

from bench.core import LEVELS, Status
from bench.manipulator import Manipulator
from bench.method import HANDED_ARRAYS, Method, StepResult
from bench.params import canonical_name, parse_name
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

State = tuple[np.ndarray, np.ndarray, np.ndarray]


class CheckSkipped(unittest.SkipTest):
    """A check that cannot run, and why (pytest reports it as a skip with this reason)."""


@dataclasses.dataclass(frozen=True)
class Check:
    """One named conformance check of one plugin: calling it runs the check.

    ``plugin`` is the label of the messages (``manipulator 'planar-nr'``), ``name`` the
    check's (``task jacobian``, ``step[velocity]``); ``id`` is the pytest id.
    """

    plugin: str
    name: str
    run: Callable[[], None] = dataclasses.field(repr=False, compare=False)
    plugin_name: str = ""

    @property
    def id(self) -> str:
        return f"{self.plugin_name or self.plugin}:{self.name.replace(' ', '-')}"

    def __call__(self) -> None:
        self.run()


def _fail(plugin: str, check: str, detail: str) -> None:
    raise AssertionError(f"{plugin}: {check}: {detail}")


def _require(ok: object, plugin: str, check: str, detail: str) -> None:
    if not ok:
        _fail(plugin, check, detail)


def run_checks(checks: Iterable[Check]) -> dict[str, str]:
    """Run every check; one ``AssertionError`` listing all the failures, one a line.

    A check that raises something other than ``AssertionError`` is a failure too, named
    by its exception. Returns the skipped checks, ``{name: reason}``.
    """
    failures: list[str] = []
    skipped: dict[str, str] = {}
    for check in checks:
        try:
            check()
        except CheckSkipped as exc:
            skipped[check.name] = str(exc)
        except AssertionError as exc:
            failures.append(str(exc))
        except Exception as exc:
            failures.append(f"{check.plugin}: {check.name}: raised {type(exc).__name__}: {exc}")
    if failures:
        raise AssertionError("\n".join(failures))
    return skipped


def check_params(checks: Iterable[Check]) -> list[Any]:
    """The checks as ``pytest.param`` objects, one id each (``plugin:check-name``)."""
    import pytest

    return [pytest.param(check, id=check.id) for check in checks]


def parametrize_with_checks(*plugins: type[Plugin] | str, **options: Any) -> Any:
    """A ``pytest.mark.parametrize`` over the checks of ``plugins``, argument ``check``.

    A plugin is a class or the parametrized name of a registered one
    (``"planar-nr[n=7]"``). A :class:`~bench.method.Method` gets
    :func:`iter_method_checks`, a :class:`~bench.manipulator.Manipulator`
    :func:`iter_manipulator_checks`, both with ``options``. Nothing is built or run at
    collection: each check builds what it needs on first use, once per plugin.
    """
    import pytest

    checks: list[Check] = []
    for plugin in plugins:
        params: dict[str, object] = {}
        if isinstance(plugin, str):
            from bench.manipulator import MANIPULATORS
            from bench.method import METHODS

            name = parse_name(plugin)[0]
            registry: Registry[Any] = MANIPULATORS if name in MANIPULATORS else METHODS
            made = registry.create(plugin)
            plugin = type(made)
            params = {k: v for k, v in made.params.items() if v != plugin.parameters[k]}
        if issubclass(plugin, Method):
            if params:
                raise ValueError(f"the method checks run the default configuration: {params}")
            checks += iter_method_checks(plugin, **options)
        else:
            checks += iter_manipulator_checks(plugin, params, **options)  # type: ignore[arg-type]
    return pytest.mark.parametrize("check", check_params(checks))


# -- finite differences ------------------------------------------------------------------------


def central_difference(
    fun: Callable[[np.ndarray], np.ndarray], x: np.ndarray, h: float = 1e-6
) -> np.ndarray:
    """d fun / dx by central differences (error O(h^2)), stacked on a last axis.

    ``x`` may be a batch, shape (..., n); the result has shape ``fun(x).shape + (n,)``.
    """
    x = np.asarray(x, dtype=float)
    cols = []
    for i in range(x.shape[-1]):
        dx = np.zeros(x.shape[-1])
        dx[i] = h
        cols.append((np.asarray(fun(x + dx)) - np.asarray(fun(x - dx))) / (2 * h))
    return np.stack(cols, axis=-1)


def manifold_difference(
    model: Manipulator,
    q: np.ndarray,
    fun: Callable[[np.ndarray], np.ndarray],
    h: float = 1e-6,
) -> np.ndarray:
    """d fun / dq_a along the loop-closure manifold, by central differences.

    Each actuator moves by +-h and the passive joints re-close the loops
    (``assemble(free=passive)``); a serial chain just moves. ``q`` is a batch of closed
    configurations, shape (b, n); the result has shape (b,) + fun(q_i).shape + (n_active,).
    """
    out = []
    for qi in np.atleast_2d(np.asarray(q, dtype=float)):
        cols = []
        for joint in model.active:
            ends = []
            for sign in (1.0, -1.0):
                moved = qi.copy()
                moved[joint] += sign * h
                if model.n_loops:
                    moved = model.assemble(moved, free=model.passive, tol=1e-14).q
                ends.append(np.asarray(fun(moved)))
            cols.append((ends[0] - ends[1]) / (2 * h))
        out.append(np.stack(cols, axis=-1))
    return np.array(out)


def manifold_motion(
    model: Manipulator, base: np.ndarray, amp: np.ndarray, freq: np.ndarray, phase: np.ndarray
) -> Callable[[float], State]:
    """(q, qd, qdd) at time t [s] when the actuators move as base + amp sin(freq t + phase).

    The passive joints close the loops (``assemble``); their rates follow from
    W = dq/dq_a and their accelerations from g_q qdd + gdot_q qd = 0. A serial chain has
    no passive joint, so the motion is the actuators' own. Raises ``AssertionError``
    when the motion leaves the assembly region.
    """
    act, pas = model.active, model.passive

    def state(t: float) -> State:
        q = base.copy()
        q[act] = base[act] + amp * np.sin(freq * t + phase)
        qda = amp * freq * np.cos(freq * t + phase)
        qdda = -amp * freq**2 * np.sin(freq * t + phase)
        if model.n_loops:
            assembly = model.assemble(q, free=pas, tol=1e-13)
            if not assembly.converged:
                raise AssertionError(f"the motion left the assembly region at t = {t:.3g} s")
            q = assembly.q
        qd = model.velocity_map(q) @ qda
        qdd = np.zeros(model.n_joints)
        qdd[act] = qdda
        if model.n_loops:
            gq = model.loop_closure_jacobian(q)
            rhs = -(gq[:, act] @ qdda + model.loop_closure_bias(q, qd))
            qdd[pas] = np.linalg.solve(gq[:, pas], rhs)
        return q, qd, qdd

    return state


def energy_rate(
    model: Manipulator, state: Callable[[float], State], t: float, h: float = 1e-3
) -> float:
    """d(KE + PE)/dt [W] at t along ``state``, by the fourth-order central difference."""

    def energy(s: float) -> float:
        q, qd, _ = state(s)
        return float(model.kinetic_energy(q, qd) + model.potential_energy(q))

    return (-energy(t + 2 * h) + 8 * energy(t + h) - 8 * energy(t - h) + energy(t - 2 * h)) / (
        12 * h
    )


def follow_path(
    model: Manipulator, targets: np.ndarray, q0: np.ndarray | None = None, max_step: float = 0.1
) -> np.ndarray:
    """Configurations along the task points ``targets`` (k, m), by minimum-norm Newton
    continuation (``assemble(target=x)`` from the previous one), shape (k, n).

    Starts at ``q0`` (default: the initial configuration). Raises ``AssertionError`` when
    a point is not reached or a joint jumps by more than ``max_step`` [rad or m].
    """
    q = np.asarray(model.initial_configuration() if q0 is None else q0, dtype=float)
    out = []
    for k, x in enumerate(np.asarray(targets, dtype=float)):
        assembly = model.assemble(q, target=x)
        if not assembly.converged:
            raise AssertionError(f"point {k} not reached (residual {assembly.residual:.3g})")
        jump = float(np.max(np.abs(assembly.q - q)))
        if jump >= max_step:
            raise AssertionError(f"point {k}: a joint jumps by {jump:.3g}")
        q = assembly.q
        out.append(q)
    return np.array(out)


# -- declarations shared by every plugin ------------------------------------------------------


def _label(cls: type, kind: str) -> str:
    name = getattr(cls, "name", None)
    return f"{kind} {name!r}" if isinstance(name, str) else f"{kind} {cls.__qualname__}"


def _needs_requirements(cls: type) -> None:
    """Skip, saying so, a plugin whose ``requirements`` (an optional extra) are missing."""
    from importlib import metadata

    for dist in getattr(cls, "requirements", ()):
        try:
            metadata.distribution(dist)
        except metadata.PackageNotFoundError:
            raise CheckSkipped(f"{cls.name} needs {dist} (an optional extra)") from None


def _check_declaration(cls: type, base: type, label: str) -> None:
    """Name, description and parameters."""
    name = getattr(cls, "name", None)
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


def _changed(default: object, domain: Any = None) -> list[object]:
    """Values of the same type as ``default`` that differ from it, the likeliest first
    (the other declared options of ``domain``; halves and doubles of a number)."""
    others = [v for v in getattr(domain, "values", ()) if v != default]
    if others:
        return others
    if isinstance(default, bool):
        return [not default]
    if isinstance(default, int):
        return [default + 1, default - 1]
    if isinstance(default, float):
        if not np.isfinite(default):
            return [1.0]
        values = [default * 2.0 + 1.0, default / 2.0, default + 0.5, default - 0.5]
        return [v for v in dict.fromkeys(values) if v != default]
    if isinstance(default, str):
        return [default + "x" if default else "x"]
    if isinstance(default, tuple):
        from bench.params import TupleOf, element_default

        shaped = []  # a tuple of the declared element type and length
        if isinstance(domain, TupleOf):
            size = domain.length or domain.multiple_of or 1
            element = element_default(domain, default)
            shaped = [tuple([element if element != "" else "x"] * size)]
        return [v for v in shaped if v != default] + [default[:-1] if default else ("x",)]
    return [1.5]  # None: "optional", a float is accepted


def _registry_of(cls: type[Plugin], label: str) -> Registry[Any]:
    registry: Registry[Any] = Registry("plugin")
    try:
        registry.register(cls)
    except (TypeError, ValueError) as exc:
        _fail(label, "identity", f"the registry refuses it: {exc}")
    return registry


def _check_default_identity(cls: type[Plugin], label: str) -> None:
    _registry_of(cls, label)
    default = cls()
    _require(
        default.identity == cls.name,
        label,
        "identity",
        f"the default configuration is named {default.identity!r}, not {cls.name!r}",
    )


def _check_identity(cls: type[Plugin], label: str, key: str) -> None:
    """``name[key=value]`` with a changed value parses back to the same parameters and name."""
    from bench.errors import ConfigError

    registry = _registry_of(cls, label)
    default = cls.parameters[key]
    candidates = _changed(default, getattr(cls, "domains", {}).get(key))
    refused, reason = [], ""
    for value in candidates:
        try:
            plugin = cls(**{key: value})
            break
        except (ConfigError, ValueError) as exc:
            refused.append(repr(value))
            reason = reason or f"{type(exc).__name__}: {exc}"
            # a refusal that lists the accepted values (ConfigError.accepted) names one to try
            accepted = getattr(exc, "accepted", None) or []
            candidates += [
                v for v in accepted if type(v) is type(default) and v not in (default, *candidates)
            ]
    else:
        raise CheckSkipped(f"{label} refuses {key} = {', '.join(refused)} ({reason})")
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


def _identity_checks(
    cls: type[Plugin], label: str, plugin_name: str, guard: Callable[[], None]
) -> Iterator[Check]:
    def default() -> None:
        guard()
        _check_default_identity(cls, label)

    yield Check(label, "identity", default, plugin_name)
    params = getattr(cls, "parameters", None)
    for key in params if isinstance(params, dict) else ():

        def one(key: str = key) -> None:
            guard()
            _check_identity(cls, label, key)

        yield Check(label, f"identity[{key}]", one, plugin_name)


# -- methods -----------------------------------------------------------------------------------


def _snapshot(problem: Any) -> dict[str, np.ndarray]:
    return {
        k: np.array(getattr(problem, k), copy=True)
        for k in HANDED_ARRAYS
        if getattr(problem, k) is not None
    }


def _result_failure(level: str, k: int, out: object, n: int) -> str | None:
    """What is wrong with the StepResult ``out`` of step ``k`` (None: nothing)."""
    where = f"{level} step {k}"
    if not isinstance(out, StepResult):
        return f"{where} returned {type(out).__name__}, not a StepResult"
    u = np.asarray(out.solution)
    if u.shape != (n,):
        return f"{where}: solution has shape {u.shape}, expected ({n},)"
    if not (np.issubdtype(u.dtype, np.number) and np.all(np.isfinite(u.astype(float)))):
        return f"{where}: the solution is not a finite real vector"
    if not isinstance(out.converged, (bool, np.bool_)):
        return f"{where}: converged is {type(out.converged).__name__}, not a bool"
    for field in ("iterations", "evaluations"):
        value = getattr(out, field)
        if (
            not isinstance(value, (int, np.integer))
            or isinstance(value, (bool, np.bool_))
            or value < 0
        ):
            return f"{where}: {field} = {value!r} is not a non-negative integer"
    if not isinstance(out.message, str):
        return f"{where}: message is not a string"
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
    scenario starts from (:func:`bench.run.scenario.start_state`).

    With ``watch``, every step's result and the problem's arrays are inspected; returns
    the resolution, the step failures and the mutations seen.
    """
    from bench.objectives import OBJECTIVES
    from bench.run.scenario import start_state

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
        from bench.manipulator import MANIPULATORS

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
        from bench.trajectory import TRAJECTORIES

        refused: list[str] = []
        for candidate in self.candidates():
            spec = KIT_TRAJECTORY if candidate.name == KIT_MODEL else KIT_LINE
            start = candidate.task(candidate.initial_configuration())
            trajectory = TRAJECTORIES.create(spec).generate(start)
            res, failures, mutations = _resolve(self.cls, candidate, level, trajectory, True)
            # A ConfigError in setup is the method refusing the model (one without the
            # criterion it needs, say): try the next registered one.
            if self.given_model is None and res.reason.startswith("setup: ConfigError"):
                refused.append(f"{candidate.name} ({res.reason})")
                continue
            self._runs[level] = _Run(res, candidate, trajectory, spec, failures, mutations)
            return self._runs[level]
        _fail(self.label, "step", f"{level} level: every registered model refused: {refused}")
        raise AssertionError  # unreachable: _fail raises


def _method_declaration(cls: type[Method], label: str) -> None:
    from bench.objectives import OBJECTIVES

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


# -- manipulators ------------------------------------------------------------------------------

#: (rtol, atol) of each tolerance-bearing manipulator check: |got - want| <= atol + rtol |want|
#: elementwise. An atol of None is the check's scale-aware default: rtol/10 (1 + max |want|)
#: for finite differences, 1e-12 max(1, max |M|) for the symmetry of M, and for the power
#: rtol (|P| + |dE/dt| + max |G| max |qd|) + 1e-9, which allows for cancellation.
DEFAULT_TOLERANCES: dict[str, tuple[float, float | None]] = {
    "batches": (1e-12, 1e-12),
    "task jacobian": (1e-6, None),
    "loop-closure jacobian": (1e-6, None),
    "gravity": (1e-6, None),
    "segment jacobians": (1e-6, None),
    "task bias": (1e-5, None),
    "loop-closure bias": (1e-5, None),
    "mass matrix": (0.0, None),
    "coriolis": (1e-6, 1e-6),
    "actuator forces": (1e-9, 1e-10),
    "velocity map": (1e-6, 1e-9),
    "active task jacobian": (1e-6, 1e-7),
    "static forces": (1e-6, 1e-6),
    "power": (1e-6, None),
}
#: The tolerances the built-in models' tests hold them to (``tolerances=BUILTIN_TOLERANCES``):
#: an order of magnitude tighter than the defaults, which leave room for a plugin's own
#: hand-written or numerical derivatives.
BUILTIN_TOLERANCES: dict[str, tuple[float, float | None]] = {
    "task jacobian": (1e-7, 1e-8),
    "loop-closure jacobian": (1e-7, 1e-8),
    "segment jacobians": (1e-7, 1e-8),
    "gravity": (1e-7, 1e-7),
    "task bias": (1e-6, 1e-7),
    "loop-closure bias": (1e-6, 1e-7),
    "mass matrix": (0.0, 1e-12),
    "power": (1e-6, 1e-8),
}
#: The checks that the ``rtol`` and ``atol`` options set: first derivatives by differences.
_FIRST_DERIVATIVES = ("task jacobian", "loop-closure jacobian", "gravity", "segment jacobians")


@dataclasses.dataclass(frozen=True)
class ManipulatorOptions:
    """Where and how tightly :func:`iter_manipulator_checks` checks a model.

    Off the manifold (batches, Jacobians, bias terms, mass matrix, Coriolis): ``samples``
    configurations, the closed initial one plus normal offsets of standard deviation
    ``amplitude`` [rad or m]; with ``margin``, uniform inside the limits instead, that far
    from each finite limit. Rates are standard normal.

    On the manifold (velocity map, active task Jacobian, static forces, power):
    ``manifold_samples`` closed configurations, first ``base`` (a closed configuration,
    a batch of them, or a function of the model giving either; default the closed
    initial one), then configurations whose actuators are offset from it by normal
    offsets of ``manifold_amplitude``, the passive joints re-closing the loops. The power
    check moves the first ``motions`` of them sinusoidally, actuator amplitudes uniform
    in ``motion`` [rad or m], and compares at ``times`` instants of each motion.

    ``h`` is the step of the finite differences; ``rtol`` and ``atol`` set the tolerances
    of the first derivatives (task and loop-closure Jacobians, gravity, segment
    Jacobians); ``tolerances`` sets any check's (rtol, atol) by its name (see
    :data:`DEFAULT_TOLERANCES`). ``seed`` seeds the draws.
    """

    amplitude: float = 0.05
    margin: float | None = None
    samples: int = 6
    base: np.ndarray | Callable[[Manipulator], np.ndarray] | None = None
    manifold_amplitude: float = 0.02
    manifold_samples: int = 2
    motion: tuple[float, float] = (0.005, 0.02)
    motions: int = 2
    times: int = 2
    h: float = 1e-6
    rtol: float | None = None
    atol: float | None = None
    tolerances: Mapping[str, tuple[float, float | None]] = dataclasses.field(default_factory=dict)
    seed: int = 0

    def __post_init__(self) -> None:
        unknown = set(self.tolerances) - set(DEFAULT_TOLERANCES)
        if unknown:
            raise ValueError(
                f"no manipulator check named {sorted(unknown)}: {sorted(DEFAULT_TOLERANCES)}"
            )
        if self.samples < 2:
            raise ValueError("samples must be at least 2 (a batch of two)")

    def tolerance(self, check: str) -> tuple[float, float | None]:
        if check in self.tolerances:
            return self.tolerances[check]
        rtol, atol = DEFAULT_TOLERANCES[check]
        if check in _FIRST_DERIVATIVES:
            rtol = self.rtol if self.rtol is not None else rtol
            atol = self.atol if self.atol is not None else atol
        return rtol, atol


class _ModelUnderTest:
    """What the checks of one manipulator share, built on first use: the model, the test
    configurations off and on the manifold."""

    def __init__(
        self, cls: type[Manipulator], params: Mapping[str, object], options: ManipulatorOptions
    ) -> None:
        self.cls, self.params, self.options = cls, dict(params), options
        self.label = _label(cls, "manipulator")
        if self.params:
            self.label = f"manipulator {canonical_name(cls.name, self.params, cls.parameters)!r}"

    @functools.cached_property
    def model(self) -> Manipulator:
        return self.cls(**self.params)

    @functools.cached_property
    def closed(self) -> np.ndarray:
        """The initial configuration with its loops closed (as given, if they do not)."""
        q0 = np.asarray(self.model.initial_configuration(), dtype=float)
        assembly = self.model.assemble(q0)
        return assembly.q if assembly.converged else q0

    @functools.cached_property
    def points(self) -> tuple[np.ndarray, np.ndarray]:
        """(q, qd), each of shape (samples, n): configurations off the manifold, rates."""
        opts, model = self.options, self.model
        rng = np.random.default_rng(opts.seed)
        n = model.n_joints
        q = self.closed + rng.normal(scale=opts.amplitude, size=(opts.samples, n))
        if opts.margin is not None:
            lo, hi = model.lower + opts.margin, model.upper - opts.margin
            finite = np.isfinite(lo) & np.isfinite(hi)
            q[:, finite] = rng.uniform(lo[finite], hi[finite], size=(opts.samples, finite.sum()))
        qd = rng.normal(size=(opts.samples, n))
        return q, qd

    @functools.cached_property
    def states(self) -> np.ndarray:
        """Closed configurations near the base(s), shape (manifold_samples, n)."""
        opts, model = self.options, self.model
        base = opts.base(model) if callable(opts.base) else opts.base
        bases = np.atleast_2d(self.closed if base is None else np.asarray(base, dtype=float))
        rng = np.random.default_rng(opts.seed + 1)
        reach = max(0.5, 5 * opts.manifold_amplitude)
        out: list[np.ndarray] = list(bases[: opts.manifold_samples])
        tries = 0
        while len(out) < opts.manifold_samples and tries < 50 * opts.manifold_samples:
            start = bases[len(out) % len(bases)]
            tries += 1
            q = start.copy()
            q[model.active] += rng.normal(scale=opts.manifold_amplitude, size=len(model.active))
            assembly = model.assemble(q, free=model.passive if model.n_loops else None)
            if assembly.converged and np.max(np.abs(assembly.q - start)) < reach:
                out.append(assembly.q)
        _require(
            len(out) == opts.manifold_samples,
            self.label,
            "manifold",
            f"only {len(out)} of {opts.manifold_samples} closed configurations could be "
            "assembled near the base",
        )
        return np.array(out)

    def close(
        self,
        got: np.ndarray,
        want: np.ndarray,
        check: str,
        what: str,
        by: str = "finite differences ",
    ) -> None:
        """``got`` equals ``want`` within the check's tolerance, or a failure naming ``what``."""
        rtol, atol = self.options.tolerance(check)
        got, want = np.asarray(got, dtype=float), np.asarray(want, dtype=float)
        _require(
            got.shape == want.shape,
            self.label,
            check,
            f"{what}: shape {got.shape}, expected {want.shape}",
        )
        if atol is None:
            atol = rtol * 1e-1 * (1.0 + (float(np.max(np.abs(want))) if want.size else 0.0))
        err = np.abs(got - want)
        bad = ~(err <= atol + rtol * np.abs(want))
        if np.any(bad):
            worst = float(np.max(np.where(np.isfinite(err), err, np.inf)))
            _fail(
                self.label,
                check,
                f"{what} differs from {by}by up to {worst:.3g} (rtol {rtol:g}, atol {atol:.3g})",
            )


def _manipulator_declaration(under: _ModelUnderTest) -> None:
    from bench.model import ManipulatorSpec

    _check_declaration(under.cls, Manipulator, under.label)
    _require(
        isinstance(under.model.spec, ManipulatorSpec),
        under.label,
        "declaration",
        "describe() does not return a ManipulatorSpec",
    )


def _joints(under: _ModelUnderTest) -> None:
    model, label = under.model, under.label
    n, k = model.n_joints, model.n_loops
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
    _require(
        np.shape(model.task(q0)) == (model.task_dim,),
        label,
        "joints",
        "task(q0) is not of shape (m,)",
    )


def _limits(under: _ModelUnderTest) -> None:
    model = under.model
    q0 = np.asarray(model.initial_configuration(), dtype=float)
    outside = [
        model.joint_names[i] for i in np.flatnonzero((q0 < model.lower) | (q0 > model.upper))
    ]
    _require(
        not outside, under.label, "limits", f"initial configuration outside the limits at {outside}"
    )


def _loop_closure(under: _ModelUnderTest) -> None:
    model, label = under.model, under.label
    q0 = np.asarray(model.initial_configuration(), dtype=float)
    assembly = model.assemble(q0)
    _require(
        assembly.converged,
        label,
        "loop closure",
        f"the initial configuration does not close (residual {assembly.residual:.3g})",
    )
    shift = float(np.max(np.abs(assembly.q - q0))) if q0.size else 0.0
    _require(
        shift < 0.05,
        label,
        "loop closure",
        f"closing the initial configuration moves a joint by {shift:.3g}",
    )


_OF_Q = (
    "task",
    "task_jacobian",
    "loop_closure",
    "loop_closure_jacobian",
    "potential_energy",
    "gravity",
    "mass_matrix",
    "body_com",
    "segment_points",
    "velocity_map",
    "active_task_jacobian",
)
_OF_Q_QD = ("task_bias", "loop_closure_bias", "coriolis", "kinetic_energy")
_OF_STATE = ("actuator_forces", "power")


def _batches(under: _ModelUnderTest) -> None:
    """Batches of shape (2, b, n) agree with every pointwise value, and a single q
    broadcasts against a batch of rates."""
    model, label = under.model, under.label
    rtol, atol = under.options.tolerance("batches")
    q, qd = under.points
    half = len(q) // 2
    q, qd = q[: 2 * half].reshape(2, half, -1), qd[: 2 * half].reshape(2, half, -1)
    qdd = qd[::-1].copy()

    def args(fname: str, index: Any) -> tuple[np.ndarray, ...]:
        full = (q[index], qd[index], qdd[index])
        return full[: 1 if fname in _OF_Q else 2 if fname in _OF_Q_QD else 3]

    for fname in _OF_Q + _OF_Q_QD + _OF_STATE:
        fun = getattr(model, fname)
        batch = np.asarray(fun(*args(fname, ...)))
        for i, j in np.ndindex(2, half):
            point = np.asarray(fun(*args(fname, (i, j))))
            _require(
                batch.shape == (2, half) + point.shape,
                label,
                "batches",
                f"{fname} of a (2, {half}, n) batch has shape {batch.shape}",
            )
            _require(
                np.allclose(batch[i, j], point, rtol=rtol, atol=atol),
                label,
                "batches",
                f"{fname} of a batch differs from its pointwise value",
            )
        if fname not in _OF_Q:  # one configuration, a batch of rates
            one = args(fname, (0, 0))[0]
            rates = [a[0] for a in args(fname, ...)[1:]]
            mixed = np.asarray(fun(one, *rates))
            pointwise = np.asarray(fun(one, *(r[-1] for r in rates)))
            _require(
                mixed.shape == (half,) + pointwise.shape
                and np.allclose(mixed[-1], pointwise, rtol=rtol, atol=atol),
                label,
                "batches",
                f"{fname} of one configuration and a batch of rates does not broadcast",
            )


def _first_derivative(name: str, method: str, of: str) -> Callable[[_ModelUnderTest], None]:
    def check(under: _ModelUnderTest) -> None:
        model, h = under.model, under.options.h
        q, _ = under.points
        fun = getattr(model, of)
        if of == "potential_energy":
            want = central_difference(lambda x: fun(x)[..., None], q, h)[..., 0, :]
        else:
            want = central_difference(fun, q, h)
        under.close(getattr(model, method)(q), want, name, method)

    return check


def _bias(name: str, jac: str, bias: str) -> Callable[[_ModelUnderTest], None]:
    def check(under: _ModelUnderTest) -> None:
        model, h = under.model, under.options.h
        q, qd = under.points
        fun = getattr(model, jac)
        jdot = (fun(q + h * qd) - fun(q - h * qd)) / (2 * h)
        want = np.einsum("...ij,...j->...i", jdot, qd)
        under.close(getattr(model, bias)(q, qd), want, name, bias)

    return check


def _mass_matrix(under: _ModelUnderTest) -> None:
    label = under.label
    q, _ = under.points
    mm = under.model.mass_matrix(q)
    rtol, atol = under.options.tolerance("mass matrix")
    if atol is None:
        atol = 1e-12 * max(float(np.max(np.abs(mm))), 1.0)
    _require(
        np.allclose(mm, np.swapaxes(mm, -1, -2), rtol=rtol, atol=atol),
        label,
        "mass matrix",
        "M(q) is not symmetric",
    )
    smallest = float(np.min(np.linalg.eigvalsh(mm)))
    _require(smallest > 0, label, "mass matrix", f"M(q) is not positive definite ({smallest:.3g})")


def _coriolis(under: _ModelUnderTest) -> None:
    """C qd = Mdot qd - 1/2 d(qd^T M qd)/dq, both from central differences of M."""
    model, h = under.model, under.options.h
    q, qd = under.points
    mdot = (model.mass_matrix(q + h * qd) - model.mass_matrix(q - h * qd)) / (2 * h)
    dm = central_difference(model.mass_matrix, q, h)  # (..., n, n, n): dM_ij / dq_k
    want = np.einsum("...ij,...j->...i", mdot, qd) - 0.5 * np.einsum(
        "...i,...ijk,...j->...k", qd, dm, qd
    )
    under.close(model.coriolis(q, qd), want, "coriolis", "coriolis (C qd)")


def _actuator_forces(under: _ModelUnderTest) -> None:
    """tau_a = W^T (M qdd + C qd + G) (inverse dynamics), however a model computes it."""
    model = under.model
    q, qd = under.points
    qdd = qd[::-1].copy()
    generalized = (
        np.einsum("...ij,...j->...i", model.mass_matrix(q), qdd)
        + model.coriolis(q, qd)
        + model.gravity(q)
    )
    want = np.einsum("...ji,...j->...i", model.velocity_map(q), generalized)
    tau = model.actuator_forces(q, qd, qdd)
    under.close(tau, want, "actuator forces", "tau_a", "W^T (M qdd + C + G) ")


def _velocity_map(under: _ModelUnderTest) -> None:
    model, label = under.model, under.label
    q = under.states
    w = model.velocity_map(q)
    na = len(model.active)
    _require(
        w.shape == (len(q), model.n_joints, na),
        label,
        "velocity map",
        f"W of a batch of {len(q)} has shape {w.shape}, expected {(len(q), model.n_joints, na)}",
    )
    _require(
        np.array_equal(w[:, model.active, :], np.broadcast_to(np.eye(na), (len(q), na, na))),
        label,
        "velocity map",
        "the active rows of W are not the identity",
    )
    _, atol = under.options.tolerance("velocity map")
    residual = model.loop_closure_jacobian(q) @ w
    worst = float(np.max(np.abs(residual))) if residual.size else 0.0
    _require(
        worst <= (atol or 0.0),
        label,
        "velocity map",
        f"g_q W = {worst:.3g}, not 0 (atol {atol:g})",
    )
    fd = manifold_difference(model, q, lambda x: x, under.options.h)
    under.close(w, fd, "velocity map", "W", by="manifold differences ")


def _active_task_jacobian(under: _ModelUnderTest) -> None:
    model, q = under.model, under.states
    fd = manifold_difference(model, q, model.task, under.options.h)
    under.close(
        model.active_task_jacobian(q),
        fd,
        "active task jacobian",
        "J = f_q W",
        by="manifold differences ",
    )


def _static_forces(under: _ModelUnderTest) -> None:
    model, q = under.model, under.states
    zero = np.zeros_like(q)
    fd = manifold_difference(model, q, model.potential_energy, under.options.h)
    tau = model.actuator_forces(q, zero, zero)
    under.close(tau, fd, "static forces", "tau_a at rest", "dU/dq_a along the manifold ")


def _power(under: _ModelUnderTest) -> None:
    """tau_a . qd_a (7.108) = d(KE + PE)/dt along motions on the manifold (frictionless)."""
    model, label, opts = under.model, under.label, under.options
    rtol, atol = opts.tolerance("power")
    rng = np.random.default_rng(opts.seed + 2)
    na = len(model.active)
    for base in under.states[: opts.motions]:
        amp = rng.uniform(*opts.motion, size=na)
        freq = rng.uniform(0.5, 1.5, size=na)
        phase = rng.uniform(0, 2 * np.pi, size=na)
        state = manifold_motion(model, base, amp, freq, phase)
        for t in rng.uniform(0, 5, size=opts.times):
            try:
                q, qd, qdd = state(t)
                rate = energy_rate(model, state, t)
            except AssertionError as exc:
                _fail(label, "power", str(exc))
            power = float(model.power(q, qd, qdd))
            if atol is None:
                scale = (
                    abs(power)
                    + abs(rate)
                    + float(np.max(np.abs(model.gravity(q)))) * float(np.max(np.abs(qd)))
                )
                allowed = rtol * scale + 1e-9
            else:
                allowed = atol + rtol * abs(rate)
            _require(
                abs(power - rate) <= allowed,
                label,
                "power",
                f"actuator power {power:.9g} W but d(KE+PE)/dt = {rate:.9g} W",
            )


#: The manipulator checks after the identity ones, in order: (name, check).
_MANIPULATOR_CHECKS: tuple[tuple[str, Callable[[_ModelUnderTest], None]], ...] = (
    ("joints", _joints),
    ("limits", _limits),
    ("loop closure", _loop_closure),
    ("batches", _batches),
    ("task jacobian", _first_derivative("task jacobian", "task_jacobian", "task")),
    (
        "loop-closure jacobian",
        _first_derivative("loop-closure jacobian", "loop_closure_jacobian", "loop_closure"),
    ),
    ("gravity", _first_derivative("gravity", "gravity", "potential_energy")),
    (
        "segment jacobians",
        _first_derivative("segment jacobians", "segment_jacobians", "segment_points"),
    ),
    ("task bias", _bias("task bias", "task_jacobian", "task_bias")),
    (
        "loop-closure bias",
        _bias("loop-closure bias", "loop_closure_jacobian", "loop_closure_bias"),
    ),
    ("mass matrix", _mass_matrix),
    ("coriolis", _coriolis),
    ("actuator forces", _actuator_forces),
    ("velocity map", _velocity_map),
    ("active task jacobian", _active_task_jacobian),
    ("static forces", _static_forces),
    ("power", _power),
)


def iter_manipulator_checks(
    cls: type[Manipulator], params: Mapping[str, object] | None = None, **options: Any
) -> Iterator[Check]:
    """The named checks of the manipulator ``cls`` (see the module docstring), in order.

    ``params`` configure the model checked (``cls(**params)``; the declaration and
    identity checks, which are the class's, come with the default configuration only).
    ``options`` are the fields of :class:`ManipulatorOptions` (configurations and
    tolerances); an unknown one is a ``TypeError`` at once. The checks share one model
    instance and its test configurations, built by the first check that runs.
    """
    opts = ManipulatorOptions(**options)
    under = _ModelUnderTest(cls, params or {}, opts)
    label = under.label
    plugin_name = label.split(" ", 1)[1].strip("'")

    def guard() -> None:
        _needs_requirements(cls)

    def declaration() -> None:
        guard()
        _manipulator_declaration(under)

    if not params:
        yield Check(label, "declaration", declaration, plugin_name)
        yield from _identity_checks(cls, label, plugin_name, guard)
    for name, fun in _MANIPULATOR_CHECKS:

        def run(fun: Callable[[_ModelUnderTest], None] = fun) -> None:
            guard()
            fun(under)

        yield Check(label, name, run, plugin_name)


def check_manipulator(
    cls: type[Manipulator], params: Mapping[str, object] | None = None, **options: Any
) -> dict[str, str]:
    """Run every manipulator check (see :func:`iter_manipulator_checks`, whose arguments it
    takes); one AssertionError lists all the failures. Returns the skipped checks."""
    return run_checks(iter_manipulator_checks(cls, params, **options))


__all__ = [
    "BUILTIN_TOLERANCES",
    "DEFAULT_TOLERANCES",
    "KIT_OBJECTIVES",
    "KIT_TRAJECTORY",
    "Check",
    "CheckSkipped",
    "ManipulatorOptions",
    "central_difference",
    "check_manipulator",
    "check_method",
    "check_params",
    "energy_rate",
    "follow_path",
    "iter_manipulator_checks",
    "iter_method_checks",
    "manifold_difference",
    "manifold_motion",
    "parametrize_with_checks",
    "run_checks",
]
