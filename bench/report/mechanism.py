"""The mechanism drawn: what the worker records of a scenario's motion, its snapshots and
its animation, as light charts (:mod:`rrbench.report.charts`, no matplotlib).

Drawing a link needs the model's geometry (its segment end points at each configuration),
which only a built model gives: the worker that ran the scenario, which holds the model,
records :func:`motion_record` as the scenario ends (``motions/KEY.json`` of the
run directory), and the report draws from that record alone. The record holds:

- the segment end points p [m] at up to :data:`KEY_FRAMES` evenly spaced steps with a
  finite configuration, shape (frames, segments, 2, dim), with those steps' indices and
  times t [s];
- each joint's name, kind (revolute: rad, prismatic: m), role (active or passive) and
  limits [rad or m], the number of loop-closure equations and the task's units: what
  the joint and error figures say of the model.

A run directory written before records existed is drawn by building the model in the
report's process (:func:`motion_record` on it), seconds instead of milliseconds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from rrbench.report import charts, svg
from rrbench.report.figures import DESIRED_COLOUR, OBSTACLE_COLOUR

if TYPE_CHECKING:
    from rrbench.manipulator import Manipulator

#: Steps of the motion recorded (the animation's key frames; the snapshots pick among them).
KEY_FRAMES = 61
#: Version of the record's layout (a reader refuses another).
RECORD_FORMAT = 1
#: Colour of the ground pivots and of the joints' edges.
PIVOT_COLOUR = "#333333"


@dataclass(frozen=True)
class JointInfo:
    """What a figure says of one joint: its name, kind, role and limits [rad or m]."""

    name: str
    kind: str
    active: bool
    lower: float
    upper: float

    @property
    def unit(self) -> str:
        """rad for a revolute joint, m for a prismatic one."""
        return "rad" if self.kind == "revolute" else "m"


@dataclass(frozen=True)
class Motion:
    """A scenario's recorded motion (see the module docstring)."""

    steps: np.ndarray
    t: np.ndarray
    points: np.ndarray
    joints: tuple[JointInfo, ...]
    loops: int
    task_units: tuple[str, ...] | None = None

    def to_json(self) -> dict[str, Any]:
        """The record as JSON values (infinite limits as null)."""

        def finite(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        return {
            "format": RECORD_FORMAT,
            "steps": [int(s) for s in self.steps],
            "t": [float(v) for v in self.t],
            "points": np.round(self.points, 9).tolist(),
            "joints": [
                {
                    "name": j.name,
                    "kind": j.kind,
                    "active": j.active,
                    "lower": finite(j.lower),
                    "upper": finite(j.upper),
                }
                for j in self.joints
            ],
            "loops": self.loops,
            "task_units": list(self.task_units) if self.task_units is not None else None,
        }

    @classmethod
    def from_json(cls, data: Any) -> Motion | None:
        """The record read back; None for anything that is not a record of this format."""
        try:
            if not isinstance(data, dict) or data.get("format") != RECORD_FORMAT:
                return None
            joints = tuple(
                JointInfo(
                    str(j["name"]),
                    str(j["kind"]),
                    bool(j["active"]),
                    -math.inf if j["lower"] is None else float(j["lower"]),
                    math.inf if j["upper"] is None else float(j["upper"]),
                )
                for j in data["joints"]
            )
            points = np.asarray(data["points"], dtype=float)
            steps = np.asarray(data["steps"], dtype=int)
            t = np.asarray(data["t"], dtype=float)
            units = data.get("task_units")
            if len(points) and (points.ndim != 4 or points.shape[2] != 2):
                return None
            if not (len(points) == len(steps) == len(t)):
                return None
            return cls(
                steps,
                t,
                points,
                joints,
                int(data["loops"]),
                tuple(map(str, units)) if units is not None else None,
            )
        except (KeyError, TypeError, ValueError):
            return None


def motion_record(
    model: Manipulator, q: np.ndarray, t: np.ndarray, frames: int = KEY_FRAMES
) -> Motion:
    """The motion of configurations ``q`` (steps, n) at times ``t`` [s] on ``model``:
    segment end points at up to ``frames`` evenly spaced steps whose configuration and
    points are finite, and what the figures say of the model's joints."""
    q = np.asarray(q, dtype=float)
    t = np.asarray(t, dtype=float)
    joints = tuple(
        JointInfo(j.name, j.kind, bool(j.active), float(lo), float(hi))
        for j, lo, hi in zip(model.joints, model.lower, model.upper, strict=True)
    )
    units = getattr(model, "task_units", None)
    units = tuple(map(str, units)) if units else None
    rows = np.flatnonzero(np.all(np.isfinite(q), axis=1)) if q.ndim == 2 else np.zeros(0, int)
    dim = len(model.spec.gravity)
    empty = np.zeros((0, len(model.segment_names), 2, dim))
    if not len(rows):
        return Motion(rows, np.zeros(0), empty, joints, model.n_loops, units)
    keys = rows[
        np.unique(np.linspace(0, len(rows) - 1, min(frames, len(rows))).round().astype(int))
    ]
    points = np.asarray(model.segment_points(q[keys]), dtype=float)
    finite = np.all(np.isfinite(points.reshape(len(points), -1)), axis=1)
    return Motion(keys[finite], t[keys][finite], points[finite], joints, model.n_loops, units)


# -- geometry of a drawing ---------------------------------------------------------------


def projection_axes(points: np.ndarray) -> tuple[int, int]:
    """The two coordinates a drawing shows: x, y in the plane; in space the pair of
    axes along which the links move over the largest extent."""
    dim = points.shape[-1]
    if dim == 2 or not points.size:
        return 0, 1
    flat = points.reshape(-1, dim)
    spread = np.nanmax(flat, axis=0) - np.nanmin(flat, axis=0)
    a, b = sorted(np.argsort(spread)[-2:])
    return int(a), int(b)


def fixed_points(points: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Segment end points that never move (ground pivots), shape (p, dim)."""
    ends = points.reshape(points.shape[0], -1, points.shape[-1])  # (frames, 2 s, dim)
    still = np.all(np.ptp(ends, axis=0) < tol, axis=-1)
    fixed = ends[0, still]
    return np.unique(np.round(fixed, 9), axis=0) if len(fixed) else fixed


def joint_groups(first: np.ndarray, tol: float = 1e-6) -> list[int]:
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


def workspace_limits(
    points: np.ndarray, axes: tuple[int, int], obstacles: np.ndarray
) -> tuple[tuple[float, float], tuple[float, float]]:
    """Limits [m] that hold every segment point and obstacle in the drawing plane, padded
    by 6 % of the larger extent."""
    a, b = axes
    xs = [float(np.nanmin(points[..., a])), float(np.nanmax(points[..., a]))]
    ys = [float(np.nanmin(points[..., b])), float(np.nanmax(points[..., b]))]
    for row in obstacles:
        xs += [row[a] - row[-1], row[a] + row[-1]]
        ys += [row[b] - row[-1], row[b] + row[-1]]
    pad = 0.06 * max(max(xs) - min(xs), max(ys) - min(ys), 1e-3)
    return (min(xs) - pad, max(xs) + pad), (min(ys) - pad, max(ys) + pad)


def axis_name(dim: int, index: int) -> str:
    """The name of coordinate ``index`` of a ``dim``-dimensional point: x, y, z."""
    return "xyz"[index] if dim <= 3 else f"p{index}"


def _links(frame: np.ndarray, axes: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """The segments of one frame as one polyline broken by NaN between segments."""
    a, b = axes
    gap = np.full((frame.shape[0], 1), np.nan)
    xs = np.hstack([frame[:, :, a], gap]).ravel()
    ys = np.hstack([frame[:, :, b], gap]).ravel()
    return xs, ys


def _plane(
    points: np.ndarray,
    tip: np.ndarray | None,
    desired: np.ndarray | None,
    colour: str,
    obstacles: np.ndarray,
    axes: tuple[int, int],
    limits: tuple[tuple[float, float], tuple[float, float]],
    title: str = "",
    ylabel: bool = True,
) -> charts.Panel:
    """A panel of the drawing plane with the obstacles, the desired path (dashed) and the
    achieved tip path ``tip`` (thin), the ground pivots of ``points`` as squares."""
    a, b = axes
    dim = points.shape[-1]
    series = []
    if desired is not None:
        series.append(
            charts.Series(desired[:, 0], desired[:, 1], DESIRED_COLOUR, line="--", width=0.8)
        )
    if tip is not None:
        series.append(charts.Series(tip[:, 0], tip[:, 1], colour, line="-", width=1.0, opacity=0.7))
    circles = [
        charts.Circle(float(row[a]), float(row[b]), float(row[-1]), OBSTACLE_COLOUR)
        for row in obstacles
    ]
    return charts.Panel(
        f"{axis_name(dim, a)} [m]",
        f"{axis_name(dim, b)} [m]" if ylabel else "",
        *limits,
        series=series,
        circles=circles,
        title=title,
        equal=True,
    )


def _pivots(fixed: np.ndarray, axes: tuple[int, int], size: float) -> charts.Series:
    a, b = axes
    return charts.Series(fixed[:, a], fixed[:, b], PIVOT_COLOUR, "s", size=size)


def snapshots_figure(
    points: np.ndarray,
    t: np.ndarray,
    steps: np.ndarray,
    tip: np.ndarray | None,
    desired: np.ndarray | None,
    colour: str,
    obstacles: Sequence[float] | np.ndarray = (),
    count: int = 5,
) -> charts.Chart:
    """The manipulator at ``count`` evenly spaced frames of ``points`` (frames, segments,
    2, dim) [m], one panel each, titled with the frame's time ``t`` [s] and step index.

    ``tip`` (n, 2) [m]: the achieved tip at every step of the table whose rows ``steps``
    index, drawn up to the panel's; ``desired`` (n, 2) [m]: the desired path, dashed.
    Links are the model's segments, joints the distinct segment ends (white discs),
    ground pivots the ends that never move (squares); ``obstacles`` (see
    :func:`obstacle_array`) as their surfaces of influence.
    """
    frames = points.shape[0]
    count = max(1, min(count, frames))
    picks = np.unique(np.linspace(0, frames - 1, count).round().astype(int))
    dim = points.shape[-1]
    axes = projection_axes(points)
    rows = obstacle_array(obstacles, dim)
    limits = workspace_limits(points, axes, rows)
    fixed = fixed_points(points)
    joints = joint_groups(points[0])
    panels = []
    for i, k in enumerate(picks):
        panel = _plane(
            points,
            tip[: int(steps[k]) + 1] if tip is not None else None,
            desired,
            colour,
            rows,
            axes,
            limits,
            title=f"t = {t[k]:.2f} s (step {int(steps[k])})",
            ylabel=i == 0,
        )
        xs, ys = _links(points[k], axes)
        ends = points[k].reshape(-1, dim)[joints]
        panel.series += [
            charts.Series(xs, ys, colour, line="-", width=2.6, round_caps=True),
            charts.Series(
                ends[:, axes[0]], ends[:, axes[1]], "#ffffff", "o", size=4.2, edge=PIVOT_COLOUR
            ),
        ]
        if len(fixed):
            panel.series.append(_pivots(fixed, axes, 6.5))
        panel.yticklabels = i == 0  # the panels share their axes
        panels.append(panel)
    return charts.Chart(
        2.75 * len(picks) + 0.6, 3.4, panels, (0.62, 0.1, 0.5, 0.3, 0.16), "Snapshots"
    )


def animation_svg(
    points: np.ndarray,
    t: np.ndarray,
    tip: np.ndarray | None,
    desired: np.ndarray | None,
    colour: str,
    obstacles: Sequence[float] | np.ndarray = (),
    salt: str = "rr",
    path: np.ndarray | None = None,
) -> str:
    """An SVG that animates the motion in real time (SMIL ``<animate>``, no script).

    ``points`` (frames, segments, 2, dim) [m] at times ``t`` [s] are the key frames: the
    links, joints and tip (``tip``, (frames, 2) [m]) are paths whose ``d`` attribute is
    interpolated linearly between them. The axes, the desired path ``desired`` and the
    achieved tip path ``path`` (every step, (n, 2) [m]; default ``tip``), obstacles and
    ground pivots are drawn still. ``salt`` makes the element ids unique on a page.
    """
    n = points.shape[0]
    dim = points.shape[-1]
    axes = projection_axes(points)
    rows = obstacle_array(obstacles, dim)
    panel = _plane(
        points,
        tip if path is None else path,
        desired,
        colour,
        rows,
        axes,
        workspace_limits(points, axes, rows),
    )
    fixed = fixed_points(points)
    if len(fixed):
        panel.series.append(_pivots(fixed, axes, 7.0))
    chart = charts.Chart(5.6, 5.0, [panel], (0.75, 0.15, 0.55, 0.2, 0.0), "Animation")
    sx, sy = chart.transform(0)
    a, b = axes

    def to_px(xy: np.ndarray) -> np.ndarray:
        return np.stack([sx(xy[..., 0]), sy(xy[..., 1])], axis=-1)

    seg = to_px(points[..., [a, b]])  # (frames, segments, 2, 2)
    moving = np.ptp(points.reshape(n, -1, dim), axis=0).max(axis=-1) >= 1e-9
    joints = [j for j in joint_groups(points[0]) if moving[j]]
    ends = seg.reshape(n, -1, 2)[:, joints]
    duration = float(t[-1] - t[0]) if n else 0.0
    key_times = (t - t[0]) / duration if duration > 0 else np.linspace(0, 1, max(n, 2))[:n]

    def links_d(frames: np.ndarray) -> list[str]:
        """The ``d`` of every frame's links, (frames, segments, 2, 2) [px]."""
        if not frames.size:
            return [""] * len(frames)
        text = np.array(svg.coords(frames.reshape(-1)), dtype=object).reshape(len(frames), -1, 4)
        return [" ".join(map("M{} {}L{} {}".format, *f.T)) for f in text]

    def dots_d(frames: np.ndarray) -> list[str]:
        """The ``d`` of every frame's dots, (frames, points, 2) [px]."""
        if not frames.size:
            return [""] * len(frames)
        text = np.array(svg.coords(frames.reshape(-1)), dtype=object).reshape(len(frames), -1, 2)
        return [" ".join(map("M{} {}h0".format, *f.T)) for f in text]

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
    dots_id = f"rr-joints-{svg.ident(salt)}"
    joints_path = animated(dots_d(ends), "fill:none;stroke-linecap:round")
    joints_path = joints_path.replace("<path ", f'<path id="{dots_id}" ', 1)
    layers = [
        animated(
            links_d(seg),
            f"fill:none;stroke:{colour};stroke-width:3.2;stroke-linecap:round",
        ),
        f"<defs>{joints_path}</defs>",
        f'<use href="#{dots_id}" style="stroke:#333333;stroke-width:7"/>',
        f'<use href="#{dots_id}" style="stroke:#ffffff;stroke-width:4"/>',
    ]
    if tip is not None:
        layers.append(
            animated(
                dots_d(to_px(tip)[:, None, :]),
                "fill:none;stroke:#000000;stroke-width:6;stroke-linecap:round",
            )
        )
    group = '<g class="rr-motion">' + "".join(layers) + "</g>"
    return chart.svg(extra=group, salt=salt)
