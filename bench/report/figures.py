"""Figures of a run, drawn with matplotlib (Agg canvas, no pyplot state).

Every function takes the tidy tables of a run directory (see bench.run.runner) and
returns a :class:`matplotlib.figure.Figure`, except :func:`animation_svg`, which
returns an animated SVG document, and the figures of the run's timings, drawn anew in
every run (:func:`step_time_figure`, :func:`totals_bar_figure`, :func:`pareto_figure`),
which return a light :class:`bench.report.charts.Chart` (SVG text, no matplotlib).
Conventions, so that figures read alike:

- one colour per method identity, fixed for a whole report (:func:`method_colours`);
- units on every axis: joint coordinates in rad or m by joint kind, task
  coordinates and segment points in m (a model may declare ``task_units``),
  objectives in their plugin's ``units``, times in s;
- legends above the axes or outside them, never over the data;
- log axes for quantities that span decades (errors, residuals, step times, gaps),
  with values at or below :data:`LOG_FLOOR` drawn at the floor.

The optimality gap of a step is gap_k = (phi_k - phi_ref,k) / max(1, |phi_ref,k|)
(bench.run.reference); its ECDF is drawn as COCO draws run-length distributions: the
fraction of all planned steps whose gap is at most a target epsilon, over
log-spaced targets, with steps that were never run or never graded counted as
not reaching any target.
"""

from __future__ import annotations

import io
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from bench.core import STOPPED
from bench.report import charts
from bench.report.style import (
    CLIP_COLOUR,
    grid_margins,
    legend_above,
    new_figure,
    no_minor_ticks,
    robust_limits,
)

if TYPE_CHECKING:
    import pandas as pd
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from bench.manipulator import Manipulator

#: Task-coordinate names taken for angles [rad] when a model declares no ``task_units``.
ANGLE_NAMES = frozenset(
    ("alpha", "beta", "gamma", "phi", "psi", "theta", "yaw", "pitch", "roll", "angle")
)
#: Smallest value drawn on a log axis; exact zeros (e.g. a closed loop) sit here.
LOG_FLOOR = 1e-16
#: Targets of the optimality-gap ECDF: 5 per decade from 1e-9 to 1e1 (COCO's spacing).
GAP_ECDF_TARGETS = np.logspace(-9, 1, 51)
#: Method colours, in order of first appearance (matplotlib's tab10, then tab20's light tones).
PALETTE = (
    "#1f77b4",
    "#ff7f0e",
    "#2ca02c",
    "#d62728",
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#7f7f7f",
    "#bcbd22",
    "#17becf",
    "#aec7e8",
    "#ffbb78",
    "#98df8a",
    "#ff9896",
    "#c5b0d5",
    "#c49c94",
    "#f7b6d2",
    "#dbdb8d",
    "#9edae5",
)
#: Colours of the desired path, forbidden joint ranges and obstacles.
DESIRED_COLOUR = "#222222"
FORBIDDEN_COLOUR = "#f4c7c3"
OBSTACLE_COLOUR = "#9e9e9e"
#: Line styles that tell seeds of one method apart.
SEED_STYLES = ("-", "--", ":", "-.")


@dataclass
class ReportFigure:
    """A figure of the report: a unique file stem, a title and a caption (plain text)."""

    name: str
    title: str
    caption: str
    figure: Figure | None = None
    #: An animated SVG document instead of a matplotlib figure.
    svg: str | None = None
    #: Its embedded HTML (``<img>`` or player) when reused from the report's figure cache.
    embedded: str | None = None
    #: Its key in that cache (None: not cached).
    key: str | None = None
    #: Drawn in milliseconds (a :class:`bench.report.charts.Chart` of the run's timings,
    #: new in every run): neither kept in the cache nor counted as work to share out.
    light: bool = False


# -- conventions ---------------------------------------------------------------------


def method_colours(methods: Sequence[str]) -> dict[str, str]:
    """One colour per method identity, in order of first appearance (hex strings)."""
    colours: dict[str, str] = {}
    for name in methods:
        if name in colours:
            continue
        i = len(colours)
        if i < len(PALETTE):
            colours[name] = PALETTE[i]
        else:  # beyond the palette: evenly spaced hues, darker than the light tones
            import colorsys

            hue = (i * 0.618033988749895) % 1.0
            r, g, b = colorsys.hsv_to_rgb(hue, 0.75, 0.7)
            colours[name] = f"#{int(r * 255):02x}{int(g * 255):02x}{int(b * 255):02x}"
    return colours


def joint_unit(model: Manipulator, index: int) -> str:
    """Unit of joint ``index``: rad for revolute joints, m for prismatic ones."""
    return "rad" if model.joints[index].kind == "revolute" else "m"


def task_units(model: Manipulator | None, names: Sequence[str]) -> tuple[str, ...]:
    """Units of the task coordinates: the model's ``task_units`` if it declares them, else m.

    The benchmark's tasks are tip positions [m]; a model whose task includes an
    orientation declares ``task_units = ("m", "m", "rad")`` on its class. Undeclared,
    a coordinate named as an angle (:data:`ANGLE_NAMES`: alpha, yaw, pitch, roll, ...)
    is in rad and every other one in m.
    """
    declared = getattr(model, "task_units", None) if model is not None else None
    if declared and len(declared) == len(names):
        return tuple(str(u) for u in declared)
    return tuple("rad" if n.lower() in ANGLE_NAMES else "m" for n in names)


def integral_units(units: str) -> str:
    """Unit of the time integral of an objective with ``units``: "J" gives "J s"."""
    return "s" if units in ("", "1") else f"{units} s"


def wrap_label(text: str, width: int = 34) -> str:
    """A legend or tick label broken into lines of at most ``width`` characters where it
    can be: after the ``[`` and the commas of a parametrized name, never inside a word."""
    lines = [""]
    for token in re.split(r"(?<=[\[,])", text):
        if lines[-1] and len(lines[-1]) + len(token) > width:
            lines.append("")
        lines[-1] += token
    return "\n".join(lines)


def _log_values(values: np.ndarray) -> np.ndarray:
    values = np.asarray(values, dtype=float)
    return np.where(np.isfinite(values), np.maximum(values, LOG_FLOOR), np.nan)


def _note(ax: Axes, text: str) -> None:
    ax.text(
        0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", color="#666666", wrap=True
    )


# -- robust axes ---------------------------------------------------------------------------


def mark_clipped(
    ax: Axes,
    x: np.ndarray,
    y: np.ndarray,
    limits: tuple[float, float],
    colour: str,
    horizontal: bool = False,
) -> int:
    """Draw the points of (x, y) beyond ``limits`` on the axis edge, as triangles pointing
    the way they went (in ``colour``, edged red); the count of such points. With
    ``horizontal`` the limits are those of the x axis (bars) and ``y`` is the value."""
    y = np.asarray(y, dtype=float)
    x = np.asarray(x, dtype=float)
    lo, hi = limits
    count = 0
    for side, where, marker in (
        (hi, y > hi, ">" if horizontal else "^"),
        (lo, y < lo, "<" if horizontal else "v"),
    ):
        if not where.any():
            continue
        count += int(where.sum())
        edge = np.full(int(where.sum()), side)
        px, py = (edge, x[where]) if horizontal else (x[where], edge)
        ax.plot(
            px,
            py,
            marker,
            ls="none",
            color=colour,
            mec=CLIP_COLOUR,
            mew=1.0,
            ms=7,
            clip_on=False,
            zorder=5,
        )
    return count


def clip_text(count: int, largest: float | None = None) -> str:
    """The note of ``count`` values beyond an axis (marked by triangles), with the most
    extreme of them; empty for none."""
    if count <= 0:
        return ""
    text = f"{count} value{'s' if count != 1 else ''} beyond the axis (triangles)"
    if largest is not None and math.isfinite(largest):
        text += f", extreme {largest:.3g}"
    return text


def clip_note(ax: Axes, count: int, largest: float | None = None) -> None:
    """Say on the axes that ``count`` values lie beyond them (marked by triangles)."""
    text = clip_text(count, largest)
    if not text:
        return
    ax.text(
        0.99,
        0.01,
        text,
        transform=ax.transAxes,
        ha="right",
        va="bottom",
        fontsize="x-small",
        color=CLIP_COLOUR,
        bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.8, "pad": 1.0},
    )


def _extreme(values: Sequence[np.ndarray], limits: tuple[float, float]) -> float | None:
    """The value farthest beyond ``limits`` among ``values`` (None if none is)."""
    lo, hi = limits
    worst, far = None, 0.0
    for v in values:
        v = np.asarray(v, dtype=float)
        v = v[np.isfinite(v)]
        for w in v[(v > hi) | (v < lo)]:
            d = max(w - hi, lo - w)
            if d > far:
                worst, far = float(w), d
    return worst


def _robust_y(
    ax: Axes,
    series: Sequence[tuple[np.ndarray, np.ndarray, str, bool]],
    include: Sequence[float] = (),
) -> None:
    """Robust y limits of line series (x, y, colour, finished): the limits from the
    finished series (all, if none finished), every point beyond them marked."""
    deciding = [y for _, y, _, done in series if done] or [y for _, y, _, _ in series]
    limits = robust_limits(deciding, include)
    ax.set_ylim(*limits)
    count = sum(mark_clipped(ax, x, y, limits, c) for x, y, c, _ in series)
    clip_note(ax, count, _extreme([y for _, y, _, _ in series], limits))


# -- per scenario ----------------------------------------------------------------------


def tip_path_figure(
    steps: pd.DataFrame, task_names: Sequence[str], units: Sequence[str], colour: str
) -> Figure:
    """Desired and achieved task path in the plane of the first two task coordinates.

    A one-dimensional task is drawn against time instead; further coordinates
    (a third position, an orientation) get a panel against time beside the path.
    """
    names = list(task_names)
    extra = names[2:]
    fig = new_figure(4.6 + 3.4 * bool(extra), 4.4, layout=None)
    axes = fig.subplots(1, 1 + bool(extra), squeeze=False)[0]
    grid_margins(fig, 1, 1 + bool(extra), 0.8, 0.15, 0.5, 0.42, 0.9, 0.0)
    ax = axes[0]
    t = steps["t"].to_numpy()
    if len(names) >= 2:
        (a, b), (ua, ub) = names[:2], units[:2]
        ax.plot(
            steps[f"{a}_desired"],
            steps[f"{b}_desired"],
            color=DESIRED_COLOUR,
            ls="--",
            lw=1.2,
            label="desired",
        )
        ax.plot(steps[a], steps[b], color=colour, lw=2.0, alpha=0.85, label="achieved")
        ax.plot(steps[a].iloc[:1], steps[b].iloc[:1], "o", color=colour, ms=6, label="start")
        ax.plot(steps[a].iloc[-1:], steps[b].iloc[-1:], "s", color=colour, ms=6, label="end")
        ax.set_xlabel(f"{a} [{ua}]")
        ax.set_ylabel(f"{b} [{ub}]")
        ax.set_aspect("equal", adjustable="datalim")
    else:
        (a,), (ua,) = names, units
        ax.plot(t, steps[f"{a}_desired"], color=DESIRED_COLOUR, ls="--", label="desired")
        ax.plot(t, steps[a], color=colour, lw=2.0, label="achieved")
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"{a} [{ua}]")
    ax.grid(True, alpha=0.3)
    legend_above(ax, ncols=4)
    if extra:
        ax2 = axes[1]
        for j, name in enumerate(extra):
            c = PALETTE[(j + 2) % len(PALETTE)]
            ax2.plot(t, steps[f"{name}_desired"], color=DESIRED_COLOUR, ls="--", lw=1.0)
            ax2.plot(t, steps[name], color=c, lw=1.6, label=f"{name} [{units[2 + j]}]")
        ax2.set_xlabel("t [s]")
        ax2.set_ylabel("task coordinate [" + ", ".join(sorted(set(units[2:]))) + "]")
        ax2.grid(True, alpha=0.3)
        legend_above(ax2, ncols=2)
    return fig


def joint_trajectories_figure(
    steps: pd.DataFrame, model: Manipulator, colour: str, ncols: int = 4
) -> Figure:
    """Every joint coordinate q_i(t), with the ranges outside its limits shaded."""
    n = model.n_joints
    ncols = min(ncols, n)
    nrows = math.ceil(n / ncols)
    fig = new_figure(3.25 * ncols, 2.0 * nrows + 0.55, layout=None)
    axes = fig.subplots(nrows, ncols, squeeze=False, sharex=True)
    grid_margins(fig, nrows, ncols, 0.75, 0.15, 0.5, 0.3, 0.78, 0.42)
    t = steps["t"].to_numpy()
    for i, name in enumerate(model.joint_names):
        ax = axes[i // ncols][i % ncols]
        q = steps[f"q_{name}"].to_numpy(dtype=float)
        lo, hi = float(model.lower[i]), float(model.upper[i])
        limits = [v for v in (lo, hi) if math.isfinite(v)]
        y0, y1 = robust_limits([q], include=limits, pad=0.08)
        if y1 - y0 < 1e-3:
            y0, y1 = (y0 + y1) / 2 - 5e-4, (y0 + y1) / 2 + 5e-4
        if math.isfinite(lo):
            ax.axhspan(y0, lo, color=FORBIDDEN_COLOUR, lw=0)
            ax.axhline(lo, color="#c0392b", lw=0.8, ls="--")
        if math.isfinite(hi):
            ax.axhspan(hi, y1, color=FORBIDDEN_COLOUR, lw=0)
            ax.axhline(hi, color="#c0392b", lw=0.8, ls="--")
        ax.plot(t, q, color=colour, lw=1.6)
        ax.set_ylim(y0, y1)
        clip_note(ax, mark_clipped(ax, t, q, (y0, y1), colour))
        ax.ticklabel_format(axis="y", useOffset=False)  # no offset text over the title
        role = "active" if model.joints[i].active else "passive"
        limits = "" if math.isfinite(lo) or math.isfinite(hi) else ", no limits"
        ax.set_title(f"{name} ({role}{limits})", fontsize="medium")
        ax.set_ylabel(f"{name} [{joint_unit(model, i)}]")
        ax.grid(True, alpha=0.3)
        if i // ncols == nrows - 1 or i + ncols >= n:
            ax.set_xlabel("t [s]")
            ax.xaxis.set_tick_params(labelbottom=True)
    for j in range(n, nrows * ncols):
        axes[j // ncols][j % ncols].set_visible(False)
    return fig


def time_series_figure(
    steps: pd.DataFrame,
    objective: str,
    units: str,
    colour: str,
    task_unit: str = "m",
    has_loops: bool = True,
    reference: str = "",
) -> Figure:
    """Two panels: objective against time (with the reference where graded; robust y
    axis, :func:`robust_limits`); task error and loop-closure residual against time (log).
    The wall time of each step is :func:`step_time_figure` (it changes from run to run)."""
    fig = new_figure(9.0, 3.5, layout=None)
    ax_obj, ax_err = fig.subplots(1, 2)
    grid_margins(fig, 1, 2, 0.8, 0.15, 0.5, 0.42, 0.95, 0.0)
    t = steps["t"].to_numpy()
    ax_obj.plot(t, steps["objective_value"], color=colour, lw=1.8, label=objective)
    ref = steps["reference_value"] if "reference_value" in steps else None
    if ref is not None and np.isfinite(ref.to_numpy(dtype=float)).any():
        ax_obj.plot(t, ref, color=DESIRED_COLOUR, ls="--", lw=1.0, label=f"reference: {reference}")
    ax_obj_series = [(t, steps["objective_value"].to_numpy(dtype=float), colour, True)]
    if ref is not None:
        ax_obj_series.append((t, ref.to_numpy(dtype=float), DESIRED_COLOUR, True))
    _robust_y(ax_obj, ax_obj_series)
    ax_obj.set_xlabel("t [s]")
    ax_obj.set_ylabel(f"{objective} [{units or '1'}]")
    ax_obj.grid(True, alpha=0.3)
    legend_above(ax_obj, ncols=2)

    ax_err.semilogy(t, _log_values(steps["task_error"]), color=colour, lw=1.6, label="task error")
    if has_loops:
        ax_err.semilogy(
            t,
            _log_values(steps["loop_residual"]),
            color=colour,
            lw=1.2,
            ls=":",
            label="loop-closure residual",
        )
    no_minor_ticks(ax_err)
    ax_err.set_xlabel("t [s]")
    ax_err.set_ylabel(f"error [{task_unit}]")
    ax_err.grid(True, which="major", alpha=0.3)
    legend_above(ax_err, ncols=2)
    return fig


def step_time_figure(steps: pd.DataFrame, colour: str) -> charts.Chart:
    """Wall time of each step [s] against the step index, on a log axis: a thin line
    through every step, dots where the step converged, red crosses where it did not.

    The axis follows :func:`robust_limits` of the logarithms (a few very slow steps,
    e.g. a first step that compiles, do not decide it); steps beyond it are triangles
    on its edge, counted in a note. A light chart (bench.report.charts, no
    matplotlib): the timings change in every run, so this figure is drawn every time.
    """
    step = steps["step"].to_numpy(dtype=float)
    wall = _log_values(steps["wall_time"])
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
    beyond = 0
    for edge, where, marker in ((ylim[1], wall > ylim[1], "^"), (ylim[0], wall < ylim[0], "v")):
        if where.any():
            beyond += int(where.sum())
            edges = np.full(int(where.sum()), edge)
            series.append(
                charts.Series(
                    step[where], edges, colour, marker, size=7, edge=CLIP_COLOUR, clip=False
                )
            )
    panel = charts.Panel(
        "step (index)",
        "step wall time [s]",
        (first - margin, last + margin),
        ylim,
        ylog=True,
        series=series,
        note=clip_text(beyond, _extreme([wall], ylim)),
    )
    return charts.Chart(4.6, 3.5, [panel], title="Step time")


def _projection_axes(points: np.ndarray) -> tuple[int, int]:
    """The two coordinates a drawing shows: x, y in the plane; in space the pair of
    axes along which the links move over the largest extent."""
    dim = points.shape[-1]
    if dim == 2:
        return 0, 1
    flat = points.reshape(-1, dim)
    spread = np.nanmax(flat, axis=0) - np.nanmin(flat, axis=0)
    a, b = sorted(np.argsort(spread)[-2:])
    return int(a), int(b)


def _fixed_points(points: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Segment end points that never move (ground pivots), shape (p, dim)."""
    ends = points.reshape(points.shape[0], -1, points.shape[-1])  # (frames, 2 s, dim)
    still = np.all(np.ptp(ends, axis=0) < tol, axis=-1)
    fixed = ends[0, still]
    return np.unique(np.round(fixed, 9), axis=0) if len(fixed) else fixed


def _joint_groups(first: np.ndarray, tol: float = 1e-6) -> list[int]:
    """Indices of the distinct segment end points of one frame (each joint drawn once)."""
    ends = first.reshape(-1, first.shape[-1])
    keep: list[int] = []
    for i, p in enumerate(ends):
        if all(np.linalg.norm(p - ends[j]) > tol for j in keep):
            keep.append(i)
    return keep


def obstacle_array(obstacles: Sequence[float] | np.ndarray, dim: int) -> np.ndarray:
    """Obstacles as rows (centre, radius) [m], shape (k, dim + 1): a flat tuple
    (x, y, r, ...) for a planar model, (x, y, z, r, ...) for a spatial one."""
    flat = np.asarray(obstacles, dtype=float).ravel()
    flat = flat[: len(flat) // (dim + 1) * (dim + 1)]
    return flat.reshape(-1, dim + 1)


def _draw_obstacles(ax: Axes, obstacles: np.ndarray, axes: tuple[int, int]) -> None:
    """Surfaces of influence as discs; a sphere projects onto the drawing plane as the
    disc of its radius."""
    from matplotlib.patches import Circle

    a, b = axes
    for k, row in enumerate(obstacles):
        ax.add_patch(
            Circle(
                (row[a], row[b]),
                row[-1],
                facecolor=OBSTACLE_COLOUR,
                alpha=0.35,
                edgecolor="#555555",
                ls="--",
                lw=1.0,
                label="obstacle surface of influence" if k == 0 else None,
            )
        )


def _workspace_limits(
    points: np.ndarray, axes: tuple[int, int], obstacles: np.ndarray
) -> tuple[tuple[float, float], tuple[float, float]]:
    a, b = axes
    xs = [np.nanmin(points[..., a]), np.nanmax(points[..., a])]
    ys = [np.nanmin(points[..., b]), np.nanmax(points[..., b])]
    for row in obstacles:
        xs += [row[a] - row[-1], row[a] + row[-1]]
        ys += [row[b] - row[-1], row[b] + row[-1]]
    pad = 0.06 * max(max(xs) - min(xs), max(ys) - min(ys), 1e-3)
    return (min(xs) - pad, max(xs) + pad), (min(ys) - pad, max(ys) + pad)


def _axis_name(dim: int, index: int) -> str:
    return "xyz"[index] if dim <= 3 else f"p{index}"


def snapshots_figure(
    points: np.ndarray,
    t: np.ndarray,
    tip: np.ndarray | None,
    desired: np.ndarray | None,
    colour: str,
    obstacles: Sequence[float] | np.ndarray = (),
    count: int = 5,
) -> Figure:
    """The manipulator drawn at ``count`` evenly spaced steps, one panel each.

    ``points``: segment end points of every step [m], shape (steps, segments, 2, dim);
    ``tip``/``desired``: achieved and desired tip path in the same plane [m] (or None).
    Links are the model's segments, joints the distinct segment ends, ground pivots the
    ends that never move; ``obstacles`` (flat (x, y, r, ...) or (x, y, z, r, ...) [m], see
    :func:`obstacle_array`) are drawn as their surfaces of influence.
    """
    frames = points.shape[0]
    count = max(1, min(count, frames))
    picks = np.unique(np.linspace(0, frames - 1, count).round().astype(int))
    dim = points.shape[-1]
    a, b = _projection_axes(points)
    obstacles = obstacle_array(obstacles, dim)
    xlim, ylim = _workspace_limits(points, (a, b), obstacles)
    fixed = _fixed_points(points)
    joints = _joint_groups(points[0])
    fig = new_figure(2.75 * len(picks) + 0.6, 3.4, layout=None)
    axes = fig.subplots(1, len(picks), squeeze=False, sharex=True, sharey=True)[0]
    grid_margins(fig, 1, len(picks), 0.62, 0.1, 0.5, 0.3, 0.16, 0.0)
    for ax, k in zip(axes, picks, strict=True):
        _draw_obstacles(ax, obstacles, (a, b))
        if desired is not None:
            ax.plot(desired[:, 0], desired[:, 1], color=DESIRED_COLOUR, ls="--", lw=0.8)
        if tip is not None:
            ax.plot(tip[: k + 1, 0], tip[: k + 1, 1], color=colour, lw=1.0, alpha=0.7)
        seg = points[k]
        for s in range(seg.shape[0]):
            ax.plot(
                seg[s, :, a], seg[s, :, b], color=colour, lw=2.6, solid_capstyle="round", zorder=3
            )
        ends = seg.reshape(-1, dim)[joints]
        ax.plot(ends[:, a], ends[:, b], "o", ms=4.2, mfc="white", mec="#333333", mew=0.9, zorder=4)
        if len(fixed):
            ax.plot(fixed[:, a], fixed[:, b], "s", ms=6.5, color="#333333", zorder=5)
        ax.set_title(f"t = {t[k]:.2f} s (step {k})", fontsize="medium")
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel(f"{_axis_name(dim, a)} [m]")
        ax.grid(True, alpha=0.25)
    axes[0].set_ylabel(f"{_axis_name(dim, b)} [m]")
    return fig


def animation_svg(
    points: np.ndarray,
    t: np.ndarray,
    tip: np.ndarray | None,
    desired: np.ndarray | None,
    colour: str,
    obstacles: Sequence[float] | np.ndarray = (),
    frames: int = 60,
    inline: bool = True,
    salt: str = "rr",
) -> str:
    """An SVG that animates the whole motion in real time (SMIL ``<animate>``, no script).

    The axes, the desired and achieved tip paths, obstacles and ground pivots are drawn
    by matplotlib; the links, joints and tip are paths whose ``d`` attribute is
    interpolated linearly between ``frames`` key frames at their trajectory times.
    With ``inline`` the document is prepared for embedding in HTML (no XML prologue,
    namespaces, metadata or comments); otherwise it is a standalone SVG file.
    """
    n = points.shape[0]
    dim = points.shape[-1]
    a, b = _projection_axes(points)
    obstacles = obstacle_array(obstacles, dim)
    xlim, ylim = _workspace_limits(points, (a, b), obstacles)
    fig = new_figure(5.6, 5.0)
    fig.set_dpi(72)  # the SVG backend works in points: display pixels at 72 dpi are SVG units
    ax = fig.add_subplot()
    _draw_obstacles(ax, obstacles, (a, b))
    if desired is not None:
        ax.plot(desired[:, 0], desired[:, 1], color=DESIRED_COLOUR, ls="--", lw=0.9)
    if tip is not None:
        ax.plot(tip[:, 0], tip[:, 1], color=colour, lw=0.9, alpha=0.55)
    fixed = _fixed_points(points)
    if len(fixed):
        ax.plot(fixed[:, a], fixed[:, b], "s", ms=7, color="#333333", zorder=5)
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel(f"{_axis_name(dim, a)} [m]")
    ax.set_ylabel(f"{_axis_name(dim, b)} [m]")
    ax.grid(True, alpha=0.25)
    fig.draw_without_rendering()  # fix the layout, then freeze it: savefig keeps these axes
    fig.set_layout_engine("none")
    height = fig.bbox.height

    def to_svg(xy: np.ndarray) -> np.ndarray:
        disp = ax.transData.transform(xy.reshape(-1, 2)).reshape(xy.shape)
        disp[..., 1] = height - disp[..., 1]
        return disp

    keys = np.unique(np.linspace(0, n - 1, max(2, min(frames, n))).round().astype(int))
    seg = to_svg(points[keys][..., [a, b]])  # (k, segments, 2, 2)
    moving = np.ptp(points.reshape(n, -1, dim), axis=0).max(axis=-1) >= 1e-9
    joints = [j for j in _joint_groups(points[0]) if moving[j]]
    ends = seg.reshape(len(keys), -1, 2)[:, joints]
    duration = float(t[keys[-1]] - t[keys[0]])
    key_times = (t[keys] - t[keys[0]]) / duration if duration > 0 else np.linspace(0, 1, len(keys))

    def fmt(v: float) -> str:
        return f"{v:.1f}".rstrip("0").rstrip(".")

    def links_d(frame: np.ndarray) -> str:
        return " ".join(
            f"M{fmt(s[0, 0])} {fmt(s[0, 1])}L{fmt(s[1, 0])} {fmt(s[1, 1])}" for s in frame
        )

    def dots_d(frame: np.ndarray) -> str:
        return " ".join(f"M{fmt(p[0])} {fmt(p[1])}h0" for p in frame)

    timing = (
        f'dur="{max(duration, 1e-3):.4g}s" repeatCount="indefinite" calcMode="linear" '
        f'keyTimes="{";".join(f"{v:.5f}" for v in key_times)}"'
    )

    def animated(d_values: list[str], style: str) -> str:
        return (
            f'<path d="{d_values[0]}" style="{style}">'
            f'<animate attributeName="d" {timing} values="{";".join(d_values)}"/></path>'
        )

    # The joints: one animated path drawn twice (a dark disc under a white one) by <use>,
    # which inherits the stroke it sets, so that the key frames are stored once.
    dots_id = f"rr-joints-{re.sub(r'[^A-Za-z0-9-]', '-', salt)}"
    joints_path = animated([dots_d(f) for f in ends], "fill:none;stroke-linecap:round")
    joints_path = joints_path.replace("<path ", f'<path id="{dots_id}" ', 1)
    layers = [
        animated(
            [links_d(f) for f in seg],
            f"fill:none;stroke:{colour};stroke-width:3.2;stroke-linecap:round",
        ),
        f"<defs>{joints_path}</defs>",
        f'<use href="#{dots_id}" style="stroke:#333333;stroke-width:7"/>',
        f'<use href="#{dots_id}" style="stroke:#ffffff;stroke-width:4"/>',
    ]
    if tip is not None:
        tip_svg = to_svg(tip[keys])
        layers.append(
            animated(
                [dots_d(p[None]) for p in tip_svg],
                "fill:none;stroke:#000000;stroke-width:6;stroke-linecap:round",
            )
        )
    group = '<g class="rr-motion">' + "".join(layers) + "</g>"
    document = render_svg(fig, inline=inline, salt=salt)
    end = document.rfind("</svg>")
    return document[:end] + group + document[end:]


# -- across methods on one problem -----------------------------------------------------


def objective_overlay_figure(
    curves: Sequence[tuple[str, str, str, pd.DataFrame]],
    objective: str,
    units: str,
    finished: Sequence[bool] | None = None,
) -> Figure:
    """Objective against time of every scenario of one problem, overlaid.

    ``curves``: (label, colour, line style, steps) per scenario; ``finished``: whether
    each ran to the end (default all). The y axis follows :func:`robust_limits` over the
    finished scenarios; values beyond it are marked on its edge.
    """
    fig = new_figure(9.0, 3.9, layout="constrained")
    ax = fig.add_subplot()
    for i, (label, colour, style, steps) in enumerate(curves):
        # widest first, so that curves that coincide stay visible under one another
        width = 1.2 + 2.2 * (len(curves) - 1 - i) / max(len(curves) - 1, 1)
        ax.plot(steps["t"], steps["objective_value"], color=colour, ls=style, lw=width, label=label)
    done = list(finished) if finished is not None else [True] * len(curves)
    _robust_y(
        ax,
        [
            (
                c[3]["t"].to_numpy(dtype=float),
                c[3]["objective_value"].to_numpy(dtype=float),
                c[1],
                d,
            )
            for c, d in zip(curves, done, strict=True)
        ],
    )
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"{objective} [{units or '1'}]")
    ax.grid(True, alpha=0.3)
    _outside_legend(fig, ax, [wrap_label(c[0]) for c in curves])
    return fig


def _outside_legend(fig: Figure, ax: Axes, labels: Sequence[str]) -> None:
    handles = ax.get_legend_handles_labels()[0]
    if handles:
        fig.legend(handles, labels, loc="outside right upper", frameon=False, fontsize="small")


def _label_width(labels: Sequence[str], points: float = charts.SMALL_PT) -> float:
    """Estimated width [in] of the widest line of ``labels`` set at ``points`` [pt]."""
    longest = max((len(line) for text in labels for line in text.split("\n")), default=0)
    return 0.6 * points / 72.0 * longest


def cumulative_integral(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The running trapezoidal integral of y dt from t_0, shape (len(t),) [y units x s]:
    its last value is the summary's ``objective_integral``."""
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    return np.concatenate([[0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t))])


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
    difference, the path gap's numerator. A light chart (bench.report.charts).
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
    bars beyond it marked by triangles on its edge. A light chart (bench.report.charts):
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
    left = _label_width(wrapped) + 0.3
    return charts.Chart(
        12.0, 1.0 + 0.42 * count + 0.6, panels, (left, 0.2, 0.6, 0.35, 0.3), "Totals"
    )


def gap_ecdf(gaps: np.ndarray, planned: int, targets: np.ndarray = GAP_ECDF_TARGETS) -> np.ndarray:
    """Fraction of the ``planned`` steps whose optimality gap is at most each target.

    Steps beyond ``len(gaps)`` (never run) and NaN gaps (not graded) count as not
    reaching any target; negative gaps (below the reference within its tolerance)
    reach every target.
    """
    gaps = np.asarray(gaps, dtype=float)
    graded = gaps[np.isfinite(gaps)]
    if planned <= 0:
        return np.zeros(len(targets))
    return np.sum(graded[None, :] <= np.asarray(targets)[:, None], axis=1) / planned


def gap_ecdf_figure(
    entries: Sequence[tuple[str, str, str, np.ndarray, int]],
    targets: np.ndarray = GAP_ECDF_TARGETS,
) -> Figure:
    """ECDF of the per-step optimality gap over log-spaced targets (COCO style).

    ``entries``: (label, colour, line style, per-step gaps, planned steps) per scenario.
    """
    fig = new_figure(9.0, 3.9)
    ax = fig.add_subplot()
    for label, colour, style, gaps, planned in entries:
        frac = gap_ecdf(gaps, planned, targets)
        ax.step(targets, frac, where="post", color=colour, ls=style, lw=1.8, label=label)
        ax.plot(targets[::5], frac[::5], "o", color=colour, ms=3.5)
    ax.set_xscale("log")
    no_minor_ticks(ax)
    ax.set_xlim(targets[0], targets[-1])
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("target optimality gap ε [relative, 1]")
    ax.set_ylabel("fraction of steps with gap ≤ ε [1]")
    ax.grid(True, which="major", alpha=0.3)
    _outside_legend(fig, ax, [wrap_label(e[0]) for e in entries])
    return fig


def pareto_front(cost: np.ndarray, quality: np.ndarray) -> np.ndarray:
    """Indices of the non-dominated points when both cost and quality are minimised,
    ordered by increasing cost (ties: the better quality first)."""
    cost, quality = np.asarray(cost, dtype=float), np.asarray(quality, dtype=float)
    ok = np.flatnonzero(np.isfinite(cost) & np.isfinite(quality))
    order = ok[np.lexsort((quality[ok], cost[ok]))]
    front: list[int] = []
    best = math.inf
    for i in order:
        if quality[i] < best:
            front.append(int(i))
            best = quality[i]
    return np.array(front, dtype=int)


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
    light chart (bench.report.charts): the times change in every run.
    """
    time = rows["total_time"].to_numpy(dtype=float)
    wrapped = [wrap_label(lab) for lab in labels]
    xlog = _wide(time, 20.0)
    xlim = charts.auto_limits([time], log=xlog)
    panels = []
    for column, ylabel, log_values in (
        ("objective_integral", f"objective integral [{integral_units(units)}]", False),
        ("max_task_error", f"max task error [{task_unit}]", True),
    ):
        quality = rows[column].to_numpy(dtype=float)
        if log_values:
            quality = _log_values(quality)
        ylog = log_values and _wide(quality, 20.0)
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
        if log_values or not np.isfinite(quality).any():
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
            note = clip_text(beyond, _extreme([quality], ylim))
        panels.append(charts.Panel("total time [s]", ylabel, xlim, ylim, xlog, ylog, series, note))
    legend = _label_width([*wrapped, "Pareto front"]) + 0.6
    return charts.Chart(
        11.5, 4.0, panels, (0.9, legend + 0.2, 0.6, 0.2, 0.9), "Pareto", legend="right"
    )


def _wide(values: np.ndarray, ratio: float) -> bool:
    """Whether the positive finite ``values`` span more than ``ratio`` (a log axis)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v) & (v > 0)]
    return bool(v.size and v.max() / v.min() > ratio)


# -- rendering -------------------------------------------------------------------------


def image_html(fig: Figure | charts.Chart, alt: str) -> str:
    """The ``<img>`` of a figure, its picture inline as a data URI: a PNG of a matplotlib
    figure (:func:`render_png`), the SVG of a :class:`bench.report.charts.Chart`. ``alt``
    is HTML-escaped text."""
    import base64

    if isinstance(fig, charts.Chart):
        data = base64.b64encode(fig.svg().encode("utf-8")).decode("ascii")
        return f'<img src="data:image/svg+xml;base64,{data}" alt="{alt}">'
    data = base64.b64encode(render_png(fig)).decode("ascii")
    return f'<img src="data:image/png;base64,{data}" alt="{alt}">'


def render_png(fig: Figure, colours: int = 256) -> bytes:
    """The figure as a PNG with an adaptive palette of ``colours`` (about a third of the
    size of full colour; antialiased line art loses nothing visible)."""
    from PIL import Image

    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    image = Image.fromarray(rgba[..., :3].copy(), "RGB")
    # fast octree: a tenth of median cut's time, and smaller files on line art
    image = image.quantize(colors=colours, method=Image.Quantize.FASTOCTREE, dither=0)
    out = io.BytesIO()
    image.save(out, format="PNG")
    return out.getvalue()


_SVG_STRIP = (
    re.compile(r"<\?xml.*?\?>", re.S),
    re.compile(r"<!DOCTYPE.*?>", re.S),
    re.compile(r"<!--.*?-->", re.S),
    re.compile(r"<metadata>.*?</metadata>", re.S),
    re.compile(r"<style[^>]*>.*?</style>", re.S),
    re.compile(r'\s+xmlns(:\w+)?="[^"]*"'),
)


def render_svg(fig: Figure, inline: bool = False, salt: str = "rr") -> str:
    """The figure as SVG text (text kept as text). ``inline`` strips what HTML does not
    need and must not carry: the XML prologue, DOCTYPE, namespace URIs, metadata,
    comments and the global style sheet; ``xlink:href`` becomes ``href``. ``salt`` makes
    the element ids unique when several SVGs share one page (and keeps them reproducible)."""
    import matplotlib

    out = io.StringIO()
    with matplotlib.rc_context({"svg.fonttype": "none", "svg.hashsalt": salt}):
        fig.savefig(out, format="svg", metadata={"Date": None})
    text = out.getvalue()
    if inline:
        for pattern in _SVG_STRIP:
            text = pattern.sub("", text)
        text = text.replace("xlink:href=", "href=").strip()
    return text


def close(fig: Any) -> None:
    """Release a figure's memory (figures made here are not tracked by pyplot)."""
    if fig is not None:
        fig.clear()
