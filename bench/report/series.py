"""One scenario's time series as light charts (:mod:`rrbench.report.charts`, no matplotlib):
the tip path, the joint trajectories, the objective and errors, the step times.

Each is drawn from the columns of the scenario's step table it shows (and, for the
joints, what the motion record says of them: :class:`rrbench.report.mechanism.JointInfo`),
in milliseconds, so that the report draws them anew every time and caches nothing.
Conventions are those of :mod:`rrbench.report.figures`: units on every axis, legends
above the axes, robust axes (:func:`rrbench.report.style.robust_limits`) with the values
beyond them drawn as triangles on the edge and counted in a note, log axes for errors
and times with values at or below :data:`rrbench.report.figures.LOG_FLOOR` at the floor.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from rrbench.report import charts
from rrbench.report.figures import (
    CLIP_COLOUR,
    DESIRED_COLOUR,
    FORBIDDEN_COLOUR,
    PALETTE,
    clip_text,
    extreme,
    log_values,
)
from rrbench.report.style import robust_limits

if TYPE_CHECKING:
    import pandas as pd

    from rrbench.report.mechanism import JointInfo

#: Colour of the lines at a joint limit.
LIMIT_COLOUR = "#c0392b"


def robust_series_panel(
    panel: charts.Panel,
    series: Sequence[tuple[np.ndarray, np.ndarray, str, bool]],
    include: Sequence[float] = (),
    pad: float = 0.05,
) -> charts.Panel:
    """Set ``panel``'s y limits by the robust rule over line series (x, y, colour,
    finished): the finished series decide them (all, if none finished), every point
    beyond them is a triangle on the edge, counted in the panel's note."""
    deciding = [y for _, y, _, done in series if done] or [y for _, y, _, _ in series]
    panel.ylim = robust_limits(deciding, include, pad=pad)
    count = 0
    for x, y, colour, _ in series:
        markers, beyond = charts.edge_markers(x, y, panel.ylim, colour)
        panel.series += markers
        count += beyond
    panel.note = clip_text(count, extreme([y for _, y, _, _ in series], panel.ylim))
    return panel


def tip_path_figure(
    steps: pd.DataFrame, task_names: Sequence[str], units: Sequence[str], colour: str
) -> charts.Chart:
    """Desired (dashed) and achieved task path in the plane of the first two task
    coordinates [their units], one unit as long on both axes, with its start (disc) and
    end (square). A one-dimensional task is drawn against time instead; further
    coordinates (a third position, an orientation) get a panel against time beside it."""
    names = list(task_names)
    extra = names[2:]
    t = steps["t"].to_numpy(dtype=float)
    panels = []
    if len(names) >= 2:
        (a, b), (ua, ub) = names[:2], units[:2]
        xa, xb = steps[a].to_numpy(dtype=float), steps[b].to_numpy(dtype=float)
        da = steps[f"{a}_desired"].to_numpy(dtype=float)
        db = steps[f"{b}_desired"].to_numpy(dtype=float)
        series = [
            charts.Series(da, db, DESIRED_COLOUR, line="--", width=1.2, label="desired"),
            charts.Series(xa, xb, colour, line="-", width=2.0, opacity=0.85, label="achieved"),
            charts.Series(xa[:1], xb[:1], colour, "o", size=6, label="start"),
            charts.Series(xa[-1:], xb[-1:], colour, "s", size=6, label="end"),
        ]
        xlim = charts.auto_limits([xa, da])
        ylim = charts.auto_limits([xb, db])
        panels.append(
            charts.Panel(
                f"{a} [{ua}]",
                f"{b} [{ub}]",
                xlim,
                ylim,
                series=series,
                equal=True,
                legend_columns=4,
            )
        )
    else:
        (a,), (ua,) = names, units
        x, d = steps[a].to_numpy(dtype=float), steps[f"{a}_desired"].to_numpy(dtype=float)
        series = [
            charts.Series(t, d, DESIRED_COLOUR, line="--", width=1.0, label="desired"),
            charts.Series(t, x, colour, line="-", width=2.0, label="achieved"),
        ]
        panels.append(
            charts.Panel(
                "t [s]",
                f"{a} [{ua}]",
                charts.auto_limits([t]),
                charts.auto_limits([x, d]),
                series=series,
            )
        )
    if extra:
        series, values = [], []
        for j, name in enumerate(extra):
            x, d = steps[name].to_numpy(dtype=float), steps[f"{name}_desired"].to_numpy(dtype=float)
            c = PALETTE[(j + 2) % len(PALETTE)]
            series.append(charts.Series(t, d, DESIRED_COLOUR, line="--", width=1.0))
            series.append(
                charts.Series(t, x, c, line="-", width=1.6, label=f"{name} [{units[2 + j]}]")
            )
            values += [x, d]
        panels.append(
            charts.Panel(
                "t [s]",
                "task coordinate [" + ", ".join(sorted(set(units[2:]))) + "]",
                charts.auto_limits([t]),
                charts.auto_limits(values),
                series=series,
            )
        )
    return charts.Chart(
        4.6 + 3.4 * bool(extra), 4.4, panels, (0.8, 0.15, 0.5, 0.42, 0.9), "Tip path"
    )


def joint_trajectories_figure(
    steps: pd.DataFrame, joints: Sequence[JointInfo], colour: str, ncols: int = 4
) -> charts.Chart:
    """Every joint coordinate q_i(t) [rad or m], one panel each in rows of ``ncols``, the
    ranges beyond its limits shaded and the limits dashed; the y axis holds the limits
    and follows the robust rule over the motion."""
    n = len(joints)
    ncols = max(1, min(ncols, n))
    nrows = math.ceil(n / ncols) if n else 1
    t = steps["t"].to_numpy(dtype=float)
    panels = []
    for i, joint in enumerate(joints):
        q = steps[f"q_{joint.name}"].to_numpy(dtype=float)
        lo, hi = joint.lower, joint.upper
        limits = [v for v in (lo, hi) if math.isfinite(v)]
        y0, y1 = robust_limits([q], include=limits, pad=0.08)
        if y1 - y0 < 1e-3:
            y0, y1 = (y0 + y1) / 2 - 5e-4, (y0 + y1) / 2 + 5e-4
        bands, series = [], []
        span = (float(t.min()), float(t.max())) if len(t) else (0.0, 1.0)
        ends = np.array(span)
        for value, band in ((lo, (y0 - (y1 - y0), lo)), (hi, (hi, y1 + (y1 - y0)))):
            if math.isfinite(value):
                bands.append(charts.Band(band[0], band[1], FORBIDDEN_COLOUR))
                series.append(
                    charts.Series(ends, np.full(2, value), LIMIT_COLOUR, line="--", width=0.8)
                )
        series.append(charts.Series(t, q, colour, line="-", width=1.6))
        markers, beyond = charts.edge_markers(t, q, (y0, y1), colour)
        role = "active" if joint.active else "passive"
        bounded = "" if limits else ", no limits"
        margin = 0.05 * (span[1] - span[0]) if span[1] > span[0] else 1.0
        panels.append(
            charts.Panel(
                "t [s]" if i + ncols >= n else "",
                f"{joint.name} [{joint.unit}]",
                (span[0] - margin, span[1] + margin),
                (y0, y1),
                series=series + markers,
                note=clip_text(beyond),
                bands=bands,
                title=f"{joint.name} ({role}{bounded})",
            )
        )
    return charts.Chart(
        3.25 * ncols,
        2.0 * nrows + 0.55,
        panels,
        (0.75, 0.15, 0.5, 0.3, 0.78),
        "Joint trajectories",
        columns=ncols,
        row_gap=0.55,
    )


def time_series_figure(
    steps: pd.DataFrame,
    objective: str,
    units: str,
    colour: str,
    task_unit: str = "m",
    has_loops: bool = True,
    reference: str = "",
) -> charts.Chart:
    """Two panels: the objective [its units] against time, with the reference's value
    (dashed) where one graded it, on a robust axis; the task error [task unit] and the
    loop-closure residual against time, on a log axis. The wall time of each step is
    :func:`step_time_figure` (it changes from run to run)."""
    t = steps["t"].to_numpy(dtype=float)
    value = steps["objective_value"].to_numpy(dtype=float)
    lines = [(t, value, colour, True)]
    series = [charts.Series(t, value, colour, line="-", width=1.8, label=objective)]
    if "reference_value" in steps:
        ref = steps["reference_value"].to_numpy(dtype=float)
        if np.isfinite(ref).any():
            series.append(
                charts.Series(
                    t, ref, DESIRED_COLOUR, line="--", width=1.0, label=f"reference: {reference}"
                )
            )
        lines.append((t, ref, DESIRED_COLOUR, True))
    xlim = charts.auto_limits([t])
    objective_panel = robust_series_panel(
        charts.Panel("t [s]", f"{objective} [{units or '1'}]", xlim, (0.0, 1.0), series=series),
        lines,
    )
    error = log_values(steps["task_error"].to_numpy(dtype=float))
    errors = [charts.Series(t, error, colour, line="-", width=1.6, label="task error")]
    values = [error]
    if has_loops and "loop_residual" in steps:
        loop = log_values(steps["loop_residual"].to_numpy(dtype=float))
        errors.append(
            charts.Series(t, loop, colour, line=":", width=1.2, label="loop-closure residual")
        )
        values.append(loop)
    error_panel = charts.Panel(
        "t [s]",
        f"error [{task_unit}]",
        xlim,
        charts.auto_limits(values, log=True),
        ylog=True,
        series=errors,
    )
    return charts.Chart(
        9.0,
        3.5,
        [objective_panel, error_panel],
        (0.8, 0.15, 0.5, 0.42, 0.95),
        "Objective and errors",
    )


def step_time_figure(steps: pd.DataFrame, colour: str) -> charts.Chart:
    """Wall time of each step [s] against the step index, on a log axis: a thin line
    through every step, dots where the step converged, red crosses where it did not.

    The axis follows :func:`rrbench.report.charts.robust_log_limits` (a few very slow
    steps, e.g. a first step that compiles, do not decide it); steps beyond it are
    triangles on its edge, counted in a note. The timings change in every run, so this
    chart is drawn every time.
    """
    step = steps["step"].to_numpy(dtype=float)
    wall = log_values(steps["wall_time"].to_numpy(dtype=float))
    bad = ~steps["converged"].to_numpy(dtype=bool)
    ylim = charts.robust_log_limits([wall])
    finite = step[np.isfinite(step)]
    first, last = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    margin = 0.05 * (last - first) if last > first else 1.0
    series = [
        charts.Series(step, wall, colour, line="-", width=0.6, opacity=0.45),
        charts.Series(step[~bad], wall[~bad], colour, ".", size=3.5, label="converged"),
    ]
    if bad.any():
        series.append(
            charts.Series(step[bad], wall[bad], CLIP_COLOUR, "x", size=6, label="not converged")
        )
    markers, beyond = charts.edge_markers(step, wall, ylim, colour)
    panel = charts.Panel(
        "step (index)",
        "step wall time [s]",
        (first - margin, last + margin),
        ylim,
        ylog=True,
        series=series + markers,
        note=clip_text(beyond, extreme([wall], ylim)),
    )
    return charts.Chart(4.6, 3.5, [panel], title="Step time")
