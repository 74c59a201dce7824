"""Grids and boxes over a model's chart of its self-motion manifold at one task point.

A model with a closed-form chart (``Manipulator.chart_names``, ``chart(target, coords)``,
``chart_bounds``) maps chart coordinates c (r of them, the degree of redundancy) to
configurations q = chart(x_d, c) exactly on the manifold f(q) = x_d, g(q) = 0. An axis
whose bounds span 2 pi is periodic (an angle); the others are intervals. This module is
the one home of what position-level methods and references do with a chart: the axes of
a regular grid (:func:`chart_axes`), a grid of objective values masked by the joint
limits with its local minima (:class:`ChartGrid`), the embedding of configurations in
which nearest grid points are found (:func:`embed`), and interval enclosures of an
objective and of the bounded joints over boxes of chart coordinates (:class:`Enclosure`,
compiled from the model's symbolic chart and the objective's closed form).
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from rrbench.interval import compile_intervals, finite_or_whole, interval, point
from rrbench.manipulator import Manipulator
from rrbench.objectives import Objective
from rrbench.problem import StepProblem
from rrbench.registry import source_hash


def periodic_axes(model: Manipulator) -> list[bool]:
    """For each chart axis, whether it is periodic (its bounds span 2 pi [rad])."""
    return [
        math.isclose(hi - lo, 2 * math.pi, rel_tol=1e-12)
        for lo, hi in np.asarray(model.chart_bounds, dtype=float)
    ]


def chart_axes(model: Manipulator, points: int) -> tuple[list[np.ndarray], list[bool]]:
    """The ``points`` grid coordinates of every chart axis, and which axes are periodic.

    A periodic axis excludes its end point (it is the start point); an interval axis
    includes both ends. Units: the chart's (rad for angles).
    """
    axes = []
    periodic = periodic_axes(model)
    for (lo, hi), wraps in zip(np.asarray(model.chart_bounds, dtype=float), periodic, strict=True):
        axes.append(np.linspace(lo, hi, points, endpoint=not wraps))
    return axes, periodic


def grid_coords(axes: list[np.ndarray]) -> np.ndarray:
    """Every point of the grid over ``axes`` (r of them), shape (G_1 ... G_r, r) [chart
    units], in C order (the last axis fastest, as numpy reshapes the grid's values)."""
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(axes))


def embed(model: Manipulator, q: np.ndarray) -> np.ndarray:
    """Configurations (..., n) as points of R^d: (cos q_i, sin q_i) for a revolute joint,
    q_i for a prismatic one; Euclidean distance there is a wrap-aware joint distance."""
    q = np.asarray(q, dtype=float)
    revolute = model.revolute
    parts = [np.cos(q[..., revolute]), np.sin(q[..., revolute]), q[..., ~revolute]]
    return np.concatenate(parts, axis=-1)


def grid_minima(values: np.ndarray, periodic: list[bool]) -> tuple[np.ndarray, np.ndarray]:
    """Local minima (3^r neighbourhoods) of a grid of values over a chart, +inf where
    infeasible, best first: cells (c, r) and lower bounds (c,).

    Lower bound of a cell: s_c - 2 max |s_c - s_j| over its finite 3^r neighbours j,
    a first-order estimate, not a proven bound (meaningful on feasible values only).
    Periodic axes wrap.
    """
    from scipy.ndimage import maximum_filter, minimum_filter

    feasible = np.isfinite(values)
    modes = ["wrap" if w else "nearest" for w in periodic]
    local = feasible & (values <= minimum_filter(values, size=3, mode=modes))
    cells = np.argwhere(local)
    order = np.argsort(values[tuple(cells.T)], kind="stable")
    cells = cells[order]
    finite = np.where(feasible, values, -np.inf)
    highest = maximum_filter(finite, size=3, mode=modes)  # largest feasible neighbour
    at = tuple(cells.T)
    floors = values[at] - 2.0 * (highest[at] - values[at])
    return cells, floors


class ChartGrid:
    """A regular grid over a model's chart at one task point.

    ``values``: phi per cell, +inf where a joint is outside its limits (or phi is not
    finite). ``search``: the landscape whose local minima are searched, phi + M v with
    v = sum_i max(0, q_min,i - q_i, q_i - q_max,i) the cell's limit violation [m or rad]
    and M = ``penalty`` [objective units per m or rad]; with M = inf, ``values``. An
    exact l1 penalty (M above the bound multipliers) has the constrained minima as its
    own, and keeps a basin that opens as a sliver of the feasible set between two
    limits, narrower than a cell, visible to a coarse grid.
    """

    def __init__(self, problem: StepProblem, points: int, penalty: float = math.inf) -> None:
        model = problem.model
        axes, periodic = chart_axes(model, points)
        self.axes, self.periodic = axes, periodic
        self.shape = tuple(len(a) for a in axes)
        coords = grid_coords(axes)
        self.q = model.chart(problem.target, coords)
        with np.errstate(invalid="ignore"):
            over = np.maximum(model.lower - self.q, self.q - model.upper)
        violation = np.sum(np.maximum(over, 0.0), axis=-1)
        violation = np.where(np.all(np.isfinite(self.q), axis=-1), violation, np.inf)
        feasible = violation == 0.0
        scored = feasible if math.isinf(penalty) else np.isfinite(violation)
        phi = np.full(len(coords), np.inf)
        if scored.any():
            with np.errstate(all="ignore"):
                found = np.asarray(problem.cost(self.q[scored]), dtype=float)
            phi[scored] = np.where(np.isfinite(found), found, np.inf)
        self.values = np.where(feasible, phi, np.inf).reshape(self.shape)
        if math.isinf(penalty):
            self.search = self.values
        else:
            with np.errstate(invalid="ignore"):
                self.search = np.where(scored, phi + penalty * violation, np.inf).reshape(
                    self.shape
                )

    def minima(self, penalized: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Local minima of ``values`` (or ``search``), best first: :func:`grid_minima`."""
        return grid_minima(self.search if penalized else self.values, self.periodic)

    def configuration(self, cell: np.ndarray) -> np.ndarray:
        return self.q[np.ravel_multi_index(tuple(cell), self.shape)]

    def cells_of(self, model: Manipulator, qs: list[np.ndarray]) -> list[np.ndarray]:
        """For each of ``qs``, the cell of the nearest feasible grid configuration.

        Nearest in the embedding of :func:`embed` (Euclidean), by one matrix product.
        """
        feasible = np.flatnonzero(np.isfinite(self.values.ravel()))
        if not qs or not feasible.size:
            return [np.zeros(len(self.shape), dtype=int) for _ in qs]
        grid = embed(model, self.q[feasible])
        points = embed(model, np.asarray(qs))
        d2 = np.sum(grid**2, axis=1)[:, None] - 2.0 * grid @ points.T
        nearest = feasible[np.argmin(d2, axis=0)]
        return [np.array(np.unravel_index(int(i), self.shape)) for i in nearest]

    def near(self, cell: np.ndarray, others: list[np.ndarray], within: int) -> bool:
        """True when ``cell`` is within ``within`` cells of one of ``others`` on every axis."""
        shape = np.array(self.shape)
        for other in others:
            d = np.abs(np.asarray(cell) - other)
            d = np.where(self.periodic, np.minimum(d, shape - d), d)
            if np.all(d <= within):
                return True
        return False


class Enclosure:
    """The compiled interval function of F and the limited joints over chart boxes.

    ``__call__(target, lo, hi)`` with boxes (b, r) returns intervals (lo, hi) of
    F (b,), dF/dc (b, r), q_J (b, l) and dq_J/dc (b, l, r) for the l limited joints J;
    ``at(target, coords)`` those of F and q_J at points (b, r).
    """

    def __init__(self, model: Manipulator, objective: Objective) -> None:
        import sympy as sp

        self.model, self._objective = model, objective
        # the joints a step's box can bound: the limited ones and those with a drive limit
        bounded = np.isfinite(model.lower) | np.isfinite(model.upper)
        self.limited = np.flatnonzero(bounded | np.isfinite(model.rate_limit))
        self.r = len(model.chart_names)
        coords = sp.symbols(f"_c0:{self.r}", real=True)
        q = model.chart_expressions(sp.symbols(f"_x0:{model.task_dim}", real=True), coords)
        #: for each chart axis, the joint that IS that coordinate (q_j = c_i), or -1
        self.axis_joint = [next((j for j, e in enumerate(q) if e == c), -1) for c in coords]
        key = json.dumps(
            [
                model.identity,
                source_hash(type(model)),
                objective.identity,
                source_hash(type(objective)),
            ]
        )
        self._func = compile_intervals(key, self._build)
        self._values = compile_intervals(key + "values", lambda: self._build(derivatives=False))

    def _build(self, derivatives: bool = True) -> tuple[list[Any], list[Any]]:
        import sympy as sp

        model, r = self.model, self.r
        target = sp.symbols(f"_x0:{model.task_dim}", real=True)
        coords = sp.symbols(f"_c0:{r}", real=True)
        objective = self._objective
        q = model.chart_expressions(target, coords)
        phi = objective.expression(model, "position")
        if phi is None:
            raise ValueError(f"{objective.identity} has no closed form")
        f = phi.subs(dict(zip(model.spec.symbols, q, strict=True)), simultaneous=True)
        joints = [q[j] for j in self.limited]
        if not derivatives:
            return [*target, *coords], [f, *joints]
        outputs = [f, *(sp.diff(f, c) for c in coords)]
        outputs += joints
        outputs += [sp.diff(qj, c) for qj in joints for c in coords]
        return [*target, *coords], outputs

    def __call__(self, target: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> dict[str, Any]:
        """Interval arrays (2, b, ...) of F, dF/dc, q_J, dq_J/dc over the boxes [lo, hi]."""
        b, r, nl = len(lo), self.r, len(self.limited)
        args = [point(float(x)) for x in target]
        args += [interval(lo[:, i], hi[:, i]) for i in range(r)]
        out = [np.broadcast_to(finite_or_whole(it), (2, b)) for it in self._func(*args)]
        every = np.stack(out, axis=-1)  # (2, b, outputs)
        return {
            "f": every[:, :, 0],
            "df": every[:, :, 1 : 1 + r],
            "q": every[:, :, 1 + r : 1 + r + nl],
            "dq": every[:, :, 1 + r + nl :].reshape(2, b, nl, r),
        }

    def at(self, target: np.ndarray, coords: np.ndarray) -> dict[str, Any]:
        """Interval arrays (2, b, ...) of F and q_J at the points ``coords`` (b, r): the
        values of :meth:`__call__` on point boxes, without the derivatives (cheaper)."""
        b = len(coords)
        args = [point(float(x)) for x in target]
        args += [point(coords[:, i]) for i in range(self.r)]
        out = [np.broadcast_to(finite_or_whole(it), (2, b)) for it in self._values(*args)]
        every = np.stack(out, axis=-1)  # (2, b, 1 + l)
        return {"f": every[:, :, 0], "q": every[:, :, 1:]}


_ENCLOSURES: dict[tuple[type, str, str], Enclosure] = {}


def enclosure_of(model: Manipulator, objective: Objective) -> Enclosure:
    """The (process-wide cached) :class:`Enclosure` of ``objective`` on ``model``."""
    key = (type(model), model.identity, objective.identity)
    if key not in _ENCLOSURES:
        _ENCLOSURES[key] = Enclosure(model, objective)
    return _ENCLOSURES[key]


_CERTIFIABLE: dict[tuple[type, str, str], bool] = {}


def has_certificate(model: Manipulator, objective: Objective) -> bool:
    """Whether the model gives a symbolic chart and the objective a closed form (cached)."""
    key = (type(model), model.identity, objective.identity)
    if key not in _CERTIFIABLE:
        _CERTIFIABLE[key] = _certifiable(model, objective)
    return _CERTIFIABLE[key]


def _certifiable(model: Manipulator, objective: Objective) -> bool:
    if not model.chart_names or objective.expression(model, "position") is None:
        return False
    try:
        import sympy as sp

        model.chart_expressions(
            sp.symbols(f"_x0:{model.task_dim}"), sp.symbols(f"_c0:{len(model.chart_names)}")
        )
    except NotImplementedError:
        return False
    return True
