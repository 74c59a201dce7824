"""The report's visual vocabulary: what a figure is, and the conventions every figure of
a run follows, whichever module draws it.

The figures themselves are drawn by idea, as light charts (:mod:`rrbench.report.charts`:
SVG text written with numpy; matplotlib only for PNG and PDF files):
:mod:`rrbench.report.series` (one scenario's time series), :mod:`rrbench.report.mechanism`
(the mechanism's snapshots and animation), :mod:`rrbench.report.comparison` (the methods of
one problem side by side, with :mod:`rrbench.report.statistics`), and
:mod:`rrbench.report.encoding` embeds them in the page. Conventions, so that figures read
alike:

- one colour per method identity, fixed for a whole report (:func:`method_colours`);
- units on every axis: joint coordinates in rad or m by joint kind, task
  coordinates and segment points in m (a model may declare ``task_units``),
  objectives in their plugin's ``units``, times in s;
- legends above the axes or outside them, never over the data;
- log axes for quantities that span decades (errors, residuals, step times, gaps),
  with values at or below :data:`LOG_FLOOR` drawn at the floor (:func:`log_values`);
- robust axes (:func:`rrbench.report.style.robust_limits`): values beyond them drawn as
  triangles on the edge, edged in :data:`CLIP_COLOUR`, counted in a note
  (:func:`clip_text`); :func:`mark_clipped` and :func:`clip_note` do it on matplotlib
  axes (the thesis's figures).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from rrbench.report import svg
from rrbench.report.style import CLIP_COLOUR, robust_limits

if TYPE_CHECKING:
    from matplotlib.axes import Axes

    from rrbench.manipulator import Manipulator

#: Task-coordinate names taken for angles [rad] when a model declares no ``task_units``.
ANGLE_NAMES = frozenset(
    ("alpha", "beta", "gamma", "phi", "psi", "theta", "yaw", "pitch", "roll", "angle")
)
#: Smallest value drawn on a log axis; exact zeros (e.g. a closed loop) sit here.
LOG_FLOOR = 1e-16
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
    #: The drawing: a :class:`rrbench.report.charts.Chart` (or a matplotlib figure).
    figure: Any = None
    #: An animated SVG document instead of a chart.
    svg: str | None = None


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


def log_values(values: np.ndarray) -> np.ndarray:
    """``values`` for a log axis: at least :data:`LOG_FLOOR`, NaN where not finite."""
    values = np.asarray(values, dtype=float)
    return np.where(np.isfinite(values), np.maximum(values, LOG_FLOOR), np.nan)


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


def extreme(values: Sequence[np.ndarray], limits: tuple[float, float]) -> float | None:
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
    clip_note(ax, count, extreme([y for _, y, _, _ in series], limits))


def label_width(labels: Sequence[str], points: float = svg.SMALL_PT) -> float:
    """Estimated width [in] of the widest line of ``labels`` set at ``points`` [pt]."""
    longest = max((len(line) for text in labels for line in text.split("\n")), default=0)
    return 0.6 * points / 72.0 * longest


def wide(values: np.ndarray, ratio: float) -> bool:
    """Whether the positive finite ``values`` span more than ``ratio`` (a log axis)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v) & (v > 0)]
    return bool(v.size and v.max() / v.min() > ratio)
