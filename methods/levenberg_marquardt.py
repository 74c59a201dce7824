"""Levenberg-Marquardt inverse kinematics on the SE(3) error, restarted at random within a time
budget, then descent of the objective over the self-motion.

The built-in that stands beside TRAC-IK and Robotics Toolbox's ``ik_LM``: the same damped
Gauss-Newton iteration with random restarts, written on the framework's Manipulator API only
(``task``, ``task_jacobian``, ``loop_closure``, ``loop_closure_jacobian`` and, for a task with an
orientation, ``task_transform``, ``frame_transform``, ``frame_jacobian``), so it runs on every
model: ``panda-7dof[task=pose]``, ``urdf`` models, the closed chains.

Residual at q (all joints), in the model's task units:

- a task with an orientation (``task_transform(x)`` names the frame transform of a task point x:
  position, then three orientation coordinates)::

      e(q) = [p_d - p(q);  log(R_d R(q)^T);  -g(q)]   [m, rad, m]

  from ``frame_transform(q)``; log is the rotation vector of SO(3) (axis times angle, base axes),
  so ||e_rot|| is the rotation angle of R_d^T R: no difference of Euler angles, which wrap and
  weigh the axes unevenly. The Gauss-Newton model is J = [J_v; J_w; g_q] with
  ``frame_jacobian(q)`` the geometric Jacobian in base axes. (The exact derivative of log differs
  by the inverse left Jacobian of SO(3), which is I at the solution: the model is exact to first
  order where convergence is decided, as in TRAC-IK and ``ik_LM``.)
- any other task: e(q) = [x_d - f(q); -g(q)] with J = [f_q; g_q].

Step (Levenberg 1944, Marquardt 1963; damping update of Nielsen 1999)::

    dq = (J^T J + mu I)^-1 J^T e,   mu = lambda max(diag(J^T J)) + damping,

with lambda = 1e-2 at the start of a search. A joint at a limit that the step would push further
out is frozen (its column of J zeroed, the step solved again: an active set, which from random
starts converges half again as often as clipping alone, measured on the Panda). The step is
scaled down so that its largest joint component is at most ``max_step`` [rad or m] and projected
onto the limits (clipped): every iterate is inside them. A step is kept if ||e|| decreases
(lambda <- lambda min(1/3, ||e'|| / ||e||), e' the new error: the more the step cut the error,
the closer the Gauss-Newton model, the less damping; measured on six robots, this saves a
fraction of an iteration a solve over lambda / 3. The Jacobian is evaluated only at kept steps,
except where the model gives e and J in one call, ``frame_state``: a serial pose task, one
Pinocchio call an iterate on ``urdf`` models), else lambda <- lambda nu, nu <- 2 nu. A search
has converged when ||e||_2 <= ``tolerance``; it gives up after ``iterations`` evaluations, or
once lambda exceeds 1e8 (stalled at a limit or a singularity).

Searches: the first from the warm start u0 (the previous answer, or the task source's seed);
then configurations drawn uniformly within the limits (a joint without limits: within pi of u0,
or u0 plus a standard normal [m] if prismatic) from the scenario's seeded generator, one at a
time or, with ``batch`` > 1, ``batch`` at once iterated in lockstep as numpy batches (one model
call per iteration for the whole batch), until one converges, ``timeout`` seconds of the step
have passed (0: no time budget), or ``max_searches`` starts were tried. Like TRAC-IK's, the
outcome of a time budget depends on the machine's speed; without one (the default) the work is
bounded by ``max_searches`` and ``iterations`` and the answer is reproducible from the seed.

Self-motion: from the converged configuration, projected quasi-Newton descent of the
scenario's objective phi on the solution manifold and the joint limits, until its optimality
test holds::

    r = N g = g - A^T nu,  N = I - A^+ A,  nu = (A^+)^T g,  g = grad phi,
    A = [J; rows e_i, i in W],

    converged when ||r||_inf <= ``optimality`` max(1, ||g||_inf)   [phi units per rad or m]

(r is the gradient projected on the tangent space of the manifold with the joints of W held,
nu the least-squares multipliers). The active set W starts as the joints on a limit (within
1e-9 rad or m of it) and drops, one at a time, the one whose multiplier has the wrong sign by
most (at a lower limit nu_i >= 0, at an upper one nu_i <= 0: the KKT conditions) while that is
by more than the same tolerance; so a configuration that passed the test is a KKT point of phi
on the manifold and the box to that tolerance. A descent step::

    q' = clip(q + t d),  d = -N H r,  t = 1, 1/4, 1/16, ... (||t d||_inf <= max_step),

is corrected back onto e = 0 by at most three Gauss-Newton steps q' <- clip(q' + J_W^+ e) (J_W:
J with the columns of the joints on a limit zeroed, so that they stay there) and kept if
||e(q')|| <= ``tolerance`` and the merit phi + lambda^T e decreases (lambda = the first m
entries of nu, the multipliers of J's m rows: to first order the merit is phi at the nearest
point of the manifold, so an offset of up to ``tolerance`` off it does not decide the
comparison). H is a BFGS estimate of the inverse Hessian on the tangent space, updated from
the kept steps and the change of r (:func:`_bfgs_update`) and reset to a gradient step of
0.1 ``max_step`` whenever W changes. The descent ends converged when the test holds; after
``refine`` steps, at the time budget, or once no decrease is found down to a step of 1e-9 rad,
the step is returned unconverged (``converged=False``: a valid IK solution, with the reason and
||r||_inf in its message). ``refine=0`` returns the first solution found, like TRAC-IK's Speed
mode, with no optimality claim.
"""

from __future__ import annotations

import math
import time
from typing import ClassVar

import numpy as np
from scipy.linalg.lapack import dposv as _DPOSV

from rrbench.lie import rotation_log
from rrbench.manipulator import Manipulator
from rrbench.method import METHODS, Method, StepResult
from rrbench.params import NON_NEGATIVE, POSITIVE, Interval, Param
from rrbench.problem import StepProblem

#: Initial lambda of a search (relative to max diag(J^T J)).
LAMBDA0 = 1e-2
#: Largest factor of lambda at a kept step (it falls at least 3-fold; module docstring).
LAMBDA_DOWN = 1.0 / 3.0
#: lambda above which a search counts as stalled.
MAX_LAMBDA = 1e8
#: Gauss-Newton corrections back onto the solution manifold per self-motion step.
CORRECTIONS = 3
#: A joint this close to a limit counts as on it in the self-motion's active set [rad or m].
ON_LIMIT = 1e-9
_ACOS, _SIN = math.acos, math.sin  # module globals: no attribute lookup in the pose error


def has_orientation(model: Manipulator) -> bool:
    """Whether the model's task names a frame orientation (``task_transform`` accepts it)."""
    if model.task_dim != 6:
        return False
    try:
        model.task_transform(np.zeros(6))
    except (NotImplementedError, ValueError):
        return False
    return True


class Residual:
    """e(q) and J(q) of the module docstring for one target, batched over leading axes.

    With an orientation: ``frame_transform`` for e and ``frame_jacobian`` (geometric, base
    axes) for J, the Manipulator API's pose functions; otherwise ``task`` and
    ``task_jacobian``. ``evaluations`` counts configurations at which e was evaluated;
    ``low`` and ``high`` are the joint limits as lists of floats.
    """

    def __init__(self, model: Manipulator, target: np.ndarray, pose: bool | None = None) -> None:
        self.model = model
        self.target = np.asarray(target, dtype=float)
        self.pose = has_orientation(model) if pose is None else pose
        self.loops = model.n_loops > 0
        self.low, self.high = model.lower.tolist(), model.upper.tolist()
        if self.pose:
            self.target_rotation = model.task_transform(self.target)[:3, :3]
            #: R_t's entries row by row, then p_t's: what the float pose error reads
            self.target_floats = (*self.target_rotation.ravel().tolist(), *self.target[:3].tolist())
        self.evaluations = 0

    def error(self, q: np.ndarray) -> np.ndarray:
        """e(q), shape (..., r)."""
        model = self.model
        if self.pose and not self.loops and np.ndim(q) == 1:
            self.evaluations += 1
            return np.array(self._pose_error_one(model.frame_transform(q))[0])
        self.evaluations += int(np.prod(np.shape(q)[:-1], dtype=int))
        if self.pose:
            frame = model.frame_transform(q)
            rel = self.target_rotation @ np.swapaxes(frame[..., :3, :3], -1, -2)
            e = np.concatenate([self.target[:3] - frame[..., :3, 3], rotation_log(rel)], axis=-1)
        else:
            e = self.target - model.task(q)
        if self.loops:
            e = np.concatenate([e, -model.loop_closure(q)], axis=-1)
        return e

    def _pose_error_one(self, frame: np.ndarray) -> tuple[list[float], float]:
        """(e as a list of floats, e^T e) of one frame transform, with float arithmetic.

        The formulas of :func:`rrbench.lie.rotation_log` on rel = R_t R^T, whose trace and
        vee(rel - rel^T) are sums of products of the two rotations' entries (no 3 x 3
        product is formed unless theta > 3): numpy's per-call overhead on 3 x 3 arrays
        would otherwise be most of an iteration's time.
        """
        r0, r1, r2, s0, s1, s2, u0, u1, u2, tx, ty, tz = self.target_floats  # rows of R_t, p_t
        (a0, a1, a2, px), (b0, b1, b2, py), (c0, c1, c2, pz), _ = frame.tolist()  # R, p
        # rel[i][j] = row i of R_t . row j of R
        trace = r0 * a0 + r1 * a1 + r2 * a2 + s0 * b0 + s1 * b1 + s2 * b2 + u0 * c0 + u1 * c1
        trace += u2 * c2
        vee = (
            (u0 * b0 + u1 * b1 + u2 * b2) - (s0 * c0 + s1 * c1 + s2 * c2),
            (r0 * c0 + r1 * c1 + r2 * c2) - (u0 * a0 + u1 * a1 + u2 * a2),
            (s0 * a0 + s1 * a1 + s2 * a2) - (r0 * b0 + r1 * b1 + r2 * b2),
        )
        cos = 0.5 * (trace - 1.0)
        cos = 1.0 if cos > 1.0 else (-1.0 if cos < -1.0 else cos)
        theta = _ACOS(cos)
        if theta > 3.0:
            # the axis from (rel + rel^T) / 2 = cos I + (1 - cos) a a^T, its sign from vee
            rel = self.target_rotation.dot(frame[:3, :3].T).tolist()
            outer = [
                [(0.5 * (rel[i][j] + rel[j][i]) - cos * (i == j)) / (1.0 - cos) for j in range(3)]
                for i in range(3)
            ]
            i = max(range(3), key=lambda k: outer[k][k])
            norm = math.sqrt(max(outer[i][i], 1e-300))
            axis = [outer[i][j] / norm for j in range(3)]
            sign = -1.0 if axis[0] * vee[0] + axis[1] * vee[1] + axis[2] * vee[2] < 0 else 1.0
            rot = tuple(sign * theta * a for a in axis)
        else:
            factor = 0.5 + theta * theta / 12.0 if theta < 1e-4 else theta / (2 * _SIN(theta))
            rot = (factor * vee[0], factor * vee[1], factor * vee[2])
        dx, dy, dz = tx - px, ty - py, tz - pz
        wx, wy, wz = rot
        cost = dx * dx + dy * dy + dz * dz + wx * wx + wy * wy + wz * wz
        return [dx, dy, dz, wx, wy, wz], cost

    def evaluate(self, q: np.ndarray) -> tuple[np.ndarray | list[float], float, np.ndarray | None]:
        """(e(q), e^T e, J(q)) of one configuration q (n,) where one model call gives both (a
        pose task of a serial model: :meth:`~rrbench.manipulator.Manipulator.frame_state`;
        e then a list of floats), else (e(q), e^T e, None): the Jacobian is then evaluated
        only where a step is kept."""
        if self.pose and not self.loops:
            self.evaluations += 1
            frame, jac = self.model.frame_state(q)
            e, cost = self._pose_error_one(frame)
            return e, cost, jac
        e = self.error(q)
        return e, float(e.dot(e)), None

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """J(q) ~ -de/dq, shape (..., r, n)."""
        model = self.model
        jac = model.frame_jacobian(q) if self.pose else model.task_jacobian(q)
        if self.loops:
            jac = np.concatenate([jac, model.loop_closure_jacobian(q)], axis=-2)
        return jac


def _clip(values: list[float], low: list[float], high: list[float]) -> tuple[list[float], bool]:
    """(the joint values clipped into [low, high], whether any is on a limit), as floats:
    numpy's per-call overhead on n = 7 values would cost more than the arithmetic."""
    out, on_limit = [], False
    for v, lo, hi in zip(values, low, high, strict=True):
        if v <= lo:
            v, on_limit = lo, True
        elif v >= hi:
            v, on_limit = hi, True
        out.append(v)
    return out, on_limit


def _solve_spd(normal: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """x with normal x = rhs, ``normal`` symmetric positive definite (J^T J + mu I, mu > 0).

    LAPACK's Cholesky solver ``dposv`` called directly: ``numpy.linalg.solve`` costs several
    times more on an n = 7 system, most of an iteration. Falls back to ``numpy.linalg.solve``
    where the factorisation fails (``info`` != 0: not positive definite in floating point).
    """
    _, x, info = _DPOSV(normal, rhs)
    return x if info == 0 else np.linalg.solve(normal, rhs)


def uniform_starts(
    model: Manipulator, near: np.ndarray, count: int, rng: np.random.Generator
) -> np.ndarray:
    """``count`` configurations uniform within the joint limits, shape (count, n).

    A revolute joint without limits: near_i + U(-pi, pi); a prismatic one: near_i + N(0, 1) [m].
    """
    lower, upper = model.lower, model.upper
    limited = np.isfinite(lower) & np.isfinite(upper)
    revolute = model.revolute
    n = model.n_joints
    box = rng.uniform(np.where(limited, lower, 0.0), np.where(limited, upper, 1.0), (count, n))
    free = np.where(
        revolute,
        rng.uniform(-np.pi, np.pi, size=(count, n)),
        rng.standard_normal(size=(count, n)),
    )
    return np.where(limited, box, np.asarray(near, dtype=float) + free)


def active_set_kkt(
    jac: np.ndarray,
    gradient: np.ndarray,
    q: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    slack: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Projected gradient r, active set W, multipliers lambda of J's rows and projector N at q
    (module docstring).

    r = N g = g - A^T nu with nu = (A^+)^T g the least-squares multipliers of A = [J; e_i, i in
    W] and N = I - A^+ A [phi units per joint unit]; W starts as the joints on a limit (within
    ON_LIMIT of it) and drops the one whose multiplier has the wrong sign by most (nu_i < 0 at a
    lower limit, nu_i > 0 at an upper one) while that is by more than ``slack``. Returns r (n,),
    W as a boolean mask (n,), lambda (m,) and N (n, n).
    """
    n, m = q.shape[-1], jac.shape[0]
    side = np.where(q <= lower + ON_LIMIT, 1.0, np.where(q >= upper - ON_LIMIT, -1.0, 0.0))
    held = side != 0.0
    eye = np.eye(n)
    while True:
        rows = np.concatenate([jac, eye[held]], axis=0)
        inverse = np.linalg.pinv(rows)
        nu = inverse.T @ gradient
        if not held.any():
            break
        signed = np.full(n, np.inf)
        signed[held] = side[held] * nu[m:]
        worst = int(np.argmin(signed))
        if signed[worst] >= -slack:
            break
        held[worst] = False
    projector = eye - inverse @ rows
    return projector @ gradient, held, nu[:m], projector


def _bfgs_update(
    metric: np.ndarray, step: np.ndarray, change: np.ndarray, first: bool
) -> np.ndarray:
    """BFGS update of an inverse-Hessian estimate H by a step s and gradient change y.

    H' = (I - rho s y^T) H (I - rho y s^T) + rho s s^T, rho = 1 / (y^T s); the ``first``
    update after a reset starts from H = (y^T s / y^T y) I instead (Nocedal and Wright 2006,
    (6.17), (6.20)); where y^T s <= 1e-12 ||s|| ||y|| (no positive curvature seen) H is kept.
    """
    curvature = float(change @ step)
    if curvature <= 1e-12 * float(np.linalg.norm(step) * np.linalg.norm(change)):
        return metric
    if first:
        metric = np.eye(len(step)) * (curvature / float(change @ change))
    rho = 1.0 / curvature
    left = np.eye(len(step)) - rho * np.outer(step, change)
    return left @ metric @ left.T + rho * np.outer(step, step)


@METHODS.register
class LevenbergMarquardt(Method):
    """Damped Gauss-Newton on the SE(3) error with random restarts, then self-motion descent."""

    name = "levenberg-marquardt"
    description = "Levenberg-Marquardt IK on the SE(3) error, random restarts, self-motion descent"
    levels = ("position",)
    #: Its ``timeout``, when > 0, is a wall-clock budget [s]: its scenarios then run alone.
    wall_clock_budget: ClassVar[str] = "timeout"
    parameters = {
        "tolerance": Param(1e-9, POSITIVE),
        "timeout": Param(0.0, NON_NEGATIVE),
        "max_searches": Param(100, Interval(int, 1, None)),
        "iterations": Param(30, Interval(int, 1, None)),
        "batch": Param(1, Interval(int, 1, None)),
        "damping": Param(1e-9, NON_NEGATIVE),
        "max_step": Param(1.0, POSITIVE),
        "refine": Param(50, Interval(int, 0, None)),
        "optimality": Param(1e-6, POSITIVE),
    }

    # -- the search ---------------------------------------------------------------------------
    def _search_settings(self) -> tuple[float, float, float, int]:
        """What a search reads of the parameters: the squared ``tolerance`` [cost units],
        ``damping``, ``max_step`` [rad or m] and the ``iterations`` budget."""
        p = self.params
        return (
            p["tolerance"] ** 2,
            p["damping"],
            p["max_step"],
            p["iterations"],
        )

    def _search(
        self, residual: Residual, q: np.ndarray, deadline: float
    ) -> tuple[np.ndarray, np.ndarray, int]:
        """Lockstep LM from the rows of q (b, n): (final q, converged (b,), evaluations)."""
        model = residual.model
        lower, upper = model.lower, model.upper
        tol2, damping, max_step, iterations = self._search_settings()
        q = np.clip(q, lower, upper)
        e, jac = residual.error(q), residual.jacobian(q)
        cost = np.einsum("...i,...i->...", e, e)
        lam = np.full(cost.shape, LAMBDA0)
        nu = np.full(cost.shape, 2.0)
        evaluations = 1
        eye = np.eye(model.n_joints)
        while True:
            done = cost <= tol2
            active = ~done & (lam < MAX_LAMBDA)
            if done.any() or not active.any():
                break
            if evaluations >= iterations or time.perf_counter() > deadline:
                break
            jt = np.swapaxes(jac, -1, -2)
            normal = jt @ jac
            scale = lam * np.max(np.diagonal(normal, axis1=-2, axis2=-1), axis=-1) + damping
            step = np.linalg.solve(normal + scale[..., None, None] * eye, jt @ e[..., None])[..., 0]
            free = ~(((q <= lower) & (step < 0)) | ((q >= upper) & (step > 0)))
            if not free.all():  # again without the joints that the step pushes into a limit
                jt = jt * free[..., :, None]
                normal = jt @ np.swapaxes(jt, -1, -2)
                step = np.linalg.solve(normal + scale[..., None, None] * eye, jt @ e[..., None])
                step = step[..., 0]
            largest = np.max(np.abs(step), axis=-1, keepdims=True)
            step *= np.minimum(1.0, max_step / np.maximum(largest, 1e-300))
            trial = np.clip(q + step, lower, upper)
            e_new = residual.error(trial)
            evaluations += 1
            cost_new = np.einsum("...i,...i->...", e_new, e_new)
            better = (cost_new < cost) & active
            if better.any():  # the Jacobian only where a step was kept
                jac = np.where(better[..., None, None], residual.jacobian(trial), jac)
            fall = np.minimum(LAMBDA_DOWN, np.sqrt(cost_new / np.maximum(cost, 1e-300)))
            q = np.where(better[..., None], trial, q)
            e = np.where(better[..., None], e_new, e)
            cost = np.where(better, cost_new, cost)
            lam = np.where(better, np.maximum(lam * fall, 1e-12), lam * nu)
            nu = np.where(better, 2.0, nu * 2.0)
        return q, cost <= tol2, evaluations

    def _search_one(
        self, residual: Residual, q: np.ndarray, deadline: float
    ) -> tuple[np.ndarray, bool, int]:
        """The same iteration as :meth:`_search` from one configuration, with scalar bookkeeping.

        (A first search is the common case, and numpy's per-call overhead on a batch of one
        is most of its cost.) J^T J, J^T e and max diag(J^T J) are formed once per kept step
        (a rejected one only changes mu), and the joint values are carried as floats beside
        the array handed to the model, so that the limits, the step's scaling and the clip
        cost no numpy call.
        """
        model = residual.model
        low, high = residual.low, residual.high
        tol2, damping, max_step, iterations = self._search_settings()
        timed = deadline < math.inf
        n = model.n_joints
        eye = np.eye(n)
        evaluate = residual.evaluate
        # a pose task of a serial model: frame_state and the float pose error, called directly
        direct = residual.pose and not residual.loops
        frame_state, pose_error = model.frame_state, residual._pose_error_one
        at, on_limit = _clip(q.tolist(), low, high)
        q = np.array(at)
        e, cost, jac = evaluate(q)
        if jac is None:
            jac = residual.jacobian(q)
        lam, nu = LAMBDA0, 2.0
        evaluations = 1
        kept = True  # normal and gradient are to be formed at q
        held = None  # the joints masked in masked_normal and masked_gradient (formed at q)
        while cost > tol2 and lam < MAX_LAMBDA:
            if evaluations >= iterations or (timed and time.perf_counter() > deadline):
                break
            if kept:
                jt = jac.T
                normal = jt.dot(jac)
                gradient = jt.dot(e)
                peak = max(normal.diagonal().tolist())
                kept, held = False, None
            scale = lam * peak + damping
            system = normal + scale * eye
            _, move, info = _DPOSV(system, gradient)  # _solve_spd, inline
            move = (np.linalg.solve(system, gradient) if info else move).tolist()
            if on_limit:  # the joints on a limit that the step pushes further out
                pushed = [
                    i
                    for i in range(n)
                    if (move[i] < 0 and at[i] <= low[i]) or (move[i] > 0 and at[i] >= high[i])
                ]
                if pushed:  # again without them (the same ones: the same masked system)
                    if pushed != held:
                        masked = jac.copy()
                        masked[:, pushed] = 0.0
                        mt = masked.T
                        masked_normal, masked_gradient = mt.dot(masked), mt.dot(e)
                        held = pushed
                    move = _solve_spd(masked_normal + scale * eye, masked_gradient).tolist()
            largest = max(map(abs, move))
            shrink = max_step / largest if largest > max_step else 1.0
            values, clipped = [], False  # q + shrink step, clipped into the limits
            for a, m, lo, hi in zip(at, move, low, high, strict=True):
                v = a + m * shrink
                if v <= lo:
                    v, clipped = lo, True
                elif v >= hi:
                    v, clipped = hi, True
                values.append(v)
            trial = np.array(values)
            if direct:
                frame, jac_new = frame_state(trial)
                e_new, cost_new = pose_error(frame)
            else:
                e_new, cost_new, jac_new = evaluate(trial)
            evaluations += 1
            if cost_new < cost:
                lam = max(lam * min(LAMBDA_DOWN, math.sqrt(cost_new / cost)), 1e-12)
                nu = 2.0
                q, at, e, cost, on_limit, kept = trial, values, e_new, cost_new, clipped, True
                jac = residual.jacobian(q) if jac_new is None else jac_new
            else:
                lam, nu = lam * nu, nu * 2.0
        if direct:
            residual.evaluations += evaluations - 1
        return q, cost <= tol2, evaluations

    def _refine(
        self, problem: StepProblem, residual: Residual, q: np.ndarray, deadline: float
    ) -> tuple[np.ndarray, bool, str]:
        """Projected quasi-Newton descent of phi on the solution manifold (module docstring).

        Returns (q, whether the optimality test holds at q, what the descent did and why it
        stopped); every q returned is a solution, ||e(q)|| <= ``tolerance``.
        """
        model = problem.model
        lower, upper = model.lower, model.upper
        tol = self.params["tolerance"]
        optimality = self.params["optimality"]
        max_step = self.params["max_step"]
        budget = self.params["refine"]
        e, jac = residual.error(q), residual.jacobian(q)
        value = float(problem.cost(q))
        kept = 0
        metric = None  # the inverse-Hessian estimate H, reset when the active set changes
        updates = 0  # BFGS updates of H since its reset
        previous = None  # (step s, r, W) of the last kept step
        for done in range(budget + 1):
            gradient = problem.cost_gradient(q)
            bound = optimality * max(1.0, float(np.max(np.abs(gradient))))
            r, held, lam, projector = active_set_kkt(jac, gradient, q, lower, upper, bound)
            size = float(np.max(np.abs(r)))
            if size <= bound:
                limits = f", {int(held.sum())} joints held at a limit" if held.any() else ""
                return q, True, f"{kept} descent steps kept, KKT test held{limits}"
            if done == budget:
                reason = f"the budget of {budget} steps"
                break
            if time.perf_counter() > deadline:
                reason = "the time budget"
                break
            if previous is not None and np.array_equal(previous[2], held):
                metric = _bfgs_update(metric, previous[0], r - previous[1], updates == 0)
                updates += 1
            else:  # the first step, or a new active set: a gradient step of 0.1 max_step
                metric = np.eye(len(q)) * (0.1 * max_step / size)
                updates = 0
            direction = -projector @ (metric @ r)
            largest = float(np.max(np.abs(direction)))
            t = min(1.0, max_step / largest)
            merit = value + float(lam @ e)
            while True:
                trial = np.clip(q + t * direction, lower, upper)
                # the held joints, and those the step took onto a limit, stay there
                free = ~held & (trial > lower) & (trial < upper)
                e_t = residual.error(trial)
                for _ in range(CORRECTIONS):
                    if float(np.linalg.norm(e_t)) <= tol:
                        break
                    correction = np.linalg.lstsq(residual.jacobian(trial) * free, e_t, rcond=None)
                    trial = np.clip(trial + correction[0], lower, upper)
                    e_t = residual.error(trial)
                if float(np.linalg.norm(e_t)) <= tol:
                    trial_value = float(problem.cost(trial))
                    if trial_value + float(lam @ e_t) < merit:
                        break
                t *= 0.25
                if t * largest < 1e-9:
                    break
            if t * largest < 1e-9:
                reason = "no decrease down to a step of 1e-9"
                break
            previous = (trial - q, r, held)
            q, e, value = trial, e_t, trial_value
            jac = residual.jacobian(q)
            kept += 1
        return (
            q,
            False,
            (
                f"{kept} descent steps kept, stopped by {reason} before its KKT test held "
                f"(||r||_inf {size:.3g} > {bound:.3g})"
            ),
        )

    def setup(self, model: Manipulator) -> None:
        super().setup(model)
        #: Whether the model's task is a pose (decided once, not at every step).
        self._pose = has_orientation(model)

    def step(self, problem: StepProblem) -> StepResult:
        model = problem.model
        start = time.perf_counter()
        budget = self.params["timeout"]
        deadline = start + budget if budget > 0 else math.inf
        residual = Residual(model, problem.target, getattr(self, "_pose", None))
        q, converged, evaluations = self._search_one(residual, problem.u0.copy(), deadline)
        searches = 1
        batch = self.params["batch"]
        limit = self.params["max_searches"]
        while not converged and searches < limit and time.perf_counter() < deadline:
            count = min(batch, limit - searches)
            starts = uniform_starts(model, problem.u0, count, self.rng)
            if count == 1:
                q, converged, used = self._search_one(residual, starts[0], deadline)
            else:
                rows, ok, used = self._search(residual, starts, deadline)
                if ok.any():
                    q, converged = rows[int(np.argmax(ok))], True
            evaluations += used
            searches += count
        if not converged:
            e = residual.error(np.clip(q, model.lower, model.upper))
            return StepResult(
                np.clip(q, model.lower, model.upper),
                converged=False,
                iterations=evaluations,
                message=f"no solution in {searches} searches (residual {np.linalg.norm(e):.3g})",
            )
        message = f"solved in search {searches}"
        if self.params["refine"] > 0:
            q, converged, descent = self._refine(problem, residual, q, deadline)
            message += f"; self-motion: {descent}"
        return StepResult(q, converged=converged, iterations=evaluations, message=message)
