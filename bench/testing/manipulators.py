"""The conformance checks of a manipulator plugin.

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
  d(KE + PE)/dt (:func:`energy_rate`), which checks M, C, G and W together;
- ``chart enclosures`` (a model with a symbolic chart, ``chart_expressions``): the
  symbolic chart agrees with ``chart`` at random points, and the interval enclosures
  compiled from it (rrbench.chart.Enclosure, for every position-level objective with a
  closed form) contain the objective, the bounded joints and their chart derivatives
  (central differences) at random points of random chart boxes: the bounds that
  ``reference-certified`` proves its lower bound with are never exceeded.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Iterator, Mapping
from typing import Any

import numpy as np

from rrbench.lie import joint_difference
from rrbench.manipulator import Manipulator
from rrbench.params import canonical_name
from rrbench.testing.checks import Check, CheckSkipped, _fail, _require, run_checks
from rrbench.testing.declarations import (
    _check_declaration,
    _check_derived,
    _identity_checks,
    _label,
    _needs_requirements,
)
from rrbench.testing.differences import (
    central_difference,
    energy_rate,
    manifold_difference,
    manifold_motion,
)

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
    "chart enclosures": (1e-12, 1e-9),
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
    from rrbench.model import ManipulatorSpec

    _check_declaration(under.cls, Manipulator, under.label)
    _require(
        isinstance(under.model.spec, ManipulatorSpec),
        under.label,
        "declaration",
        "describe() does not return a ManipulatorSpec",
    )
    _check_derived(under.cls, under.model.spec, under.label)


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
def _chart_enclosures(under: _ModelUnderTest) -> None:
    import sympy as sp

    from rrbench.chart import enclosure_of
    from rrbench.objectives import OBJECTIVES

    model, label = under.model, under.label
    if not model.chart_names:
        raise CheckSkipped("the model has no chart")
    r = len(model.chart_names)
    target_symbols = sp.symbols(f"_x0:{model.task_dim}", real=True)
    coord_symbols = sp.symbols(f"_c0:{r}", real=True)
    try:
        exprs = model.chart_expressions(target_symbols, coord_symbols)
    except NotImplementedError:
        raise CheckSkipped("the model gives no symbolic chart") from None
    rtol, atol = under.options.tolerance("chart enclosures")
    rng = np.random.default_rng(under.options.seed)
    target = model.task(under.closed)
    bounds = np.asarray(model.chart_bounds, dtype=float)
    coords = bounds[:, 0] + rng.random((16, r)) * (bounds[:, 1] - bounds[:, 0])
    expected = model.chart(target, coords)
    chart = sp.lambdify([*target_symbols, *coord_symbols], list(exprs), "numpy")
    got = np.stack([np.broadcast_to(v, len(coords)) for v in chart(*target, *coords.T)], -1)
    diff = joint_difference(got, expected, model.revolute)
    _require(
        np.all(np.abs(diff) <= 1e-9 * (1 + np.abs(expected))),
        label,
        "chart enclosures",
        f"chart_expressions differ from chart by {float(np.max(np.abs(diff))):.3g}",
    )
    names = [n for n in OBJECTIVES.names() if "position" in OBJECTIVES.get(n).levels]
    objectives = [OBJECTIVES.create(n) for n in names]
    objectives = [o for o in objectives if o.expression(model, "position") is not None]
    if not objectives:
        raise CheckSkipped("no position-level objective has a closed form")
    boxes, points, h = 12, 24, 1e-6
    centre = bounds[:, 0] + rng.random((boxes, r)) * (bounds[:, 1] - bounds[:, 0])
    half = 10.0 ** rng.uniform(-4, -0.5, size=(boxes, r))
    lo, hi = centre - half, centre + half
    inside = lo[:, None, :] + rng.random((boxes, points, r)) * (hi - lo)[:, None, :]
    steps = h * np.eye(r)
    for objective in objectives:
        enc = enclosure_of(model, objective)
        out = enc(target, lo, hi)

        def values(c: np.ndarray, objective: Any = objective) -> np.ndarray:
            q = model.chart(target, c)
            return np.asarray(objective.value(model, "position", q, None, q), dtype=float)

        def joints(c: np.ndarray, enc: Any = enc) -> np.ndarray:
            return model.chart(target, c)[..., enc.limited]

        def central(fun: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
            return np.stack([(fun(inside + e) - fun(inside - e)) / (2 * h) for e in steps], -1)

        samples = {
            "f": values(inside),
            "q": joints(inside),
            "df": central(values),
            "dq": central(joints),
        }
        for key, sample in samples.items():
            enclosed = out[key][:, :, None]  # (2, boxes, 1, ...) against (boxes, points, ...)
            slack = rtol * np.abs(sample) + atol
            if key in ("df", "dq"):  # central differences: truncation h^2 and rounding / h
                slack = 1e-5 * (1 + np.abs(sample))
            outside = (sample < enclosed[0] - slack) | (sample > enclosed[1] + slack)
            _require(
                not outside.any(),
                label,
                "chart enclosures",
                f"{objective.identity}: {int(outside.sum())} sampled values of {key} lie "
                "outside their interval enclosure",
            )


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
    ("chart enclosures", _chart_enclosures),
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
