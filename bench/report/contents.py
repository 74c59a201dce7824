"""What the report shows: its figure sections and the figures of each, chosen from a run.

The sections are the suites (:mod:`rrbench.report.suites`), then one per problem solved by
two method configurations or more (``problem-K``: objective against time overlaid, bars of
objective integral and total time, the ECDF of the gap where a reference graded it (the
optimality gap where every reference is certified, else the gap to the best known), total
time against quality with the Pareto front), then one per scenario
(``scenario-K``: the tip path, an animation of the whole motion, the manipulator at evenly
spaced steps, the joint trajectories with their limits shaded, objective, task error and
loop-closure residual, and step time). Each figure is a light chart made through
:meth:`~rrbench.report.load.Run.figure` from the columns it shows; the mechanism's from the
motion the worker recorded (:meth:`~rrbench.report.load.Run.motion`), so that no model is
built to draw a report.
"""

from __future__ import annotations

import re
from collections.abc import Iterator, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from rrbench.core import STOPPED
from rrbench.errors import RRBenchError
from rrbench.report import comparison, mechanism, series
from rrbench.report import figures as figs
from rrbench.report.html import format_value, problem_id, scenario_id
from rrbench.report.load import UNRANKED, Run, objective_units, problem_groups

if TYPE_CHECKING:
    import pandas as pd

    from rrbench.manipulator import Manipulator


#: What every figure's caption says of its axes (rrbench.report.figures.robust_limits).
AXIS_RULE = "Triangles on an edge: values beyond the axis (robust axes, see above)."


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9.]+", "-", text).strip("-")[:60] or "x"


def method_obstacles(identity: str) -> tuple[float, ...]:
    """The ``obstacles`` parameter of a method configuration, a flat tuple [m]
    ((x, y, r, ...) planar, (x, y, z, r, ...) spatial; e.g. configuration-control's),
    resolved against the plugin's defaults; empty when the method has none. A plugin
    not installed here is read from its name itself."""
    from rrbench.params import parse_name

    try:
        name, raw = parse_name(identity)
    except RRBenchError:
        return ()
    value: object = ()
    try:
        from rrbench.method import METHODS
        from rrbench.params import resolve_params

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


#: Most steps of one scenario a figure draws: a longer record (a million steps) is drawn
#: from this many evenly spaced steps, its first and last among them, and the caption
#: says so; more points than a figure has pixels only cost memory.
MAX_DRAWN_STEPS = 5000


def drawn_steps(frame: pd.DataFrame | None) -> pd.DataFrame | None:
    """``frame``, or at most :data:`MAX_DRAWN_STEPS` of its rows, evenly spaced (the first
    and the last kept), for drawing."""
    if frame is None or len(frame) <= MAX_DRAWN_STEPS:
        return frame
    rows = np.unique(np.linspace(0, len(frame) - 1, MAX_DRAWN_STEPS).round().astype(int))
    return frame.iloc[rows].reset_index(drop=True)


def thinned_note(frame: pd.DataFrame | None) -> str:
    """The sentence of a caption drawn from :func:`drawn_steps` of a longer record."""
    if frame is None or len(frame) <= MAX_DRAWN_STEPS:
        return ""
    return f"Drawn from {MAX_DRAWN_STEPS} of its {len(frame)} steps, evenly spaced."


def scenario_figures(run: Run, index: int) -> Iterator[figs.ReportFigure]:
    """The figures of one scenario (summary row ``index``), made one at a time; those of a
    scenario that stopped early say in their caption that they cover part of it, those
    of a record longer than :data:`MAX_DRAWN_STEPS` that they are drawn from a part."""
    row = run.summary.iloc[index]
    note = partial_note(row, run.steps.get(str(row["scenario"])))
    note = " ".join(filter(None, (note, thinned_note(run.steps.get(str(row["scenario"]))))))
    for figure in _scenario_figures(run, index):
        if note:
            figure.caption = f"{note} {figure.caption}"
        yield figure


def _scenario_figures(run: Run, index: int) -> Iterator[figs.ReportFigure]:
    row = run.summary.iloc[index]
    steps = drawn_steps(run.steps.get(str(row["scenario"])))
    if steps is None or len(steps) == 0:
        return
    colour = run.colours[str(row["method"])]
    # What the figures say of the model (joints, loops, task units) and the mechanism's
    # drawing come from the motion the worker recorded: no model is built here.
    motion = run.motion(index)
    task_names = scenario_task_names(steps, None)
    units = figs.task_units(motion, task_names)
    method, objective = _slug(str(row["method"])), _slug(str(row["objective"]))
    stem = f"s{index + 1:02d}-{method}-{row['level']}-{objective}"
    if len(run.summary["seed"].unique()) > 1:
        stem += f"-seed{row['seed']}"
    label = str(row["scenario"])
    obstacles = method_obstacles(str(row["method"]))
    if task_names:
        yield run.figure(
            f"{stem}-path",
            "Tip path",
            f"Desired (dashed) and achieved task path of {label}.",
            lambda: series.tip_path_figure(steps, task_names, units, colour),
        )
    if motion is not None and len(motion.points):
        points, t_key = motion.points, motion.t
        axes = mechanism.projection_axes(points)
        pos = [i for i, u in enumerate(units) if u == "m"]
        tip = desired = None
        if len(pos) >= points.shape[-1]:
            cols = [task_names[pos[axes[0]]], task_names[pos[axes[1]]]]
            tip = steps[cols].to_numpy(dtype=float)
            desired = steps[[f"{c}_desired" for c in cols]].to_numpy(dtype=float)
        rows = np.clip(motion.steps, 0, len(steps) - 1)
        if len(t_key) >= 2 and t_key[-1] > t_key[0]:
            yield run.figure(
                f"{stem}-animation",
                "Animation of the whole motion",
                f"Real time, {t_key[-1] - t_key[0]:.3g} s; {len(t_key)} key frames of "
                f"{len(steps)} steps.",
                lambda: mechanism.animation_svg(
                    points,
                    t_key,
                    tip[rows] if tip is not None else None,
                    desired,
                    colour,
                    obstacles,
                    salt=stem,
                    path=tip,
                ),
                svg=True,
            )
        yield run.figure(
            f"{stem}-snapshots",
            "The manipulator along its path",
            "Links (segments of the model), joints (circles) and ground pivots (squares) "
            "at evenly spaced steps; dashed: desired tip path"
            + ("; grey discs: the obstacles' surfaces of influence" if obstacles else "")
            + ".",
            lambda: mechanism.snapshots_figure(
                points, t_key, motion.steps, tip, desired, colour, obstacles
            ),
        )
    if motion is not None and all(f"q_{j.name}" in steps for j in motion.joints):
        yield run.figure(
            f"{stem}-joints",
            "Joint trajectories",
            "Joint coordinates against time; shaded: outside the joint limits.",
            lambda: series.joint_trajectories_figure(steps, motion.joints, colour),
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
        lambda: series.time_series_figure(
            steps,
            objective,
            objective_units(objective),
            colour,
            task_unit=units[0] if units else "m",
            has_loops=motion is None or motion.loops > 0,
            reference=reference,
        ),
    )
    yield run.figure(
        f"{stem}-steptime",
        "Step time",
        "Wall time of each step, log scale (dots: converged; red crosses: not converged). "
        "Over more than four decades the axis follows the robust rule and the steps beyond "
        "it are triangles on its edge.",
        lambda: series.step_time_figure(steps, colour),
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
                    drawn_steps(run.steps[str(r["scenario"])]),
                )
            )
            finished_curves.append(not stopped)
    if curves:
        yield run.figure(
            f"{stem}-objective",
            "Objective against time",
            f"{objective} of every method, {what}. {AXIS_RULE}",
            lambda: comparison.objective_overlay_figure(curves, objective, units, finished_curves),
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
            lambda: comparison.path_excess_figure(others, optimum[0], units),
        )
    yield run.figure(
        f"{stem}-totals",
        "Objective integral and total time",
        "Time integral of the objective (trapezoidal) and total wall time (setup and "
        "steps); hatched: stopped early (status in brackets), so its integral covers "
        f"part of the trajectory only. {AXIS_RULE}",
        lambda: comparison.totals_bar_figure(table, labels, colours, units),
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
        quantity = comparison.gap_quantity(table.get("reference_kind", []))
        yield run.figure(
            f"{stem}-gap-ecdf",
            f"ECDF of the {quantity}",
            "Fraction of all planned steps whose gap (phi - phi_ref) / max(1, |phi_ref|) "
            f"against {reference or 'the reference'} is at most each target (COCO style); "
            "steps not run or not graded never count as reached."
            + (
                ""
                if quantity == "optimality gap"
                else " The reference is not certified everywhere: phi_ref is the best value "
                "known, not a proven optimum."
            ),
            lambda: comparison.gap_ecdf_figure(gaps, quantity=quantity),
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
            lambda: comparison.pareto_figure(
                table[finished],
                [lab for lab, ok in zip(labels, finished, strict=True) if ok],
                [c for c, ok in zip(colours, finished, strict=True) if ok],
                units,
                task_unit=_task_unit(run, rows[0]),
            ),
        )


def _task_unit(run: Run, index: int) -> str:
    """The unit of the first task coordinate of summary row ``index`` (m if unknown)."""
    steps = run.steps.get(str(run.summary.iloc[index]["scenario"]))
    names = scenario_task_names(steps, None) if steps is not None else []
    return figs.task_units(run.motion(index), names)[0] if names else "m"


def section_ids(run: Run) -> list[str]:
    """Ids of the report sections that hold figures: suites, problems, then scenarios
    (problems and scenarios only up to rrbench.report.suites.SCENARIO_FIGURE_LIMIT)."""
    from rrbench.report import suites as suite_report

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
        from rrbench.report import suites as suite_report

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
