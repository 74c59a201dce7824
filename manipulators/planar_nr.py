"""A planar serial arm of n revolute joints: the classic subject of redundancy resolution.

Geometry: n links of equal length l [m] in a vertical plane, joint i turning link
i relative to link i-1 (link 0 is the ground, along the x axis). With the absolute
link angles phi_i = q_1 + ... + q_i the joint positions are

    p_0 = 0,   p_i = p_{i-1} + l e(phi_i),   e(a) = (cos a, sin a),

and the task is the tip, x = f(q) = p_n (the forward kinematics (5.16)); for
n > 2 the arm is redundant with degree n - 2.

Inertia: every link a uniform thin rod of mass m [kg], centre at
(p_{i-1} + p_i) / 2, angle phi_i, inertia m l^2 / 12 about its centre [kg m^2].
Gravity (0, -g) [m/s^2] along -y.

Limits: every joint, the base joint included, in [-joint_limit, joint_limit]
[rad]; the default 2.6 rad (149 deg) keeps the links from folding onto each other.
``joint_limit=inf`` gives an unlimited arm.

Drive limits (``drive_limits=true``): every joint's rate |qd_i| <= ``rate_limit``
[rad/s] and acceleration |qdd_i| <= ``accel_limit`` [rad/s^2], defaults 3 rad/s
and 10 rad/s^2 (a light arm's joint drives); none by default.

Parameters: ``n`` (2..10; ``planar-nr[n=7]`` is the 7-link variant),
``link_length`` l, ``link_mass`` m, ``joint_limit``, ``g``, ``drive_limits``,
``rate_limit``, ``accel_limit``.
"""

from __future__ import annotations

import math

import numpy as np

from rrbench.errors import ConfigError
from rrbench.manipulator import MANIPULATORS, Manipulator
from rrbench.model import Body, Joint, ManipulatorSpec, Segment
from rrbench.params import GRAVITY, LENGTH, MASS, POSITIVE, Flag, Interval, Param

#: Initial-configuration design: the arm bent into a circular arc whose chord
#: (base to tip) is REACH_FRACTION of the full reach n l, pointing at TIP_DIRECTION.
REACH_FRACTION = 0.55
TIP_DIRECTION = math.radians(70.0)


@MANIPULATORS.register
class PlanarNR(Manipulator):
    """Planar nR serial arm with uniform thin-rod links and symmetric joint limits."""

    name = "planar-nr"
    description = "planar serial arm of n revolute joints (tip task, redundancy n - 2)"
    parameters = {
        "n": Param(3, Interval(int, 2, 10)),
        "link_length": Param(1.0, LENGTH),
        "link_mass": Param(1.0, MASS),
        "joint_limit": Param(2.6, Interval(float, 0.0, None, closed="neither", infinite=True)),
        "g": Param(9.81, GRAVITY),
        "drive_limits": Param(False, Flag(), derived=False),
        "rate_limit": Param(3.0, POSITIVE, derived=False),
        "accel_limit": Param(10.0, POSITIVE, derived=False),
    }

    def __init__(self, **params: object) -> None:
        super().__init__(**params)
        n = self.params["n"]
        widest = float(np.max(np.abs(self.initial_configuration())))
        if not self.params["joint_limit"] > widest:
            raise ConfigError(
                f"{self.name}[joint_limit]",
                f"must exceed the largest initial joint angle, {widest:.3f} rad, for n = {n}",
            )

    def describe(self) -> ManipulatorSpec:
        import sympy as sp

        n = self.params["n"]
        length, mass = self.params["link_length"], self.params["link_mass"]
        limit = self.params["joint_limit"]
        q = sp.symbols(f"q1:{n + 1}")
        phi = [sum(q[: i + 1]) for i in range(n)]  # absolute link angles
        points = [sp.Matrix([0, 0])]
        for angle in phi:
            points.append(points[-1] + length * sp.Matrix([sp.cos(angle), sp.sin(angle)]))
        bodies = tuple(
            Body(
                f"link{i + 1}",
                mass,
                tuple((points[i] + points[i + 1]) / 2),
                mass * length**2 / 12.0,
                angle=phi[i],
            )
            for i in range(n)
        )
        segments = tuple(
            Segment(f"link{i + 1}", tuple(points[i]), tuple(points[i + 1])) for i in range(n)
        )
        joints = tuple(Joint(f"q{i + 1}", "revolute", True, -limit, limit) for i in range(n))
        return ManipulatorSpec(
            joints=joints,
            symbols=q,
            task_names=("x", "y"),
            task=tuple(points[-1]),
            bodies=bodies,
            gravity=(0.0, -self.params["g"]),
            segments=segments,
        )

    def drive_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(v, a) on every joint when ``drive_limits`` is true; none otherwise."""
        n = self.params["n"]
        if not self.params["drive_limits"]:
            return np.full(n, np.inf), np.full(n, np.inf)
        return (
            np.full(n, self.params["rate_limit"]),
            np.full(n, self.params["accel_limit"]),
        )

    def initial_bend(self) -> float:
        """Relative angle kappa [rad] of joints 2..n in the initial arc.

        A uniform arc with relative angle kappa has the chord
        |sum_k e(k kappa)| l = l sin(n kappa / 2) / sin(kappa / 2); kappa solves
        chord = REACH_FRACTION n l on (0, 2 pi / n), where the chord decreases
        monotonically from n l to 0, so bisection finds it (to the last bit: a model is
        made at every config check, and scipy.optimize would cost its import).
        """
        n = self.params["n"]

        def excess(kappa: float) -> float:
            return math.sin(n * kappa / 2) / (n * math.sin(kappa / 2)) - REACH_FRACTION

        lo, hi = 1e-9, 2 * math.pi / n - 1e-9  # excess(lo) > 0 > excess(hi)
        while True:
            mid = 0.5 * (lo + hi)
            if not lo < mid < hi:
                return mid
            if excess(mid) > 0:
                lo = mid
            else:
                hi = mid

    def initial_configuration(self) -> np.ndarray:
        """The arm bent into a uniform arc: q_1 = psi - (n - 1) kappa / 2, q_i = kappa.

        The tip then lies at distance REACH_FRACTION n l from the base in the
        direction psi = TIP_DIRECTION (70 deg), e.g. (0.564, 1.550) m for n = 3,
        l = 1 m: away from the stretched and folded (singular) configurations and
        from the joint limits.
        """
        n = self.params["n"]
        kappa = self.initial_bend()
        q = np.full(n, kappa)
        q[0] = TIP_DIRECTION - (n - 1) * kappa / 2
        return q
