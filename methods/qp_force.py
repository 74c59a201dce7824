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
2 qdd_a^T M_a qdd_a): the optimum is unique. It is found by the active-set KKT
solve of ``qp-velocity`` (:func:`~methods.qp_velocity.active_set_polish`), started
from the equality-constrained optimum; its KKT certificate (feasibility and
multiplier signs) makes the answer exact. Should the exchanges not certify a
point, Clarabel solves the QP (built once, DPP) and the active set it finds is
polished in turn; the message says which, and whether the answer is certified.
The objective is scaled by 1/max|H| for the solves (the optimum does not change).
"""

from __future__ import annotations

import numpy as np

from bench.manipulator import Manipulator
from bench.method import METHODS, Method, StepResult
from bench.objectives import Objective
from bench.problem import StepProblem
from bench.trajectory import TaskTrajectory
from methods.qp_velocity import BoxQP, active_set_polish, describe_active, mass_factor, solved


@METHODS.register
class QPForce(Method):
    """min 1/2 qdd^T H qdd + c^T qdd s.t. A qdd = b and the bounds: the objective's own QP."""

    name = "qp-force"
    description = (
        "exact QP of the quadratic effort criteria (force norms) at the acceleration level"
    )
    levels = ("acceleration",)
    references = {"acceleration": ("force-norm", "inertia-force-norm")}
    parameters = {}

    def setup(
        self,
        model: Manipulator,
        level: str,
        objective: Objective,
        trajectory: TaskTrajectory,
        rng: np.random.Generator,
    ) -> None:
        """The fallback QP, built once (canonicalised only if it is ever needed)."""
        super().setup(model, level, objective, trajectory, rng)
        rows = model.task_dim + model.n_loops
        self.qp = BoxQP(model.n_joints, rows, quadratic=True, linear=True)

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
        a, b, n = problem.A, problem.b, problem.n
        rows = a.shape[0]
        kkt = np.block([[hessian, a.T], [a, np.zeros((rows, rows))]])
        try:
            start = np.linalg.solve(kkt, np.concatenate([-linear, b]))[:n]
        except np.linalg.LinAlgError:
            start = np.linalg.lstsq(a, b, rcond=None)[0]
        polished = active_set_polish(
            hessian, linear, a, b, problem.lower, problem.upper, start, active_tol=0.0
        )
        if polished.certified:
            active = describe_active(problem.model, polished.active)
            note = f"active-set KKT solve; KKT-certified ({active})"
            return StepResult(polished.u, converged=True, iterations=1, message=note)
        answer = self.qp.solve(a, b, problem.lower, problem.upper, R=mass_factor(hessian), c=linear)
        if not solved(answer.status) or answer.u is None:
            return StepResult(
                np.asarray(problem.u0, float),
                converged=False,
                iterations=answer.iterations,
                message=f"Clarabel: {answer.status}",
            )
        polished = active_set_polish(hessian, linear, a, b, problem.lower, problem.upper, answer.u)
        note = f"Clarabel {answer.status} in {answer.iterations} iterations"
        if polished.certified:
            note += f"; KKT-certified ({describe_active(problem.model, polished.active)})"
            return StepResult(
                polished.u, converged=True, iterations=answer.iterations, message=note
            )
        note += "; active-set polishing failed, solver's point kept"
        return StepResult(answer.u, converged=True, iterations=answer.iterations, message=note)
