"""The planar 3-RPRR parallel manipulator of thesis section 5.2 (Fig. 5.1, Appendix A).

Geometry: the base pivots O_1 = (0, 0), O_2 = (L, 0), O_3 = (L/2, sqrt(3) L/2)
form an equilateral triangle of side L. Leg i has an actuated revolute joint at
O_i (angle theta_i1), an actuated prismatic joint along that direction (stroke
l_i1), so that A_i = O_i + l_i1 e(theta_i1); a passive revolute joint at A_i
carries the link A_i B_i of fixed length l_i2 (absolute angle theta_i2, as in
Appendix A), and a passive revolute joint at B_i holds the moving platform, an
equilateral triangle B_1 B_2 B_3 of circumradius l_i3 = |B_i P| centred at the
task point P = (x, y), with orientation alpha. Reading (5.12)-(5.14),

    B_1 = P - l_13 e(alpha + beta),                                    (5.12)
    B_2 = P + l_23 (cos(beta - alpha), -sin(beta - alpha)),            (5.13)
    B_3 = P + l_33 e(alpha + 3 beta),                                  (5.14)

and |B_i - A_i| = l_i2; the vertex directions alpha + beta + pi, alpha - beta and
alpha + 3 beta are 120 deg apart only for beta = pi/6, the value used here (the
thesis does not print it). At alpha = 0 each B_i faces its base pivot O_i.

Joints (q in this order): the actuators of the thesis's q vector (5.15),
l11, theta11, l21, theta21, l31, theta31, then the passive coordinates theta12,
theta22, theta32 (absolute link angles) and alpha (the platform angle; the
passive revolute joints at A_i and B_i turn by the differences of these
angles). Task (x, y, alpha) through leg 1:
P = A_1 + l_12 e(theta_12) + l_13 e(alpha + beta); loop closure: legs 2 and 3,
A_i + l_i2 e(theta_i2) - B_i = 0 (4 equations). Mobility 10 - 4 = 6 actuators
for a task of dimension 3: degree of redundancy 3.

Singularities (5.15): differentiating the leg constraints (5.12)-(5.14),
F_i(p, q_a) = (|B_i(p) - O_i - l_i1 e(theta_i1)|^2 - l_i2^2) / 2 = 0, gives
A pdot + B q_a dot = 0 with A = dF/dp (3 x 3) and B = dF/dq_a (3 x 6), derived
here with sympy (the half makes them the a_ij, b_ij of Appendix A). det A = 0 is
the second-type (direct-kinematic) singularity [9]: the three lines A_i B_i
meet in one point or are parallel. :meth:`singularity_matrices` and the
criterion ``det_A`` expose them to singularity-avoidance methods.

Dimensions (the thesis gives none; chosen so that a platform workspace of about
1 m around the base centre is reachable with well-conditioned legs):
L = 4 m, l_i2 = 0.8 m, l_i3 = 0.5 m, strokes 0.8 <= l_i1 <= 2.8 m, revolute
joints unlimited. Each prismatic actuator is a cylinder of length 2.0 m pivoted
at O_i and a piston of length 0.8 m ending at A_i (so the piston stays inside
the cylinder over the stroke), as the thesis models its actuators (7.9)-(7.14).

Inertia: rods of mass per length mu (cylinder, piston, link A_i B_i) with
m l^2 / 12 about their centres (7.89)-(7.96); the platform a uniform equilateral
plate of mass m_p, inertia m_p (sqrt(3) l_3)^2 / 12 = m_p l_3^2 / 4 (ERRATA:
the plate formula, not (7.97)-(7.100)). Gravity (0, -g): the mechanism stands in
a vertical plane, as the thesis's case study; g = 0 gives a horizontal one.
"""

from __future__ import annotations

import inspect
import math
from functools import cached_property
from types import ModuleType
from typing import Any

import numpy as np

from rrbench.errors import ConfigError
from rrbench.manipulator import MANIPULATORS
from rrbench.manipulators._platform import PlanarPlatform, base_triangle_symbolic, planar_unit
from rrbench.model import Body, Joint, ManipulatorSpec, Segment
from rrbench.params import GRAVITY, LENGTH, MASS, Param

#: The platform vertex angle beta of (5.12)-(5.14) [rad].
BETA = math.pi / 6


@MANIPULATORS.register
class ThreeRPRR(PlanarPlatform):
    """Planar 3-RPRR parallel manipulator, six actuators, platform pose task (x, y, alpha)."""

    name = "3-rprr"
    description = "planar 3-RPRR parallel manipulator of thesis 5.2 (pose task, redundancy 3)"
    parameters = {
        "L": Param(4.0, LENGTH),
        "l2": Param(0.8, LENGTH),
        "l3": Param(0.5, LENGTH),
        "stroke_min": Param(0.8, LENGTH),
        "stroke_max": Param(2.8, LENGTH),
        "cylinder_length": Param(2.0, LENGTH),
        "piston_length": Param(0.8, LENGTH),
        "mu": Param(1.0, MASS),
        "platform_mass": Param(2.0, MASS),
        "g": Param(9.81, GRAVITY),
    }
    ordered = (("stroke_min", "stroke_max"),)
    criteria = ("det_A",)

    def __init__(self, **params: object) -> None:
        super().__init__(**params)  # the domains (lengths, masses > 0) and stroke_min < max
        p = self.params
        if not (
            p["piston_length"] <= p["stroke_min"]
            and p["stroke_max"] <= p["piston_length"] + p["cylinder_length"]
        ):
            raise ConfigError(
                f"{self.name}[piston_length]",
                "the piston must stay inside the cylinder: piston_length <= stroke_min and "
                "stroke_max <= piston_length + cylinder_length",
            )

    # -- geometry --------------------------------------------------------------------
    def base_pivots(self) -> np.ndarray:
        """O_1, O_2, O_3 [m], shape (3, 2): the base triangle."""
        return self.base_triangle()

    def platform_vertex_offsets(self, alpha: Any, trig: Any = np) -> list[tuple[Any, Any]]:
        """B_i - P of (5.12)-(5.14) for platform angle ``alpha`` (numpy or sympy ``trig``)."""
        r = self.params["l3"]
        cos, sin = trig.cos, trig.sin
        return [
            (-r * cos(alpha + BETA), -r * sin(alpha + BETA)),  # (5.12)
            (r * cos(BETA - alpha), -r * sin(BETA - alpha)),  # (5.13)
            (r * cos(alpha + 3 * BETA), r * sin(alpha + 3 * BETA)),  # (5.14)
        ]

    def leg_constraints_symbolic(self) -> tuple[Any, Any, Any]:
        """Sympy (p, q_a, F) with F_i = (|B_i - O_i - l_i1 e(theta_i1)|^2 - l_i2^2) / 2.

        The leg constraints (5.12)-(5.14), each halved.
        """
        import sympy as sp

        x, y, alpha = sp.symbols("x y alpha")
        qa = sp.symbols("l11 theta11 l21 theta21 l31 theta31")
        side, l2 = sp.Float(self.params["L"]), sp.Float(self.params["l2"])
        pivots = [(0, 0), (side, 0), (side / 2, sp.sqrt(3) / 2 * side)]
        constraints = []
        for i, (bx, by) in enumerate(self.platform_vertex_offsets(alpha, sp)):
            stroke, angle = qa[2 * i], qa[2 * i + 1]
            dx = x + bx - pivots[i][0] - stroke * sp.cos(angle)
            dy = y + by - pivots[i][1] - stroke * sp.sin(angle)
            constraints.append((dx**2 + dy**2 - l2**2) / 2)
        return sp.Matrix([x, y, alpha]), sp.Matrix(qa), sp.Matrix(constraints)

    def masses(self) -> dict[str, float]:
        """Body masses [kg]: rods mu * length, the platform plate m_p."""
        p = self.params
        return {
            "cylinder": p["mu"] * p["cylinder_length"],
            "piston": p["mu"] * p["piston_length"],
            "link": p["mu"] * p["l2"],
            "platform": p["platform_mass"],
        }

    def describe(self) -> ManipulatorSpec:
        import sympy as sp

        p = self.params
        names = "l11 theta11 l21 theta21 l31 theta31 theta12 theta22 theta32 alpha"
        symbols = sp.symbols(names)
        strokes, angles = symbols[0:6:2], symbols[1:6:2]
        link_angles, alpha = symbols[6:9], symbols[9]

        e = planar_unit
        pivots = base_triangle_symbolic(sp.Float(p["L"]))
        elbows = [pivots[i] + strokes[i] * e(angles[i]) for i in range(3)]  # A_i
        ends = [elbows[i] + p["l2"] * e(link_angles[i]) for i in range(3)]  # B_i through the legs
        offsets = [sp.Matrix(o) for o in self.platform_vertex_offsets(alpha, sp)]
        centre = ends[0] - offsets[0]  # P through leg 1, (5.12)
        loop = [ends[i] - (centre + offsets[i]) for i in (1, 2)]  # (5.13), (5.14)
        vertices = [centre + offsets[i] for i in range(3)]

        m = self.masses()
        lc, lp, l2 = p["cylinder_length"], p["piston_length"], p["l2"]
        bodies: list[Body] = []
        segments: list[Segment] = []
        for i in range(3):
            axis = e(angles[i])
            bodies += [
                Body(f"cylinder{i + 1}", m["cylinder"], tuple(pivots[i] + lc / 2 * axis),
                     m["cylinder"] * lc**2 / 12, angle=angles[i]),
                Body(f"piston{i + 1}", m["piston"], tuple(elbows[i] - lp / 2 * axis),
                     m["piston"] * lp**2 / 12, angle=angles[i]),
                Body(f"link{i + 1}", m["link"], tuple((elbows[i] + ends[i]) / 2),
                     m["link"] * l2**2 / 12, angle=link_angles[i]),
            ]  # fmt: skip
            segments += [
                Segment(f"cylinder{i + 1}", tuple(pivots[i]), tuple(pivots[i] + lc * axis)),
                Segment(f"piston{i + 1}", tuple(elbows[i] - lp * axis), tuple(elbows[i])),
                Segment(f"link{i + 1}", tuple(elbows[i]), tuple(ends[i])),
            ]
        joints: list[Joint] = []
        for i in range(3):
            joints += [
                Joint(f"l{i + 1}1", "prismatic", True, p["stroke_min"], p["stroke_max"]),
                Joint(f"theta{i + 1}1", "revolute", True),
            ]
        joints += [Joint(f"theta{i + 1}2", "revolute", False) for i in range(3)]
        return self.platform_spec(symbols, joints, bodies, segments, centre, vertices, loop)

    # -- the A and B matrices of (5.15) -----------------------------------------------
    @cached_property
    def _singularity_module(self) -> ModuleType:
        import rrbench.codegen
        from rrbench.codegen import FunctionDef, load_or_build, source_key

        def build() -> dict[str, FunctionDef]:
            p, qa, f = self.leg_constraints_symbolic()
            args = [("p", list(p)), ("qa", list(qa))]
            return {
                "leg_constraints": FunctionDef(args, f, doc="F(p, q_a) of (5.12)-(5.14) [m^2]."),
                "matrix_a": FunctionDef(args, f.jacobian(p), vector=False, doc="A = dF/dp."),
                "matrix_b": FunctionDef(args, f.jacobian(qa), vector=False, doc="B = dF/dq_a."),
            }

        key = source_key(
            type(self).__module__,
            repr(sorted(self.params.items())),
            inspect.getsource(inspect.getmodule(type(self))),
            inspect.getsource(rrbench.codegen),
        )
        return load_or_build(
            key,
            f"{self.name}-singularity",
            build,
            required=("leg_constraints", "matrix_a", "matrix_b"),
        )

    def _pose_and_actuators(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q = np.asarray(q, dtype=float)
        return self.task(q), q[..., self.active]

    def leg_constraints(self, q: np.ndarray) -> np.ndarray:
        """F_i(p, q_a) of (5.12)-(5.14) at p = (x, y, alpha)(q) [m^2], shape (..., 3).

        Zero on every closed configuration: (5.12)-(5.14) are the loop closure in
        the thesis's task-and-actuator coordinates.
        """
        return self._singularity_module.leg_constraints(*self._pose_and_actuators(q))

    def singularity_matrices(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A (..., 3, 3) and B (..., 3, 6) of A pdot + B q_a dot = 0 (5.15).

        Columns of A: x, y [m], alpha [m^2]; of B: strokes [m], angles [m^2].

        A = dF/dp and B = dF/dq_a of the leg constraints, evaluated at the task
        point p(q) and the actuator coordinates of q (p columns x, y, alpha; q_a
        columns l11, theta11, l21, theta21, l31, theta31).
        """
        pose, actuators = self._pose_and_actuators(q)
        module = self._singularity_module
        return module.matrix_a(pose, actuators), module.matrix_b(pose, actuators)

    def criterion(self, name: str, q: np.ndarray) -> np.ndarray:
        """``det_A``: det A of (5.15) [m^4]; it vanishes at second-type singularities."""
        if name == "det_A":
            return np.linalg.det(self.singularity_matrices(q)[0])
        return super().criterion(name, q)

    # -- configurations ---------------------------------------------------------------
    def from_chart(self, pose: np.ndarray, link_angles: np.ndarray) -> np.ndarray:
        """The closed configuration(s) with platform pose (x, y, alpha) and link angles.

        Given the pose, every leg is fixed by its link angle theta_i2:
        B_i from (5.12)-(5.14), A_i = B_i - l_i2 e(theta_i2), l_i1 = |A_i - O_i| and
        theta_i1 = angle(A_i - O_i). Every closed configuration over a pose (with
        l_i1 > 0) has exactly one such triple, so the link angles chart the whole
        self-motion manifold, a 3-torus. Batched over the broadcast of the leading
        shapes; returns shape (..., 10). Stroke limits are not enforced here.

        (Not declared as the model's ``chart_names``: the global position-level
        reference grids a chart with 256 points per axis, 256^3 configurations a
        step for this 3-torus, which is too slow for the force-norm objective.)
        """
        pose = np.asarray(pose, dtype=float)
        link_angles = np.asarray(link_angles, dtype=float)
        shape = np.broadcast_shapes(pose.shape[:-1], link_angles.shape[:-1])
        pose = np.broadcast_to(pose, shape + (3,))
        link_angles = np.broadcast_to(link_angles, shape + (3,))
        alpha = pose[..., 2]
        out = np.empty(shape + (10,))
        l2 = self.params["l2"]
        offsets = self.platform_vertex_offsets(alpha)
        for i, ((bx, by), pivot) in enumerate(zip(offsets, self.base_pivots(), strict=True)):
            ax = pose[..., 0] + bx - l2 * np.cos(link_angles[..., i]) - pivot[0]
            ay = pose[..., 1] + by - l2 * np.sin(link_angles[..., i]) - pivot[1]
            out[..., 2 * i] = np.hypot(ax, ay)
            out[..., 2 * i + 1] = np.arctan2(ay, ax)
            out[..., 6 + i] = np.angle(np.exp(1j * link_angles[..., i]))
        out[..., 9] = alpha
        return out

    def tangential_link_angles(self, pose: np.ndarray) -> np.ndarray:
        """Link angles with every link A_i B_i perpendicular to B_i - P, shape (..., 3).

        theta_i2 = angle(B_i - P) + pi/2: the three lines A_i B_i are tangent to the
        platform's circumcircle, as far from meeting in one point as they can be,
        so |det A| is near its largest (A = [u_i, (B_i - P) x u_i] row-wise, l_i2 u_i
        = B_i - A_i, at a configuration rotating the platform about P).
        """
        pose = np.asarray(pose, dtype=float)
        offsets = self.platform_vertex_offsets(pose[..., 2])
        return np.stack([np.arctan2(by, bx) + np.pi / 2 for bx, by in offsets], axis=-1)

    def initial_configuration(self) -> np.ndarray:
        """Platform at the base centroid + START_OFFSET, alpha = 0, tangential links.

        With the default dimensions the strokes are 1.54-2.49 m (limits 0.8-2.8 m)
        and det A = 0.665 m^4, far from the singularity det A = 0. The tangential
        links keep every point of the default ``line`` and ``circle`` reachable
        with strokes in 1.25-2.69 m and the same det A.
        """
        pose = self.start_pose()
        return self.from_chart(pose, self.tangential_link_angles(pose))
