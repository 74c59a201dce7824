"""A self-contained HTML report of a run directory, and its figures and tables as files.

``rrbench report RUN_DIR [--out FILE] [--figures DIR --format svg] [--tables DIR]``
reads a run directory written by :func:`bench.run.runner.run` (config.toml,
resolved.json, environment.json, summary.parquet, steps.parquet; or, for a run
that was interrupted, the per-scenario files under ``scenarios/``) and writes one
HTML file that opens from disk in any browser without network access:

- the run's metadata: config as given and as resolved, versions, git commit,
  machine, date, seeds, wall time;
- the summary table, one row per scenario, sortable by any column (inline script),
  with the best value of each column marked (objective columns: best among the
  scenarios of the same problem; scenarios that stopped early are not candidates);
- every scenario that did not end ``ok``, with its status and reason;
- across the methods of each problem (same manipulator, trajectory, level and
  objective): objective against time overlaid, bars of objective integral and total
  time, the ECDF of the per-step optimality gap (where a reference graded it) and
  total time against quality with the Pareto front;
- per scenario: the tip path, the manipulator at evenly spaced steps and an
  animation of the whole motion, the joint trajectories with their limits shaded,
  objective, task error and loop-closure residual, and step time.

Figures are embedded as base64 PNG (the step times, drawn anew in every run, as base64
SVG, the animation as inline SVG); every text that
comes from a config or a plugin is escaped with :func:`html.escape`.
"""

from __future__ import annotations

import argparse
import html
import json
import math
import re
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from bench.core import STOPPED, Status
from bench.errors import ConfigError, RRBenchError
from bench.report import figures as figs

if TYPE_CHECKING:
    import pandas as pd

    from bench.manipulator import Manipulator

#: Formats of ``--figures`` files.
FIGURE_FORMATS = ("png", "svg", "pdf")
#: Statuses never starred nor put on a Pareto front: stopped early, or with an infeasible
#: step (bench.run.metrics.grade); their numbers are not comparable with feasible runs'.
UNRANKED = (*STOPPED, Status.INFEASIBLE)
#: Resolution of figure files written by save_figures [dots per inch].
FILE_DPI = 200

#: Summary columns shown in the report and the Markdown table: (column, heading, best).
#: best: "min" or "max" over the scenarios that ran to the end, "min-problem" among the
#: scenarios of the same problem only, None for identity columns.
SUMMARY_COLUMNS: tuple[tuple[str, str, str | None], ...] = (
    ("method", "method", None),
    ("manipulator", "manipulator", None),
    ("trajectory", "trajectory", None),
    ("level", "level", None),
    ("objective", "objective", None),
    ("seed", "seed", None),
    ("status", "status", None),
    ("feasible_fraction", "feasible steps [1]", None),
    ("below_reference_steps", "steps below the reference", None),
    ("max_task_error", "max task error [{task}]", "min"),
    ("rms_task_error", "RMS task error [{task}]", "min"),
    ("max_loop_residual", "max loop-closure residual [m]", "min"),
    ("limit_violations", "limit violations [steps]", "min"),
    ("worst_limit_violation", "worst limit violation [m or rad]", "min"),
    ("objective_integral", "objective integral (unit in the cell)", "min-problem"),
    ("median_gap", "median optimality gap [1]", "min"),
    ("max_gap", "max optimality gap [1]", "min"),
    ("gap_within_1e-06", "steps with gap ≤ 1e-6 [1]", "max"),
    ("gap_within_0.0001", "steps with gap ≤ 1e-4 [1]", "max"),
    ("gap_within_0.01", "steps with gap ≤ 1e-2 [1]", "max"),
    ("converged_fraction", "converged steps [1]", "max"),
    ("median_step_time", "median step time [s]", "min"),
    ("p95_step_time", "p95 step time [s]", "min"),
    ("total_time", "total time [s]", "min"),
    ("evaluations", "evaluations", "min"),
)
#: The columns that decide, shown at first; the others appear with "all columns".
#: Identity columns with one value over the whole run are shown only with all columns.
MAIN_COLUMNS = (
    "method",
    "manipulator",
    "trajectory",
    "level",
    "objective",
    "seed",
    "status",
    "feasible_fraction",
    "max_task_error",
    "max_loop_residual",
    "objective_integral",
    "gap_within_1e-06",
    "total_time",
)
#: Columns whose value sums or averages over the steps done: partial for a scenario that
#: stopped early (marked † in its row).
PARTIAL_COLUMNS = (
    "objective_integral",
    "converged_fraction",
    "feasible_fraction",
    "median_gap",
    "max_gap",
    "gap_within_1e-06",
    "gap_within_0.0001",
    "gap_within_0.01",
    "limit_violations",
    "evaluations",
)
PROBLEM_KEYS = ("manipulator", "trajectory", "level", "objective")
#: What every figure's caption says of its axes (bench.report.figures.robust_limits).
AXIS_RULE = "Triangles on an edge: values beyond the axis (robust axes, see above)."
#: The rule of every figure's axes, said once above the comparisons.
AXIS_RULE_LONG = (
    "Axes of every figure: the range of the scenarios that ran to the end, cut at Tukey's "
    "fences (3 IQR beyond the quartiles of all their values), so that a wild or diverged "
    "scenario does not flatten the others; values beyond the axis are drawn as triangles "
    "on its edge and counted in red."
)


# -- loading ---------------------------------------------------------------------------


@dataclass
class Run:
    """The tables and metadata of a run directory, with what the figures need."""

    directory: Path
    summary: pd.DataFrame
    steps: dict[str, pd.DataFrame]
    environment: dict[str, Any]
    resolved: dict[str, Any]
    config_text: str
    #: Scenarios of resolved.json without a result (an interrupted run): labels.
    missing: list[str] = field(default_factory=list)
    colours: dict[str, str] = field(default_factory=dict)
    models: dict[str, Manipulator | None] = field(default_factory=dict)
    model_errors: dict[str, str] = field(default_factory=dict)

    #: Where drawn figures are kept for reuse (None: draw every figure).
    cache: FigureCache | None = None
    #: While set, :meth:`figure` draws nothing (render_sections counts the misses).
    probe: bool = False
    hashes: dict[tuple[str, bool], str] = field(default_factory=dict)

    def data_hash(self, scenario: str, timing: bool = False) -> str:
        """A digest of one scenario's numbers: its steps and summary row, without the
        timing columns unless ``timing`` (timings differ from run to run; the rest is
        reproducible bit for bit, so an unchanged scenario's drawings can be reused)."""
        key = (scenario, timing)
        if key not in self.hashes:
            import hashlib

            from bench.run.runner import TIMING_COLUMNS

            digest = hashlib.sha256()
            frame = self.steps.get(scenario)
            rows = self.summary[self.summary["scenario"].astype(str) == scenario]
            for table in (frame, rows):
                if table is None:
                    continue
                if not timing:
                    table = table.drop(columns=[c for c in TIMING_COLUMNS if c in table])
                table = table.reindex(sorted(map(str, table.columns)), axis=1)
                numbers = table.select_dtypes(include="number")
                others = table.drop(columns=list(numbers.columns))
                # numbers by their bytes, in one block; text and the rest by printed form
                digest.update("\x1f".join(numbers.columns).encode() + b"\0")
                digest.update(np.ascontiguousarray(numbers.to_numpy(dtype=float)).tobytes())
                digest.update("\x1f".join(others.columns).encode() + b"\0")
                for column in others.columns:  # (object arrays' bytes would be addresses)
                    digest.update("\x1f".join(map(str, others[column].tolist())).encode())
            self.hashes[key] = digest.hexdigest()
        return self.hashes[key]

    def figure(
        self,
        name: str,
        title: str,
        caption: str,
        data: object,
        draw: Callable[[], Any],
        svg: bool = False,
    ) -> figs.ReportFigure:
        """A report figure drawn by ``draw()`` (a matplotlib figure, or SVG text with
        ``svg``), or its embedded form from the figure cache when the same code drew it
        from the same ``data`` before."""
        key = self.cache.key(name, data, self) if self.cache is not None else None
        body = self.cache.get(key) if key is not None and self.cache is not None else None
        if body is not None:
            return figs.ReportFigure(name, title, caption, embedded=body, key=key)
        if self.probe:  # counting what is not cached: draw nothing
            return figs.ReportFigure(name, title, caption, key=key)
        drawn = draw()
        if svg:
            return figs.ReportFigure(name, title, caption, svg=drawn, key=key)
        return figs.ReportFigure(name, title, caption, drawn, key=key)

    def model(self, identity: str) -> Manipulator | None:
        """The manipulator of a scenario (None, with the reason kept, if it cannot load)."""
        if identity not in self.models:
            from bench.manipulator import MANIPULATORS

            try:
                self.models[identity] = MANIPULATORS.create(identity)
            except Exception as exc:  # a model removed since the run: draw without it
                self.models[identity] = None
                self.model_errors[identity] = f"{type(exc).__name__}: {exc}"
        return self.models[identity]


class FigureCache:
    """Embedded figures (the ``<img>`` or player of each) by a digest of what drew them:
    the code (this module, bench.report.figures and .charts, bench.objectives, matplotlib's
    version and the sources of the run's manipulator classes), the figure's name and its
    data. A file per figure under ``DIRECTORY``, written atomically; an unreadable one is
    redrawn."""

    def __init__(self, directory: Path) -> None:
        self.directory = Path(directory)
        self._code: str | None = None

    def code_version(self, run: Run) -> str:
        """Digest of the code that draws the figures of ``run``."""
        if self._code is None:
            import hashlib
            import inspect

            import matplotlib

            digest = hashlib.sha256(matplotlib.__version__.encode())
            from bench import objectives
            from bench.report import charts

            files = {Path(__file__), Path(figs.__file__), Path(charts.__file__)}
            files.add(Path(objectives.__file__))
            for identity in run.summary["manipulator"].unique():
                model = run.model(str(identity))
                if model is not None:
                    try:
                        files.add(Path(inspect.getfile(type(model))))
                    except (TypeError, OSError):
                        digest.update(str(identity).encode())
            for path in sorted(files):
                try:
                    digest.update(path.read_bytes())
                except OSError:
                    digest.update(str(path).encode())
            self._code = digest.hexdigest()
        return self._code

    def key(self, name: str, data: object, run: Run) -> str:
        """The cache key of figure ``name`` drawn from ``data`` (any repr-able value)."""
        import hashlib

        text = f"{self.code_version(run)}\n{name}\n{data!r}"
        return hashlib.sha256(text.encode()).hexdigest()[:40]

    def get(self, key: str) -> str | None:
        """The embedded figure stored under ``key``, or None."""
        try:
            return (self.directory / f"{key}.html").read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError):
            return None

    def put(self, key: str, body: str) -> None:
        """Store an embedded figure (silently not, if the directory is not writable)."""
        import os

        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            tmp = self.directory / f".{key}.{os.getpid()}.tmp"
            tmp.write_text(body, encoding="utf-8")
            tmp.replace(self.directory / f"{key}.html")
        except OSError:
            pass


def default_figure_cache() -> FigureCache | None:
    """The figure cache under the model cache (``$RRBENCH_CACHE_DIR/report-figures``);
    None when ``RRBENCH_REPORT_CACHE=0``."""
    import os

    if os.environ.get("RRBENCH_REPORT_CACHE", "1").strip() == "0":
        return None
    from bench.codegen import cache_dir

    return FigureCache(cache_dir() / "report-figures")


def _read_json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return {}


def load_run(run_dir: Path) -> Run:
    """Read a run directory (:func:`bench.run.runner.read_run`: RRBenchError naming a bad file)."""

    from bench.run.runner import read_run

    run_dir = Path(run_dir)
    tables = read_run(run_dir)  # one-line errors naming a damaged or missing file
    summary, steps_all, resolved, missing = (
        tables.summary,
        tables.steps,
        tables.resolved,
        tables.missing,
    )
    summary = summary.reset_index(drop=True)
    steps: dict[str, pd.DataFrame] = {}
    if len(steps_all) and "scenario" in steps_all:
        for label, frame in steps_all.groupby("scenario", sort=False):
            steps[str(label)] = frame.sort_values("step").reset_index(drop=True)
    config_path = run_dir / "config.toml"
    run = Run(
        directory=run_dir,
        summary=summary,
        steps=steps,
        environment=_read_json(run_dir / "environment.json"),
        resolved=resolved,
        config_text=config_path.read_text() if config_path.exists() else "",
        missing=missing,
    )
    run.colours = figs.method_colours([str(m) for m in summary.get("method", [])])
    return run


# -- what each figure shows --------------------------------------------------------------


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9.]+", "-", text).strip("-")[:60] or "x"


def _objective_units(objective: str) -> str:
    from bench.objectives import OBJECTIVES

    try:
        return str(OBJECTIVES.class_of(objective).units)
    except Exception:
        return ""


def method_obstacles(identity: str) -> tuple[float, ...]:
    """The ``obstacles`` parameter of a method configuration, a flat tuple [m]
    ((x, y, r, ...) planar, (x, y, z, r, ...) spatial; e.g. configuration-control's),
    resolved against the plugin's defaults; empty when the method has none. A plugin
    not installed here is read from its name itself."""
    from bench.params import parse_name

    try:
        name, raw = parse_name(identity)
    except RRBenchError:
        return ()
    value: object = ()
    try:
        from bench.method import METHODS
        from bench.params import resolve_params

        cls = METHODS.get(name)
        value = resolve_params("method", name, raw, cls.parameters).get("obstacles", ())
    except Exception:
        text = raw.get("obstacles", "").strip().strip("()")
        try:
            value = tuple(float(v) for v in text.split(",") if v.strip())
        except ValueError:
            value = ()
    if not isinstance(value, (tuple, list)):
        return ()
    try:
        return tuple(float(v) for v in value)
    except (TypeError, ValueError):
        return ()


def _scenario_id(index: int) -> str:
    return f"scenario-{index + 1}"


def _problem_id(index: int) -> str:
    return f"problem-{index + 1}"


def _row_label(row: Any, several_seeds: bool) -> str:
    return f"{row['method']} (seed {row['seed']})" if several_seeds else str(row["method"])


def _joint_matrix(steps: pd.DataFrame, model: Manipulator) -> np.ndarray | None:
    cols = [f"q_{name}" for name in model.joint_names]
    if not all(c in steps for c in cols):
        return None
    return steps[cols].to_numpy(dtype=float)


def scenario_task_names(steps: pd.DataFrame, model: Manipulator | None) -> list[str]:
    """The task coordinates of one scenario: the ``NAME_desired`` columns with a value in
    this scenario (a run's step table is the union of every manipulator's columns, NaN
    where not its own), in the table's order, which is the manipulator's. Read from the
    table rather than from ``model.task_names``, which would build the model's symbolic
    description (seconds) even when every figure comes from the cache."""
    return [
        c[: -len("_desired")]
        for c in steps.columns
        if c.endswith("_desired")
        and c[: -len("_desired")] in steps
        and np.isfinite(steps[c].to_numpy(dtype=float)).any()
    ]


def partial_note(row: Any, steps: pd.DataFrame | None = None) -> str:
    """For a scenario that stopped early, the sentence that says what its figures and
    numbers cover ("" for one that ran to the end)."""
    status = str(row.get("status", ""))
    if status not in STOPPED:
        return ""
    done, planned = format_value(row.get("steps_done")), format_value(row.get("steps"))
    text = f"Stopped ({status}) after {done} of {planned} steps"
    if steps is not None and len(steps) and "t" in steps:
        text += f", at t = {float(steps['t'].iloc[-1]):.3g} s"
    return text + ": this covers that part of the trajectory only."


def scenario_figures(run: Run, index: int) -> Iterator[figs.ReportFigure]:
    """The figures of one scenario (summary row ``index``), made one at a time; those of a
    scenario that stopped early say in their caption that they cover part of it."""
    row = run.summary.iloc[index]
    note = partial_note(row, run.steps.get(str(row["scenario"])))
    for figure in _scenario_figures(run, index):
        if note:
            figure.caption = f"{note} {figure.caption}"
        yield figure


def _scenario_figures(run: Run, index: int) -> Iterator[figs.ReportFigure]:
    row = run.summary.iloc[index]
    steps = run.steps.get(str(row["scenario"]))
    if steps is None or len(steps) == 0:
        return
    colour = run.colours[str(row["method"])]
    model = run.model(str(row["manipulator"]))
    task_names = scenario_task_names(steps, model)
    units = figs.task_units(model, task_names)
    method, objective = _slug(str(row["method"])), _slug(str(row["objective"]))
    stem = f"s{index + 1:02d}-{method}-{row['level']}-{objective}"
    if len(run.summary["seed"].unique()) > 1:
        stem += f"-seed{row['seed']}"
    label = str(row["scenario"])
    # What the drawings depend on, apart from the code: the scenario's numbers without
    # its timings, its colour and model, and the method's obstacles.
    obstacles = method_obstacles(str(row["method"]))
    data = (run.data_hash(label), colour, str(row["manipulator"]), obstacles, task_names)
    if task_names:
        yield run.figure(
            f"{stem}-path",
            "Tip path",
            f"Desired (dashed) and achieved task path of {label}.",
            data,
            lambda: figs.tip_path_figure(steps, task_names, units, colour),
        )
    # Which rows have a configuration, read from the table; the model's geometry is
    # evaluated only when a figure that needs it is drawn (not when it comes from the cache).
    qcols = [
        c
        for c in steps.columns
        if c.startswith("q_") and np.isfinite(steps[c].to_numpy(float)).any()
    ]
    if model is not None and qcols:
        rows_ok = np.all(np.isfinite(steps[qcols].to_numpy(dtype=float)), axis=1)
        t_ok = steps["t"].to_numpy(dtype=float)[rows_ok]
        memo: dict[str, Any] = {}

        def motion() -> dict[str, Any]:
            """Segment points of the finite rows, the tip and desired paths in the plane
            the motion is drawn in (computed once, on first use)."""
            if not memo:
                q = _joint_matrix(steps, model)
                if q is None:
                    raise ValueError(f"the joint columns of {label} do not match {model.name}")
                points = model.segment_points(q)
                dim = points.shape[-1]
                finite = np.all(np.isfinite(points.reshape(len(points), -1)), axis=1)
                memo.update(points=points[finite], t=steps["t"].to_numpy(dtype=float)[finite])
                memo["tip"] = memo["desired"] = None
                a, b = figs._projection_axes(memo["points"]) if finite.any() else (0, 1)
                pos = [i for i, u in enumerate(units) if u == "m"]
                if len(pos) >= dim:
                    cols = [task_names[pos[a]], task_names[pos[b]]]
                    memo["tip"] = steps.loc[finite, cols].to_numpy(dtype=float)
                    memo["desired"] = steps.loc[finite, [f"{c}_desired" for c in cols]].to_numpy(
                        dtype=float
                    )
            return memo

        if len(t_ok) >= 2 and t_ok[-1] > t_ok[0]:
            yield run.figure(
                f"{stem}-animation",
                "Animation of the whole motion",
                f"Real time, {t_ok[-1] - t_ok[0]:.3g} s; steps {len(t_ok)}.",
                data,
                lambda: figs.animation_svg(
                    motion()["points"],
                    motion()["t"],
                    motion()["tip"],
                    motion()["desired"],
                    colour,
                    obstacles,
                    salt=stem,
                ),
                svg=True,
            )
        if len(t_ok):
            yield run.figure(
                f"{stem}-snapshots",
                "The manipulator along its path",
                "Links (segments of the model), joints (circles) and ground pivots (squares) "
                "at evenly spaced steps; dashed: desired tip path"
                + ("; grey discs: the obstacles' surfaces of influence" if obstacles else "")
                + ".",
                data,
                lambda: figs.snapshots_figure(
                    motion()["points"],
                    motion()["t"],
                    motion()["tip"],
                    motion()["desired"],
                    colour,
                    obstacles,
                ),
            )
        yield run.figure(
            f"{stem}-joints",
            "Joint trajectories",
            "Joint coordinates against time; shaded: outside the joint limits.",
            data,
            lambda: figs.joint_trajectories_figure(steps, model, colour),
        )
    objective = str(row["objective"])
    reference = row.get("reference", "")
    reference = "" if not isinstance(reference, str) else reference
    yield run.figure(
        f"{stem}-series",
        "Objective and errors",
        f"{objective} against time"
        + (f" (dashed: the reference {reference})" if reference else "")
        + "; task error and loop-closure residual (log scale; exact zeros drawn at "
        f"{figs.LOG_FLOOR:g}). {AXIS_RULE}",
        (*data, reference),
        lambda: figs.time_series_figure(
            steps,
            objective,
            _objective_units(objective),
            colour,
            task_unit=units[0] if units else "m",
            has_loops=model is None or model.n_loops > 0,
            reference=reference,
        ),
    )
    yield run.figure(
        f"{stem}-steptime",
        "Step time",
        "Wall time of each step (red crosses: not converged).",
        (run.data_hash(label, timing=True), colour),
        lambda: figs.step_time_figure(steps, colour),
    )


def problem_groups(run: Run) -> list[tuple[dict[str, Any], list[int]]]:
    """Summary rows grouped by problem (manipulator, trajectory, level, objective),
    in order of first appearance; only problems with two scenarios or more."""
    groups: dict[tuple[str, ...], list[int]] = {}
    for i, row in run.summary.iterrows():
        groups.setdefault(tuple(str(row[k]) for k in PROBLEM_KEYS), []).append(int(i))
    return [
        (dict(zip(PROBLEM_KEYS, key, strict=True)), rows)
        for key, rows in groups.items()
        if len(rows) >= 2
    ]


def problem_figures(
    run: Run, index: int, problem: dict[str, Any], rows: Sequence[int]
) -> Iterator[figs.ReportFigure]:
    """The figures that compare the methods of one problem."""
    table = run.summary.iloc[list(rows)]
    several_seeds = table["seed"].nunique() > 1
    seeds = sorted(table["seed"].unique())
    labels = [_row_label(r, several_seeds) for _, r in table.iterrows()]
    colours = [run.colours[str(m)] for m in table["method"]]
    styles = [figs.SEED_STYLES[seeds.index(s) % len(figs.SEED_STYLES)] for s in table["seed"]]
    objective = problem["objective"]
    units = _objective_units(objective)
    model = run.model(problem["manipulator"])
    stem = f"p{index + 1:02d}-{problem['level']}-{_slug(objective)}"
    what = (
        f"{problem['level']}/{objective} on {problem['manipulator']} along {problem['trajectory']}"
    )
    curves, finished_curves = [], []
    for lab, col, sty, (_, r) in zip(labels, colours, styles, table.iterrows(), strict=True):
        if str(r["scenario"]) in run.steps:
            stopped = str(r["status"]) in STOPPED
            curves.append(
                (
                    lab + (f" ({r['status']})" if stopped else ""),
                    col,
                    sty,
                    run.steps[str(r["scenario"])],
                )
            )
            finished_curves.append(not stopped)
    members = [str(r["scenario"]) for _, r in table.iterrows()]
    data = (tuple(labels), tuple(colours), tuple(styles), tuple(map(run.data_hash, members)))
    timed = (*data, tuple(run.data_hash(m, timing=True) for m in members))
    if curves:
        yield run.figure(
            f"{stem}-objective",
            "Objective against time",
            f"{objective} of every method, {what}. {AXIS_RULE}",
            (*data, what),
            lambda: figs.objective_overlay_figure(curves, objective, units, finished_curves),
        )
    yield run.figure(
        f"{stem}-totals",
        "Objective integral and total time",
        "Time integral of the objective (trapezoidal) and total wall time (setup and "
        "steps); hatched: stopped early (status in brackets), so its integral covers "
        f"part of the trajectory only. {AXIS_RULE}",
        timed,
        lambda: figs.totals_bar_figure(table, labels, colours, units),
    )
    gaps = []
    for lab, col, sty, (_, r) in zip(labels, colours, styles, table.iterrows(), strict=True):
        frame = run.steps.get(str(r["scenario"]))
        gap = (
            frame["optimality_gap"].to_numpy(dtype=float)
            if frame is not None and "optimality_gap" in frame
            else np.zeros(0)
        )
        planned = int(r["steps"]) if "steps" in r and np.isfinite(r["steps"]) else len(gap)
        gaps.append((lab, col, sty, gap, planned))
    if any(np.isfinite(g[3]).any() for g in gaps):
        reference = ", ".join(
            sorted({str(v) for v in table.get("reference", []) if isinstance(v, str) and v})
        )
        yield run.figure(
            f"{stem}-gap-ecdf",
            "ECDF of the optimality gap",
            "Fraction of all planned steps whose gap (phi - phi_ref) / max(1, |phi_ref|) "
            f"against {reference or 'the reference'} is at most each target (COCO style); "
            "steps not run or not graded never count as reached.",
            data,
            lambda: figs.gap_ecdf_figure(gaps),
        )
    finished = ~table["status"].isin(UNRANKED).to_numpy()
    if finished.any():
        left_out = [lab for lab, ok in zip(labels, finished, strict=True) if not ok]
        yield run.figure(
            f"{stem}-pareto",
            "Time against quality",
            "Total time against objective integral and against max task error; dashed: "
            "the Pareto front (no other scenario is both faster and better). "
            + AXIS_RULE
            + (
                f" Not shown (stopped early or infeasible): {', '.join(left_out)}." * bool(left_out)
            ),
            timed,
            lambda: figs.pareto_figure(
                table[finished],
                [lab for lab, ok in zip(labels, finished, strict=True) if ok],
                [c for c, ok in zip(colours, finished, strict=True) if ok],
                units,
                task_unit=figs.task_units(model, ["x"])[0],
            ),
        )


def section_ids(run: Run) -> list[str]:
    """Ids of the report sections that hold figures: suites, problems, then scenarios
    (problems and scenarios only up to bench.report.suites.SCENARIO_FIGURE_LIMIT)."""
    from bench.report import suites as suite_report

    if not suite_report.report_scenarios(run):
        return suite_report.section_ids(run)
    return (
        suite_report.section_ids(run)
        + [_problem_id(g) for g in range(len(problem_groups(run)))]
        + [_scenario_id(i) for i in range(len(run.summary))]
    )


def section_figures(run: Run, section: str) -> Iterator[figs.ReportFigure]:
    """The figures of one section (``problem-K`` or ``scenario-K``), made one at a time."""
    kind, _, number = section.rpartition("-")
    index = int(number) - 1
    if kind == "suite":
        from bench.report import suites as suite_report

        return suite_report.section_figures(run, section)
    if kind == "problem":
        problem, rows = problem_groups(run)[index]
        return problem_figures(run, index, problem, rows)
    return scenario_figures(run, index)


def iter_figures(run: Run) -> Iterator[tuple[str, figs.ReportFigure]]:
    """Every figure of the report with the id of its section, made one at a time."""
    for section in section_ids(run):
        for figure in section_figures(run, section):
            yield section, figure


# -- HTML ------------------------------------------------------------------------------


def esc(value: object) -> str:
    """HTML-escaped text of any value (quotes included, for attributes)."""
    return html.escape(str(value), quote=True)


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_)
    )


def format_value(value: object) -> str:
    """Display text of a table cell: numbers to four significant digits, NaN as "-"."""
    if value is None:
        return "-"
    if _is_number(value):
        v = float(value)  # type: ignore[arg-type]
        if not math.isfinite(v):
            return "-"
        if isinstance(value, (int, np.integer)):
            return str(int(value))  # type: ignore[arg-type]
        return f"{v:.4g}"
    return str(value)


def best_cells(run: Run) -> dict[str, set[int]]:
    """Rows holding the best value of each ranked summary column (ties all marked).

    Only scenarios that ran to the end with every step feasible compete; ``min-problem``
    columns are ranked within each problem, since objectives do not compare across them.
    """
    summary = run.summary
    eligible = ~summary["status"].isin(UNRANKED).to_numpy()
    problem = [tuple(str(r[k]) for k in PROBLEM_KEYS) for _, r in summary.iterrows()]
    best: dict[str, set[int]] = {}
    for column, _, rule in SUMMARY_COLUMNS:
        if rule is None or column not in summary:
            continue
        values = np.array([_as_float(v) for v in summary[column]])
        ok = eligible & np.isfinite(values)
        marked: set[int] = set()
        pools = (
            [[i for i in range(len(values)) if problem[i] == p] for p in dict.fromkeys(problem)]
            if rule == "min-problem"
            else [list(range(len(values)))]
        )
        for pool in pools:
            candidates = [i for i in pool if ok[i]]
            if not candidates:
                continue
            pick = min if rule in ("min", "min-problem") else max
            target = pick(values[i] for i in candidates)
            marked.update(i for i in candidates if values[i] == target)
        best[column] = marked
    return best


def _as_float(value: object) -> float:
    return float(value) if _is_number(value) else math.nan  # type: ignore[arg-type]


def _task_unit_heading(run: Run) -> str:
    units = set()
    for identity in run.summary["manipulator"].unique():
        model = run.model(str(identity))
        units.add(figs.task_units(model, ["x"])[0])
    return units.pop() if len(units) == 1 else "task units"


def _status_badge(status: str) -> str:
    kind = "ok" if status == Status.OK else ("warn" if status == Status.UNCONVERGED else "bad")
    return f'<span class="badge {kind}">{esc(status)}</span>'


def shown_columns(run: Run) -> list[tuple[str, str, str | None]]:
    """The SUMMARY_COLUMNS of this run: present, and (if ranked) with some value."""
    summary = run.summary
    return [
        c
        for c in SUMMARY_COLUMNS
        if c[0] in summary
        and (c[2] is None or np.isfinite([_as_float(v) for v in summary[c[0]]]).any())
    ]


def summary_table_html(run: Run) -> str:
    """The sortable summary table, one row per scenario, best values marked."""
    summary = run.summary
    task_unit = _task_unit_heading(run)
    columns = shown_columns(run)
    best = best_cells(run)
    single = {
        c
        for c, _, rule in columns
        if rule is None and c != "method" and c in summary and summary[c].nunique() <= 1
    }
    more = {c for c, _, _ in columns if c not in MAIN_COLUMNS or c in single}
    head = "".join(
        '<th scope="col" title="click to sort"'
        + (' class="more"' if c in more else "")
        + f">{esc(h.format(task=task_unit))}</th>"
        for c, h, _ in columns
    )
    body = []
    for i, row in summary.iterrows():
        cells = []
        stopped = str(row.get("status", "")) in STOPPED
        for column, _, _ in columns:
            value = row[column]
            if column == "method":
                colour = run.colours[str(value)]
                breakable = re.sub(r"([\[,])", r"\1<wbr>", esc(value))  # wrap long names
                link = f'<a href="#{_scenario_id(int(i))}">{breakable}</a>'
                cells.append(
                    f'<td data-v="{esc(value)}"><span class="swatch" '
                    f'style="background:{colour}"></span>{link}</td>'
                )
                continue
            if column == "status":
                cells.append(f'<td data-v="{esc(value)}">{_status_badge(str(value))}</td>')
                continue
            text = _cell_text(row, column)
            sort_value = format_value(value) if not _is_number(value) else repr(_as_float(value))
            if _is_number(value) and not math.isfinite(_as_float(value)):
                sort_value = ""
            mark = int(i) in best.get(column, set())
            classes = (["best"] if mark else []) + (["more"] if column in more else [])
            title = "best in column" if mark else ""
            star = "★ " if mark else ""
            dagger = ""
            if stopped and column in PARTIAL_COLUMNS and text != "-":
                dagger = " †"
                title = f"over the {format_value(row.get('steps_done'))} steps done only"
            attrs = f' class="{" ".join(classes)}"' if classes else ""
            attrs += f' title="{esc(title)}"' if title else ""
            cells.append(f'<td data-v="{esc(sort_value)}"{attrs}>{star}{esc(text)}{dagger}</td>')
        body.append("<tr>" + "".join(cells) + "</tr>")
    hidden = len(more)
    toggle = (
        f'<p class="note"><button type="button" id="rr-columns" data-more="{hidden}">'
        f"Show all {len(columns)} columns</button> "
        + (
            "Hidden now: "
            + ", ".join(esc(h.format(task=task_unit)) for c, h, _ in columns if c in more)
            + (
                " (one value for the whole run: "
                + ", ".join(f"{esc(c)} {esc(summary[c].iloc[0])}" for c in sorted(single))
                + ")"
                if single
                else ""
            )
            + ".</p>"
        )
        if hidden
        else ""
    )
    return (
        toggle + '<div class="scroll"><table class="sortable summary" id="summary-table">'
        f"<thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table></div>"
    )


def _failures_html(run: Run) -> str:
    rows = []
    for i, row in run.summary.iterrows():
        status = str(row.get("status", ""))
        below = row.get("below_reference_steps", 0)
        if _is_number(below) and below > 0:  # a finding about the reference (bench.run.reference)
            rows.append(
                f"<tr><td>{_status_badge('below reference')}</td><td><a "
                f'href="#{_scenario_id(int(i))}">{esc(row["scenario"])}</a></td><td>-</td>'
                f"<td>{esc(int(below))} feasible steps beat the certified reference "
                f"{esc(row.get('reference', ''))}: its certificate failed there, so they are "
                "not graded</td></tr>"
            )
        if status == Status.OK:
            continue
        done = row.get("steps_done", "")
        planned = row.get("steps", "")
        progress = f"{format_value(done)} of {format_value(planned)}" if planned != "" else "-"
        rows.append(
            f'<tr><td>{_status_badge(status)}</td><td><a href="#{_scenario_id(int(i))}">'
            f"{esc(row['scenario'])}</a></td><td>{esc(progress)}</td>"
            f"<td>{esc(row.get('reason', ''))}</td></tr>"
        )
    for label in run.missing:
        rows.append(
            f"<tr><td>{_status_badge('not run')}</td><td>{esc(label)}</td><td>-</td>"
            "<td>no result in scenarios/ (the run was interrupted)</td></tr>"
        )
    if not rows:
        return '<p class="note">Every scenario ran to the end and converged at every step.</p>'
    return (
        '<table class="failures"><thead><tr><th>status</th><th>scenario</th>'
        "<th>steps done</th><th>reason</th></tr></thead><tbody>"
        + "".join(rows)
        + "</tbody></table>"
    )


def _metadata_html(run: Run) -> str:
    env = run.environment
    versions = env.get("versions") or {}
    seeds = sorted({int(s) for s in run.summary["seed"]}) if "seed" in run.summary else []
    wall = env.get("wall_time")
    items = [
        ("run", run.resolved.get("name", run.directory.name)),
        ("config", run.resolved.get("source", "")),
        ("date", env.get("date", "")),
        ("wall time", f"{wall:.1f} s" if isinstance(wall, (int, float)) else "-"),
        (
            "scenarios",
            f"{len(run.summary)}" + (f" (+{len(run.missing)} not run)" if run.missing else ""),
        ),
        ("seeds", ", ".join(str(s) for s in seeds)),
        ("config file", env.get("config_file") or "-"),
        ("plugin files", _plugin_dirs(env.get("plugin_files") or {})),
        ("git commit", env.get("git_commit") or "-"),
        ("python", env.get("python", "")),
        ("versions", ", ".join(f"{k} {v}" for k, v in versions.items() if v)),
        ("platform", env.get("platform", "")),
        (
            "machine",
            ", ".join(
                str(v)
                for v in (
                    env.get("machine"),
                    env.get("processor"),
                    f"{env['cpu_count']} CPUs" if env.get("cpu_count") else None,
                )
                if v
            ),
        ),
        ("run directory", str(run.directory)),
    ]
    grid = "".join(f"<dt>{esc(k)}</dt><dd>{esc(v)}</dd>" for k, v in items)
    scen = run.resolved.get("scenarios", [])
    keys = ("method", "manipulator", "trajectory", "level", "objective", "seed", "timeout", "key")
    resolved_rows = "".join(
        "<tr>" + "".join(f"<td>{esc(format_value(s.get(k, '')))}</td>" for k in keys) + "</tr>"
        for s in scen
    )
    resolved = (
        f"<details><summary>Config as resolved: {len(scen)} scenarios</summary>"
        '<div class="scroll"><table class="sortable plain"><thead><tr>'
        + "".join(f"<th>{esc(k)}{' [s]' if k == 'timeout' else ''}</th>" for k in keys)
        + f"</tr></thead><tbody>{resolved_rows}</tbody></table></div></details>"
    )
    config = (
        f"<details><summary>Config as given (config.toml)</summary><pre>{esc(run.config_text)}"
        "</pre></details>"
        if run.config_text
        else ""
    )
    environment = (
        "<details><summary>environment.json</summary><pre>"
        f"{esc(json.dumps(env, indent=2, default=str))}</pre></details>"
    )
    broken = ""
    if run.model_errors:
        broken = (
            '<p class="note">Models that could not be loaded (drawn without them): '
            + "; ".join(f"{esc(k)}: {esc(v)}" for k, v in run.model_errors.items())
            + "</p>"
        )
    return f'<dl class="meta">{grid}</dl>{config}{resolved}{environment}{broken}'


def _plugin_dirs(files: dict[str, str]) -> str:
    """How many plugin classes a run used and the directories of their files (each file is
    listed in environment.json)."""
    if not files:
        return "-"
    dirs = sorted({str(Path(f).parent) for f in files.values() if f != "<unknown>"})
    return f"{len(files)} classes from " + ", ".join(dirs) + " (each file: environment.json)"


def _figure_html(figure: figs.ReportFigure, anchor: str, cache: FigureCache | None = None) -> str:
    body, kind = _figure_body(figure)
    if cache is not None and figure.key is not None and figure.embedded is None:
        cache.put(figure.key, body)
    return (
        f'<figure class="rr-figure {kind} {esc(figure.name.rsplit("-", 1)[-1])}" '
        f'id="{esc(anchor)}">{body}<figcaption><b>{esc(figure.title)}.</b> '
        f"{esc(figure.caption)}</figcaption></figure>"
    )


def _figure_body(figure: figs.ReportFigure) -> tuple[str, str]:
    """The embedded form of a figure (an ``<img>`` or an animation player) and its kind."""
    if figure.embedded is not None:
        return figure.embedded, ("animation" if "rr-player" in figure.embedded else "image")
    if figure.svg is not None:
        duration = re.search(r'dur="([0-9.eE+-]+)s"', figure.svg)
        seconds = float(duration.group(1)) if duration else 1.0
        body = (
            f'<div class="rr-player" data-duration="{seconds:.6g}">{figure.svg}'
            '<div class="controls"><button type="button">Pause</button>'
            f'<input type="range" min="0" max="{seconds:.6g}" step="any" value="0" '
            'aria-label="time"><output>t = 0.00 s</output></div></div>'
        )
        kind = "animation"
    else:
        body = figs.image_html(figure.figure, esc(figure.title))
        kind = "image"
    return body, kind


#: The page's style sheet and scripts, package data beside this module (bench/report/assets):
#: report.css; error-catcher.js, run before anything else (errors of the page's scripts,
#: failed resources and console.error calls are written into the DOM, data-rr-errors and
#: #rr-errors); report.js, table sorting, the animation players and the readiness marker
#: for tests.
ASSETS = Path(__file__).with_name("assets")


def asset(name: str) -> str:
    """The text of one of the report's assets (``report.css``, ``report.js``, ...)."""
    return (ASSETS / name).read_text(encoding="utf-8")


def section_html(run: Run, section: str) -> list[str]:
    """The rendered figures of one section as HTML fragments (each figure freed once drawn)."""
    out = []
    for k, figure in enumerate(section_figures(run, section)):
        try:
            out.append(_figure_html(figure, f"{section}-fig-{k + 1}", run.cache))
        finally:
            figs.close(figure.figure)
    return out


#: At most this many figures to draw (the others from the cache): drawn in this process.
IN_PROCESS_FIGURES = 48


def _missing_figures(run: Run, section: str) -> int:
    """How many figures of ``section`` the figure cache does not hold (none is drawn)."""
    run.probe = True
    try:
        return sum(f.embedded is None and f.svg is None for f in section_figures(run, section))
    finally:
        run.probe = False


def _default_workers(sections: int) -> int:
    import os

    env = os.environ.get("RRBENCH_REPORT_WORKERS", "")
    if env.strip().isdigit():
        return max(1, int(env))
    return max(1, min(os.cpu_count() or 1, 8, sections // 2))


def _plugin_modules(run: Run) -> list[str]:
    """Modules that define the run's method and manipulator classes here, so that a
    worker registers the same plugins (also those not found by discovery)."""
    from bench.manipulator import MANIPULATORS
    from bench.method import METHODS

    modules = []
    for registry, column in ((METHODS, "method"), (MANIPULATORS, "manipulator")):
        for identity in run.summary[column].unique():
            try:
                modules.append(registry.class_of(str(identity)).__module__)
            except Exception:  # not installed here: the figures do without it
                continue
    return [m for m in dict.fromkeys(modules) if m != "__main__"]


def _draw_in_subprocesses(
    run_dir: Path, chunks: Sequence[Sequence[str]], modules: Sequence[str] = ()
) -> dict[str, list[str]]:
    """Draw each chunk of sections in a fresh ``python -m bench.report.build --worker`` process.

    Fresh interpreters rather than multiprocessing: nothing of the caller's main module
    is re-imported (an unguarded script would run again under spawn), and no process
    is forked from one that holds library threads (pyarrow's). A worker sees this
    process's ``sys.path`` and imports ``modules`` (those of the run's plugins) first.
    """
    import os
    import subprocess
    import sys

    env = dict(os.environ)
    paths = [str(Path(__file__).resolve().parents[2])] + [p for p in sys.path if p]
    env["PYTHONPATH"] = os.pathsep.join(dict.fromkeys(paths))
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "bench.report.build",
                "--worker",
                str(run_dir),
                ",".join(modules),
            ]
            + list(chunk),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env=env,
        )
        for chunk in chunks
    ]
    out: dict[str, list[str]] = {}
    failures = []
    for proc in procs:
        stdout, stderr = proc.communicate()
        if proc.returncode:
            failures.append(stderr.decode(errors="replace").strip()[-600:])
            continue
        out.update(json.loads(stdout.decode("utf-8")))
    if failures:
        raise RuntimeError("; ".join(failures))
    return out


def render_sections(run: Run, workers: int | None = None) -> dict[str, list[str]]:
    """Every section's figures as HTML, drawn in ``workers`` processes (default: one per
    CPU, at most 8, at least two sections per process; ``RRBENCH_REPORT_WORKERS``
    overrides). Matplotlib draws in one thread, so processes are what scale; a worker
    that fails leaves its sections to this process, with a warning."""
    ids = section_ids(run)
    todo = ids
    if workers is None and run.cache is not None:
        # Worker processes cost a second or two each to start (imports, reading the run):
        # worth it only for many figures to draw, not for the few of a warm cache.
        missing = {s: _missing_figures(run, s) for s in ids}
        todo = [s for s in ids if missing[s]]
        if sum(missing.values()) <= IN_PROCESS_FIGURES:
            workers = 1
    workers = _default_workers(len(todo)) if workers is None else max(1, int(workers))
    done: dict[str, list[str]] = {}
    if workers > 1 and len(todo) > 1:
        chunks = [todo[i::workers] for i in range(min(workers, len(todo)))]
        try:
            modules = _plugin_modules(run)
            done = _draw_in_subprocesses(run.directory.resolve(), chunks, modules)
        except (OSError, RuntimeError, ValueError) as exc:
            import warnings

            warnings.warn(f"report: drawing in one process ({exc})", RuntimeWarning, 2)
    return {s: done[s] if s in done else section_html(run, s) for s in ids}


def _worker_main(argv: Sequence[str]) -> int:
    """``python -m bench.report.build --worker RUN_DIR MODULES SECTION...``: the sections' HTML
    as JSON on stdout; MODULES (comma-separated, may be empty) are imported first."""
    import importlib
    import sys

    if len(argv) < 3 or argv[0] != "--worker":
        print(
            "usage: python -m bench.report.build --worker RUN_DIR MODULES SECTION...",
            file=sys.stderr,
        )
        return 2
    for name in filter(None, argv[2].split(",")):
        try:
            importlib.import_module(name)
        except Exception as exc:  # drawn without that plugin, as the main process would
            print(f"report worker: cannot import {name}: {exc}", file=sys.stderr)
    run = load_run(Path(argv[1]))
    run.cache = default_figure_cache()
    result = {section: section_html(run, section) for section in argv[3:]}
    sys.stdout.buffer.write(json.dumps(result).encode("utf-8"))
    return 0


def render_html(run: Run, workers: int | None = None) -> str:
    """The whole report as one HTML document."""
    for identity in run.summary["manipulator"].unique():
        run.model(str(identity))  # here, so that the metadata lists models that fail to load
    sections = render_sections(run, workers)

    name = run.resolved.get("name", run.directory.name)
    toc = [
        '<li><a href="#run">Run</a></li>',
        '<li><a href="#summary">Summary</a></li>',
        '<li><a href="#failures">Not ok</a></li>',
    ]
    from bench.report import suites as suite_report

    suite_page = suite_report.suite_html(run, sections)
    if suite_page:
        toc.insert(1, '<li><a href="#suites">Suites</a></li>')
    groups = problem_groups(run)
    comparison = []
    for g, (problem, rows) in enumerate(groups):
        pid = _problem_id(g)
        title = f"{problem['level']}/{problem['objective']}: {len(rows)} scenarios"
        toc.append(f'<li><a href="#{pid}">Compare {esc(title)}</a></li>')
        comparison.append(
            f'<section class="problem" id="{pid}"><h3>{esc(problem["level"])} / '
            f"{esc(problem['objective'])} on {esc(problem['manipulator'])} along "
            f"{esc(problem['trajectory'])}</h3>"
            f'<div class="figs">{"".join(sections.get(pid, []))}</div></section>'
        )
    if not comparison:
        comparison.append(
            '<p class="note">No problem was solved by more than one method configuration.</p>'
        )
    scenarios = []
    for i, row in run.summary.iterrows():
        sid = _scenario_id(int(i))
        toc.append(
            f'<li><a href="#{sid}">{esc(row["method"])} · {esc(row["level"])}/'
            f"{esc(row['objective'])}</a></li>"
        )
        reason = row.get("reason", "")
        reason_html = f" · {esc(reason)}" if isinstance(reason, str) and reason else ""
        done, planned = format_value(row.get("steps_done")), format_value(row.get("steps"))
        info = (
            f"{_status_badge(str(row['status']))} steps {esc(done)} of {esc(planned)}"
            f" · key {esc(row.get('key', ''))}{reason_html}"
        )
        body = sections.get(sid)
        figures_html = (
            f'<div class="figs">{"".join(body)}</div>'
            if body
            else '<p class="note">No step was recorded, so there is nothing to draw.</p>'
        )
        scenarios.append(
            f'<section class="scenario" id="{sid}"><h3>{esc(row["scenario"])}</h3>'
            f'<p class="info">{info}</p>{figures_html}</section>'
        )
    if not suite_report.report_scenarios(run):  # collapsed: no entry per problem or scenario
        toc = toc[: 4 if suite_page else 3] + [
            '<li><a href="#comparisons">Methods compared</a></li>',
            '<li><a href="#scenarios">Scenarios</a></li>',
        ]
    stamp = run.environment.get("date", "")
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>rrbench report: {esc(name)}</title>
<script>{asset("error-catcher.js")}</script>
<style>{asset("report.css")}</style>
</head>
<body>
<main>
<h1>rrbench report: {esc(name)}</h1>
<p class="sub">{esc(len(run.summary))} scenarios · {esc(stamp)} · regenerate with
<code>rrbench report {esc(run.directory)}</code></p>
<pre id="rr-errors" hidden></pre>
<nav><b>Contents</b><ol>{"".join(toc)}</ol></nav>
<h2 id="run">Run</h2>
{_metadata_html(run)}
{suite_page}
<h2 id="summary">Summary</h2>
<p class="note">One row per scenario; click a heading to sort. ★ marks the best value of a
column among the scenarios that ran to the end (objective integral: among the scenarios of the
same problem); † marks a number of a scenario that stopped early, over the steps it did only.
Colours identify method configurations in every figure.</p>
{summary_table_html(run)}
<h2 id="failures">Scenarios that did not end ok</h2>
{_failures_html(run)}
{
        suite_report.collapsed(
            run,
            "comparisons",
            "Methods compared, problem by problem",
            [f'<p class="note">{esc(AXIS_RULE_LONG)}</p>', *comparison],
        )
    }
{suite_report.collapsed(run, "scenarios", "Scenarios", scenarios)}
<footer>Written by rrbench from {esc(run.directory)}; every number is recomputed by the
framework from the joint trajectories the methods returned.</footer>
</main>
<script>{asset("report.js")}</script>
</body>
</html>
"""


# -- public API ------------------------------------------------------------------------


def write_report(run_dir: Path, out: Path | None = None, workers: int | None = None) -> Path:
    """Write the HTML report of ``run_dir`` (default ``run_dir/report.html``); its path.

    ``workers``: processes that draw the figures (see :func:`render_sections`).
    """
    path = Path(out) if out is not None else Path(run_dir) / "report.html"
    if path.is_dir():
        raise ConfigError("--out", f"{path} is a directory; give the report's file name")
    run = load_run(run_dir)
    run.cache = default_figure_cache()
    text = render_html(run, workers)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)  # no temporary file left behind if the rename failed
    return path


def save_figures(run_dir: Path, directory: Path, fmt: str = "png") -> list[Path]:
    """Save the report's figures as files ``directory/NAME.FMT`` (png, svg or pdf).

    The animations are written only as SVG (animated, standalone), the one format
    that can carry them. A bad ``fmt`` raises ConfigError naming ``--format``.
    """
    fmt = str(fmt).lower().lstrip(".")
    if fmt not in FIGURE_FORMATS:
        raise ConfigError("--format", f"unknown figure format {fmt!r}", FIGURE_FORMATS)
    run = load_run(run_dir)
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for _, figure in iter_figures(run):
        if figure.svg is not None:
            if fmt == "svg":
                path = directory / f"{figure.name}.svg"
                # Rebuilt standalone: the inline form has no namespaces.
                path.write_text(_standalone_svg(figure.svg), encoding="utf-8")
                written.append(path)
            continue
        path = directory / f"{figure.name}.{fmt}"
        try:
            figure.figure.savefig(path, format=fmt, dpi=FILE_DPI)
        finally:
            figs.close(figure.figure)
        written.append(path)
    return written


def _standalone_svg(inline: str) -> str:
    text = inline.replace("<svg ", '<svg xmlns="http://www.w3.org/2000/svg" ', 1)
    return '<?xml version="1.0" encoding="utf-8" standalone="no"?>\n' + text + "\n"


def markdown_table(run: Run) -> str:
    """The summary as a GitHub-flavoured Markdown table (the report's columns)."""
    task_unit = _task_unit_heading(run)
    columns = shown_columns(run)

    def cell(text: str) -> str:
        return text.replace("|", "\\|").replace("\n", " ")

    lines = [
        "| " + " | ".join(cell(h.format(task=task_unit)) for _, h, _ in columns) + " |",
        "|" + "|".join("---" if rule is None else "---:" for _, _, rule in columns) + "|",
    ]
    for _, row in run.summary.iterrows():
        lines.append("| " + " | ".join(cell(_cell_text(row, c)) for c, _, _ in columns) + " |")
    return "\n".join(lines) + "\n"


def _cell_text(row: Any, column: str) -> str:
    """A summary cell as text; the objective integral with its unit (it varies by row)."""
    text = format_value(row[column])
    if column == "objective_integral" and text != "-":
        text += " " + figs.integral_units(_objective_units(str(row["objective"])))
    return text


def save_tables(run_dir: Path, directory: Path) -> list[Path]:
    """Write the summary as ``directory/summary.csv`` (every column) and ``summary.md``."""
    run = load_run(run_dir)
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    csv_path, md_path = directory / "summary.csv", directory / "summary.md"
    run.summary.to_csv(csv_path, index=False)
    md_path.write_text(markdown_table(run), encoding="utf-8")
    return [csv_path, md_path]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``rrbench report``."""
    parser.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="a run directory")
    parser.add_argument("--out", type=Path, metavar="FILE", help="default: RUN_DIR/report.html")
    parser.add_argument(
        "--figures", type=Path, metavar="DIR", help="also save every figure as a file in DIR"
    )
    parser.add_argument(
        "--format",
        default=None,
        metavar="FMT",
        help=f"format of --figures files: {', '.join(FIGURE_FORMATS)} (default: png)",
    )
    parser.add_argument(
        "--tables", type=Path, metavar="DIR", help="also save the summary as CSV and Markdown"
    )


def main(args: argparse.Namespace) -> int:
    """``rrbench report``: write the report (and figures, tables); print what was written.

    User errors (not a run directory, a bad --format) raise ConfigError, which the
    CLI reports in one line with exit status 2.
    """
    given = getattr(args, "format", None)
    if given is not None and getattr(args, "figures", None) is None:
        raise ConfigError("--format", "applies to --figures files: give --figures DIR too")
    fmt = str(given or "png").lower()
    if getattr(args, "figures", None) is not None and fmt not in FIGURE_FORMATS:
        raise ConfigError("--format", f"unknown figure format {fmt!r}", FIGURE_FORMATS)
    tic = time.perf_counter()
    path = write_report(args.run_dir, getattr(args, "out", None))
    size = path.stat().st_size
    print(f"report: {path} ({size / 1e6:.2f} MB, {time.perf_counter() - tic:.1f} s)")
    if getattr(args, "figures", None) is not None:
        files = save_figures(args.run_dir, args.figures, fmt)
        print(f"figures: {len(files)} files in {args.figures}")
    if getattr(args, "tables", None) is not None:
        files = save_tables(args.run_dir, args.tables)
        print("tables: " + ", ".join(str(f) for f in files))
    return 0


if __name__ == "__main__":  # the drawing worker of render_sections
    import sys

    sys.exit(_worker_main(sys.argv[1:]))
