"""reference-certified: a proven lower bound, the sliver step the grid reference misses,
the bound against independent samples and a brute-force grid, the certified gap along
trajectory 1, the drive-limit box, and the kit check that a wrong declaration fails.

The sliver step is basin-switch ``line[steps=50,start=(4.639,5.817),end=(3.521,4.883)]``
step 24 (issue 20): its optimum, 848.5467 J with s1 and s3 on their limits, lies in a
feasible sliver 0.012 rad wide in phi, half a cell of reference-global's 256 grid, which
answers 878.61 J there.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import position_problem

from rrbench import chart as chart_module
from rrbench import interval
from rrbench.manipulator import MANIPULATORS
from rrbench.manipulators.thesis_planar_4dof import ThesisPlanar4DOF
from rrbench.method import METHODS
from rrbench.objectives import OBJECTIVES
from rrbench.problem import State, build_step
from rrbench.run import reference
from rrbench.testing.manipulators import iter_manipulator_checks
from rrbench.trajectory import TRAJECTORIES

SLIVER_PATH = "line[steps=50,start=(4.639,5.817),end=(3.521,4.883)]"
SLIVER_STEP = 24
#: The optimum at the sliver step, from an independent optimiser (issue 20) [J].
SLIVER_OPTIMUM = 848.5467


@pytest.fixture(scope="module")
def model(thesis):
    return thesis


_problem = position_problem


def _certified(model, objective, target, **params):
    ref = METHODS.create("reference-certified")
    ref = type(ref)(**params) if params else ref
    ref.prepare(model)
    q0 = model.initial_configuration()
    out = ref.step(_problem(model, objective, target, q0))
    return out, ref.last_certificate


def _sliver_target(model):
    path = TRAJECTORIES.create(SLIVER_PATH).generate_for(model)
    return path.sample(SLIVER_STEP).x


def _feasible_values(model, objective, target, coords):
    q = model.chart(target, coords)
    ok = np.all((q >= model.lower) & (q <= model.upper), axis=-1)
    return np.asarray(objective.value(model, "position", q[ok], None, q[ok]), dtype=float)


def test_the_sliver_optimum_is_found_and_certified(model, potential):
    target = _sliver_target(model)
    out, cert = _certified(model, potential, target)
    value = float(potential.value(model, "position", out.solution, None, out.solution))
    assert out.converged
    assert value == pytest.approx(SLIVER_OPTIMUM, abs=1e-3)
    assert cert.lower <= cert.upper and cert.gap <= 1e-8
    assert out.diagnostics["lower_bound"] == cert.lower
    q = out.solution
    np.testing.assert_allclose(model.task(q), target, atol=1e-9)
    np.testing.assert_allclose(model.loop_closure(q), 0.0, atol=1e-9)
    on_limit = np.minimum(np.abs(q - model.lower), np.abs(q - model.upper)) < 1e-6
    assert on_limit[1] and on_limit[3]  # s1 and s3
    # never above the grid reference's answer (whose 256 grid misses the sliver: 878.61 J)
    grid = METHODS.create("reference-global")
    grid.prepare(model)
    best = grid.step(_problem(model, potential, target, model.initial_configuration()))
    assert value <= float(potential.value(model, "position", best.solution, None, best.solution))


@pytest.mark.parametrize(
    "which, objective_name",
    [("published", "potential"), ("sliver", "potential"), ("valley", "joint-limit")],
)
def test_the_lower_bound_never_exceeds_independent_samples(model, which, objective_name):
    """Half a million random chart points and a 1024 x 1024 grid: none below the bound,
    and the certified value within its gap of the best of them. "valley": trajectory 1's
    step 80 under joint-limit, an optimum at the end of a long shallow valley along theta,
    where many boxes go for monotony (_monotone) rather than for their bound."""
    objective = OBJECTIVES.create(objective_name)
    if which == "published":
        target = model.task(model.initial_configuration())
    elif which == "sliver":
        target = _sliver_target(model)
    else:
        target = TRAJECTORIES.create("thesis-trajectory-1").generate_for(model).sample(80).x
    out, cert = _certified(model, objective, target)
    rng = np.random.default_rng(7)
    sampled = _feasible_values(model, objective, target, rng.uniform(0, 2 * math.pi, (500000, 2)))
    axis = np.linspace(0, 2 * math.pi, 1024, endpoint=False)
    grid = np.stack(np.meshgrid(axis, axis, indexing="ij"), -1).reshape(-1, 2)
    gridded = _feasible_values(model, objective, target, grid)
    best = min(sampled.min(), gridded.min())
    assert cert.lower <= best
    assert cert.upper <= best + cert.gap * max(1.0, abs(cert.upper))


def test_the_certified_gap_along_trajectory_1(model, potential):
    """The framework's reference table on trajectory 1 (40 steps): every step certified
    to 1e-8, its value at or above its lower bound."""
    trajectory = TRAJECTORIES.create("thesis-trajectory-1[steps=40]").generate_for(model)
    q = np.zeros((trajectory.n_steps, model.n_joints))
    table, name = reference.reference_table(model, trajectory, "position", potential, q, None)
    assert name == "reference-certified"
    assert np.all(np.isfinite(table["value"]))
    assert np.all(table["certified_gap"] <= 1e-8)
    assert np.all(table["lower_bound"] <= table["value"])
    assert reference.reference_kind(METHODS.get(name), model, "potential") == "certified"


def test_monotony_drops_only_boxes_within_the_limits_off_the_window_edge():
    """A box within the limits throughout whose F rises along an axis holds no minimiser
    off its low face; not so for a box that crosses a limit, nor when that face is the
    window's edge (no box beyond it holds the minimiser), nor when dF/dc holds 0."""
    cls = METHODS.get("reference-certified")
    window = np.array([[0.0, 1.0], [0.0, 1.0]])
    lo = np.array([[0.5, 0.5], [0.5, 0.5], [0.0, 0.5], [0.5, 0.0], [0.5, 0.5]])
    hi = lo + 0.25
    # q over each box (one joint), limits [0, 1]: the second box crosses the upper limit
    q_lo = np.array([[0.2], [0.2], [0.2], [0.2], [0.2]])
    q_hi = np.array([[0.8], [1.2], [0.8], [0.8], [0.8]])
    df = np.zeros((2, 5, 2))
    df[0, :, 0], df[1, :, 0] = 1.0, 2.0  # rising along axis 0
    df[:, :, 1] = [-1.0], [1.0]  # holds 0 along axis 1
    df[0, 4, 0] = -1.0  # the last box: holds 0 along both axes
    low, high = np.zeros(1), np.ones(1)
    got = cls._monotone(lo, hi, window, q_lo, q_hi, low, high, df)
    np.testing.assert_array_equal(got, [True, False, False, True, False])
    # falling along axis 0 descends to the high face, 0.75, inside the window
    np.testing.assert_array_equal(
        cls._monotone(lo, hi, window, q_lo, q_hi, low, high, -df[::-1])[0], True
    )


def test_force_norm_is_graded_against_the_best_known():
    model = MANIPULATORS.create("thesis-planar-4dof")
    cls = reference.reference_for("position", "force-norm", model)
    assert cls is not None and cls.name == "reference-global"
    assert reference.reference_kind(cls, model, "force-norm") == "best known"
    assert reference.reference_for("position", "potential", model).name == "reference-certified"


def test_under_drive_limits_the_reference_solves_from_the_method_states(potential):
    """With drive limits each position step's box is q_{k-1} +- v dt: the reference's
    answers stay in it, and depend on where the method was."""
    model = MANIPULATORS.create("thesis-planar-4dof[drive_limits=true]")
    trajectory = TRAJECTORIES.create("thesis-trajectory-1").generate_for(model)
    q0 = model.assemble(model.initial_configuration(), target=trajectory.x[0]).q
    problem = build_step(model, "position", potential, trajectory.sample(0), State(q0), q0)
    reach = model.rate_limit * trajectory.dt
    np.testing.assert_allclose(problem.lower[:4], np.maximum(model.lower, q0 - reach)[:4])
    ref = METHODS.create("reference-certified")
    ref.prepare(model)
    out = ref.step(problem)
    assert out.converged and ref.last_certificate.gap <= 1e-8
    assert np.all(out.solution >= problem.lower - 1e-9)
    assert np.all(out.solution <= problem.upper + 1e-9)
    free = MANIPULATORS.create("thesis-planar-4dof")
    unbounded = ref.step(_problem(free, potential, trajectory.x[0], q0))
    assert ref.last_certificate.upper < out.diagnostics["lower_bound"]  # the box binds
    del unbounded
    # two method histories, two reference tables: the reference follows the method
    steps = 3
    still = np.repeat(q0[None, :], steps, axis=0)
    short = TRAJECTORIES.create("thesis-trajectory-1[steps=400]").generate_for(model)
    a, _ = reference.reference_table(model, short, "position", potential, still, None, start=q0)
    moved = still.copy()
    moved[1:, 0] += 0.5 * reach[0]
    b, _ = reference.reference_table(model, short, "position", potential, moved, None, start=q0)
    assert reference.follows_method(model, "position", short)
    assert a["value"][0] == b["value"][0]  # the same first state
    assert np.all(np.isfinite(a["value"])) and np.all(np.isfinite(b["value"]))
    assert not np.allclose(a["value"][1:], b["value"][1:], rtol=0, atol=1e-12)


def test_the_kit_check_holds_for_the_thesis_model():
    (check,) = [
        c for c in iter_manipulator_checks(ThesisPlanar4DOF) if c.name == "chart enclosures"
    ]
    check()


class _WrongChart(ThesisPlanar4DOF):
    """A symbolic chart that is 0.1 % off in s1."""

    def chart_expressions(self, target, coords):
        q = list(super().chart_expressions(target, coords))
        q[1] = q[1] * 1.001
        return tuple(q)


def test_the_kit_check_fails_a_wrong_chart_declaration():
    (check,) = [c for c in iter_manipulator_checks(_WrongChart) if c.name == "chart enclosures"]
    with pytest.raises(AssertionError, match="chart_expressions differ"):
        check()


def test_the_kit_check_fails_an_enclosure_that_does_not_hold(monkeypatch):
    """Interval arithmetic whose every result is shrunk to 1 % of its width about its
    middle (a bound declared too tight): the check sees sampled values outside."""

    def shrunk(x):
        middle = 0.5 * (x[0] + x[1])
        return middle + 0.01 * (x - middle)

    monkeypatch.setattr(interval, "_ulp", shrunk)
    (check,) = [
        c for c in iter_manipulator_checks(ThesisPlanar4DOF) if c.name == "chart enclosures"
    ]
    with pytest.raises(AssertionError, match="outside their interval enclosure"):
        check()


def test_no_certificate_without_a_closed_form(model):
    force = OBJECTIVES.create("force-norm")
    assert not chart_module.has_certificate(model, force)
    out = METHODS.create("reference-certified")
    out.prepare(model)
    q0 = model.initial_configuration()
    result = out.step(_problem(model, force, model.task(q0), q0))
    assert not result.converged and "no certificate" in result.message
    arm = MANIPULATORS.create("3-rprr")
    assert not METHODS.get("reference-certified").certifies(arm, "potential")
