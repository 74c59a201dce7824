"""The 3-PRRR "triangle" planar parallel manipulator of thesis chapter 3 (Fig. 3.4).

The family of thesis chapter 3 ("A new family of three 6-DOF redundant planar
parallel manipulators", after Ebrahimi, Cabral and Zanganeh [7]) adds one degree
of kinematic redundancy to every limb of the 3-RRR manipulator: each limb gets a
prismatic actuator at its base that slides on a guide. This module is the
*triangle* member: the three guides are the sides of an equilateral triangle.

Geometry: guide vertices V_1 = (0, 0), V_2 = (L, 0), V_3 = (L/2, sqrt(3) L/2)
(counter-clockwise); guide i runs along the side V_i -> V_{i+1} with unit
direction u_i, and its slider (stroke ``s_i`` from V_i) carries the actuated
revolute joint at A_i = V_i + s_i u_i. The proximal link A_i D_i (length l_1)
makes the joint angle ``theta_i`` with the guide, so D_i = A_i + l_1
e(angle(u_i) + theta_i); the passive revolute joint at D_i carries the distal
link D_i B_i (length l_2, absolute angle ``phi_i``), and the passive revolute
joint at B_i holds the platform, an equilateral triangle of circumradius l_3
centred at the task point P with orientation ``alpha``:
B_i = P + l_3 e(alpha + gamma_i), gamma_i = -pi/2 + 2 pi (i - 1)/3, so that at
alpha = 0 vertex B_i faces the middle of guide i.

Joints (q in this order): the actuators s1, theta1, s2, theta2, s3, theta3, then
the passive coordinates phi1, phi2, phi3 (absolute distal-link angles) and alpha
(the platform angle; the passive joints at D_i and B_i turn by the differences).
Task (x, y, alpha) through limb 1, P = D_1 + l_2 e(phi_1) - l_3 e(alpha + gamma_1);
loop closure: limbs 2 and 3, D_i + l_2 e(phi_i) - B_i = 0 (4 equations). Mobility
10 - 4 = 6 actuators for a task of dimension 3: degree of redundancy 3.

Dimensions (chosen: the thesis gives none): L = 4 m, l_1 = l_2 = 0.8 m,
l_3 = 0.5 m, so that with right-angled elbows the sliders start well inside
their guides and the default ``line`` and ``circle`` are tracked inside the
limits. Limits: sliders 0.2 <= s_i <= L - 0.2 m (the carriage stays on its
guide); 0 <= theta_i <= pi (the proximal link stays on the inner side of its
guide; the triangle is counter-clockwise, so the inside is to the left of u_i).

Inertia: sliders are carriages of mass m_s translating without rotating (their
inertia is immaterial); links are rods of mass per length mu with m l^2 / 12
about their centres (7.89)-(7.96); the platform a uniform equilateral plate of
mass m_p, inertia m_p l_3^2 / 4 (ERRATA: the plate formula). Gravity (0, -g):
the mechanism stands in a vertical plane, as the thesis's case study.
"""

from __future__ import annotations

import math

import numpy as np

from rrbench.errors import ConfigError
from rrbench.manipulator import MANIPULATORS
from rrbench.manipulators._platform import PlanarPlatform, base_triangle_symbolic, planar_unit
from rrbench.model import Body, Joint, ManipulatorSpec, Segment
from rrbench.params import GRAVITY, LENGTH, MASS, Interval, Param


@MANIPULATORS.register
class ThreePRRR(PlanarPlatform):
    """Planar 3-PRRR (triangle guides) parallel manipulator, six actuators, pose task."""

    name = "3-prrr"
    description = "planar 3-PRRR with triangle guides, thesis ch. 3 (pose task, redundancy 3)"
    parameters = {
        "L": Param(4.0, LENGTH),
        "l1": Param(0.8, LENGTH),
        "l2": Param(0.8, LENGTH),
        "l3": Param(0.5, LENGTH),
        "slider_margin": Param(0.2, Interval(float, 0.0, 1e3)),
        "slider_mass": Param(1.0, MASS),
        "mu": Param(1.0, MASS),
        "platform_mass": Param(2.0, MASS),
        "g": Param(9.81, GRAVITY),
    }

    def __init__(self, **params: object) -> None:
        super().__init__(**params)  # the domains: lengths and masses > 0
        p = self.params
        if not 0 <= p["slider_margin"] < p["L"] / 2:
            raise ConfigError(f"{self.name}[slider_margin]", "must be in [0, L/2)")

    # -- geometry --------------------------------------------------------------------
    def guide_vertices(self) -> np.ndarray:
        """V_1, V_2, V_3 [m], shape (3, 2), counter-clockwise: the base triangle."""
        return self.base_triangle()

    @staticmethod
    def guide_angles() -> tuple[float, float, float]:
        """Directions of u_1, u_2, u_3 [rad]: 0, 2 pi/3, 4 pi/3."""
        return (0.0, 2 * math.pi / 3, 4 * math.pi / 3)

    @staticmethod
    def vertex_angles() -> tuple[float, float, float]:
        """gamma_i of B_i = P + l_3 e(alpha + gamma_i) [rad]: -pi/2, pi/6, 5 pi/6."""
        return (-math.pi / 2, math.pi / 6, 5 * math.pi / 6)

    def masses(self) -> dict[str, float]:
        """Body masses [kg]."""
        p = self.params
        return {
            "slider": p["slider_mass"],
            "proximal": p["mu"] * p["l1"],
            "distal": p["mu"] * p["l2"],
            "platform": p["platform_mass"],
        }

    def describe(self) -> ManipulatorSpec:
        import sympy as sp

        p = self.params
        symbols = sp.symbols("s1 theta1 s2 theta2 s3 theta3 phi1 phi2 phi3 alpha")
        sliders, joint_angles = symbols[0:6:2], symbols[1:6:2]
        distal_angles, alpha = symbols[6:9], symbols[9]

        e = planar_unit
        vertices = base_triangle_symbolic(sp.Float(p["L"]))
        guide = [sp.pi * 2 * i / 3 for i in range(3)]  # angle(u_i)
        gamma = [-sp.pi / 2 + 2 * sp.pi * i / 3 for i in range(3)]
        carriages = [vertices[i] + sliders[i] * e(guide[i]) for i in range(3)]  # A_i
        proximal = [guide[i] + joint_angles[i] for i in range(3)]  # absolute angles
        elbows = [carriages[i] + p["l1"] * e(proximal[i]) for i in range(3)]  # D_i
        ends = [elbows[i] + p["l2"] * e(distal_angles[i]) for i in range(3)]  # B_i via limbs
        offsets = [p["l3"] * e(alpha + gamma[i]) for i in range(3)]
        centre = ends[0] - offsets[0]  # P through limb 1
        loop = [ends[i] - (centre + offsets[i]) for i in (1, 2)]
        platform = [centre + offsets[i] for i in range(3)]

        m = self.masses()
        l1, l2 = p["l1"], p["l2"]
        bodies: list[Body] = []
        segments: list[Segment] = []
        for i in range(3):
            bodies += [
                # a translating carriage: constant angle, no angular velocity
                Body(f"slider{i + 1}", m["slider"], tuple(carriages[i]), 0.0, sp.Integer(0)),
                Body(f"proximal{i + 1}", m["proximal"], tuple((carriages[i] + elbows[i]) / 2),
                     m["proximal"] * l1**2 / 12, proximal[i]),
                Body(f"distal{i + 1}", m["distal"], tuple((elbows[i] + ends[i]) / 2),
                     m["distal"] * l2**2 / 12, distal_angles[i]),
            ]  # fmt: skip
            segments += [
                Segment(f"proximal{i + 1}", tuple(carriages[i]), tuple(elbows[i])),
                Segment(f"distal{i + 1}", tuple(elbows[i]), tuple(ends[i])),
            ]
        margin = p["slider_margin"]
        joints: list[Joint] = []
        for i in range(3):
            joints += [
                Joint(f"s{i + 1}", "prismatic", True, margin, p["L"] - margin),
                Joint(f"theta{i + 1}", "revolute", True, 0.0, math.pi),
            ]
        joints += [Joint(f"phi{i + 1}", "revolute", False) for i in range(3)]
        return self.platform_spec(symbols, joints, bodies, segments, centre, platform, loop)

    # -- configurations ---------------------------------------------------------------
    def from_sliders(
        self, pose: np.ndarray, sliders: np.ndarray, elbows: np.ndarray = (1.0, 1.0, 1.0)
    ) -> np.ndarray:
        """Closed configuration(s) with platform pose (x, y, alpha) and slider strokes s_i.

        Limb i is a 2R chain from A_i to B_i: with d = |B_i - A_i|, the proximal link
        turns by gamma_i from B_i - A_i, cos gamma_i = (l_1^2 + d^2 - l_2^2) / (2 l_1 d),
        to the side of the elbow sign s_i = +-1 (+1: counter-clockwise); phi_i =
        angle(B_i - D_i). Batched over the broadcast of the leading shapes, shape
        (..., 10); NaN where a limb cannot reach. Limits are not checked.
        """
        p = self.params
        pose, sliders, elbows = (np.asarray(a, dtype=float) for a in (pose, sliders, elbows))
        shape = np.broadcast_shapes(pose.shape[:-1], sliders.shape[:-1], elbows.shape[:-1])
        pose = np.broadcast_to(pose, shape + (3,))
        sliders = np.broadcast_to(sliders, shape + (3,))
        elbows = np.broadcast_to(elbows, shape + (3,))
        out = np.empty(shape + (10,))
        l1, l2, l3 = p["l1"], p["l2"], p["l3"]
        for i, (vertex, guide, gamma) in enumerate(
            zip(self.guide_vertices(), self.guide_angles(), self.vertex_angles(), strict=True)
        ):
            ax = vertex[0] + sliders[..., i] * math.cos(guide)
            ay = vertex[1] + sliders[..., i] * math.sin(guide)
            bx = pose[..., 0] + l3 * np.cos(pose[..., 2] + gamma)
            by = pose[..., 1] + l3 * np.sin(pose[..., 2] + gamma)
            d = np.hypot(bx - ax, by - ay)
            with np.errstate(invalid="ignore"):
                turn = np.arccos((l1**2 + d**2 - l2**2) / (2 * l1 * d))
            absolute = np.arctan2(by - ay, bx - ax) + elbows[..., i] * turn
            dx, dy = ax + l1 * np.cos(absolute), ay + l1 * np.sin(absolute)
            out[..., 2 * i] = sliders[..., i]
            out[..., 2 * i + 1] = np.mod(absolute - guide, 2 * np.pi)
            out[..., 6 + i] = np.arctan2(by - dy, bx - dx)
        out[..., 9] = pose[..., 2]
        return out

    def right_angle_sliders(self, pose: np.ndarray) -> np.ndarray:
        """Slider strokes that make every limb's elbow angle A_i D_i B_i 90 deg, (..., 3).

        |B_i - A_i| = sqrt(l_1^2 + l_2^2) puts A_i at the distance
        t_i = sqrt(l_1^2 + l_2^2 - h_i^2) from the foot of the perpendicular from B_i
        to guide i (h_i the distance of B_i from the guide line), on the side of V_i;
        NaN where B_i is too far from the guide.
        """
        p = self.params
        pose = np.asarray(pose, dtype=float)
        out = []
        for vertex, guide, gamma in zip(
            self.guide_vertices(), self.guide_angles(), self.vertex_angles(), strict=True
        ):
            bx = pose[..., 0] + p["l3"] * np.cos(pose[..., 2] + gamma) - vertex[0]
            by = pose[..., 1] + p["l3"] * np.sin(pose[..., 2] + gamma) - vertex[1]
            along = bx * math.cos(guide) + by * math.sin(guide)
            height = -bx * math.sin(guide) + by * math.cos(guide)
            with np.errstate(invalid="ignore"):
                out.append(along - np.sqrt(p["l1"] ** 2 + p["l2"] ** 2 - height**2))
        return np.stack(out, axis=-1)

    def initial_configuration(self) -> np.ndarray:
        """Platform at the centroid + START_OFFSET, alpha = 0, right-angled elbows.

        Sliders from :meth:`right_angle_sliders`, elbows turned counter-clockwise
        from A_i B_i (s_i = +1), which keeps the proximal links inside the triangle.
        """
        pose = self.start_pose()
        sliders = self.right_angle_sliders(pose)
        if not np.all(np.isfinite(sliders)):
            raise ConfigError(
                f"{self.name}[l1]",
                "the limbs cannot reach the initial platform pose with right-angled elbows; "
                "lengthen l1, l2 or shorten L",
            )
        return self.from_sliders(pose, sliders, np.ones(3))
