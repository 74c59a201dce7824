"""Acceleration-level reference for the quadratic effort criteria: an exact equality/box QP.

At step k, at the state (q_k, qd_k), the actuator forces are affine in the joint
accelerations, tau_a = B qdd + d with B = W^T M and d = W^T (C qd + G) [N, N m],
so the effort criteria of the acceleration level are quadratics

    phi(qdd) = 1/2 qdd^T H qdd + c^T qdd + const          (Objective.quadratic)

- ``force-norm``: ||tau_a||^2, H = 2 B^T B, c = 2 B^T d: the local minimum-torque
  resolution of Hollerbach and Suh (1987);
- ``inertia-force-norm``: tau_a^T M_a^-1 tau_a, H = 2 B^T M_a^-1 B,
  c = 2 B^T M_a^-1 d (Kazerounian and Nedungadi),

to minimise subject to A qdd = b (the second derivative of the kinematics, with
feedback if any) and the acceleration bounds (7.119)-(7.120) with the model's
drive limits. H is only semidefinite in all n joints, but positive definite on
the null space of A (there qdd = W qdd_a and qdd^T H qdd = 2 |M_a qdd_a|^2, or
2 qdd_a^T M_a qdd_a): the optimum is unique. It is found by the numpy active-set
solve of every exact reference (:func:`~rrbench.methods._convex.solve_box_qp`: the sets of
at most r = n - rank(A) bounds, batched, in the null space of A), certified by its
KKT residuals; a step whose box is empty is infeasible (``converged=False``).
Should the active-set solve not certify a point, Clarabel solves the QP (built
once, DPP) and the active set it found is polished in turn; the message says which,
and whether the answer is certified (``solver=clarabel``: Clarabel only).
The objective is scaled by 1/max|H| for the solves (the optimum does not change).
"""

from __future__ import annotations

import numpy as np

from rrbench.manipulator import Manipulator
from rrbench.method import METHODS, Method, StepResult
from rrbench.methods._convex import SOLVERS, BoxQP, solve_exact
from rrbench.params import Options, Param
from rrbench.problem import StepProblem


@METHODS.register
class QPForce(Method):
    """min 1/2 qdd^T H qdd + c^T qdd s.t. A qdd = b and the bounds: the objective's own QP."""

    name = "qp-force"
    description = (
        "exact QP of the quadratic effort criteria (force norms) at the acceleration level"
    )
    levels = ("acceleration",)
    references = {"acceleration": ("force-norm", "inertia-force-norm")}
    parameters = {
        "solver": Param("active-set", Options(SOLVERS)),
    }

    def setup(self, model: Manipulator) -> None:
        """The fallback QP, built once (canonicalised only if it is ever needed)."""
        super().setup(model)
        self.qp = BoxQP.for_model(model, quadratic=True, linear=True)

    def step(self, problem: StepProblem) -> StepResult:
        form = problem.objective.quadratic(problem.model, problem.level, problem.q, problem.qd)
        if form is None:
            return StepResult(
                np.asarray(problem.u0, float),
                converged=False,
                message=f"objective {problem.objective.name!r} is not quadratic here",
            )
        hessian, linear = form
        scale = float(np.max(np.abs(hessian)))
        if not scale > 0:
            return StepResult(
                np.asarray(problem.u0, float),
                converged=False,
                message=f"objective {problem.objective.name!r} is linear (use lp-acceleration)",
            )
        hessian, linear = hessian / scale, linear / scale
        return solve_exact(self.qp, problem, hessian, linear, solver=self.params["solver"])
