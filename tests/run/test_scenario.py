"""The single-scenario pipeline: its cache key, its start state, a failure kept as data."""

from __future__ import annotations

import dataclasses
import inspect

from rrbench.run import scenario, sources
from rrbench.run.config import Scenario

THESIS = "thesis-planar-4dof"
LINE = "line[steps=4]"


def test_the_grading_version_covers_the_pipeline(monkeypatch):
    for function in (scenario.run_scenario, scenario.start_state, scenario._optimal_start):
        assert function.__module__ in sources.GRADING_MODULES
    sources.grading_version.cache_clear()
    before = sources.grading_version()
    real = inspect.getsource

    def edited(obj, *args, **kwargs):
        text = real(obj, *args, **kwargs)
        return text + "\n# an edit\n" if obj is scenario else text

    monkeypatch.setattr(inspect, "getsource", edited)
    sources.grading_version.cache_clear()
    try:
        assert sources.grading_version() != before
    finally:
        sources.grading_version.cache_clear()


def test_the_key_holds_the_scenario_but_not_its_timeout():
    case = Scenario(THESIS, LINE, "position", "potential", "slsqp", 0)
    key = scenario.scenario_key(case)
    assert scenario.scenario_key(dataclasses.replace(case, timeout=5.0)) == key
    assert scenario.scenario_key(dataclasses.replace(case, seed=1)) != key


def test_a_start_that_cannot_be_assembled_is_recorded_not_raised():
    unreachable = "line[start=(4,6),end=(4.1,6),steps=4]"
    steps, summary = scenario.run_scenario(
        Scenario("planar-nr", unreachable, "velocity", "kinetic", "pseudoinverse", 0)
    )
    assert steps == {}
    assert summary["status"] == "error"
    assert summary["reason"].startswith("setup: RuntimeError: ")
    assert "cannot be closed onto the trajectory start" in summary["reason"]


def test_a_drive_limited_model_starts_where_the_free_one_does():
    """The start is chosen before any step: the drive limits do not box it around the
    assembled guess (which can lie outside the joint limits, its box then empty). On a
    basin-switch line the drive-limited start is the free model's, inside the limits."""
    import numpy as np

    from rrbench.manipulator import MANIPULATORS
    from rrbench.objectives import OBJECTIVES
    from rrbench.trajectory import TRAJECTORIES

    potential = OBJECTIVES.create("potential")
    generator = TRAJECTORIES.create("line[steps=50,start=(2.927,4.088),end=(4.789,3.685)]")
    starts = []
    for name in (THESIS, f"{THESIS}[drive_limits=true]"):
        model = MANIPULATORS.create(name)
        trajectory = generator.generate_for(model)
        guess = model.assemble(model.initial_configuration(), target=trajectory.x[0]).q
        assert np.any(guess < model.lower) or np.any(guess > model.upper)  # the hard case
        q0, _ = scenario.start_state(model, "position", trajectory, potential, anywhere=True)
        assert np.all((q0 >= model.lower - 1e-9) & (q0 <= model.upper + 1e-9))
        starts.append(q0)
    np.testing.assert_allclose(starts[1], starts[0], atol=1e-9)
