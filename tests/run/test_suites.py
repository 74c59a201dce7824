"""Trajectories that start anywhere, the any-start rule, and the named suites."""

import json
import sys

import numpy as np
import pytest

from rrbench import suites
from rrbench.cli import main
from rrbench.errors import ConfigError
from rrbench.manipulator import MANIPULATORS
from rrbench.method import METHODS
from rrbench.objectives import OBJECTIVES
from rrbench.problem import State, build_step
from rrbench.run.config import Scenario, parse_config
from rrbench.run.scenario import run_scenario, start_state
from rrbench.trajectory import TRAJECTORIES, TaskSample

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

THESIS = "thesis-planar-4dof"


@pytest.fixture(scope="module")
def thesis():
    return MANIPULATORS.create(THESIS)


def derivative_matches(f, df, t, rel=2e-3):
    fd = np.gradient(f, t, axis=0, edge_order=2)
    return np.max(np.abs(fd - df)) <= rel * np.max(np.abs(df))


# -- absolute trajectories ---------------------------------------------------------------
def test_line_absolute_start_and_end():
    gen = TRAJECTORIES.create("line[start=(4,6),end=(5,5.5),steps=1001]")
    assert gen.identity == "line[steps=1001,start=(4.0,6.0),end=(5.0,5.5)]"
    assert gen.starts_anywhere()
    traj = gen.generate(np.array([0.0, 0.0, 0.7]))
    np.testing.assert_allclose(traj.x[0], [4.0, 6.0, 0.7])
    np.testing.assert_allclose(traj.x[-1], [5.0, 5.5, 0.7], atol=1e-12)
    assert derivative_matches(traj.x, traj.xd, traj.t)
    assert derivative_matches(traj.xd, traj.xdd, traj.t)


def test_line_absolute_start_with_relative_displacement():
    traj = TRAJECTORIES.create("line[start=(1,2),dx=0.5,dy=-1]").generate(np.zeros(2))
    np.testing.assert_allclose(traj.x[[0, -1]], [[1.0, 2.0], [1.5, 1.0]], atol=1e-12)


def test_relative_defaults_keep_their_identity_and_start():
    gen = TRAJECTORIES.create("line[dx=0.3]")
    assert gen.identity == "line[dx=0.3]" and not gen.starts_anywhere()
    assert not TRAJECTORIES.create("thesis-trajectory-1").starts_anywhere()
    np.testing.assert_allclose(gen.generate(np.array([1.0, 1.0])).x[0], [1.0, 1.0])


def test_circle_through_absolute_start():
    gen = TRAJECTORIES.create("circle[start=(4,6),radius=0.5,steps=201]")
    traj = gen.generate(np.zeros(2))
    np.testing.assert_allclose(traj.x[0], [4.0, 6.0])
    np.testing.assert_allclose(np.linalg.norm(traj.x - [3.5, 6.0], axis=1), 0.5, atol=1e-12)


def test_waypoints_rest_at_every_corner_with_continuous_derivatives():
    gen = TRAJECTORIES.create("waypoints[points=(4,6,5,5,5,6),steps=2001,duration=4.0]")
    assert gen.starts_anywhere()
    traj = gen.generate(np.array([0.0, 0.0]))
    np.testing.assert_allclose(traj.x[[0, -1]], [[4.0, 6.0], [5.0, 6.0]], atol=1e-12)
    # the first segment is sqrt(2) of 1 + sqrt(2) m: the corner at t = 4 sqrt(2)/(1+sqrt(2)) s
    corner = 4.0 * np.sqrt(2) / (1 + np.sqrt(2))
    k = int(np.argmin(np.abs(traj.t - corner)))
    np.testing.assert_allclose(traj.x[k], [5.0, 5.0], atol=1e-3)
    assert np.linalg.norm(traj.xd[k]) < 1e-2 * np.max(np.linalg.norm(traj.xd, axis=1))
    assert derivative_matches(traj.x, traj.xd, traj.t)
    assert derivative_matches(traj.xd, traj.xdd, traj.t, rel=5e-3)


@pytest.mark.parametrize(
    "spec",
    [
        "waypoints[points=(1,2,3)]",
        "waypoints[points=(1,2)]",
        "waypoints[points=(1,2,1,2)]",
        "line[start=(1)]",
        "line[start=(a,b)]",
        "line[end=(1,inf)]",
    ],
)
def test_bad_points_are_config_errors(spec):
    with pytest.raises(ConfigError):
        TRAJECTORIES.create(spec)


def test_point_beyond_the_task_dimension_is_refused():
    with pytest.raises(ConfigError):
        TRAJECTORIES.create("line[start=(1,2,3)]").generate(np.zeros(2))


# -- the any-start rule ------------------------------------------------------------------
def test_relative_trajectories_start_as_before(thesis):
    traj = TRAJECTORIES.create("line[dx=0.2,dy=0.1,steps=5]").generate(
        thesis.task(thesis.initial_configuration())
    )
    q, qd = start_state(thesis, "position", traj)
    np.testing.assert_array_equal(q, thesis.initial_configuration())
    assert qd is None
    q, qd = start_state(thesis, "velocity", traj)
    np.testing.assert_allclose(thesis.task(q), traj.x[0], atol=1e-10)
    np.testing.assert_allclose(qd, 0.0, atol=1e-12)


def _optimum_at(model, objective, x, starts=200):
    """Best SLSQP answer over many random feasible starts (an independent search)."""
    traj = TRAJECTORIES.create(f"line[start=({x[0]},{x[1]}),steps=2]").generate(np.zeros(2))
    ms = METHODS.create(f"slsqp-multistart[starts={starts}]")
    ms.prepare(model, 1)
    q0 = model.initial_configuration()
    problem = build_step(
        model,
        "position",
        objective,
        TaskSample(0, 0.0, traj.dt, traj.x[0], traj.xd[0], traj.xdd[0]),
        State(q0),
        q0.copy(),
    )
    out = ms.step(problem)
    return float(problem.cost(out.solution))


@pytest.mark.parametrize("objective_name", ["potential", "joint-limit"])
def test_anywhere_position_start_is_the_global_optimum(thesis, objective_name):
    objective = OBJECTIVES.create(objective_name)
    gen = TRAJECTORIES.create("line[start=(3.2,4.1),end=(4.0,4.0),steps=5]")
    traj = gen.generate(thesis.task(thesis.initial_configuration()))
    q, qd = start_state(thesis, "position", traj, objective, anywhere=gen.starts_anywhere())
    assert qd is None
    np.testing.assert_allclose(thesis.task(q), [3.2, 4.1], atol=1e-8)
    assert np.max(np.abs(thesis.loop_closure(q))) < 1e-8
    assert np.all(q >= thesis.lower - 1e-9) and np.all(q <= thesis.upper + 1e-9)
    value = float(objective.value(thesis, "position", q, np.zeros(8), q))
    best = _optimum_at(thesis, objective, (3.2, 4.1))
    assert value <= best + 1e-6 * max(1.0, abs(best))


def test_anywhere_velocity_start_is_the_rest_pose(thesis):
    gen = TRAJECTORIES.create("line[start=(3.2,4.1),end=(4.0,4.0),steps=5]")
    traj = gen.generate(np.zeros(2))
    q_pos, _ = start_state(thesis, "position", traj, OBJECTIVES.create("potential"), True)
    q, qd = start_state(thesis, "velocity", traj, OBJECTIVES.create("kinetic"), True)
    np.testing.assert_allclose(q, q_pos)
    a = thesis.constraint_jacobian(q)
    np.testing.assert_allclose(a @ qd, np.concatenate([traj.xd[0], np.zeros(4)]), atol=1e-12)


def test_anywhere_without_a_reference_assembles_the_initial_configuration():
    model = MANIPULATORS.create("planar-nr")
    gen = TRAJECTORIES.create("line[start=(0.3,1.9),end=(0.5,1.5),steps=5]")
    traj = gen.generate(model.task(model.initial_configuration()))
    q, _ = start_state(model, "position", traj, OBJECTIVES.create("potential"), True)
    np.testing.assert_allclose(model.task(q), [0.3, 1.9], atol=1e-10)
    unreachable = TRAJECTORIES.create("line[start=(4,6),steps=5]").generate(np.zeros(2))
    with pytest.raises(RuntimeError, match="cannot be closed"):
        start_state(model, "position", unreachable, OBJECTIVES.create("potential"), True)


def test_testing_kit_starts_where_a_scenario_starts(thesis, monkeypatch):
    from rrbench import testing
    from rrbench.run import scenario

    calls = []
    real = scenario.start_state

    def spy(model, level, trajectory, *args, **kwargs):
        calls.append((model, level))
        return real(model, level, trajectory, *args, **kwargs)

    monkeypatch.setattr(scenario, "start_state", spy)
    testing.check_method(METHODS.get("pseudoinverse"), model=thesis, level="velocity")
    assert calls and all(call == (thesis, "velocity") for call in calls)


def test_scenario_from_anywhere_starts_on_the_reference(tmp_path):
    scenario = Scenario(
        THESIS, "line[start=(3.2,4.1),end=(3.4,4.0),steps=4]", "position", "potential", "slsqp", 0
    )
    steps, summary = run_scenario(scenario, reference_cache=tmp_path)
    assert summary["status"] == "ok", summary.get("reason")
    assert abs(steps["optimality_gap"][0]) < 1e-6


# -- suites -------------------------------------------------------------------------------
def test_every_suite_loads_with_canonical_instances():
    assert {"basin-switch", "singular", "limits", "random"} <= set(suites.names())
    for name in suites.names():
        suite = suites.get(name)
        assert suite.description and suite.instances and suite.grids
        for inst in suite.instances:
            assert TRAJECTORIES.create(inst.trajectory).identity == inst.trajectory
            assert MANIPULATORS.create(inst.manipulator).identity == inst.manipulator


def test_suite_config_runs_every_instance_and_its_toml_is_the_same():
    suite = suites.get("basin-switch")
    config = parse_config(suite.config(), source="suite:basin-switch")
    trajectories = {s.trajectory for s in config.scenarios}
    assert trajectories == {i.trajectory for i in suite.instances}
    methods = {s.method for s in config.scenarios}
    assert {"slsqp", "reference-global", "hybrid-ga", "slsqp-multistart"} <= methods
    again = parse_config(tomllib.loads(suite.config_text()), source="x")
    assert again.scenarios == config.scenarios


def test_suite_in_a_grid_expands_per_manipulator():
    data = {
        "grid": [
            {
                "manipulators": [THESIS, "planar-nr"],
                "trajectories": ["suite:singular", "line[steps=3]"],
                "levels": ["velocity"],
                "objectives": ["kinetic"],
                "methods": ["pseudoinverse"],
            }
        ]
    }
    config = parse_config(data)
    singular = suites.get("singular")
    for man in (THESIS, "planar-nr"):
        got = [s.trajectory for s in config.scenarios if s.manipulator == man]
        assert got == [*singular.trajectories(man), "line[steps=3]"]


def test_unknown_suite_and_suite_without_the_model_are_config_errors():
    grid = {"levels": ["position"], "objectives": ["potential"], "methods": ["slsqp"]}
    with pytest.raises(ConfigError, match="unknown suite"):
        parse_config({"grid": [{**grid, "manipulators": [THESIS], "trajectories": ["suite:x"]}]})
    with pytest.raises(ConfigError, match="no instance on"):
        parse_config(
            {"grid": [{**grid, "manipulators": ["3-rprr"], "trajectories": ["suite:limits"]}]}
        )


def test_cli_suite_and_config_together_is_a_user_error(tmp_path, capsys):
    assert main(["run", "cfg.toml", "--suite", "random", "--out", str(tmp_path)]) == 2
    assert "--suite" in capsys.readouterr().err
    assert main(["run", "--suite", "nope", "--out", str(tmp_path)]) == 2


def test_cli_lists_the_suites(capsys):
    assert main(["list", "suites"]) == 0
    out = capsys.readouterr().out
    for name in suites.names():
        assert name in out


def test_basin_switch_instance_still_switches(tmp_path):
    """Warm-started slsqp ends >= 1 % above the framework's reference on the path."""
    suite = suites.get("basin-switch")
    inst = suite.instances[0]
    scenario = Scenario(inst.manipulator, inst.trajectory, "position", "potential", "slsqp", 0)
    steps, summary = run_scenario(scenario, reference_cache=tmp_path)
    gap = np.asarray(steps["optimality_gap"])
    assert abs(gap[0]) < 1e-6  # it starts on the global optimum ...
    assert np.nanmax(gap) >= 1e-2  # ... and a basin switch leaves it behind
    assert np.nanmax(gap) == pytest.approx(inst.found["max_gap"], rel=1e-6)
    assert suite.search["found"] >= len(suite.instances)


def test_limits_instance_has_its_optimum_on_a_stroke_limit(thesis):
    inst = suites.get("limits").instances[0]
    gen = TRAJECTORIES.create(inst.trajectory)
    traj = gen.generate(thesis.task(thesis.initial_configuration()))
    q, _ = start_state(thesis, "position", traj, OBJECTIVES.create("potential"), True)
    gap = np.minimum(q - thesis.lower, thesis.upper - q)
    on = {thesis.joint_names[j] for j in np.flatnonzero(gap <= 1e-6)}
    assert on and on <= set(inst.found["on_limit"])


def test_data_files_are_what_the_scripts_write():
    """The build script reproduces the committed singular suite (seeded)."""
    from rrbench.suites import build

    rng = np.random.default_rng([0, sorted(build.SUITES).index("singular")])
    instances = build.build_singular(rng)
    stored = json.loads((suites.DATA / "singular.json").read_text())["instances"]
    assert [i["trajectory"] for i in instances] == [i["trajectory"] for i in stored]


def test_singular_circles_touch_the_reach_of_planar_nr():
    model = MANIPULATORS.create("planar-nr")
    reach = model.params["n"] * model.params["link_length"]
    circles = [i for i in suites.get("singular").instances if i.trajectory.startswith("circle")]
    assert circles
    for inst in circles:
        traj = TRAJECTORIES.create(inst.trajectory).generate(np.zeros(2))
        radius = np.linalg.norm(traj.x, axis=1)
        k = int(np.argmax(radius))
        assert reach - 1e-5 <= radius[k] <= reach
        assert np.linalg.norm(traj.xd[k]) > 0.5 * np.max(np.linalg.norm(traj.xd, axis=1))
