"""Acceleration-level reference: the total-power problem as the linear program it is.

At step k, at the state (q_k, qd_k), the total actuator power (7.108)

    P(qdd) = tau_a . qd_a = qd_a^T W^T (M qdd + C qd + G) = c^T qdd + const,
    c = M W qd_a  [N s, N m s]  (the TotalPower objective's gradient),

is affine in the accelerations, and the constraints A qdd = b (the second
derivative of the kinematics, with feedback if any) and the bounds (7.119)-(7.120)

    (q_min - q_k - 2 qd_k dt)/dt^2 <= qdd <= (q_max - q_k - 2 qd_k dt)/dt^2

are linear: minimising P is a linear program, whose optimum sits on a vertex of
the bounds (bang-bang accelerations). Its vertices (r = n - rank(A) bounds held)
are solved as one numpy batch and the least-cost one whose KKT residuals certify
it is the optimum (:func:`~rrbench.methods._convex.solve_box_qp`); the tie-break below is
solved the same way. Where either cannot certify a point (an unbounded or
degenerate LP), cvxpy with Clarabel solves the step, the problem built once per
scenario with Parameters (DPP), and the message says so (``solver=clarabel``:
Clarabel only). A step whose box is empty is ``converged=False``, "infeasible".
A step whose LP is unbounded (too few finite bounds) or infeasible is reported
with that status and ``converged=False``.

Tie-break. Where the LP's optimum is not unique -- at rest (qd = 0, as at the
start of every chapter 9 trajectory) c = 0 and every feasible qdd is optimal --
the answer is the optimal qdd of least acceleration energy 1/2 qdd^T M qdd, by
a second stage: the optimal face is the feasible set with every bound whose LP
multiplier exceeds ``dual_tol`` held at that bound (the LP is solved with c
scaled to |c|_inf = 1; the multipliers are those of the exact vertex the
solver's answer polishes to, or else Clarabel's, which are strictly
complementary; at rest, c = 0, the face is the whole feasible set); the QP
min 1/2 qdd^T M qdd over that face is solved by active-set exchanges from the
exact vertex, or else by Clarabel, and polished to its exact KKT point (see
``qp-velocity``). The face's answer is only accepted if its
power is within 1e-9 max(1, |P|) of the LP's optimum; otherwise the LP vertex is
returned. Clarabel may stop at its iteration limit on an unbounded LP; a
descent ray of the recession cone then reports the step as unbounded.
"""

from __future__ import annotations

import numpy as np

from rrbench.manipulator import Manipulator
from rrbench.method import METHODS, Method, StepResult
from rrbench.methods._convex import (
    SOLVERS,
    BoxQP,
    Polished,
    active_set_polish,
    clarabel_failure,
    describe_active,
    empty_box_result,
    mass_factor,
    solve_box_qp,
    solved,
)
from rrbench.params import TOLERANCE, Options, Param
from rrbench.problem import StepProblem


@METHODS.register
class LPAcceleration(Method):
    """min c^T qdd s.t. A qdd = b and the acceleration bounds; least-M-norm among the optima."""

    name = "lp-acceleration"
    description = "total-power LP (7.108), (7.119)-(7.120) by cvxpy/Clarabel: exact reference"
    levels = ("acceleration",)
    references = {"acceleration": ("power",)}
    parameters = {
        "dual_tol": Param(1e-7, TOLERANCE),
        "solver": Param("active-set", Options(SOLVERS)),
    }

    def setup(self, model: Manipulator) -> None:
        """Build the parametrised LP and the tie-break QP once."""
        super().setup(model)
        self.lp = BoxQP.for_model(model, quadratic=False, linear=True)
        self.tie_break = BoxQP.for_model(model, quadratic=True, linear=False)
        self.recession = BoxQP.for_model(model, quadratic=False, linear=True)

    def step(self, problem: StepProblem) -> StepResult:
        refused = empty_box_result(problem)
        if refused is not None:
            return refused
        if self.params["solver"] == "clarabel":
            return self._clarabel_step(problem)
        model, n = problem.model, problem.n
        c = problem.cost_gradient(problem.u0)
        size = float(np.max(np.abs(c)))
        lower, upper = problem.lower.copy(), problem.upper.copy()
        vertex, note = None, "at rest (c = 0): every feasible qdd is optimal"
        if size > 0:
            lp = solve_box_qp(np.zeros((n, n)), c / size, problem.A, problem.b, lower, upper)
            if not lp.certified:
                out = self._clarabel_step(problem)
                message = f"active-set LP uncertified ({lp.note}), Clarabel fallback: "
                return StepResult(
                    out.solution, out.converged, out.iterations, 0, message + out.message
                )
            vertex = lp.u
            note = f"LP vertex {describe_active(model, lp.active)} (KKT-certified, {lp.note})"
            lower, upper = self._optimal_face(lp, lower, upper)
        mass = model.mass_matrix(problem.q)
        least = solve_box_qp(mass, np.zeros(n), problem.A, problem.b, lower, upper)
        if not least.certified:
            out = self._clarabel_step(problem)
            message = f"active-set tie-break uncertified ({least.note}), Clarabel fallback: "
            return StepResult(out.solution, out.converged, out.iterations, 0, message + out.message)
        return self._tie_broken(problem, c, vertex, least, note, 1)

    def _optimal_face(
        self, polished: Polished, lower: np.ndarray, upper: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The bounds with a multiplier above ``dual_tol`` held at their values (copies)."""
        n, tol = len(lower), self.params["dual_tol"]
        binding = [
            i for i, mu in zip(polished.active, polished.multipliers, strict=True) if mu > tol
        ]
        at_lower = np.isin(np.arange(n), [i for i, side in binding if side == "lower"])
        at_upper = np.isin(np.arange(n), [i for i, side in binding if side == "upper"])
        lower, upper = lower.copy(), upper.copy()
        upper[at_lower] = lower[at_lower]
        lower[at_upper] = upper[at_upper]
        return lower, upper

    def _clarabel_step(self, problem: StepProblem) -> StepResult:
        """The step by Clarabel (``solver=clarabel``, and the fallback): LP, polish, tie-break."""
        model, n = problem.model, problem.n
        c = problem.cost_gradient(problem.u0)
        size = float(np.max(np.abs(c)))
        lower, upper = problem.lower.copy(), problem.upper.copy()
        iterations, note = 0, "at rest (c = 0): every feasible qdd is optimal"
        vertex, polished = None, None
        if size > 0:
            # c / |c|: the same optimal set, with multipliers of order one
            lp = self.lp.solve(problem.A, problem.b, problem.lower, problem.upper, c=c / size)
            iterations = lp.iterations
            if not solved(lp.status) or lp.u is None:
                return self._failed(problem, lp.status, c, iterations)
            polished = active_set_polish(
                np.zeros((n, n)), c / size, problem.A, problem.b, lower, upper, lp.u
            )
            vertex = polished.u
            tol = self.params["dual_tol"]
            if polished.certified:
                note = f"LP vertex {describe_active(model, polished.active)} (KKT-certified)"
                # the optimal face: the bounds with a positive multiplier stay at their bounds
                lower, upper = self._optimal_face(polished, lower, upper)
            else:
                note = f"LP {lp.status} in {lp.iterations} iterations (uncertified)"
                # an interior-point solution is strictly complementary: its multipliers do
                at_lower, at_upper = lp.lower_dual > tol, lp.upper_dual > tol
                at_upper &= ~at_lower
                upper[at_lower] = lower[at_lower]
                lower[at_upper] = upper[at_upper]
        mass = model.mass_matrix(problem.q)
        zeros = np.zeros(n)
        if polished is not None and polished.certified:
            # from the exact vertex, exchanges over the face usually reach its least-M-norm point
            least = active_set_polish(mass, zeros, problem.A, problem.b, lower, upper, vertex)
            if least.certified:
                return self._tie_broken(problem, c, vertex, least, note, iterations)
        face = self.tie_break.solve(problem.A, problem.b, lower, upper, R=mass_factor(mass))
        iterations += face.iterations
        if not solved(face.status) or face.u is None:
            if vertex is None:
                return self._failed(problem, face.status, c, iterations)
            note += f"; tie-break QP {face.status}, LP vertex kept"
            return StepResult(vertex, converged=True, iterations=iterations, message=note)
        least = active_set_polish(mass, zeros, problem.A, problem.b, lower, upper, face.u)
        return self._tie_broken(problem, c, vertex, least, note, iterations)

    @staticmethod
    def _tie_broken(
        problem: StepProblem,
        c: np.ndarray,
        vertex: np.ndarray | None,
        least: Polished,
        note: str,
        iterations: int,
    ) -> StepResult:
        """The face's least-M-norm point if its power is the LP optimum, else the vertex."""
        if vertex is not None:
            tolerance = 1e-9 * max(1.0, abs(float(problem.cost(vertex))))
            if not float(c @ least.u) <= float(c @ vertex) + tolerance:
                note += "; tie-break left the optimal face, LP vertex kept"
                return StepResult(vertex, converged=True, iterations=iterations, message=note)
        kind = "KKT-certified" if least.certified else "uncertified"
        note += f"; least-M-norm optimum ({kind})"
        return StepResult(least.u, converged=True, iterations=iterations, message=note)

    def _failed(
        self, problem: StepProblem, status: str, c: np.ndarray, iterations: int
    ) -> StepResult:
        """converged=False with Clarabel's status, or "unbounded" when a descent ray exists.

        Clarabel can stop at its iteration limit on an unbounded LP instead of
        certifying it; a recession direction d (A d = 0, d in the bounds' recession
        cone, |d| <= 1) with c.d < 0 settles it.
        """
        if status.split(" ")[0] not in ("infeasible", "unbounded") and np.any(c):
            lower = np.where(np.isfinite(problem.lower), 0.0, -1.0)
            upper = np.where(np.isfinite(problem.upper), 0.0, 1.0)
            size = float(np.max(np.abs(c)))
            ray = self.recession.solve(
                problem.A, np.zeros(len(problem.b)), lower, upper, c=c / size
            )
            if solved(ray.status) and ray.u is not None and float(c @ ray.u) < -1e-9 * size:
                status = f"unbounded (descent ray c.d = {float(c @ ray.u):.3g}; Clarabel: {status})"
        return clarabel_failure(problem, status, iterations)
