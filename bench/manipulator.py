"""The manipulator plugin: a model described once, evaluated in numpy batches.

A subclass writes :meth:`Manipulator.describe` (geometry and inertia as a
:class:`~rrbench.model.ManipulatorSpec`) and :meth:`Manipulator.initial_configuration`.
Everything else is derived: on first use the sympy derivation of
:func:`rrbench.model.derive` is generated into numpy code and cached on disk, keyed
by the plugin's source, its parameters and the framework's own derivation code,
so later processes import it without sympy.

Closed chains (thesis 5.21-5.27): with q split into active q_a and passive q_p,
the loop closure g(q) = 0 gives qd_p = -g_p^-1 g_a qd_a, hence

- ``velocity_map`` W = dq/dq_a = [I; -g_p^-1 g_a] (rows in joint order),
- ``active_task_jacobian`` J = f_a - f_p g_p^-1 g_a = f_q W (5.26),
- ``actuator_forces`` tau_a = W^T (M qdd + C qd + G): with as many actuators as
  degrees of freedom the forces are unique, and the constraint forces do no work
  along W.
"""

from __future__ import annotations

import inspect
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from types import ModuleType
from typing import Any, ClassVar

import numpy as np

from rrbench.codegen import load_or_build, source_key
from rrbench.model import Joint, ManipulatorSpec
from rrbench.registry import Plugin, Registry


@dataclass(frozen=True)
class Assembly:
    """Result of projecting a configuration onto the constraint manifold."""

    q: np.ndarray
    residual: float
    iterations: int
    converged: bool


#: The functions every generated model module defines (see rrbench.model.derive).
GENERATED = (
    "task",
    "task_jacobian",
    "task_bias",
    "loop_closure",
    "loop_closure_jacobian",
    "loop_closure_bias",
    "potential_energy",
    "gravity",
    "mass_matrix",
    "coriolis",
    "body_com",
    "segment_points",
    "segment_jacobians",
)


class Manipulator(Plugin):
    """Base class of manipulator plugins; see the module docstring."""

    #: Coordinates of a closed-form chart of the self-motion manifold over a task
    #: point (see chart()); empty when the model has none. Chart coordinates are
    #: angles in [0, 2 pi) unless the model says otherwise in chart_bounds.
    chart_names: ClassVar[tuple[str, ...]] = ()
    #: Scalar criteria the model provides for criterion-driven methods (e.g. the
    #: determinant of a direct-kinematics matrix, for singularity avoidance).
    criteria: ClassVar[tuple[str, ...]] = ()
    #: Feasibility tolerances that differ from rrbench.run.metrics.Tolerances' defaults, by
    #: name (task, loop, limit, equation, drift), e.g. {"task": 1e-5} for a model whose
    #: task is only met to that by its solvers.
    tolerances: ClassVar[dict[str, float]] = {}

    def describe(self) -> ManipulatorSpec:
        """The symbolic description of the model with its parameters substituted."""
        raise NotImplementedError

    def initial_configuration(self) -> np.ndarray:
        """A configuration q (all joints) near the start of the benchmark tasks."""
        raise NotImplementedError

    def chart(self, target: np.ndarray, coords: np.ndarray) -> np.ndarray:
        """Configuration(s) q on the self-motion manifold over ``target``, shape (..., n).

        ``coords`` has shape (..., len(chart_names)); batched over the broadcast of
        the leading shapes. Only models with a non-empty ``chart_names`` implement it.
        """
        raise NotImplementedError(f"{self.name} has no chart of its self-motion manifold")

    def chart_expressions(self, target: Sequence[Any], coords: Sequence[Any]) -> tuple[Any, ...]:
        """The chart as sympy expressions: q_i(x_d, c) for the symbols ``target``, ``coords``.

        The same map as :meth:`chart` (revolute joints equal modulo 2 pi), written with
        Add, Mul, rational powers, sin, cos and atan2, so that interval enclosures of an
        objective over a box of chart coordinates can be compiled from it
        (``reference-certified``; the kit checks that it agrees with ``chart``). A model
        that does not give one has no certified position-level reference: NotImplementedError.
        """
        raise NotImplementedError(f"{self.name} gives no symbolic chart")

    def chart_coordinates(self, q: np.ndarray) -> np.ndarray:
        """The chart coordinates of configurations ``q`` (..., n) on the manifold, (..., r).

        The inverse of :meth:`chart` at the task point f(q), wrapped into ``chart_bounds``;
        only models with a non-empty ``chart_names`` implement it.
        """
        raise NotImplementedError(f"{self.name} has no chart of its self-motion manifold")

    @property
    def chart_bounds(self) -> np.ndarray:
        """Box of the chart coordinates, shape (r, 2); angles span [0, 2 pi)."""
        return np.tile([0.0, 2 * np.pi], (len(self.chart_names), 1))

    def criterion(self, name: str, q: np.ndarray) -> np.ndarray:
        """Value of the scalar criterion ``name`` (one of ``criteria``), shape (...)."""
        from rrbench.errors import ConfigError

        raise ConfigError("criterion", f"{self.name} has no criterion {name!r}", self.criteria)

    def task_transform(self, x: np.ndarray) -> np.ndarray:
        """The frame transform (..., 4, 4) that pose-task coordinates ``x`` name [m].

        A pose task's coordinates are the frame's position, then three orientation
        coordinates; this maps them to [[R, p], [0, 1]], so that methods and grading can
        measure orientation errors as rotation angles (of R_target^T R), not as
        differences of coordinates. A task without an orientation raises ValueError.
        """
        raise ValueError(f"{self.identity}: the task has no orientation")

    def frame_transform(self, q: np.ndarray) -> np.ndarray:
        """Transform of a pose task's frame at q, (..., 4, 4): task_transform(task(q))."""
        return self.task_transform(self.task(q))

    def frame_jacobian(self, q: np.ndarray) -> np.ndarray:
        """Geometric Jacobian of a pose task's frame, [v; omega] = J qd in base axes, (..., 6, n).

        Default: J_v = the position rows of f_q, J_omega = E(theta) d theta/dq, where E maps
        the orientation coordinates' rates to the angular velocity; its columns
        vee(dR/dtheta_i R^T) come from central differences of task_transform (step 1e-5
        rad, error ~1e-10), all seven points in one batch. A model with a direct
        computation (an analytic E, or a rigid-body library) overrides it.
        """
        x = self.task(q)
        jac = self.task_jacobian(q)
        offsets = np.zeros((7, 6))
        for i in range(3):
            offsets[1 + i, 3 + i], offsets[4 + i, 3 + i] = 1e-5, -1e-5
        rots = self.task_transform(x[..., None, :] + offsets)[..., :3, :3]
        spin = (rots[..., 1:4, :, :] - rots[..., 4:7, :, :]) / 2e-5
        spin = spin @ np.swapaxes(rots[..., :1, :, :], -1, -2)  # dR/dtheta_i R^T
        rate_map = np.stack([spin[..., 2, 1], spin[..., 0, 2], spin[..., 1, 0]], axis=-1)
        angular = np.einsum("...ik,...ij->...kj", rate_map, jac[..., 3:, :])
        return np.concatenate([jac[..., :3, :], angular], axis=-2)

    def frame_state(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(frame_transform(q) (4, 4), frame_jacobian(q) (6, n)) of one configuration q (n,).

        What an iterative solver needs per iterate; a model that computes both in one pass
        (``urdf``: one Pinocchio call) overrides it.
        """
        return self.frame_transform(q), self.frame_jacobian(q)

    # -- structure -----------------------------------------------------------------
    @cached_property
    def spec(self) -> ManipulatorSpec:
        return self.describe()

    @cached_property
    def joints(self) -> tuple[Joint, ...]:
        return tuple(self.spec.joints)

    @cached_property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    @cached_property
    def revolute(self) -> np.ndarray:
        """True for each revolute joint (its coordinate an angle [rad]), shape (n,)."""
        return np.array([j.kind == "revolute" for j in self.joints], dtype=bool)

    @cached_property
    def task_names(self) -> tuple[str, ...]:
        return tuple(self.spec.task_names)

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    @property
    def task_dim(self) -> int:
        return len(self.task_names)

    @property
    def n_loops(self) -> int:
        return len(self.spec.loop_closure)

    @property
    def redundancy(self) -> int:
        """Degree of redundancy: mobility (n - k) minus task dimension m."""
        return self.n_joints - self.n_loops - self.task_dim

    @cached_property
    def active(self) -> np.ndarray:
        return np.array([i for i, j in enumerate(self.joints) if j.active], dtype=int)

    @cached_property
    def passive(self) -> np.ndarray:
        return np.array([i for i, j in enumerate(self.joints) if not j.active], dtype=int)

    @cached_property
    def lower(self) -> np.ndarray:
        return np.array([j.lower for j in self.joints], dtype=float)

    @cached_property
    def upper(self) -> np.ndarray:
        return np.array([j.upper for j in self.joints], dtype=float)

    def drive_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """Joint-rate and joint-acceleration limits (v, a), each shape (n,), inf = none.

        |qd_i| <= v_i [rad/s or m/s] and |qdd_i| <= a_i [rad/s^2 or m/s^2]: what the
        drives can do, imposed at the velocity and acceleration levels alongside the
        position-limit bounds (rrbench.problem). The default is none; a model that
        declares them documents its values.
        """
        none = np.full(self.n_joints, np.inf)
        return none, none.copy()

    @cached_property
    def rate_limit(self) -> np.ndarray:
        """v of :meth:`drive_limits`: |qd_i| <= v_i [rad/s or m/s], inf = none."""
        return np.asarray(self.drive_limits()[0], dtype=float)

    @cached_property
    def acceleration_limit(self) -> np.ndarray:
        """a of :meth:`drive_limits`: |qdd_i| <= a_i [rad/s^2 or m/s^2], inf = none."""
        return np.asarray(self.drive_limits()[1], dtype=float)

    # -- generated functions -------------------------------------------------------
    @cached_property
    def _generated(self) -> ModuleType:
        import rrbench.codegen
        import rrbench.model

        parts = [
            type(self).__module__,
            type(self).__qualname__,
            # the parameters describe() reads (those declared derived=False do not enter it)
            repr(sorted((k, v) for k, v in self.params.items() if _derived(type(self), k))),
            # the model's module and those of its model bases (e.g. rrbench.manipulators._platform)
            *(_module_source(k) for k in type(self).__mro__ if _is_model_base(k)),
            inspect.getsource(rrbench.model),
            inspect.getsource(rrbench.codegen),
        ]
        from rrbench.model import derive

        return load_or_build(
            source_key(*parts), self.name, lambda: derive(self.spec), required=GENERATED
        )

    def task(self, q: np.ndarray) -> np.ndarray:
        """Task coordinates x = f(q), shape (..., m)."""
        return self._generated.task(q)

    def task_error(self, q: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Distance of f(q) from the task point ``target`` [task units], shape (...).

        ||f(q) - x||_2 here; a model whose task holds an orientation overrides it
        with the rotation angle of R_target^T R, so that the framework's verdict
        never differences angles (which wrap, and weigh axes unevenly).
        """
        return np.linalg.norm(self.task(q) - np.asarray(target, dtype=float), axis=-1)

    def task_jacobian(self, q: np.ndarray) -> np.ndarray:
        """f_q = df/dq over all joints, shape (..., m, n)."""
        return self._generated.task_jacobian(q)

    def task_bias(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """(d f_q / dt) qd, so that xdd = f_q qdd + task_bias, shape (..., m)."""
        return self._generated.task_bias(q, qd)

    def loop_closure(self, q: np.ndarray) -> np.ndarray:
        """Loop-closure residual g(q), shape (..., k); zero on a closed configuration."""
        return self._generated.loop_closure(q)

    def loop_closure_jacobian(self, q: np.ndarray) -> np.ndarray:
        """g_q = dg/dq, shape (..., k, n)."""
        return self._generated.loop_closure_jacobian(q)

    def loop_closure_bias(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """(d g_q / dt) qd, so that 0 = g_q qdd + loop_closure_bias, shape (..., k)."""
        return self._generated.loop_closure_bias(q, qd)

    def potential_energy(self, q: np.ndarray) -> np.ndarray:
        """U(q) = sum m_i g h_i [J] (7.1), shape (...)."""
        return self._generated.potential_energy(q)

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """G(q) = dU/dq [N, N m], shape (..., n)."""
        return self._generated.gravity(q)

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """M(q) of KE = 1/2 qd^T M qd [kg, kg m, kg m^2], shape (..., n, n)."""
        return self._generated.mass_matrix(q)

    def coriolis(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """C(q, qd) qd of Lagrange's equations, shape (..., n)."""
        return self._generated.coriolis(q, qd)

    def body_com(self, q: np.ndarray) -> np.ndarray:
        """Mass centre of every body [m], shape (..., n_bodies, dim)."""
        return self._generated.body_com(q)

    @cached_property
    def segment_names(self) -> tuple[str, ...]:
        return tuple(seg.name for seg in self.spec.segments)

    def segment_points(self, q: np.ndarray) -> np.ndarray:
        """End points of the link segments [m], shape (..., n_segments, 2, dim)."""
        pts = self._generated.segment_points(q)
        return pts.reshape(pts.shape[:-2] + (len(self.segment_names), 2, pts.shape[-1]))

    def segment_jacobians(self, q: np.ndarray) -> np.ndarray:
        """d p / dq of the segment end points, shape (..., n_segments, 2, dim, n)."""
        jac = self._generated.segment_jacobians(q)
        dim = len(self.spec.gravity)
        return jac.reshape(jac.shape[:-2] + (len(self.segment_names), 2, dim, self.n_joints))

    def kinetic_energy(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """KE = 1/2 qd^T M(q) qd [J] (7.66), shape (...)."""
        qd = np.asarray(qd, dtype=float)
        return 0.5 * np.einsum("...i,...ij,...j->...", qd, self.mass_matrix(q), qd)

    # -- closed-chain maps ---------------------------------------------------------
    def constraint_jacobian(self, q: np.ndarray) -> np.ndarray:
        """[f_q; g_q]: the rows that xd and 0 impose on qd, shape (..., m + k, n)."""
        return np.concatenate([self.task_jacobian(q), self.loop_closure_jacobian(q)], axis=-2)

    def velocity_map(self, q: np.ndarray) -> np.ndarray:
        """W = dq/dq_a [dimensionless or m/rad], shape (..., n, n_active).

        Passive rows solve g_p W_p = -g_a; a singular g_p (a direct-kinematic
        singularity) gives non-finite rows rather than an exception.
        """
        q = np.asarray(q, dtype=float)
        n, na = self.n_joints, len(self.active)
        w = np.zeros(q.shape[:-1] + (n, na))
        w[..., self.active, np.arange(na)] = 1.0
        if self.n_loops:
            gq = self.loop_closure_jacobian(q)
            gp = gq[..., :, self.passive]
            ga = gq[..., :, self.active]
            with np.errstate(all="ignore"):
                try:
                    w[..., self.passive, :] = -np.linalg.solve(gp, ga)
                except np.linalg.LinAlgError:
                    w[..., self.passive, :] = -np.linalg.pinv(gp) @ ga * np.nan
        return w

    def active_task_jacobian(self, q: np.ndarray) -> np.ndarray:
        """J = f_a - f_p g_p^-1 g_a = f_q W (5.26): xd = J qd_a, shape (..., m, n_active)."""
        return self.task_jacobian(q) @ self.velocity_map(q)

    def actuator_forces(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """tau_a = W^T (M qdd + C qd + G) [N, N m], shape (..., n_active).

        At rest (every qd and qdd zero, as for the static forces of the position level)
        M qdd + C qd = 0 and tau_a = W^T G: M and C are not evaluated."""
        q, qd, qdd = (np.asarray(a, dtype=float) for a in (q, qd, qdd))
        if qd.any() or qdd.any():
            generalized = (
                np.einsum("...ij,...j->...i", self.mass_matrix(q), qdd)
                + self.coriolis(q, qd)
                + self.gravity(q)
            )
        else:
            shape = np.broadcast_shapes(q.shape, qd.shape, qdd.shape)
            generalized = np.broadcast_to(self.gravity(q), shape)
        return np.einsum("...ji,...j->...i", self.velocity_map(q), generalized)

    def power(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """Total actuator power P = sum tau_a,i qd_a,i [W] (7.108), shape (...)."""
        qd = np.asarray(qd, dtype=float)
        tau = self.actuator_forces(q, qd, qdd)
        return np.einsum("...i,...i->...", tau, qd[..., self.active])

    def assemble(
        self,
        q: np.ndarray,
        target: np.ndarray | None = None,
        tol: float = 1e-12,
        max_iter: int = 50,
        free: np.ndarray | None = None,
    ) -> Assembly:
        """Close the loops (and, with ``target``, reach the task point) from ``q``.

        Gauss-Newton with minimum-norm steps dq = -A^+ r on r = [g(q); f(q) - x],
        so the configuration moves as little as it can: the published initial
        configuration, rounded to four digits, closes only to about 2e-4. With
        ``free`` (joint indices) only those joints move, e.g. ``free=model.passive``
        solves the passive joints for given actuator positions.
        """
        q = np.array(q, dtype=float)
        cols = np.arange(self.n_joints) if free is None else np.asarray(free, dtype=int)

        def residual(qq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            r = self.loop_closure(qq)
            a = self.loop_closure_jacobian(qq)
            if target is not None:
                r = np.concatenate([self.task(qq) - target, r])
                a = np.concatenate([self.task_jacobian(qq), a], axis=0)
            return r, a

        r, a = residual(q)
        for it in range(max_iter):
            norm = float(np.max(np.abs(r))) if r.size else 0.0
            if norm <= tol:
                return Assembly(q, norm, it, True)
            q[cols] -= np.linalg.lstsq(a[:, cols], r, rcond=None)[0]
            r, a = residual(q)
        norm = float(np.max(np.abs(r))) if r.size else 0.0
        return Assembly(q, norm, max_iter, bool(norm <= tol))


def _is_model_base(cls: type) -> bool:
    """Whether ``cls``, of a model's MRO, is a model class whose module's source is part of
    the generated code's key: a subclass of Manipulator (the model's own class and a shared
    base such as ``rrbench.manipulators._platform.PlanarPlatform``), not Manipulator itself."""
    return issubclass(cls, Manipulator) and cls is not Manipulator


def _module_source(cls: type) -> str:
    module = inspect.getmodule(cls)
    try:
        return inspect.getsource(module) if module is not None else ""
    except (OSError, TypeError):
        return ""


def _derived(cls: type, key: str) -> bool:
    """Whether parameter ``key`` of model class ``cls`` enters its derivation (see
    :class:`~rrbench.params.Param`: true unless declared ``derived=False``)."""
    declared = getattr(cls, "parameters", {}).get(key)
    return getattr(declared, "derived", True)


MANIPULATORS: Registry[Manipulator] = Registry(
    "manipulator", package="rrbench.manipulators", entry_point_group="rrbench.manipulators"
)
