"""The position-level whole-path problem of ``path-global`` in chart coordinates, and the
whole-path sequential quadratic program that polishes a path of it (:func:`polish_path`).
Not a plugin (a leading underscore).

    minimise  sum_k w_k phi(q_k)   (w_k: :func:`~rrbench.methods._path_plan.trapezoid_weights`)
    s.t.      f(q_k) = x_d(t_k), g(q_k) = 0 (7.49)-(7.54), q_min <= q_k <= q_max (7.55)-(7.60),
              |q_k - q_{k-1}|_i <= v_i dt for every joint i with a drive limit v_i (k >= 1;
              k = 0 from the start configuration q_{-1} = q0), revolute differences wrapped.

q_k = chart(x_d(t_k), c_k) satisfies the task and the loop closure exactly, so the
unknowns are the chart coordinates c_k (r per step). The SQP: the objective's gradient
and Hessian from central differences (the Hessian's r x r blocks clipped to positive
semidefinite), the joint-limit and drive-limit rows linearised, an l1 penalty on their
violation (elastic slacks), an infinity-norm trust region per step, each QP solved by
Clarabel; steps accepted on the actual against the predicted decrease of the merit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from rrbench.lie import joint_difference
from rrbench.manipulator import Manipulator
from rrbench.methods._path_plan import FEASIBILITY, position_values
from rrbench.objectives import Objective

#: Central-difference step in chart coordinates [rad] (gradients, Hessians, Jacobians).
DIFF_STEP = 1e-5


@dataclass
class PathProblem:
    """The position-level whole-path problem in chart coordinates (the module docstring's)."""

    model: Manipulator
    objective: Objective
    targets: np.ndarray
    weights: np.ndarray
    start: np.ndarray
    dt: float

    def __post_init__(self) -> None:
        model = self.model
        self.revolute = model.revolute
        self.low = np.flatnonzero(np.isfinite(model.lower))
        self.high = np.flatnonzero(np.isfinite(model.upper))
        self.driven = np.flatnonzero(np.isfinite(model.rate_limit))
        self.step_limit = model.rate_limit[self.driven] * self.dt

    def configurations(self, c: np.ndarray) -> np.ndarray:
        """q_k = chart(x_k, c_k), shape (N, n) (or (N, p, n) for c of shape (N, p, r))."""
        targets = self.targets if c.ndim == 2 else self.targets[:, None, :]
        return self.model.chart(targets, c)

    def constraints(self, q: np.ndarray) -> np.ndarray:
        """Constraint values, <= 0 when satisfied, shape (N, rows): limits, then drive limits."""
        model = self.model
        parts = [model.lower[self.low] - q[:, self.low], q[:, self.high] - model.upper[self.high]]
        if self.driven.size:
            previous = np.vstack([self.start[None, :], q[:-1]])
            delta = joint_difference(q, previous, self.revolute)[:, self.driven]
            parts += [delta - self.step_limit, -delta - self.step_limit]
        return np.concatenate(parts, axis=1)

    def joint_weights(self, duals: np.ndarray) -> np.ndarray:
        """sum_i lambda_i d c_i / d q_j per step and joint, (N, n): the multipliers ``duals``
        (N, rows) of :meth:`constraints` gathered on the joints, for the Lagrangian's Hessian."""
        n_steps, n = len(duals), self.model.n_joints
        out = np.zeros((n_steps, n))
        lo, hi = len(self.low), len(self.high)
        np.add.at(out, (slice(None), self.low), -duals[:, :lo])
        np.add.at(out, (slice(None), self.high), duals[:, lo : lo + hi])
        if self.driven.size:
            d = len(self.driven)
            signed = duals[:, lo + hi : lo + hi + d] - duals[:, lo + hi + d :]
            out[:, self.driven] += signed
            out[:-1, self.driven] -= signed[1:]
        return out

    def constraint_rows(self, jac: np.ndarray) -> sp.csr_matrix:
        """d constraints / d c, sparse (N rows_per_step, N r); ``jac`` = dq/dc, shape (N, n, r)."""
        n_steps, _, r = jac.shape
        blocks_now = [-jac[:, self.low], jac[:, self.high]]
        blocks_before = [np.zeros_like(blocks_now[0]), np.zeros_like(blocks_now[1])]
        if self.driven.size:
            drive = jac[:, self.driven]
            before = np.concatenate([np.zeros_like(drive[:1]), drive[:-1]])
            blocks_now += [drive, -drive]
            blocks_before += [-before, before]
        now = np.concatenate(blocks_now, axis=1)  # (N, rows, r)
        before = np.concatenate(blocks_before, axis=1)
        rows_per = now.shape[1]
        k, i, d = np.meshgrid(np.arange(n_steps), np.arange(rows_per), np.arange(r), indexing="ij")
        row = k * rows_per + i
        data = [now.ravel(), before[1:].ravel()]
        rows = [row.ravel(), row[1:].ravel()]
        cols = [(k * r + d).ravel(), ((k[1:] - 1) * r + d[1:]).ravel()]
        return sp.csr_matrix(
            (np.concatenate(data), (np.concatenate(rows), np.concatenate(cols))),
            shape=(n_steps * rows_per, n_steps * r),
        )


@dataclass(frozen=True)
class PolishReport:
    """What :func:`polish_path` did: iterations, last predicted decrease, worst violation."""

    iterations: int
    predicted: float
    violation: float
    value: float


def path_derivatives(problem: PathProblem, c: np.ndarray) -> tuple[np.ndarray, ...]:
    """phi_k, its gradient (N, r) and Hessian (N, r, r) in c, dq/dc (N, n, r) and d2q/dc2
    (N, n, r, r).

    Central differences with step DIFF_STEP (gradients, Jacobian) and 10 DIFF_STEP (the
    Hessians' three- and four-point stencils), every point of every step in one batch;
    joint differences of revolute joints wrapped.
    """
    n_steps, r = c.shape
    h, hh = DIFF_STEP, 10 * DIFF_STEP
    eye = np.eye(r)
    offsets = [np.zeros(r)]
    offsets += [s * h * eye[i] for i in range(r) for s in (1, -1)]
    offsets += [s * hh * eye[i] for i in range(r) for s in (1, -1)]
    pairs = [(i, j) for i in range(r) for j in range(i + 1, r)]
    for i, j in pairs:
        offsets += [hh * (a * eye[i] + b * eye[j]) for a, b in ((1, 1), (1, -1), (-1, 1), (-1, -1))]
    points = c[:, None, :] + np.array(offsets)[None]
    q = problem.configurations(points)
    phi = position_values(problem.model, problem.objective, q)  # (N, p)
    # joint values relative to the centre point, so that revolute wraps cancel
    rel = joint_difference(q, q[:, :1], problem.revolute)
    grad = np.empty((n_steps, r))
    hess = np.empty((n_steps, r, r))
    jac = np.empty((n_steps, q.shape[-1], r))
    jac2 = np.empty((n_steps, q.shape[-1], r, r))
    for i in range(r):
        plus, minus = 1 + 2 * i, 2 + 2 * i
        grad[:, i] = (phi[:, plus] - phi[:, minus]) / (2 * h)
        jac[:, :, i] = (rel[:, plus] - rel[:, minus]) / (2 * h)
        wp, wm = 1 + 2 * r + 2 * i, 2 + 2 * r + 2 * i
        hess[:, i, i] = (phi[:, wp] - 2 * phi[:, 0] + phi[:, wm]) / hh**2
        jac2[:, :, i, i] = (rel[:, wp] + rel[:, wm]) / hh**2
    base = 1 + 4 * r
    for m, (i, j) in enumerate(pairs):
        at = slice(base + 4 * m, base + 4 * m + 4)
        f, g = phi[:, at], rel[:, at]
        hess[:, i, j] = hess[:, j, i] = (f[:, 0] - f[:, 1] - f[:, 2] + f[:, 3]) / (4 * hh**2)
        jac2[:, :, i, j] = jac2[:, :, j, i] = (g[:, 0] - g[:, 1] - g[:, 2] + g[:, 3]) / (4 * hh**2)
    return phi[:, 0], grad, hess, jac, jac2


def _psd(hess: np.ndarray, floor: float) -> np.ndarray:
    """Each (r, r) block with its eigenvalues clipped to at least ``floor``."""
    values, vectors = np.linalg.eigh(hess)
    values = np.maximum(values, floor)
    return np.einsum("kij,kj,klj->kil", vectors, values, vectors)


def _solve_qp(
    p_mat: sp.csc_matrix,
    q_vec: np.ndarray,
    a_mat: sp.csc_matrix,
    tail: np.ndarray,
    first: np.ndarray,
    settings: object,
) -> tuple[np.ndarray, np.ndarray] | None:
    """min 1/2 x^T P x + q^T x s.t. A x <= [first; tail] by Clarabel: (x, the first block's
    multipliers), or None if it returned no finite point."""
    import clarabel

    b_vec = np.concatenate([first, tail])
    cones = [clarabel.NonnegativeConeT(len(b_vec))]
    answer = clarabel.DefaultSolver(p_mat, q_vec, a_mat, b_vec, cones, settings).solve()
    x = np.asarray(answer.x, dtype=float)
    if x.size != a_mat.shape[1] or not np.all(np.isfinite(x)):
        return None
    return x, np.asarray(answer.z, dtype=float)[: len(first)]


def _merits(problem: PathProblem, c: np.ndarray, penalty: float) -> tuple[np.ndarray, ...]:
    """Per-step merit w_k phi_k + penalty sum_i max(0, c_ki) (N,), phi (N,), constraints (N, rows).

    A step's rows are its joint limits and the drive limits from the step before it.
    """
    q = problem.configurations(c)
    phi = position_values(problem.model, problem.objective, q)
    cons = problem.constraints(q)
    merit = problem.weights * phi + penalty * np.sum(np.maximum(cons, 0.0), axis=1)
    return np.where(np.isfinite(merit), merit, math.inf), phi, cons


def polish_path(
    problem: PathProblem, c: np.ndarray, radius: float, iterations: int = 60, tol: float = 1e-12
) -> tuple[np.ndarray, PolishReport]:
    """Whole-path SQP in chart coordinates from ``c`` (N, r); see the module docstring.

    ``radius`` is the initial trust region of every step [chart units, rad]; each step
    keeps its own, doubled or quartered by the ratio of its actual to predicted decrease
    of the merit. Without drive limits the steps are independent and each step's trial
    is accepted on its own; with them the whole trial is, on the total merit. Returns the
    last accepted path and a :class:`PolishReport`; the loop stops when the predicted
    decrease falls below ``tol`` (1 + |I|) with the path feasible, or after ``iterations``.
    """
    import clarabel

    c = np.array(c, dtype=float)
    n_steps, r = c.shape
    w = problem.weights
    coupled = bool(problem.driven.size)
    grad = path_derivatives(problem, c)[1]
    # an exact l1 penalty must exceed the constraints' multipliers: along a chain of drive
    # limits a multiplier can carry the gradients of every later step
    penalty = 10.0 * float(np.sum(w * np.max(np.abs(grad), axis=1))) + 1.0
    merit, phi, cons = _merits(problem, c, penalty)
    radii = np.full(n_steps, float(radius))
    predicted, done = math.inf, 0
    duals = np.zeros_like(cons)
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    k_idx = np.repeat(np.arange(n_steps), r * r)
    i_idx = np.tile(np.repeat(np.arange(r), r), n_steps)
    j_idx = np.tile(np.tile(np.arange(r), r), n_steps)
    hrows, hcols = k_idx * r + i_idx, k_idx * r + j_idx
    upper = hrows <= hcols
    for done in range(1, iterations + 1):  # noqa: B007 (reported after the loop)
        _, grad, hess, jac, jac2 = path_derivatives(problem, c)
        # the Lagrangian's Hessian: the objective's and the constraints' curvature
        weights = problem.joint_weights(duals)
        hess = hess * w[:, None, None] + np.einsum("kj,kjab->kab", weights, jac2)
        hess = _psd(hess, max(1.0, float(np.max(np.abs(hess)))) * 1e-9)
        box = np.repeat(radii, r)
        # only the rows the trust region can reach: |G_i| radius + c_i >= 0 (the others hold
        # for every step of the region, by the linear model the QP uses)
        g_all = problem.constraint_rows(jac)
        reach = abs(g_all) @ box
        rows = np.flatnonzero(cons.ravel() + reach >= 0.0)
        g_rows = g_all[rows]
        m, nv = len(rows), n_steps * r
        p_mat = sp.csc_matrix(
            (hess.ravel()[upper], (hrows[upper], hcols[upper])), shape=(nv + m, nv + m)
        )
        q_vec = np.concatenate([(grad * w[:, None]).ravel(), np.full(m, penalty)])
        eye_s, eye_v = sp.identity(m, format="csr"), sp.identity(nv, format="csr")
        a_mat = sp.vstack(
            [
                sp.hstack([g_rows, -eye_s]),
                sp.hstack([sp.csr_matrix((m, nv)), -eye_s]),
                sp.hstack([eye_v, sp.csr_matrix((nv, m))]),
                sp.hstack([-eye_v, sp.csr_matrix((nv, m))]),
            ]
        ).tocsc()
        tail = np.concatenate([np.zeros(m), box, box])

        def solve(first: np.ndarray, qp: tuple = (p_mat, q_vec, a_mat, tail)) -> tuple | None:
            return _solve_qp(*qp, first, settings)

        answer = solve(-cons.ravel()[rows])
        if answer is None:
            break
        x, z = answer
        step = x[:nv].reshape(n_steps, r)
        slack = np.zeros(cons.size)
        slack[rows] = x[nv:]
        slack = slack.reshape(cons.shape)
        duals = np.zeros(cons.size)
        duals[rows] = np.clip(z, 0.0, penalty)
        duals = duals.reshape(cons.shape)
        model_k = (
            0.5 * np.einsum("ka,kab,kb->k", step, hess, step)
            + np.sum(grad * step, axis=1) * w
            + penalty * np.sum(slack, axis=1)
        )
        pred_k = penalty * np.sum(np.maximum(cons, 0.0), axis=1) - model_k
        predicted = float(np.sum(pred_k))
        violation = float(np.max(cons)) if cons.size else 0.0
        if predicted <= tol * (1.0 + abs(float(w @ phi))) and violation <= FEASIBILITY:
            break
        trial = c + step
        t_merit, t_phi, t_cons = _merits(problem, trial, penalty)
        # second-order correction: the same QP with the constraints' values at the trial,
        # less their linear part, so that the curvature of an active limit is corrected
        x2 = solve(-(t_cons.ravel()[rows] - g_rows @ step.ravel()))
        if x2 is not None:
            trial2 = c + x2[0][:nv].reshape(n_steps, r)
            s_merit, s_phi, s_cons = _merits(problem, trial2, penalty)
            better = s_merit < t_merit
            if coupled:
                better = np.full(n_steps, float(np.sum(s_merit)) < float(np.sum(t_merit)))
            trial = np.where(better[:, None], trial2, trial)
            t_merit = np.where(better, s_merit, t_merit)
            t_phi = np.where(better, s_phi, t_phi)
            t_cons = np.where(better[:, None], s_cons, t_cons)
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio_k = np.where(pred_k > 0, (merit - t_merit) / pred_k, -1.0)
        if coupled:
            total = float(np.sum(merit) - np.sum(t_merit)) / predicted if predicted > 0 else -1.0
            take = np.full(n_steps, total > 0.1)
        else:
            take = ratio_k > 0.1
        c = np.where(take[:, None], trial, c)
        merit = np.where(take, t_merit, merit)
        phi = np.where(take, t_phi, phi)
        cons = np.where(take[:, None], t_cons, cons)
        radii = np.where(ratio_k > 0.75, 2.0 * radii, np.where(ratio_k < 0.25, radii / 4.0, radii))
        if coupled and not take[0] and np.all(ratio_k >= 0.25):
            radii = radii / 4.0
        radii = np.clip(radii, 1e-12, float(radius) * 4.0)
        if np.all(radii <= 1e-12):
            break
    violation = float(np.max(cons)) if cons.size else 0.0
    return c, PolishReport(done, float(predicted), violation, float(w @ phi))
