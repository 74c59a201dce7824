"""Figures that compare the methods of one problem, as light charts (:mod:`rrbench.report.charts`,
no matplotlib): the objective of every method against time, the objective integrals and
total times, the ECDF of the optimality gap, total time against quality.

Each is drawn from the summary rows and step columns it shows, in milliseconds; the
statistics behind them are :mod:`rrbench.report.statistics`'. Conventions are those of
:mod:`rrbench.report.figures`: one colour per method, line styles per seed, legends at
the right of the axes, robust axes with the values beyond them marked on the edge.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from rrbench.core import STOPPED
from rrbench.report import charts
from rrbench.report.figures import (
    CLIP_COLOUR,
    clip_text,
    extreme,
    integral_units,
    label_width,
    log_values,
    wide,
    wrap_label,
)
from rrbench.report.series import robust_series_panel
from rrbench.report.statistics import (
    GAP_ECDF_TARGETS,
    cumulative_integral,
    gap_ecdf,
    pareto_front,
)
from rrbench.report.style import robust_limits

if TYPE_CHECKING:
    import pandas as pd


def _legend_margin(labels: Sequence[str]) -> float:
    """The right margin [in] a legend of ``labels`` needs at the right of the axes."""
    return label_width(labels) + 0.7


def objective_overlay_figure(
    curves: Sequence[tuple[str, str, str, pd.DataFrame]],
    objective: str,
    units: str,
    finished: Sequence[bool] | None = None,
) -> charts.Chart:
    """Objective [its units] against time of every scenario of one problem, overlaid.

    ``curves``: (label, colour, line style, steps) per scenario; ``finished``: whether
    each ran to the end (default all). The y axis follows the robust rule over the
    finished scenarios; values beyond it are marked on its edge. Curves drawn first are
    wider, so that curves that coincide stay visible under one another.
    """
    done = list(finished) if finished is not None else [True] * len(curves)
    labels = [wrap_label(c[0]) for c in curves]
    series, lines, times = [], [], []
    for i, ((_, colour, style, steps), label) in enumerate(zip(curves, labels, strict=True)):
        t = steps["t"].to_numpy(dtype=float)
        value = steps["objective_value"].to_numpy(dtype=float)
        width = 1.2 + 2.2 * (len(curves) - 1 - i) / max(len(curves) - 1, 1)
        series.append(charts.Series(t, value, colour, line=style, width=width, label=label))
        lines.append((t, value, colour, done[i]))
        times.append(t)
    panel = robust_series_panel(
        charts.Panel(
            "t [s]",
            f"{objective} [{units or '1'}]",
            charts.auto_limits(times),
            (0.0, 1.0),
            series=series,
        ),
        lines,
    )
    margin = _legend_margin(labels)
    return charts.Chart(
        9.0, 3.9, [panel], (0.9, margin, 0.55, 0.2, 0.0), "Objective", legend="right"
    )


def gap_quantity(kinds: Iterable[object]) -> str:
    """What the gaps of the graded scenarios measure, from their summaries'
    ``reference_kind``: "optimality gap" where every reference is certified (its lower
    bound proves the optimum), "gap to the best known" where any is not (or none says)."""
    found = [k for k in kinds if isinstance(k, str) and k]
    certified = bool(found) and all(k == "certified" for k in found)
    return "optimality gap" if certified else "gap to the best known"


def gap_ecdf_figure(
    entries: Sequence[tuple[str, str, str, np.ndarray, int]],
    targets: np.ndarray = GAP_ECDF_TARGETS,
    quantity: str = "gap to the best known",
) -> charts.Chart:
    """ECDF of the per-step gap over log-spaced targets (COCO style,
    :func:`rrbench.report.statistics.gap_ecdf`): a step line per scenario, with a marker
    every fifth target. ``entries``: (label, colour, line style, per-step gaps, planned
    steps) per scenario; ``quantity``: what the gap measures (:func:`gap_quantity`)."""
    labels = [wrap_label(e[0]) for e in entries]
    series = []
    for (_, colour, style, gaps, planned), label in zip(entries, labels, strict=True):
        frac = gap_ecdf(gaps, planned, targets)
        series.append(
            charts.Series(targets, frac, colour, line=style, width=1.8, label=label, step=True)
        )
        series.append(charts.Series(targets[::5], frac[::5], colour, "o", size=3.5))
    panel = charts.Panel(
        f"target {quantity} ε [relative, 1]",
        "fraction of steps with gap ≤ ε [1]",
        (float(targets[0]), float(targets[-1])),
        (-0.02, 1.02),
        xlog=True,
        series=series,
    )
    margin = _legend_margin(labels)
    return charts.Chart(
        9.0, 3.9, [panel], (0.9, margin, 0.55, 0.2, 0.0), "Gap ECDF", legend="right"
    )


def path_excess_figure(
    curves: Sequence[tuple[str, str, Any]], optimum: Any, units: str
) -> charts.Chart:
    """Each method's cumulative objective less the whole-path optimum's, against time.

    ``curves``: (label, colour, step table) per scenario; ``optimum``: the step table of
    the whole-path optimal resolution (``path-global``). y = C(t) - C*(t) with C the
    running trapezoidal integral of the objective [units s] (:func:`cumulative_integral`,
    C* interpolated at each curve's times): where it rises, the method pays more than the
    whole-path optimum; where it falls, less (a per-step optimum can be below the path's
    for a while, then pay for it later, e.g. under drive limits); its end is the integral's
    difference, the path gap's numerator. A light chart (rrbench.report.charts).
    """
    t0 = optimum["t"].to_numpy(dtype=float)
    c0 = cumulative_integral(t0, optimum["objective_value"].to_numpy(dtype=float))
    series, spans = [], []
    for label, colour, frame in curves:
        t = frame["t"].to_numpy(dtype=float)
        excess = cumulative_integral(t, frame["objective_value"].to_numpy(dtype=float))
        excess = excess - np.interp(t, t0, c0)
        series.append(charts.Series(t, excess, colour, line="-", label=wrap_label(label, 40)))
        spans.append(excess)
    panel = charts.Panel(
        xlabel="time [s]",
        ylabel=f"C(t) - C*(t) [{integral_units(units)}]",
        xlim=charts.auto_limits([t0], margin=0.0),
        ylim=charts.auto_limits([*spans, np.zeros(1)]),
        series=series,
    )
    return charts.Chart(8.0, 4.2, [panel], margins=(0.9, 2.6, 0.5, 0.2, 0.8), legend="right")


def totals_bar_figure(
    rows: pd.DataFrame, labels: Sequence[str], colours: Sequence[str], units: str
) -> charts.Chart:
    """Horizontal bars of the objective integral [units s] and the total time [s] of each
    scenario; scenarios that stopped early are hatched and marked with their status.

    The time axis is logarithmic when the times span more than a factor 50; otherwise
    each axis follows :func:`robust_limits` over the scenarios that ran to the end,
    bars beyond it marked by triangles on its edge. A light chart (rrbench.report.charts):
    the times change in every run, so this figure is drawn every time.
    """
    count = len(rows)
    status = rows["status"].astype(str).to_numpy()
    stopped = np.isin(status, STOPPED)
    wrapped = [wrap_label(lab, 40) for lab in labels]
    y = np.arange(count, dtype=float)
    panels = []
    for column, xlabel in (
        ("objective_integral", f"objective integral [{integral_units(units)}]"),
        ("total_time", "total time [s]"),
    ):
        values = rows[column].to_numpy(dtype=float) if column in rows else np.full(count, np.nan)
        shown = np.where(np.isfinite(values), values, 0.0)
        log = bool(column == "total_time" and np.all(shown > 0) and shown.max() / shown.min() > 50)
        series: list[charts.Series] = []
        note = ""
        if log:
            xlim = charts.auto_limits([shown], log=True)
        elif np.isfinite(values).any():
            deciding = values[~stopped] if (~stopped & np.isfinite(values)).any() else values
            xlim = robust_limits([deciding], include=[0.0])
            beyond = 0
            for edge, where, marker in (
                (xlim[1], values > xlim[1], ">"),
                (xlim[0], values < xlim[0], "<"),
            ):
                if where.any():
                    beyond += int(where.sum())
                    series.append(
                        charts.Series(
                            np.full(int(where.sum()), edge),
                            y[where],
                            "#ffffff",
                            marker,
                            size=7,
                            edge=CLIP_COLOUR,
                            clip=False,
                        )
                    )
            if beyond:
                note = f"{beyond} bar{'s' if beyond != 1 else ''} beyond the axis (triangles)"
        else:
            xlim = (0.0, 1.0)
        bars = []
        for i, v in enumerate(values):
            text = f"{v:.4g}" if np.isfinite(v) else "n/a"
            if stopped[i]:
                text += f" ({status[i]})"
            value = float(np.clip(shown[i], *sorted(xlim))) if not log else float(shown[i])
            bars.append(charts.Bar(float(i), value, colours[i], bool(stopped[i]), text))
        panels.append(
            charts.Panel(
                xlabel,
                "",
                xlim,
                (count - 0.4, -0.6),  # the first scenario on top
                xlog=log,
                series=series,
                note=note,
                bars=bars,
                yticks=[(float(i), lab) for i, lab in enumerate(wrapped)] if not panels else [],
                grid="x",
                note_above=True,
            )
        )
    left = label_width(wrapped) + 0.3
    return charts.Chart(
        12.0, 1.0 + 0.42 * count + 0.6, panels, (left, 0.2, 0.6, 0.35, 0.3), "Totals"
    )


def pareto_figure(
    rows: pd.DataFrame,
    labels: Sequence[str],
    colours: Sequence[str],
    units: str,
    task_unit: str = "m",
) -> charts.Chart:
    """Total time against quality (objective integral; max task error), with the Pareto
    front of each panel: the scenarios no other scenario beats in both time and quality.

    Axes are logarithmic where the values span more than a factor 20; the objective
    integral's follows :func:`robust_limits`, points beyond it marked on its edge. A
    light chart (rrbench.report.charts): the times change in every run.
    """
    time = rows["total_time"].to_numpy(dtype=float)
    wrapped = [wrap_label(lab) for lab in labels]
    xlog = wide(time, 20.0)
    xlim = charts.auto_limits([time], log=xlog)
    panels = []
    for column, ylabel, on_log in (
        ("objective_integral", f"objective integral [{integral_units(units)}]", False),
        ("max_task_error", f"max task error [{task_unit}]", True),
    ):
        quality = rows[column].to_numpy(dtype=float)
        if on_log:
            quality = log_values(quality)
        ylog = on_log and wide(quality, 20.0)
        series = [
            charts.Series(
                time[i : i + 1], quality[i : i + 1], c, "o", size=8, edge="#222222", label=lab
            )
            for i, (lab, c) in enumerate(zip(wrapped, colours, strict=True))
        ]
        front = pareto_front(time, quality)
        if len(front):
            series.append(
                charts.Series(
                    time[front],
                    quality[front],
                    "#222222",
                    line="--",
                    width=1.0,
                    label="Pareto front",
                    step=True,
                )
            )
            series.append(
                charts.Series(
                    time[front],
                    quality[front],
                    "#222222",
                    "o",
                    size=14,
                    edge="#222222",
                    hollow=True,
                )
            )
        note = ""
        if on_log or not np.isfinite(quality).any():
            ylim = charts.auto_limits([quality], log=ylog)
        else:
            ylim = robust_limits([quality])
            beyond = 0
            for edge, where, marker in (
                (ylim[1], quality > ylim[1], "^"),
                (ylim[0], quality < ylim[0], "v"),
            ):
                for i in np.flatnonzero(where):
                    beyond += 1
                    series.append(
                        charts.Series(
                            time[i : i + 1],
                            np.array([edge]),
                            colours[i],
                            marker,
                            size=7,
                            edge=CLIP_COLOUR,
                            clip=False,
                        )
                    )
            note = clip_text(beyond, extreme([quality], ylim))
        panels.append(charts.Panel("total time [s]", ylabel, xlim, ylim, xlog, ylog, series, note))
    legend = label_width([*wrapped, "Pareto front"]) + 0.6
    return charts.Chart(
        11.5, 4.0, panels, (0.9, legend + 0.2, 0.6, 0.2, 0.9), "Pareto", legend="right"
    )
