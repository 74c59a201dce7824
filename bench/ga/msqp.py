"""MSQP, the merit-function SQP maturer of thesis section 8.2 (see
:mod:`rrbench.ga.maturation` for the problem and the formulas): the QP subproblem
(8.19) with a damped-BFGS Hessian, a golden-section line search on the
absolute-value penalty, on batches of chromosomes."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from rrbench.ga.alag import alag
from rrbench.ga.maturation import (
    GOLDEN,
    Array,
    Maturation,
    NonlinearProgram,
    _batch,
    _batch_start,
    _violation,
)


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
