"""Pseudo-inverse with a null-space gradient term (thesis 5.28-5.33).

In actuator coordinates (:meth:`rrbench.problem.StepProblem.active_form`, J qd_a = rhs
with J the closed-chain task Jacobian (5.26)):

    qd_a = J# rhs + (I - J# J) v,   v = -k grad_a(phi)            (5.28), (5.31)-(5.33)

J# is the SVD pseudo-inverse (5.29) with relative rank tolerance ``rcond``
(singular values <= rcond * sigma_max count as zero; rrbench.velocity_tools).
The joint rates returned are qd = W qd_a + offset. The cost phi (``cost``; default
``"joint-limit"``, the criterion the thesis recommends; ``k = 0`` gives the plain
minimum-norm solution (5.28)):

- ``"joint-range"``: the quadratic cost sum ((q_i - q_ci) / dq_i)^2 of section 5.3
  over the joints with finite limits; ``"joint-limit"``: the p-norm cost
  ||(q - q_c) / dq||_p (p = ``p``, 6 by default, section 5.3). Both are functions
  of the configuration; on the constraint manifold q moves by W qd_a, so the
  gradient in actuator coordinates is grad_a phi = W^T d phi/dq (passive joints
  with limits count through W). k is in rad^2/s (or m^2/s) for these
  dimensionless costs.
- ``"objective"``: the scenario's objective phi(qd), which at the velocity level
  is a function of the joint rates (the kinetic energy, say). Its gradient is
  taken at the particular solution qd_p = W J# rhs + offset, grad_a = W^T
  d phi/dqd (qd_p): the null-space term is one projected-gradient step on phi
  from the minimum-norm solution, so a small enough k lowers phi (for a convex
  quadratic phi with projected Hessian H, any 0 < k < 2/lambda_max(H)). k then
  has the units of qd per unit of gradient (1/(kg m^2) for the kinetic energy).

A step whose J has numerical rank below the task dimension (a singularity, at
this tolerance) returns the least-squares rates J# rhs plus the null-space term
with ``converged=False``; close to a singularity but above the tolerance the
pseudo-inverse is exact and its rates grow as 1/sigma_min (the reason for
damped least squares, 5.37).
"""

from __future__ import annotations

import numpy as np

from rrbench.method import METHODS, Method, StepResult
from rrbench.params import Interval, Options, Param
from rrbench.problem import StepProblem
from rrbench.velocity_tools import (
    RCOND,
    joint_limit_cost,
    joint_range_cost,
    non_finite_step,
    null_space_projector,
    pseudo_inverse,
)


@METHODS.register
class PseudoInverse(Method):
    """qd_a = J# rhs + (I - J# J)(-k grad phi) (5.28)-(5.33), J# by SVD."""

    name = "pseudoinverse"
    description = "pseudo-inverse plus null-space gradient of a cost, qd = J# xd + (I - J# J) v"
    levels = ("velocity",)
    parameters = {
        "cost": Param("joint-limit", Options(("objective", "joint-range", "joint-limit"))),
        "k": Param(1.0, Interval(float, 0.0, 1e6)),
        "p": Param(6.0, Interval(float, 1.0, 1e3)),
        "rcond": Param(RCOND, Interval(float, 0.0, 1.0, closed="left")),
    }

    def __init__(self, **params: object) -> None:
        super().__init__(**params)  # the framework checked the domains
        self._k = self.params["k"]
        self._rcond = self.params["rcond"]

    def cost_gradient(self, problem: StepProblem, rates: np.ndarray) -> np.ndarray:
        """d phi/du over all joints: of q for the joint-range costs, of qd for the objective."""
        cost = self.params["cost"]
        if cost == "objective":
            return problem.cost_gradient(rates)
        if cost == "joint-range":
            return joint_range_cost(problem.model, problem.q)[1]
        return joint_limit_cost(problem.model, problem.q, self.params["p"])[1]

    def step(self, problem: StepProblem) -> StepResult:
        form = problem.active_form()
        if (singular := non_finite_step(form)) is not None:
            return singular
        jacobian_pinv, rank = pseudo_inverse(form.J, self._rcond)
        particular = jacobian_pinv @ form.rhs  # (5.28)
        rates = particular
        if self._k > 0.0:
            gradient = form.W.T @ self.cost_gradient(problem, form.full(particular))
            null = null_space_projector(form.J, jacobian_pinv)
            rates = particular + null @ (-self._k * gradient)  # (5.31)-(5.33)
        m = form.J.shape[0]
        if rank < m:
            return StepResult(
                form.full(rates),
                converged=False,
                iterations=1,
                message=f"rank-deficient task Jacobian: rank {rank} < {m} (rcond {self._rcond:g})",
            )
        return StepResult(form.full(rates), converged=True, iterations=1)
