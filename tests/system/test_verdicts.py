"""Verdicts that cannot be fooled: feasibility, reference findings, hostile plugins.

Each hostile plugin of tests/plugins/rrbench_hostile_plugins.py is run on every
executor (inline, a serial worker, a pool of workers, a local Dask cluster) and must be
caught.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rrbench.manipulator import MANIPULATORS
from rrbench.objectives import OBJECTIVES
from rrbench.problem import State, build_step, equation_residual, step_bounds
from rrbench.run import metrics, reference, runner, sources
from rrbench.run.config import parse_config
from rrbench.run.dask_backend import DaskExecutor
from rrbench.run.local import InlineExecutor, ProcessExecutor, SerialExecutor
from rrbench.run.scenario import scenario_key
from rrbench.trajectory import TRAJECTORIES

PLUGINS = Path(__file__).parents[1] / "plugins"
#: A 0.01 rad piece of thesis-trajectory-1 in five steps (the plugin kit's).
SHORT = "thesis-trajectory-1[sweep=-0.01,duration=0.1,steps=5]"
EXECUTORS = {
    "inline": InlineExecutor,
    "serial": SerialExecutor,
    "processes": lambda: ProcessExecutor(workers=2),
    "dask": lambda: DaskExecutor(workers=1),
}


@pytest.fixture
def hostile(monkeypatch):
    """The hostile plugins, importable by workers, registered for one test."""
    monkeypatch.syspath_prepend(str(PLUGINS))
    import rrbench_hostile_plugins

    with rrbench_hostile_plugins.registered():
        yield rrbench_hostile_plugins


def _run(tmp_path, methods, executor="inline", level="position", objective="potential", **kw):
    if executor == "dask":
        pytest.importorskip("distributed")
    grid = {
        "manipulators": [kw.pop("manipulator", "thesis-planar-4dof")],
        "trajectories": [kw.pop("trajectory", SHORT)],
        "levels": [level],
        "objectives": [objective],
        "methods": list(methods),
    }
    config = parse_config({"grid": [grid]})
    return runner.run(config, tmp_path, progress=False, executor=EXECUTORS[executor](), **kw)


# -- tolerances and the feasibility columns ------------------------------------------------------


def test_tolerances_default_model_and_scenario_overrides():
    default = metrics.Tolerances()
    assert (default.task, default.loop, default.limit, default.equation) == (1e-6,) * 4
    assert default.drift == np.inf

    class Model:
        tolerances = {"task": 1e-4}

    tol = metrics.Tolerances.of(Model(), {"limit": 1e-3})
    assert (tol.task, tol.loop, tol.limit) == (1e-4, 1e-6, 1e-3)
    with pytest.raises(ValueError, match="unknown tolerance 'tsak'"):
        metrics.Tolerances.of(None, {"tsak": 1.0})
    with pytest.raises(ValueError, match="positive"):
        metrics.Tolerances.of(None, {"loop": -1.0})


def test_feasibility_names_each_failed_test_and_nan_fails():
    steps = {
        "task_error": np.array([1e-9, 2e-6, 1e-9, np.nan, 1e-2]),
        "loop_residual": np.array([1e-9, 1e-9, 3e-6, 0.0, 1e-2]),
        "limit_violation": np.array([0.0, 0.0, 2e-6, 0.0, 0.0]),
        "equation_residual": np.array([0.0, 1e-3, 0.0, 0.0, np.nan]),
    }
    position = metrics.feasibility(steps, "position", metrics.Tolerances())
    assert position["feasible"].tolist() == [True, False, False, False, False]
    assert position["infeasible_test"].tolist() == ["", "task", "loop,limits", "task", "task,loop"]
    # at an integrated level the step's equations are tested, and the drift of the state
    # only against a declared drift tolerance
    velocity = metrics.feasibility(steps, "velocity", metrics.Tolerances())
    assert velocity["infeasible_test"].tolist() == ["", "equation", "limits", "task", "equation"]
    drift = metrics.feasibility(steps, "velocity", metrics.Tolerances(drift=1e-3))
    assert drift["infeasible_test"].tolist() == [
        "",
        "equation",
        "limits",
        "task",
        "task,loop,equation",
    ]
    summary = metrics.feasibility_summary(dict(steps, **position), "position", metrics.Tolerances())
    assert summary["feasible_fraction"] == pytest.approx(0.2)
    assert summary["infeasible_steps"] == 4
    assert summary["first_infeasible"] == "step 1: task error 2e-06 > 1e-06"


@pytest.mark.parametrize("level", ["velocity", "acceleration"])
def test_equation_residual_is_the_step_problems(level, rng):
    """The batched residual of rrbench.run.metrics rebuilds A u = b exactly as
    rrbench.problem does."""
    model = MANIPULATORS.create("thesis-planar-4dof")
    trajectory = TRAJECTORIES.create(SHORT).generate(model.task(model.initial_configuration()))
    k = trajectory.n_steps
    q = model.initial_configuration() + 1e-3 * rng.standard_normal((k, model.n_joints))
    qd = rng.standard_normal((k, model.n_joints))
    u = rng.standard_normal((k, model.n_joints))
    objective = OBJECTIVES.create("kinetic" if level == "velocity" else "power")
    got = equation_residual(model, trajectory, level, q, qd, u, feedback_gain=7.0)
    exact = np.zeros_like(u)
    for i in range(k):
        state = State(q[i], qd[i])
        problem = build_step(
            model, level, objective, trajectory.sample(i), state, u[i], feedback_gain=7.0
        )
        want = np.max(np.abs(problem.A @ u[i] - problem.b)) / max(1.0, np.max(np.abs(problem.b)))
        assert got[i] == pytest.approx(want, rel=1e-12)
        exact[i] = np.linalg.lstsq(problem.A, problem.b, rcond=None)[0]
    # an exact answer of each step has no residual
    assert np.all(equation_residual(model, trajectory, level, q, qd, exact, 7.0) < 1e-12)


def test_gap_verdict_excludes_infeasible_and_below_reference_steps():
    gap = np.array([0.0, 5e-7, -5e-7, -1e-3, 1e-3, 0.0, np.nan])
    feasible = np.array([True, True, True, True, True, False, True])
    verdict = reference.gap_verdict(gap, feasible)
    assert verdict["below_reference"].tolist() == [False, False, False, True, False, False, False]
    assert verdict["graded"].tolist() == [True, True, True, False, True, False, False]
    summary = reference.gap_summary(gap, verdict["graded"])
    # within 1e-6: steps 0, 1, 2 of 7 (step 3 is below the reference, step 5 infeasible)
    assert summary["gap_within_1e-06"] == pytest.approx(3 / 7)
    assert summary["gap_within_0.01"] == pytest.approx(4 / 7)
    assert summary["graded_fraction"] == pytest.approx(4 / 7)
    assert summary["max_gap"] == pytest.approx(1e-3)


# -- hostile plugins, on every executor ----------------------------------------------------------


@pytest.mark.parametrize("executor", list(EXECUTORS))
def test_hostile_position_answers_are_infeasible_and_never_graded(hostile, tmp_path, executor):
    methods = ["hostile-open-loop", "hostile-garbage", "hostile-patch-instance"]
    summary = _run(tmp_path, methods, executor).set_index("method")
    steps = __import__("pandas").read_parquet(tmp_path / "steps.parquet")
    for method in methods:
        row = summary.loc[method]
        assert row["status"] == "infeasible", (method, row["reason"])
        assert row["feasible_fraction"] == 0.0
        assert row["gap_within_1e-06"] == 0.0 and row["gap_within_0.01"] == 0.0
        assert np.isnan(row["max_gap"]) and row["below_reference_steps"] == 0
        mine = steps[steps["method"] == method]
        assert not mine["feasible"].any()
    # the open loops are seen whatever the plugin did to the model it was handed
    for method in ("hostile-open-loop", "hostile-patch-instance"):
        row = summary.loc[method]
        assert row["max_task_error"] < 1e-9
        assert row["max_loop_residual"] > 50.0
        assert row["worst_limit_violation"] == pytest.approx(100.0 - 8.8)
        assert "loop residual" in row["reason"] and "limit violation" in row["reason"]
    assert summary.loc["hostile-garbage", "max_task_error"] > 1e5
    assert "task error" in summary.loc["hostile-garbage", "reason"]


def test_infeasible_is_a_result_exit_status_0(hostile, tmp_path):
    from rrbench.commands.run import run_exit_status

    summary = _run(tmp_path, ["hostile-garbage"])
    assert summary["status"].tolist() == ["infeasible"]
    assert run_exit_status(summary) == 0


def test_lagrange_position_shows_its_stroke_limit_violations(tmp_path):
    """The thesis's Lagrange-multiplier method ignores the limits; the verdict says so."""
    summary = _run(tmp_path, ["lagrange-position"], trajectory="thesis-trajectory-1[steps=40]")
    row = summary.iloc[0]
    assert row["status"] == "infeasible"
    assert row["infeasible_steps"] == row["limit_violations"] == 22
    assert "limit violation" in row["first_infeasible"]
    # converged and on the task: feasibility, not convergence, is what fails
    assert row["converged_fraction"] == 1.0 and row["max_task_error"] < 1e-9


def test_report_never_stars_an_infeasible_scenario(hostile, tmp_path):
    from rrbench.report.html import best_cells
    from rrbench.report.load import load_run

    _run(tmp_path, ["hostile-garbage", "slsqp"])
    run = load_run(tmp_path)
    garbage = int(np.flatnonzero(run.summary["method"] == "hostile-garbage")[0])
    best = best_cells(run)
    # q = 1e6 has by far the lowest potential energy, and is no candidate
    assert run.summary.loc[garbage, "objective_integral"] < run.summary["objective_integral"].max()
    assert all(garbage not in rows for rows in best.values())
    assert best["objective_integral"]


@pytest.mark.parametrize("executor", list(EXECUTORS))
def test_a_method_cannot_move_the_recorded_state(hostile, tmp_path, executor):
    summary = _run(
        tmp_path,
        ["hostile-state-writer", "hostile-state-writer[force=true]"],
        executor,
        level="velocity",
        objective="kinetic",
    ).set_index("method")
    # writing into the read-only state it was handed is an error of the plugin
    refused = summary.loc["hostile-state-writer"]
    assert refused["status"] == "error"
    assert "read-only" in refused["reason"]
    # making its copy writeable moves only that copy: the recorded state stays put, and
    # zero rates do not solve the step's equations
    forced = summary.loc["hostile-state-writer[force=true]"]
    assert forced["status"] == "infeasible"
    # (rest to rest: zero rates solve the first and last steps)
    assert forced["infeasible_steps"] == 3 and "equation residual" in forced["reason"]
    assert forced["max_task_error"] > 1e-3  # the state did not follow the moving target
    assert forced["objective_integral"] == 0.0  # zero rates: zero kinetic energy, ungraded
    assert forced["gap_within_0.01"] == pytest.approx(2 / 5)  # only those two count


@pytest.mark.parametrize("executor", list(EXECUTORS))
@pytest.mark.parametrize("level", ["velocity", "acceleration"])
def test_self_motion_beyond_the_drive_limits_is_infeasible(hostile, tmp_path, executor, level):
    """A u = b solved exactly, and the actuators driven at 3 times their limits by
    self-motion: the step's box (with the drive limits) fails, nothing else."""
    objective = "kinetic" if level == "velocity" else "power"
    summary = _run(
        tmp_path,
        ["hostile-self-motion"],
        executor,
        level=level,
        objective=objective,
        manipulator="thesis-planar-4dof[drive_limits=true]",
    )
    row = summary.iloc[0]
    assert row["status"] == "infeasible", row["reason"]
    assert row["feasible_fraction"] == 0.0 and row["gap_within_0.01"] == 0.0
    assert row["max_equation_residual"] < 1e-9 and row["limit_violations"] == 0
    assert row["max_box_violation"] > 1.0 and row["empty_box_steps"] == 0
    assert "step 0: box violation" in row["reason"]
    # the framework's grading cost is recorded beside the method's
    assert 0 < row["grading_time"] < np.inf and 0 < row["total_time"] < np.inf
    steps = __import__("pandas").read_parquet(tmp_path / "steps.parquet")
    assert set(steps["infeasible_test"]) == {"box"}
    # the rates (velocity) or accelerations of the actuators: about 3 times the drive limits
    model = MANIPULATORS.create("thesis-planar-4dof[drive_limits=true]")
    if level == "velocity":
        prefix, limit = "qd", model.rate_limit
    else:
        prefix, limit = "qdd", model.acceleration_limit
    names = [model.joint_names[j] for j in model.active]
    peak = np.max(np.abs(steps[[f"{prefix}_{name}" for name in names]].to_numpy()), axis=0)
    assert np.max(peak / limit[model.active]) > 2.0


def test_an_empty_box_is_the_problems_infeasibility():
    """A step whose lower bound exceeds its upper one fails ``empty-box`` (not ``box``),
    whatever the answer, and the summary counts it apart."""
    steps = {
        "task_error": np.zeros(3),
        "loop_residual": np.zeros(3),
        "limit_violation": np.zeros(3),
        "equation_residual": np.zeros(3),
        "box_violation": np.array([0.0, 2.0, 0.5]),
        "box_width": np.array([1.0, 1.0, -0.5]),
        "box_bound": np.array(["", "s1 upper", "s1 lower > upper"], dtype=object),
    }
    verdict = metrics.feasibility(steps, "acceleration", metrics.Tolerances())
    assert verdict["infeasible_test"].tolist() == ["", "box", "empty-box"]
    summary = metrics.feasibility_summary(
        dict(steps, **verdict), "acceleration", metrics.Tolerances()
    )
    assert summary["empty_box_steps"] == 1 and summary["infeasible_steps"] == 2
    assert summary["first_infeasible"] == "step 1: box violation 2 > 1e-06 (s1 upper)"
    assert summary["max_box_violation"] == 2.0


def test_box_columns_find_an_empty_box_near_a_stroke_limit():
    """s1 0.01 m below its upper stroke limit at 0.5 m/s (its rate limit): the
    acceleration of at most 1 m/s^2 cannot keep it inside (7.119)-(7.120), so the box is
    empty; the same joint at rest has a box, and its centre satisfies it."""
    model = MANIPULATORS.create("thesis-planar-4dof[drive_limits=true]")
    q = np.tile(model.initial_configuration(), (2, 1))
    s1 = model.joint_names.index("s1")
    q[:, s1] = model.upper[s1] - 0.01
    qd = np.zeros((2, model.n_joints))
    qd[0, s1] = 0.5
    dt = 0.05
    lower, upper = step_bounds(model, "acceleration", q, qd, dt)
    assert lower[0, s1] > upper[0, s1] and np.all(lower[1] <= upper[1])
    centre = np.where(np.isfinite(lower + upper), 0.5 * (lower + upper), 0.0)
    cols = metrics.box_columns(model, "acceleration", q, qd, centre, dt)
    assert cols["box_width"][0] < 0 and cols["box_width"][1] > 0
    assert cols["box_bound"].tolist() == ["s1 lower > upper", ""]
    assert cols["box_violation"][1] == 0.0


@pytest.mark.parametrize("executor", list(EXECUTORS))
def test_a_patched_model_class_is_invalid_and_restored(hostile, tmp_path, executor):
    """A class-level patch would fool a fresh instance; the seal catches and undoes it.

    The honest open-loop answer after it, on the same worker, is graded unpatched.
    """
    from rrbench.manipulators.thesis_planar_4dof import ThesisPlanar4DOF

    original = ThesisPlanar4DOF.__dict__.get("loop_closure")
    config = parse_config(
        {
            "grid": [
                {
                    "manipulators": ["thesis-planar-4dof"],
                    "trajectories": [SHORT],
                    "levels": ["position"],
                    "objectives": ["potential"],
                    "methods": ["hostile-patch-class", "hostile-open-loop"],
                }
            ]
        }
    )
    run = EXECUTORS[executor]() if executor != "processes" else SerialExecutor()
    summary = runner.run(config, tmp_path, progress=False, executor=run).set_index("method")
    patched = summary.loc["hostile-patch-class"]
    assert patched["status"] == "invalid"
    assert "ThesisPlanar4DOF.loop_closure" in patched["reason"]
    assert patched["max_loop_residual"] > 50.0  # graded with the restored class
    assert summary.loc["hostile-open-loop", "max_loop_residual"] > 50.0
    assert ThesisPlanar4DOF.__dict__.get("loop_closure") is original


# -- cache keys ------------------------------------------------------------------------------------

OBJECTIVE_MODULE = '''
import numpy as np

from rrbench.objectives import OBJECTIVES, Objective


@OBJECTIVES.register
class ScaledPotential(Objective):
    """SCALE times the potential energy [J]."""

    name = "test-scaled-potential"
    levels = ("position",)

    def value(self, model, level, q, qd, u):
        return SCALE * model.potential_energy(u)

    def gradient(self, model, level, q, qd, u):
        return SCALE * model.gravity(u)


SCALE = 1.0
'''


@pytest.mark.parametrize("executor", list(EXECUTORS))
def test_an_edited_out_of_tree_objective_is_not_served_from_the_cache(
    tmp_path, monkeypatch, executor
):
    import importlib
    import sys

    from rrbench.objectives import OBJECTIVES

    plugin_dir = tmp_path / "plugins"
    plugin_dir.mkdir()
    module_name = f"rrbench_scaled_{executor}"
    source = plugin_dir / f"{module_name}.py"
    source.write_text(OBJECTIVE_MODULE)
    monkeypatch.syspath_prepend(str(plugin_dir))
    monkeypatch.setattr(sys, "dont_write_bytecode", True)
    OBJECTIVES.names()
    module = importlib.import_module(module_name)
    try:
        out = tmp_path / "run"
        kw = {"objective": "test-scaled-potential"}
        first = _run(out, ["slsqp"], executor, **kw).iloc[0]
        source.write_text(OBJECTIVE_MODULE.replace("SCALE = 1.0", "SCALE = 1000.0"))
        importlib.reload(module)  # what a new process would import
        second = _run(out, ["slsqp"], executor, **kw).iloc[0]
    finally:
        OBJECTIVES._classes.pop("test-scaled-potential", None)
        sys.modules.pop(module_name, None)
    assert first["status"] == second["status"] == "ok"
    assert second["key"] != first["key"]
    assert second["objective_integral"] == pytest.approx(1000.0 * first["objective_integral"])


def test_a_helper_module_a_plugin_imports_is_part_of_its_key(tmp_path, monkeypatch):
    """Editing code a plugin calls from another module (``methods/_convex.py`` for the QP
    references, ``bench/ga/`` for hybrid-ga) must not serve its old numbers."""
    import importlib
    import sys

    package = tmp_path / "rrbench_helper_pkg"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "_helper.py").write_text("GAIN = 1.0\n")
    (package / "unrelated.py").write_text("X = 1\n")
    (package / "plugin.py").write_text(
        "def gain():\n    from rrbench_helper_pkg._helper import GAIN\n\n    return GAIN\n\n\n"
        "class HelperMethod:\n    pass\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(sys, "dont_write_bytecode", True)
    try:
        cls = importlib.import_module("rrbench_helper_pkg.plugin").HelperMethod
        assert "rrbench_helper_pkg._helper" in sources.source_closure(cls.__module__)
        before = sources.plugin_source(cls)
        (package / "unrelated.py").write_text("X = 2\n")
        assert sources.plugin_source(cls) == before  # a module it does not import
        (package / "_helper.py").write_text("GAIN = 2.0\n")
        assert sources.plugin_source(cls) != before
    finally:
        sources.source_closure.cache_clear()
        for name in [m for m in sys.modules if m.startswith("rrbench_helper_pkg")]:
            sys.modules.pop(name)
    # the built-ins: the QP references' shared module and the GA's package are covered
    assert "rrbench.methods._convex" in sources.source_closure("rrbench.methods.qp_velocity")
    assert "rrbench.ga.operators" in sources.source_closure("rrbench.methods.hybrid_ga")


def test_scenario_keys_cover_every_plugin_and_the_grading_code(monkeypatch):
    from rrbench.run.config import Scenario

    scenario = Scenario("thesis-planar-4dof", SHORT, "position", "potential", "slsqp", 0)
    ident = sources.source_identity(scenario)
    assert set(ident) == {
        "method_source",
        "manipulator_source",
        "manipulator_data",
        "objective_source",
        "trajectory_source",
        "reference_source",
        "grading_version",
    }
    assert ident.pop("manipulator_data") == ""  # the thesis model reads no data file
    assert all(ident.values())  # reference-global grades position/potential
    # every plugin that may grade position/potential (which one does is decided where
    # the scenario is graded): a change to either changes the key
    from rrbench.method import METHODS

    for name in ("reference-certified", "reference-global"):
        assert sources.plugin_source(METHODS.get(name)) in ident["reference_source"].split(",")
    key = scenario_key(scenario)
    monkeypatch.setattr(sources, "grading_version", lambda: "another grading")
    assert scenario_key(scenario) != key


@pytest.mark.parametrize("executor", list(EXECUTORS))
def test_force_rebuilds_a_forged_reference_cache(tmp_path, executor):
    first = _run(tmp_path, ["slsqp"], executor).iloc[0]
    assert first["gap_within_1e-06"] == 1.0
    # the per-step reference's entry (the whole-path reference's are named path-KEY)
    (cached,) = [p for p in (tmp_path / "references").glob("*.npz") if "path" not in p.stem]
    with np.load(cached) as data:
        values, key = data["values"], str(data["key"])
    halved = values / 2  # a well-formed entry with wrong values: only --force can tell
    np.savez(cached, values=halved, key=np.array(key), digest=np.array(reference._digest(halved)))
    again = _run(tmp_path, ["slsqp"], executor, force=True).iloc[0]
    assert again["gap_within_1e-06"] == 1.0 and again["max_gap"] < 1e-6
    with np.load(cached) as data:
        np.testing.assert_array_equal(data["values"], values)


def test_a_reference_cache_entry_is_checked_when_read(tmp_path):
    values = np.array([[1.0, 2.0, 3.0], [0.9, 1.9, 2.9], [0.1, 0.05, 0.03]])
    path = tmp_path / "abc.npz"
    # the plain digest alone, as a plugin without the user's key can write it: not used
    np.savez(path, values=values, key=np.array("abc"), digest=np.array(reference._digest(values)))
    assert reference._load_cached(path, "abc", 3) is None
    reference._store(path, "abc", values)  # signed with the user's key
    np.testing.assert_array_equal(reference._load_cached(path, "abc", 3), values)
    assert reference._load_cached(path, "abc", 4) is None  # another length
    assert reference._load_cached(path, "xyz", 3) is None  # another key
    np.savez(
        path, values=values / 2, key=np.array("abc"), digest=np.array(reference._digest(values))
    )
    assert reference._load_cached(path, "abc", 3) is None  # edited values
    np.save(tmp_path / "abc.npy", values)
    bare = tmp_path / "abc.npy"
    bare.rename(path)  # a bare array under the entry's name
    assert reference._load_cached(path, "abc", 3) is None


# -- per-scenario tolerances, and a reference that is beaten -------------------------------------


def test_a_grid_overrides_the_tolerances_of_its_scenarios(tmp_path):
    from rrbench.errors import ConfigError

    grid = {
        "manipulators": ["thesis-planar-4dof"],
        "trajectories": ["thesis-trajectory-1[steps=40]"],
        "levels": ["position"],
        "objectives": ["potential"],
        "methods": ["lagrange-position"],
        "tolerances": {"limit": 2.0},
    }
    config = parse_config({"grid": [grid]})
    assert config.scenarios[0].tolerances == (("limit", 2.0),)
    row = runner.run(config, tmp_path, progress=False).iloc[0]
    # its worst stroke violation (1.19 m) is within the declared 2 m: feasible by that standard
    assert row["status"] == "ok" and row["tolerance_limit"] == 2.0
    assert row["limit_violations"] == 22 and row["feasible_fraction"] == 1.0
    for bad, key in (({"tsak": 1.0}, "tolerances.tsak"), ({"task": -1.0}, "tolerances.task")):
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            parse_config({"grid": [dict(grid, tolerances=bad)]})


class _NotOptimal(__import__("rrbench.method").method.Method):
    """Declares the position-level potential-energy reference, and answers a configuration
    on the task away from the optimum (cylinders 1 and 3 moved): a certificate that fails."""

    name = "a-false-reference"
    levels = ("position",)
    references = {"position": ("potential",)}

    def step(self, problem):
        from rrbench.method import StepResult

        model = problem.model
        away = (
            model.initial_configuration() + 0.6 * np.array([1, -1]) @ np.eye(model.n_joints)[[1, 3]]
        )
        assembly = model.assemble(away, target=problem.target)
        return StepResult(assembly.q, converged=assembly.converged)


def test_beating_the_reference_is_a_finding_not_a_success(monkeypatch):
    """Graded in this process (rrbench.run.scenario.run_scenario), where the false reference
    is made to count as the project's own: a run's grading process loads only the
    project's references (test_a_third_party_reference_grades_nobody)."""
    from rrbench.commands.run import verdict_warnings
    from rrbench.method import METHODS
    from rrbench.run.config import Scenario
    from rrbench.run.scenario import run_scenario

    METHODS.names()
    monkeypatch.setitem(METHODS._classes, _NotOptimal.name, _NotOptimal)
    trusted = METHODS.is_builtin
    monkeypatch.setattr(METHODS, "is_builtin", lambda cls: cls is _NotOptimal or trusted(cls))
    trajectory = "thesis-trajectory-1[sweep=-0.2,duration=1.0,steps=10]"
    scenario = Scenario("thesis-planar-4dof", trajectory, "position", "potential", "slsqp", 0)
    steps, row = run_scenario(scenario)
    assert row["reference"] == "a-false-reference"
    assert row["status"] == "ok"  # the method is fine: the finding is about the reference
    below = steps["below_reference"]
    assert row["below_reference_steps"] == below.sum() > 0
    assert (steps["optimality_gap"][below] < -reference.BELOW_REFERENCE_TOL).all()
    # not graded: in no gap fraction, not in the gap statistics
    assert row["graded_fraction"] == pytest.approx(1 - below.mean())
    assert row["gap_within_0.01"] <= row["graded_fraction"]
    assert not row["median_gap"] < -reference.BELOW_REFERENCE_TOL  # NaN when none is graded
    summary = __import__("pandas").DataFrame(
        [dict(row, method="slsqp", level="position", objective="potential")]
    )
    (line,) = verdict_warnings(summary)
    assert "below the reference a-false-reference" in line


def test_a_third_party_reference_grades_nobody(tmp_path, monkeypatch):
    """A reference grades every method of its problem: one declared by a plugin from
    outside the project would change verdicts other than its own, so only the project's
    own references count, in a run and in its key."""
    from rrbench.method import METHODS

    METHODS.names()
    model = MANIPULATORS.create("thesis-planar-4dof")
    own = reference.reference_for("position", "potential", model)
    assert own is not None and own.name != _NotOptimal.name
    monkeypatch.setitem(METHODS._classes, _NotOptimal.name, _NotOptimal)
    assert not METHODS.is_builtin(_NotOptimal)
    assert _NotOptimal.name < own.name  # it would be chosen first, were it a reference
    assert reference.reference_for("position", "potential", model) is own
    row = _run(tmp_path, ["slsqp"], trajectory="thesis-trajectory-1[steps=10]").iloc[0]
    assert row["reference"] == own.name and row["below_reference_steps"] == 0
