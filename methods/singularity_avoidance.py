"""Singularity avoidance at the position level: the local method of thesis section 5.2 (ref. [9]).

For the 3-RPRR manipulator the thesis keeps det(A) of the direct-kinematics
matrix (5.15) away from zero: when det(A) at the initial configuration is
negative (positive), each step k minimises (maximises)

    H = det(A_k)

subject to the kinematic equations (5.12)-(5.14) and the incremental limits

    l_{i1,k-1} - v_i T <= l_{i1,k} <= l_{i1,k-1} + v_i T,   i = 1, 2, 3,

with v_i the largest feasible rate of the prismatic actuators [m/s] and T the
sampling period [s]. Here the criterion is any scalar the model provides
(``criteria``, ``criterion(name, q)``; parameter ``criterion``, default
"det_A"); the equations are the step's f(q) = x_d and g(q) = 0; the incremental
limits apply to every active prismatic joint with v = ``max_rate`` [m/s] and
T = problem.dt, intersected with the joint limits. The sense is fixed once per
scenario, at the first step, from the sign of the criterion at the state the
scenario starts in (``sense`` = "auto"; "min" or "max" force it).

Each step is SciPy SLSQP from the previous configuration, the criterion's
gradient by central differences (relative step ``fd_step``), all 2n points in
one numpy batch. The objective SLSQP sees is divided by max(1, |H(q_{k-1})|).
"""

from __future__ import annotations

import numpy as np

from rrbench.errors import ConfigError
from rrbench.manipulator import Manipulator
from rrbench.method import METHODS, Method, StepResult
from rrbench.params import ITERATIONS, POSITIVE, TOLERANCE, Options, Param, Text
from rrbench.problem import StepProblem

SENSES = ("auto", "min", "max")


def criterion_gradient(
    model: Manipulator, name: str, q: np.ndarray, relative_step: float = 1e-6
) -> np.ndarray:
    """dH/dq of the model's criterion ``name`` at ``q`` (shape (n,)) by central differences."""
    q = np.asarray(q, dtype=float)
    step = relative_step * np.maximum(1.0, np.abs(q))
    offsets = np.diag(step)
    values = np.asarray(model.criterion(name, np.concatenate([q + offsets, q - offsets])))
    n = len(q)
    return (values[:n] - values[n:]) / (2.0 * step)


@METHODS.register
class SingularityAvoidance(Method):
    """Extremise a model criterion (det A) per step under incremental actuator limits."""

    name = "singularity-avoidance"
    description = "local extremum of a model criterion (det A) under incremental limits (5.2)"
    levels = ("position",)
    parameters = {
        "criterion": Param("det_A", Text()),
        "max_rate": Param(1.0, POSITIVE),
        "sense": Param("auto", Options(SENSES)),
        "fd_step": Param(1e-6, TOLERANCE),
        "ftol": Param(1e-10, TOLERANCE),
        "maxiter": Param(200, ITERATIONS),
        "constraint_tol": Param(1e-7, TOLERANCE),
    }

    def setup(self, model: Manipulator) -> None:
        """Check the criterion and the sense; the sign of "auto" is fixed at the first step."""
        super().setup(model)
        name = self.params["criterion"]
        if name not in model.criteria:
            raise ConfigError(
                f"{self.name}[criterion]",
                f"{model.name} has no criterion {name!r}",
                model.criteria,
            )
        self.sign: float | None = {"min": 1.0, "max": -1.0}.get(self.params["sense"])

    def incremental_bounds(self, problem: StepProblem) -> tuple[np.ndarray, np.ndarray]:
        """Joint limits intersected with q_{k-1} -/+ v T on the active prismatic joints."""
        model = problem.model
        lower, upper = problem.lower.copy(), problem.upper.copy()
        reach = self.params["max_rate"] * problem.dt
        for i in model.active:
            if model.joints[i].kind == "prismatic":
                lower[i] = max(lower[i], problem.q[i] - reach)
                upper[i] = min(upper[i], problem.q[i] + reach)
        return lower, upper

    def step(self, problem: StepProblem) -> StepResult:
        from scipy.optimize import Bounds, minimize

        model, name = problem.model, self.params["criterion"]
        h_prev = float(model.criterion(name, problem.q))
        if getattr(self, "sign", None) is None:
            # det(A) < 0 at the start: minimise; > 0: maximise (section 5.2)
            self.sign = 1.0 if h_prev < 0 else -1.0
        sign = float(self.sign)
        lower, upper = self.incremental_bounds(problem)
        if np.any(lower > upper):
            return StepResult(
                problem.u0, False, message="the incremental limits leave the joint limits"
            )
        u0 = np.clip(problem.u0, lower, upper)
        scale = sign / max(1.0, abs(h_prev))
        fd_step = self.params["fd_step"]
        counter = {"values": 0}

        def cost(q: np.ndarray) -> float:
            counter["values"] += 1
            return scale * float(model.criterion(name, q))

        def gradient(q: np.ndarray) -> np.ndarray:
            counter["values"] += 2 * len(q)
            return scale * criterion_gradient(model, name, q, fd_step)

        result = minimize(
            cost,
            u0,
            jac=gradient,
            method="SLSQP",
            bounds=Bounds(lower, upper),
            constraints=[{"type": "eq", "fun": problem.equality, "jac": problem.equality_jacobian}],
            options={"ftol": self.params["ftol"], "maxiter": self.params["maxiter"]},
        )
        q = np.asarray(result.x, dtype=float)
        residual = float(np.max(np.abs(problem.equality(q)))) if q.size else 0.0
        converged = bool(result.success) and residual <= self.params["constraint_tol"]
        sense = "minimised" if sign > 0 else "maximised"
        h = float(model.criterion(name, q))
        message = f"{name} {sense}: {h_prev:.6g} -> {h:.6g}; {result.message}"
        if not converged:
            message += f" (constraint residual {residual:.3g})"
        return StepResult(q, converged, int(result.get("nit", 0)), counter["values"], message)
