"""Velocity-level reference: the kinetic-energy problem as the convex QP it is, solved exactly.

At step k, at the configuration q_k:

    minimise    KE = 1/2 qd^T M(q_k) qd  [J]  (7.66)
    subject to  A qd = b  (f_q qd = xd_d, g_q qd = 0 (5.23)-(5.24), with feedback if any)
                (q_min - q_k)/dt <= qd <= (q_max - q_k)/dt  (7.106)-(7.107)

M is positive definite, the constraints linear: one optimum, whatever the
search. It is solved exactly in numpy (:func:`~rrbench.methods._convex.solve_box_qp`): the
active sets of at most r = n - rank(A) bounds, batched in the null space of A,
the first whose point is feasible with multipliers of the right signs, accepted
only when its KKT residuals (stationarity, primal feasibility, dual sign,
complementarity; :data:`~rrbench.methods._convex.KKT_TOLERANCES`) certify it. A step
whose box is empty (lower > upper) is ``converged=False``, "infeasible". Where the
active-set solve cannot certify a point, the message says so and cvxpy + Clarabel
solve the step (the problem built once per scenario, DPP, objective 1/2 ||R qd||^2
with R^T R = M, to 1e-10 tolerances), its active set polished to the exact KKT
point (``solver=clarabel``: this path only; ``polish=false``: Clarabel's point
as it is). A status other than optimal / optimal_inaccurate is
``converged=False`` with the status ("infeasible", "unbounded", ...).

(The machinery is :mod:`rrbench.methods._convex`'s, shared with the other convex references.)
"""

from __future__ import annotations

from rrbench.manipulator import Manipulator
from rrbench.method import METHODS, Method, StepResult
from rrbench.methods._convex import SOLVERS, BoxQP, solve_exact
from rrbench.params import Flag, Options, Param
from rrbench.problem import StepProblem


@METHODS.register
class QPVelocity(Method):
    """min 1/2 qd^T M qd s.t. A qd = b and the rate bounds: active-set KKT solve (numpy)."""

    name = "qp-velocity"
    description = "kinetic-energy QP (7.66), (7.106)-(7.107), KKT-certified: exact reference"
    levels = ("velocity",)
    references = {"velocity": ("kinetic",)}
    parameters = {
        "solver": Param("active-set", Options(SOLVERS)),
        "polish": Param(True, Flag()),
    }

    def setup(self, model: Manipulator) -> None:
        """Build the parametrised QP once (its canonicalisation happens at the first solve)."""
        super().setup(model)
        self.qp = BoxQP.for_model(model, quadratic=True, linear=False)

    def step(self, problem: StepProblem) -> StepResult:
        mass = problem.model.mass_matrix(problem.q)
        polish, solver = self.params["polish"], self.params["solver"]
        return solve_exact(self.qp, problem, mass, solver=solver, polish=polish)
