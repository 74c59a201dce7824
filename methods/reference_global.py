"""Best-known position-level reference: a dense grid over the self-motion chart, then polishing.

Not a certificate (a basin narrower than a grid cell is missed, and its variation bound
is a first-order estimate): the framework grades against ``reference-certified`` where
that proves a lower bound, and against this one, as "best known", where it does not
(the ``force-norm`` criterion, which has no closed form).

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

from dataclasses import dataclass

import numpy as np

from rrbench.chart import ChartGrid
from rrbench.manipulator import Manipulator
from rrbench.method import METHODS, Method, StepResult
from rrbench.methods._position import (
    local_solves,
    random_feasible_starts,
    unwrap_revolute,
)
from rrbench.params import ITERATIONS, TOLERANCE, Interval, Param
from rrbench.problem import StepProblem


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


@METHODS.register
class ReferenceGlobal(Method):
    """Chart grid plus SLSQP polishing (charted models); high-effort multistart otherwise."""

    name = "reference-global"
    description = "global position-level reference: chart grid, then SLSQP polishing of the best"
    levels = ("position",)
    references = {"position": ("potential", "joint-limit", "force-norm")}

    @classmethod
    def certifies(cls, model: Manipulator, objective: str | None = None) -> bool:
        """Never: the grid misses a basin narrower than a cell, and its variation bound is a
        first-order estimate, not a proven one (``reference-certified`` proves its bound)."""
        return False

    @classmethod
    def best_known(cls, model: Manipulator, objective: str | None = None) -> bool:
        """On a model with a chart: the grid's best polished optimum is the best known."""
        return bool(model.chart_names)

    parameters = {
        "grid": Param(256, Interval(int, 2, 10**5)),
        "polish": Param(8, Interval(int, 0, 10**5)),
        "ftol": Param(1e-12, TOLERANCE),
        "maxiter": Param(500, ITERATIONS),
        "constraint_tol": Param(1e-9, TOLERANCE),
        "fallback_starts": Param(200, Interval(int, 0, 10**6)),
    }

    last_resolution: GridResolution | None = None

    def _slsqp(self) -> dict[str, object]:
        return {
            "ftol": self.params["ftol"],
            "maxiter": self.params["maxiter"],
            "constraint_tol": self.params["constraint_tol"],
        }

    def step(self, problem: StepProblem) -> StepResult:
        if problem.model.chart_names:
            return self._grid_step(problem)
        return self._multistart_step(problem, "no chart")

    # -- charted models ------------------------------------------------------------
    def _grid_step(self, problem: StepProblem) -> StepResult:
        model = problem.model
        grid = ChartGrid(problem, self.params["grid"])
        axes, values = grid.axes, grid.values
        feasible = np.isfinite(values)
        if not feasible.any():
            return self._multistart_step(problem, "no feasible grid cell")

        cells, floors = grid.minima()
        keep = max(1, self.params["polish"])
        cells, floors = cells[:keep], floors[:keep]
        starts = np.array([grid.configuration(cell) for cell in cells])
        best_cell_value = float(values[tuple(cells[0])])
        bound = best_cell_value - float(floors[0])

        results, found, pruned, best_found = [], [], 0, np.inf
        for start, floor in zip(starts, floors, strict=True):
            # a basin whose cell, less its own bound, is above the best optimum cannot beat it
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
            points_per_axis=self.params["grid"],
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
        count = self.params["fallback_starts"]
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
