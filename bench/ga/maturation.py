"""Maturation of chromosomes: the local constrained optimizers of thesis section 8.2, batched.

The problem of a step, as a maturer sees it, is a :class:`NonlinearProgram`:

    minimise f(x)  subject to  h_i(x) = 0 (i = 1..l),  lower <= x <= upper,

the bounds being the inequalities g(x) = [x - upper; lower - x] <= 0 (only the
finite ones count). Every function takes a batch of points of shape (B, n), one
per chromosome, and the maturers work on the whole batch at once: penalties,
multipliers and damping are arrays with one entry per chromosome, and a
chromosome that has converged drops out of the batch.

Two maturers, as the thesis states them:

- :func:`~rrbench.ga.alag.alag` -- the augmented-Lagrangian (ALAG) penalty method,

      F_ALAG(x, u, v) = f + sum_i v_i h_i + sum_i mueq_i h_i^2
                        + sum_j muineq_j max(g_j + u_j / (2 muineq_j), 0)^2
                        - sum_j u_j^2 / (4 muineq_j),

  VIOL(x) = max(|h_i(x)|, |max(g_j(x), -u_j / (2 muineq_j))|). Inner loop: minimise F_ALAG in x;
  stop with a KKT point when VIOL <= tolerance; if VIOL <= VIOL_prev / 4 update
  the multipliers, v_i += 2 mueq_i h_i and u_j += max(2 muineq_j g_j, -u_j), else
  multiply by 10 the penalty of every constraint whose violation exceeds
  VIOL_prev / 4 and repeat the inner loop. The inner unconstrained problem is
  solved by :func:`~rrbench.ga.alag.levenberg_marquardt`.
- :func:`~rrbench.ga.msqp.msqp` -- the merit-function SQP (MSQP): the QP subproblem (8.19) with
  the Hessian of the Lagrangian replaced by a positive definite B_k, a golden-
  section line search on the absolute-value penalty
  F_E = f + mu (sum max(0, g_j) + sum |h_i|), mu >= max(u_j, |v_i|), and the
  damped BFGS update of B_k given in the thesis after [14]. The QP subproblem is
  solved exactly where it can be (:func:`~rrbench.ga.msqp.qp_active_set`, its KKT system with an
  active set of bounds), else -- linearised constraints that contradict the
  bounds, far from feasibility -- by :func:`~rrbench.ga.alag.alag` with its exact Hessian B_k, whose
  penalised compromise is then the step.

The model layer derives first derivatives only (gradients and Jacobians); the
second derivatives the Levenberg-Marquardt step needs are forward differences
of those derived gradients, the Hessian of the Lagrangian f + lambda . h with
lambda held fixed, evaluated in one batch of n + 1 points per chromosome (the
gradient itself is exact, so the accuracy of a KKT point does not depend on it).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

Array = np.ndarray

#: Golden-section ratio alpha of the thesis (0.618...).
GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


class NonlinearProgram:
    """minimise f(x) s.t. h(x) = 0, lower <= x <= upper, every function batched over (B, n).

    ``objective`` (B, n) -> (B,), ``gradient`` -> (B, n), ``equality`` -> (B, l),
    ``equality_jacobian`` -> (B, l, n) (or (l, n) when constant); ``lower``/``upper``
    of shape (n,), or (B, n) with the same entries finite in every row, -inf/inf
    where unbounded. The finite bounds are the m inequalities g(x) = [x_U - upper_U;
    lower_L - x_L] <= 0, with the constant gradients ``bound_jacobian`` (m, n).
    ``linear_equality`` says that h is affine (constant Jacobian, no curvature).
    ``hessian(x, lam)``, when given, is the exact Hessian of the Lagrangian
    f + lam . h, (B, n, n); otherwise it is the forward difference of the gradient
    of the Lagrangian with relative step ``fd_step``, symmetrised.
    """

    def __init__(
        self,
        objective: Callable[[Array], Array],
        gradient: Callable[[Array], Array],
        equality: Callable[[Array], Array],
        equality_jacobian: Callable[[Array], Array],
        lower: Array,
        upper: Array,
        linear_equality: bool = False,
        hessian: Callable[[Array, Array], Array] | None = None,
        fd_step: float = 1e-7,
    ) -> None:
        self.objective = objective
        self.gradient = gradient
        self.equality = equality
        self.equality_jacobian = equality_jacobian
        self.linear_equality = linear_equality
        self.hessian = hessian
        self.fd_step = fd_step
        lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
        self.n = int(lower.shape[-1])
        self.upper_index = _finite_columns(upper)
        self.lower_index = _finite_columns(lower)
        self.upper_bound = upper[..., self.upper_index]
        self.lower_bound = lower[..., self.lower_index]
        eye = np.eye(self.n)
        self.bound_jacobian = np.concatenate([eye[self.upper_index], -eye[self.lower_index]])

    @property
    def n_bounds(self) -> int:
        """m, the number of finite bounds."""
        return int(self.bound_jacobian.shape[0])

    def take(self, index: Array) -> NonlinearProgram:
        """The program of the chromosomes ``index`` of the batch (shared data: itself)."""
        if self.upper_bound.ndim == 1 and self.lower_bound.ndim == 1:
            return self
        out = object.__new__(type(self))
        out.__dict__.update(self.__dict__)
        if self.upper_bound.ndim == 2:
            out.upper_bound = self.upper_bound[index]
        if self.lower_bound.ndim == 2:
            out.lower_bound = self.lower_bound[index]
        return out

    def inequality(self, x: Array) -> Array:
        """g(x) = [x_U - upper_U; lower_L - x_L] <= 0 over the finite bounds, shape (B, m)."""
        return np.concatenate(
            [
                x[..., self.upper_index] - self.upper_bound,
                self.lower_bound - x[..., self.lower_index],
            ],
            axis=-1,
        )

    def violation(self, x: Array) -> Array:
        """VIOL(x) = max(|h_i(x)|, max(0, g_j(x))), shape (B,)."""
        return _violation(self.equality(x), self.inequality(x))

    def full_bounds(self, u: Array) -> Array:
        """Bound multipliers u (B, m) laid out as [upper; lower] over all joints, (B, 2n)."""
        out = np.zeros(u.shape[:-1] + (2 * self.n,))
        m_u = self.upper_index.size
        out[..., self.upper_index] = u[..., :m_u]
        out[..., self.n + self.lower_index] = u[..., m_u:]
        return out

    def derivatives(self, x: Array, lam: Array) -> tuple[Array, Array, Array]:
        """Gradient of f (B, n), Jacobian of h (B, l, n) and the Hessian of f + lam . h (B, n, n).

        The Hessian is exact where ``hessian`` is given, else the forward difference
        of the gradient of the Lagrangian, (H + H^T) / 2, all n + 1 points of a
        chromosome in one batched call of the gradient and of the Jacobian.
        """
        batch, n = x.shape
        if self.hessian is not None:
            jac = _batch(self.equality_jacobian(x), batch)
            return self.gradient(x), jac, self.hessian(x, lam)
        step = self.fd_step * (1.0 + np.abs(x))  # (B, n)
        offsets = np.eye(n)[None] * step[:, :, None]  # (B, n, n): row k moves x_k
        points = np.concatenate([x[:, None], x[:, None] + offsets], axis=1)
        grad_all = self.gradient(points)  # (B, n + 1, n)
        gradient = grad_all[:, 0]
        if self.linear_equality:
            jac = _batch(self.equality_jacobian(x), batch)
        else:
            jac_all = self.equality_jacobian(points)  # (B, n + 1, l, n)
            jac = jac_all[:, 0]
            if lam.shape[-1]:
                grad_all = grad_all + (lam[:, None, None, :] @ jac_all)[..., 0, :]
        hess = (grad_all[:, 1:] - grad_all[:, :1]) / step[:, :, None]
        return gradient, jac, 0.5 * (hess + np.swapaxes(hess, -1, -2))


def _finite_columns(bound: Array) -> Array:
    """Indices of the finite entries of a bound vector, the same in every row of a batch."""
    finite = np.isfinite(bound)
    if finite.ndim == 2:
        if not np.all(finite == finite[:1]):
            raise ValueError("every chromosome's bounds must be finite in the same entries")
        finite = finite[0] if len(finite) else np.zeros(bound.shape[-1], dtype=bool)
    return np.flatnonzero(finite)


def _batch(a: Array, batch: int) -> Array:
    """``a`` with a leading batch axis of length ``batch`` (broadcast, read-only)."""
    return a if a.ndim == 3 else np.broadcast_to(a, (batch,) + a.shape[-2:])


def _batch_start(batch: int) -> tuple[Array, Array, Array]:
    """What a batched solver of ``batch`` points starts from: converged (B,) all False,
    iterations (B,) all 0 and the indices of the points still active (all of them)."""
    return np.zeros(batch, dtype=bool), np.zeros(batch, dtype=int), np.arange(batch)


def _violation(h: Array, g: Array) -> Array:
    """VIOL = max(|h_i|, max(0, g_j)) per chromosome, shape (B,)."""
    viol = np.max(np.abs(h), axis=-1, initial=0.0)
    return np.maximum(viol, np.max(g, axis=-1, initial=0.0))


@dataclass
class Maturation:
    """Matured chromosomes: points, objective values, KKT multipliers and how they ended.

    ``converged`` marks KKT points (VIOL <= tolerance at a stationary point of the
    inner problem); ``equality_multipliers`` v (B, l) of h; ``bound_multipliers`` u
    (B, 2n) of g = [x - upper; lower - x] <= 0, zero where a bound is infinite, so
    that grad f + J^T v + u_upper - u_lower = 0 at a KKT point (8.11).
    """

    x: Array
    objective: Array
    violation: Array
    converged: Array
    equality_multipliers: Array
    bound_multipliers: Array
    iterations: Array

    @classmethod
    def of(
        cls,
        program: NonlinearProgram,
        x: Array,
        converged: Array,
        v: Array,
        u: Array,
        iterations: Array,
    ) -> Maturation:
        """The record of the points x (B, n) of ``program``, where a maturer stopped.

        f and VIOL are evaluated at x; ``v`` (B, l) are the multipliers of h, ``u``
        those of the finite bounds only, expanded by
        :meth:`NonlinearProgram.full_bounds` to (B, 2n).
        """
        return cls(
            x=x,
            objective=program.objective(x),
            violation=program.violation(x),
            converged=converged,
            equality_multipliers=v,
            bound_multipliers=program.full_bounds(u),
            iterations=iterations,
        )


# -- linear algebra ----------------------------------------------------------------------
def batched_cholesky(a: Array) -> tuple[Array, Array]:
    """Cholesky factors L (L L^T = a) of a stack (B, n, n) and which matrices have one (B,).

    The Cholesky test of positive definiteness: ``np.linalg.cholesky`` on the whole
    stack, and where some matrix is not positive definite (the stacked call then
    raises) the column-by-column algorithm vectorised over the batch, which marks
    a matrix as failed at its first non-positive pivot.
    """
    a = np.asarray(a, dtype=float)
    try:
        low = np.linalg.cholesky(a)
        if np.isfinite(low).all():
            return low, np.ones(a.shape[0], dtype=bool)
    except np.linalg.LinAlgError:
        pass
    n = a.shape[-1]
    low = np.zeros_like(a)
    ok = np.all(np.isfinite(a), axis=(-1, -2))
    for j in range(n):
        pivot = a[:, j, j] - np.einsum("bk,bk->b", low[:, j, :j], low[:, j, :j])
        ok &= pivot > 0.0
        diag = np.sqrt(np.where(ok, pivot, 1.0))
        low[:, j, j] = diag
        if j + 1 < n:
            below = a[:, j + 1 :, j] - np.einsum("bik,bk->bi", low[:, j + 1 :, :j], low[:, j, :j])
            low[:, j + 1 :, j] = below / diag[:, None]
    return low, ok
