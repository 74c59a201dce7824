"""Task-space trajectories: the desired end-effector motion a redundancy-resolution method tracks.

A trajectory is sampled at N uniform instants and carries position, velocity and acceleration so
that position-, velocity- and acceleration-level resolvers all get consistent references. Built-in
generators move along a geometric path p(s), s in [0, 1], timed by a rest-to-rest quintic s(t).

Where a trajectory begins: by default relative to the manipulator's initial tip (``line`` and
``circle`` start there, and the method starts from the model's initial configuration). Given
absolute coordinates (``start=(x,y)`` of ``line`` and ``circle``, ``end=(x,y)`` of ``line``,
``waypoints[points=(x0,y0,x1,y1,...)]``) a trajectory begins anywhere in the workspace; then
:attr:`TrajectoryGenerator.starts_anywhere` is true and the framework assembles the start state at
the trajectory's first point (see :func:`rrbench.run.scenario.start_state`).

A set of independent targets is a trajectory too (``random-targets``, the classical IK
benchmark protocol): its ``independent`` flag makes the stepping loop solve every step from
the scenario's start configuration instead of from the previous answer.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from rrbench.errors import ConfigError, Refused
from rrbench.params import DURATION, LENGTH, STEPS, Interval, Param, TupleOf
from rrbench.registry import Plugin, Registry

if TYPE_CHECKING:
    from rrbench.manipulator import Manipulator

PathFunction = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class TaskSample:
    """Sample ``step`` = k of a task trajectory (:meth:`TaskTrajectory.sample`): the instant
    t_k [s], the sampling step dt [s], and the desired task x_k (m,), rate xd_k (m,)
    [units/s] and acceleration xdd_k (m,) [units/s^2]."""

    step: int
    t: float
    dt: float
    x: np.ndarray
    xd: np.ndarray
    xdd: np.ndarray


@dataclass(frozen=True)
class TaskTrajectory:
    """Desired task-space motion sampled at N instants: t (N,) [s], x (N, m), xd (N, m)
    [units/s], xdd (N, m) [units/s^2].

    The arrays are copied to read-only float arrays. Raises ``ValueError`` unless N >= 2, m >= 1,
    the shapes agree, every value is finite and t is strictly increasing with a uniform step
    (each step within rtol 1e-9 of the mean step).
    """

    name: str
    t: np.ndarray
    x: np.ndarray
    xd: np.ndarray
    xdd: np.ndarray
    #: The samples are independent problems, not a motion: every step is solved from
    #: the scenario's start configuration (position level only), xd = xdd = 0.
    independent: bool = False

    def __post_init__(self) -> None:
        for field in ("t", "x", "xd", "xdd"):
            array = np.array(getattr(self, field), dtype=float)
            array.setflags(write=False)
            object.__setattr__(self, field, array)
            if not np.all(np.isfinite(array)):
                raise ValueError(f"trajectory {self.name!r}: {field} has non-finite values")
        t = self.t
        if t.ndim != 1 or t.size < 2:
            raise ValueError(f"trajectory {self.name!r}: t must have shape (N,), N >= 2")
        for field in ("x", "xd", "xdd"):
            shape = getattr(self, field).shape
            if len(shape) != 2 or shape[0] != t.size or shape[1] < 1:
                raise ValueError(
                    f"trajectory {self.name!r}: {field} has shape {shape}, "
                    f"expected ({t.size}, m) with m = x.shape[1]"
                )
            if shape != self.x.shape:
                raise ValueError(
                    f"trajectory {self.name!r}: {field} has shape {shape}, x has {self.x.shape}"
                )
        steps = np.diff(t)
        if np.any(steps <= 0):
            raise ValueError(f"trajectory {self.name!r}: t is not strictly increasing")
        if not np.allclose(steps, self.dt, rtol=1e-9, atol=0.0):
            raise ValueError(f"trajectory {self.name!r}: t is not uniformly sampled")

    @property
    def n_steps(self) -> int:
        """Number of samples N."""
        return int(self.t.size)

    @property
    def dt(self) -> float:
        """Uniform sampling step [s]: (t[N-1] - t[0]) / (N - 1), which equals t[1] - t[0] to
        within rounding."""
        return float((self.t[-1] - self.t[0]) / (self.t.size - 1))

    @property
    def task_dim(self) -> int:
        """Task-space dimension m."""
        return int(self.x.shape[1])

    def sample(self, k: int) -> TaskSample:
        """Sample ``k``, 0 <= k < N: t_k, dt and read-only views of x_k, xd_k, xdd_k.

        Raises ``IndexError`` for any other ``k`` (a negative one too: a step index
        counts from the start).
        """
        k = int(k)
        if not 0 <= k < self.t.size:
            raise IndexError(f"trajectory {self.name!r}: sample {k} of {self.t.size}")
        return TaskSample(k, float(self.t[k]), self.dt, self.x[k], self.xd[k], self.xdd[k])


def quintic_time_scaling(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rest-to-rest quintic s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 on tau in [0, 1], with ds/dtau,
    d2s/dtau2.

    ds/dtau = 30 tau^2 - 60 tau^3 + 30 tau^4 and d2s/dtau2 = 60 tau - 180 tau^2 + 120 tau^3, so
    s(0) = 0, s(1) = 1 and both derivatives vanish at tau = 0 and tau = 1. Returned as float
    arrays of the shape of ``tau`` (the polynomial is evaluated as is outside [0, 1]).
    """
    tau = np.asarray(tau, dtype=float)
    s = tau**3 * (10.0 + tau * (-15.0 + 6.0 * tau))
    ds = 30.0 * tau**2 * (1.0 - tau) ** 2
    dds = 60.0 * tau * (1.0 + tau * (-3.0 + 2.0 * tau))
    return s, ds, dds


def path_trajectory(name: str, path: PathFunction, duration: float, steps: int) -> TaskTrajectory:
    """Time the geometric path ``path`` with the rest-to-rest quintic over ``duration`` [s].

    path(s) returns p(s) (N,m), p'(s), p''(s) for s in [0,1]; samples t_k = k*duration/(steps-1),
    k=0..steps-1; s = quintic(t/duration); x = p(s); xd = p'(s) s_dot; xdd = p''(s) s_dot^2 +
    p'(s) s_ddot (chain rule, with s_dot = ds/dtau / duration, s_ddot = d2s/dtau2 / duration^2).
    Raises ``ValueError`` unless duration > 0 and steps >= 2.
    """
    if not (duration > 0 and math.isfinite(duration)) or steps < 2:
        raise ValueError(f"need duration > 0 and steps >= 2, got {duration=}, {steps=}")
    tau = np.linspace(0.0, 1.0, steps)
    s, ds, dds = quintic_time_scaling(tau)
    s_dot = (ds / duration)[:, None]
    s_ddot = (dds / duration**2)[:, None]
    p, dp, ddp = (np.asarray(a, dtype=float) for a in path(s))
    return TaskTrajectory(
        name=name,
        t=duration * tau,
        x=p,
        xd=dp * s_dot,
        xdd=ddp * s_dot**2 + dp * s_ddot,
    )


class TrajectoryGenerator(Plugin):
    """A task-trajectory plugin. generate(start) builds the motion from the manipulator's initial
    task point ``start`` (shape (m,))."""

    def generate(self, start: np.ndarray) -> TaskTrajectory:
        """The trajectory starting at ``start``; subclasses implement it."""
        raise NotImplementedError

    def generate_for(self, model: Manipulator) -> TaskTrajectory:
        """The trajectory for ``model``: generate() from the task point of its initial
        configuration, unless the generator needs more of the model (random-targets)."""
        return self.generate(model.task(model.initial_configuration()))

    def starts_anywhere(self) -> bool:
        """Whether the first point is given in absolute coordinates rather than being the
        manipulator's initial tip; the framework then assembles the start state there."""
        return bool(self.params.get("start"))

    def _point(self, key: str, minimum: int = 2) -> tuple[float, ...]:
        """The absolute point parameter ``key`` (empty when not given; its domain made it a
        tuple of finite floats, so ``start=(4,6)`` and ``start=(4.0,6.0)`` have one identity).
        At least ``minimum`` coordinates are required when given.
        """
        point = self.params.get(key, ())
        ok = not point or len(point) >= minimum
        self._check(key, ok, f"a tuple of at least {minimum} coordinates, like (4.0,6.0)")
        return point

    def _absolute(self, start: np.ndarray, point: tuple[float, ...]) -> np.ndarray:
        """``start`` (the model's initial tip), its leading coordinates replaced by ``point``."""
        if len(point) > start.size:
            raise ConfigError(
                self.identity,
                f"a point of {len(point)} coordinates in a task space of dimension {start.size}",
            )
        out = start.copy()
        out[: len(point)] = point
        return out

    def _check(self, key: str, ok: bool, requirement: str) -> None:
        """Raise ``ConfigError("name[key]", ...)`` unless ``ok``."""
        if not ok:
            raise ConfigError(
                f"{self.name}[{key}]", f"must be {requirement}, got {self.params[key]!r}"
            )

    def _start(self, start: np.ndarray) -> np.ndarray:
        """``start`` as a finite float vector of dimension >= 2 (the plane of the first two)."""
        start = np.asarray(start, dtype=float)
        if start.ndim != 1 or not np.all(np.isfinite(start)):
            raise ValueError(f"{self.identity}: start must be a finite vector, got {start!r}")
        if start.size < 2:
            raise ConfigError(
                self.identity, f"needs a task space of dimension >= 2, got {start.size}"
            )
        return start


TRAJECTORIES: Registry[TrajectoryGenerator] = Registry(
    "trajectory", entry_point_group="rrbench.trajectories"
)


@TRAJECTORIES.register
class Line(TrajectoryGenerator):
    """Straight line from ``start`` to start + (dx, dy) in the first two task coordinates, the
    others held at their start values; quintic rest-to-rest over ``duration`` [s], ``steps``
    samples.

    p(s) = start + s d with d = (dx, dy, 0, ..., 0); p'(s) = d; p''(s) = 0.

    Absolute coordinates: ``start=(x,y)`` (or more coordinates, replacing the leading ones of
    the model's initial tip) puts the first point there; ``end=(x,y)`` sets the last point
    instead of (dx, dy), d = end - start.
    """

    name = "line"
    description = "straight line to start + (dx, dy) (or to end), quintic rest-to-rest"
    parameters = {
        "dx": Param(-1.0, Interval(float, -1e3, 1e3)),
        "dy": Param(-0.5, Interval(float, -1e3, 1e3)),
        "duration": Param(5.0, DURATION),
        "steps": Param(200, STEPS),
        "start": Param((), TupleOf(Interval(float, -1e6, 1e6))),
        "end": Param((), TupleOf(Interval(float, -1e6, 1e6))),
    }

    def __init__(self, **params: object) -> None:
        super().__init__(**params)
        self._point("start")
        self._point("end")

    def generate(self, start: np.ndarray) -> TaskTrajectory:
        """The line from ``start`` (shape (m,), m >= 2), or from the absolute ``start``."""
        start = self._absolute(self._start(start), self.params["start"])
        d = np.zeros_like(start)
        if self.params["end"]:
            d = self._absolute(start, self.params["end"]) - start
        else:
            d[:2] = self.params["dx"], self.params["dy"]

        def path(s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            dp = np.tile(d, (s.size, 1))
            return start + s[:, None] * d, dp, np.zeros_like(dp)

        return path_trajectory(self.identity, path, self.params["duration"], self.params["steps"])


@TRAJECTORIES.register
class Circle(TrajectoryGenerator):
    """Circle of ``radius`` in the plane of the first two task coordinates through ``start``,
    swept by ``sweep`` [rad] (positive: counter-clockwise), the other coordinates held; quintic
    rest-to-rest over ``duration`` [s], ``steps`` samples.

    With a0 = start_angle [rad] (the angle of ``start`` seen from the centre), centre
    c = start - r (cos a0, sin a0) and a(s) = a0 + sweep s:
    p(s) = c + r (cos a, sin a); p'(s) = r sweep (-sin a, cos a);
    p''(s) = -r sweep^2 (cos a, sin a).

    ``start=(x,y)`` gives the first point in absolute coordinates (see :class:`Line`).
    """

    name = "circle"
    description = "circle through start in the first two task coordinates, quintic rest-to-rest"
    parameters = {
        "radius": Param(0.5, LENGTH),
        "sweep": Param(6.283185307179586, Interval(float, -1e3, 1e3)),
        "start_angle": Param(0.0, Interval(float, -1e3, 1e3)),
        "duration": Param(8.0, DURATION),
        "steps": Param(400, STEPS),
        "start": Param((), TupleOf(Interval(float, -1e6, 1e6))),
    }

    def __init__(self, **params: object) -> None:
        super().__init__(**params)
        if "start" in self.parameters:
            self._point("start")

    def generate(self, start: np.ndarray) -> TaskTrajectory:
        """The circle through ``start`` (shape (m,), m >= 2), or through the absolute ``start``."""
        start = self._absolute(self._start(start), self.params.get("start", ()))
        r, sweep, a0 = (self.params[k] for k in ("radius", "sweep", "start_angle"))
        centre = start.copy()
        centre[:2] -= r * np.array([math.cos(a0), math.sin(a0)])

        def path(s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            a = a0 + sweep * s
            cos, sin = np.cos(a), np.sin(a)
            p = np.tile(centre, (s.size, 1))
            dp, ddp = np.zeros_like(p), np.zeros_like(p)
            p[:, 0] += r * cos
            p[:, 1] += r * sin
            dp[:, 0], dp[:, 1] = -r * sweep * sin, r * sweep * cos
            ddp[:, 0], ddp[:, 1] = -r * sweep**2 * cos, -r * sweep**2 * sin
            return p, dp, ddp

        return path_trajectory(self.identity, path, self.params["duration"], self.params["steps"])


@TRAJECTORIES.register
class ThesisTrajectory1(Circle):
    """Documented stand-in for the thesis's trajectory 1 (Figs. 9.1-9.2 are not in the text).

    It starts at rest at the tip point of the published initial configuration,
    P0 = (4.5775, 6.4999) m, and follows a circular arc of radius 1 m whose centre
    lies 1 m below P0, swept clockwise by 3 pi / 4 to (5.2846, 4.7928) m, where it
    ends at rest; quintic time scaling over 10 s, 400 samples (the thesis solves
    "400 different global optimizations" along it). Every point of the arc is
    reachable by the thesis manipulator with all strokes at least 0.6 m inside
    their limits (checked by a test through the model's (theta, phi) chart).
    The start point is fixed, whatever the manipulator's initial configuration.
    """

    name = "thesis-trajectory-1"
    description = "stand-in for thesis trajectory 1: 3/4-pi arc of radius 1 m from (4.5775, 6.4999)"
    START = (4.5775, 6.4999)
    #: The circle's parameters but ``start`` (the start point is fixed), other defaults.
    parameters = {
        "radius": Param(1.0, Circle.parameters["radius"].domain),
        "sweep": Param(-3.0 * math.pi / 4.0, Circle.parameters["sweep"].domain),
        "start_angle": Param(math.pi / 2.0, Circle.parameters["start_angle"].domain),
        "duration": Param(10.0, DURATION),
        "steps": Param(400, STEPS),
    }

    def generate(self, start: np.ndarray | None = None) -> TaskTrajectory:
        """The arc from the published tip point; ``start`` is ignored."""
        return super().generate(np.array(self.START))


@TRAJECTORIES.register
class Waypoints(TrajectoryGenerator):
    """Polyline through absolute way points in the first two task coordinates, at rest at each.

    ``points=(x0,y0,x1,y1,...)`` lists K >= 2 points P_0..P_{K-1} (the first is the start);
    the other task coordinates are held at the model's initial tip. Segment i, from P_i to
    P_{i+1} with d_i = P_{i+1} - P_i, gets the share T_i = duration |d_i| / sum_j |d_j| of
    the time and its own rest-to-rest quintic s_i(tau), tau = (t - t_i) / T_i:

        x = P_i + s_i d_i,   xd = d_i s_i' / T_i,   xdd = d_i s_i'' / T_i^2,

    so position, velocity and acceleration are continuous (velocity and acceleration vanish
    at every way point, and a corner costs no infinite acceleration). Zero-length segments
    are refused. ``steps`` uniform samples over ``duration`` [s].
    """

    name = "waypoints"
    description = "polyline through absolute way points, at rest at each, quintic per segment"
    parameters = {
        "points": Param((), TupleOf(Interval(float, -1e6, 1e6))),
        "duration": Param(5.0, DURATION),
        "steps": Param(200, STEPS),
    }

    def __init__(self, **params: object) -> None:
        super().__init__(**params)
        points = self._point("points", minimum=4)
        self._check(
            "points",
            bool(points) and len(points) % 2 == 0,
            "an even number >= 4 of coordinates (x0,y0,x1,y1,...)",
        )
        lengths = np.linalg.norm(np.diff(np.reshape(points, (-1, 2)), axis=0), axis=1)
        self._check("points", bool(np.all(lengths > 0)), "distinct consecutive points")

    def starts_anywhere(self) -> bool:
        """Always: the way points are absolute."""
        return True

    def generate(self, start: np.ndarray) -> TaskTrajectory:
        """The polyline; ``start`` (the model's initial tip) only supplies the held coordinates."""
        start = self._start(start)
        corners = np.reshape(self.params["points"], (-1, 2))
        duration, steps = self.params["duration"], self.params["steps"]
        lengths = np.linalg.norm(np.diff(corners, axis=0), axis=1)
        ends = duration * np.cumsum(lengths) / lengths.sum()
        begins = np.concatenate([[0.0], ends[:-1]])
        t = np.linspace(0.0, duration, steps)
        segment = np.minimum(np.searchsorted(ends, t, side="left"), len(lengths) - 1)
        span = ends[segment] - begins[segment]
        tau = np.clip((t - begins[segment]) / span, 0.0, 1.0)
        s, ds, dds = quintic_time_scaling(tau)
        d = corners[segment + 1] - corners[segment]
        x = np.tile(start, (steps, 1))
        xd, xdd = np.zeros_like(x), np.zeros_like(x)
        x[:, :2] = corners[segment] + s[:, None] * d
        xd[:, :2] = d * (ds / span)[:, None]
        xdd[:, :2] = d * (dds / span**2)[:, None]
        return TaskTrajectory(self.identity, t, x, xd, xdd)


@TRAJECTORIES.register
class RandomTargets(TrajectoryGenerator):
    """``n`` independent task points: the forward kinematics x_i = f(q_i) of joint samples
    q_i drawn uniformly within the limits (seeded by ``seed``), so every target is
    reachable; the classical IK benchmark protocol (TRAC-IK's table, Robotics Toolbox).

    Every target is solved from the same seed configuration, the model's initial one
    (``independent``: the steps do not chain), and only at the position level. Samples
    are 1 s apart with xd = xdd = 0 (the time axis only numbers the targets). A joint
    without limits (a continuous one) is sampled in [-pi, pi). Serial chains only: a
    sample of a closed chain would not close its loops.
    """

    name = "random-targets"
    description = "n independent reachable targets, f(q) of uniform joint samples (IK protocol)"
    parameters = {
        "n": Param(1000, Interval(int, 2, 10**6)),
        "seed": Param(0, Interval(int, 0, 2**63 - 1)),
    }

    def generate(self, start: np.ndarray) -> TaskTrajectory:
        raise Refused(self.identity, "needs the model (its limits and kinematics), not a start")

    def samples(self, model: Manipulator) -> np.ndarray:
        """The joint samples q_i, shape (n, n_joints), uniform within the limits."""
        if model.n_loops:
            raise Refused(
                self.identity,
                "a closed chain: a joint sample would not close its loops",
                model.identity,
            )
        lower = np.where(np.isfinite(model.lower), model.lower, -math.pi)
        upper = np.where(np.isfinite(model.upper), model.upper, math.pi)
        rng = np.random.default_rng(self.params["seed"])
        return rng.uniform(lower, upper, size=(self.params["n"], model.n_joints))

    def generate_for(self, model: Manipulator) -> TaskTrajectory:
        """x_i = f(q_i) of the samples, t_i = i [s], xd = xdd = 0, independent steps."""
        x = np.asarray(model.task(self.samples(model)), dtype=float)
        t = np.arange(x.shape[0], dtype=float)
        zeros = np.zeros_like(x)
        return TaskTrajectory(self.identity, t, x, zeros, zeros, independent=True)


@TRAJECTORIES.register
class Target(TrajectoryGenerator):
    """One step's target, twice: the problem ``rrbench solve`` grades (two samples ``dt`` [s]
    apart, since a trajectory has at least two).

    ``x`` (absolute coordinates, replacing the leading ones of the model's initial tip;
    default the tip itself) is the desired task point of both samples; ``xd`` [units/s]
    and ``xdd`` [units/s^2] the desired task rate and acceleration (default zero). A
    point target (no ``xd``, no ``xdd``) is a pair of independent position problems, each
    solved from the start configuration; with a rate or an acceleration the samples are
    a motion of the integrated levels, starting at the model's initial tip.
    """

    name = "target"
    description = "one step's target x (or rate xd, acceleration xdd), for rrbench solve"
    parameters = {
        "x": Param((), TupleOf(Interval(float, -1e6, 1e6))),
        "xd": Param((), TupleOf(Interval(float, -1e6, 1e6))),
        "xdd": Param((), TupleOf(Interval(float, -1e6, 1e6))),
        "dt": Param(0.01, Interval(float, 1e-9, 1e6)),
    }

    def __init__(self, **params: object) -> None:
        super().__init__(**params)
        for key in ("x", "xd", "xdd"):
            self._point(key, minimum=1)

    def generate(self, start: np.ndarray) -> TaskTrajectory:
        """Two samples at the target built from the initial tip ``start`` (shape (m,))."""
        start = np.asarray(start, dtype=float)
        m = start.size
        rows = {}
        for key, base in (("x", start), ("xd", np.zeros(m)), ("xdd", np.zeros(m))):
            point = self.params[key]
            if point and len(point) != m:
                raise ConfigError(
                    f"{self.name}[{key}]", f"expected {m} coordinates, got {len(point)}"
                )
            rows[key] = np.tile(np.array(point, dtype=float) if point else base, (2, 1))
        dt = float(self.params["dt"])
        moving = bool(self.params["xd"] or self.params["xdd"])
        return TaskTrajectory(
            self.identity,
            np.array([0.0, dt]),
            rows["x"],
            rows["xd"],
            rows["xdd"],
            independent=not moving,
        )
