"""Velocity-level reference: the kinetic-energy problem as the convex QP it is (cvxpy + Clarabel).

At step k, at the configuration q_k:

    minimise    KE = 1/2 qd^T M(q_k) qd  [J]  (7.66)
    subject to  A qd = b  (f_q qd = xd_d, g_q qd = 0 (5.23)-(5.24), with feedback if any)
                (q_min - q_k)/dt <= qd <= (q_max - q_k)/dt  (7.106)-(7.107)

M is positive definite, the constraints linear: one optimum, whatever the
search. The cvxpy problem is built once per scenario (per pattern of finite
bounds) with Parameters and is DPP, so each step only refreshes the parameter
values: the objective is 1/2 ||R qd||^2 with R the transposed Cholesky factor
of M (R^T R = M; an eigenvalue square root should M be only semidefinite), the
bounds are imposed on the joints where they are finite (inf = no bound).
Clarabel solves it to 1e-10 gap and feasibility tolerances (once more, cold, at
its default tolerances if that ends without a verdict); then the active set
it found (the bounds within 1e-6 relative of the answer) is solved exactly as an
equality-constrained KKT system and the result is accepted when it is feasible
and its bound multipliers have the right signs (a KKT certificate of optimality;
a few active-set exchanges are tried first if not). The message says whether
the answer is certified; a status other than optimal / optimal_inaccurate is
``converged=False`` with the status ("infeasible", "unbounded", ...).

(The machinery is :mod:`methods._convex`'s, shared with the other convex references.)
"""

from __future__ import annotations

from bench.manipulator import Manipulator
from bench.method import METHODS, Method, StepResult
from bench.params import Flag
from bench.problem import StepProblem
from methods._convex import BoxQP, mass_factor, solve_and_polish


@METHODS.register
class QPVelocity(Method):
    """min 1/2 qd^T M qd s.t. A qd = b and the rate bounds, by Clarabel, KKT-polished."""

    name = "qp-velocity"
    description = "kinetic-energy QP (7.66), (7.106)-(7.107) by cvxpy/Clarabel: exact reference"
    levels = ("velocity",)
    references = {"velocity": ("kinetic",)}
    parameters = {"polish": True}
    domains = {"polish": Flag()}

    def setup(self, model: Manipulator) -> None:
        """Build the parametrised QP once (its canonicalisation happens at the first solve)."""
        super().setup(model)
        self.qp = BoxQP.for_model(model, quadratic=True, linear=False)

    def step(self, problem: StepProblem) -> StepResult:
        mass = problem.model.mass_matrix(problem.q)
        polish = bool(self.params["polish"])
        return solve_and_polish(self.qp, problem, mass, mass_factor(mass), polish=polish)
