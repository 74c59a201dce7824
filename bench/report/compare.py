"""Compare two run directories scenario by scenario: ``rrbench compare RUN_A RUN_B``.

A method author keeps a baseline run (A) and checks each change (B) against it,
as pytest-benchmark's ``--benchmark-compare-fail`` does. Scenarios are matched on
their identity (method, manipulator, trajectory, level, objective, seed: the
identity columns both runs have), not on their cache key; a key that differs for
the same identity means the code of a plugin involved (method, model or grading
reference) changed between the runs, and is reported as such. Per common
scenario:

- ``status`` A -> B, ranked by STATUS_RANK (ok < unconverged < infeasible <
  the statuses that stopped the scenario);
- ``objective_change`` = (I_B - I_A) / max(1, |I_A|), with I the objective
  integral [objective units x s] (scaled like the optimality gap);
- the change of each ``gap_within_T`` fraction (fraction of steps within T of
  the reference) [fraction of steps];
- ``feasible_fraction`` A -> B, the fraction of steps the framework judged
  feasible (the steps' ``feasible`` column, or the summary's
  ``feasible_fraction``); absent (NaN) in runs made before the framework
  recorded feasibility;
- ``time_ratio`` = median step time B / median step time A, with its noise band
  ``band = max(MIN_BAND, hypot(s_A, s_B))``, where s = IQR / median of the
  scenario's per-step times in that run: the spread of repeated steps. The clock
  (``clock``) is the steadier of the two each step records, wall time or CPU time
  (``cpu_time``: the process's, all threads), the one of the smaller band: on a
  loaded machine a step's wall time includes waiting for a core, its CPU time does
  not (runs made before CPU time was recorded: wall time).

With ``--fail-on-regression`` the command exits 1 when some common scenario
regressed beyond the thresholds of :class:`Thresholds` (see there), and it fails
closed: also when a scenario of A is missing from B (dropped), when a metric finite
in A is NaN in B (not measured is not better) and when the runs share no scenario
(nothing was compared); else 0. A scenario found only in B is listed, never a
regression. A run directory whose tables are missing or unreadable is a user
error (exit 2, one line naming the file).
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import textwrap
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from rrbench.core import STOPPED, Status, inert
from rrbench.errors import OptionError, RunDirectoryError

#: Scenario columns that together are a scenario's identity (its label is derived from them).
IDENTITY_COLUMNS = ("method", "manipulator", "trajectory", "level", "objective", "seed")
#: Worse is higher: the statuses that stopped the scenario rank last, and so does a
#: status not listed (a future one).
STOPPED_RANK = 3
STATUS_RANK = {
    **{Status.OK: 0, Status.UNCONVERGED: 1, Status.INFEASIBLE: 2},
    **dict.fromkeys(STOPPED, STOPPED_RANK),
}
#: Gap targets compared (the summary's ``gap_within_T`` columns, see rrbench.run.reference).
GAP_COLUMNS = ("gap_within_1e-06", "gap_within_0.0001", "gap_within_0.01")
#: The per-step time columns a time ratio may compare: wall time, then CPU time [s].
CLOCKS = ("wall_time", "cpu_time")
#: Smallest relative noise band of a time ratio: the two-core machine's timer jitter.
MIN_BAND = 0.05


@dataclass(frozen=True)
class Thresholds:
    """When a common scenario counts as a regression of B against A (any one suffices).

    - its status ranks worse (STATUS_RANK);
    - its feasible fraction of steps is lower (any feasible step lost);
    - some ``gap_within_T`` fraction fell by more than ``gap_drop`` [fraction of steps];
    - its objective integral rose by more than ``objective_rise``, relative
      (``objective_change`` above);
    - its time ratio exceeds 1 + ``time_factor`` x band (``inf`` disables).
    """

    gap_drop: float = 0.01
    objective_rise: float = 1e-4
    time_factor: float = 2.0


@dataclass
class ScenarioComparison:
    """One scenario present in both runs: its values in A and B, and what regressed."""

    label: str
    identity: dict[str, Any]
    key_a: str
    key_b: str
    status: tuple[str, str]
    objective_integral: tuple[float, float]
    objective_change: float
    gaps: dict[str, tuple[float, float]]
    feasible_fraction: tuple[float, float]
    median_step_time: tuple[float, float]
    time_ratio: float
    noise_band: float
    #: The step-time column the time ratio compares (:data:`CLOCKS`): the steadier.
    clock: str = "wall_time"
    regressions: list[str] = field(default_factory=list)

    @property
    def key_changed(self) -> bool:
        """True when the cache keys differ: a plugin's source changed between the runs."""
        return self.key_a != self.key_b


@dataclass
class Comparison:
    """The whole comparison of run B against run A."""

    run_a: str
    run_b: str
    thresholds: Thresholds
    common: list[ScenarioComparison]
    only_in_a: list[str]
    only_in_b: list[str]

    @property
    def regressed(self) -> list[ScenarioComparison]:
        return [c for c in self.common if c.regressions]

    @property
    def failed(self) -> bool:
        """What ``--fail-on-regression`` exits 1 on: a regression, a scenario of A that B
        dropped, or no scenario in common."""
        return bool(self.regressed or self.only_in_a or not self.common)

    def as_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (NaN written as null)."""
        return _nan_to_none(
            {
                "run_a": self.run_a,
                "run_b": self.run_b,
                "thresholds": asdict(self.thresholds),
                "common": [
                    dict(
                        asdict(c),
                        key_changed=c.key_changed,
                        gaps={k: list(v) for k, v in c.gaps.items()},
                    )
                    for c in self.common
                ],
                "only_in_a": self.only_in_a,
                "only_in_b": self.only_in_b,
                "regressions": len(self.regressed),
                "failed": self.failed,
            }
        )


def _nan_to_none(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, dict):
        return {k: _nan_to_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_nan_to_none(v) for v in value]
    return value


# -- reading a run directory -----------------------------------------------------------
@dataclass
class ComparedRun:
    """What a comparison needs of one finished run directory, one row per scenario."""

    path: Path
    summary: Any  # pandas.DataFrame, indexed by the scenario label
    #: label -> {clock: (median, IQR) of its step times [s]}, for each clock of CLOCKS recorded
    step_spread: dict[str, dict[str, tuple[float, float]]]
    step_feasible: dict[str, float]  # label -> fraction of feasible steps (if recorded)


def compared_run(run_dir: Path) -> ComparedRun:
    """The summary and per-step timing of the finished run directory ``run_dir``, read by
    the one reader of run directories (:func:`rrbench.run.directory.read_run`, the step
    table's clocks only).

    Raises RunDirectoryError naming the file when the run did not finish, or a table is
    missing, unreadable, or lacks the columns every run writes.
    """
    import numpy as np

    from rrbench.run.directory import read_run

    run_dir = Path(run_dir)
    tables = read_run(run_dir, step_columns=("scenario", *CLOCKS, "feasible"))
    if tables.partial:
        raise RunDirectoryError(
            run_dir / "summary.parquet", "missing (not a finished run directory)"
        )
    summary, steps = tables.summary, tables.steps
    needed = {"scenario", "status", "key", *IDENTITY_COLUMNS}
    missing = sorted(needed - set(summary.columns))
    if missing:
        raise RunDirectoryError(
            run_dir / "summary.parquet",
            f"not an rrbench summary table (no column {', '.join(missing)})",
        )
    if len(summary) and len(steps) and not {"scenario", "wall_time"} <= set(steps.columns):
        raise RunDirectoryError(
            run_dir / "steps.parquet", "not an rrbench step table (no column scenario or wall_time)"
        )
    if summary["scenario"].duplicated().any():
        raise RunDirectoryError(run_dir / "summary.parquet", "a scenario appears twice")
    spread: dict[str, dict[str, tuple[float, float]]] = {}
    feasible: dict[str, float] = {}
    if len(steps):
        for label, group in steps.groupby("scenario", sort=False):
            clocks = spread.setdefault(str(label), {})
            for clock in CLOCKS:
                if clock not in group:
                    continue
                times = group[clock].to_numpy(dtype=float)
                times = times[np.isfinite(times)]
                if times.size:
                    q1, med, q3 = np.percentile(times, [25, 50, 75])
                    clocks[clock] = (float(med), float(q3 - q1))
            if "feasible" in group:
                feasible[str(label)] = float(np.mean(group["feasible"].to_numpy(dtype=bool)))
    return ComparedRun(run_dir, summary.set_index("scenario", drop=False), spread, feasible)


# -- comparing ---------------------------------------------------------------------------
def _number(row: Any, column: str) -> float:
    value = row.get(column) if hasattr(row, "get") else None
    try:
        value = float(value)
    except (TypeError, ValueError):
        return math.nan
    return value


def _rank(status: str) -> int:
    return STATUS_RANK.get(status, STOPPED_RANK)


def _feasible(run: ComparedRun, label: str, row: Any) -> float:
    if label in run.step_feasible:
        return run.step_feasible[label]
    return _number(row, "feasible_fraction")


def _steadier_ratio(
    a: dict[str, tuple[float, float]], b: dict[str, tuple[float, float]]
) -> tuple[str, tuple[float, float], float, float]:
    """(clock, (median A, median B), ratio B / A, noise band) of the clock of :data:`CLOCKS`
    that both runs recorded with the smaller band (wall time where neither has a band)."""
    best: tuple[str, tuple[float, float], float, float] = (
        "wall_time",
        (a.get("wall_time", (math.nan,))[0], b.get("wall_time", (math.nan,))[0]),
        math.nan,
        math.nan,
    )
    for clock in CLOCKS:
        if clock not in a or clock not in b:
            continue
        (med_a, iqr_a), (med_b, iqr_b) = a[clock], b[clock]
        if not (med_a > 0 and med_b > 0):
            continue
        band = max(MIN_BAND, math.hypot(iqr_a / med_a, iqr_b / med_b))
        if not band >= best[3]:  # smaller, or the first with a band (NaN compares False)
            best = (clock, (med_a, med_b), med_b / med_a, band)
    return best


def compare_scenario(
    a: ComparedRun, b: ComparedRun, label_a: str, label_b: str, thresholds: Thresholds
) -> ScenarioComparison:
    """One common scenario of A and B: the changes and the regressions among them."""
    row_a, row_b = a.summary.loc[label_a], b.summary.loc[label_b]
    status = (str(row_a["status"]), str(row_b["status"]))
    integral = (_number(row_a, "objective_integral"), _number(row_b, "objective_integral"))
    change = (integral[1] - integral[0]) / max(1.0, abs(integral[0]))
    gaps = {
        col: (_number(row_a, col), _number(row_b, col))
        for col in GAP_COLUMNS
        if col in row_a.index or col in row_b.index
    }
    feasible = (_feasible(a, label_a, row_a), _feasible(b, label_b, row_b))
    clock, (med_a, med_b), ratio, band = _steadier_ratio(
        a.step_spread.get(label_a, {}), b.step_spread.get(label_b, {})
    )

    found = []
    lost = [
        name
        for name, (va, vb) in (
            ("objective integral", integral),
            ("feasible fraction", feasible),
            *gaps.items(),
        )
        if math.isfinite(va) and not math.isfinite(vb)
    ]
    if lost:  # measured in A, not in B: fail closed
        found.append("no value in B for " + ", ".join(lost))
    if _rank(status[1]) > _rank(status[0]):
        found.append(f"status {status[0]} -> {status[1]}")
    if feasible[1] < feasible[0]:  # NaN on either side compares False: not judged
        found.append(f"feasible steps {feasible[0]:.3g} -> {feasible[1]:.3g}")
    for col, (va, vb) in gaps.items():
        if va - vb > thresholds.gap_drop:
            found.append(f"{col} {va:.3g} -> {vb:.3g}")
    if change > thresholds.objective_rise:
        found.append(f"objective integral +{change:.3g} (relative)")
    if ratio > 1.0 + thresholds.time_factor * band:
        found.append(f"time x{ratio:.3g} (noise band {band:.2g})")
    identity = {c: row_a[c] for c in IDENTITY_COLUMNS}
    identity["seed"] = int(identity["seed"])
    return ScenarioComparison(
        label=label_a,
        identity=identity,
        key_a=str(row_a["key"]),
        key_b=str(row_b["key"]),
        status=status,
        objective_integral=integral,
        objective_change=change,
        gaps=gaps,
        feasible_fraction=feasible,
        median_step_time=(med_a, med_b),
        time_ratio=ratio,
        noise_band=band,
        regressions=found,
        clock=clock,
    )


def _identities(run: ComparedRun) -> dict[tuple[Any, ...], str]:
    """identity tuple -> scenario label, in the run's order."""
    out = {}
    for label, row in run.summary.iterrows():
        out[tuple(str(row[c]) for c in IDENTITY_COLUMNS)] = str(label)
    return out


def compare_runs(run_a: Path, run_b: Path, thresholds: Thresholds | None = None) -> Comparison:
    """Compare run B against run A (both run directories); see the module docstring."""
    thresholds = thresholds or Thresholds()
    a, b = compared_run(run_a), compared_run(run_b)
    ids_a, ids_b = _identities(a), _identities(b)
    common = [
        compare_scenario(a, b, label, ids_b[ident], thresholds)
        for ident, label in ids_a.items()
        if ident in ids_b
    ]
    return Comparison(
        run_a=str(run_a),
        run_b=str(run_b),
        thresholds=thresholds,
        common=common,
        only_in_a=[label for ident, label in ids_a.items() if ident not in ids_b],
        only_in_b=[label for ident, label in ids_b.items() if ident not in ids_a],
    )


# -- presenting --------------------------------------------------------------------------
def _fmt(value: float, spec: str = ".3g", signed: bool = False) -> str:
    if not isinstance(value, float) or math.isnan(value):
        return "-"
    return format(value, ("+" if signed else "") + spec)


def _pair(a: float, b: float, spec: str = ".3g") -> str:
    if math.isnan(a) and math.isnan(b):
        return "-"
    if a == b:
        return _fmt(a, spec)
    return f"{_fmt(a, spec)}->{_fmt(b, spec)}"


def format_comparison(comparison: Comparison, width: int | None = None) -> str:
    """The comparison as text for a terminal of ``width`` columns (default: this terminal's).

    Identity columns equal in every common scenario are stated once above the table;
    the scenario column is shortened to fit.
    """
    width = width or shutil.get_terminal_size((120, 24)).columns
    lines = [f"A: {comparison.run_a}", f"B: {comparison.run_b}"]

    def prose(text: str) -> list[str]:
        return textwrap.wrap(text, width, subsequent_indent="    ", break_on_hyphens=False)

    common = comparison.common
    varying = [c for c in IDENTITY_COLUMNS if len({str(s.identity[c]) for s in common}) > 1]
    if common:
        fixed = [f"{c} {common[0].identity[c]}" for c in IDENTITY_COLUMNS if c not in varying]
        if fixed:
            lines.extend(prose("all: " + ", ".join(fixed)))
    headings = ["scenario", "status", "obj change", "gap<=1e-6", "feasible", "time B/A", "verdict"]
    rows = []
    for c in common:
        name = " | ".join(str(c.identity[k]) for k in varying) or c.identity["method"]
        gap = c.gaps.get("gap_within_1e-06", (math.nan, math.nan))
        time = "-" if math.isnan(c.time_ratio) else f"{c.time_ratio:.2f}±{c.noise_band:.2f}"
        time += " cpu" if c.clock == "cpu_time" and time != "-" else ""
        verdict = "REGRESSED" if c.regressions else "ok"
        if c.key_changed:
            verdict += " (code changed)"
        rows.append(
            [
                name,
                c.status[0] if c.status[0] == c.status[1] else f"{c.status[0]}->{c.status[1]}",
                _fmt(c.objective_change, ".2g", signed=True),
                _pair(*gap),
                _pair(*c.feasible_fraction),
                time,
                verdict,
            ]
        )
    if rows:
        widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(headings)]
        room = width - sum(widths[1:]) - 2 * (len(widths) - 1)
        widths[0] = max(12, min(widths[0], room))
        for row in rows:
            if len(row[0]) > widths[0]:
                row[0] = row[0][: widths[0] - 3] + "..."
        fmt = "  ".join(f"{{:<{w}}}" for w in widths)
        lines.append("")
        lines.append(fmt.format(*headings).rstrip())
        lines.extend(fmt.format(*row).rstrip() for row in rows)
    else:
        lines.append("no scenario in common")
    for c in comparison.regressed:
        lines.extend(prose(f"regressed: {c.label}: " + "; ".join(c.regressions)))
    for title, labels in (
        ("dropped (only in A)", comparison.only_in_a),
        ("only in B", comparison.only_in_b),
    ):
        for label in labels:
            lines.extend(prose(f"{title}: {label}"))
    changed = sum(c.key_changed for c in common)
    t = comparison.thresholds
    lines.append("")
    lines += prose(
        f"{len(common)} common scenarios ({changed} with changed code), "
        f"{len(comparison.regressed)} regressed; {len(comparison.only_in_a)} only in A, "
        f"{len(comparison.only_in_b)} only in B. Thresholds: gap fraction drop > {t.gap_drop:g}, "
        f"objective rise > {t.objective_rise:g} relative, time ratio > 1 + "
        f"{t.time_factor:g} x noise band"
    )
    return inert("\n".join(lines))  # labels and statuses are plugin text


COMPARE_EPILOG = """\
regression thresholds (with --fail-on-regression, exit 1 if any common scenario):
  status worse        ok < unconverged < infeasible < diverged, timeout, invalid, error
  feasibility lost    fewer steps judged feasible by the framework
  gap fraction drop   a fraction of steps within 1e-6, 1e-4 or 1e-2 of the reference
                      fell by more than --max-gap-drop (default 0.01)
  objective rise      (I_B - I_A) / max(1, |I_A|) > --max-objective-rise (default 1e-4),
                      I the objective integral
  slower              median step time B / A > 1 + --time-factor (default 2) x band,
                      band = max(0.05, hypot(IQR/median of A's step times, of B's)),
                      of wall or CPU time, whichever has the smaller band ("cpu")

Scenarios are matched on method, manipulator, trajectory, level, objective and
seed; "code changed" marks a scenario whose cache key differs (a plugin's source
changed). It fails closed: a scenario of A missing from B (dropped), a metric
finite in A and NaN in B, and two runs with no scenario in common also exit 1.
A scenario only in B is listed, never a regression.

exit status: 0 no regression (or no --fail-on-regression); 1 a regression, a
dropped scenario, a lost metric or nothing in common; 2 a missing or damaged run
file, named in one line
"""


#: The threshold options of ``rrbench compare``: (option, :class:`Thresholds` field, metavar,
#: help); :func:`add_arguments` declares them and :func:`main` checks them (>= 0).
THRESHOLD_OPTIONS = (
    (
        "--max-gap-drop",
        "gap_drop",
        "X",
        "largest tolerated fall of a gap fraction [fraction of steps] (default %(default)g)",
    ),
    (
        "--max-objective-rise",
        "objective_rise",
        "Y",
        "largest tolerated relative rise of the objective integral (default %(default)g)",
    ),
    (
        "--time-factor",
        "time_factor",
        "Z",
        "slower beyond 1 + Z x noise band is a regression (default %(default)g; inf: never)",
    ),
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``rrbench compare``."""
    parser.add_argument("run_a", type=Path, help="baseline run directory")
    parser.add_argument("run_b", type=Path, help="run directory compared against it")
    parser.add_argument(
        "--fail-on-regression",
        action="store_true",
        help=(
            "exit 1 if some common scenario regressed beyond the thresholds, a scenario of "
            "RUN_A is missing from RUN_B, or the runs share no scenario"
        ),
    )
    for flag, name, metavar, text in THRESHOLD_OPTIONS:
        default = getattr(Thresholds, name)
        parser.add_argument(flag, type=float, default=default, metavar=metavar, help=text)
    parser.add_argument("--json", action="store_true", help="print the comparison as JSON")


def main(args: argparse.Namespace) -> int:
    """``rrbench compare``: print the comparison; exit status as COMPARE_EPILOG says."""
    values = {}
    for flag, name, _, _ in THRESHOLD_OPTIONS:
        value = getattr(args, flag.removeprefix("--").replace("-", "_"))
        if not value >= 0:  # also refuses NaN
            raise OptionError(flag, f"expected a number >= 0, got {value}")
        values[name] = value
    thresholds = Thresholds(**values)
    comparison = compare_runs(args.run_a, args.run_b, thresholds)
    if args.json:
        print(json.dumps(comparison.as_dict(), indent=2))
    else:
        print(format_comparison(comparison))
    return 1 if args.fail_on_regression and comparison.failed else 0
