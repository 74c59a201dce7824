"""Damped least squares (singularity-robust inverse), thesis (5.36)-(5.37).

In actuator coordinates (J qd_a = rhs, J the closed-chain task Jacobian (5.26)):

    qd_a = (J^T J + lambda^2 I)^-1 J^T rhs                         (5.37)

the minimiser of ||J qd_a - rhs||^2 + ||lambda qd_a||^2 (5.36); the returned
rates are qd = W qd_a + offset. Every gain s_i / (s_i^2 + lambda^2) of the SVD
form is at most 1/(2 lambda), so the rates stay bounded through singularities, at
the price of a task error that grows where sigma_i is comparable to lambda.
lambda has the units of J's singular values (m/rad for a revolute arm).

``damping``:

- ``"constant"``: lambda = ``lam``.
- ``"adaptive"``: damping only near singularities, driven by Yoshikawa's
  manipulability w = sqrt(det(J J^T)) (Yoshikawa 1985), as Nakamura & Hanafusa
  (1986, "Inverse kinematic solutions with singularity robustness for robot
  manipulator control", J. Dyn. Sys. Meas. Control 108) proposed, with the
  quadratic profile that Chiaverini (1997, IEEE Trans. Robot. Autom. 13(3))
  applies to the smallest singular value:
  lambda^2 = lam_max^2 (1 - (w/w0)^2) for w < w0, else 0 (exact pseudo-inverse).
  w0 has the units of w (the product of J's singular values).
"""

from __future__ import annotations

from rrbench.method import METHODS, Method, StepResult
from rrbench.params import Interval, Options, Param
from rrbench.problem import StepProblem
from rrbench.velocity_tools import damped_least_squares, manipulability, non_finite_step


@METHODS.register
class DampedLeastSquares(Method):
    """qd_a = (J^T J + lambda^2 I)^-1 J^T rhs (5.37), constant or manipulability-adaptive lambda."""

    name = "damped-least-squares"
    description = "damped least squares (J^T J + lambda^2 I)^-1 J^T xd, constant or adaptive"
    levels = ("velocity",)
    parameters = {
        "damping": Param("constant", Options(("constant", "adaptive"))),
        "lam": Param(0.05, Interval(float, 0.0, 1e6)),
        "lam_max": Param(0.2, Interval(float, 0.0, 1e6)),
        "w0": Param(0.1, Interval(float, 0.0, 1e6)),
    }

    def damping_squared(self, w: float) -> float:
        """lambda^2 for a step whose task Jacobian has manipulability ``w``."""
        if self.params["damping"] == "constant":
            return self.params["lam"] ** 2
        w0, lam_max = self.params["w0"], self.params["lam_max"]
        if w >= w0:
            return 0.0
        return lam_max**2 * (1.0 - (w / w0) ** 2)

    def step(self, problem: StepProblem) -> StepResult:
        form = problem.active_form()
        if (singular := non_finite_step(form)) is not None:
            return singular
        message = ""
        if self.params["damping"] == "adaptive":
            w = manipulability(form.J)
            lam2 = self.damping_squared(w)
            if lam2 > 0.0:
                message = f"damped: w={w:.3g} < w0, lambda={lam2**0.5:.3g}"
        else:
            lam2 = self.damping_squared(0.0)
        rates = damped_least_squares(form.J, form.rhs, lam2)
        return StepResult(form.full(rates), converged=True, iterations=1, message=message)
