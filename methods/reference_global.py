"""Global position-level reference: a dense grid over the self-motion chart, then polishing.

For a model with a closed-form chart of its self-motion manifold over a task
point (``chart_names``, ``chart(target, coords)``; for ``thesis-planar-4dof`` the
link angle theta and the platform angle phi, a 2-torus), the step problem

    minimise phi(q)  s.t.  f(q) = x_d, g(q) = 0 (7.49)-(7.54),  q_min <= q <= q_max (7.55)-(7.60)

becomes a problem over the chart coordinates c alone, q = chart(x_d, c), every
point exactly on the manifold. The reference

1. evaluates phi on a ``grid`` ^ r grid over ``chart_bounds`` (an axis spanning
   2 pi is periodic: endpoint excluded, neighbours wrap), in numpy batches, with
   the configurations outside the joint limits (or where phi is not finite)
   masked;
2. takes the ``polish`` best local minima of the masked grid (cells no larger
   than their 3^r neighbourhood) and polishes them, best first, with SLSQP on
   the full joint vector with the joint limits as bounds (``ftol`` 1e-12), so
   that an optimum with a joint ON its limit, where the grid is masked, is
   reached from the feasible side; a candidate whose value less its own
   variation bound (below) exceeds the best polished optimum is pruned;
3. keeps the lowest converged value (or the best cell itself, which is exactly
   feasible, should every polish end higher).

Its resolution is reported in the step message, so the optimality gap is stated
with its uncertainty: the chart spacing [chart units, rad], the number of
feasible cells, the best cell's value phi_c, the optimum phi*, and the variation
bound

    delta = 2 max |phi_c - phi_j| over the feasible cells j of the 3^r block around c

[objective units], a first-order bound on phi_c - phi*: an interior optimum lies
within one grid step of its nearest cell, an optimum on a masked limit within
about two. The grid does not see a basin narrower than a cell; the polishing of
several distinct grid minima, and the tests against a 200-start multistart, are
what guard against that. The same numbers are kept in ``last_resolution`` (a
:class:`GridResolution`).

The answer depends only on the step's task point, never on the warm start (the
framework caches position-level references per run, whichever method asked).

Models without a chart get a high-effort multistart instead: SLSQP from
``fallback_starts`` random feasible starts (see ``slsqp-multistart``), best kept;
the message then says "uncertified", since no resolution can be stated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bench.manipulator import Manipulator
from bench.method import METHODS, Method, StepResult
from bench.params import ITERATIONS, TOLERANCE, Interval
from bench.problem import StepProblem
from methods.slsqp_multistart import (
    inside_limits,
    local_solves,
    random_feasible_starts,
    unwrap_revolute,
)

#: Grid points evaluated per numpy batch (bounds memory for charts of dimension > 2).
BATCH = 1 << 16


@dataclass(frozen=True)
class GridResolution:
    """What one grid search resolved: spacing, feasible cells, best cell, variation bound."""

    points_per_axis: int
    spacing: tuple[float, ...]
    feasible_cells: int
    best_cell_value: float
    variation_bound: float
    polished: int
    polished_converged: int
    pruned: int
    value: float


def _neighbour_variation(values: np.ndarray, cell: np.ndarray, periodic: list[bool]) -> float:
    """max |phi(cell) - phi(neighbour)| over the feasible cells of the 3^r block around ``cell``."""
    shape = np.array(values.shape)
    offsets = np.stack(np.meshgrid(*[[-1, 0, 1]] * values.ndim, indexing="ij"), -1)
    index = cell + offsets.reshape(-1, values.ndim)
    wraps = np.array(periodic)
    index = np.where(wraps, np.mod(index, shape), index)
    valid = np.all((index >= 0) & (index < shape), axis=-1)
    around = values[tuple(index[valid].T)]
    around = around[np.isfinite(around)]
    return float(np.max(np.abs(around - values[tuple(cell)]))) if around.size else 0.0


@METHODS.register
class ReferenceGlobal(Method):
    """Chart grid plus SLSQP polishing (charted models); high-effort multistart otherwise."""

    name = "reference-global"
    description = "global position-level reference: chart grid, then SLSQP polishing of the best"
    levels = ("position",)
    references = {"position": ("potential", "joint-limit", "force-norm")}

    @classmethod
    def certifies(cls, model: Manipulator) -> bool:
        """Certified only on a model with a chart: without one it is a plain multistart."""
        return bool(model.chart_names)

    parameters = {
        "grid": 256,
        "polish": 8,
        "ftol": 1e-12,
        "maxiter": 500,
        "constraint_tol": 1e-9,
        "fallback_starts": 200,
    }
    domains = {
        "grid": Interval(int, 2, 10**5),
        "polish": Interval(int, 0, 10**5),
        "ftol": TOLERANCE,
        "maxiter": ITERATIONS,
        "constraint_tol": TOLERANCE,
        "fallback_starts": Interval(int, 0, 10**6),
    }

    last_resolution: GridResolution | None = None

    def _slsqp(self) -> dict[str, object]:
        return {
            "ftol": float(self.params["ftol"]),
            "maxiter": int(self.params["maxiter"]),
            "constraint_tol": float(self.params["constraint_tol"]),
        }

    def step(self, problem: StepProblem) -> StepResult:
        if problem.model.chart_names:
            return self._grid_step(problem)
        return self._multistart_step(problem, "no chart")

    # -- charted models ------------------------------------------------------------
    def _axes(self, problem: StepProblem) -> tuple[list[np.ndarray], list[bool]]:
        count = int(self.params["grid"])
        axes, periodic = [], []
        for lo, hi in np.asarray(problem.model.chart_bounds, dtype=float):
            wraps = math.isclose(hi - lo, 2 * math.pi, rel_tol=1e-12)
            axes.append(np.linspace(lo, hi, count, endpoint=not wraps))
            periodic.append(wraps)
        return axes, periodic

    def _grid_values(self, problem: StepProblem, axes: list[np.ndarray]) -> np.ndarray:
        """phi on the grid (indexing "ij"), +inf where masked."""
        model = problem.model
        shape = tuple(len(a) for a in axes)
        flat = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(axes))
        values = np.full(len(flat), np.inf)
        for start in range(0, len(flat), BATCH):
            q = model.chart(problem.target, flat[start : start + BATCH])
            feasible = np.flatnonzero(inside_limits(model, q))
            if feasible.size:
                with np.errstate(all="ignore"):
                    phi = np.asarray(problem.cost(q[feasible]), dtype=float)
                values[start + feasible] = np.where(np.isfinite(phi), phi, np.inf)
        return values.reshape(shape)

    def _grid_step(self, problem: StepProblem) -> StepResult:
        from scipy.ndimage import minimum_filter

        model = problem.model
        axes, periodic = self._axes(problem)
        values = self._grid_values(problem, axes)
        feasible = np.isfinite(values)
        if not feasible.any():
            return self._multistart_step(problem, "no feasible grid cell")

        modes = ["wrap" if wraps else "nearest" for wraps in periodic]
        local = feasible & (values <= minimum_filter(values, size=3, mode=modes))
        cells = np.argwhere(local)
        order = np.argsort(values[tuple(cells.T)], kind="stable")
        cells = cells[order[: max(1, int(self.params["polish"]))]]
        coords = np.stack([axes[d][cells[:, d]] for d in range(len(axes))], axis=-1)
        starts = model.chart(problem.target, coords)
        best_cell_value = float(values[tuple(cells[0])])
        bound = 2.0 * _neighbour_variation(values, cells[0], periodic)

        results, found, pruned, best_found = [], [], 0, np.inf
        for cell, start in zip(cells, starts, strict=True):
            # a basin whose cell, less its own bound, is above the best optimum cannot beat it
            floor = values[tuple(cell)] - 2.0 * _neighbour_variation(values, cell, periodic)
            if results and floor > best_found:
                pruned += 1
                continue
            out, value = local_solves(problem, start[None, :], **self._slsqp())
            results.append(out[0])
            found.append(value[0])
            best_found = min(best_found, value[0])
        polished = np.array(found)
        converged = int(np.isfinite(polished).sum())
        best = int(np.argmin(polished))
        if polished[best] <= best_cell_value:
            solution, value, origin = results[best].solution, float(polished[best]), "polished"
        else:  # every polish ended above the best cell, which is itself exactly feasible
            solution, value, origin = starts[0], best_cell_value, "best cell (polishing worse)"
        spacing = tuple(float(a[1] - a[0]) for a in axes)
        self.last_resolution = GridResolution(
            points_per_axis=int(self.params["grid"]),
            spacing=spacing,
            feasible_cells=int(feasible.sum()),
            best_cell_value=best_cell_value,
            variation_bound=bound,
            polished=len(results),
            polished_converged=converged,
            pruned=pruned,
            value=value,
        )
        grid = "x".join(str(len(a)) for a in axes)
        names = ", ".join(model.chart_names)
        message = (
            f"{origin}: grid {grid} over ({names}), spacing {max(spacing):.3g}, "
            f"{int(feasible.sum())} feasible cells; best cell {best_cell_value:.10g}, "
            f"optimum {value:.10g} ({converged}/{len(results)} polished runs converged, "
            f"{pruned} candidates pruned by their bound); "
            f"variation bound {bound:.3g}"
        )
        return StepResult(
            unwrap_revolute(model, solution, problem.u0),
            converged=converged > 0,
            iterations=sum(r.iterations for r in results),
            evaluations=sum(r.evaluations for r in results),
            message=message,
        )

    # -- models without a chart ----------------------------------------------------
    def _multistart_step(self, problem: StepProblem, why: str) -> StepResult:
        model = problem.model
        count = int(self.params["fallback_starts"])
        starts = random_feasible_starts(model, problem.target, count, self.rng, problem.u0)
        self.last_resolution = None
        if not len(starts):
            return StepResult(
                problem.u0, converged=False, message=f"{why}: no feasible start found"
            )
        results, values = local_solves(problem, starts, **self._slsqp())
        iterations = sum(r.iterations for r in results)
        evaluations = sum(r.evaluations for r in results)
        if not np.isfinite(values).any():
            return StepResult(
                problem.u0,
                converged=False,
                iterations=iterations,
                evaluations=evaluations,
                message=f"{why}: none of {len(starts)} SLSQP runs converged",
            )
        best = int(np.argmin(values))
        return StepResult(
            unwrap_revolute(model, results[best].solution, problem.u0),
            converged=True,
            iterations=iterations,
            evaluations=evaluations,
            message=(
                f"{why}: best of {int(np.isfinite(values).sum())}/{len(starts)} converged "
                f"SLSQP runs from random feasible starts (uncertified)"
            ),
        )
