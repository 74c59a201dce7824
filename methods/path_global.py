"""Whole-path optimal resolution (``path-global``): the least integral of the objective.

Every other method, and every per-step reference, decides one step at a time. This one sees
the whole trajectory (:meth:`~rrbench.method.Method.plan`) and minimises the integral the
framework reports, the trapezoidal sum over the samples t_0 .. t_{N-1}

    I = sum_k w_k phi_k,   w_0 = (t_1 - t_0)/2,  w_k = (t_{k+1} - t_{k-1})/2,
    w_{N-1} = (t_{N-1} - t_{N-2})/2   [objective units x s]

(``objective_integral`` of :mod:`rrbench.run.metrics`), under the same constraints as the
methods it is compared with.

Position level (models with a chart of their self-motion manifold, ``chart_names``):

    minimise  sum_k w_k phi(q_k)
    s.t.      f(q_k) = x_d(t_k), g(q_k) = 0 (7.49)-(7.54), q_min <= q_k <= q_max (7.55)-(7.60),
              |q_k - q_{k-1}|_i <= v_i dt for every joint i with a drive limit v_i (k >= 1;
              k = 0 from the start configuration q_{-1} = q0), revolute differences wrapped.

q_k = chart(x_d(t_k), c_k) satisfies the task and the loop closure exactly, so the
unknowns are the chart coordinates c_k (r per step). Solved in two stages:

1. dynamic programming over a ``grid`` ^ r grid of the chart at every sample (numpy
   batches; cells outside the joint limits masked). Without drive limits the problem
   separates: each step's ``candidates`` best grid minima are kept. With drive limits
   the DP runs over macro-steps of m samples (m = the largest whole number with
   m v_min dt <= one grid spacing h, v_min the smallest finite rate limit), with a move
   of at most one cell per axis per macro-step (a 3^r min-filter of the cost-to-go, its
   argmin kept for the backward pass), the first node within a cell of q0; its route,
   interpolated linearly in c between the nodes, is the starting path;
2. a whole-path sequential quadratic program in c (:func:`polish_path`): the objective's
   gradient and Hessian from central differences (the Hessian's 2x2.. blocks clipped to
   positive semidefinite), the joint-limit and drive-limit rows linearised, an l1 penalty
   on their violation (elastic slacks), an infinity-norm trust region, each QP solved by
   Clarabel; steps accepted on the actual against the predicted decrease of the merit.

What is exact and what is not. Every returned configuration is on the manifold to
rounding (closed-form chart), inside the joint limits and within the drive limits to
``feasibility`` (1e-9), so the integral is that of a feasible path: an upper bound on
the whole-path optimum, never a claim below it. Without drive limits the answer is the
sum of the per-step optima to the resolution of a per-step grid reference: the polished
point of the best grid basin at each step (a basin narrower than a grid cell, spacing
2 pi / ``grid`` rad, can be missed: the same limit as ``reference-global``'s grid, and
the tests compare the two). With drive limits there is no lower bound: the DP's route
is resolution-limited (one cell per macro-step, h = 2 pi / ``grid``), the polish is a
local optimum of the whole-path problem from that route, so the value is "best known";
the message states the grid, the macro-step and the SQP's last predicted decrease (its
first-order stationarity).

Velocity level: see :func:`plan_velocity`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from rrbench.lie import joint_difference
from rrbench.manipulator import Manipulator
from rrbench.method import METHODS, Method, StepResult
from rrbench.methods._position import unwrap_revolute
from rrbench.objectives import Objective
from rrbench.params import ITERATIONS, Interval, Param
from rrbench.problem import State, StepProblem
from rrbench.trajectory import TaskTrajectory

#: Configurations evaluated per numpy batch in the grid stage.
BATCH = 1 << 18
#: Largest constraint violation of a path accepted as feasible [m or rad].
FEASIBILITY = 1e-9
#: Central-difference step in chart coordinates [rad] (gradients, Hessians, Jacobians).
DIFF_STEP = 1e-5


def trapezoid_weights(t: np.ndarray) -> np.ndarray:
    """w_k of the trapezoidal rule over the sample times ``t`` [s], shape (N,)."""
    t = np.asarray(t, dtype=float)
    w = np.zeros(len(t))
    if len(t) >= 2:
        dt = np.diff(t)
        w[:-1] += dt / 2
        w[1:] += dt / 2
    return w


def _grid_axes(model: Manipulator, points: int) -> tuple[list[np.ndarray], list[bool]]:
    """Grid coordinates per chart axis and which axes are periodic (span 2 pi)."""
    axes, periodic = [], []
    for lo, hi in np.asarray(model.chart_bounds, dtype=float):
        wraps = math.isclose(hi - lo, 2 * math.pi, rel_tol=1e-12)
        axes.append(np.linspace(lo, hi, points, endpoint=not wraps))
        periodic.append(wraps)
    return axes, periodic


def _value(model: Manipulator, objective: Objective, q: np.ndarray) -> np.ndarray:
    with np.errstate(all="ignore"):
        zeros = np.zeros_like(q)
        return np.asarray(objective.value(model, "position", q, zeros, q), dtype=float)


@dataclass
class PathProblem:
    """The position-level whole-path problem in chart coordinates (see the module docstring)."""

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


def _derivatives(problem: PathProblem, c: np.ndarray) -> tuple[np.ndarray, ...]:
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
    phi = _value(problem.model, problem.objective, q)  # (N, p)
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
    phi = _value(problem.model, problem.objective, q)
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
    grad = _derivatives(problem, c)[1]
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
        _, grad, hess, jac, jac2 = _derivatives(problem, c)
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


def _grid_values(problem: PathProblem, axes: list[np.ndarray]) -> np.ndarray:
    """phi on the chart grid at every sample, +inf outside the joint limits, (N, G, .., G)."""
    model = problem.model
    coords = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(axes))
    n_steps = len(problem.targets)
    values = np.full((n_steps, len(coords)), np.inf)
    chunk = max(1, BATCH // len(coords))
    for start in range(0, n_steps, chunk):
        x = problem.targets[start : start + chunk]
        q = model.chart(x[:, None, :], coords[None])
        inside = np.all(np.isfinite(q) & (q >= model.lower) & (q <= model.upper), axis=-1)
        phi = _value(model, problem.objective, q)
        values[start : start + chunk] = np.where(inside & np.isfinite(phi), phi, np.inf)
    return values.reshape((n_steps,) + tuple(len(a) for a in axes))


def _shifts(r: int) -> np.ndarray:
    return np.stack(np.meshgrid(*[[-1, 0, 1]] * r, indexing="ij"), -1).reshape(-1, r)


def _shifted(values: np.ndarray, shift: np.ndarray, periodic: list[bool]) -> np.ndarray:
    """values[cell + shift] at every cell (wrapping periodic axes, +inf off the others)."""
    out = values
    for axis, (s, wraps) in enumerate(zip(shift, periodic, strict=True)):
        if s == 0:
            continue
        out = np.roll(out, -int(s), axis=axis)
        if not wraps:
            index = [slice(None)] * out.ndim
            index[axis] = slice(-1, None) if s > 0 else slice(0, 1)
            out = out.copy()
            out[tuple(index)] = np.inf
    return out


def dp_route(
    values: np.ndarray, weights: np.ndarray, nodes: np.ndarray, periodic: list[bool], first: object
) -> np.ndarray:
    """Cells (len(nodes), r) of the least weighted sum over the node samples, moving at most
    one cell per axis between consecutive nodes; ``first`` is a boolean mask of the cells
    allowed at the first node. ``weights`` are the nodes' (summed over the samples they stand for).
    """
    shifts = _shifts(values.ndim - 1)
    cost = weights[-1] * values[nodes[-1]]
    choices = []
    for j in range(len(nodes) - 2, -1, -1):
        stacked = np.stack([_shifted(cost, s, periodic) for s in shifts])
        best = np.argmin(stacked, axis=0)
        choices.append(best)
        with np.errstate(invalid="ignore"):
            cost = weights[j] * values[nodes[j]] + np.min(stacked, axis=0)
    choices.reverse()
    start = np.where(first, cost, np.inf)
    cell = np.array(np.unravel_index(int(np.argmin(start)), start.shape))
    shape = np.array(start.shape)
    route = [cell]
    for best in choices:
        cell = cell + shifts[best[tuple(cell)]]
        cell = np.where(periodic, np.mod(cell, shape), np.clip(cell, 0, shape - 1))
        route.append(cell)
    return np.array(route)


def per_step_candidates(
    values: np.ndarray, periodic: list[bool], count: int
) -> tuple[np.ndarray, np.ndarray]:
    """The ``count`` best local minima (3^r neighbourhoods) of each sample's grid, (count, N, r),
    and their floors (count, N): the cell's value less twice its largest rise to a feasible
    neighbour (a first-order estimate of the basin's least value, as reference-global's
    pruning bound); a sample with fewer minima gets +inf floors for the missing ones."""
    from scipy.ndimage import maximum_filter, minimum_filter

    n_steps, r = len(values), values.ndim - 1
    modes = ["wrap" if wraps else "nearest" for wraps in periodic]
    out = np.zeros((count, n_steps, r), dtype=int)
    floors = np.full((count, n_steps), np.inf)
    for k in range(n_steps):
        grid = values[k]
        feasible = np.isfinite(grid)
        local = feasible & (grid <= minimum_filter(grid, size=3, mode=modes))
        cells = np.argwhere(local)
        if not len(cells):
            cells = np.argwhere(grid == np.min(grid))[:1]
        order = np.argsort(grid[tuple(cells.T)], kind="stable")[:count]
        cells = cells[order]
        highest = maximum_filter(np.where(feasible, grid, -np.inf), size=3, mode=modes)
        at = tuple(cells.T)
        floors[: len(cells), k] = grid[at] - 2.0 * (highest[at] - grid[at])
        out[:, k] = cells[np.minimum(np.arange(count), len(cells) - 1)]
    return out, floors


@dataclass(frozen=True)
class PathPlan:
    """A planned resolution: the level's unknown per step, its integral, how it was found."""

    solution: np.ndarray
    integral: float
    message: str
    certified: bool


def plan_position(
    model: Manipulator,
    trajectory: TaskTrajectory,
    objective: Objective,
    start: np.ndarray,
    grid: int = 64,
    candidates: int = 4,
    iterations: int = 60,
) -> PathPlan:
    """The position-level whole-path optimum of the module docstring (charted models)."""
    if not model.chart_names:
        raise ValueError(f"{model.identity} has no chart of its self-motion manifold")
    targets = np.asarray(trajectory.x, dtype=float)
    weights = trapezoid_weights(trajectory.t)
    problem = PathProblem(
        model, objective, targets, weights, np.asarray(start, float), trajectory.dt
    )
    axes, periodic = _grid_axes(model, grid)
    spacing = max(float(a[1] - a[0]) for a in axes)
    values = _grid_values(problem, axes)

    def coords(cells: np.ndarray) -> np.ndarray:
        return np.stack([axes[d][cells[..., d]] for d in range(len(axes))], axis=-1)

    n_steps = len(targets)
    if not problem.driven.size:
        found, floors = per_step_candidates(values, periodic, candidates)
        best_c, best_v = coords(found[0]), np.full(n_steps, np.inf)
        reports, polished = [], 0
        for j, cells in enumerate(found):
            # a basin whose floor is above the best polished value cannot win: skip it
            need = np.flatnonzero(floors[j] < best_v)
            if not need.size:
                continue
            polished += need.size
            sub = PathProblem(model, objective, targets[need], weights[need], problem.start, 0.0)
            c, report = polish_path(sub, coords(cells[need]), spacing, iterations)
            q = sub.configurations(c)
            ok = np.max(sub.constraints(q), axis=1) <= FEASIBILITY
            phi = np.where(ok, _value(model, objective, q), np.inf)
            take = phi < best_v[need]
            best_c[need[take]] = c[take]
            best_v[need[take]] = phi[take]
            reports.append(report)
        c = best_c
        how = (
            f"per-step grid {grid}^{len(axes)} (spacing {spacing:.3g} rad), "
            f"up to {candidates} basins a step ({polished} polished, the others pruned by "
            f"their floor) by the whole-path SQP "
            f"(last predicted decrease {max(r.predicted for r in reports):.2g})"
        )
        certified = True
    else:
        start_cell = _nearest_cell(
            model, values[0], model.chart(targets[0], _all_coords(axes)), start
        )
        c_start, lever = _start_coords(problem, coords(start_cell))
        # macro-steps long enough that one cell per macro-step moves the driven joints by at
        # most half their limit per sample (lever: their largest |dq/dc| row sum at the start)
        reach = float(np.min(problem.step_limit))
        stride = max(1, math.ceil(2.0 * spacing * lever / reach))
        nodes = np.unique(np.append(np.arange(0, n_steps, stride), n_steps - 1))
        owner = np.clip(np.searchsorted((nodes[1:] + nodes[:-1]) / 2, np.arange(n_steps)), 0, None)
        node_weights = np.bincount(owner, weights=weights, minlength=len(nodes))
        first = np.zeros(values.shape[1:], dtype=bool)
        first[tuple(start_cell)] = True
        route = coords(dp_route(values, node_weights, nodes, periodic, first))
        route[0] = c_start
        route = np.where(periodic, np.unwrap(route, axis=0), route)
        c0 = np.stack(
            [np.interp(np.arange(n_steps), nodes, route[:, d]) for d in range(len(axes))], -1
        )
        tries = {"DP route": c0, "hold": np.tile(c_start, (n_steps, 1))}
        best = None
        for label, path in tries.items():
            c, report = polish_path(problem, path, spacing, iterations)
            if best is None or (
                report.violation <= FEASIBILITY
                and (best[2].violation > FEASIBILITY or report.value < best[2].value)
            ):
                best = (label, c, report)
        label, c, report = best
        how = (
            f"DP over macro-steps of {stride} samples, grid {grid}^{len(axes)} "
            f"(spacing {spacing:.3g} rad, one cell a macro-step); the whole-path SQP from "
            f"its route and from holding the start's chart point, best feasible: {label} "
            f"({report.iterations} iterations, last predicted decrease {report.predicted:.2g}, "
            f"worst violation {report.violation:.2g}): best known, no lower bound"
        )
        certified = False
    q = problem.configurations(c)
    violation = float(np.max(problem.constraints(q)))
    if not violation <= FEASIBILITY:
        raise RuntimeError(f"no feasible path found: worst violation {violation:.3g} ({how})")
    path = np.empty_like(q)
    near = np.asarray(start, dtype=float)
    for k in range(n_steps):
        path[k] = near = unwrap_revolute(model, q[k], near)
    integral = float(weights @ _value(model, objective, path))
    return PathPlan(path, integral, f"path-global: integral {integral:.10g}; {how}", certified)


def _start_coords(problem: PathProblem, guess: np.ndarray) -> tuple[np.ndarray, float]:
    """Chart point over x_0 nearest the start q0 (Gauss-Newton on the wrapped joint
    differences from ``guess``), and the driven joints' largest row sum of |dq/dc| there."""
    one = PathProblem(
        problem.model,
        problem.objective,
        problem.targets[:1],
        problem.weights[:1],
        problem.start,
        problem.dt,
    )
    c = np.array(guess, dtype=float)[None, :]
    for _ in range(20):
        jac = _derivatives(one, c)[3][0]
        residual = joint_difference(one.configurations(c)[0], problem.start, problem.revolute)
        move = np.linalg.lstsq(jac, -residual, rcond=None)[0]
        c = c + move
        if np.max(np.abs(move)) < 1e-13:
            break
    jac = _derivatives(one, c)[3][0]
    lever = (
        float(np.max(np.sum(np.abs(jac[problem.driven]), axis=1))) if problem.driven.size else 1.0
    )
    return c[0], max(lever, 1e-9)


def _all_coords(axes: list[np.ndarray]) -> np.ndarray:
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(axes))


def _nearest_cell(
    model: Manipulator, values: np.ndarray, q: np.ndarray, to: np.ndarray
) -> np.ndarray:
    """The feasible grid cell whose configuration is nearest ``to`` (revolute joints wrapped)."""
    delta = joint_difference(q, np.asarray(to, float), model.revolute)
    distance = np.where(np.isfinite(values.ravel()), np.sum(delta**2, axis=-1), np.inf)
    return np.array(np.unravel_index(int(np.argmin(distance)), values.shape))


def _rollout(
    model: Manipulator,
    trajectory: TaskTrajectory,
    start: np.ndarray,
    proposal: np.ndarray,
    gain: float,
) -> tuple[np.ndarray, np.ndarray]:
    """States q (N, n) and rates qd (N, n) of the explicit scheme q_{k+1} = q_k + qd_k dt
    (7.103) from ``start``, each qd_k the M(q_k)-nearest rate to ``proposal[k]`` that solves
    the step's equations A(q_k) qd = b_k exactly (rrbench.problem.build_step's A and b):
    qd = p + M^-1 A^T (A M^-1 A^T)^-1 (b - A p). Zero proposals give the least-kinetic-energy
    rate of every step (qp-velocity's answer where no bound is active)."""
    n_steps = trajectory.n_steps
    q = np.empty((n_steps, model.n_joints))
    qd = np.empty_like(q)
    state = np.array(start, dtype=float)
    zeros = np.zeros(model.n_loops)
    for k in range(n_steps):
        q[k] = state
        a = model.constraint_jacobian(state)
        b = np.concatenate(
            [
                trajectory.xd[k] + gain * (trajectory.x[k] - model.task(state)),
                zeros - gain * model.loop_closure(state),
            ]
        )
        mass = model.mass_matrix(state)
        inv_at = np.linalg.solve(mass, a.T)
        p = proposal[k]
        qd[k] = p + inv_at @ np.linalg.solve(a @ inv_at, b - a @ p)
        state = state + qd[k] * trajectory.dt
    return q, qd


def _velocity_derivatives(
    model: Manipulator, trajectory: TaskTrajectory, q: np.ndarray, qd: np.ndarray, gain: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """At every step: A_k (N, m+k, n), D_k = d(A qd_k - b_k)/dq (N, m+k, n), M_k (N, n, n) and
    dKE/dq at fixed qd (N, n); the q-derivatives by central differences (step 1e-6, one batch)."""
    n_steps, n = q.shape
    h = 1e-6
    offsets = np.concatenate([np.eye(n), -np.eye(n)]) * h
    points = q[:, None, :] + offsets[None]
    rates = np.broadcast_to(qd[:, None, :], points.shape)

    def residual(x: np.ndarray, v: np.ndarray) -> np.ndarray:
        a = model.constraint_jacobian(x)
        task = trajectory.xd[:n_steps, None] + gain * (trajectory.x[:n_steps, None] - model.task(x))
        loop = -gain * model.loop_closure(x) if model.n_loops else np.zeros(x.shape[:-1] + (0,))
        return np.einsum("...ij,...j->...i", a, v) - np.concatenate([task, loop], axis=-1)

    res = residual(points, rates)
    d = np.swapaxes((res[:, :n] - res[:, n:]) / (2 * h), 1, 2)
    ke = model.kinetic_energy(points, rates)
    grad = (ke[:, :n] - ke[:, n:]) / (2 * h)
    return model.constraint_jacobian(q), d, model.mass_matrix(q), grad


def _block_diagonal(blocks: np.ndarray) -> sp.bsr_matrix:
    """The block-diagonal sparse matrix of ``blocks`` (N, r, c), shape (N r, N c), built
    at once (scipy.sparse.block_diag converts the N blocks one by one)."""
    count = len(blocks)
    if not blocks.size:
        return sp.csr_matrix((count * blocks.shape[1], count * blocks.shape[2]))
    return sp.bsr_matrix(
        (blocks, np.arange(count), np.arange(count + 1)),
        shape=(count * blocks.shape[1], count * blocks.shape[2]),
    )


def plan_velocity(
    model: Manipulator,
    trajectory: TaskTrajectory,
    start: np.ndarray,
    gain: float = 0.0,
    iterations: int = 40,
    tol: float = 1e-10,
) -> PathPlan:
    """The velocity-level whole-path problem from the start configuration ``start``:

        minimise  sum_k w_k 1/2 qd_k^T M(q_k) qd_k   [J s]
        s.t.      q_{k+1} = q_k + qd_k dt (7.103),  A(q_k) qd_k = b_k (5.23)-(5.24),
                  q_min <= q_{k+1} <= q_max (7.106)-(7.107),  |qd_k| <= v (drive limits),

    the discrete optimal-control problem every velocity-level method of the scenario
    faces (Nakamura and Hanafusa; Kazerounian and Wang, 1988), with the scenario's
    feedback gain ``gain`` in b_k. Sequential quadratic programming with every iterate
    exactly feasible: from the least-kinetic-energy rollout (:func:`_rollout` with zero
    proposals: qp-velocity's answers), each iteration solves, by Clarabel, the QP of the
    whole path in (dq_k, dqd_k) with the dynamics, the step equations linearised
    (D_k by central differences), the bounds, an infinity-norm trust region on dqd, the
    Hessian the kinetic energy's in qd (w_k M_k) and its q-gradient linear; the new rates
    are then re-rolled out (each projected onto its step's equations at the new state),
    so the integral compared is always that of a feasible resolution, accepted when it
    decreases by at least a tenth of the QP's prediction.

    Exact: every returned step solves its equations to rounding and the integral is that
    of the framework's own integration of these rates, so it is an upper bound on the
    optimum and never above the greedy start (qp-velocity, where no bound is active).
    Not exact: a local optimum (the problem is not convex: M and A depend on q), to the
    SQP's last predicted decrease, which the message states; no lower bound ("best known").
    A start whose least-kinetic-energy rollout already leaves a bound is not handled: the
    plan raises (RuntimeError), and such a scenario has no path gap.
    """
    import clarabel

    n_steps, n, dt = trajectory.n_steps, model.n_joints, trajectory.dt
    w = trapezoid_weights(trajectory.t)
    start = np.array(start, dtype=float)
    v = model.rate_limit

    def feasible(q: np.ndarray, qd: np.ndarray) -> bool:
        nxt = q + qd * dt
        with np.errstate(invalid="ignore"):
            inside = np.all((nxt >= model.lower - FEASIBILITY) & (nxt <= model.upper + FEASIBILITY))
        return bool(inside and np.all(np.abs(qd) <= v + FEASIBILITY))

    def integral(q: np.ndarray, qd: np.ndarray) -> float:
        return float(w @ model.kinetic_energy(q, qd))

    q, qd = _rollout(model, trajectory, start, np.zeros((n_steps, n)), gain)
    if not feasible(q, qd):
        raise RuntimeError("the least-kinetic-energy rollout leaves a bound: not handled")
    value = integral(q, qd)
    greedy = value
    radius = float(np.max(np.abs(qd))) + 1e-3
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    predicted, done = math.inf, 0
    nq = n_steps * n
    # the rows that do not change between iterations: the dynamics, the bounds' and the
    # trust region's (only their right-hand sides do)
    eye = sp.identity(nq, format="csr")
    shift = sp.diags([np.ones(nq - n)], [-n], shape=(nq, nq), format="csr")
    dynamics = sp.hstack([eye - shift, -dt * shift])  # dq_{k+1} - dq_k - dt dqd_k = 0, dq_0 = 0
    inequality = []
    for j in range(n):
        pick = sp.csr_matrix(
            (np.ones(n_steps), (np.arange(n_steps), np.arange(n_steps) * n + j)),
            shape=(n_steps, nq),
        )
        nxt_rows = sp.hstack([pick, dt * pick])
        if np.isfinite(model.upper[j]):
            inequality.append(nxt_rows)
        if np.isfinite(model.lower[j]):
            inequality.append(-nxt_rows)
        rate_rows = sp.hstack([sp.csr_matrix((n_steps, nq)), pick])
        if np.isfinite(v[j]):
            inequality += [rate_rows, -rate_rows]
    trust = sp.hstack([sp.csr_matrix((nq, nq)), eye])
    inequality = sp.vstack([*inequality, trust, -trust]).tocsr()
    for done in range(1, iterations + 1):  # noqa: B007 (reported after the loop)
        a_k, d_k, m_k, g_k = _velocity_derivatives(model, trajectory, q, qd, gain)
        rows = a_k.shape[1]
        # unknowns x = [dq_0 .. dq_{N-1}, dqd_0 .. dqd_{N-1}]
        p_mat = sp.block_diag([sp.csc_matrix((nq, nq)), _block_diagonal(w[:, None, None] * m_k)])
        p_mat = sp.triu(p_mat, format="csc")
        lin = np.concatenate(
            [(w[:, None] * g_k).ravel(), (w[:, None] * np.einsum("kij,kj->ki", m_k, qd)).ravel()]
        )
        equations = sp.hstack([_block_diagonal(d_k), _block_diagonal(a_k)])
        bound = []
        nxt = q + qd * dt
        for j in range(n):  # in the order of the rows of ``inequality``
            if np.isfinite(model.upper[j]):
                bound.append(model.upper[j] - nxt[:, j])
            if np.isfinite(model.lower[j]):
                bound.append(nxt[:, j] - model.lower[j])
            if np.isfinite(v[j]):
                bound += [v[j] - qd[:, j], v[j] + qd[:, j]]
        bound += [np.full(nq, radius), np.full(nq, radius)]
        a_mat = sp.vstack([dynamics, equations, inequality]).tocsc()
        b_vec = np.concatenate([np.zeros(nq + n_steps * rows), *bound])
        cones = [
            clarabel.ZeroConeT(nq + n_steps * rows),
            clarabel.NonnegativeConeT(len(b_vec) - nq - n_steps * rows),
        ]
        answer = clarabel.DefaultSolver(p_mat, lin, a_mat, b_vec, cones, settings).solve()
        x = np.asarray(answer.x, dtype=float)
        if x.size != 2 * nq or not np.all(np.isfinite(x)):
            break
        step = x[nq:].reshape(n_steps, n)
        model_value = 0.5 * np.einsum("k,ki,kij,kj->", w, step, m_k, step) + lin @ x
        predicted = -float(model_value)
        if predicted <= tol * (1.0 + abs(value)):
            break
        trial_q, trial_qd = _rollout(model, trajectory, start, qd + step, gain)
        trial = integral(trial_q, trial_qd)
        ratio = (value - trial) / predicted
        if feasible(trial_q, trial_qd) and ratio > 0.1:
            q, qd, value = trial_q, trial_qd, trial
            if ratio > 0.75:
                radius *= 2.0
        else:
            radius /= 4.0
            if radius < 1e-12:
                break
    message = (
        f"path-global: integral {value:.10g} J s, {value - greedy:.3g} against the "
        f"least-kinetic-energy rollout; whole-path SQP, {done} iterations, last predicted "
        f"decrease {predicted:.2g}: a local optimum, best known, no lower bound"
    )
    return PathPlan(qd, value, message, False)


@METHODS.register
class PathGlobal(Method):
    """The whole-path optimum of the scenario's integral: chart DP plus a whole-path SQP."""

    name = "path-global"
    description = "whole-path optimum of the objective's integral (chart DP, whole-path SQP)"
    levels = ("position", "velocity")
    path_references = {
        "position": ("potential", "joint-limit", "force-norm"),
        "velocity": ("kinetic",),
    }
    parameters = {
        "grid": Param(64, Interval(int, 4, 4096)),
        "candidates": Param(4, Interval(int, 1, 64)),
        "iterations": Param(60, ITERATIONS),
    }

    @classmethod
    def certifies(cls, model: Manipulator, objective: str | None = None) -> bool:
        """A whole-path plan needs the model's chart (the position level's DP does)."""
        return bool(model.chart_names)

    def setup(self, model: Manipulator) -> None:
        self.model = model
        self.planned: PathPlan | None = None

    def plan(
        self, trajectory: TaskTrajectory, level: str, objective: Objective, state: State
    ) -> None:
        """Solve the whole path once; :meth:`step` then hands out its samples."""
        if level == "velocity":
            if objective.name != "kinetic":
                raise ValueError(f"the velocity level plans kinetic only, not {objective.name!r}")
            if self.params["project"]:
                raise ValueError("project=true is not planned: the plan integrates open loop")
            self.planned = plan_velocity(
                self.model,
                trajectory,
                state.q,
                gain=self.params["feedback_gain"],
                iterations=self.params["iterations"],
            )
            return
        self.planned = plan_position(
            self.model,
            trajectory,
            objective,
            state.q,
            grid=self.params["grid"],
            candidates=self.params["candidates"],
            iterations=self.params["iterations"],
        )

    def step(self, problem: StepProblem) -> StepResult:
        if self.planned is None:
            return StepResult(problem.u0, converged=False, message="no plan")
        return StepResult(
            self.planned.solution[problem.step].copy(),
            converged=True,
            message=self.planned.message if problem.step == 0 else "",
        )
