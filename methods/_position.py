"""What the position-level methods and references share: starts on the self-motion
manifold, local solves from them, the wrapped joint distance, and the Newton-KKT polish
of a point with its active joint limits. Not a plugin (a leading underscore): the
built-in methods and the trusted references import it, never each other."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rrbench.lie import joint_difference, wrap_angle
from rrbench.manipulator import Manipulator
from rrbench.method import StepResult
from rrbench.problem import StepProblem

#: Rejection-sampling rounds of chart starts before giving up on the missing ones.
CHART_ROUNDS = 20


#: Random joint vectors assembled per start wanted, on models without a chart.
ASSEMBLY_ATTEMPTS = 4


def unwrap_revolute(model: Manipulator, q: np.ndarray, near: np.ndarray) -> np.ndarray:
    """``q`` with its unlimited revolute joints moved by whole turns to lie within pi of ``near``.

    q_i <- near_i + wrap(q_i - near_i), wrap into [-pi, pi) [rad]; other joints unchanged.
    """
    q = np.array(q, dtype=float)
    near = np.asarray(near, dtype=float)
    turn = model.revolute & np.isinf(model.lower) & np.isinf(model.upper)
    q[turn] = near[turn] + wrap_angle(q[turn] - near[turn])
    return q


def inside_limits(model: Manipulator, q: np.ndarray) -> np.ndarray:
    """True where every joint of ``q`` (shape (..., n)) is finite and within its limits."""
    q = np.asarray(q, dtype=float)
    return np.all(np.isfinite(q) & (q >= model.lower) & (q <= model.upper), axis=-1)


def random_feasible_starts(
    model: Manipulator,
    target: np.ndarray,
    count: int,
    rng: np.random.Generator,
    near: np.ndarray,
) -> np.ndarray:
    """Up to ``count`` random configurations over ``target`` within the joint limits, (c, n).

    See the module docstring for the two sampling schemes. Fewer than ``count``
    rows come back only when feasible configurations are too rare to find (chart:
    after CHART_ROUNDS batches; no chart: among ASSEMBLY_ATTEMPTS * ``count``
    assemblies).
    """
    n = model.n_joints
    if count <= 0:
        return np.zeros((0, n))
    if model.chart_names:
        bounds = np.asarray(model.chart_bounds, dtype=float)
        found: list[np.ndarray] = []
        have = 0
        batch = max(256, 16 * count)
        for _ in range(CHART_ROUNDS):
            coords = rng.uniform(bounds[:, 0], bounds[:, 1], size=(batch, len(bounds)))
            q = model.chart(target, coords)
            q = q[inside_limits(model, q)]
            found.append(q)
            have += len(q)
            if have >= count:
                break
        return np.concatenate(found)[:count]
    lower, upper = model.lower, model.upper
    limited = np.isfinite(lower) & np.isfinite(upper)
    revolute = model.revolute
    attempts = ASSEMBLY_ATTEMPTS * count
    q = np.asarray(near, dtype=float) + np.where(
        revolute,
        rng.uniform(-np.pi, np.pi, size=(attempts, n)),
        rng.standard_normal(size=(attempts, n)),
    )
    box = rng.uniform(np.where(limited, lower, 0.0), np.where(limited, upper, 1.0), (attempts, n))
    q = np.where(limited, box, q)
    starts = []
    for row in q:
        assembly = model.assemble(row, target=target, tol=1e-10)
        if assembly.converged and inside_limits(model, assembly.q):
            starts.append(assembly.q)
            if len(starts) == count:
                break
    return np.array(starts).reshape(-1, n)


def local_solves(
    problem: StepProblem, starts: np.ndarray, **slsqp_params: object
) -> tuple[list[StepResult], np.ndarray]:
    """The ``slsqp`` plugin's step from each row of ``starts``: the results and objective values.

    A run that did not converge has value +inf, so that it never wins. Each run
    solves a copy of ``problem`` with its own warm start; the copies' evaluation
    counts are added to ``problem``'s, which is otherwise left untouched.
    """
    from dataclasses import replace

    from rrbench.methods.slsqp import SLSQP

    solver = SLSQP(**slsqp_params)
    results, values = [], []
    for start in starts:
        copy = replace(problem, u0=np.array(start, dtype=float))
        out = solver.step(copy)
        results.append(out)
        value = float(copy.cost(out.solution)) if out.converged else math.inf
        values.append(value if math.isfinite(value) else math.inf)
        problem.evaluations += copy.evaluations
        problem.gradient_evaluations += copy.gradient_evaluations
    return results, np.array(values, dtype=float)


#: A joint this close to a limit [m or rad] has that limit active.
LIMIT_SLACK = 1e-7


def joint_distance(model: Manipulator, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """max_i |a_i - b_i| over the joints, revolute differences wrapped into [-pi, pi) [m or rad].

    Broadcasts over leading axes. Every objective is 2 pi-periodic in an unlimited revolute
    joint and a limited one cannot wrap, so wrapping every revolute joint is safe.
    """
    return np.max(np.abs(joint_difference(a, b, model.revolute)), axis=-1)


@dataclass(frozen=True)
class NewtonResult:
    """The outcome of :func:`newton_kkt`: the point, whether it is a certified local minimum."""

    q: np.ndarray
    converged: bool
    iterations: int
    message: str


def newton_kkt(
    problem: StepProblem,
    start: np.ndarray,
    max_iter: int = 25,
    xtol: float = 1e-8,
    ctol: float = 1e-10,
    fd_step: float = 1e-7,
    max_step: float = 0.5,
) -> NewtonResult:
    """Newton's method on the KKT system of the position-level step, with an active set.

        Minimise phi(q) s.t. c(q) = 0 (7.49)-(7.54), lower <= q <= upper (7.55)-(7.60).
        Joints on a bound are pinned (P), the others free (F); each iteration solves

            [H_FF  J_F^T] [dq_F]     [grad phi_F]
            [J_F     0  ] [lam ] = - [c         ]

        with J = dc/dq and H the Hessian of the Lagrangian phi + lam^T c, by forward
        differences (step ``fd_step``) of its gradient, all n + 1 points in one batch.
        A step is cut to ``max_step`` [m or rad] and at the first bound it crosses, which
        is then pinned. Where c = 0 (to ``ctol``) and the step is below ``xtol`` (the
    error left in phi is then of order H xtol^2, and the step is taken) a
        pinned joint whose bound multiplier has the wrong sign (dL/dq_j > 0 at an upper
        bound, < 0 at a lower one) is freed; the point is accepted only when every
        multiplier has the right sign and the reduced Hessian Z^T H_FF Z (Z spanning the
        null space of J_F) is positive definite: a strict local minimum, not a saddle.
        Never raises; ``converged=False`` says why.
    """
    model = problem.model
    lower, upper = problem.lower, problem.upper
    n = model.n_joints
    q = np.clip(np.array(start, dtype=float), lower, upper)
    pinned = (q - lower <= LIMIT_SLACK) | (upper - q <= LIMIT_SLACK)
    offsets = np.vstack([np.zeros(n), fd_step * np.eye(n)])
    lam = None
    for it in range(1, max_iter + 1):
        free = ~pinned
        points = q + offsets
        grads = problem.cost_gradient(points)
        jacs = problem.equality_jacobian(points)
        c = problem.equality(q)
        jf = jacs[0][:, free]
        m = len(c)
        if free.sum() < m:
            return NewtonResult(q, False, it, "more joints on limits than free ones")
        if lam is None:
            lam = np.linalg.lstsq(jf.T, -grads[0][free], rcond=None)[0]
        grad_l = grads + np.einsum("kmn,m->kn", jacs, lam)
        hess = (grad_l[1:] - grad_l[0]) / fd_step
        hess = 0.5 * (hess + hess.T)
        nf = int(free.sum())
        kkt = np.zeros((nf + m, nf + m))
        kkt[:nf, :nf] = hess[np.ix_(free, free)]
        kkt[:nf, nf:] = jf.T
        kkt[nf:, :nf] = jf
        rhs = -np.concatenate([grads[0][free], c])
        try:
            sol = np.linalg.solve(kkt, rhs)
        except np.linalg.LinAlgError:
            return NewtonResult(q, False, it, "singular KKT matrix")
        if not np.all(np.isfinite(sol)):
            return NewtonResult(q, False, it, "non-finite Newton step")
        dq = np.zeros(n)
        dq[free] = sol[:nf]
        lam = sol[nf:]
        if np.max(np.abs(dq)) <= xtol and np.max(np.abs(c)) <= ctol:
            q = np.clip(q + dq, lower, upper)  # the last step is below xtol: take it
            mult = grads[0] + jacs[0].T @ lam  # dL/dq: the bound multipliers, signed
            scale = 1e-9 * max(1.0, float(np.max(np.abs(grads[0]))))
            wrong = pinned & (
                ((upper - q <= LIMIT_SLACK) & (mult > scale))
                | ((q - lower <= LIMIT_SLACK) & (mult < -scale))
            )
            if wrong.any():
                pinned[int(np.argmax(np.where(wrong, np.abs(mult), -np.inf)))] = False
                continue
            null = _null_space(jf)
            if null.shape[1] and np.linalg.eigvalsh(null.T @ kkt[:nf, :nf] @ null)[0] <= 0:
                return NewtonResult(q, False, it, "a saddle point or maximum, not a minimum")
            return NewtonResult(q, True, it, f"KKT point in {it} Newton iterations")
        biggest = float(np.max(np.abs(dq)))
        alpha = min(1.0, max_step / biggest) if biggest > 0 else 1.0
        with np.errstate(divide="ignore", invalid="ignore"):
            to_upper = np.where(free & (dq > 0), (upper - q) / dq, np.inf)
            to_lower = np.where(free & (dq < 0), (lower - q) / dq, np.inf)
        reach = np.minimum(to_upper, to_lower)
        first = int(np.argmin(reach))
        if reach[first] < alpha:
            alpha = float(reach[first])
            q = q + alpha * dq
            q[first] = upper[first] if dq[first] > 0 else lower[first]
            pinned[first] = True
        else:
            q = q + alpha * dq
    return NewtonResult(q, False, max_iter, f"no KKT point in {max_iter} Newton iterations")


def _null_space(a: np.ndarray) -> np.ndarray:
    """An orthonormal basis of the null space of ``a`` (columns)."""
    _, sigma, vt = np.linalg.svd(a)
    rank = int(np.sum(sigma > 1e-12 * max(1.0, sigma[0] if sigma.size else 0.0)))
    return vt[rank:].T
