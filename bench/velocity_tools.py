"""Shared pieces of the velocity-level resolvers of thesis chapter 5.

The four velocity-level methods (``pseudoinverse``, ``augmented-jacobian``,
``configuration-control``, ``damped-least-squares``) work on the step in
actuator coordinates, J qd_a = rhs (:meth:`rrbench.problem.StepProblem.active_form`),
and share:

- the SVD pseudo-inverse J# = V Sigma* U^T (5.29) with a relative rank tolerance,
  and the null-space projector I - J# J (5.32);
- the damped least-squares solution (J^T J + lambda^2 I)^-1 J^T rhs (5.37), in
  its SVD form, and Yoshikawa's manipulability sqrt(det(J J^T));
- the joint-range costs of section 5.3 (the quadratic one and the p-norm one);
- the cosine-buffer weight of the part-time joint-limit task (the W_c formula
  after (5.39));
- critical points of link segments with respect to spherical (circular)
  surfaces of influence, and the obstacle-avoidance rows (5.43)-(5.52);
- the map of rows written for the full joint vector into actuator coordinates.

Every function works for any model: serial or closed-chain, any task dimension,
2-D or 3-D link segments.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rrbench.manipulator import Manipulator
from rrbench.method import StepResult
from rrbench.problem import ActiveForm

#: Default relative rank tolerance of :func:`pseudo_inverse`: singular values at or
#: below ``RCOND * sigma_max`` count as zero. It is far above the roundoff of an
#: SVD (about 1e-16 sigma_max) and far below any conditioning a step can use.
RCOND = 1e-8


def pseudo_inverse(jacobian: np.ndarray, rcond: float = RCOND) -> tuple[np.ndarray, int]:
    """Moore-Penrose pseudo-inverse J# = V Sigma* U^T (5.29) and the numerical rank of J.

    Sigma* reciprocates the singular values sigma_i > rcond * sigma_max and zeroes
    the others (relative rank tolerance ``rcond``, dimensionless); with full row
    rank J# = J^T (J J^T)^-1 (5.30). Units: the inverse of J's. Returns (J#, rank).
    """
    jacobian = np.asarray(jacobian, dtype=float)
    u, s, vt = np.linalg.svd(jacobian, full_matrices=False)
    if s.size == 0 or s[0] == 0.0:
        return np.zeros(jacobian.shape[::-1]), 0
    keep = s > rcond * s[0]
    inverse = np.where(keep, 1.0 / np.where(keep, s, 1.0), 0.0)
    return (vt.T * inverse) @ u.T, int(keep.sum())


def null_space_projector(jacobian: np.ndarray, jacobian_pinv: np.ndarray) -> np.ndarray:
    """Projector onto the null space of J, I - J# J (5.32) [dimensionless], shape (n, n)."""
    n = np.shape(jacobian)[-1]
    return np.eye(n) - jacobian_pinv @ jacobian


def damped_least_squares(
    jacobian: np.ndarray, rhs: np.ndarray, damping_squared: float
) -> np.ndarray:
    """qd = (J^T J + lambda^2 I)^-1 J^T rhs (5.37), evaluated as V diag(s/(s^2 + lambda^2)) U^T rhs.

    The SVD form is the same matrix, stays finite at lambda = 0 on a singular J
    (where it is the minimum-norm least-squares solution J# rhs with exact-zero
    singular values dropped), and bounds every gain s/(s^2 + lambda^2) by
    1/(2 lambda). lambda has the units of J's singular values.
    """
    jacobian = np.asarray(jacobian, dtype=float)
    u, s, vt = np.linalg.svd(jacobian, full_matrices=False)
    denominator = s**2 + float(damping_squared)
    gain = np.where(denominator > 0.0, s / np.where(denominator > 0.0, denominator, 1.0), 0.0)
    return vt.T @ (gain * (u.T @ np.asarray(rhs, dtype=float)))


def manipulability(jacobian: np.ndarray) -> float:
    """Yoshikawa's manipulability w = sqrt(det(J J^T)) = prod(sigma_i) (units of J to the m)."""
    return float(np.prod(np.linalg.svd(np.asarray(jacobian, dtype=float), compute_uv=False)))


def finite_limits(model: Manipulator) -> np.ndarray:
    """Indices of the joints (active or passive) with both limits finite, in joint order."""
    return np.flatnonzero(np.isfinite(model.lower) & np.isfinite(model.upper))


def joint_range_cost(model: Manipulator, q: np.ndarray) -> tuple[float, np.ndarray]:
    """phi(q) = sum_i ((q_i - q_ci) / dq_i)^2 of section 5.3 and its gradient d phi/dq.

    Over the joints with finite limits; q_ci is the middle and dq_i the width of
    joint i's range. phi is dimensionless; the gradient, 2 (q_i - q_ci) / dq_i^2,
    is in 1/rad or 1/m, zero for joints without limits. Shape of the gradient (n,).
    """
    q = np.asarray(q, dtype=float)
    idx = finite_limits(model)
    centre = 0.5 * (model.lower[idx] + model.upper[idx])
    width = model.upper[idx] - model.lower[idx]
    z = (q[idx] - centre) / width
    gradient = np.zeros(model.n_joints)
    gradient[idx] = 2.0 * z / width
    return float(np.sum(z**2)), gradient


def joint_limit_cost(model: Manipulator, q: np.ndarray, p: float = 6.0) -> tuple[float, np.ndarray]:
    """phi(q) = ||(q - q_c) / dq||_p of section 5.3 (p = 6 by default) and d phi/dq.

    The p-norm approximation of the largest normalised distance from mid-range,
    over the joints with finite limits; evaluated by the registered
    ``joint-limit`` objective so that there is one definition of it.
    """
    from rrbench.objectives import JointLimitDistance

    cost = JointLimitDistance(p=float(p))
    q = np.asarray(q, dtype=float)
    value = float(cost.value(model, "position", q, q, q))
    return value, np.asarray(cost.gradient(model, "position", q, q, q), dtype=float)


def cosine_buffer_weight(
    q: np.ndarray, lower: np.ndarray, upper: np.ndarray, width: np.ndarray, w0: float
) -> np.ndarray:
    """Part-time joint-limit weight W_c,ii of configuration control (the formula after 5.39).

    With d_i = min(q_i - q_i,min, q_i,max - q_i) the distance to the nearer limit
    and tau_i = ``width`` the buffer width (units of q):
    W_c,ii = W0 where d_i < 0 (beyond a limit), W0/2 (1 + cos(pi d_i / tau_i)) in
    the buffer 0 <= d_i <= tau_i, 0 elsewhere (and for joints without limits).
    Continuous, rising from 0 at the buffer's inner edge to W0 at the limit.
    """
    q, lower, upper, width = (np.asarray(a, dtype=float) for a in (q, lower, upper, width))
    with np.errstate(invalid="ignore"):
        distance = np.minimum(q - lower, upper - q)
        ramp = 0.5 * w0 * (1.0 + np.cos(np.pi * np.clip(distance / width, 0.0, 1.0)))
    weight = np.where(distance < 0.0, w0, np.where(distance <= width, ramp, 0.0))
    return np.where(np.isfinite(distance), weight, 0.0)


@dataclass(frozen=True)
class CriticalPoints:
    """Critical points of link segments with respect to surfaces of influence (5.43)-(5.47).

    Leading shape (n_obstacles, n_segments): ``point`` x_c [m] (..., dim),
    ``distance`` d_c = ||x_c - x_o|| [m], ``direction`` u = (x_c - x_o)/d_c
    (zero where d_c = 0, where no direction is defined), ``fraction`` s in [0, 1]
    with x_c = (1 - s) x_i + s x_i+1, and ``jacobian`` J_xc = dx_c/dq (..., dim, n),
    the Jacobian of the material point of the link at x_c.
    """

    point: np.ndarray
    distance: np.ndarray
    direction: np.ndarray
    fraction: np.ndarray
    jacobian: np.ndarray


def critical_points(
    points: np.ndarray, jacobians: np.ndarray, centres: np.ndarray
) -> CriticalPoints:
    """The closest point of every segment to every centre x_o, (5.43)-(5.47).

    ``points`` (n_segments, 2, dim) are the segment ends x_i, x_i+1 and
    ``jacobians`` (n_segments, 2, dim, n) their Jacobians; ``centres``
    (n_obstacles, dim). With e_i = (x_i+1 - x_i)/l_i (5.43) and
    alpha_i = e_i^T (x_o - x_i) (5.44), clipped to [0, l_i] so that the critical
    point stays on the link, x_c = x_i + alpha_i e_i (5.45), d_c (5.46) and u
    (5.47). The critical point's Jacobian interpolates the end points' ones,
    J_xc = (1 - s) J_i + s J_i+1 with s = alpha_i / l_i: the velocity of the
    material point at x_c, which is what d(d_c)/dt needs since the sliding of x_c
    along the link is orthogonal to u.
    """
    points = np.asarray(points, dtype=float)
    jacobians = np.asarray(jacobians, dtype=float)
    centres = np.asarray(centres, dtype=float)
    start, end = points[:, 0], points[:, 1]
    axis = end - start
    length_sq = np.einsum("sd,sd->s", axis, axis)
    offset = centres[:, None, :] - start[None, :, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        fraction = np.einsum("osd,sd->os", offset, axis) / length_sq
    fraction = np.clip(np.where(length_sq > 0.0, fraction, 0.0), 0.0, 1.0)
    point = start[None] + fraction[..., None] * axis[None]
    gap = point - centres[:, None, :]
    distance = np.linalg.norm(gap, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        direction = np.where(distance[..., None] > 0.0, gap / distance[..., None], 0.0)
    s = fraction[..., None, None]
    jacobian = (1.0 - s) * jacobians[None, :, 0] + s * jacobians[None, :, 1]
    return CriticalPoints(point, distance, direction, fraction, jacobian)


@dataclass(frozen=True)
class ObstacleRows:
    """Obstacle-avoidance task of every (obstacle, segment) pair, flattened (5.48)-(5.52).

    ``rows`` J_ci = -u_i^T J_xci [dimensionless or m/rad] over the full joint
    vector, shape (n_pairs, n); ``task`` z_i = r_o - d_ci [m] (5.48);
    ``active`` where d_ci < r_o (the link is inside the surface of influence);
    ``segment`` and ``obstacle`` the indices of each pair.
    """

    rows: np.ndarray
    task: np.ndarray
    active: np.ndarray
    segment: np.ndarray
    obstacle: np.ndarray


def obstacle_rows(model: Manipulator, q: np.ndarray, obstacles: np.ndarray) -> ObstacleRows:
    """Rows of the part-time obstacle-avoidance task at q, (5.48)-(5.52).

    ``obstacles`` (n_obstacles, dim + 1) holds each static surface of influence
    as (centre, radius r_o) [m], in the space of the model's link segments (the
    plane of a planar model). z_i = r_o - d_ci; its rate for a static obstacle
    is zdot_i = -u_i^T J_xci qd (5.49), so the row is J_ci = -u_i^T J_xci (5.52).
    """
    obstacles = np.asarray(obstacles, dtype=float).reshape(-1, np.shape(obstacles)[-1])
    pts = model.segment_points(q)
    jac = model.segment_jacobians(q)
    crit = critical_points(pts, jac, obstacles[:, :-1])
    radius = obstacles[:, -1][:, None]
    rows = -np.einsum("osd,osdn->osn", crit.direction, crit.jacobian)
    task = radius - crit.distance
    n_obs, n_seg = crit.distance.shape
    obstacle, segment = np.meshgrid(np.arange(n_obs), np.arange(n_seg), indexing="ij")
    return ObstacleRows(
        rows=rows.reshape(n_obs * n_seg, model.n_joints),
        task=task.reshape(-1),
        active=(task > 0.0).reshape(-1),
        segment=segment.reshape(-1),
        obstacle=obstacle.reshape(-1),
    )


def actuator_rows(
    rows: np.ndarray, desired_rate: np.ndarray, form: ActiveForm
) -> tuple[np.ndarray, np.ndarray]:
    """Map an additional task J_c qd = zdot_d over all joints into actuator coordinates.

    With qd = W qd_a + offset (the step's :class:`~rrbench.problem.ActiveForm`),
    J_c qd = zdot_d becomes (J_c W) qd_a = zdot_d - J_c offset. Returns
    (J_c W, zdot_d - J_c offset).
    """
    rows = np.atleast_2d(np.asarray(rows, dtype=float))
    return rows @ form.W, np.asarray(desired_rate, dtype=float) - rows @ form.offset


def non_finite_step(form: ActiveForm) -> StepResult | None:
    """A non-finite step result if the step's J, W or rhs is not finite, else None.

    A non-finite velocity map W means a direct-kinematic singularity (g_p singular):
    the closed-chain Jacobian (5.26) does not exist, and the framework records the
    non-finite rates as the scenario's divergence instead of an SVD failure.
    """
    if np.all(np.isfinite(form.J)) and np.all(np.isfinite(form.rhs)):
        if np.all(np.isfinite(form.W)) and np.all(np.isfinite(form.offset)):
            return None
    return StepResult(
        np.full(form.W.shape[0], np.nan),
        converged=False,
        message="non-finite closed-chain Jacobian (direct-kinematic singularity)",
    )
