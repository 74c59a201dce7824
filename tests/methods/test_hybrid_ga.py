"""The hybrid-ga plugin: its boxes, reproducibility, and global optima where a local solve fails."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from rrbench.errors import ConfigError
from rrbench.method import METHODS
from rrbench.objectives import OBJECTIVES
from rrbench.problem import State, build_step
from rrbench.trajectory import TRAJECTORIES, TaskSample

#: The published initial tip point (thesis ch. 9).
TIP = np.array([4.5775, 6.4999])
#: A small GA for the tests' integrated runs (the defaults are for the benchmark).
SMALL = "hybrid-ga[population=8,generations=3,population_warm=4,generations_warm=1]"


def _ga(name="hybrid-ga", model=None, level="position", objective="potential", seed=0):
    method = METHODS.create(name)
    method.prepare(model, seed)
    return method


def _position_step(model, u0, target=TIP):
    objective = OBJECTIVES.create("potential")
    zeros = np.zeros(2)
    return build_step(
        model, "position", objective, TaskSample(0, 0.0, 0.025, target, zeros, zeros), State(u0), u0
    )


def _grid_minimum(model, target, count=240):
    """min U over the feasible cells of a (theta, phi) grid of the self-motion torus."""
    axis = np.linspace(0.0, 2 * math.pi, count, endpoint=False)
    coords = np.stack(np.meshgrid(axis, axis, indexing="ij"), axis=-1).reshape(-1, 2)
    q = model.chart(target, coords)
    inside = np.all((q >= model.lower) & (q <= model.upper), axis=-1)
    return float(np.min(model.potential_energy(q[inside])))


def test_declared_as_a_plugin_form():
    cls = METHODS.get("hybrid-ga")
    assert cls.levels == ("position", "velocity", "acceleration")
    for key in ("population", "generations", "q", "q0", "pc", "pm", "b", "maturer", "viol_tol"):
        assert key in cls.parameters
    defaults = cls.defaults()
    assert defaults["pc"] == 0.8 and defaults["pm"] == 0.001 and defaults["b"] == 3.0
    with pytest.raises(ConfigError, match="maturer"):
        METHODS.create("hybrid-ga[maturer=newton]")
    with pytest.raises(ConfigError):
        METHODS.create("hybrid-ga[q=0.2,q0=0.5]")


def test_search_boxes_of_the_three_levels(thesis, thesis_closed):
    ga = _ga(model=thesis)
    u0 = thesis.initial_configuration()
    box = ga.search_box(_position_step(thesis, u0))
    strokes = [1, 2, 3]
    np.testing.assert_allclose(box.lower[strokes], thesis.lower[strokes])
    np.testing.assert_allclose(box.upper[strokes], thesis.upper[strokes])
    angles = [0, 4, 5, 6, 7]
    assert box.periodic[angles].all() and not box.periodic[strokes].any()
    np.testing.assert_allclose(box.lower[angles], u0[angles] - math.pi)
    np.testing.assert_allclose(box.upper[angles], u0[angles] + math.pi)

    arc = TRAJECTORIES.create("thesis-trajectory-1").generate(None)
    k = 100
    problem = build_step(
        thesis,
        "velocity",
        OBJECTIVES.create("kinetic"),
        arc.sample(k),
        State(thesis_closed),
        np.zeros(8),
    )
    box = ga.search_box(problem)
    finite = np.isfinite(problem.lower)
    np.testing.assert_allclose(box.lower[finite], problem.lower[finite])
    np.testing.assert_allclose(box.upper[finite], problem.upper[finite])
    u_mn = np.linalg.lstsq(problem.A, problem.b, rcond=None)[0]
    half = 2.0 * np.max(np.abs(u_mn)) + 1.0  # box_scale max(|u_mn|, |u0|) + box_floor
    np.testing.assert_allclose(box.upper[~finite] - box.lower[~finite], 2 * half)
    assert not box.periodic.any()


def test_reaches_the_global_optimum_where_a_local_solve_does_not(thesis):
    # A configuration in the basin of the 1119 J local minimum (theta ~ 2.39 rad).
    start = thesis.chart(TIP, np.array([2.3, 6.2]))
    assert np.all((start >= thesis.lower) & (start <= thesis.upper))
    local = METHODS.create("slsqp").step(_position_step(thesis, start))
    local_value = float(thesis.potential_energy(local.solution))
    grid = _grid_minimum(thesis, TIP)

    ga = _ga(model=thesis)
    problem = _position_step(thesis, start)
    out = ga.step(problem)
    value = float(thesis.potential_energy(out.solution))
    assert out.converged
    assert local.converged and local_value > grid + 50.0  # the local solve stays in its basin
    assert value <= grid + 1e-9  # the grid misses the optimum on the s1 limit; the GA does not
    assert value > grid - 1.0
    assert np.max(np.abs(problem.equality(out.solution))) < 1e-9
    assert np.all(out.solution >= thesis.lower - 1e-9) and np.all(
        out.solution <= thesis.upper + 1e-9
    )
    assert out.solution[1] == pytest.approx(thesis.upper[1], abs=1e-8)  # s1 on its limit
    # Its own check of global optimality: the distinct local optima it met, best first.
    values = [v for v, _ in ga.last_optima]
    assert len(values) >= 2 and values == sorted(values)
    assert values[0] == pytest.approx(value, abs=1e-9)
    assert any(abs(v - local_value) < 1e-6 for v in values)
    assert f"{values[0]:.6g}" in out.message
    # Within half a turn of the warm start: no 2 pi jumps in the joint trajectory.
    assert np.all(np.abs(out.solution[[0, 4, 5, 6, 7]] - start[[0, 4, 5, 6, 7]]) <= math.pi)


def test_a_fixed_seed_reproduces_the_run(thesis):
    arc = TRAJECTORIES.create("thesis-trajectory-1[steps=6,duration=0.15]").generate(None)
    objective = OBJECTIVES.create("potential")
    q0 = thesis.initial_configuration()
    runs = [
        METHODS.create(SMALL).resolve(thesis, arc, "position", objective, q0, seed=4)
        for _ in range(2)
    ]
    assert runs[0].status == "ok"
    np.testing.assert_array_equal(runs[0].q, runs[1].q)
    assert runs[0].messages == runs[1].messages
    np.testing.assert_array_equal(runs[0].iterations, runs[1].iterations)


def _moving_state(thesis, thesis_closed, k=120):
    """A closed configuration with joint rates along the arc (for the integrated levels)."""
    arc = TRAJECTORIES.create("thesis-trajectory-1").generate(None)
    q = thesis.assemble(thesis_closed, target=arc.x[k]).q
    a = thesis.constraint_jacobian(q)
    qd = np.linalg.lstsq(a, np.concatenate([arc.xd[k], np.zeros(4)]), rcond=None)[0]
    return arc, k, q, qd


@pytest.mark.parametrize("maturer", ["alag", "msqp"])
def test_velocity_level_gives_the_one_optimum_of_the_convex_qp(thesis, thesis_closed, maturer):
    arc, k, q, qd = _moving_state(thesis, thesis_closed)
    objective = OBJECTIVES.create("kinetic")
    problem = build_step(thesis, "velocity", objective, arc.sample(k), State(q, qd), qd)
    ga = _ga(
        f"hybrid-ga[maturer={maturer},population=6,generations=2]", thesis, "velocity", "kinetic"
    )
    out = ga.step(problem)
    # The exact optimum: the KKT system of min 1/2 u^T M u s.t. A u = b (the bounds are slack).
    m, a = thesis.mass_matrix(q), problem.A
    kkt = np.block([[m, a.T], [a, np.zeros((6, 6))]])
    exact = np.linalg.solve(kkt, np.concatenate([np.zeros(8), problem.b]))[:8]
    assert np.all((exact > problem.lower) & (exact < problem.upper))
    assert out.converged
    np.testing.assert_allclose(out.solution, exact, atol=1e-7)
    assert len(ga.last_optima) == 1  # a convex problem: a single local optimum


def test_acceleration_level_gives_the_lp_optimum_on_the_bounds(thesis, thesis_closed):
    from scipy.optimize import linprog

    arc, k, q, qd = _moving_state(thesis, thesis_closed)
    objective = OBJECTIVES.create("power")
    problem = build_step(
        thesis, "acceleration", objective, arc.sample(k), State(q, qd), np.zeros(8)
    )
    ga = _ga("hybrid-ga[population=6,generations=2]", thesis, "acceleration", "power")
    out = ga.step(problem)
    c = objective.gradient(thesis, "acceleration", q, qd, np.zeros(8))
    bounds = [
        (lo if np.isfinite(lo) else None, hi if np.isfinite(hi) else None)
        for lo, hi in zip(problem.lower, problem.upper, strict=True)
    ]
    lp = linprog(c, A_eq=problem.A, b_eq=problem.b, bounds=bounds, method="highs")
    assert lp.status == 0 and out.converged
    best, found = float(problem.cost(lp.x)), float(problem.cost(out.solution))
    assert found == pytest.approx(best, rel=1e-7, abs=1e-7)
    # bang-bang: the optimum sits on acceleration bounds (7.119)-(7.120)
    on_bound = np.isclose(out.solution, problem.lower, rtol=1e-7) | np.isclose(
        out.solution, problem.upper, rtol=1e-7
    )
    assert on_bound.sum() >= 2


def test_rrbench_solve_runs_it(capsys):
    from rrbench.cli import main

    code = main(
        [
            "solve",
            "--method",
            "hybrid-ga[population=10,generations=3]",
            "--target",
            "4.5775,6.4999",
            "--json",
        ]
    )
    record = json.loads(capsys.readouterr().out)
    # the framework's verdict on the step, and the method's own word beside it
    assert code == 0 and record["status"] == "ok" and record["converged"]
    assert record["objective_value"] == pytest.approx(1025.3373, abs=1e-3)
    assert record["loop_closure_residual"] < 1e-9 and record["bound_violation"] < 1e-9
