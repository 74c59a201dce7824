"""The light SVG charts (rrbench.report.charts) and the step-time figure drawn with them:
well-formed SVG that shows every step, marks what it clips, and the same chart drawn by
matplotlib for files."""

from __future__ import annotations

import base64
import re
import xml.etree.ElementTree as ET

import numpy as np
import pandas as pd
import pytest

from rrbench.report import charts, comparison, encoding, series, svg
from rrbench.report import figures as figs

SVG = "{http://www.w3.org/2000/svg}"


def _steps(wall: np.ndarray, converged: np.ndarray | None = None) -> pd.DataFrame:
    n = len(wall)
    return pd.DataFrame(
        {
            "step": np.arange(n),
            "wall_time": wall,
            "converged": np.ones(n, bool) if converged is None else converged,
        }
    )


def _paths(root: ET.Element, **attrs: str) -> list[ET.Element]:
    """The chart's paths with ``attrs``, those of its legend aside."""
    legend = {id(p) for g in root.iter(f"{SVG}g") if g.get("class") == "rr-legend" for p in g}
    return [
        p
        for p in root.iter(f"{SVG}path")
        if id(p) not in legend and all(p.get(k) == v for k, v in attrs.items())
    ]


def _points(d: str) -> int:
    """The vertices of a polyline path (``M x y x y ...`` or with explicit ``L``s)."""
    assert not re.search(r"[HVhvCcSsQqTtAaZz]", d), d[:80]
    return len(re.findall(r"-?\d+(?:\.\d+)?", d)) // 2


def test_step_time_svg_is_xml_with_one_point_per_step():
    rng = np.random.default_rng(3)
    wall = 10 ** rng.uniform(-4, -2, 150)
    converged = np.ones(150, bool)
    converged[[7, 70, 140]] = False
    root = ET.fromstring(series.step_time_figure(_steps(wall, converged), "#1f77b4").svg())
    assert root.tag == f"{SVG}svg" and float(root.get("width")) == 460
    (line,) = _paths(root, **{"class": "rr-line"})
    assert _points(line.get("d")) == 150  # the polyline goes through every step
    (dots,) = _paths(root, **{"class": "rr-marker", "data-marker": "."})
    (crosses,) = _paths(root, **{"class": "rr-marker", "data-marker": "x"})
    assert dots.get("d").count("M") == 147 and crosses.get("d").count("M") == 3
    texts = [t.text for t in root.iter(f"{SVG}text")]
    assert "step wall time [s]" in texts and "step (index)" in texts
    assert "converged" in texts and "not converged" in texts
    assert not any("beyond the axis" in (t or "") for t in texts)  # 2 decades: all shown
    assert any(t and t.startswith("10⁻") for t in texts)  # decade tick labels


def test_step_time_marks_the_steps_beyond_a_robust_axis():
    wall = np.full(80, 1e-3) * np.linspace(1, 2, 80)
    wall[5] = 50.0  # a step 5 decades slower: clipped, not deciding the axis
    wall[9] = np.nan  # never timed: left out
    chart = series.step_time_figure(_steps(wall), "#2ca02c")
    (panel,) = chart.panels
    assert panel.ylim[1] < 1e-2
    assert panel.note == "1 value beyond the axis (triangles), extreme 50"
    root = ET.fromstring(chart.svg())
    (up,) = _paths(root, **{"class": "rr-marker", "data-marker": "^"})
    assert up.get("d").count("M") == 1 and up.get("stroke") == figs.CLIP_COLOUR
    (line,) = _paths(root, **{"class": "rr-line"})
    assert _points(line.get("d")) == 79
    assert any(panel.note == t.text for t in root.iter(f"{SVG}text"))


def test_chart_is_embedded_as_an_svg_image_and_written_as_files(tmp_path):
    chart = series.step_time_figure(_steps(np.linspace(1e-3, 4e-3, 30)), "#1f77b4")
    tag = encoding.image_html(chart, "Step time")
    src = re.match(r'<img src="data:image/svg\+xml;base64,([^"]+)" alt="Step time">$', tag)
    assert src and base64.b64decode(src.group(1)).decode() == chart.svg()
    chart.savefig(tmp_path / "a.svg", format="svg")
    assert ET.parse(tmp_path / "a.svg").getroot().tag == f"{SVG}svg"
    chart.savefig(tmp_path / "a.png", format="png", dpi=100)
    from matplotlib.image import imread

    pixels = imread(tmp_path / "a.png")
    assert pixels.shape[:2] == (350, 460) and pixels[..., :3].std() > 0.05
    fig = chart.matplotlib()  # the same points, labels and scale as the SVG
    (ax,) = fig.axes
    assert ax.get_yscale() == "log" and ax.get_ylabel() == "step wall time [s]"
    assert [len(line.get_xdata()) for line in ax.lines] == [30, 30]
    assert ax.get_ylim() == pytest.approx(chart.panels[0].ylim)


def test_ticks_are_round_and_inside_the_limits():
    ticks = svg.nice_ticks(-0.3, 4.2)
    assert list(ticks) == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert list(svg.nice_ticks(0, 400)) == [0, 100, 200, 300, 400]
    assert list(svg.log_ticks(3e-4, 2e-2)) == pytest.approx([1e-3, 1e-2])
    assert list(svg.log_ticks(3e-4, 5e-3)) == pytest.approx([5e-4, 1e-3, 2e-3, 5e-3])
    assert list(svg.log_ticks(2.5e-3, 9e-3)) == pytest.approx(np.arange(3, 10) * 1e-3)
    wide = svg.log_ticks(1e-12, 1e3)
    assert 2 <= len(wide) <= 8 and all(1e-12 <= v <= 1e3 for v in wide)
    assert svg.tick_label(1e-3, log=True) == "10⁻³"
    assert svg.tick_label(5e-3, log=True) == "5×10⁻³"
    assert svg.tick_label(2.5, log=False, step=2.5) == "2.5"
    assert svg.tick_label(300.0, log=False, step=100.0) == "300"


def test_robust_log_limits_show_four_decades_whole():
    values = np.r_[np.full(50, 1e-3), 5.0]  # 3.7 decades: all shown
    lo, hi = charts.robust_log_limits([values])
    assert lo < 1e-3 and hi > 5.0
    lo, hi = charts.robust_log_limits([np.r_[np.full(50, 1e-3), 1e3]])  # 6: clipped
    assert hi < 1e-2
    assert charts.robust_log_limits([np.array([0.0, np.nan])]) == (1e-3, 1.0)


def _rows() -> pd.DataFrame:
    return pd.DataFrame(
        {
            "status": ["ok", "ok", "diverged", "ok"],
            "objective_integral": [3.0, 3.5, 1e13, 4.0],
            "total_time": [0.2, 0.3, 0.1, 0.25],
            "max_task_error": [1e-6, 1e-4, 3.0, 0.0],
        }
    )


def test_totals_bars_one_per_scenario_with_the_stopped_hatched_and_the_wild_clipped():
    rows = _rows()
    labels = ["a", "b[k=2.0]", "c", "d"]
    chart = comparison.totals_bar_figure(rows, labels, figs.PALETTE[:4], "J")
    integral, time = chart.panels
    assert [b.value for b in time.bars] == list(rows["total_time"])
    assert [b.hatched for b in integral.bars] == [False, False, True, False]
    assert integral.bars[2].text == "1e+13 (diverged)"
    assert integral.xlim[1] < 10 and integral.note == "1 bar beyond the axis (triangles)"
    assert integral.xlabel == "objective integral [J s]" and time.xlabel == "total time [s]"
    root = ET.fromstring(chart.svg())
    (clip,) = _paths(root, **{"class": "rr-marker", "data-marker": ">"})
    assert clip.get("d").count("M") == 1
    texts = [t.text for t in root.iter(f"{SVG}text")]
    assert all(lab in texts for lab in labels) and integral.note in texts
    assert len([r for r in root.iter(f"{SVG}rect") if r.get("fill") in figs.PALETTE]) == 8
    assert any(p.get("id", "").endswith("-hatch") for p in root.iter(f"{SVG}pattern"))


def test_pareto_chart_draws_its_front_through_the_non_dominated_points():
    rows = _rows().iloc[[0, 1, 3]].reset_index(drop=True)
    chart = comparison.pareto_figure(rows, ["a", "b", "d"], figs.PALETTE[:3], "J", task_unit="m")
    quality, error = chart.panels
    assert quality.ylabel == "objective integral [J s]" and error.ylabel == "max task error [m]"
    front = [s for s in quality.series if s.label == "Pareto front"]
    assert len(front) == 1 and list(front[0].x) == [0.2]  # a is faster and better than both
    assert error.ylog  # 1e-16 (a zero, at the floor) to 1e-4
    root = ET.fromstring(chart.svg())
    legend = [g for g in root.iter(f"{SVG}g") if g.get("class") == "rr-legend"]
    assert [t.text for t in legend[0].iter(f"{SVG}text")] == ["a", "b", "d", "Pareto front"]
    rings = _paths(root, **{"class": "rr-marker", "data-marker": "ring"})
    assert len(rings) == 2  # one per panel, on the front's points
    fig = chart.matplotlib()
    assert [ax.get_xlabel() for ax in fig.axes] == ["total time [s]"] * 2
    assert fig.axes[1].get_yscale() == "log"
