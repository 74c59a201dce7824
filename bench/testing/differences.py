"""Finite differences, off and along the loop-closure manifold, and motions on it.

The helpers the manipulator checks are built on, exported for a plugin's own tests:
:func:`central_difference` (d fun / dx), :func:`manifold_difference` (d fun / dq_a with
the loops re-closed), :func:`manifold_motion` and :func:`energy_rate` (d(KE + PE)/dt
along it), :func:`follow_path` (configurations along task points)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from rrbench.manipulator import Manipulator

State = tuple[np.ndarray, np.ndarray, np.ndarray]


def central_difference(
    fun: Callable[[np.ndarray], np.ndarray], x: np.ndarray, h: float = 1e-6
) -> np.ndarray:
    """d fun / dx by central differences (error O(h^2)), stacked on a last axis.

    ``x`` may be a batch, shape (..., n); the result has shape ``fun(x).shape + (n,)``.
    """
    x = np.asarray(x, dtype=float)
    cols = []
    for i in range(x.shape[-1]):
        dx = np.zeros(x.shape[-1])
        dx[i] = h
        cols.append((np.asarray(fun(x + dx)) - np.asarray(fun(x - dx))) / (2 * h))
    return np.stack(cols, axis=-1)


def manifold_difference(
    model: Manipulator,
    q: np.ndarray,
    fun: Callable[[np.ndarray], np.ndarray],
    h: float = 1e-6,
) -> np.ndarray:
    """d fun / dq_a along the loop-closure manifold, by central differences.

    Each actuator moves by +-h and the passive joints re-close the loops
    (``assemble(free=passive)``); a serial chain just moves. ``q`` is a batch of closed
    configurations, shape (b, n); the result has shape (b,) + fun(q_i).shape + (n_active,).
    """
    out = []
    for qi in np.atleast_2d(np.asarray(q, dtype=float)):
        cols = []
        for joint in model.active:
            ends = []
            for sign in (1.0, -1.0):
                moved = qi.copy()
                moved[joint] += sign * h
                if model.n_loops:
                    moved = model.assemble(moved, free=model.passive, tol=1e-14).q
                ends.append(np.asarray(fun(moved)))
            cols.append((ends[0] - ends[1]) / (2 * h))
        out.append(np.stack(cols, axis=-1))
    return np.array(out)


def manifold_motion(
    model: Manipulator, base: np.ndarray, amp: np.ndarray, freq: np.ndarray, phase: np.ndarray
) -> Callable[[float], State]:
    """(q, qd, qdd) at time t [s] when the actuators move as base + amp sin(freq t + phase).

    The passive joints close the loops (``assemble``); their rates follow from
    W = dq/dq_a and their accelerations from g_q qdd + gdot_q qd = 0. A serial chain has
    no passive joint, so the motion is the actuators' own. Raises ``AssertionError``
    when the motion leaves the assembly region.
    """
    act, pas = model.active, model.passive

    def state(t: float) -> State:
        q = base.copy()
        q[act] = base[act] + amp * np.sin(freq * t + phase)
        qda = amp * freq * np.cos(freq * t + phase)
        qdda = -amp * freq**2 * np.sin(freq * t + phase)
        if model.n_loops:
            assembly = model.assemble(q, free=pas, tol=1e-13)
            if not assembly.converged:
                raise AssertionError(f"the motion left the assembly region at t = {t:.3g} s")
            q = assembly.q
        qd = model.velocity_map(q) @ qda
        qdd = np.zeros(model.n_joints)
        qdd[act] = qdda
        if model.n_loops:
            gq = model.loop_closure_jacobian(q)
            rhs = -(gq[:, act] @ qdda + model.loop_closure_bias(q, qd))
            qdd[pas] = np.linalg.solve(gq[:, pas], rhs)
        return q, qd, qdd

    return state


def energy_rate(
    model: Manipulator, state: Callable[[float], State], t: float, h: float = 1e-3
) -> float:
    """d(KE + PE)/dt [W] at t along ``state``, by the fourth-order central difference."""

    def energy(s: float) -> float:
        q, qd, _ = state(s)
        return float(model.kinetic_energy(q, qd) + model.potential_energy(q))

    return (-energy(t + 2 * h) + 8 * energy(t + h) - 8 * energy(t - h) + energy(t - 2 * h)) / (
        12 * h
    )


def follow_path(
    model: Manipulator, targets: np.ndarray, q0: np.ndarray | None = None, max_step: float = 0.1
) -> np.ndarray:
    """Configurations along the task points ``targets`` (k, m), by minimum-norm Newton
    continuation (``assemble(target=x)`` from the previous one), shape (k, n).

    Starts at ``q0`` (default: the initial configuration). Raises ``AssertionError`` when
    a point is not reached or a joint jumps by more than ``max_step`` [rad or m].
    """
    q = np.asarray(model.initial_configuration() if q0 is None else q0, dtype=float)
    out = []
    for k, x in enumerate(np.asarray(targets, dtype=float)):
        assembly = model.assemble(q, target=x)
        if not assembly.converged:
            raise AssertionError(f"point {k} not reached (residual {assembly.residual:.3g})")
        jump = float(np.max(np.abs(assembly.q - q)))
        if jump >= max_step:
            raise AssertionError(f"point {k}: a joint jumps by {jump:.3g}")
        q = assembly.q
        out.append(q)
    return np.array(out)
