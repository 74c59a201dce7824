"""What the planar 3-limb parallel manipulators (``3-prrr``, ``3-rprr``) share.

Both stand an equilateral base triangle of side L, vertices (0, 0), (L, 0),
(L/2, sqrt(3) L/2) counter-clockwise, in a vertical plane (gravity (0, -g)); three
limbs from its vertices carry a platform, a uniform equilateral plate of mass m_p and
circumradius l_3 (inertia m_p l_3^2 / 4 about its centre, ERRATA: the plate
formula), whose centre P and angle alpha are the task (x, y, alpha). The task is
reached through limb 1 and the loop closure is limbs 2 and 3 meeting their platform
vertices (4 equations). :class:`PlanarPlatform` holds these parts; each model
declares its limbs. (A module whose name starts with ``_`` is not a plugin:
discovery skips it.)
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from rrbench.manipulator import Manipulator
from rrbench.model import Body, Joint, ManipulatorSpec, Segment


class PlanarPlatform(Manipulator):
    """Base of the planar 3-limb platforms: the base triangle, the platform, the task."""

    #: Units of the task (x, y, alpha): platform centre [m] and orientation [rad].
    task_units = ("m", "m", "rad")

    #: Offset of the initial platform centre from the base triangle's centroid [m]: the
    #: default line (dx, dy) = (-1, -0.5) then runs symmetrically through the centroid.
    START_OFFSET = (0.5, 0.25)

    def base_triangle(self) -> np.ndarray:
        """The base triangle's vertices [m], shape (3, 2), counter-clockwise."""
        side = self.params["L"]
        return np.array([[0.0, 0.0], [side, 0.0], [side / 2, math.sqrt(3.0) / 2 * side]])

    def start_pose(self) -> np.ndarray:
        """The initial platform pose (x, y, alpha): the centroid + START_OFFSET, alpha = 0."""
        centroid = self.base_triangle().mean(axis=0)
        return np.array([*(centroid + np.array(self.START_OFFSET)), 0.0])

    def platform_spec(
        self,
        symbols: tuple[Any, ...],
        joints: list[Joint],
        bodies: list[Body],
        segments: list[Segment],
        centre: Any,
        vertices: list[Any],
        loop: list[Any],
    ) -> ManipulatorSpec:
        """The spec of the limbs' ``joints``, ``bodies`` and ``segments`` with the platform.

        Adds the platform angle ``alpha`` (the last of ``symbols``) as the last joint,
        the plate at ``centre`` (sympy 2-vector) as the last body, its edges between
        ``vertices`` (B_1, B_2, B_3) as the last segments; the task is (x, y, alpha) of
        the centre, the loop closure the two 2-vectors of ``loop`` (limbs 2 and 3).
        """
        p = self.params
        alpha = symbols[-1]
        mass = p["platform_mass"]
        plate = Body("platform", mass, tuple(centre), mass * p["l3"] ** 2 / 4, alpha)
        edges = [
            Segment(f"platform{i + 1}{j + 1}", tuple(vertices[i]), tuple(vertices[j]))
            for i, j in ((0, 1), (1, 2), (2, 0))
        ]
        return ManipulatorSpec(
            joints=(*joints, Joint("alpha", "revolute", False)),
            symbols=symbols,
            task_names=("x", "y", "alpha"),
            task=(centre[0], centre[1], alpha),
            loop_closure=tuple(loop[0]) + tuple(loop[1]),
            bodies=(*bodies, plate),
            gravity=(0.0, -p["g"]),
            segments=(*segments, *edges),
        )


def planar_unit(angle: Any) -> Any:
    """e(angle) = (cos angle, sin angle) as a sympy column vector."""
    import sympy as sp

    return sp.Matrix([sp.cos(angle), sp.sin(angle)])


def base_triangle_symbolic(side: Any) -> list[Any]:
    """The base triangle's vertices as sympy column vectors for the side ``side``."""
    import sympy as sp

    return [sp.Matrix([0, 0]), sp.Matrix([side, 0]), sp.Matrix([side / 2, sp.sqrt(3) / 2 * side])]
