"""SciPy SLSQP on the full constrained problem of the level, warm-started.

At every step: minimise phi(u) subject to c(u) = 0 and lower <= u <= upper
(see :mod:`rrbench.problem`), starting from the previous step's answer. This is
the local method a user would write by hand, and the spine's first plugin.
``ftol`` is SLSQP's relative objective tolerance (on the scaled objective),
``constraint_tol`` the largest |c(u)| a converged step may leave, and
``scale_objective`` divides phi by max(1, |phi(u0)|) before solving.
"""

from __future__ import annotations

import numpy as np

from rrbench.method import METHODS, Method, StepResult
from rrbench.params import ITERATIONS, TOLERANCE, Flag, Param
from rrbench.problem import StepProblem


@METHODS.register
class SLSQP(Method):
    """Sequential least-squares QP (Kraft 1988) via ``scipy.optimize.minimize``."""

    name = "slsqp"
    description = "SciPy SLSQP on the level's constrained problem, warm-started"
    levels = ("position", "velocity", "acceleration")
    parameters = {
        "ftol": Param(1e-9, TOLERANCE),
        "maxiter": Param(200, ITERATIONS),
        "constraint_tol": Param(1e-7, TOLERANCE),
        "scale_objective": Param(True, Flag()),
    }

    def step(self, problem: StepProblem) -> StepResult:
        from scipy.optimize import Bounds, minimize

        lower = np.where(np.isfinite(problem.lower), problem.lower, -np.inf)
        upper = np.where(np.isfinite(problem.upper), problem.upper, np.inf)
        # Start inside the box: SLSQP clips anyway, and a clipped start is reproducible.
        u0 = np.clip(problem.u0, lower, upper)
        bounds = (
            Bounds(lower, upper) if np.isfinite(lower).any() or np.isfinite(upper).any() else None
        )
        # SLSQP's merit function mixes the objective with the constraint residuals, so
        # an objective of 1e6 swamps constraints of 1e-6: divide by its start magnitude.
        scale = 1.0
        if self.params["scale_objective"]:
            scale = 1.0 / max(1.0, abs(float(problem.cost(u0))))
        result = minimize(
            lambda u: scale * float(problem.cost(u)),
            u0,
            jac=lambda u: scale * problem.cost_gradient(u),
            method="SLSQP",
            bounds=bounds,
            constraints=[{"type": "eq", "fun": problem.equality, "jac": problem.equality_jacobian}],
            options={"ftol": self.params["ftol"], "maxiter": self.params["maxiter"]},
        )
        u = np.asarray(result.x, dtype=float)
        violation = float(np.max(np.abs(problem.equality(u)))) if u.size else 0.0
        converged = bool(result.success) and violation <= self.params["constraint_tol"]
        message = str(result.message)
        if result.success and not converged:
            message = f"{message}; constraint residual {violation:.3g}"
        elif not result.success:
            message = f"{message} (constraint residual {violation:.3g})"
        return StepResult(
            solution=u,
            converged=converged,
            iterations=int(result.get("nit", 0)),
            evaluations=int(result.get("nfev", 0)),
            message=message,
        )
