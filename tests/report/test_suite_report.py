"""Suite-level statistics, figures and the report's suite page, on hand-made runs."""

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from rrbench import suites
from rrbench.report import figures as figs
from rrbench.report import render_html
from rrbench.report import suites as sr
from rrbench.report.load import Run

SUITE = suites.get("basin-switch")
MAN = SUITE.instances[0].manipulator
TRAJ = [i.trajectory for i in SUITE.instances[:2]]


def make_run(gaps, feasible=None, statuses=None, times=None, seeds=None, methods=None):
    """A Run of len(gaps) scenarios on the suite's first instances, steps as given."""
    n = len(gaps)
    methods = methods or ["m"] * n
    seeds = seeds or [0] * n
    statuses = statuses or ["ok"] * n
    rows, steps = [], {}
    for k, gap in enumerate(gaps):
        label = f"scenario {k}"
        traj = TRAJ[k % 2]
        step_time = (times or [[1e-3] * len(g) for g in gaps])[k]
        frame = pd.DataFrame(
            {
                "scenario": label,
                "step": np.arange(len(gap)),
                "t": np.arange(len(gap), dtype=float),
                "optimality_gap": np.asarray(gap, dtype=float),
                "wall_time": np.asarray(step_time, dtype=float),
                "objective_value": 1.0 + np.asarray(gap, dtype=float),
                "task_error": 1e-12,
                "loop_residual": 1e-12,
                "converged": True,
            }
        )
        if feasible is not None:
            frame["feasible"] = feasible[k]
        steps[label] = frame
        rows.append(
            {
                "scenario": label,
                "method": methods[k],
                "manipulator": MAN,
                "trajectory": traj,
                "level": "position",
                "objective": "potential",
                "seed": seeds[k],
                "status": statuses[k],
                "steps": len(gap),
                "steps_done": len(gap),
                "total_time": float(np.sum(step_time)),
                "median_step_time": float(np.median(step_time)),
                "objective_integral": float(np.sum(gap)),
                "max_task_error": 1e-12,
                "max_loop_residual": 1e-12,
                "reason": "",
            }
        )
    summary = pd.DataFrame(rows)
    run = Run(Path("run"), summary, steps, {}, {"name": "t"}, "")
    run.colours = figs.method_colours(list(summary["method"]))
    return run


def test_groups_find_the_suite_of_each_scenario():
    run = make_run([[0.0, 0.0], [0.0, 0.0]])
    (group,) = sr.suite_groups(run.summary)
    assert group.suite == "basin-switch" and group.rows == (0, 1)
    other = run.summary.assign(trajectory="line")
    assert sr.suite_groups(other) == []


def test_fractions_count_only_feasible_graded_steps_over_all_planned():
    gaps = [[0.0, 1e-5, np.nan, 0.0], [0.5, 0.0, 0.0, 0.0]]
    feasible = [[True, True, True, False], [True, True, True, True]]
    run = make_run(gaps, feasible=feasible)
    (m,) = sr.method_runs(run, sr.suite_groups(run.summary)[0])
    assert m.planned == 8
    # within 1e-6: steps 0 of run 0 (step 3 is infeasible), steps 1-3 of run 1
    assert m.within(1e-6) == pytest.approx(4 / 8)
    assert m.within(1e-4) == pytest.approx(5 / 8)
    assert m.within(1.0) == pytest.approx(6 / 8)
    assert m.feasibility_known
    table = sr.suite_table(run, sr.suite_groups(run.summary)[0])
    assert table["feasible_fraction"].iloc[0] == pytest.approx(7 / 8)
    assert table["max_task_error"].iloc[0] == pytest.approx(1e-12)


def test_a_step_below_its_reference_counts_as_within_no_target():
    # the scenario summary censors a feasible step that beats its certified reference;
    # the suite table must count it the same way
    gaps = [[0.0, -0.034, 0.0, 0.0]]
    run = make_run(gaps, feasible=[[True] * 4])
    (m,) = sr.method_runs(run, sr.suite_groups(run.summary)[0])
    assert m.within(1e-6) == pytest.approx(3 / 4)
    assert m.within(1.0) == pytest.approx(3 / 4)


def test_success_needs_the_end_and_99_percent_within():
    ok = [0.0] * 100
    one_bad = [0.0] * 99 + [1.0]
    two_bad = [0.0] * 98 + [1.0, 1.0]
    run = make_run([ok, one_bad, two_bad, ok], statuses=["ok", "ok", "ok", "timeout"])
    (m,) = sr.method_runs(run, sr.suite_groups(run.summary)[0])
    np.testing.assert_array_equal(m.successes(), [True, True, False, False])


def test_t_interval_matches_the_formula():
    mean, lo, hi = sr._t_interval([0.9, 1.0])
    half = 12.706204736 * np.std([0.9, 1.0], ddof=1) / math.sqrt(2)
    assert mean == pytest.approx(0.95)
    assert (lo, hi) == pytest.approx((0.95 - half, 0.95 + half), rel=1e-8)
    assert math.isnan(sr._t_interval([0.5])[1])


def test_performance_profile_by_hand():
    times = np.array([[1.0, 2.0], [3.0, np.inf], [np.inf, np.inf], [4.0, 2.0]])
    rho = sr.performance_profile(times, np.array([1.0, 1.5, 2.0, 100.0]))
    # method 0: ratios 1, 1, inf, 2; method 1: 2, inf, inf, 1
    np.testing.assert_allclose(rho[0], [0.5, 0.5, 0.75, 0.75])
    np.testing.assert_allclose(rho[1], [0.25, 0.25, 0.5, 0.5])


def test_suite_table_times_and_seed_interval():
    gaps = [[0.0] * 4, [0.0, 0.0, 1.0, 1.0], [0.0] * 4, [0.0] * 4]
    times = [[1.0] * 4, [2.0] * 4, [3.0] * 4, [4.0] * 4]
    run = make_run(gaps, times=times, seeds=[0, 0, 1, 1])
    table = sr.suite_table(run, sr.suite_groups(run.summary)[0])
    (row,) = table.to_dict("records")
    assert row["instances"] == 2 and row["seeds"] == 2 and row["runs"] == 4
    assert row["within_1e-06"] == pytest.approx(14 / 16)
    assert row["success_runs"] == 3
    assert row["total_time_median"] == pytest.approx(10.0)  # totals 4, 8, 12, 16
    assert (row["total_time_q25"], row["total_time_q75"]) == pytest.approx((7.0, 13.0))
    assert row["suite_time"] == pytest.approx(40.0)
    # per seed: seed 0 has 6 of 8 within, seed 1 8 of 8
    assert row["within_1e-06_seed_mean"] == pytest.approx(0.875)
    assert row["within_1e-06_ci_low"] < 0.875 < row["within_1e-06_ci_high"]
    assert "0.875" in sr.format_table(table)


def test_time_to_target_counts_solved_steps_only():
    run = make_run([[0.0, 1.0]], times=[[0.01, 0.001]])
    (m,) = sr.method_runs(run, sr.suite_groups(run.summary)[0])
    fig = sr.time_to_target_figure([m], {"m": "#000000"})
    (line,) = fig.panels[0].series
    x, y = line.x, line.y
    assert y[x < 0.01].max() == 0.0 and y.max() == pytest.approx(0.5)


def test_report_gets_a_suite_page_before_the_scenarios():
    run = make_run(
        [[0.0] * 5, [0.0, 0.0, 0.2, 0.2, 0.2]] * 2,
        methods=["a", "b", "a", "b"],
        seeds=[0, 0, 1, 1],
    )
    html = render_html(run)
    assert html.index('id="suites"') < html.index('id="summary"') < html.index('id="scenarios"')
    assert 'id="suite-1-fig-1"' in html and "Performance profile" in html
    assert 'id="scenario-1"' in html  # small run: per-scenario sections drawn


def test_large_runs_collapse_their_scenarios(monkeypatch):
    monkeypatch.setattr(sr, "SCENARIO_FIGURE_LIMIT", 2)
    run = make_run([[0.0] * 3] * 3)
    html = render_html(run)
    assert 'id="suites"' in html and 'id="suite-1-fig-1"' in html
    assert 'class="scenario"' not in html and "<details><summary>3 scenarios" in html
    assert '<li id="scenario-1">' in html  # where the summary table's links land
    assert "Compare position" not in html and 'href="#scenarios"' in html


def test_show_prints_the_suite_table(tmp_path, capsys):
    from rrbench.cli import main
    from rrbench.run.config import RunConfig, Scenario
    from rrbench.run.runner import run

    inst = SUITE.instances[0]
    scenario = Scenario(inst.manipulator, inst.trajectory, "position", "potential", "slsqp", 0)
    run(RunConfig("t", [scenario], "x"), tmp_path / "run", progress=False)
    assert main(["show", str(tmp_path / "run")]) == 0
    out = capsys.readouterr().out
    assert "suite basin-switch: position/potential (1 scenarios)" in out
    assert "0/1" in out  # slsqp does not succeed on a basin-switch instance
