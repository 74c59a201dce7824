"""The case-study manipulator of the thesis: a 4-DOF planar parallel manipulator.

Geometry (thesis ch. 6, Fig. 6.1): a revolute joint at the origin O drives the
"redundant link" 1 of length L1 (angle ``theta``). At its end A1 the first
cylinder 2 and piston 3 (stroke ``s1``, axis angle theta + theta12) carry the
triangular platform 4 (side Lp, angle phi = theta + theta12 + theta3p) at its
vertex B1. Pistons 5 and 7 slide in cylinders 6 and 8, pivoted on the ground at
A2 = (a, b) and A3 = (c, d) (angles ``theta06``, ``theta08``, strokes ``s2``,
``s3``), and hold the other two platform vertices. The tip P is the centroid of
the platform. Active joints: theta, s1, s2, s3; passive: theta12, theta3p,
theta06, theta08. Kutzbach-Gruebler: F = 4; for the point task (x_c, y_c) the
degree of redundancy is 2.

- Task map (6.2)-(6.3): P = A1 + s1 e(theta + theta12) + Lp/sqrt(3) e(phi + pi/6).
- Loop closure (6.4)-(6.7): B1 + Lp e(phi) = A2 + s2 e(theta06) and
  B1 + Lp e(phi + pi/3) = A3 + s3 e(theta08).
- Mass centres (7.3)-(7.33), with the piston of cylinder 3 on theta08 (ERRATA:
  (7.33) prints theta06).
- Masses (7.36)-(7.48): rods of mass per length mu; the platform a plate of
  density mu / (pi r^2) (7.37) and thickness t_pl (7.46).
- Inertias (7.89)-(7.96): thin rods m l^2 / 12; the platform a uniform
  equilateral plate, m4 Lp^2 / 12 (ERRATA: (7.97)-(7.100) give about five times
  the polar moment).
- Limits (7.55)-(7.60) on the strokes; the revolute joints are unlimited.
- Drive limits (not in the thesis; ``drive_limits=true`` imposes them): the
  actuators' rates |theta_dot| <= ``rate_theta`` [rad/s], |s_i_dot| <= ``rate_s``
  [m/s] and accelerations |theta_ddot| <= ``accel_theta`` [rad/s^2],
  |s_i_ddot| <= ``accel_s`` [m/s^2]; defaults 0.5 rad/s, 0.5 m/s, 1 rad/s^2,
  1 m/s^2, about twice the peak rates and eight times the peak accelerations of
  the least-kinetic-energy resolution of ``thesis-trajectory-1`` (0.27 m/s,
  0.12 m/s^2), the speed of a hydraulic cylinder of this size. The passive joints
  have none.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from rrbench.manipulator import MANIPULATORS, Manipulator
from rrbench.model import Body, Joint, ManipulatorSpec, Segment
from rrbench.params import GRAVITY, LENGTH, MASS, POSITIVE, Flag, Param


@MANIPULATORS.register
class ThesisPlanar4DOF(Manipulator):
    """The thesis's redundant planar parallel manipulator (ch. 6, 7, 9)."""

    name = "thesis-planar-4dof"
    description = "4-DOF planar parallel manipulator of the thesis (point task, redundancy 2)"
    parameters = {
        # Chapter 9 dimensions [m]
        "L1": Param(2.0, LENGTH),
        "Lp": Param(2.0, LENGTH),
        "LP1": Param(2.0, LENGTH),
        "LC1": Param(1.5, LENGTH),
        "LP2": Param(2.5, LENGTH),
        "LC2": Param(2.0, LENGTH),
        "LP3": Param(2.0, LENGTH),
        "LC3": Param(1.5, LENGTH),
        "a": Param(7.0, LENGTH),
        "b": Param(1.0, LENGTH),
        "c": Param(1.0, LENGTH),
        "d": Param(7.0, LENGTH),
        # (7.36), (7.37), (7.46): mass per length [kg/m], rod radius [m], plate thickness [m]
        "mu": Param(1.0, MASS),
        "rod_radius": Param(0.1, LENGTH),
        "plate_thickness": Param(0.02, LENGTH),
        "g": Param(9.8, GRAVITY),
        # (7.55)-(7.60) stroke limits [m]
        "s1_min": Param(3.2, LENGTH),
        "s1_max": Param(6.8, LENGTH),
        "s2_min": Param(4.2, LENGTH),
        "s2_max": Param(8.8, LENGTH),
        "s3_min": Param(3.2, LENGTH),
        "s3_max": Param(6.8, LENGTH),
        # drive limits (not in the thesis): see the module docstring
        "drive_limits": Param(False, Flag(), derived=False),
        "rate_theta": Param(0.5, POSITIVE, derived=False),
        "rate_s": Param(0.5, POSITIVE, derived=False),
        "accel_theta": Param(1.0, POSITIVE, derived=False),
        "accel_s": Param(1.0, POSITIVE, derived=False),
    }
    ordered = (("s1_min", "s1_max"), ("s2_min", "s2_max"), ("s3_min", "s3_max"))

    chart_names = ("theta", "phi")

    #: Chapter 9 initial conditions, in joint order (theta, s1, s2, s3, theta12,
    #: theta3p, theta06, theta08); printed to four digits, they close the loops
    #: to about 2e-4. The platform angle is phi = theta + theta12 + theta3p = pi/12.
    PUBLISHED_INITIAL = (math.pi / 3, 4.8204, 5.3629, 3.3358, -0.0863, -0.6991, 1.8170, 0.1855)

    def masses(self) -> dict[str, float]:
        """Link masses [kg], (7.38)-(7.48)."""
        p = self.params
        mu = p["mu"]
        density = mu / (math.pi * p["rod_radius"] ** 2)  # (7.37) [kg/m^3]
        plate_area = math.sqrt(3.0) / 4.0 * p["Lp"] ** 2  # (7.45) [m^2]
        return {
            "link1": p["L1"] * mu,  # (7.38)
            "cylinder1": 2 * p["LC1"] * mu,  # (7.39)
            "piston1": 2 * p["LP1"] * mu,  # (7.40)
            "platform": density * plate_area * p["plate_thickness"],  # (7.47)-(7.48)
            "piston2": 2 * p["LP2"] * mu,  # (7.41)
            "cylinder2": 2 * p["LC2"] * mu,  # (7.42)
            "piston3": 2 * p["LP3"] * mu,  # (7.43)
            "cylinder3": 2 * p["LC3"] * mu,  # (7.44)
        }

    def describe(self) -> ManipulatorSpec:
        import sympy as sp

        p = self.params
        theta, s1, s2, s3, th12, th3p, th06, th08 = sp.symbols(
            "theta s1 s2 s3 theta12 theta3p theta06 theta08"
        )
        L1, Lp = (sp.Float(p[k]) for k in ("L1", "Lp"))

        def e(angle: sp.Expr) -> sp.Matrix:
            return sp.Matrix([sp.cos(angle), sp.sin(angle)])

        alpha1 = theta + th12  # axis of cylinder 1 and piston 1
        phi = alpha1 + th3p  # platform angle (6.1)
        a1 = L1 * e(theta)  # (7.8)
        b1 = a1 + s1 * e(alpha1)  # platform vertex on piston 1
        tip = b1 + Lp / sp.sqrt(3) * e(phi + sp.pi / 6)  # (6.2)-(6.3)
        a2 = sp.Matrix([p["a"], p["b"]])  # (7.19)
        a3 = sp.Matrix([p["c"], p["d"]])  # (7.28)
        loop2 = b1 + Lp * e(phi) - a2 - s2 * e(th06)  # (6.4)-(6.5)
        loop3 = b1 + Lp * e(phi + sp.pi / 3) - a3 - s3 * e(th08)  # (6.6)-(6.7)

        m = self.masses()

        def rod(name: str, com: sp.Matrix, angle: sp.Expr, length: float) -> Body:
            return Body(name, m[name], tuple(com), m[name] * length**2 / 12.0, angle=angle)

        bodies = (
            rod("link1", L1 / 2 * e(theta), theta, p["L1"]),  # (7.3), (7.90)
            rod("cylinder1", a1 + p["LC1"] * e(alpha1), alpha1, 2 * p["LC1"]),  # (7.9)
            rod("piston1", a1 + (s1 - p["LP1"]) * e(alpha1), alpha1, 2 * p["LP1"]),  # (7.14)
            Body("platform", m["platform"], tuple(tip), m["platform"] * p["Lp"] ** 2 / 12.0, phi),
            rod("piston2", a2 + (s2 - p["LP2"]) * e(th06), th06, 2 * p["LP2"]),  # (7.24)
            rod("cylinder2", a2 + p["LC2"] * e(th06), th06, 2 * p["LC2"]),  # (7.20)
            rod("piston3", a3 + (s3 - p["LP3"]) * e(th08), th08, 2 * p["LP3"]),  # (7.33) fixed
            rod("cylinder3", a3 + p["LC3"] * e(th08), th08, 2 * p["LC3"]),  # (7.29)
        )
        inf = math.inf
        joints = (
            Joint("theta", "revolute", True),
            Joint("s1", "prismatic", True, p["s1_min"], p["s1_max"]),
            Joint("s2", "prismatic", True, p["s2_min"], p["s2_max"]),
            Joint("s3", "prismatic", True, p["s3_min"], p["s3_max"]),
            Joint("theta12", "revolute", False, -inf, inf),
            Joint("theta3p", "revolute", False, -inf, inf),
            Joint("theta06", "revolute", False, -inf, inf),
            Joint("theta08", "revolute", False, -inf, inf),
        )
        v2 = b1 + Lp * e(phi)
        v3 = b1 + Lp * e(phi + sp.pi / 3)
        segments = (
            Segment("link1", (0, 0), tuple(a1)),
            Segment("cylinder1", tuple(a1), tuple(a1 + 2 * p["LC1"] * e(alpha1))),
            Segment("piston1", tuple(b1 - 2 * p["LP1"] * e(alpha1)), tuple(b1)),
            Segment("platform12", tuple(b1), tuple(v2)),
            Segment("platform23", tuple(v2), tuple(v3)),
            Segment("platform31", tuple(v3), tuple(b1)),
            Segment("cylinder2", tuple(a2), tuple(a2 + 2 * p["LC2"] * e(th06))),
            Segment("piston2", tuple(v2 - 2 * p["LP2"] * e(th06)), tuple(v2)),
            Segment("cylinder3", tuple(a3), tuple(a3 + 2 * p["LC3"] * e(th08))),
            Segment("piston3", tuple(v3 - 2 * p["LP3"] * e(th08)), tuple(v3)),
        )
        return ManipulatorSpec(
            segments=segments,
            joints=joints,
            symbols=(theta, s1, s2, s3, th12, th3p, th06, th08),
            task_names=("x_c", "y_c"),
            task=tuple(tip),
            loop_closure=tuple(loop2) + tuple(loop3),
            bodies=bodies,
            gravity=(0.0, -p["g"]),
        )

    def drive_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(v, a) on theta, s1, s2, s3 when ``drive_limits`` is true; none otherwise."""
        v, a = np.full(8, np.inf), np.full(8, np.inf)
        if self.params["drive_limits"]:
            p = self.params
            v[:4] = p["rate_theta"], p["rate_s"], p["rate_s"], p["rate_s"]
            a[:4] = p["accel_theta"], p["accel_s"], p["accel_s"], p["accel_s"]
        return v, a

    def initial_configuration(self) -> np.ndarray:
        """The chapter 9 initial configuration (four printed digits, not re-closed)."""
        return np.array(self.PUBLISHED_INITIAL, dtype=float)

    def platform_angle(self, q: np.ndarray) -> np.ndarray:
        """phi = theta + theta12 + theta3p [rad] (6.1), shape (...)."""
        q = np.asarray(q, dtype=float)
        return q[..., 0] + q[..., 4] + q[..., 5]

    def from_chart(self, tip: np.ndarray, theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """Closed configuration with tip P, link angle theta and platform angle phi.

        The self-motion manifold over a tip point is a 2-torus charted by
        (theta, phi): B1 = P - Lp/sqrt(3) e(phi + pi/6), and every other joint
        follows in closed form from the three legs, s1 = |B1 - L1 e(theta)|,
        s2 = |B1 + Lp e(phi) - A2|, s3 = |B1 + Lp e(phi + pi/3) - A3|, with
        the leg angles from atan2 (branch: strokes positive). Batched over the
        broadcast shape of the arguments; returns shape (..., 8). Limits are not
        enforced here.
        """
        p = self.params
        tip = np.asarray(tip, dtype=float)
        theta, phi = np.broadcast_arrays(np.asarray(theta, float), np.asarray(phi, float))
        shape = np.broadcast_shapes(tip.shape[:-1], theta.shape)
        px, py = np.broadcast_to(tip[..., 0], shape), np.broadcast_to(tip[..., 1], shape)
        theta, phi = np.broadcast_to(theta, shape), np.broadcast_to(phi, shape)
        arm = p["Lp"] / math.sqrt(3.0)
        b1x = px - arm * np.cos(phi + math.pi / 6)
        b1y = py - arm * np.sin(phi + math.pi / 6)
        leg1x, leg1y = b1x - p["L1"] * np.cos(theta), b1y - p["L1"] * np.sin(theta)
        leg2x = b1x + p["Lp"] * np.cos(phi) - p["a"]
        leg2y = b1y + p["Lp"] * np.sin(phi) - p["b"]
        leg3x = b1x + p["Lp"] * np.cos(phi + math.pi / 3) - p["c"]
        leg3y = b1y + p["Lp"] * np.sin(phi + math.pi / 3) - p["d"]
        alpha1 = np.arctan2(leg1y, leg1x)
        theta12 = np.angle(np.exp(1j * (alpha1 - theta)))
        theta3p = np.angle(np.exp(1j * (phi - alpha1)))
        return np.stack(
            [
                theta,
                np.hypot(leg1x, leg1y),
                np.hypot(leg2x, leg2y),
                np.hypot(leg3x, leg3y),
                theta12,
                theta3p,
                np.arctan2(leg2y, leg2x),
                np.arctan2(leg3y, leg3x),
            ],
            axis=-1,
        )

    def chart(self, target: np.ndarray, coords: np.ndarray) -> np.ndarray:
        """The (theta, phi) chart of the 2-torus over ``target``; see :meth:`from_chart`."""
        coords = np.asarray(coords, dtype=float)
        return self.from_chart(target, coords[..., 0], coords[..., 1])

    def chart_expressions(self, target: Sequence[Any], coords: Sequence[Any]) -> tuple[Any, ...]:
        """:meth:`from_chart` in sympy: the legs' strokes as square roots, angles by atan2."""
        import sympy as sp

        p = self.params
        px, py = target
        theta, phi = coords
        arm = p["Lp"] / sp.sqrt(3)
        b1x = px - arm * sp.cos(phi + sp.pi / 6)
        b1y = py - arm * sp.sin(phi + sp.pi / 6)
        legs = (
            (b1x - p["L1"] * sp.cos(theta), b1y - p["L1"] * sp.sin(theta)),
            (b1x + p["Lp"] * sp.cos(phi) - p["a"], b1y + p["Lp"] * sp.sin(phi) - p["b"]),
            (
                b1x + p["Lp"] * sp.cos(phi + sp.pi / 3) - p["c"],
                b1y + p["Lp"] * sp.sin(phi + sp.pi / 3) - p["d"],
            ),
        )
        strokes = [sp.sqrt(x**2 + y**2) for x, y in legs]
        alpha1 = sp.atan2(legs[0][1], legs[0][0])
        angles = [sp.atan2(y, x) for x, y in legs[1:]]
        return (theta, *strokes, alpha1 - theta, phi - alpha1, *angles)

    def chart_coordinates(self, q: np.ndarray) -> np.ndarray:
        """(theta, phi) of ``q``, phi = theta + theta12 + theta3p (6.1), wrapped to [0, 2 pi)."""
        q = np.asarray(q, dtype=float)
        return np.mod(np.stack([q[..., 0], self.platform_angle(q)], axis=-1), 2 * math.pi)
