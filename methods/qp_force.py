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
solve of ``qp-velocity`` (:func:`~methods._convex.active_set_polish`), started
from the equality-constrained optimum; where its exchanges do not certify a point
(the free optimum violating more bounds than there are free directions, as with
drive limits), by enumerating the active sets of at most r = n - rank(A) bounds
(:func:`enumerate_active_sets`); the KKT certificate (feasibility and multiplier
signs) makes the answer exact. Should neither certify a point, Clarabel solves
the QP (built once, DPP) and the active set it finds is polished in turn; the
message says which, and whether the answer is certified.
The objective is scaled by 1/max|H| for the solves (the optimum does not change).
"""

from __future__ import annotations

import numpy as np

from bench.manipulator import Manipulator
from bench.method import METHODS, Method, StepResult
from bench.problem import StepProblem
from methods._convex import (
    BoxQP,
    active_set_polish,
    describe_active,
    mass_factor,
    solve_and_polish,
)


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
        a, b, n = problem.A, problem.b, problem.n
        rows = a.shape[0]
        kkt = np.block([[hessian, a.T], [a, np.zeros((rows, rows))]])
        try:
            start = np.linalg.solve(kkt, np.concatenate([-linear, b]))[:n]
        except np.linalg.LinAlgError:
            start = np.linalg.lstsq(a, b, rcond=None)[0]
        lower, upper = problem.lower, problem.upper
        polished = active_set_polish(hessian, linear, a, b, lower, upper, start, active_tol=-np.inf)
        tried = 1
        if not polished.certified:
            found, tried = enumerate_active_sets(hessian, linear, a, b, lower, upper)
            if found is not None:
                polished = active_set_polish(hessian, linear, a, b, lower, upper, found)
        if polished.certified:
            active = describe_active(problem.model, polished.active)
            note = f"active-set KKT solve ({tried} sets); KKT-certified ({active})"
            return StepResult(polished.u, converged=True, iterations=tried, message=note)
        return solve_and_polish(self.qp, problem, hessian, mass_factor(hessian), linear)


def enumerate_active_sets(
    hessian: np.ndarray,
    linear: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    limit: int = 512,
) -> tuple[np.ndarray | None, int]:
    """The KKT point of min 1/2 u^T H u + c^T u, A u = b, lower <= u <= upper, by enumeration.

    With r = n - rank(A) free directions at most r bounds (on distinct joints) are
    active at a vertex-free optimum of a problem that is strictly convex on the null
    space of A; every such set, by size, is solved as an equality-constrained KKT
    system and the first whose point is feasible (1e-10 relative) with bound
    multipliers of the right signs (1e-9 relative slack) is the optimum. Returns
    (point or None, number of sets solved); gives up (None) after ``limit`` sets.
    """
    from itertools import combinations, product

    n, rows = len(linear), a.shape[0]
    free_dims = n - int(np.linalg.matrix_rank(a))
    bounded = [i for i in range(n) if np.isfinite(lower[i]) or np.isfinite(upper[i])]
    lower_scale = np.where(np.isfinite(lower), 1.0 + np.abs(lower), 1.0)
    upper_scale = np.where(np.isfinite(upper), 1.0 + np.abs(upper), 1.0)
    g_scale = max(1.0, float(np.max(np.abs(linear))))
    eye, tried = np.eye(n), 0
    for size in range(min(free_dims, len(bounded)) + 1):
        for joints in combinations(bounded, size):
            sides = [
                [s for s, v in (("lower", lower[j]), ("upper", upper[j])) if np.isfinite(v)]
                for j in joints
            ]
            for chosen in product(*sides):
                tried += 1
                if tried > limit:
                    return None, tried - 1
                pairs = zip(joints, chosen, strict=True)
                rhs = [lower[j] if side == "lower" else upper[j] for j, side in pairs]
                e_mat = np.concatenate([a, eye[list(joints)]]) if joints else a
                k = len(e_mat)
                kkt = np.block([[hessian, e_mat.T], [e_mat, np.zeros((k, k))]])
                try:
                    sol = np.linalg.solve(kkt, np.concatenate([-linear, b, rhs]))
                except np.linalg.LinAlgError:
                    continue
                x, nu = sol[:n], sol[n + rows :]
                with np.errstate(invalid="ignore"):
                    below = np.where(np.isfinite(lower), (lower - x) / lower_scale, -np.inf)
                    above = np.where(np.isfinite(upper), (x - upper) / upper_scale, -np.inf)
                below[list(joints)] = above[list(joints)] = -np.inf
                # KKT: H x + c + A^T l + E^T nu = 0; a lower bound's nu <= 0, an upper's >= 0
                signs = np.array([1.0 if side == "lower" else -1.0 for side in chosen])
                sign_ok = not joints or np.max(signs * nu) / g_scale <= 1e-9
                if max(np.max(below), np.max(above)) <= 1e-10 and sign_ok:
                    return x, tried
    return None, tried
