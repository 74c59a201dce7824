"""Suite-level results: statistics over the instances, steps and seeds of a named suite.

The scenarios of a run that belong to a named suite (:mod:`rrbench.suites`; a scenario
belongs to a suite when its manipulator and trajectory are one of the suite's
instances) are read together, per (suite, level, objective) and method configuration.
Over all (instance, seed, step) triples of a method:

- fraction of steps within each target of ``GAP_TARGETS`` (1e-6, 1e-4, 1e-2): a step
  counts when the framework graded it, the gap (phi - phi_ref) / max(1, |phi_ref|)
  is at most the target and the step is feasible (the framework's ``feasible`` column
  where the run has it) and not below its reference by more than the tolerance
  (:func:`rrbench.run.reference.gap_verdict`, the scenario summary's rule); steps not run,
  not graded, infeasible or below their reference never count, and the denominator is
  every planned step (COCO's censoring);
- success per instance: a run (instance, seed) succeeds when it ran to its end and
  at least ``SUCCESS_FRACTION`` (99 %) of its planned steps are within 1e-6;
- feasible: the fraction of all planned steps the framework found feasible; the worst
  task error of any run (drift of an integrated level shows here, not in the gap, which
  grades each step at the state the method was in);
- time: total time and median step time of each run, their median and interquartile
  range across the runs (instances and seeds);
- across seeds (stochastic methods, several seeds): the fraction within 1e-6 of each
  seed over the whole suite, with a Student-t 95 % confidence interval of the mean.

Figures (per suite, level and objective): the COCO-style ECDF of the gap over every
(instance, step) pair; the ECDF of time-to-target, the fraction of all (instance, step)
pairs solved to within 1e-6 (feasible) in at most a given step time; the Dolan-More
performance profile of total time over instances (a failed run has infinite time);
the fraction within 1e-6 per method with its confidence interval across seeds.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from rrbench.core import STOPPED
from rrbench.report.statistics import performance_profile

if TYPE_CHECKING:
    import pandas as pd

    from rrbench.report.charts import Chart
    from rrbench.report.figures import ReportFigure
    from rrbench.report.load import Run

#: Gap targets of the suite tables (as rrbench.run.reference.GAP_TARGETS).
GAP_TARGETS = (1e-6, 1e-4, 1e-2)
#: Fraction of a run's planned steps within 1e-6 for the run to count as a success.
SUCCESS_FRACTION = 0.99
#: Above this many scenarios a report draws no per-scenario figures (see report_scenarios).
SCENARIO_FIGURE_LIMIT = 40


@dataclass(frozen=True)
class SuiteGroup:
    """The scenarios of one suite at one level and objective: summary row indices."""

    suite: str
    level: str
    objective: str
    rows: tuple[int, ...]

    @property
    def title(self) -> str:
        return f"{self.suite}: {self.level}/{self.objective}"


def suite_groups(summary: pd.DataFrame) -> list[SuiteGroup]:
    """The run's scenarios grouped by (suite, level, objective), in order of first appearance.

    A scenario in several suites is counted in each.
    """
    from rrbench import suites

    trajectories = summary["trajectory"].astype(str).unique() if "trajectory" in summary else ()
    member = suites.membership(trajectories)
    groups: dict[tuple[str, str, str], list[int]] = {}
    for i, row in summary.iterrows():
        for name in member.get((str(row["manipulator"]), str(row["trajectory"])), []):
            key = (name, str(row["level"]), str(row["objective"]))
            groups.setdefault(key, []).append(int(i))
    return [SuiteGroup(*key, tuple(rows)) for key, rows in groups.items()]


def _graded(frame: pd.DataFrame | None, planned: int) -> tuple[np.ndarray, np.ndarray]:
    """Per planned step: the gap where it counts (NaN where not graded or infeasible), and
    the step time (NaN where not run)."""
    gap = np.full(planned, np.nan)
    time = np.full(planned, np.nan)
    if frame is None or not len(frame):
        return gap, time
    n = min(planned, len(frame))
    if "optimality_gap" in frame:
        g = frame["optimality_gap"].to_numpy(dtype=float)[:n]
        if "feasible" in frame:
            # the scenario summary's own rule: only feasible steps not below their
            # reference are graded (a beaten reference is a finding, not a success)
            from rrbench.run.reference import gap_verdict

            feasible = frame["feasible"].to_numpy(dtype=bool)[:n]
            g = np.where(gap_verdict(g, feasible)["graded"], g, np.nan)
        gap[:n] = g
    if "wall_time" in frame:
        time[:n] = frame["wall_time"].to_numpy(dtype=float)[:n]
    return gap, time


def _planned(row: Any, frame: pd.DataFrame | None) -> int:
    steps = row.get("steps")
    if isinstance(steps, (int, float, np.integer, np.floating)) and np.isfinite(steps):
        return int(steps)
    return 0 if frame is None else len(frame)


def _t_interval(values: Sequence[float]) -> tuple[float, float, float]:
    """Mean and Student-t 95 % confidence interval of the mean (NaN bounds for one value)."""
    from scipy import stats

    v = np.asarray(values, dtype=float)
    mean = float(np.mean(v)) if v.size else math.nan
    if v.size < 2:
        return mean, math.nan, math.nan
    half = float(stats.t.ppf(0.975, v.size - 1) * np.std(v, ddof=1) / math.sqrt(v.size))
    return mean, mean - half, mean + half


@dataclass
class MethodRuns:
    """Every run of one method configuration in a suite group."""

    method: str
    instances: list[str]
    seeds: list[int]
    statuses: list[str]
    gaps: list[np.ndarray]
    times: list[np.ndarray]
    total_time: np.ndarray
    median_step_time: np.ndarray
    feasibility_known: bool
    feasible_steps: int = 0
    max_task_error: float = 0.0

    @property
    def planned(self) -> int:
        return int(sum(len(g) for g in self.gaps))

    def within(self, target: float) -> float:
        """Fraction of all planned (instance, seed, step) triples within ``target``."""
        if not self.planned:
            return math.nan
        return float(sum(np.sum(g <= target) for g in self.gaps) / self.planned)

    def successes(self) -> np.ndarray:
        """Per run: ran to the end and >= SUCCESS_FRACTION of its steps within 1e-6."""
        return np.array(
            [
                status not in STOPPED
                and len(g) > 0
                and np.sum(g <= GAP_TARGETS[0]) >= SUCCESS_FRACTION * len(g)
                for status, g in zip(self.statuses, self.gaps, strict=True)
            ],
            dtype=bool,
        )

    def per_seed_within(self) -> dict[int, float]:
        """Fraction within 1e-6 over the suite, seed by seed."""
        out = {}
        for seed in sorted(set(self.seeds)):
            pick = [g for g, s in zip(self.gaps, self.seeds, strict=True) if s == seed]
            total = sum(len(g) for g in pick)
            out[seed] = (
                float(sum(np.sum(g <= GAP_TARGETS[0]) for g in pick) / total) if total else 0.0
            )
        return out


def method_runs(run: Run, group: SuiteGroup) -> list[MethodRuns]:
    """The group's runs per method configuration, in order of first appearance."""
    table = run.summary.iloc[list(group.rows)]
    out: dict[str, MethodRuns] = {}
    for _, row in table.iterrows():
        method = str(row["method"])
        frame = run.steps.get(str(row["scenario"]))
        planned = _planned(row, frame)
        gap, time = _graded(frame, planned)
        entry = out.setdefault(
            method,
            MethodRuns(method, [], [], [], [], [], np.zeros(0), np.zeros(0), True),
        )
        entry.instances.append(f"{row['manipulator']} | {row['trajectory']}")
        entry.seeds.append(int(row["seed"]))
        entry.statuses.append(str(row["status"]))
        entry.gaps.append(gap)
        entry.times.append(time)
        entry.total_time = np.append(entry.total_time, float(row.get("total_time", np.nan)))
        entry.median_step_time = np.append(
            entry.median_step_time, float(row.get("median_step_time", np.nan))
        )
        entry.feasibility_known &= frame is not None and "feasible" in frame
        error = float(row.get("max_task_error", np.nan))
        entry.max_task_error = max(entry.max_task_error, error) if np.isfinite(error) else np.nan
        if frame is not None and "feasible" in frame:
            entry.feasible_steps += int(frame["feasible"].to_numpy(dtype=bool)[:planned].sum())
    return list(out.values())


def _median_iqr(values: np.ndarray) -> tuple[float, float, float]:
    v = values[np.isfinite(values)]
    if not v.size:
        return math.nan, math.nan, math.nan
    q25, q50, q75 = np.percentile(v, [25, 50, 75])
    return float(q50), float(q25), float(q75)


def suite_table(run: Run, group: SuiteGroup) -> pd.DataFrame:
    """One row per method: instances, runs, fractions within each target, success, times."""
    import pandas as pd

    rows = []
    for m in method_runs(run, group):
        ok = m.successes()
        total, t25, t75 = _median_iqr(m.total_time)
        step, s25, s75 = _median_iqr(m.median_step_time)
        seeds = m.per_seed_within()
        mean, lo, hi = _t_interval(list(seeds.values())) if len(seeds) > 1 else (math.nan,) * 3
        row = {
            "method": m.method,
            "instances": len(set(m.instances)),
            "seeds": len(seeds),
            "runs": len(m.gaps),
            "steps": m.planned,
        }
        for target in GAP_TARGETS:
            row[f"within_{target:g}"] = m.within(target)
        row.update(
            {
                "success_runs": int(ok.sum()),
                "success_fraction": float(ok.mean()) if ok.size else math.nan,
                "total_time_median": total,
                "total_time_q25": t25,
                "total_time_q75": t75,
                "suite_time": float(np.nansum(m.total_time)),
                "step_time_median": step,
                "step_time_q25": s25,
                "step_time_q75": s75,
                "within_1e-06_seed_mean": mean,
                "within_1e-06_ci_low": lo,
                "within_1e-06_ci_high": hi,
                "max_task_error": m.max_task_error,
                "feasibility_graded": m.feasibility_known,
                "feasible_fraction": (
                    m.feasible_steps / m.planned if m.feasibility_known and m.planned else math.nan
                ),
            }
        )
        row.update(_path_gaps(table_of(run, group, m.method)))
        rows.append(row)
    return pd.DataFrame(rows)


def table_of(run: Run, group: SuiteGroup, method: str) -> pd.DataFrame:
    """The summary rows of ``method`` in ``group``."""
    table = run.summary.iloc[list(group.rows)]
    return table[table["method"].astype(str) == method]


def _path_gaps(rows: pd.DataFrame) -> dict[str, float]:
    """Median and largest path gap over a method's runs (rrbench.run.metrics.path_summary:
    (I - I_path) / max(1, |I_path|)), and how many runs have one."""
    gaps = rows["path_gap"].to_numpy(dtype=float) if "path_gap" in rows else np.zeros(0)
    gaps = gaps[np.isfinite(gaps)]
    return {
        "path_gap_runs": int(gaps.size),
        "path_gap_median": float(np.median(gaps)) if gaps.size else math.nan,
        "path_gap_max": float(np.max(gaps)) if gaps.size else math.nan,
    }


def format_table(table: pd.DataFrame) -> str:
    """The suite table as fixed-width text (what the closing notes quote)."""
    out = table.copy()
    text = {
        "method": out["method"],
        "inst": out["instances"],
        "seeds": out["seeds"],
        "≤1e-6": out["within_1e-06"].map("{:.3f}".format),
        "≤1e-4": out["within_0.0001"].map("{:.3f}".format),
        "≤1e-2": out["within_0.01"].map("{:.3f}".format),
        "feasible": out["feasible_fraction"].map("{:.3f}".format),
        "success": [f"{s}/{r}" for s, r in zip(out["success_runs"], out["runs"], strict=True)],
        "max task err": out["max_task_error"].map("{:.2g}".format),
        "total [s] median (IQR)": [
            f"{m:.3g} ({a:.3g}-{b:.3g})"
            for m, a, b in zip(
                out["total_time_median"], out["total_time_q25"], out["total_time_q75"], strict=True
            )
        ],
        "step [ms] median": (1e3 * out["step_time_median"]).map("{:.3g}".format),
        "suite [s]": out["suite_time"].map("{:.3g}".format),
        "path gap median (max)": [
            "-" if not np.isfinite(m) else f"{m:.3g} ({x:.3g})"
            for m, x in zip(
                table.get("path_gap_median", np.full(len(out), np.nan)),
                table.get("path_gap_max", np.full(len(out), np.nan)),
                strict=True,
            )
        ],
        "≤1e-6 seeds 95% CI": [
            "-" if not np.isfinite(lo) else f"{m:.3f} [{lo:.3f}, {hi:.3f}]"
            for m, lo, hi in zip(
                out["within_1e-06_seed_mean"],
                out["within_1e-06_ci_low"],
                out["within_1e-06_ci_high"],
                strict=True,
            )
        ],
    }
    import pandas as pd

    return pd.DataFrame(text).to_string(index=False)


# -- figures ------------------------------------------------------------------------------
def _profile_times(runs: list[MethodRuns]) -> tuple[np.ndarray, list[str]]:
    """(instances, methods) total times, median over seeds of the successful runs; +inf
    where a method succeeded at no seed of the instance."""
    instances = list(dict.fromkeys(i for m in runs for i in m.instances))
    times = np.full((len(instances), len(runs)), np.inf)
    for s, m in enumerate(runs):
        ok = m.successes()
        for p, inst in enumerate(instances):
            t = [m.total_time[k] for k, i in enumerate(m.instances) if i == inst and ok[k]]
            if t:
                times[p, s] = float(np.median(t))
    return times, instances


def _fraction_figure(
    runs: list[MethodRuns],
    colours: dict[str, str],
    x: np.ndarray,
    fractions: Sequence[Sequence[float]],
    xlabel: str,
    ylabel: str,
    title: str = "",
) -> Chart:
    """One step curve per method of a fraction in [0, 1] [1] over ``x`` on a log axis: the
    shared frame of the ECDF and performance-profile figures (a light chart)."""
    from rrbench.report import charts
    from rrbench.report.figures import label_width

    x = np.asarray(x, dtype=float)
    series = [
        charts.Series(
            x,
            np.asarray(f, dtype=float),
            colours.get(m.method, "#333333"),
            line="-",
            width=1.8,
            label=m.method,
            step=True,
        )
        for m, f in zip(runs, fractions, strict=True)
    ]
    xlim = (float(x[0]), float(x[-1])) if len(x) else (0.1, 10.0)
    panel = charts.Panel(xlabel, ylabel, xlim, (-0.02, 1.02), xlog=True, series=series)
    margin = label_width([m.method for m in runs]) + 0.7
    return charts.Chart(9.0, 3.9, [panel], (1.0, margin, 0.55, 0.2, 0.0), title, legend="right")


def time_to_target_figure(runs: list[MethodRuns], colours: dict[str, str]) -> Chart:
    """ECDF over all (instance, seed, step) triples of the step time of the steps solved to
    1e-6: the fraction solved within each time budget (unsolved steps never count)."""
    pooled = np.concatenate([t for m in runs for t in m.times]) if runs else np.zeros(0)
    finite = pooled[np.isfinite(pooled) & (pooled > 0)]
    lo = max(float(finite.min()) / 2, 1e-6) if finite.size else 1e-5
    hi = float(finite.max()) * 2 if finite.size else 1.0
    budgets = np.logspace(math.log10(lo), math.log10(hi), 80)
    fractions = []
    for m in runs:
        gap, time = np.concatenate(m.gaps), np.concatenate(m.times)
        solved = time[gap <= GAP_TARGETS[0]]
        fractions.append([np.sum(solved <= b) / max(len(gap), 1) for b in budgets])
    return _fraction_figure(
        runs,
        colours,
        budgets,
        fractions,
        "time budget per step [s]",
        "fraction of pairs solved to gap ≤ 1e-6 [1]",
        "Time to target",
    )


def profile_figure(runs: list[MethodRuns], colours: dict[str, str]) -> Chart:
    """Dolan-More performance profile of total time over the instances."""
    times, _ = _profile_times(runs)
    finite = times[np.isfinite(times)]
    best = np.min(times, axis=1)
    solved = np.isfinite(times) & np.isfinite(best)[:, None]
    ratios = (times / np.where(np.isfinite(best), best, 1.0)[:, None])[solved]
    top = max(2.0, float(np.max(ratios)) * 1.5) if ratios.size else 2.0
    taus = np.logspace(0, math.log10(top), 100)
    rho = performance_profile(times, taus) if finite.size else np.zeros((len(runs), len(taus)))
    return _fraction_figure(
        runs,
        colours,
        taus,
        rho,
        "τ: total time within τ × the fastest successful method [1]",
        "fraction of instances ρ(τ) [1]",
        "Performance profile",
    )


def seeds_figure(runs: list[MethodRuns], colours: dict[str, str]) -> Chart:
    """Fraction within 1e-6 per method [1]: each seed (dots) and the Student-t 95 %
    confidence interval of the mean (a bar with caps, the mean a tick), a light chart."""
    from rrbench.report import charts
    from rrbench.report.figures import label_width

    series = []
    for y, m in enumerate(runs):
        values = np.asarray(list(m.per_seed_within().values()), dtype=float)
        colour = colours.get(m.method, "#333333")
        series.append(
            charts.Series(values, np.full(len(values), float(y)), colour, "o", size=5, opacity=0.7)
        )
        mean, lo, hi = _t_interval(values)
        if np.isfinite(lo):
            xs = [lo, hi, np.nan, lo, lo, np.nan, hi, hi, np.nan, mean, mean]
            ys = [
                y,
                y,
                np.nan,
                y - 0.15,
                y + 0.15,
                np.nan,
                y - 0.15,
                y + 0.15,
                np.nan,
                y - 0.25,
                y + 0.25,
            ]
            series.append(
                charts.Series(np.array(xs), np.array(ys, dtype=float), colour, line="-", width=1.2)
            )
    panel = charts.Panel(
        "fraction of the suite's steps with gap ≤ 1e-6 [1]",
        "",
        (-0.02, 1.02),
        (len(runs) - 0.5, -0.5),
        series=series,
        yticks=[(float(y), m.method) for y, m in enumerate(runs)],
        grid="x",
    )
    left = label_width([m.method for m in runs]) + 0.3
    return charts.Chart(
        9.0, 0.9 + 0.45 * max(len(runs), 2), [panel], (left, 0.2, 0.55, 0.2, 0.0), "Seeds"
    )


def group_figures(run: Run, index: int, group: SuiteGroup) -> Iterator[ReportFigure]:
    """The figures of one suite group, made one at a time."""
    from rrbench.report import comparison
    from rrbench.report import figures as figs

    runs = method_runs(run, group)
    colours = {m.method: run.colours.get(m.method, "#333333") for m in runs}
    stem = f"suite{index + 1:02d}-{group.suite}-{group.level}"
    feasible = all(m.feasibility_known for m in runs)
    rule = "feasible graded steps" if feasible else "graded steps (no feasibility column)"
    entries = [(m.method, colours[m.method], "-", np.concatenate(m.gaps), m.planned) for m in runs]
    if any(np.isfinite(e[3]).any() for e in entries):
        kinds = run.summary.iloc[list(group.rows)].get("reference_kind", [])
        quantity = comparison.gap_quantity(kinds)
        yield figs.ReportFigure(
            f"{stem}-gap-ecdf",
            f"ECDF of the {quantity} over all (instance, step) pairs",
            f"Fraction of all planned steps of the suite ({rule}) whose {quantity} is at most "
            "each target, every instance and seed pooled (COCO style).",
            comparison.gap_ecdf_figure(entries, quantity=quantity),
        )
        yield figs.ReportFigure(
            f"{stem}-time-to-target",
            "ECDF of time-to-target",
            "Fraction of all (instance, step) pairs solved to gap ≤ 1e-6 with a step time of "
            "at most the budget.",
            time_to_target_figure(runs, colours),
        )
        yield figs.ReportFigure(
            f"{stem}-profile",
            "Performance profile of time",
            "Dolan-Moré profile over the instances: total time relative to the fastest method "
            f"that succeeded (≥ {SUCCESS_FRACTION:.0%} of steps within 1e-6; median over "
            "seeds); a failed run never counts.",
            profile_figure(runs, colours),
        )
    if any(len(set(m.seeds)) > 1 for m in runs):
        yield figs.ReportFigure(
            f"{stem}-seeds",
            "Across seeds",
            "Fraction of the suite's steps within 1e-6, seed by seed (dots), with the "
            "Student-t 95 % confidence interval of the mean (bar).",
            seeds_figure(runs, colours),
        )


# -- report hook -------------------------------------------------------------------------
def section_ids(run: Run) -> list[str]:
    """Ids of the suite sections of a report (``suite-K``)."""
    return [f"suite-{k + 1}" for k in range(len(suite_groups(run.summary)))]


def section_figures(run: Run, section: str) -> Iterator[ReportFigure]:
    """The figures of the suite section ``suite-K``."""
    index = int(section.rpartition("-")[2]) - 1
    return group_figures(run, index, suite_groups(run.summary)[index])


def report_scenarios(run: Run) -> bool:
    """Whether a report draws per-scenario figures: not above SCENARIO_FIGURE_LIMIT
    scenarios (a 200-scenario suite run would be hundreds of megabytes); their rows stay
    in the summary table and their one-line entries in a collapsed list."""
    return len(run.summary) <= SCENARIO_FIGURE_LIMIT


def terminal_tables(run_dir: Any) -> str:
    """The suite tables of a run directory as text for the terminal ('' without suites)."""
    from pathlib import Path

    from rrbench.report.load import load_run

    summary_path = Path(run_dir) / "summary.parquet"
    if summary_path.is_file():  # a finished run: its steps are read only for a suite
        import pandas as pd

        try:
            if not suite_groups(pd.read_parquet(summary_path)):
                return ""
        except Exception:  # unreadable: load_run names the file in a one-line error
            pass
    run = load_run(run_dir)
    out = []
    for group in suite_groups(run.summary):
        out.append(f"\nsuite {group.title} ({len(group.rows)} scenarios):")
        out.append(format_table(suite_table(run, group)))
    return "\n".join(out) + ("\n" if out else "")
