"""The velocity-level whole-path plan of ``path-global`` (:func:`plan_velocity`): the least
integral of kinetic energy along the trajectory from the given start state, by a
whole-path SQP whose every iterate is an exactly feasible rollout. Not a plugin (a
leading underscore).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp

from rrbench.manipulator import Manipulator
from rrbench.methods._path_plan import FEASIBILITY, PathPlan, trapezoid_weights
from rrbench.trajectory import TaskTrajectory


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
