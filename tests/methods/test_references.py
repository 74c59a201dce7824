"""Exact references: reference-global, qp-velocity, lp-acceleration (and qp-acceleration).

Each test is one that a wrong reference would fail: a global optimum some
multistart beats, a QP answer off the KKT point or outside its bounds, an LP
answer off its vertex, or a tie-break that is not the one documented.
"""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

from rrbench.errors import ConfigError
from rrbench.manipulator import Manipulator
from rrbench.method import METHODS
from rrbench.methods._convex import BoxQP, active_set_polish
from rrbench.methods._position import local_solves, random_feasible_starts
from rrbench.methods.reference_global import ReferenceGlobal
from rrbench.model import Body, Joint, ManipulatorSpec
from rrbench.objectives import OBJECTIVES
from rrbench.problem import State, build_step
from rrbench.trajectory import TaskSample

TIP = np.array([4.5775, 6.4999])  # the published initial tip point [m]
DT = 0.025


def _step(model, level, objective, q, qd, target=None, rate=None, accel=None, u0=None):
    m = model.task_dim
    zeros = np.zeros(m)
    return build_step(
        model,
        level,
        OBJECTIVES.create(objective),
        TaskSample(
            0,
            0.0,
            DT,
            model.task(q) if target is None else np.asarray(target, float),
            zeros if rate is None else np.asarray(rate, float),
            zeros if accel is None else np.asarray(accel, float),
        ),
        State(np.asarray(q, float), np.asarray(qd, float)),
        np.asarray(q if u0 is None else u0, float),
    )


def _setup(spec, model, level, objective, seed=0):
    method = METHODS.create(spec)
    method.prepare(model, seed)
    return method


def _kkt(hessian, linear, a, b):
    """Direct solve of min 1/2 u^T H u + c^T u s.t. A u = b (no bounds)."""
    n, k = len(hessian), len(b)
    kkt = np.block([[hessian, a.T], [a, np.zeros((k, k))]])
    return np.linalg.solve(kkt, np.concatenate([-linear, b]))[:n]


def _assert_least_m_norm_inside(out, problem):
    """``out`` converged to the direct solve of min 1/2 u^T M u s.t. A u = b, which lies
    strictly inside the step's bounds (so no bound is active at the optimum)."""
    assert out.converged, out.message
    mass = problem.model.mass_matrix(problem.q)
    direct = _kkt(mass, np.zeros(problem.n), problem.A, problem.b)
    assert np.all(direct > problem.lower) and np.all(direct < problem.upper)
    np.testing.assert_allclose(out.solution, direct, rtol=1e-9, atol=1e-12)


@pytest.fixture(scope="module")
def moving(thesis, thesis_regular):
    """A regular closed configuration and joint rates on its manifold (qd != 0)."""
    q = thesis_regular
    qd = thesis.velocity_map(q) @ np.array([0.4, -0.3, 0.25, 0.2])
    return q, qd


# -- reference-global ---------------------------------------------------------------------


def test_reference_global_declares_position_references():
    assert ReferenceGlobal.references == {"position": ("potential", "joint-limit", "force-norm")}
    assert METHODS.get("reference-global") is ReferenceGlobal


def test_reference_global_beats_a_200_start_multistart(thesis):
    q0 = thesis.initial_configuration()
    problem = _step(thesis, "position", "potential", q0, np.zeros(8), target=TIP)
    ref = _setup("reference-global", thesis, "position", "potential")
    out = ref.step(problem)
    assert out.converged, out.message
    value = float(thesis.potential_energy(out.solution))
    np.testing.assert_allclose(thesis.task(out.solution), TIP, atol=1e-9)
    np.testing.assert_allclose(thesis.loop_closure(out.solution), 0.0, atol=1e-9)
    assert np.all(out.solution >= thesis.lower) and np.all(out.solution <= thesis.upper)

    starts = random_feasible_starts(thesis, TIP, 200, np.random.default_rng(7), q0)
    assert len(starts) == 200
    _, values = local_solves(problem, starts, ftol=1e-12, maxiter=500, constraint_tol=1e-9)
    finite = values[np.isfinite(values)]
    assert len(finite) >= 150
    # several local minima, and the reference is no worse than the best of them
    assert len(np.unique(np.round(finite, 3))) >= 3
    assert value <= float(np.min(finite)) + 1e-9 * abs(value)
    # at the global optimum a prismatic joint sits ON its limit, where the grid is masked
    strokes = out.solution[1:4]
    on_limit = np.isclose(strokes, thesis.lower[1:4], atol=1e-9) | np.isclose(
        strokes, thesis.upper[1:4], atol=1e-9
    )
    assert on_limit.any()
    # its resolution is stated and honoured
    res = ref.last_resolution
    assert res.value == pytest.approx(value, rel=1e-14)
    assert res.feasible_cells > 1000
    assert 0.0 <= res.best_cell_value - value <= res.variation_bound
    assert "spacing" in out.message and "variation bound" in out.message


@pytest.mark.parametrize("objective", ["potential", "joint-limit", "force-norm"])
@pytest.mark.parametrize("grid", [24, 64])
def test_coarse_grids_honour_their_bound_and_agree(thesis, objective, grid):
    """The bound holds at coarse grids too, and polishing lands on the fine grid's optimum."""
    from rrbench.trajectory import TRAJECTORIES

    traj = TRAJECTORIES.create("thesis-trajectory-1").generate(None)
    fine = _setup("reference-global[grid=160]", thesis, "position", objective)
    coarse = _setup(f"reference-global[grid={grid}]", thesis, "position", objective)
    for k in (0, 200, 399):
        q = thesis.initial_configuration()
        problem = _step(thesis, "position", objective, q, np.zeros(8), target=traj.x[k])
        assert fine.step(problem).converged
        out = coarse.step(problem)
        assert out.converged, out.message
        res = coarse.last_resolution
        assert 0.0 <= res.best_cell_value - res.value <= res.variation_bound
        assert res.value == pytest.approx(fine.last_resolution.value, rel=1e-7)


class TelescopingArm(Manipulator):
    """Planar R-P-R arm with a chartless self-motion: tip d2 e(q1) + l3 e(q1 + q3)."""

    name = "test-telescoping-arm"

    def describe(self) -> ManipulatorSpec:
        q1, d2, q3 = sp.symbols("q1 d2 q3")

        def e(angle):
            return sp.Matrix([sp.cos(angle), sp.sin(angle)])

        return ManipulatorSpec(
            joints=(
                Joint("q1", "revolute", True),
                Joint("d2", "prismatic", True, 0.5, 2.5),
                Joint("q3", "revolute", True, -2.5, 2.5),
            ),
            symbols=(q1, d2, q3),
            task_names=("x", "y"),
            task=tuple(d2 * e(q1) + 0.6 * e(q1 + q3)),
            bodies=(
                Body("link2", 1.0, tuple(d2 / 2 * e(q1)), 0.1, angle=q1),
                Body("link3", 0.5, tuple(d2 * e(q1) + 0.3 * e(q1 + q3)), 0.02, angle=q1 + q3),
            ),
            gravity=(0.0, -9.81),
        )

    def initial_configuration(self) -> np.ndarray:
        return np.array([0.4, 1.2, 1.3])


def test_reference_global_falls_back_to_multistart_without_a_chart():
    arm = TelescopingArm()
    q0 = arm.initial_configuration()
    target = arm.task(q0) + np.array([0.1, 0.05])
    problem = _step(arm, "position", "potential", q0, np.zeros(3), target=target)
    out = _setup("reference-global[fallback_starts=12]", arm, "position", "potential").step(problem)
    assert out.converged, out.message
    assert "uncertified" in out.message
    np.testing.assert_allclose(arm.task(out.solution), target, atol=1e-8)
    assert np.all(out.solution >= arm.lower) and np.all(out.solution <= arm.upper)
    # no independent multistart (other seed, more starts) does better
    starts = random_feasible_starts(arm, target, 40, np.random.default_rng(99), q0)
    _, values = local_solves(problem, starts, ftol=1e-12, maxiter=500, constraint_tol=1e-9)
    value = float(arm.potential_energy(out.solution))
    assert value <= np.min(values) + 1e-9 * max(1.0, abs(value))


# -- qp-velocity --------------------------------------------------------------------------


def test_qp_velocity_matches_the_kkt_solve_when_no_bound_is_active(thesis, moving):
    q, _ = moving
    rate = np.array([0.3, -0.2])
    problem = _step(thesis, "velocity", "kinetic", q, np.zeros(8), rate=rate)
    out = _setup("qp-velocity", thesis, "velocity", "kinetic").step(problem)
    _assert_least_m_norm_inside(out, problem)
    assert "KKT-certified" in out.message and "no bound active" in out.message


def test_qp_velocity_respects_an_active_bound(thesis, moving):
    q, _ = moving
    rate = np.array([0.3, -0.2])
    free = _step(thesis, "velocity", "kinetic", q, np.zeros(8), rate=rate)
    mass = thesis.mass_matrix(q)
    direct = _kkt(mass, np.zeros(8), free.A, free.b)
    # tighten one stroke's rate bound to half of what the unbounded optimum wants
    joint = int(np.argmax(np.abs(direct[1:4]))) + 1
    problem = _step(thesis, "velocity", "kinetic", q, np.zeros(8), rate=rate)
    if direct[joint] > 0:
        problem.upper[joint] = 0.5 * direct[joint]
    else:
        problem.lower[joint] = 0.5 * direct[joint]
    out = _setup("qp-velocity", thesis, "velocity", "kinetic").step(problem)
    assert out.converged, out.message
    u = out.solution
    assert np.all(u >= problem.lower - 1e-12) and np.all(u <= problem.upper + 1e-12)
    assert u[joint] == pytest.approx(0.5 * direct[joint], rel=1e-12)
    np.testing.assert_allclose(problem.A @ u, problem.b, atol=1e-12)
    # optimal: with M u + A^T nu + mu e = 0, the bound's multiplier mu has the sign of a
    # binding bound (upper: mu >= 0, lower: mu <= 0), i.e. the sign of the unbounded rate
    e = np.zeros(8)
    e[joint] = 1.0
    a_act = np.vstack([problem.A, e])
    mult = np.linalg.lstsq(a_act.T, -mass @ u, rcond=None)[0]
    np.testing.assert_allclose(a_act.T @ mult, -mass @ u, atol=1e-9)
    assert mult[-1] * np.sign(direct[joint]) > 0
    # and no other method does better: SLSQP from the reference's own point and from zero
    for start in (np.zeros(8), direct):
        problem.u0 = start
        other = METHODS.create("slsqp[ftol=1e-14,scale_objective=false]").step(problem)
        if other.converged:
            assert thesis.kinetic_energy(q, other.solution) >= (thesis.kinetic_energy(q, u) - 1e-10)
    assert thesis.kinetic_energy(q, u) > thesis.kinetic_energy(q, direct)


def test_qp_velocity_is_dpp_and_reports_infeasible_steps(thesis, moving):
    q, _ = moving
    problem = _step(thesis, "velocity", "kinetic", q, np.zeros(8), rate=np.array([0.3, -0.2]))
    qp = BoxQP(8, 6, quadratic=True, linear=False)
    assert qp.problem(problem.lower, problem.upper).is_dpp()
    problem.lower[:] = 0.0
    problem.upper[:] = 0.0  # every joint at rest cannot give a nonzero tip rate
    out = _setup("qp-velocity", thesis, "velocity", "kinetic").step(problem)
    assert not out.converged
    assert "infeasible" in out.message


def test_active_set_polish_certifies_only_kkt_points(rng):
    hessian = np.diag([1.0, 2.0, 3.0])
    linear = np.array([-1.0, -1.0, 1.0])
    a, b = np.array([[1.0, 1.0, 1.0]]), np.array([1.0])
    lower = np.array([0.0, 0.0, 0.0])
    upper = np.array([np.inf, 0.2, np.inf])
    # the exact optimum: u2 at its upper bound 0.2, u3 at its lower bound 0, u1 = 0.8
    rough = np.array([0.8 + 1e-8, 0.2 - 1e-8, 1e-8])
    out = active_set_polish(hessian, linear, a, b, lower, upper, rough)
    assert out.certified
    np.testing.assert_allclose(out.u, [0.8, 0.2, 0.0], atol=1e-15)
    assert out.active == ((1, "upper"), (2, "lower"))
    # by hand: H u + c + nu a + mu_2 e_2 - mu_3 e_3 = 0 gives nu = 0.2, mu_2 = 0.4, mu_3 = 1.2
    np.testing.assert_allclose(out.multipliers, [0.4, 1.2], atol=1e-14)
    # from a point with a wrong active set the exchanges still reach the optimum
    out = active_set_polish(hessian, linear, a, b, lower, upper, np.zeros(3) + 1 / 3)
    assert out.certified
    np.testing.assert_allclose(out.u, [0.8, 0.2, 0.0], atol=1e-15)
    # an LP point off a vertex (singular KKT matrix) is returned unchanged, uncertified
    flat = active_set_polish(np.zeros((3, 3)), linear, a, b, lower, upper, np.full(3, 1 / 3))
    assert not flat.certified
    np.testing.assert_array_equal(flat.u, np.full(3, 1 / 3))


# -- lp-acceleration ----------------------------------------------------------------------


def test_lp_acceleration_sits_on_a_vertex_and_matches_highs(thesis, moving):
    from scipy.optimize import linprog

    q, qd = moving
    problem = _step(thesis, "acceleration", "power", q, qd, accel=np.array([0.5, -0.4]))
    out = _setup("lp-acceleration", thesis, "acceleration", "power").step(problem)
    assert out.converged, out.message
    u = out.solution
    np.testing.assert_allclose(problem.A @ u, problem.b, atol=1e-9 * np.max(np.abs(u)))
    assert np.all(u >= problem.lower - 1e-9) and np.all(u <= problem.upper + 1e-9)
    prismatic = [1, 2, 3]
    scale = 1.0 + np.abs(np.concatenate([problem.lower[prismatic], problem.upper[prismatic]]))
    gaps = np.minimum(
        u[prismatic] - problem.lower[prismatic], problem.upper[prismatic] - u[prismatic]
    )
    assert np.sum(gaps <= 1e-10 * scale[:3]) >= 2  # at least two on their bounds
    c = problem.cost_gradient(u)
    bounds = [
        (lo if np.isfinite(lo) else None, hi if np.isfinite(hi) else None)
        for lo, hi in zip(problem.lower, problem.upper, strict=True)
    ]
    highs = linprog(c, A_eq=problem.A, b_eq=problem.b, bounds=bounds, method="highs")
    assert highs.status == 0
    power = float(problem.cost(u))
    power_highs = float(problem.cost(highs.x))
    assert power == pytest.approx(power_highs, rel=1e-8, abs=1e-8)
    assert np.max(np.abs(u)) > 100.0  # bang-bang: accelerations of the bounds' size


def test_lp_acceleration_at_rest_returns_the_least_kinetic_norm_acceleration(thesis, moving):
    q, _ = moving
    problem = _step(thesis, "acceleration", "power", q, np.zeros(8), accel=np.array([0.5, -0.4]))
    np.testing.assert_array_equal(problem.cost_gradient(np.zeros(8)), 0.0)  # degenerate LP
    out = _setup("lp-acceleration", thesis, "acceleration", "power").step(problem)
    _assert_least_m_norm_inside(out, problem)
    assert "least-M-norm" in out.message


def test_lp_acceleration_reports_unbounded_and_infeasible_steps(thesis, moving):
    q, qd = moving
    method = _setup("lp-acceleration", thesis, "acceleration", "power")
    problem = _step(thesis, "acceleration", "power", q, qd)
    problem.lower[:] = -np.inf
    problem.upper[:] = np.inf
    out = method.step(problem)
    assert not out.converged and "unbounded" in out.message
    problem = _step(thesis, "acceleration", "power", q, qd)
    problem.lower[1], problem.upper[1] = 1.0, -1.0
    out = method.step(problem)
    assert not out.converged and "infeasible" in out.message
    # the same scenario keeps working after a failed step
    assert method.step(_step(thesis, "acceleration", "power", q, qd)).converged


# -- qp-acceleration ----------------------------------------------------------------------


def test_qp_acceleration_is_the_regularised_lp(thesis, moving):
    q, qd = moving
    accel = np.array([0.5, -0.4])
    problem = _step(thesis, "acceleration", "power", q, qd, accel=accel)
    c = problem.cost_gradient(np.zeros(8))
    # a large epsilon: no bound active, the direct KKT solve of c.u + eps u.u
    out = _setup("qp-acceleration[epsilon=10.0]", thesis, "acceleration", "power").step(problem)
    assert out.converged, out.message
    direct = _kkt(20.0 * np.eye(8), c, problem.A, problem.b)
    np.testing.assert_allclose(out.solution, direct, rtol=1e-9, atol=1e-12)
    # a small epsilon: between the LP optimum and it plus eps ||u_lp||^2 (exact inequality)
    lp = _setup("lp-acceleration", thesis, "acceleration", "power").step(problem).solution
    eps = 1e-4
    small = _setup(f"qp-acceleration[epsilon={eps}]", thesis, "acceleration", "power")
    u = small.step(problem).solution
    assert c @ lp - 1e-9 * abs(c @ lp) <= c @ u <= c @ lp + eps * (lp @ lp) * (1 + 1e-9)
    assert "qp-acceleration" not in {cls.name for cls in METHODS if cls.references}
    with pytest.raises(ConfigError):
        _setup("qp-acceleration[epsilon=0.0]", thesis, "acceleration", "power")
