"""Shared procedures of the model tests: motions on the loop-closure manifold and the
finite differences taken along them. Each test keeps its own amplitudes and tolerances."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

State = tuple[np.ndarray, np.ndarray, np.ndarray]


def sinusoidal_motion(
    model, base: np.ndarray, amp: np.ndarray, freq: np.ndarray, phase: np.ndarray
) -> Callable[[float], State]:
    """(q, qd, qdd) at time t when the actuators move as base + amp sin(freq t + phase).

    The passive joints close the loops (assemble); their rates follow from W = dq/dq_a
    and their accelerations from g_q qdd + gdot_q qd = 0. A serial chain has no passive
    joint, so the motion is the actuators' own.
    """
    act, pas = model.active, model.passive

    def state(t: float) -> State:
        q = base.copy()
        q[act] = base[act] + amp * np.sin(freq * t + phase)
        qda = amp * freq * np.cos(freq * t + phase)
        qdda = -amp * freq**2 * np.sin(freq * t + phase)
        if model.n_loops:
            assembly = model.assemble(q, free=pas, tol=1e-13)
            assert assembly.converged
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


def energy_rate(model, state: Callable[[float], State], t: float, h: float = 1e-3) -> float:
    """d(KE + PE)/dt at t, by the fourth-order central difference in time."""

    def energy(s: float) -> float:
        q, qd, _ = state(s)
        return float(model.kinetic_energy(q, qd) + model.potential_energy(q))

    return (-energy(t + 2 * h) + 8 * energy(t + h) - 8 * energy(t - h) + energy(t - 2 * h)) / (
        12 * h
    )


def manifold_task_jacobian(model, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """J by central differences along the manifold: move one actuator, re-close the loops
    with the passive joints, watch the task. Shape (batch, m, n_active)."""
    fd = np.zeros((len(q), model.task_dim, len(model.active)))
    for b in range(len(q)):
        for col, joint in enumerate(model.active):
            plus, minus = q[b].copy(), q[b].copy()
            plus[joint] += h
            minus[joint] -= h
            plus = model.assemble(plus, free=model.passive, tol=1e-14).q
            minus = model.assemble(minus, free=model.passive, tol=1e-14).q
            fd[b, :, col] = (model.task(plus) - model.task(minus)) / (2 * h)
    return fd
