"""SciPy SLSQP from N random feasible starts plus the warm start; the best answer is kept.

At every step of the position level: minimise phi(q) subject to f(q) = x_d,
g(q) = 0 (7.49)-(7.54) and the joint limits (7.55)-(7.60), by SLSQP (the
``slsqp`` plugin's step) from the previous step's answer and from ``starts``
random configurations drawn afresh from the scenario's seeded generator. The
lowest objective among the converged runs wins; the warm start's answer is
kept unless another is lower by more than TIE (1e-9) relative, so the
trajectory does not hop between equal optima. This is the global-search
baseline a user would write by hand.

Random feasible starts, drawn in one numpy batch:

- on a model with a closed-form chart of its self-motion manifold
  (``chart_names``, ``chart(target, coords)``), chart coordinates uniform in
  ``chart_bounds``; the configurations inside the joint limits are kept (exactly
  on the manifold, exactly feasible);
- otherwise joint vectors uniform in the joint limits (unlimited revolute joints
  uniform over one turn around the warm start, unlimited prismatic joints the
  warm start plus a standard normal [m]), each closed onto the manifold over the
  target with :meth:`~rrbench.manipulator.Manipulator.assemble`; the assemblies
  that converge inside the limits are kept (at most ASSEMBLY_ATTEMPTS per start
  wanted are tried).

The chosen configuration's unlimited revolute joints are shifted by whole turns
to the turn nearest the warm start (the configuration and every objective are
2 pi-periodic in them), so a position-level trajectory does not jump by 2 pi
when a different start wins.
"""

from __future__ import annotations

import numpy as np

from rrbench.method import METHODS, Method, StepResult
from rrbench.methods._position import local_solves, random_feasible_starts, unwrap_revolute
from rrbench.params import ITERATIONS, TOLERANCE, Interval, Param
from rrbench.problem import StepProblem

#: Relative objective difference under which the warm start's answer is kept.
TIE = 1e-9


@METHODS.register
class SLSQPMultistart(Method):
    """Best of SLSQP runs from the warm start and ``starts`` random feasible configurations."""

    name = "slsqp-multistart"
    description = "SciPy SLSQP from N random feasible starts plus the warm start, best kept"
    levels = ("position",)
    parameters = {
        "starts": Param(20, Interval(int, 0, 10**5)),
        "ftol": Param(1e-9, TOLERANCE),
        "maxiter": Param(200, ITERATIONS),
        "constraint_tol": Param(1e-7, TOLERANCE),
    }

    def step(self, problem: StepProblem) -> StepResult:
        model = problem.model
        count = self.params["starts"]
        random = random_feasible_starts(model, problem.target, count, self.rng, problem.u0)
        starts = np.concatenate([problem.u0[None, :], random])
        results, values = local_solves(
            problem,
            starts,
            ftol=self.params["ftol"],
            maxiter=self.params["maxiter"],
            constraint_tol=self.params["constraint_tol"],
        )
        iterations = sum(r.iterations for r in results)
        evaluations = sum(r.evaluations for r in results)
        ok = np.isfinite(values)
        if not ok.any():
            return StepResult(
                results[0].solution,
                converged=False,
                iterations=iterations,
                evaluations=evaluations,
                message=f"no start of {len(starts)} converged; warm start: {results[0].message}",
            )
        best = int(np.argmin(values))
        if values[0] <= values[best] + TIE * max(1.0, abs(values[best])):
            best = 0  # a tie goes to the warm start: the trajectory stays on its branch
        solution = unwrap_revolute(model, results[best].solution, problem.u0)
        origin = "warm start" if best == 0 else f"random start {best} of {len(random)}"
        return StepResult(
            solution,
            converged=True,
            iterations=iterations,
            evaluations=evaluations,
            message=f"best of {int(ok.sum())}/{len(starts)} converged runs: {origin}",
        )
