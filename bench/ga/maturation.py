"""Maturation of chromosomes: the local constrained optimizers of thesis section 8.2, batched.

The problem of a step, as a maturer sees it, is a :class:`NonlinearProgram`:

    minimise f(x)  subject to  h_i(x) = 0 (i = 1..l),  lower <= x <= upper,

the bounds being the inequalities g(x) = [x - upper; lower - x] <= 0 (only the
finite ones count). Every function takes a batch of points of shape (B, n), one
per chromosome, and the maturers work on the whole batch at once: penalties,
multipliers and damping are arrays with one entry per chromosome, and a
chromosome that has converged drops out of the batch.

Two maturers, as the thesis states them:

- :func:`alag` -- the augmented-Lagrangian (ALAG) penalty method,

      F_ALAG(x, u, v) = f + sum_i v_i h_i + sum_i mueq_i h_i^2
                        + sum_j muineq_j max(g_j + u_j / (2 muineq_j), 0)^2
                        - sum_j u_j^2 / (4 muineq_j),

  VIOL(x) = max(|h_i(x)|, |max(g_j(x), -u_j / (2 muineq_j))|). Inner loop: minimise F_ALAG in x;
  stop with a KKT point when VIOL <= tolerance; if VIOL <= VIOL_prev / 4 update
  the multipliers, v_i += 2 mueq_i h_i and u_j += max(2 muineq_j g_j, -u_j), else
  multiply by 10 the penalty of every constraint whose violation exceeds
  VIOL_prev / 4 and repeat the inner loop. The inner unconstrained problem is
  solved by :func:`levenberg_marquardt`.
- :func:`msqp` -- the merit-function SQP (MSQP): the QP subproblem (8.19) with
  the Hessian of the Lagrangian replaced by a positive definite B_k, a golden-
  section line search on the absolute-value penalty
  F_E = f + mu (sum max(0, g_j) + sum |h_i|), mu >= max(u_j, |v_i|), and the
  damped BFGS update of B_k given in the thesis after [14]. The QP subproblem is
  solved exactly where it can be (:func:`qp_active_set`, its KKT system with an
  active set of bounds), else -- linearised constraints that contradict the
  bounds, far from feasibility -- by :func:`alag` with its exact Hessian B_k, whose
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


def cholesky_solve(low: Array, rhs: Array) -> Array:
    """Solve (L L^T) s = rhs for a stack of Cholesky factors, rhs of shape (B, n)."""
    y = np.linalg.solve(low, rhs[..., None])
    return np.linalg.solve(np.swapaxes(low, -1, -2), y)[..., 0]


# -- the augmented Lagrangian ------------------------------------------------------------
class AugmentedLagrangian:
    """F_ALAG(x; u, v) of the thesis for a batch, with its gradient and Hessian in x.

    ``v`` (B, l) and ``u`` (B, m) are the multiplier estimates, ``mu_eq`` (B, l) and
    ``mu_in`` (B, m) the penalty parameters, one row per chromosome.
    """

    def __init__(
        self,
        program: NonlinearProgram,
        v: Array,
        u: Array,
        mu_eq: Array,
        mu_in: Array,
        offset: Array | None = None,
    ) -> None:
        self.program, self.v, self.u, self.mu_eq, self.mu_in = program, v, u, mu_eq, mu_in
        self.offset = np.sum(u**2 / (4.0 * mu_in), axis=-1) if offset is None else offset

    def take(self, index: Array) -> AugmentedLagrangian:
        return AugmentedLagrangian(
            self.program.take(index),
            self.v[index],
            self.u[index],
            self.mu_eq[index],
            self.mu_in[index],
            self.offset[index],
        )

    def _shifted(self, x: Array) -> Array:
        """max(g_j + u_j / (2 muineq_j), 0), shape (B, m)."""
        return np.maximum(self.program.inequality(x) + self.u / (2.0 * self.mu_in), 0.0)

    def evaluate(self, x: Array) -> tuple[Array, Array]:
        """F_ALAG at x, shape (B,), and the equality residual h(x), (B, l)."""
        h = self.program.equality(x)
        shifted = self._shifted(x)
        value = (
            self.program.objective(x)
            + np.sum((self.v + self.mu_eq * h) * h, axis=-1)
            + np.sum(self.mu_in * shifted**2, axis=-1)
            - self.offset
        )
        return value, h

    def value(self, x: Array) -> Array:
        """F_ALAG at x, shape (B,)."""
        return self.evaluate(x)[0]

    def derivatives(self, x: Array, h: Array | None = None) -> tuple[Array, Array]:
        """Gradient (B, n) and Hessian (B, n, n) of F_ALAG in x (``h`` = h(x) if known).

        grad F = grad f + J^T (v + 2 mueq h) + sum_j 2 muineq_j max(g_j + u_j/(2 muineq_j), 0)
        grad g_j; hess F = hess(f + lam . h) + 2 J^T diag(mueq) J + the 2 muineq_j
        e_j e_j^T of the active bounds, with lam = v + 2 mueq h (the bounds are linear).
        """
        program = self.program
        if h is None:
            h = program.equality(x)
        lam = self.v + 2.0 * self.mu_eq * h
        grad_f, jac, hess = program.derivatives(x, lam)
        push = 2.0 * self.mu_in * self._shifted(x)  # (B, m)
        grad = grad_f + (lam[:, None, :] @ jac)[:, 0] + push @ program.bound_jacobian
        hess = hess + 2.0 * np.swapaxes(jac, -1, -2) @ (self.mu_eq[:, :, None] * jac)
        if program.n_bounds:
            curvature = 2.0 * self.mu_in * (push > 0.0)
            m_u = program.upper_index.size
            iu, il = program.upper_index, program.lower_index
            hess[:, iu, iu] += curvature[:, :m_u]
            hess[:, il, il] += curvature[:, m_u:]
        return grad, hess


@dataclass
class InnerResult:
    """Outcome of :func:`levenberg_marquardt` on a batch (h the equality residual at x)."""

    x: Array
    value: Array
    h: Array
    kappa: Array
    converged: Array
    iterations: Array


def levenberg_marquardt(
    merit: AugmentedLagrangian,
    x: Array,
    kappa: Array,
    grad_tol: float = 1e-9,
    max_iter: int | Array = 100,
    step_tol: float = 1e-15,
) -> InnerResult:
    """Minimise the merit function of every chromosome by Levenberg-Marquardt (thesis 8.2).

    (kappa_k I + H(x_k)) (x_{k+1} - x_k) = -grad F(x_k). The Cholesky test: where
    kappa_k I + H is not positive definite, kappa_k is multiplied by 4 until it is.
    R_k = (F(x_k) - F(x_{k+1})) / (q(x_k) - q(x_{k+1})), q the quadratic model:
    R_k < 0.25 gives kappa_{k+1} = 4 kappa_k, R_k > 0.75 gives kappa_k / 2, and
    R_k <= 0 rejects the step (x_{k+1} = x_k, whose derivatives are kept). A
    chromosome stops at ||grad F||_inf <= grad_tol (converged), when its predicted
    decrease reaches rounding level, ``step_tol`` (1 + |F|) (converged if then
    ||grad F||_inf <= sqrt(grad_tol), a stall at a stationary point seen through
    rounding), or after ``max_iter`` iterations (a number, or one per chromosome).
    """
    x = np.array(x, dtype=float)
    kappa = np.array(kappa, dtype=float)
    batch, n = x.shape
    value, h = merit.evaluate(x)
    grad = np.zeros((batch, n))
    hess = np.zeros((batch, n, n))
    stale = np.ones(batch, dtype=bool)
    converged, iterations, active = _batch_start(batch)
    eye = np.eye(n)
    limit = np.broadcast_to(np.asarray(max_iter, dtype=int), (batch,))
    for _ in range(int(limit.max(initial=0)) + 1):
        need = active[stale[active]]
        if need.size:
            sub = merit.take(need) if need.size < batch else merit
            grad[need], hess[need] = sub.derivatives(x[need], h[need])
            stale[need] = False
        ga, ha = grad[active], hess[active]
        finite = np.isfinite(ga).all(axis=-1) & np.isfinite(ha).all(axis=(1, 2))
        stationary = finite & (np.max(np.abs(ga), axis=-1) <= grad_tol)
        converged[active[stationary]] = True
        keep = finite & ~stationary & (iterations[active] < limit[active])
        if not keep.all():
            active, ga, ha = active[keep], ga[keep], ha[keep]
        if active.size == 0:
            break
        ka, xa = kappa[active], x[active]
        matrix = ha + ka[:, None, None] * eye
        _, ok = batched_cholesky(matrix)
        for _try in range(100):  # the Cholesky test: kappa x4 until positive definite
            if ok.all():
                break
            ka = np.where(ok, ka, 4.0 * ka)
            matrix = ha + ka[:, None, None] * eye
            _, ok = batched_cholesky(matrix)
        if not ok.all():  # no positive definite kappa I + H (non-finite data): give up on those
            active, ga, ha, ka, xa, matrix = (a[ok] for a in (active, ga, ha, ka, xa, matrix))
            if active.size == 0:
                break
        try:
            step = np.linalg.solve(matrix, -ga[..., None])[..., 0]
        except np.linalg.LinAlgError:  # positive definite by the test, yet singular in floats
            step = np.stack(
                [np.linalg.lstsq(a, -b, rcond=None)[0] for a, b in zip(matrix, ga, strict=True)]
            )
        predicted = -np.sum(ga * step, axis=-1) - 0.5 * np.sum(
            step * (ha @ step[..., None])[..., 0], axis=-1
        )
        sub = merit.take(active) if active.size < batch else merit
        trial = xa + step
        new_value, new_h = sub.evaluate(trial)
        old_value = value[active]
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = (old_value - new_value) / predicted
        ratio = np.where(np.isfinite(ratio), ratio, -1.0)
        ka = np.where(ratio < 0.25, 4.0 * ka, np.where(ratio > 0.75, 0.5 * ka, ka))
        kappa[active] = np.clip(ka, 1e-12, 1e30)
        accept = ratio > 0.0
        took = active[accept]
        x[took], value[took], h[took] = trial[accept], new_value[accept], new_h[accept]
        stale[took] = True
        iterations[active] += 1
        tiny = predicted <= step_tol * (1.0 + np.abs(old_value))
        if tiny.any():  # a stall at rounding level: converged if near stationary
            near = np.max(np.abs(ga), axis=-1) <= math.sqrt(grad_tol)
            converged[active[tiny & near]] = True
            active = active[~tiny]
    return InnerResult(x, value, h, kappa, converged, iterations)


def multiplier_estimate(
    program: NonlinearProgram, x: Array, active_tol: float = 1e-8
) -> tuple[Array, Array]:
    """First-order multiplier estimates at x: least squares of grad f + J^T v + G_A^T u = 0.

    G_A holds the gradients of the bounds within ``active_tol`` (1 + |bound|) of
    being active; u is clipped at 0 (8.13). Returns v (B, l) and u (B, m).
    """
    batch = len(x)
    grad = program.gradient(x)
    jac = _batch(program.equality_jacobian(x), batch)
    l_eq = jac.shape[-2]
    g = program.inequality(x)
    bounds = np.concatenate(
        [
            np.broadcast_to(program.upper_bound, (batch, program.upper_index.size)),
            np.broadcast_to(program.lower_bound, (batch, program.lower_index.size)),
        ],
        axis=-1,
    )
    near = g >= -active_tol * (1.0 + np.abs(bounds))
    rows = np.concatenate([jac, program.bound_jacobian[None] * near[:, :, None]], axis=1)
    w = -(np.linalg.pinv(np.swapaxes(rows, -1, -2)) @ grad[:, :, None])[..., 0]
    return w[:, :l_eq], np.where(near, np.maximum(w[:, l_eq:], 0.0), 0.0)


def alag(
    program: NonlinearProgram,
    x0: Array,
    penalty: float = 10.0,
    viol_tol: float = 1e-10,
    grad_tol: float = 1e-9,
    max_outer: int = 30,
    max_inner: int = 100,
    kappa0: float = 1e-3,
    max_penalty: float = 1e12,
    multipliers: tuple[Array, Array] | None = None,
    max_iterations: int | None = None,
) -> Maturation:
    """The ALAG penalty method of the thesis (section 8.2) on a batch of starting points.

    Initial multipliers: ``multipliers`` (v (B, l), u (B, m)) if given, else
    :func:`multiplier_estimate` at x0 (the thesis leaves them open); initial
    penalties ``penalty`` for every constraint; VIOL_0 = inf. Each pass minimises
    F_ALAG by :func:`levenberg_marquardt` (``grad_tol``, ``max_inner``, damping
    ``kappa0`` carried from pass to pass), then: VIOL <= ``viol_tol`` at a
    stationary point stops the chromosome as a KKT point; VIOL <= VIOL_prev / 4
    updates the multipliers, v += 2 mueq h, u += max(2 muineq g, -u); otherwise the
    penalty of every constraint violated by more than VIOL_prev / 4 is multiplied
    by 10 (at most ``max_penalty``).

    VIOL measures an inequality by |max(g_j, -u_j / (2 muineq_j))| = |u_j,new - u_j| /
    (2 muineq_j), the usual measure of the method of multipliers: it is max(0, g_j)
    where the bound is violated, and it also sees a multiplier that still pushes on a
    bound that is not active. The thesis prints max(0, g_j) alone, which would stop at such a point,
    feasible and stationary for F_ALAG but not a KKT point (complementarity (8.12)
    fails). At most ``max_outer`` passes, and at most
    ``max_iterations`` LM iterations in all (per chromosome; None: no such budget):
    a chromosome that a penalty cannot bring to feasibility (an infeasible local
    minimum of the violation) stops there, unconverged.
    """
    x = np.array(x0, dtype=float)
    batch = len(x)
    if multipliers is None:
        v, u = multiplier_estimate(program, x)
    else:
        v, u = (np.array(m, dtype=float) for m in multipliers)
    mu_eq = np.full(v.shape, float(penalty))
    mu_in = np.full(u.shape, float(penalty))
    kappa = np.full(batch, float(kappa0))
    viol_ref = np.full(batch, np.inf)
    converged, iterations, active = _batch_start(batch)
    for _ in range(max_outer):
        if active.size == 0:
            break
        prog = program.take(active)
        va, ua, me, mi = v[active], u[active], mu_eq[active], mu_in[active]
        if max_iterations is None:
            inner_limit: int | Array = max_inner
        else:
            inner_limit = np.minimum(max_inner, max_iterations - iterations[active])
        inner = levenberg_marquardt(
            AugmentedLagrangian(prog, va, ua, me, mi),
            x[active],
            kappa[active],
            grad_tol=grad_tol,
            max_iter=inner_limit,
        )
        xa, h = inner.x, inner.h
        x[active], kappa[active] = xa, inner.kappa
        iterations[active] += inner.iterations
        g = prog.inequality(xa)
        # |max(g_j, -u_j / (2 muineq_j))|: max(0, g_j) on a violated bound, and also the
        # push of a multiplier on a bound that is not active (complementarity, (8.12)).
        g_viol = np.abs(np.maximum(g, -ua / (2.0 * mi)))
        viol = _violation(h, g_viol)
        finite = np.isfinite(xa).all(axis=-1) & np.isfinite(viol)
        kkt = (viol <= viol_tol) & inner.converged & finite
        improved = (viol <= 0.25 * viol_ref[active]) | kkt
        # Outer loop: multiplier update (also at a KKT point, to report its multipliers).
        up = improved[:, None]
        v[active] = np.where(up, va + 2.0 * me * h, va)
        u[active] = np.where(up, ua + np.maximum(2.0 * mi * g, -ua), ua)
        # Penalty rule: x10 on the constraints that did not improve by a factor 4.
        quarter = 0.25 * viol_ref[active][:, None]
        raise_eq, raise_in = ~up & (np.abs(h) > quarter), ~up & (g_viol > quarter)
        mu_eq[active] = np.minimum(np.where(raise_eq, 10.0 * me, me), max_penalty)
        mu_in[active] = np.minimum(np.where(raise_in, 10.0 * mi, mi), max_penalty)
        viol_ref[active] = np.where(improved, viol, viol_ref[active])
        converged[active[kkt]] = True
        saturated = np.all(mu_eq[active] >= max_penalty, axis=-1) & np.all(
            mu_in[active] >= max_penalty, axis=-1
        )
        spent = np.zeros(active.size, dtype=bool)
        if max_iterations is not None:
            spent = iterations[active] >= max_iterations
        active = active[~kkt & finite & ~(saturated & ~improved) & ~spent]
    return Maturation.of(program, x, converged, v, u, iterations)


# -- MSQP ----------------------------------------------------------------------------------
def golden_section(
    theta: Callable[[Array], Array], a: Array, b: Array, length: float = 1e-3
) -> tuple[Array, Array]:
    """Golden-section search (thesis 8.2) of a batch of functions theta on [a, b].

    rho = a + (1 - alpha)(b - a), mu = a + alpha (b - a), alpha = 0.618...; while
    b - a >= ``length``: theta(rho) > theta(mu) moves a to rho, else b to mu, and
    one new point is evaluated. ``theta`` maps lambda (B,) to values (B,). Returns
    the final intervals (a, b); the minimum lies in them.
    """
    a, b = np.array(a, dtype=float), np.array(b, dtype=float)
    rho, mu = a + (1 - GOLDEN) * (b - a), a + GOLDEN * (b - a)
    t_rho, t_mu = theta(rho), theta(mu)
    while np.max(b - a) >= length:
        right = t_rho > t_mu  # step 2: minimum in [rho, b]
        a = np.where(right, rho, a)
        b = np.where(right, b, mu)
        new_rho = np.where(right, mu, a + (1 - GOLDEN) * (b - a))
        new_mu = np.where(right, a + GOLDEN * (b - a), rho)
        point = np.where(right, new_mu, new_rho)
        value = theta(point)
        t_rho, t_mu = np.where(right, t_mu, value), np.where(right, value, t_rho)
        rho, mu = new_rho, new_mu
    return a, b


def absolute_penalty(program: NonlinearProgram, x: Array, mu: Array) -> Array:
    """F_E(x) = f(x) + mu (sum_j max(0, g_j(x)) + sum_i |h_i(x)|), shape (B,)."""
    h = program.equality(x)
    g = program.inequality(x)
    return program.objective(x) + mu * (
        np.sum(np.maximum(g, 0.0), axis=-1) + np.sum(np.abs(h), axis=-1)
    )


def damped_bfgs(b_k: Array, p: Array, q: Array) -> Array:
    """Damped BFGS update of B_k (thesis 8.2, after [14]), batched: B (B, n, n), p, q (B, n).

    theta = 1 if p^T q >= 0.2 p^T B p, else 0.8 p^T B p / (p^T B p - p^T q);
    N = theta q + (1 - theta) B p; B_{k+1} = B + N N^T / (N^T p) - B p p^T B / (p^T B p).
    Chromosomes with p = 0 keep B_k. The update keeps B positive definite.
    """
    bp = (b_k @ p[..., None])[..., 0]
    pbp = np.sum(p * bp, axis=-1)
    pq = np.sum(p * q, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        theta = np.where(pq >= 0.2 * pbp, 1.0, 0.8 * pbp / (pbp - pq))
        nvec = theta[:, None] * q + (1.0 - theta[:, None]) * bp
        n_p = np.sum(nvec * p, axis=-1)
        update = (
            nvec[:, :, None] * nvec[:, None, :] / n_p[:, None, None]
            - bp[:, :, None] * bp[:, None, :] / pbp[:, None, None]
        )
    ok = (pbp > 1e-300) & np.isfinite(update).all(axis=(-1, -2))
    return np.where(ok[:, None, None], b_k + np.where(ok[:, None, None], update, 0.0), b_k)


class QuadraticSubproblem(NonlinearProgram):
    """QP(x_k, u_k, v_k) of (8.19) in the step d, with B_k for the Hessian of the Lagrangian.

    minimise grad f . d + 1/2 d^T B d  s.t.  h + J d = 0,  lower - x <= d <= upper - x;
    per-chromosome data of shapes (B, n), (B, n, n), (B, l), (B, l, n).
    """

    def __init__(
        self, grad: Array, b_k: Array, h: Array, jac: Array, lower: Array, upper: Array
    ) -> None:
        self.grad, self.b_k, self.h, self.jac = grad, b_k, h, jac
        super().__init__(
            objective=self._objective,
            gradient=self._gradient,
            equality=self._equality,
            equality_jacobian=self._jacobian,
            lower=lower,
            upper=upper,
            linear_equality=True,
            hessian=self._hessian,
        )

    def _objective(self, d: Array) -> Array:
        return np.sum(self.grad * d, axis=-1) + 0.5 * np.sum(
            d * (self.b_k @ d[..., None])[..., 0], axis=-1
        )

    def _gradient(self, d: Array) -> Array:
        return self.grad + (self.b_k @ d[..., None])[..., 0]

    def _equality(self, d: Array) -> Array:
        return self.h + (self.jac @ d[..., None])[..., 0]

    def _jacobian(self, d: Array) -> Array:
        return self.jac

    def _hessian(self, d: Array, lam: Array) -> Array:
        return self.b_k

    def take(self, index: Array) -> QuadraticSubproblem:
        out = super().take(index)
        out.grad, out.b_k = self.grad[index], self.b_k[index]
        out.h, out.jac = self.h[index], self.jac[index]
        out.objective, out.gradient = out._objective, out._gradient
        out.equality, out.equality_jacobian = out._equality, out._jacobian
        out.hessian = out._hessian
        return out


def qp_active_set(
    grad: Array,
    b_k: Array,
    h: Array,
    jac: Array,
    lower: Array,
    upper: Array,
    max_iter: int | None = None,
    tol: float = 1e-12,
) -> tuple[Array, Array, Array, Array]:
    """Solve the QP (8.19) with B_k exactly: minimise grad . d + 1/2 d^T B d s.t. h + J d = 0,
    lower <= d <= upper, for a batch, by a primal-dual active-set iteration.

    Each iteration solves the KKT system (8.17) with the active bounds as equalities,
    [B J^T I; J 0 0; E_A 0 E_I] [d; v; w] = [-grad; -h; bounds_A], w_j the bound
    multiplier of joint j (u_upper - u_lower); then drops the active bound with the
    most wrong-signed multiplier (8.13), or else adds the most violated bound, until
    nothing changes (at most ``max_iter``, default 3 n + 3, iterations). Returns d
    (B, n), v (B, l), the bound multipliers [u_upper; u_lower] (B, 2n), and which
    chromosomes were solved (a singular system or no settled active set: False).
    """
    batch, n = grad.shape
    l_eq = h.shape[-1]
    size = 2 * n + l_eq
    max_iter = 3 * n + 3 if max_iter is None else max_iter
    at_upper = np.zeros((batch, n), dtype=bool)
    at_lower = np.zeros((batch, n), dtype=bool)
    kkt = np.zeros((batch, size, size))
    kkt[:, :n, :n] = b_k
    kkt[:, :n, n : n + l_eq] = np.swapaxes(jac, -1, -2)
    kkt[:, :n, n + l_eq :] = np.eye(n)
    kkt[:, n : n + l_eq, :n] = jac
    rhs = np.zeros((batch, size))
    rhs[:, :n], rhs[:, n : n + l_eq] = -grad, -h
    rows = n + l_eq + np.arange(n)
    solved = np.zeros(batch, dtype=bool)
    sol = np.zeros((batch, size))
    todo = np.arange(batch)
    for _ in range(max_iter):
        if todo.size == 0:
            break
        fixed = at_upper[todo] | at_lower[todo]
        k = kkt[todo].copy()
        k[:, rows, :] = 0.0
        k[:, rows, rows - l_eq - n] = fixed  # d_j = bound_j where active
        k[:, rows, rows + 0] = ~fixed  # w_j = 0 where inactive
        r = rhs[todo].copy()
        r[:, n + l_eq :] = np.where(
            at_upper[todo], upper[todo], np.where(at_lower[todo], lower[todo], 0.0)
        )
        try:
            x = np.linalg.solve(k, r[..., None])[..., 0]
            good = np.isfinite(x).all(axis=-1)
        except np.linalg.LinAlgError:
            x = np.full_like(r, np.nan)
            good = np.zeros(todo.size, dtype=bool)
            for i in range(todo.size):  # rare: find the singular systems one by one
                try:
                    x[i] = np.linalg.solve(k[i], r[i])
                    good[i] = bool(np.isfinite(x[i]).all())
                except np.linalg.LinAlgError:
                    pass
        d, w = x[:, :n], x[:, n + l_eq :]
        scale = tol * (1.0 + np.abs(d))
        add_up = ~fixed & (d > upper[todo] + scale)
        add_lo = ~fixed & (d < lower[todo] - scale)
        drop_up = at_upper[todo] & (w < -tol)
        drop_lo = at_lower[todo] & (w > tol)
        settled = good & ~(add_up | add_lo | drop_up | drop_lo).any(axis=-1)
        sol[todo] = x
        solved[todo[settled]] = True
        # One change a chromosome per iteration (all at once can cycle): drop the bound
        # with the most wrong-signed multiplier, else add the most violated bound.
        wrong = np.where(drop_up, -w, 0.0) + np.where(drop_lo, w, 0.0)
        excess = np.where(add_up, d - upper[todo], 0.0) + np.where(add_lo, lower[todo] - d, 0.0)
        dropping = wrong.max(axis=-1) > 0.0
        pick = np.where(dropping, wrong.argmax(axis=-1), excess.argmax(axis=-1))
        change = np.zeros_like(fixed)
        change[np.arange(todo.size), pick] = True
        drop_up, drop_lo = (
            drop_up & change & dropping[:, None],
            drop_lo & change & dropping[:, None],
        )
        add_up, add_lo = add_up & change & ~dropping[:, None], add_lo & change & ~dropping[:, None]
        at_upper[todo] = (at_upper[todo] & ~drop_up) | add_up
        at_lower[todo] = (at_lower[todo] & ~drop_lo) | add_lo
        todo = todo[good & ~settled]
    d, v, w = sol[:, :n], sol[:, n : n + l_eq], sol[:, n + l_eq :]
    bounds = np.concatenate(
        [np.where(at_upper, np.maximum(w, 0.0), 0.0), np.where(at_lower, np.maximum(-w, 0.0), 0.0)],
        axis=-1,
    )
    return d, v, bounds, solved


def msqp(
    program: NonlinearProgram,
    x0: Array,
    viol_tol: float = 1e-10,
    step_tol: float = 1e-9,
    max_iter: int = 100,
    line_search_length: float = 1e-3,
    qp_penalty: float = 10.0,
    merit_penalty: float = 10.0,
    qp_max_outer: int = 12,
) -> Maturation:
    """The merit-function SQP (MSQP) of thesis section 8.2 on a batch of starting points.

    B_1 = I. Each iteration solves QP(x_k, u_k, v_k) (8.19) with B_k
    (:func:`qp_active_set`), giving d_k and multipliers (u_{k+1}, v_{k+1}); stops
    with a KKT point when ||d_k||_inf <= ``step_tol`` (1 + ||x_k||_inf) and
    VIOL(x_k) <= ``viol_tol``; else x_{k+1} = x_k + lambda_k d_k + lambda_k^2 c_k,
    lambda_k minimising F_E along that arc over [0, 1] by :func:`golden_section`
    with final length ``line_search_length`` (the full step kept if no worse), with
    mu = max(``merit_penalty``, 2 max(u, |v|)), non-decreasing; then the damped BFGS
    update with p = x_{k+1} - x_k and q the change of the gradient of the
    Lagrangian at the new multipliers (an update that makes B_k non-finite or its
    trace above 1e10 n restarts it at I).

    Two additions to the thesis's statement, both standard: the second-order
    correction c_k = -J^+ h(x_k + d_k) of the arc, without which the exact line
    search on F_E stalls next to curved constraints (the Maratos effect: every full
    step along the tangent raises F_E), and, where the linearised constraints
    contradict the bounds (far from feasibility) so that the QP has no solution,
    the penalised compromise of :func:`alag` on the QP after ``qp_max_outer``
    passes as the step, with B_k and mu left unchanged.
    """
    x = np.array(x0, dtype=float)
    batch, n = x.shape
    b_k = np.broadcast_to(np.eye(n), (batch, n, n)).copy()
    grad = program.gradient(x)
    jac = np.array(_batch(program.equality_jacobian(x), batch))
    h = program.equality(x)
    v = np.zeros(h.shape)
    u = np.zeros((batch, program.n_bounds))
    mu_e = np.full(batch, float(merit_penalty))
    converged, iterations, active = _batch_start(batch)
    for _ in range(max_iter):
        if active.size == 0:
            break
        prog = program.take(active)
        xa = x[active]
        lower = np.full(xa.shape, -np.inf)
        upper = np.full(xa.shape, np.inf)
        upper[:, prog.upper_index] = prog.upper_bound - xa[:, prog.upper_index]
        lower[:, prog.lower_index] = prog.lower_bound - xa[:, prog.lower_index]
        ga, ba, ha, ja = grad[active], b_k[active], h[active], jac[active]
        d, va, full, solved = qp_active_set(ga, ba, ha, ja, lower, upper)
        if not solved.all():  # inconsistent linearisation: the QP's penalised compromise
            bad = ~solved
            qp = QuadraticSubproblem(ga[bad], ba[bad], ha[bad], ja[bad], lower[bad], upper[bad])
            sol = alag(
                qp,
                np.zeros_like(xa[bad]),
                penalty=qp_penalty,
                viol_tol=0.1 * viol_tol,
                max_outer=qp_max_outer,
            )
            d[bad], va[bad], full[bad] = sol.x, sol.equality_multipliers, sol.bound_multipliers
            solved[bad] = sol.converged
        ua = np.concatenate([full[:, prog.upper_index], full[:, n + prog.lower_index]], axis=-1)
        viol = _violation(h[active], prog.inequality(xa))
        small = np.max(np.abs(d), axis=-1) <= step_tol * (1.0 + np.max(np.abs(xa), axis=-1))
        kkt = small & (viol <= viol_tol) & solved
        v[active], u[active] = va, ua
        converged[active[kkt]] = True
        move = ~kkt & np.isfinite(d).all(axis=-1)
        idx = active[move]
        if idx.size == 0:
            break
        prog = program.take(idx)
        xm, dm = xa[move], d[move]
        solved = solved[move]
        largest = np.max(
            np.abs(np.concatenate([va[move], ua[move]], axis=-1)), axis=-1, initial=0.0
        )
        mu_e[idx] = np.where(solved, np.maximum(mu_e[idx], 2.0 * largest), mu_e[idx])
        mu_m = mu_e[idx]

        # Second-order correction (arc search): d_c = -J^+ h(x + d) pulls the full step back
        # onto the curved constraints, so that the merit function can accept it.
        hm = prog.equality(xm + dm)
        jm = jac[idx]
        corr = -(np.linalg.pinv(jm) @ hm[..., None])[..., 0] if hm.shape[-1] else 0.0 * dm

        def theta(
            lam: Array,
            prog: NonlinearProgram = prog,
            xm: Array = xm,
            dm: Array = dm,
            mu_m: Array = mu_m,
            corr: Array = corr,
        ) -> Array:
            return absolute_penalty(prog, xm + lam[:, None] * dm + lam[:, None] ** 2 * corr, mu_m)

        a, b = golden_section(theta, np.zeros(idx.size), np.ones(idx.size), line_search_length)
        lam = 0.5 * (a + b)
        lam = np.where(theta(np.ones(idx.size)) <= theta(lam), 1.0, lam)
        x_new = xm + lam[:, None] * dm + lam[:, None] ** 2 * corr
        grad_new = prog.gradient(x_new)
        jac_new = np.array(_batch(prog.equality_jacobian(x_new), idx.size))
        # q = grad L(x_{k+1}) - grad L(x_k) at (u_{k+1}, v_{k+1}); the bound terms cancel.
        vm = va[move]
        q = (grad_new - grad[idx]) + (vm[:, None, :] @ (jac_new - jac[idx]))[:, 0]
        # An unsolved QP (inconsistent linearisation) leaves B_k as it is; an update that
        # makes B_k non-finite or hopelessly ill-conditioned restarts it at I.
        b_new = np.where(solved[:, None, None], damped_bfgs(b_k[idx], x_new - xm, q), b_k[idx])
        trace = np.trace(b_new, axis1=-2, axis2=-1)
        restart = ~np.isfinite(trace) | (trace > 1e10 * n)
        b_k[idx] = np.where(restart[:, None, None], np.eye(n), b_new)
        x[idx], grad[idx], jac[idx] = x_new, grad_new, jac_new
        h[idx] = prog.equality(x_new)
        iterations[idx] += 1
        active = idx
    return Maturation.of(program, x, converged, v, u, iterations)
