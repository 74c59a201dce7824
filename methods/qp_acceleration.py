"""The well-posed variant of the total-power problem: power plus a small quadratic penalty.

At step k, at the state (q_k, qd_k):

    minimise    P(qdd) + epsilon ||qdd||^2 = c^T qdd + epsilon qdd^T qdd + const  [W]
    subject to  A qdd = b,  bounds (7.119)-(7.120),

with c = M W qd_a the gradient of the total power (7.108) (see ``lp-acceleration``)
and ``epsilon`` [W s^4 / m^2, or per rad^2 for revolute joints] the weight of the
Euclidean norm of the joint accelerations. The penalty makes the problem a
strictly convex QP with a unique optimum that moves continuously with the
state, instead of the LP's bang-bang vertex; as epsilon -> 0 it tends to the
LP optimum of least Euclidean norm (``lp-acceleration`` breaks ties by the
M-norm instead). The default epsilon = 1 keeps ``thesis-trajectory-1``
bounded (peak |qdd| about 0.2); at epsilon = 0.01 the accelerations grow
towards the bounds of (7.119)-(7.120) and the open-loop integration diverges
within a dozen steps, as the LP's does. Solved exactly by the numpy active-set
solve of ``qp-velocity`` (:func:`~rrbench.methods._convex.solve_box_qp`, KKT-certified),
else by cvxpy with Clarabel, polished (``solver=clarabel``: Clarabel only); a
status other than optimal is ``converged=False``.

It declares no reference: its objective is not a registered objective (the
power it reaches is graded against ``lp-acceleration``).
"""

from __future__ import annotations

import numpy as np

from rrbench.manipulator import Manipulator
from rrbench.method import METHODS, Method, StepResult
from rrbench.methods._convex import SOLVERS, BoxQP, solve_exact
from rrbench.params import Interval, Options, Param
from rrbench.problem import StepProblem


@METHODS.register
class QPAcceleration(Method):
    """min c^T qdd + epsilon ||qdd||^2 s.t. A qdd = b and the acceleration bounds."""

    name = "qp-acceleration"
    description = "total power + epsilon ||qdd||^2 (7.108), (7.119)-(7.120): cvxpy/Clarabel QP"
    levels = ("acceleration",)
    parameters = {
        "epsilon": Param(1.0, Interval(float, 0.0, 1e6, closed="right")),
        "solver": Param("active-set", Options(SOLVERS)),
    }

    def setup(self, model: Manipulator) -> None:
        """Build the parametrised QP once (epsilon's domain is checked by the framework)."""
        super().setup(model)
        self.qp = BoxQP.for_model(model, quadratic=True, linear=True)

    def step(self, problem: StepProblem) -> StepResult:
        epsilon = self.params["epsilon"]
        c = problem.cost_gradient(problem.u0)
        hessian = 2.0 * epsilon * np.eye(problem.n)
        return solve_exact(self.qp, problem, hessian, c, solver=self.params["solver"])
