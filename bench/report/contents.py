"""What the report shows: its figure sections and the figures of each, chosen from a run.

The sections are the suites (:mod:`bench.report.suites`), then one per problem solved by
two method configurations or more (``problem-K``: objective against time overlaid, bars of
objective integral and total time, the ECDF of the optimality gap where a reference graded
it, total time against quality with the Pareto front), then one per scenario
(``scenario-K``: the tip path, an animation of the whole motion, the manipulator at evenly
spaced steps, the joint trajectories with their limits shaded, objective, task error and
loop-closure residual, and step time). Each figure is made through
:meth:`~bench.report.load.Run.figure`, with the data it is drawn from as its cache key.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterator, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from bench.core import STOPPED
from bench.errors import RRBenchError
from bench.report import figures as figs
from bench.report.html import format_value, problem_id, scenario_id
from bench.report.load import UNRANKED, Run, objective_units, problem_groups

if TYPE_CHECKING:
    import pandas as pd

    from bench.manipulator import Manipulator


#: What every figure's caption says of its axes (bench.report.figures.robust_limits).
AXIS_RULE = "Triangles on an edge: values beyond the axis (robust axes, see above)."


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9.]+", "-", text).strip("-")[:60] or "x"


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


def motion_columns(steps: pd.DataFrame, task_names: Sequence[str]) -> list[str]:
    """The columns of ``steps`` that the drawings of the motion read (tip path, animation,
    snapshots, joint trajectories): the time, the joint coordinates, the task coordinates
    and their desired values."""
    wanted = {"t", *task_names, *(f"{n}_desired" for n in task_names)}
    return [c for c in steps.columns if c in wanted or str(c).startswith("q_")]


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
    # its timings, its colour and model, and the method's obstacles; the drawings of the
    # motion only the columns they draw (times, joints, task path), so that a change in
    # the grading (e.g. a reference value) leaves them as they are.
    obstacles = method_obstacles(str(row["method"]))
    data = (run.data_hash(label), colour, str(row["manipulator"]), obstacles, task_names)
    motion_data = (
        run.data_hash(label, columns=motion_columns(steps, task_names)),
        *data[1:],
    )
    if task_names:
        yield run.figure(
            f"{stem}-path",
            "Tip path",
            f"Desired (dashed) and achieved task path of {label}.",
            motion_data,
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

        def along(draw: Callable[..., Any], **options: Any) -> Any:
            """``draw`` of the motion: its segment points, times, tip and desired paths."""
            m = motion()
            return draw(m["points"], m["t"], m["tip"], m["desired"], colour, obstacles, **options)

        if len(t_ok) >= 2 and t_ok[-1] > t_ok[0]:
            yield run.figure(
                f"{stem}-animation",
                "Animation of the whole motion",
                f"Real time, {t_ok[-1] - t_ok[0]:.3g} s; steps {len(t_ok)}.",
                motion_data,
                lambda: along(figs.animation_svg, salt=stem),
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
                motion_data,
                lambda: along(figs.snapshots_figure),
            )
        yield run.figure(
            f"{stem}-joints",
            "Joint trajectories",
            "Joint coordinates against time; shaded: outside the joint limits.",
            motion_data,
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
            objective_units(objective),
            colour,
            task_unit=units[0] if units else "m",
            has_loops=model is None or model.n_loops > 0,
            reference=reference,
        ),
    )
    yield run.figure(
        f"{stem}-steptime",
        "Step time",
        "Wall time of each step, log scale (dots: converged; red crosses: not converged). "
        "Over more than four decades the axis follows the robust rule and the steps beyond "
        "it are triangles on its edge.",
        (),
        lambda: figs.step_time_figure(steps, colour),
        light=True,
    )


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
    units = objective_units(objective)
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
    # the overlay draws the objective against time only, with each curve's label
    drawn = ["t", "objective_value"]
    overlay = (
        tuple((c[0], c[1], c[2]) for c in curves),
        tuple(finished_curves),
        tuple(run.data_hash(m, columns=drawn) for m in members if m in run.steps),
        what,
    )
    if curves:
        yield run.figure(
            f"{stem}-objective",
            "Objective against time",
            f"{objective} of every method, {what}. {AXIS_RULE}",
            overlay,
            lambda: figs.objective_overlay_figure(curves, objective, units, finished_curves),
        )
    optimum = [
        run.steps[str(r["scenario"])]
        for _, r in table.iterrows()
        if str(r.get("method", "")).startswith("path-global")
        and str(r["status"]) == "ok"
        and str(r["scenario"]) in run.steps
    ]
    others = [(c[0], c[1], c[3]) for c, ok in zip(curves, finished_curves, strict=True) if ok]
    if optimum and len(others) > 1:
        yield run.figure(
            f"{stem}-path",
            "Cumulative objective against the whole-path optimum",
            "Running integral of each method's objective less that of path-global, the "
            "whole-path optimum (0 on its own line): rising where a method pays more than "
            "the whole path, falling where it pays less for a while; its end is the "
            "difference of the integrals (the path gap's numerator). Scenarios that ran "
            "to the end only.",
            (),
            lambda: figs.path_excess_figure(others, optimum[0], units),
            light=True,
        )
    yield run.figure(
        f"{stem}-totals",
        "Objective integral and total time",
        "Time integral of the objective (trapezoidal) and total wall time (setup and "
        "steps); hatched: stopped early (status in brackets), so its integral covers "
        f"part of the trajectory only. {AXIS_RULE}",
        (),
        lambda: figs.totals_bar_figure(table, labels, colours, units),
        light=True,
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
            (),
            lambda: figs.pareto_figure(
                table[finished],
                [lab for lab, ok in zip(labels, finished, strict=True) if ok],
                [c for c, ok in zip(colours, finished, strict=True) if ok],
                units,
                task_unit=figs.task_units(model, ["x"])[0],
            ),
            light=True,
        )


def section_ids(run: Run) -> list[str]:
    """Ids of the report sections that hold figures: suites, problems, then scenarios
    (problems and scenarios only up to bench.report.suites.SCENARIO_FIGURE_LIMIT)."""
    from bench.report import suites as suite_report

    if not suite_report.report_scenarios(run):
        return suite_report.section_ids(run)
    return (
        suite_report.section_ids(run)
        + [problem_id(g) for g in range(len(problem_groups(run)))]
        + [scenario_id(i) for i in range(len(run.summary))]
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
