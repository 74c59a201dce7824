"""Independent targets (the IK benchmark protocol): the task source, the loop, the summary."""

from __future__ import annotations

import numpy as np
import pytest

from rrbench.errors import ConfigError, Refused
from rrbench.manipulator import MANIPULATORS
from rrbench.method import Method, StepResult
from rrbench.objectives import OBJECTIVES
from rrbench.run.config import Scenario
from rrbench.run.scenario import run_scenario
from rrbench.trajectory import TRAJECTORIES


@pytest.fixture(scope="module")
def arm():
    return MANIPULATORS.create("planar-nr[n=4]")


def test_targets_are_the_kinematics_of_uniform_samples(arm):
    source = TRAJECTORIES.create("random-targets[n=500,seed=3]")
    trajectory = source.generate_for(arm)
    samples = source.samples(arm)
    assert trajectory.independent and trajectory.n_steps == 500
    assert trajectory.name == "random-targets[n=500,seed=3]"
    np.testing.assert_allclose(trajectory.x, arm.task(samples), atol=1e-14)
    assert np.all(trajectory.xd == 0) and np.all(trajectory.xdd == 0)
    assert np.all((samples >= arm.lower) & (samples <= arm.upper))
    # uniform within the limits: every joint fills its range, mean near mid-range
    span = arm.upper - arm.lower
    assert np.all(samples.min(axis=0) < arm.lower + 0.02 * span)
    assert np.all(samples.max(axis=0) > arm.upper - 0.02 * span)
    assert np.all(np.abs(samples.mean(axis=0) - (arm.lower + arm.upper) / 2) < 0.05 * span)
    # the seed decides the targets, and only the seed
    again = TRAJECTORIES.create("random-targets[n=500,seed=3]").generate_for(arm)
    other = TRAJECTORIES.create("random-targets[n=500,seed=4]").generate_for(arm)
    np.testing.assert_array_equal(again.x, trajectory.x)
    assert not np.allclose(other.x, trajectory.x)


def test_refusals(thesis, arm):
    with pytest.raises(Refused, match="cannot run on thesis-planar-4dof: a closed chain"):
        TRAJECTORIES.create("random-targets[n=5]").generate_for(thesis)
    with pytest.raises(Refused, match="needs the model"):
        TRAJECTORIES.create("random-targets").generate(np.zeros(2))
    for bad in ("n=1", "n=0", "seed=-1"):
        with pytest.raises(ConfigError):
            TRAJECTORIES.create(f"random-targets[{bad}]")
    assert not TRAJECTORIES.create("line").generate_for(arm).independent


class _Recorder(Method):
    """Returns the target's sample configuration and records what each step was given."""

    name = "test-recorder"
    levels = ("position", "velocity")

    def setup(self, model):
        super().setup(model)
        self.seen = []

    def step(self, problem):
        self.seen.append((problem.q.copy(), problem.u0.copy()))
        return StepResult(problem.q + 0.1 * (problem.step + 1), converged=True)


def test_every_step_starts_from_the_seed_configuration(arm):
    trajectory = TRAJECTORIES.create("random-targets[n=6]").generate_for(arm)
    q0 = arm.initial_configuration() + 0.2
    method = _Recorder()
    res = method.resolve(arm, trajectory, "position", OBJECTIVES.create("potential"), q0)
    assert res.status == "ok" and res.steps_done == 6
    for q, u0 in method.seen:
        np.testing.assert_array_equal(q, q0)
        np.testing.assert_array_equal(u0, q0)
    # the answers are recorded as given, not chained
    np.testing.assert_allclose(res.q, q0 + 0.1 * np.arange(1, 7)[:, None])
    # a motion, by contrast, starts each step where the last ended
    line = TRAJECTORIES.create("line[steps=3]").generate_for(arm)
    method = _Recorder()
    method.resolve(arm, line, "position", OBJECTIVES.create("potential"), q0)
    np.testing.assert_allclose(method.seen[2][0], q0 + 0.1 + 0.2)


def test_independent_targets_are_position_level_only(arm):
    trajectory = TRAJECTORIES.create("random-targets[n=3]").generate_for(arm)
    res = _Recorder().resolve(
        arm, trajectory, "velocity", OBJECTIVES.create("kinetic"), arm.initial_configuration()
    )
    assert res.status == "error" and "position level only" in res.reason
    assert res.steps_done == 0


def test_scenario_reports_success_rate_and_time_per_solve():
    scenario = Scenario(
        manipulator="planar-nr[n=4]",
        trajectory="random-targets[n=12,seed=1]",
        level="position",
        objective="joint-limit",
        method="slsqp",
        seed=0,
    )
    steps, summary = run_scenario(scenario)
    assert summary["status"] in ("ok", "unconverged", "infeasible"), summary["reason"]
    feasible = np.asarray(steps["feasible"], dtype=bool)
    assert summary["success_rate"] == pytest.approx(feasible.sum() / 12)
    assert summary["success_rate"] > 0.5  # targets are reachable; slsqp from mid-range
    np.testing.assert_allclose(summary["median_step_time"], np.median(steps["wall_time"]))
    np.testing.assert_allclose(
        summary["mean_objective"], np.mean(steps["objective_value"][feasible])
    )
    # each solve is a pose at rest: no rates differenced between unrelated answers
    assert np.all(steps["kinetic_energy"] == 0)
