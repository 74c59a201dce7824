"""Objectives of redundancy resolution, each defined at the levels where it makes sense.

Every objective is a function of the level's unknown ``u`` at the current state
``(q, qd)``: at the position level u is the configuration q, at the velocity level
the joint rates qd (at the current q), at the acceleration level the joint
accelerations qdd (at the current q, qd). Values and gradients are evaluated in
numpy batches over the leading axes of ``u``.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from rrbench.errors import ConfigError
from rrbench.manipulator import Manipulator
from rrbench.params import Interval, Param
from rrbench.registry import Plugin, Registry


class Objective(Plugin):
    """A scalar cost phi(u; q, qd) to minimise, with its gradient d phi / du."""

    levels: ClassVar[tuple[str, ...]] = ()
    units: ClassVar[str] = ""

    def value(
        self, model: Manipulator, level: str, q: np.ndarray, qd: np.ndarray, u: np.ndarray
    ) -> np.ndarray:
        """phi at the unknown ``u`` (shape (..., n)); returns shape (...)."""
        raise NotImplementedError

    def gradient(
        self, model: Manipulator, level: str, q: np.ndarray, qd: np.ndarray, u: np.ndarray
    ) -> np.ndarray:
        """d phi / du, shape (..., n)."""
        raise NotImplementedError

    def quadratic(
        self, model: Manipulator, level: str, q: np.ndarray, qd: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """(H, c) with phi(u) = 1/2 u^T H u + c^T u + phi(0) at the state (q, qd), or None.

        Objectives that are quadratic (or affine) in the level's unknown say so,
        so that exact QP references can solve them; the default is None (not known
        to be quadratic). Unbatched: q, qd of shape (n,).
        """
        return None

    def expression(self, model: Manipulator, level: str) -> Any:
        """phi as a sympy expression in the model's joint symbols (``model.spec.symbols``),
        or None (the default: not known in closed form).

        Position level only: from it (and the model's symbolic chart) the certified
        reference compiles interval enclosures of phi over boxes of chart coordinates.
        """
        return None

    def check(self, level: str) -> None:
        if level not in self.levels:
            raise ConfigError(
                "objective",
                f"objective {self.name!r} is not defined at the {level} level",
                accepted=[f"{lv}" for lv in self.levels],
            )


OBJECTIVES: Registry[Objective] = Registry("objective", entry_point_group="rrbench.objectives")


def _central_gradient(func: object, u: np.ndarray, step: float = 1e-6) -> np.ndarray:
    """Central differences of a batched scalar function, all 2n points in one batch."""
    u = np.asarray(u, dtype=float)
    n = u.shape[-1]
    offsets = np.eye(n) * step
    points = np.concatenate([u[..., None, :] + offsets, u[..., None, :] - offsets], axis=-2)
    values = func(points)  # type: ignore[operator]
    return (values[..., :n] - values[..., n:]) / (2 * step)


@OBJECTIVES.register
class PotentialEnergy(Objective):
    """U(q) = sum_i m_i g y_ci [J] (7.1), minimised at the position level."""

    name = "potential"
    description = "potential energy U(q) = sum m_i g y_ci [J] (7.1)"
    levels = ("position",)
    units = "J"

    def value(
        self, model: Manipulator, level: str, q: np.ndarray, qd: np.ndarray, u: np.ndarray
    ) -> np.ndarray:
        return model.potential_energy(u)

    def gradient(
        self, model: Manipulator, level: str, q: np.ndarray, qd: np.ndarray, u: np.ndarray
    ) -> np.ndarray:
        return model.gravity(u)

    def expression(self, model: Manipulator, level: str) -> Any:
        """U(q) of the model's bodies (rrbench.model.potential_expression)."""
        from rrbench.model import potential_expression

        return potential_expression(model.spec)


@OBJECTIVES.register
class KineticEnergy(Objective):
    """KE(qd) = 1/2 qd^T M(q) qd [J] (7.66), minimised at the velocity level."""

    name = "kinetic"
    description = "kinetic energy 1/2 qd^T M(q) qd [J] (7.66)"
    levels = ("velocity",)
    units = "J"

    def value(
        self, model: Manipulator, level: str, q: np.ndarray, qd: np.ndarray, u: np.ndarray
    ) -> np.ndarray:
        return model.kinetic_energy(q, u)

    def gradient(
        self, model: Manipulator, level: str, q: np.ndarray, qd: np.ndarray, u: np.ndarray
    ) -> np.ndarray:
        return np.einsum("...ij,...j->...i", model.mass_matrix(q), u)


@OBJECTIVES.register
class TotalPower(Objective):
    """P(qdd) = tau_a . qd_a = qd_a^T W^T (M qdd + C qd + G) [W] (7.108).

    Affine in qdd, with gradient M W qd_a: at the acceleration level the problem is
    a linear program, whose optimum lies on the acceleration bounds (7.119)-(7.120).
    """

    name = "power"
    description = "total actuator power sum tau_i qd_i [W] (7.108)"
    levels = ("acceleration",)
    units = "W"

    def value(
        self, model: Manipulator, level: str, q: np.ndarray, qd: np.ndarray, u: np.ndarray
    ) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        return model.power(np.broadcast_to(q, u.shape), np.broadcast_to(qd, u.shape), u)

    def gradient(
        self, model: Manipulator, level: str, q: np.ndarray, qd: np.ndarray, u: np.ndarray
    ) -> np.ndarray:
        qd = np.asarray(qd, dtype=float)
        w_qd = np.einsum("...ij,...j->...i", model.velocity_map(q), qd[..., model.active])
        grad = np.einsum("...ij,...j->...i", model.mass_matrix(q), w_qd)
        return np.broadcast_to(grad, np.shape(u)).copy()

    def quadratic(
        self, model: Manipulator, level: str, q: np.ndarray, qd: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """H = 0, c = M W qd_a: the power is affine in qdd."""
        n = model.n_joints
        return np.zeros((n, n)), self.gradient(model, level, q, qd, np.zeros(n))


@OBJECTIVES.register
class JointLimitDistance(Objective):
    """phi(q) = || (q - q_c) / dq ||_p over the joints with finite limits (thesis 5.3).

    q_c is the middle and dq the width of each joint's range; the p-norm (p = 6 by
    default, "sufficient for most practical cases") approximates the largest
    normalised distance from mid-range. Dimensionless.
    """

    name = "joint-limit"
    description = "p-norm of normalised distance from mid-range, p = 6 (section 5.3)"
    levels = ("position",)
    units = "1"
    parameters = {
        "p": Param(6.0, Interval(float, 1.0, 1e3)),
    }

    def _scaled(self, model: Manipulator, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        finite = np.isfinite(model.lower) & np.isfinite(model.upper)
        lower, upper = np.where(finite, model.lower, 0.0), np.where(finite, model.upper, 1.0)
        centre = np.where(finite, 0.5 * (lower + upper), 0.0)
        width = upper - lower
        z = np.where(finite, (np.asarray(u, dtype=float) - centre) / width, 0.0)
        return z, width

    def value(
        self, model: Manipulator, level: str, q: np.ndarray, qd: np.ndarray, u: np.ndarray
    ) -> np.ndarray:
        z, _ = self._scaled(model, u)
        p = self.params["p"]
        return np.sum(np.abs(z) ** p, axis=-1) ** (1.0 / p)

    def gradient(
        self, model: Manipulator, level: str, q: np.ndarray, qd: np.ndarray, u: np.ndarray
    ) -> np.ndarray:
        z, width = self._scaled(model, u)
        p = self.params["p"]
        norm = np.sum(np.abs(z) ** p, axis=-1, keepdims=True) ** (1.0 / p)
        with np.errstate(divide="ignore", invalid="ignore"):
            dz = np.where(norm > 0, np.sign(z) * (np.abs(z) / norm) ** (p - 1), 0.0)
        return dz / width

    def expression(self, model: Manipulator, level: str) -> Any:
        """(sum_i z_i^p)^(1/p), z_i = (q_i - q_c,i) / dq_i, for an even integer p; else None
        (|z|^p is not a polynomial then)."""
        import sympy as sp

        p = self.params["p"]
        if not (p.is_integer() and int(p) % 2 == 0):
            return None
        finite = np.isfinite(model.lower) & np.isfinite(model.upper)
        terms = [
            ((qi - (lo + hi) / 2) / (hi - lo)) ** int(p)
            for qi, lo, hi, ok in zip(
                model.spec.symbols, model.lower, model.upper, finite, strict=True
            )
            if ok
        ]
        return sp.Add(*terms) ** sp.Rational(1, int(p)) if terms else None


@OBJECTIVES.register
class ActuatorForceNorm(Objective):
    """phi = ||tau_a||^2 [N^2]: actuator forces tau_a = W^T (M qdd + C qd + G).

    At the position level the forces are the static ones holding the configuration
    against gravity, tau_a = W(q)^T G(q) (gradient by batched central differences);
    at the acceleration level they follow from qdd at the current state (gradient
    2 M W tau_a, exact).
    """

    name = "force-norm"
    description = "squared actuator-force norm ||tau_a||^2 [N^2] (static or dynamic)"
    levels = ("position", "acceleration")
    units = "N^2"

    def value(
        self, model: Manipulator, level: str, q: np.ndarray, qd: np.ndarray, u: np.ndarray
    ) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        if level == "position":
            zero = np.zeros_like(u)
            tau = model.actuator_forces(u, zero, zero)
        else:
            tau = model.actuator_forces(
                np.broadcast_to(q, u.shape), np.broadcast_to(qd, u.shape), u
            )
        return np.sum(tau**2, axis=-1)

    def gradient(
        self, model: Manipulator, level: str, q: np.ndarray, qd: np.ndarray, u: np.ndarray
    ) -> np.ndarray:
        if level == "position":
            return _central_gradient(lambda x: self.value(model, level, q, qd, x), u)
        tau = model.actuator_forces(q, qd, u)
        w_tau = np.einsum("...ij,...j->...i", model.velocity_map(q), tau)
        return 2.0 * np.einsum("...ij,...j->...i", model.mass_matrix(q), w_tau)

    def quadratic(
        self, model: Manipulator, level: str, q: np.ndarray, qd: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """At the acceleration level tau_a = B u + d, B = W^T M, d = W^T (C qd + G):
        H = 2 B^T B, c = 2 B^T d. None at the position level (not quadratic)."""
        if level != "acceleration":
            return None
        b_mat, d = _force_map(model, q, qd)
        return 2.0 * b_mat.T @ b_mat, 2.0 * b_mat.T @ d


def _force_map(model: Manipulator, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(B, d) with tau_a = B qdd + d: B = W^T M [kg, kg m, ...], d = W^T (C qd + G) [N, N m]."""
    w = model.velocity_map(q)
    b_mat = w.T @ model.mass_matrix(q)
    return b_mat, w.T @ (model.coriolis(q, qd) + model.gravity(q))


@OBJECTIVES.register
class InertiaWeightedForceNorm(Objective):
    """phi = tau_a^T M_a^-1 tau_a [J/s^2], M_a = W^T M W the inertia in actuator coordinates.

    The inverse-inertia-weighted actuator-force norm of Kazerounian and Nedungadi
    (1988), the remedy of the local torque-norm instability (Hollerbach and Suh,
    1987): unlike ||tau_a||^2 it is consistent in units across revolute and
    prismatic actuators, and on the manifold (qdd = W qdd_a + offset) its
    minimiser is the motion of least constraint (Gauss): the self-motion is the
    one the mechanism would make with no actuator effort along it, rather than
    one driven to cancel torques. tau_a = W^T (M qdd + C qd + G); gradient
    2 M W M_a^-1 tau_a (exact). Acceleration level only.
    """

    name = "inertia-force-norm"
    description = "inverse-inertia-weighted actuator-force norm tau^T M_a^-1 tau [J/s^2]"
    levels = ("acceleration",)
    units = "J/s^2"

    def value(
        self, model: Manipulator, level: str, q: np.ndarray, qd: np.ndarray, u: np.ndarray
    ) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        qb, qdb = np.broadcast_to(q, u.shape), np.broadcast_to(qd, u.shape)
        tau = model.actuator_forces(qb, qdb, u)
        w = model.velocity_map(qb)
        mass_a = np.einsum("...ji,...jk,...kl->...il", w, model.mass_matrix(qb), w)
        return np.einsum("...i,...i->...", tau, np.linalg.solve(mass_a, tau[..., None])[..., 0])

    def gradient(
        self, model: Manipulator, level: str, q: np.ndarray, qd: np.ndarray, u: np.ndarray
    ) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        qb, qdb = np.broadcast_to(q, u.shape), np.broadcast_to(qd, u.shape)
        tau = model.actuator_forces(qb, qdb, u)
        w, mass = model.velocity_map(qb), model.mass_matrix(qb)
        mass_a = np.einsum("...ji,...jk,...kl->...il", w, mass, w)
        y = np.linalg.solve(mass_a, tau[..., None])[..., 0]
        return 2.0 * np.einsum("...ij,...jk,...k->...i", mass, w, y)

    def quadratic(
        self, model: Manipulator, level: str, q: np.ndarray, qd: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """H = 2 B^T M_a^-1 B, c = 2 B^T M_a^-1 d with tau_a = B u + d (see ``force-norm``)."""
        b_mat, d = _force_map(model, q, qd)
        w = model.velocity_map(q)
        mass_a = w.T @ model.mass_matrix(q) @ w
        inv_b = np.linalg.solve(mass_a, b_mat)
        return 2.0 * b_mat.T @ inv_b, 2.0 * inv_b.T @ d
