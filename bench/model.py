"""Symbolic description of a manipulator, and everything derived from it.

A manipulator is written down once, as geometry and inertia, in a
:class:`ManipulatorSpec`; :func:`derive` turns it, with sympy, into the
expressions the benchmark needs. Nothing here is typed from a table of
derivatives: the Jacobians, the velocity- and acceleration-level bias terms, the
mass matrix, gravity and Coriolis terms are all computed by differentiation.

Notation (thesis ch. 5 and 7): ``q`` is the vector of all n joint variables
(active and passive together), ``x = f(q)`` the m task coordinates (5.21),
``g(q) = 0`` the k loop-closure equations (5.22).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from rrbench.codegen import FunctionDef

JointKind = Literal["revolute", "prismatic"]


@dataclass(frozen=True)
class Joint:
    """A joint variable: its name, kind, whether it is actuated, and its limits.

    Limits are in rad (revolute) or m (prismatic); ``-inf``/``inf`` for none.
    """

    name: str
    kind: JointKind
    active: bool
    lower: float = -math.inf
    upper: float = math.inf

    def __post_init__(self) -> None:
        if self.kind not in ("revolute", "prismatic"):
            raise ValueError(f"joint {self.name!r}: kind must be 'revolute' or 'prismatic'")
        if not self.lower < self.upper:
            raise ValueError(f"joint {self.name!r}: lower limit must be below the upper limit")


@dataclass(frozen=True)
class Body:
    """A rigid link: mass [kg], centre-of-mass position and rotational inertia.

    Planar bodies give ``com`` as two expressions in the joint symbols, their
    orientation ``angle`` [rad] and the scalar ``inertia`` about the z axis
    through the centre of mass [kg m^2]. Spatial bodies give ``com`` as three
    expressions, ``rotation`` (a 3x3 sympy Matrix, body to base) and ``inertia``
    as a 3x3 tensor in body axes.
    """

    name: str
    mass: float
    com: Sequence[Any]
    inertia: Any
    angle: Any = None
    rotation: Any = None


@dataclass(frozen=True)
class Segment:
    """A straight piece of a link, from ``start`` to ``end`` (2 or 3 expressions each) [m].

    Segments are the link geometry that drawings and obstacle avoidance use; a
    telescoping cylinder and its piston are two segments.
    """

    name: str
    start: Sequence[Any]
    end: Sequence[Any]


@dataclass(frozen=True)
class ManipulatorSpec:
    """The one description of a manipulator, from which everything is derived."""

    joints: Sequence[Joint]
    symbols: Sequence[Any]
    task_names: Sequence[str]
    task: Sequence[Any]
    loop_closure: Sequence[Any] = ()
    bodies: Sequence[Body] = ()
    gravity: Sequence[float] = (0.0, -9.81)
    segments: Sequence[Segment] = ()
    notes: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if len(self.joints) != len(self.symbols):
            raise ValueError("one sympy symbol per joint is required")
        names = [j.name for j in self.joints]
        if len(set(names)) != len(names):
            raise ValueError("joint names must be unique")
        n_active = sum(j.active for j in self.joints)
        if n_active != len(self.joints) - len(self.loop_closure):
            raise ValueError(
                f"{n_active} active joints for {len(self.joints)} joints and "
                f"{len(self.loop_closure)} loop-closure equations: the mobility "
                "n - k must equal the number of actuators"
            )
        for body in self.bodies:
            if len(body.com) != len(self.gravity):
                raise ValueError(f"body {body.name!r}: com dimension differs from gravity's")
        for seg in self.segments:
            if not len(seg.start) == len(seg.end) == len(self.gravity):
                raise ValueError(f"segment {seg.name!r}: point dimension differs from gravity's")


def _angular_jacobian(body: Body, q: Any) -> Any:
    """Rows of J_w with omega = J_w qdot [rad/s]: 1xn for a planar body, 3xn for a spatial one."""
    import sympy

    if body.rotation is None:
        return sympy.Matrix([[sympy.diff(body.angle, qi) for qi in q]])
    rot = sympy.Matrix(body.rotation)
    cols = []
    for qi in q:
        # skew(omega_i) = dR/dq_i R^T; read omega_i off the skew-symmetric matrix.
        s = rot.diff(qi) * rot.T
        cols.append(sympy.Matrix([s[2, 1], s[0, 2], s[1, 0]]))
    return sympy.Matrix.hstack(*cols)


def potential_expression(spec: ManipulatorSpec) -> Any:
    """U(q) = -sum_i m_i gvec . r_ci [J] (7.1), a sympy expression in ``spec.symbols``."""
    import sympy

    gvec = sympy.Matrix(list(spec.gravity))
    potential = sympy.Integer(0)
    for body in spec.bodies:
        potential += -body.mass * (gvec.T * sympy.Matrix(list(body.com)))[0, 0]
    return potential


def derive(spec: ManipulatorSpec) -> dict[str, FunctionDef]:
    """Every function the model layer evaluates numerically, derived with sympy.

    - ``task`` f(q) and ``task_jacobian`` f_q = df/dq (m x n);
    - ``loop_closure`` g(q) and ``loop_closure_jacobian`` g_q (k x n);
    - ``task_bias`` = (d f_q/dt) qd and ``loop_closure_bias`` = (d g_q/dt) qd, the
      acceleration-level terms: xdd = f_q qdd + task_bias;
    - ``potential_energy`` U = -sum m_i gvec . r_ci [J] (7.1) and ``gravity``
      G = dU/dq [N or N m];
    - ``mass_matrix`` M(q) = sum m_i Jv_i^T Jv_i + Jw_i^T I_i Jw_i, so that the
      kinetic energy is 1/2 qd^T M qd (7.66);
    - ``coriolis`` = C(q, qd) qd = Mdot qd - 1/2 d(qd^T M qd)/dq, the velocity
      product terms of Lagrange's equations (7.109)-(7.112);
    - ``body_com`` the centre of mass of every body, shape (n_bodies, dim) [m];
    - ``segment_points`` the end points of every segment, flattened to
      (2 n_segments, dim) [m], and ``segment_jacobians`` their Jacobians
      d p / dq, flattened to (2 n_segments dim, n).
    """
    import sympy

    q = list(spec.symbols)
    n = len(q)
    qd = list(sympy.symbols(f"_qd0:{n}"))
    qd_vec = sympy.Matrix(qd)
    args_q = [("q", q)]
    args_qqd = [("q", q), ("qd", qd)]

    task = sympy.Matrix(list(spec.task))
    task_jac = task.jacobian(q)
    loop = sympy.Matrix(list(spec.loop_closure)) if spec.loop_closure else sympy.zeros(0, 1)
    loop_jac = loop.jacobian(q) if spec.loop_closure else sympy.zeros(0, n)

    def bias(jac: Any) -> Any:
        if jac.shape[0] == 0:
            return sympy.zeros(0, 1)
        return (jac * qd_vec).jacobian(q) * qd_vec

    mass_matrix = sympy.zeros(n, n)
    potential = potential_expression(spec)
    for body in spec.bodies:
        com = sympy.Matrix(list(body.com))
        jv = com.jacobian(q)
        jw = _angular_jacobian(body, q)
        if body.rotation is None:
            inertia = sympy.Matrix([[body.inertia]])
        else:
            rot = sympy.Matrix(body.rotation)
            inertia = rot * sympy.Matrix(body.inertia) * rot.T
        mass_matrix += body.mass * (jv.T * jv) + jw.T * inertia * jw
    gravity = sympy.Matrix([sympy.diff(potential, qi) for qi in q])
    m_qd = mass_matrix * qd_vec
    two_t = (qd_vec.T * m_qd)[0, 0]
    coriolis = m_qd.jacobian(q) * qd_vec - sympy.Rational(1, 2) * sympy.Matrix(
        [sympy.diff(two_t, qi) for qi in q]
    )
    dim = len(spec.gravity)
    coms = sympy.Matrix([list(b.com) for b in spec.bodies]) if spec.bodies else sympy.zeros(0, dim)

    points = [list(p) for seg in spec.segments for p in (seg.start, seg.end)]
    seg_points = sympy.Matrix(points) if points else sympy.zeros(0, dim)
    seg_flat = sympy.Matrix([c for p in points for c in p]) if points else sympy.zeros(0, 1)
    seg_jac = seg_flat.jacobian(q) if points else sympy.zeros(0, n)

    return {
        "task": FunctionDef(args_q, task, doc="Task coordinates x = f(q)."),
        "task_jacobian": FunctionDef(args_q, task_jac, vector=False, doc="df/dq, (m, n)."),
        "task_bias": FunctionDef(args_qqd, bias(task_jac), doc="(d/dt df/dq) qd."),
        "loop_closure": FunctionDef(args_q, loop, doc="Loop-closure residual g(q)."),
        "loop_closure_jacobian": FunctionDef(
            args_q, loop_jac, vector=False, doc="dg/dq, shape (k, n)."
        ),
        "loop_closure_bias": FunctionDef(args_qqd, bias(loop_jac), doc="(d/dt dg/dq) qd."),
        "potential_energy": FunctionDef(args_q, potential, doc="Potential energy U(q) [J]."),
        "gravity": FunctionDef(args_q, gravity, doc="G(q) = dU/dq."),
        "mass_matrix": FunctionDef(args_q, mass_matrix, vector=False, doc="M(q), (n, n)."),
        "coriolis": FunctionDef(args_qqd, coriolis, doc="C(q, qd) qd."),
        "body_com": FunctionDef(args_q, coms, vector=False, doc="Body mass centres [m]."),
        "segment_points": FunctionDef(args_q, seg_points, vector=False, doc="Segment ends [m]."),
        "segment_jacobians": FunctionDef(
            args_q, seg_jac, vector=False, doc="d(segment ends)/dq, flattened."
        ),
    }
