"""``rrbench compare``: two real runs, a no-change compare, regressions caught, damaged files."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pandas as pd
import pytest

from rrbench.cli import main
from rrbench.method import METHODS, StepResult
from rrbench.methods.slsqp import SLSQP
from rrbench.report.compare import Thresholds, compare_runs, format_comparison
from rrbench.run import runner
from rrbench.run.config import parse_config

TRAJECTORY = "thesis-trajectory-1[duration=0.8,steps=8]"  # canonical order


class Regressing(SLSQP):
    """SLSQP that, when ``broken``, gives up at every other step (keeps the warm start)."""

    name = "test-regressing"
    parameters = dict(SLSQP.parameters)
    broken = False

    def step(self, problem):
        if self.broken and problem.step % 2 == 1:
            return StepResult(problem.u0, converged=False, message="gave up")
        return super().step(problem)


def _config(methods):
    return parse_config(
        {
            "grid": [
                {
                    "manipulators": ["thesis-planar-4dof"],
                    "trajectories": [TRAJECTORY],
                    "levels": ["position"],
                    "objectives": ["potential"],
                    "methods": methods,
                }
            ]
        }
    )


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Baseline A, a re-run B of the same config, and C where the method regressed."""
    METHODS.names()  # discover the built-ins first
    METHODS._classes["test-regressing"] = Regressing
    try:
        root = tmp_path_factory.mktemp("compare")
        methods = ["slsqp", "test-regressing"]
        runner.run(_config(methods), root / "a", progress=False)
        runner.run(_config(methods), root / "b", progress=False)
        Regressing.broken = True
        runner.run(_config([*methods, "slsqp[ftol=1e-12]"]), root / "c", progress=False)
    finally:
        Regressing.broken = False
        METHODS._classes.pop("test-regressing", None)
    return root


def test_no_change_compare_passes(runs, capsys):
    comparison = compare_runs(runs / "a", runs / "b", Thresholds(time_factor=float("inf")))
    assert len(comparison.common) == 2
    assert comparison.only_in_a == comparison.only_in_b == []
    for c in comparison.common:
        assert c.regressions == []
        assert not c.key_changed
        assert c.status == ("ok", "ok")
        assert c.objective_change == 0.0  # the runs are deterministic, bit for bit
        assert c.gaps["gap_within_1e-06"][0] == c.gaps["gap_within_1e-06"][1] == 1.0
        assert np.isfinite(c.time_ratio) and c.noise_band >= 0.05
    assert main(["compare", str(runs / "a"), str(runs / "b"), "--fail-on-regression",
                 "--time-factor", "inf"]) == 0  # fmt: skip
    # a run against itself passes with the default thresholds, time included
    assert main(["compare", str(runs / "a"), str(runs / "a"), "--fail-on-regression"]) == 0
    out = capsys.readouterr().out
    assert "0 regressed" in out


def test_regression_is_caught(runs, capsys):
    comparison = compare_runs(runs / "a", runs / "c")
    by_method = {c.identity["method"]: c for c in comparison.common}
    broken = by_method["test-regressing"]
    # unconverged (or, with the framework's feasibility verdict, infeasible)
    assert broken.status[0] == "ok" and broken.status[1] != "ok"
    assert any(r.startswith("status ok -> ") for r in broken.regressions)
    assert any(r.startswith("gap_within_1e-06") for r in broken.regressions)
    assert broken.objective_change != 0.0
    assert not [r for r in by_method["slsqp"].regressions if not r.startswith("time")]
    assert comparison.only_in_b == [
        f"slsqp[ftol=1e-12] | thesis-planar-4dof | {TRAJECTORY} | position/potential | seed 0"
    ]
    code = main(["compare", str(runs / "a"), str(runs / "c"), "--fail-on-regression",
                 "--time-factor", "inf"])  # fmt: skip
    out = capsys.readouterr().out
    assert code == 1
    assert "REGRESSED" in out and "only in B: slsqp[ftol=1e-12]" in out
    # without --fail-on-regression the comparison is only reported
    assert main(["compare", str(runs / "a"), str(runs / "c")]) == 0
    capsys.readouterr()
    # the reverse direction is an improvement for the repaired method: no regression there
    back = {c.identity["method"]: c for c in compare_runs(runs / "c", runs / "a").common}
    assert not [r for r in back["test-regressing"].regressions if not r.startswith("time")]


def _copy(src, dst):
    shutil.copytree(src, dst)
    return dst


def test_slower_beyond_the_noise_band_is_a_regression(runs, tmp_path):
    slow = _copy(runs / "a", tmp_path / "slow")
    steps = pd.read_parquet(slow / "steps.parquet")
    steps["wall_time"] *= 100.0
    steps["cpu_time"] *= 100.0
    steps.to_parquet(slow / "steps.parquet", index=False)
    comparison = compare_runs(runs / "a", slow)
    for c in comparison.common:
        assert c.time_ratio == pytest.approx(100.0)
        slower = any(r.startswith("time x100") for r in c.regressions)
        assert slower == (c.time_ratio > 1 + 2.0 * c.noise_band)
        assert slower or c.noise_band > 49  # eight steps may spread that much, not more
    ignored = compare_runs(runs / "a", slow, Thresholds(time_factor=float("inf")))
    assert ignored.regressed == []
    # the band: the per-step spread (IQR / median) of each run, combined, of the steadier
    # clock (wall or CPU time, the smaller band)
    a = pd.read_parquet(runs / "a" / "steps.parquet")
    bands = {}
    for clock in ("wall_time", "cpu_time"):
        q1, med, q3 = np.percentile(a[a["method"] == "slsqp"][clock].to_numpy(), [25, 50, 75])
        bands[clock] = max(0.05, np.hypot(1, 1) * (q3 - q1) / med)
    c = {c.identity["method"]: c for c in comparison.common}["slsqp"]
    assert c.noise_band == pytest.approx(bands[c.clock]) == pytest.approx(min(bands.values()))
    # wall time alone slower (waiting for a core): CPU time, if steadier, says it is not
    waited = _copy(runs / "a", tmp_path / "waited")
    steps = pd.read_parquet(waited / "steps.parquet")
    steps["wall_time"] *= 100.0
    steps.to_parquet(waited / "steps.parquet", index=False)
    for c in compare_runs(runs / "a", waited).common:
        assert c.time_ratio == pytest.approx(1.0 if c.clock == "cpu_time" else 100.0)


def test_changed_code_and_lost_feasibility_are_reported(runs, tmp_path):
    # "old": a run made before the framework recorded feasibility
    old = _copy(runs / "a", tmp_path / "old")
    steps = pd.read_parquet(old / "steps.parquet").drop(columns="feasible", errors="ignore")
    steps.to_parquet(old / "steps.parquet", index=False)
    summary = pd.read_parquet(old / "summary.parquet")
    summary = summary.drop(columns="feasible_fraction", errors="ignore")
    summary.to_parquet(old / "summary.parquet", index=False)
    # "other": the first scenario's code changed, and one step was judged infeasible
    other = _copy(old, tmp_path / "other")
    summary.loc[0, "key"] = "0" * 20
    summary.to_parquet(other / "summary.parquet", index=False)
    steps["feasible"] = True
    steps.loc[3, "feasible"] = False
    steps.to_parquet(other / "steps.parquet", index=False)
    comparison = compare_runs(old, other, Thresholds(time_factor=float("inf")))
    first = comparison.common[0]
    assert first.key_changed and not comparison.common[1].key_changed
    # the old run has no feasibility column: nothing to compare, so not a regression
    assert np.isnan(first.feasible_fraction[0]) and first.feasible_fraction[1] == 7 / 8
    assert comparison.regressed == []
    text = format_comparison(comparison, width=100)
    assert "(code changed)" in text
    assert all(len(line) <= 100 for line in text.splitlines() if not line.startswith(("A:", "B:")))
    # both runs judged: one feasible step lost is a regression
    base = _copy(other, tmp_path / "base")
    steps["feasible"] = True
    steps.to_parquet(base / "steps.parquet", index=False)
    lost = compare_runs(base, other, Thresholds(time_factor=float("inf")))
    assert [r for c in lost.common for r in c.regressions] == ["feasible steps 1 -> 0.875"]


def test_json_output(runs, capsys):
    assert main(["compare", str(runs / "a"), str(runs / "c"), "--json"]) == 0
    record = json.loads(capsys.readouterr().out)
    assert record["regressions"] >= 1
    assert len(record["common"]) == 2 and len(record["only_in_b"]) == 1
    row = record["common"][0]
    assert {"identity", "status", "objective_change", "gaps", "feasible_fraction"} <= set(row)
    assert len(row["feasible_fraction"]) == 2 and len(row["status"]) == 2


@pytest.mark.parametrize("damage", ["missing-summary", "truncated-steps", "not-a-directory"])
def test_damaged_or_missing_run_file_is_one_line_and_exit_2(runs, tmp_path, capsys, damage):
    run = _copy(runs / "a", tmp_path / "run")
    if damage == "missing-summary":
        (run / "summary.parquet").unlink()
        named = run / "summary.parquet"
    elif damage == "truncated-steps":
        data = (run / "steps.parquet").read_bytes()
        (run / "steps.parquet").write_bytes(data[: len(data) // 2])
        named = run / "steps.parquet"
    else:
        named = run = tmp_path / "nowhere"
    assert main(["compare", str(runs / "a"), str(run)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert str(named) in err


def test_bad_threshold_is_a_user_error(runs, capsys):
    assert main(["compare", str(runs / "a"), str(runs / "b"), "--max-gap-drop", "nan"]) == 2
    assert "--max-gap-drop" in capsys.readouterr().err


def _fails(a, b, capsys) -> str:
    code = main(["compare", str(a), str(b), "--fail-on-regression", "--time-factor", "inf"])
    out = capsys.readouterr().out
    assert code == 1, out
    return out


def test_fail_on_regression_fails_closed_on_a_dropped_scenario(runs, capsys):
    out = _fails(runs / "c", runs / "a", capsys)  # A's slsqp[ftol=1e-12] is not in B
    assert "dropped (only in A): slsqp[ftol=1e-12]" in out
    assert compare_runs(runs / "c", runs / "a").failed


def test_fail_on_regression_fails_closed_on_a_metric_lost_to_nan(runs, tmp_path, capsys):
    lost = _copy(runs / "a", tmp_path / "lost")
    summary = pd.read_parquet(lost / "summary.parquet")
    summary["gap_within_1e-06"] = np.nan
    summary["objective_integral"] = np.nan
    summary.to_parquet(lost / "summary.parquet", index=False)
    out = _fails(runs / "a", lost, capsys)
    assert "no value in B for objective integral, gap_within_1e-06" in out
    # the other way round (measured only in the new run) is not a regression
    assert main(["compare", str(lost), str(runs / "a"), "--fail-on-regression",
                 "--time-factor", "inf"]) == 0  # fmt: skip


def test_fail_on_regression_fails_closed_when_no_scenario_is_shared(runs, tmp_path, capsys):
    other = _copy(runs / "a", tmp_path / "other")
    summary = pd.read_parquet(other / "summary.parquet")
    summary["seed"] = 7
    summary.to_parquet(other / "summary.parquet", index=False)
    steps = pd.read_parquet(other / "steps.parquet")
    steps["seed"] = 7
    steps.to_parquet(other / "steps.parquet", index=False)
    out = _fails(runs / "a", other, capsys)
    assert "no scenario in common" in out
