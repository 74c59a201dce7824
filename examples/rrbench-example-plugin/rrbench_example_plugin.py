"""Weighted least-norm joint rates: the minimum-kinetic-energy velocity step in closed form.

A velocity step asks for qd with A qd = b (rrbench.problem); of those, the rates of least
kinetic energy 1/2 qd^T M qd (thesis 7.66) are qd = M^-1 A^T (A M^-1 A^T)^-1 b.
``damping`` [kg^(1/2) m] adds damping^2 I to M. The rate bounds (7.106)-(7.107) are
not imposed: a step outside them says so and is not converged.
"""

from __future__ import annotations

import numpy as np

from rrbench.method import METHODS, Method, StepResult
from rrbench.params import NON_NEGATIVE, Param
from rrbench.problem import StepProblem


@METHODS.register
class WeightedLeastNorm(Method):
    """qd = M^-1 A^T (A M^-1 A^T)^-1 b: least kinetic energy on A qd = b [rad/s, m/s]."""

    name = "example-weighted-least-norm"
    description = "closed-form minimum-kinetic-energy rates, qd = M^-1 A^T (A M^-1 A^T)^-1 b"
    levels = ("velocity",)
    parameters = {"damping": Param(0.0, NON_NEGATIVE)}

    def step(self, problem: StepProblem) -> StepResult:
        weight = problem.model.mass_matrix(problem.q)
        weight = weight + self.params["damping"] ** 2 * np.eye(problem.n)
        m_inv_at = np.linalg.solve(weight, problem.A.T)
        try:
            multipliers = np.linalg.solve(problem.A @ m_inv_at, problem.b)
        except np.linalg.LinAlgError:
            return StepResult(problem.u0.copy(), converged=False, message="A M^-1 A^T singular")
        qd = m_inv_at @ multipliers
        inside = bool(np.all((qd >= problem.lower) & (qd <= problem.upper)))
        message = "" if inside else "outside the rate bounds (7.106)-(7.107)"
        return StepResult(qd, converged=inside, iterations=1, message=message)
