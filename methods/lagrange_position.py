"""The Lagrange multiplier method of thesis section 5.2 (ref. [10]): Z h = 0 with the kinematics.

With F(q) = 0 the constraints of the step and H(q) the criterion, the Lagrangian
L = lambda^T F + H (5.2) is stationary where J^T lambda = -h (5.3)-(5.5), with
J = dF/dq and h = grad H. Choosing m' independent columns of J (the rows of
(5.6) that (5.7) inverts) eliminates lambda (5.8) and leaves the n - m'
equations (5.9)-(5.11)

    Z h = 0,   Z = [J_{n-m'} J_{m'}^-1 : -I_{n-m'}],

where J_{m'} = (columns of J chosen)^T and J_{n-m'} = (the other columns)^T, so
Z J^T = 0: the rows of Z span the null space of J and Z h is the gradient
projected on the self-motion directions. Together with F(q) = 0 these are n
equations in the n joints, solved here by Newton's method warm-started from the
previous step:

- F(q) = [f(q) - x_d; g(q)] (7.49)-(7.54), the m task and k loop-closure
  equations, so m' = m + k and J = [f_q; g_q], (m + k) x n, over all joints;
- h = problem.cost_gradient(q), the scenario objective's gradient;
- the m' columns are chosen by QR with column pivoting (scipy.linalg.qr) at the
  warm start, not the first m' as (5.7) suggests, and chosen again only if the
  chosen block becomes ill-conditioned (reciprocal condition below 1e-10);
- the Newton matrix is [J; d(Z h)/dq], with d(Z h)/dq by central differences of
  Z h, all 2n points in one numpy batch (relative step ``fd_step``); a step is
  capped at ``max_step`` [rad or m] in its largest joint and backtracked
  (halving, down to 2^-10) until ||[F; Z h / s]|| decreases, s = max(1,
  ||h(q0)||_inf); a failed line search ends the step unconverged;
- every iterate (and the warm start) is corrected back onto F = 0 by at most four
  minimum-norm Gauss-Newton steps q <- q - J^+ F: the F rows of an
  ill-conditioned Newton matrix would otherwise drift.

Convergence: ||F||_inf <= ``constraint_tol`` [m] and ||Z h||_inf <= ``tol`` * s
[objective units per joint unit], then one more Newton step, kept if it lowers
the residual (with an exact gradient Z h then falls to the rounding level). An
objective whose gradient is itself a finite difference, such as the static force
norm, has a noise floor above ``tol`` s: a line search that stalls with
||Z h||_inf <= ``stall_tol`` * s counts as converged, and the message says so.
At the solution d(Z h)/dq Z^T = Z (grad^2 L) Z^T is the reduced Hessian; the
message says whether the stationary point is a minimum, a maximum or a saddle
(the method, like its source, finds stationary points, not minima). As in the
source, inequality constraints (joint limits) are ignored; the framework's
metrics report violations.

(Equivalently one could solve [grad H + J^T lambda = 0; F = 0] for (q, lambda);
the Z h form is the thesis's, with lambda eliminated.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rrbench.method import METHODS, Method, StepResult
from rrbench.params import ITERATIONS, TOLERANCE, Interval, Param
from rrbench.problem import StepProblem

#: Re-pivot when the chosen m' x m' block's reciprocal condition number falls below this.
MIN_RCOND = 1e-10


@dataclass(frozen=True)
class Pivot:
    """The m' independent columns of J (``independent``) and the others (``dependent``)."""

    independent: np.ndarray
    dependent: np.ndarray


def choose_columns(jacobian: np.ndarray) -> Pivot | None:
    """m' independent columns of the m' x n ``jacobian`` by QR with column pivoting.

    None when the Jacobian is rank-deficient (|R_{m'm'}| <= 1e-12 |R_11|): a
    singular configuration, where (5.8) does not exist.
    """
    from scipy.linalg import qr

    rows = jacobian.shape[0]
    r, perm = qr(jacobian, mode="r", pivoting=True)
    diagonal = np.abs(np.diag(r))
    if rows and not diagonal[rows - 1] > 1e-12 * diagonal[0]:
        return None
    return Pivot(independent=np.sort(perm[:rows]), dependent=np.sort(perm[rows:]))


def projection_matrix(jacobian: np.ndarray, pivot: Pivot) -> np.ndarray:
    """Z = [J_{n-m'} J_{m'}^-1 : -I] of (5.11) in the joint order, shape (..., n - m', n)."""
    a = jacobian[..., :, pivot.independent]  # (..., m', m'), J_{m'} = a^T
    b = jacobian[..., :, pivot.dependent]  # (..., m', n - m'), J_{n-m'} = b^T
    n = jacobian.shape[-1]
    z = np.zeros(jacobian.shape[:-2] + (len(pivot.dependent), n))
    # J_{n-m'} J_{m'}^-1 = b^T a^-T = (a^-1 b)^T
    z[..., :, pivot.independent] = np.swapaxes(np.linalg.solve(a, b), -1, -2)
    z[..., :, pivot.dependent] = -np.eye(len(pivot.dependent))
    return z


def projected_gradient(problem: StepProblem, q: np.ndarray, pivot: Pivot) -> np.ndarray:
    """Z h of (5.10)-(5.11) at ``q`` (batched over leading axes), shape (..., n - m')."""
    z = projection_matrix(problem.equality_jacobian(q), pivot)
    return np.einsum("...ij,...j->...i", z, problem.cost_gradient(q))


@METHODS.register
class LagrangePosition(Method):
    """Newton's method on [F(q); Z h(q)] = 0 (5.1), (5.11), warm-started."""

    name = "lagrange-position"
    description = "Lagrange multiplier method, Z h = 0 with the kinematics (5.1)-(5.11), Newton"
    levels = ("position",)
    parameters = {
        "tol": Param(1e-10, TOLERANCE),
        "constraint_tol": Param(1e-10, TOLERANCE),
        "max_iter": Param(30, ITERATIONS),
        "stall_tol": Param(1e-6, Interval(float, 0.0, 1.0)),
        "max_step": Param(0.5, Interval(float, 0.0, 1e3, closed="right")),
        "fd_step": Param(1e-6, TOLERANCE),
    }

    def step(self, problem: StepProblem) -> StepResult:
        n = problem.n
        tol, ctol = self.params["tol"], self.params["constraint_tol"]
        max_step, stall = self.params["max_step"], self.params["stall_tol"]
        q = self._restore(problem, np.array(problem.u0, dtype=float))
        pivot = choose_columns(problem.equality_jacobian(q))
        if pivot is None:
            return StepResult(q, False, message="J = dF/dq is rank-deficient at the warm start")
        m = len(pivot.independent)
        scale = max(1.0, float(np.max(np.abs(problem.cost_gradient(q)))))

        def residual(x: np.ndarray) -> np.ndarray:
            return np.concatenate([problem.equality(x), projected_gradient(problem, x, pivot)])

        def merit(res: np.ndarray) -> float:
            return float(np.linalg.norm(np.concatenate([res[:m], res[m:] / scale])))

        def solved(res: np.ndarray) -> bool:
            zh = np.max(np.abs(res[m:])) if n > m else 0.0
            return bool(np.max(np.abs(res[:m])) <= ctol and zh <= tol * scale)

        def newton_step(x: np.ndarray, res: np.ndarray) -> np.ndarray:
            jac = self._newton_matrix(problem, x, pivot)
            # rows equilibrated (metres against objective units), then least squares
            # truncated at rcond 1e-12: the degenerate stationary points of flat
            # objectives (the p-norm of 5.3 at mid-range) make the matrix singular
            rows = np.max(np.abs(jac), axis=1, keepdims=True)
            rows = np.where(rows > 0, rows, 1.0)
            dx = np.linalg.lstsq(jac / rows, -res / rows[:, 0], rcond=1e-12)[0]
            longest = float(np.max(np.abs(dx)))
            return dx * (max_step / longest) if longest > max_step else dx

        r = residual(q)
        iterations, failure, stalled = 0, "", False
        while not solved(r):
            if iterations == self.params["max_iter"]:
                failure = "iteration limit"
                break
            if not np.all(np.isfinite(r)):
                failure = "non-finite F or Z h"
                break
            dq = newton_step(q, r)
            iterations += 1
            alpha, current = 1.0, merit(r)
            while alpha >= 2.0**-10:
                trial = self._restore(problem, q + alpha * dq)
                r_trial = residual(trial)
                if merit(r_trial) <= (1.0 - 1e-4 * alpha) * current:
                    break
                alpha *= 0.5
            else:
                if np.max(np.abs(r[:m])) <= ctol and np.max(np.abs(r[m:])) <= stall * scale:
                    stalled = True  # at the noise floor of a finite-difference gradient
                else:
                    failure = "line search failed"
                break
            q, r = trial, r_trial
            a = problem.equality_jacobian(q)[:, pivot.independent]
            if 1.0 / np.linalg.cond(a) < MIN_RCOND:
                repivot = choose_columns(problem.equality_jacobian(q))
                if repivot is None:
                    failure = "J became rank-deficient"
                    break
                pivot = repivot
                r = residual(q)
        converged = not failure
        if converged and iterations and not stalled:
            # one more full step at the solution: Z h falls to the rounding level where the
            # gradient is exact; kept only if it lowers the residual
            trial = self._restore(problem, q + newton_step(q, r))
            r_trial = residual(trial)
            if solved(r_trial) and merit(r_trial) < merit(r):
                q, r = trial, r_trial
        f_norm = float(np.max(np.abs(r[:m])))
        zh_norm = float(np.max(np.abs(r[m:]))) if n > m else 0.0
        kind = self._classify(problem, q, pivot) if converged else f"not stationary ({failure})"
        if stalled:
            kind += " (line search stalled within stall_tol)"
        names = ", ".join(problem.model.joint_names[i] for i in pivot.independent)
        message = (
            f"{kind} after {iterations} Newton iterations: |F| {f_norm:.2g}, |Zh| {zh_norm:.2g} "
            f"(columns eliminated: {names})"
        )
        return StepResult(q, converged, iterations, problem.gradient_evaluations, message)

    def _restore(self, problem: StepProblem, q: np.ndarray) -> np.ndarray:
        """Minimum-norm Gauss-Newton corrections q <- q - J^+ F(q) (at most 4) onto F = 0."""
        target = 0.01 * self.params["constraint_tol"]
        for _ in range(4):
            f = problem.equality(q)
            if not np.all(np.isfinite(f)) or np.max(np.abs(f)) <= target:
                break
            q = q - np.linalg.lstsq(problem.equality_jacobian(q), f, rcond=None)[0]
        return q

    def _newton_matrix(self, problem: StepProblem, q: np.ndarray, pivot: Pivot) -> np.ndarray:
        """[J; d(Z h)/dq], the second block by central differences in one batch."""
        n = problem.n
        step = self.params["fd_step"] * np.maximum(1.0, np.abs(q))
        offsets = np.diag(step)
        points = np.concatenate([q + offsets, q - offsets])
        zh = projected_gradient(problem, points, pivot)
        d_zh = ((zh[:n] - zh[n:]) / (2.0 * step[:, None])).T
        return np.concatenate([problem.equality_jacobian(q), d_zh])

    def _classify(self, problem: StepProblem, q: np.ndarray, pivot: Pivot) -> str:
        """Minimum, maximum or saddle, by the reduced Hessian Z (grad^2 L) Z^T = d(Z h)/dq Z^T."""
        m = len(pivot.independent)
        if problem.n == m:
            return "stationary point (no redundancy)"
        jac = self._newton_matrix(problem, q, pivot)
        z = projection_matrix(problem.equality_jacobian(q), pivot)
        reduced = jac[m:] @ z.T
        eig = np.linalg.eigvalsh(0.5 * (reduced + reduced.T))
        small = 1e-8 * max(1.0, float(np.max(np.abs(eig))))
        if np.all(eig > small):
            return "minimum"
        if np.all(eig < -small):
            return "maximum"
        if np.any(eig > small) and np.any(eig < -small):
            return "saddle"
        return "degenerate stationary point"
