"""rtb-ik: Robotics Toolbox's C++ IK on urdf models, its tolerance mapped onto the verdict."""

from __future__ import annotations

import re

import numpy as np
import pytest

pytest.importorskip("roboticstoolbox")
pytest.importorskip("pinocchio")

from rrbench.errors import ConfigError  # noqa: E402
from rrbench.manipulator import MANIPULATORS  # noqa: E402
from rrbench.method import METHODS  # noqa: E402
from rrbench.methods.rtb_ik import (  # noqa: E402
    RoboticsToolboxIK,
    chain_ets,
    kinematics_gap,
    solver_tolerance,
)
from rrbench.objectives import OBJECTIVES  # noqa: E402
from rrbench.problem import State, build_step  # noqa: E402
from rrbench.run.config import Scenario  # noqa: E402
from rrbench.run.scenario import run_scenario  # noqa: E402
from rrbench.testing import check_method  # noqa: E402
from rrbench.trajectory import TaskSample  # noqa: E402

#: The framework's verdict on a pose [m, rad] (rrbench.run.metrics' default task tolerance).
VERDICT = 1e-6


def _problem(model, target, seed):
    zeros = np.zeros_like(target)
    return build_step(
        model,
        "position",
        OBJECTIVES.create("joint-limit"),
        TaskSample(0, 0.0, 0.01, target, zeros, zeros),
        State(seed, 0 * seed),
        seed.copy(),
    )


def _solve_random_goals(spec, model_spec, count, seed=0):
    """(model, [(target, StepResult)]) for ``count`` targets reached at configurations drawn
    within the limits, each solved from the initial configuration."""
    model = MANIPULATORS.create(model_spec)
    method = METHODS.create(spec)
    method.prepare(model, seed)
    rng = np.random.default_rng(seed + 100)
    start = model.initial_configuration()
    out = []
    for goal in rng.uniform(model.lower, model.upper, size=(count, model.n_joints)):
        target = model.task(goal)
        out.append((target, method.step(_problem(model, target, start))))
    return model, out


def test_the_tolerance_maps_onto_the_norm_of_the_error():
    assert solver_tolerance(1e-6) == pytest.approx(5e-13, rel=1e-15)
    # the toolbox's E of its answer is 1/2 |e|^2 with |e| the framework's pose error
    model = MANIPULATORS.create("urdf[robot=panda,task=pose]")
    ets = chain_ets(model.urdf_text, model.frame_name, model.lower, model.upper)
    rng = np.random.default_rng(4)
    start = model.initial_configuration()
    checked = 0
    for goal in rng.uniform(model.lower, model.upper, size=(10, 7)):
        target = model.frame_transform(goal)
        out = ets.ik_LM(target, q0=start, tol=solver_tolerance(1e-2), slimit=5)
        error = float(model.task_error(out.q, model.task(goal)))
        if out.success and error > 1e-7:
            assert out.residual == pytest.approx(0.5 * error**2, rel=1e-6)
            assert error < 1e-2
            checked += 1
    assert checked > 0


def test_accepted_answers_pass_the_verdict_and_the_limits():
    model, results = _solve_random_goals("rtb-ik", "urdf[robot=panda,task=pose]", 20)
    accepted = [(t, r) for t, r in results if r.converged]
    assert len(accepted) >= 15, [r.message for _, r in results]
    for target, out in accepted:
        q = out.solution
        assert float(model.task_error(q, target)) <= VERDICT, out.message
        assert np.all(q >= model.lower) and np.all(q <= model.upper)
    for _, out in results:
        if not out.converged:
            assert "no solution" in out.message


@pytest.mark.parametrize("spec", ["rtb-ik[damping=wampler,k=0.001]", "rtb-ik[solver=GN]"])
def test_other_solvers_pass_the_verdict_when_they_accept(spec):
    model, results = _solve_random_goals(spec, "urdf[robot=xarm7,task=pose]", 5)
    assert any(r.converged for _, r in results)
    for target, out in results:
        if out.converged:
            assert float(model.task_error(out.solution, target)) <= VERDICT


@pytest.mark.parametrize("robot", ["baxter", "tiago"])
def test_a_branch_of_a_tree_is_renumbered_and_has_the_models_kinematics(robot):
    model = MANIPULATORS.create(f"urdf[robot={robot},task=pose]")
    ets = chain_ets(model.urdf_text, model.frame_name, model.lower, model.upper)
    assert [et.jindex for et in ets if et.isjoint] == list(range(model.n_joints))
    assert ets.n == model.n_joints
    rng = np.random.default_rng(1)
    q = rng.uniform(model.lower, model.upper, size=(20, model.n_joints))
    assert kinematics_gap(ets, model, q) <= 1e-9
    _, results = _solve_random_goals("rtb-ik", f"urdf[robot={robot},task=pose]", 5)
    assert sum(r.converged for _, r in results) >= 3, [r.message for _, r in results]


def test_a_position_task_masks_the_rotation():
    model, results = _solve_random_goals("rtb-ik", "urdf[robot=panda,task=position]", 5)
    assert all(r.converged for _, r in results), [r.message for _, r in results]
    for target, out in results:
        assert np.linalg.norm(model.task(out.solution) - target) <= VERDICT


def test_restarts_are_drawn_from_the_scenarios_seed():
    # three iterations a search: most targets need restarts, drawn by C's rand
    spec, robot = "rtb-ik[iterations=3,searches=50]", "urdf[robot=tiago,task=pose]"
    _, first = _solve_random_goals(spec, robot, 4, seed=7)
    _, again = _solve_random_goals(spec, robot, 4, seed=7)
    searches = [int(re.search(r"(\d+) searches", r.message).group(1)) for _, r in first]
    assert max(searches) > 1, searches
    for (_, a), (_, b) in zip(first, again, strict=True):
        np.testing.assert_array_equal(a.solution, b.solution)
        assert a.message == b.message


def test_graded_by_the_framework_and_the_kit_passes():
    scenario = Scenario(
        "urdf[robot=panda,task=pose]",
        "random-targets[n=5,seed=0]",
        "position",
        "joint-limit",
        "rtb-ik",
        0,
    )
    _, summary = run_scenario(scenario)
    assert summary["status"] in ("ok", "unconverged"), summary["reason"]
    assert summary["success_rate"] >= summary["converged_fraction"]
    refused = Scenario(
        "panda-7dof[task=pose]", "line[steps=3]", "position", "joint-limit", "rtb-ik", 0
    )
    _, summary = run_scenario(refused)
    assert summary["status"] == "error"
    assert (
        "Refused: rtb-ik cannot run on panda-7dof[task=pose]: needs a serial urdf"
        in (summary["reason"])
    )
    check_method(RoboticsToolboxIK)


@pytest.mark.parametrize(
    "spec",
    [
        "rtb-ik[solver=QP]",
        "rtb-ik[damping=levenberg]",
        "rtb-ik[tolerance=0]",
        "rtb-ik[k=-1]",
        "rtb-ik[iterations=0]",
        "rtb-ik[searches=0]",
    ],
)
def test_bad_parameters_are_refused(spec):
    with pytest.raises(ConfigError):
        METHODS.create(spec)
