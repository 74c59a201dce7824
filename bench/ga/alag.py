"""ALAG, the augmented-Lagrangian maturer of thesis section 8.2 (see
:mod:`rrbench.ga.maturation` for the problem and the formulas), with its inner
Levenberg-Marquardt minimiser, on batches of chromosomes."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rrbench.ga.maturation import (
    Array,
    Maturation,
    NonlinearProgram,
    _batch,
    _batch_start,
    _violation,
    batched_cholesky,
)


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
