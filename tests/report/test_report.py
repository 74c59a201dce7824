"""The HTML report, its figures and tables, built from a small real run.

The run: the thesis manipulator along a 20-step trajectory 1, SLSQP at the
position and velocity levels, and a test method at the velocity level that
leaves some steps unconverged, carries obstacles and stops with an error whose
text holds ``<script>`` (plugin text that the report must show as text).
"""

from __future__ import annotations

import base64
import io
import json
import os
import re
import shutil
import subprocess
import tempfile
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

import rrbench.report as report
from rrbench.errors import ConfigError, RunDirectoryError
from rrbench.method import METHODS, Method, StepResult
from rrbench.params import Interval, Param, TupleOf
from rrbench.report import comparison, contents, encoding, export, load, render, statistics, style
from rrbench.report import figures as figs
from rrbench.report import html as report_html

SCRIPT_TEXT = "<script>alert(1)</script>"
STEPS = 20
FAIL_AT = 14
OBSTACLES = (5.4, 4.2, 0.35)


class FlakyRates(Method):
    """Least-squares joint rates qd = A^+ b; every third step reported unconverged."""

    name = "test-flaky-rates"
    description = f"test plugin whose text holds {SCRIPT_TEXT}"
    levels = ("velocity",)
    parameters = {
        "fail_at": Param(FAIL_AT, Interval(int, 0, None)),
        "obstacles": Param(OBSTACLES, TupleOf(Interval(float, -1e3, 1e3), multiple_of=3)),
    }

    def step(self, problem):
        if problem.step >= self.params["fail_at"]:
            raise RuntimeError(f"{SCRIPT_TEXT} gave up")
        u = np.linalg.lstsq(problem.A, problem.b, rcond=None)[0]
        converged = problem.step % 3 != 1
        message = "" if converged else f"{SCRIPT_TEXT} not converged"
        return StepResult(u, converged=converged, iterations=1, message=message)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A real run directory: three scenarios, one of which errors; and its report."""
    from rrbench.run.config import parse_config
    from rrbench.run.runner import run

    METHODS.register(FlakyRates)
    try:
        trajectory = f"thesis-trajectory-1[steps={STEPS},duration=2.0]"
        data = {
            "run": {"name": "report-test", "seeds": [0]},
            "grid": [
                {
                    "manipulators": ["thesis-planar-4dof"],
                    "trajectories": [trajectory],
                    "levels": ["position", "velocity"],
                    "objectives": ["potential", "kinetic"],
                    "methods": ["slsqp"],
                },
                {
                    "manipulators": ["thesis-planar-4dof"],
                    "trajectories": [trajectory],
                    "levels": ["velocity"],
                    "objectives": ["kinetic"],
                    "methods": ["test-flaky-rates"],
                },
            ],
        }
        out = tmp_path_factory.mktemp("run")
        config = parse_config(data)
        run(config, out, progress=False, config_text=json.dumps(data))
    finally:  # keep the registry as the other tests expect it
        METHODS._classes.pop(FlakyRates.name, None)
    report.write_report(out)
    return out


@pytest.fixture(scope="module")
def html_text(run_dir):
    return (run_dir / "report.html").read_text(encoding="utf-8")


class Page(HTMLParser):
    """What the tests look at in a report: structure, rows, figures, links, scripts."""

    VOID = {"meta", "img", "input", "br", "hr", "link", "source", "wbr", "col", "area"}

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.stack: list[str] = []
        self.errors: list[str] = []
        self.ids: set[str] = set()
        self.hrefs: list[str] = []
        self.imgs: list[str] = []
        self.scripts = 0
        self.figures: list[dict] = []
        self.summary_rows: list[list[str]] = []
        self._in_summary_body = False
        self._row: list[str] | None = None
        self._cell: list[str] | None = None
        self._svg_depth = 0

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if self._svg_depth:
            if tag == "svg":
                self._svg_depth += 1
            self._track(tag)
            return
        if "id" in a:
            if a["id"] in self.ids:
                self.errors.append(f"duplicate id {a['id']}")
            self.ids.add(a["id"])
        if tag == "a" and "href" in a:
            self.hrefs.append(a["href"])
        if tag == "img":
            self.imgs.append(a.get("src", ""))
            if self.figures:
                self.figures[-1]["img"] += 1
        if tag == "script":
            self.scripts += 1
        if tag == "figure":
            self.figures.append({"class": a.get("class", ""), "img": 0, "svg": 0})
        if tag == "svg":
            self._svg_depth = 1
            if self.figures:
                self.figures[-1]["svg"] += 1
        if tag == "table" and a.get("id") == "summary-table":
            self._in_summary_body = None  # until <tbody>
        if tag == "tbody" and self._in_summary_body is None:
            self._in_summary_body = True
        if tag == "tr" and self._in_summary_body:
            self._row = []
        if tag == "td" and self._row is not None:
            self._cell = []
        self._track(tag)

    def _track(self, tag):
        if tag not in self.VOID:
            self.stack.append(tag)

    def handle_startendtag(self, tag, attrs):
        # self-closing SVG elements (<path .../>) open and close at once
        self.handle_starttag(tag, attrs)
        if tag not in self.VOID:
            self.handle_endtag(tag)

    def handle_endtag(self, tag):
        if tag in self.VOID:
            return
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"unbalanced </{tag}> (open: {self.stack[-3:]})")
            if tag in self.stack:
                while self.stack and self.stack.pop() != tag:
                    pass
            return
        self.stack.pop()
        if self._svg_depth and tag == "svg":
            self._svg_depth -= 1
        if tag == "td" and self._cell is not None and self._row is not None:
            self._row.append("".join(self._cell).strip())
            self._cell = None
        if tag == "tr" and self._row is not None:
            self.summary_rows.append(self._row)
            self._row = None
        if tag == "tbody" and self._in_summary_body:
            self._in_summary_body = False

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


def parse(text: str) -> Page:
    page = Page()
    page.feed(text)
    page.close()
    return page


def _summary(run_dir):
    import pandas as pd

    return pd.read_parquet(run_dir / "summary.parquet")


# -- the report of the real run ----------------------------------------------------------


def test_run_has_the_scenarios_the_report_needs(run_dir):
    summary = _summary(run_dir)
    assert len(summary) == 3
    flaky = summary[summary["method"] == "test-flaky-rates"].iloc[0]
    assert flaky["status"] == "error" and SCRIPT_TEXT in flaky["reason"]
    assert flaky["steps_done"] == FAIL_AT


def test_html_parses_with_one_summary_row_per_scenario(run_dir, html_text):
    page = parse(html_text)
    assert page.errors == []
    assert page.stack == []
    summary = _summary(run_dir)
    assert len(page.summary_rows) == len(summary)
    methods = [row[0] for row in page.summary_rows]
    assert methods == list(summary["method"])
    statuses = {row[0]: row[6] for row in page.summary_rows}
    assert statuses["test-flaky-rates"] == "error"


def test_every_figure_is_embedded(run_dir, html_text):
    page = parse(html_text)
    assert page.imgs, "no figure in the report"
    for src in page.imgs:
        if src.startswith("data:image/svg+xml;base64,"):  # a light chart (the step times)
            import xml.etree.ElementTree as ET

            root = ET.fromstring(base64.b64decode(src.split(",", 1)[1], validate=True))
            assert float(root.get("width")) > 150 and float(root.get("height")) > 150
            assert len(list(root.iter("{http://www.w3.org/2000/svg}path"))) > 3
            continue
        assert src.startswith("data:image/png;base64,")
        png = base64.b64decode(src.split(",", 1)[1], validate=True)
        assert png[:8] == b"\x89PNG\r\n\x1a\n"
        from matplotlib.image import imread

        pixels = imread(io.BytesIO(png), format="png")
        assert pixels.shape[0] > 150 and pixels.shape[1] > 150
        assert pixels[..., :3].std() > 0.05  # not a blank canvas
    for figure in page.figures:  # every figure holds exactly one picture
        assert figure["img"] + figure["svg"] == 1, figure
    for href in page.hrefs:  # every link points into the page
        assert href.startswith("#") and href[1:] in page.ids, href
    # every scenario with recorded steps gets all of its figures, the animation included
    kinds = ("path", "animation", "snapshots", "joints", "series")
    for i in range(len(_summary(run_dir))):
        section = html_text.split(f'id="scenario-{i + 1}"', 1)[1].split("<section", 1)[0]
        for kind in kinds:
            assert f"rr-figure image {kind}" in section or f"rr-figure animation {kind}" in section
    comparison = html_text.split('id="problem-1"', 1)[1].split("</section>", 1)[0]
    for kind in ("objective", "totals", "pareto"):
        assert f"rr-figure image {kind}" in comparison


def test_no_external_resource_or_url(html_text):
    without_data = re.sub(r"data:image/(png|svg\+xml);base64,[A-Za-z0-9+/=]+", "", html_text)
    for pattern in (r"https?:", r"ftp:", r"//cdn", r"""(src|href)\s*=\s*["']//""", r"@import"):
        assert not re.search(pattern, without_data, re.I), pattern
    for attr in re.findall(r"""\b(?:src|href)\s*=\s*["']([^"']*)""", html_text):
        assert attr.startswith(("data:", "#")), attr
    assert "url(" not in without_data.replace("url(#", "")


def test_plugin_text_is_escaped(html_text):
    assert SCRIPT_TEXT not in html_text
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in html_text
    assert parse(html_text).scripts == 2  # the error catcher and the page's own script


def test_failed_scenario_is_listed_with_its_reason(html_text):
    failures = html_text.split('id="failures"', 1)[1].split("<h2", 1)[0]
    assert "test-flaky-rates" in failures
    assert f"step {FAIL_AT}: RuntimeError: &lt;script&gt;" in failures
    assert f"{FAIL_AT} of {STEPS}" in failures


def test_obstacles_of_the_method_are_drawn(run_dir):
    assert contents.method_obstacles("test-flaky-rates") == ()  # not registered any more
    run = load.load_run(run_dir)
    i = int(np.flatnonzero(run.summary["method"] == "test-flaky-rates")[0])
    METHODS.register(FlakyRates)
    try:
        assert contents.method_obstacles("test-flaky-rates") == OBSTACLES
        snapshots = next(f for f in contents.scenario_figures(run, i) if "snapshots" in f.name)
    finally:
        METHODS._classes.pop(FlakyRates.name, None)
    for panel in snapshots.figure.panels:
        assert [(c.x, c.y, c.r) for c in panel.circles] == [OBSTACLES]
    svg = snapshots.figure.svg()
    assert svg.count("<ellipse ") == len(snapshots.figure.panels)
    assert "surfaces of influence" in snapshots.caption


def test_drawing_again_draws_the_same(run_dir, html_text):
    run = load.load_run(run_dir)
    for section in ("problem-1", "scenario-1"):
        fragments = render.section_html(run, section)
        assert len(fragments) >= 3  # objective, totals, pareto; path, animation, snapshots...
        for fragment in fragments:
            assert fragment in html_text


def test_animation_keys_cover_the_motion(html_text):
    svg = html_text.split('class="rr-player"', 1)[1].split("</svg>", 1)[0]
    animate = re.findall(r"<animate ([^>]*)/>", svg)
    assert len(animate) == 3  # links, joints (drawn twice by <use>: outline, face), tip
    joints = re.search(r'<path id="([^"]+)"[^>]*><animate', svg).group(1)
    assert len(re.findall(f'<use href="#{joints}"', svg)) == 2
    links = re.search(r'values="([^"]*)"', animate[0]).group(1).split(";")
    for attrs in animate:
        key_times = [float(v) for v in re.search(r'keyTimes="([^"]*)"', attrs).group(1).split(";")]
        values = re.search(r'values="([^"]*)"', attrs).group(1).split(";")
        assert len(values) == len(key_times) == STEPS
        assert key_times[0] == 0.0 and key_times[-1] == 1.0
        assert np.all(np.diff(key_times) > 0)
    width, height = (float(v) for v in re.search(r'viewBox="0 0 ([\d.]+) ([\d.]+)"', svg).groups())
    coords = np.array([float(v) for v in re.findall(r"-?\d+(?:\.\d+)?", links[0])])
    assert coords.min() >= 0 and coords[0::2].max() <= width and coords[1::2].max() <= height


# -- a copied run with plugin text in the method name ---------------------------------------


@pytest.fixture(scope="module")
def crafted_dir(run_dir, tmp_path_factory):
    """The failed scenario alone, its method renamed to text holding <script>."""
    import pandas as pd

    out = tmp_path_factory.mktemp("crafted")
    for name in ("config.toml", "resolved.json", "environment.json"):
        shutil.copy(run_dir / name, out / name)
    summary = _summary(run_dir)
    steps = pd.read_parquet(run_dir / "steps.parquet")
    keep = summary["method"] == "test-flaky-rates"
    label = summary.loc[keep, "scenario"].iloc[0]
    evil = f"x{SCRIPT_TEXT}"
    summary = summary[keep].copy()
    steps = steps[steps["scenario"] == label].copy()
    for frame in (summary, steps):
        frame["method"] = evil
        frame["scenario"] = label.replace("test-flaky-rates", evil)
    summary.to_parquet(out / "summary.parquet", index=False)
    steps.to_parquet(out / "steps.parquet", index=False)
    return out


@pytest.fixture(scope="module")
def crafted_outputs(crafted_dir, tmp_path_factory):
    """``rrbench report`` on the crafted run: report, PNG figures and tables."""
    import argparse
    from contextlib import redirect_stdout

    out = tmp_path_factory.mktemp("crafted-out")
    parser = argparse.ArgumentParser()
    report.add_arguments(parser)
    args = parser.parse_args(
        [str(crafted_dir), "--out", str(out / "r.html"), "--figures", str(out / "f")]
        + ["--format", "png", "--tables", str(out / "t")]
    )
    buffer = io.StringIO()
    with redirect_stdout(buffer):
        status = report.main(args)
    return out, status, buffer.getvalue()


def test_method_name_with_script_is_shown_as_text(crafted_outputs):
    out, _, _ = crafted_outputs
    text = (out / "r.html").read_text(encoding="utf-8")
    page = parse(text)
    assert page.errors == [] and page.scripts == 2
    assert SCRIPT_TEXT not in text
    assert [row[0] for row in page.summary_rows] == [f"x{SCRIPT_TEXT}"]


def test_cli_writes_report_figures_and_tables(crafted_outputs):
    out, status, printed = crafted_outputs
    assert status == 0
    assert str(out / "r.html") in printed and "MB" in printed
    from matplotlib.image import imread

    files = sorted((out / "f").glob("*.png"))
    # the animation exists only as SVG
    assert {p.name.rsplit("-", 1)[1] for p in files} == {
        "path.png",
        "snapshots.png",
        "joints.png",
        "series.png",
        "steptime.png",
    }
    for path in files:
        pixels = imread(path)
        assert pixels.shape[1] >= 4.5 * export.FILE_DPI  # every figure is 4.6 in wide or more
        assert pixels[..., :3].std() > 0.05
    assert (out / "t" / "summary.csv").exists() and (out / "t" / "summary.md").exists()


def test_standalone_animation_is_an_svg_document(html_text):
    import xml.etree.ElementTree as ET

    inline = "<svg " + html_text.split('class="rr-player"', 1)[1].split("<svg ", 1)[1]
    inline = inline.split("</svg>", 1)[0] + "</svg>"
    root = ET.fromstring(export._standalone_svg(inline))
    assert root.tag == "{http://www.w3.org/2000/svg}svg"
    animate = root.findall(".//{http://www.w3.org/2000/svg}animate")
    assert len(animate) == 3  # links, joints (used twice), tip


def test_bad_figure_format_names_the_option(crafted_dir, tmp_path):
    with pytest.raises(ConfigError) as err:
        export.save_figures(crafted_dir, tmp_path, "jpeg")
    assert err.value.key == "--format"
    assert err.value.accepted == ["png", "svg", "pdf"]
    assert "--format" in str(err.value) and "png, svg, pdf" in str(err.value)


def test_not_a_run_directory(tmp_path):
    with pytest.raises(RunDirectoryError) as err:
        report.write_report(tmp_path)
    assert err.value.path == str(tmp_path)
    assert str(err.value) == f"{tmp_path}: not a run directory (no summary.parquet, no scenarios/)"


def test_tables(run_dir, tmp_path):
    import pandas as pd

    csv_path, md_path = export.save_tables(run_dir, tmp_path)
    summary = _summary(run_dir)
    table = pd.read_csv(csv_path)
    assert list(table.columns) == list(summary.columns) and len(table) == len(summary)
    lines = md_path.read_text().splitlines()
    assert len(lines) == 2 + len(summary)
    pipes = {len(re.findall(r"(?<!\\)\|", line)) for line in lines}
    assert len(pipes) == 1  # every row has as many cells as the heading
    assert lines[0].startswith("| method | manipulator |")


# -- pieces --------------------------------------------------------------------------------


def test_best_cells_skip_stopped_scenarios_and_rank_objectives_per_problem(run_dir):
    run = load.load_run(run_dir)
    summary = run.summary.copy()
    summary.loc[:, "max_task_error"] = [0.3, 0.2, 0.1]
    summary.loc[:, "status"] = ["ok", "ok", "error"]
    summary.loc[:, "objective_integral"] = [50.0, 9.0, 1.0]
    run.summary = summary
    best = report_html.best_cells(run)
    assert best["max_task_error"] == {1}  # row 2 is smaller but stopped early
    # rows 0 and 1 are different problems (position/potential, velocity/kinetic)
    assert best["objective_integral"] == {0, 1}


def test_pareto_front_matches_brute_force(rng):
    cost, quality = rng.random(40), rng.random(40)
    cost[3] = np.nan
    front = set(statistics.pareto_front(cost, quality).tolist())
    for i in range(40):
        if not np.isfinite(cost[i]):
            assert i not in front
            continue
        others = [j for j in range(40) if j != i and np.isfinite(cost[j])]
        dominated = any(
            cost[j] <= cost[i]
            and quality[j] <= quality[i]
            and (cost[j], quality[j]) != (cost[i], quality[i])
            for j in others
        )
        assert (i in front) == (not dominated)


def test_gap_ecdf_counts_censored_steps_as_unsolved():
    gaps = np.array([-1e-9, 1e-7, 1e-3, np.nan, 5.0])
    targets = np.array([1e-8, 1e-6, 1e-2, 10.0])
    frac = statistics.gap_ecdf(gaps, planned=10, targets=targets)
    expected = [np.sum(gaps[np.isfinite(gaps)] <= t) / 10 for t in targets]
    assert np.allclose(frac, expected)
    assert np.all(np.diff(statistics.gap_ecdf(gaps, 10)) >= 0)
    chart = comparison.gap_ecdf_figure([("m", "#1f77b4", "-", gaps, 10)], targets)
    (panel,) = chart.panels
    assert panel.xlog
    assert np.allclose(panel.series[0].y, frac) and panel.series[0].step
    assert "[" in panel.xlabel and "[" in panel.ylabel
    ax = chart.matplotlib().axes[0]  # the file export draws the same
    assert ax.get_xscale() == "log"
    assert np.allclose(ax.lines[0].get_ydata(), frac)


def test_the_gap_is_called_optimality_gap_only_where_every_reference_is_certified():
    assert comparison.gap_quantity(["certified", "certified"]) == "optimality gap"
    for kinds in (["certified", "best known"], ["best known"], [], [float("nan"), ""]):
        assert comparison.gap_quantity(kinds) == "gap to the best known"
    gaps = np.array([1e-7, 1e-3])
    best = comparison.gap_ecdf_figure(
        [("m", "#1f77b4", "-", gaps, 2)], quantity="gap to the best known"
    )
    assert "best known" in best.panels[0].xlabel and "optimality" not in best.panels[0].xlabel
    exact = comparison.gap_ecdf_figure([("m", "#1f77b4", "-", gaps, 2)], quantity="optimality gap")
    assert "optimality gap" in exact.panels[0].xlabel


def test_method_colours_are_stable_and_distinct():
    names = [f"m{i}" for i in range(25)]
    colours = figs.method_colours(names + names[:3])
    assert list(colours) == names
    assert len(set(colours.values())) == 25


# -- headless Chromium ---------------------------------------------------------------------

_INSTALL_ATTEMPT: dict[str, str] = {}


def _find_chromium() -> str | None:
    if os.access("/usr/bin/chromium", os.X_OK):
        return "/usr/bin/chromium"
    for name in ("chromium", "chromium-browser"):
        found = shutil.which(name)
        if found:
            return found
    return None


def _chromium_or_skip() -> str:
    found = _find_chromium()
    if found:
        return found
    allowed = hasattr(os, "geteuid") and os.geteuid() == 0
    allowed = allowed and bool(os.environ.get("CI") or os.environ.get("RRBENCH_INSTALL_BROWSER"))
    if not allowed:
        pytest.skip(
            "Chromium not found (/usr/bin/chromium, chromium, chromium-browser); the test "
            "installs it only as root with CI or RRBENCH_INSTALL_BROWSER set"
        )
    if "result" not in _INSTALL_ATTEMPT:  # once per session
        try:
            steps = (["apt-get", "update"], ["apt-get", "install", "-y", "chromium"])
            out = ""
            for cmd in steps:
                done = subprocess.run(
                    cmd,
                    capture_output=True,
                    text=True,
                    timeout=900,
                    env=dict(os.environ, DEBIAN_FRONTEND="noninteractive"),
                )
                out = (done.stdout + done.stderr)[-400:]
                if done.returncode:
                    break
            _INSTALL_ATTEMPT["result"] = out
        except (OSError, subprocess.SubprocessError) as exc:
            _INSTALL_ATTEMPT["result"] = str(exc)
    found = _find_chromium()
    if not found:
        pytest.skip(f"Chromium could not be installed: {_INSTALL_ATTEMPT['result']}")
    return found


def _open_in_chromium(chromium: str, page: Path, shot: Path) -> subprocess.Popen:
    profile = tempfile.mkdtemp(prefix="rrbench-chromium-")
    cmd = [
        chromium,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={profile}",
        "--enable-logging=stderr",
        "--v=0",
        f"--screenshot={shot}",
        "--dump-dom",
        "--window-size=1400,3000",
        page.resolve().as_uri(),
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    proc.profile = profile  # type: ignore[attr-defined]
    return proc


def _finish(proc: subprocess.Popen) -> tuple[str, str]:
    try:
        out, err = proc.communicate(timeout=180)
    finally:
        shutil.rmtree(proc.profile, ignore_errors=True)  # type: ignore[attr-defined]
    return out, err


def _root_attributes(dom: str) -> dict[str, str]:
    tag = re.search(r"<html[^>]*>", dom)
    assert tag, dom[:300]
    return dict(re.findall(r'(data-rr-[a-z-]+)="([^"]*)"', tag.group(0)))


def test_chromium_renders_without_errors(run_dir, html_text, tmp_path):
    chromium = _chromium_or_skip()
    # A negative control alongside: a page with a failing script and a broken image must
    # be reported as such, or the checks below would prove nothing.
    broken = tmp_path / "broken.html"
    broken.write_text(
        html_text.replace(
            "</main>",
            '<figure><img src="data:image/png;base64,AAAA" alt="x"></figure></main>'
            "<script>window.rrbenchNoSuchFunction();</script>",
            1,
        ),
        encoding="utf-8",
    )
    shot, shot_broken = tmp_path / "report.png", tmp_path / "broken.png"
    procs = [
        _open_in_chromium(chromium, run_dir / "report.html", shot),
        _open_in_chromium(chromium, broken, shot_broken),
    ]
    (dom, log), (dom_broken, _) = (_finish(p) for p in procs)

    control = _root_attributes(dom_broken)
    assert control.get("data-rr-ready") == "yes"
    assert control["data-rr-errors"] != "0" and control["data-rr-broken-images"] == "1"

    attrs = _root_attributes(dom)
    page = parse(html_text)
    assert attrs.get("data-rr-ready") == "yes", (attrs, log[-2000:])
    assert attrs["data-rr-errors"] == "0", re.search(r'id="rr-errors"[^>]*>([^<]*)', dom)
    assert attrs["data-rr-broken-images"] == "0"
    assert int(attrs["data-rr-images"]) == len(page.imgs)
    assert int(attrs["data-rr-players"]) == sum(f["svg"] for f in page.figures) > 0
    assert not re.search(r"Uncaught|CONSOLE\(\d+\).*error", log, re.I), log[-2000:]

    from matplotlib.image import imread

    pixels = imread(shot)
    x, y, w, h = (int(v) for v in attrs["data-rr-first-figure"].split(","))
    assert w > 300 and h > 200 and y + h <= pixels.shape[0] and x + w <= pixels.shape[1]
    area = pixels[y : y + h, x : x + w, :3]
    assert area.std() > 0.05
    assert np.mean(area.mean(axis=-1) < 0.9) > 0.01  # lines, labels, bars: not blank


# -- robust axes and the recorded motion -------------------------------------------------------


def test_robust_limits_ignore_a_wild_series_and_hold_what_is_included():
    calm = [np.sin(np.linspace(0, 6, 400)) * 5 + 5 for _ in range(12)]
    wild = np.r_[np.full(390, 5.0), np.full(10, 700.0)]
    lo, hi = style.robust_limits([*calm, wild])
    # the data's range below, Q3 + 3 IQR above (8.5 + 3 * 7): the 700 spikes do not count
    assert -2 < lo < 0 and 10 < hi < 35
    assert style.robust_limits([np.array([1.0, 2.0])], include=[0.0, 10.0])[1] >= 10.0
    assert style.robust_limits([np.array([np.nan, np.inf])]) == (0.0, 1.0)
    lo, hi = style.robust_limits([np.full(5, 3.0)])  # constant: a span around it
    assert lo < 3.0 < hi


def test_clipped_values_are_marked_on_the_edge():
    fig = style.new_figure(4, 3)
    ax = fig.add_subplot()
    x = np.arange(6.0)
    y = np.array([1.0, 2.0, 1e15, 1.5, -1e9, 1.0])
    assert figs.mark_clipped(ax, x, y, (0.0, 3.0), "#123456") == 2
    ups = [line for line in ax.lines if line.get_marker() == "^"]
    assert len(ups) == 1 and list(ups[0].get_ydata()) == [3.0]
    encoding.close(fig)


def test_a_diverged_scenario_does_not_decide_the_overlay_axis():
    import pandas as pd

    t = np.linspace(0, 1, 50)
    calm = pd.DataFrame({"t": t, "objective_value": 1 + t})
    diverged = pd.DataFrame({"t": t[:5], "objective_value": [1, 1e3, 1e8, 1e12, 1e15]})
    fig = comparison.objective_overlay_figure(
        [("a", "#1f77b4", "-", calm), ("b", "#ff7f0e", "-", diverged)],
        "power",
        "W",
        finished=[True, False],
    )
    lo, hi = fig.panels[0].ylim
    assert hi < 3 and lo > 0.5
    assert "beyond the axis" in fig.panels[0].note and "beyond the axis" in fig.svg()


def test_the_mechanism_is_drawn_from_the_recorded_motion_without_a_model(run_dir, monkeypatch):
    """The worker records each scenario's motion (motions/KEY.json); the report
    draws the snapshots, animation and joints from it and never builds a model."""
    from rrbench.manipulator import MANIPULATORS
    from rrbench.report import mechanism

    run = load.load_run(run_dir)
    row = run.summary.iloc[0]
    record = json.loads((run_dir / "motions" / f"{row['key']}.json").read_text())
    motion = mechanism.Motion.from_json(record)
    assert motion is not None and len(motion.points) == STEPS
    model = MANIPULATORS.create(str(row["manipulator"]))
    steps = run.steps[str(row["scenario"])]
    q = steps[[f"q_{n}" for n in model.joint_names]].to_numpy(dtype=float)
    assert np.allclose(motion.points, model.segment_points(q[motion.steps]), atol=1e-8)
    assert [j.name for j in motion.joints] == list(model.joint_names)
    assert motion.loops == model.n_loops

    def no_model(*args, **kwargs):
        raise AssertionError("the report built a model")

    monkeypatch.setattr(MANIPULATORS, "create", no_model)
    names = [f.name.rsplit("-", 1)[-1] for f in contents.scenario_figures(run, 0)]
    assert names == ["path", "animation", "snapshots", "joints", "series", "steptime"]
    assert run.model_errors == {}


def test_a_run_without_motion_records_is_drawn_from_its_model(run_dir, tmp_path):
    """A run directory written before motions were recorded: the report builds the model
    and draws the same mechanism."""
    copy = tmp_path / "old"
    shutil.copytree(run_dir, copy)
    for path in (copy / "motions").glob("*.json"):
        path.unlink()
    old, new = load.load_run(copy), load.load_run(run_dir)
    a, b = old.motion(0), new.motion(0)
    assert a is not None and b is not None
    assert np.allclose(a.points, b.points, atol=1e-8) and np.array_equal(a.steps, b.steps)
    assert render.section_html(old, "scenario-1") == render.section_html(new, "scenario-1")


def test_no_star_is_won_on_a_difference_the_tolerance_allows(run_dir):
    run = load.load_run(run_dir)
    summary = run.summary.iloc[[0, 0, 0]].reset_index(drop=True)  # one problem, three rows
    summary.loc[:, "status"] = "ok"
    # an answer moved 9.99e-7 along the descent direction gains 1.5e-7 on 735.1 J s
    summary.loc[:, "objective_integral"] = [735.1, 735.1 - 1.5e-7, 735.2]
    summary.loc[:, "max_task_error"] = [3e-12, 9.99e-7, 2e-6]
    run.summary = summary
    best = report_html.best_cells(run)
    assert best["objective_integral"] == {0, 1}  # tied within the tolerance; not the third
    assert best["max_task_error"] == {0, 1}  # both meet 1e-6: neither wins on the other
    summary.loc[1, "objective_integral"] = 735.1 * (1 - 1e-5)  # beyond the tolerance
    assert report_html.best_cells(run)["objective_integral"] == {1}


def test_a_hostile_figure_fragment_runs_nothing_in_the_page(run_dir):
    from rrbench.report.sanitize import sanitize_figure

    run = load.load_run(run_dir)
    sections = render.render_sections(run)
    drawn = [f for parts in sections.values() for f in parts]
    assert drawn and all(sanitize_figure(f) == f for f in drawn)  # ours pass unchanged
    clean = report_html.page(run, sections)
    hostile = '<script>alert("cached")</script><svg onload="alert(2)"><foreignObject>'
    hostile += '<img src=x onerror="alert(3)"></foreignObject></svg>'
    poisoned = report_html.page(
        run, {sid: [f + hostile for f in parts] for sid, parts in sections.items()}
    )
    assert not any(m in poisoned for m in ('alert("cached")', "alert(2)", "alert(3)"))
    assert poisoned.count("<script") == clean.count("<script")
    assert "foreignObject" not in poisoned and "onload=" not in poisoned


def test_the_gap_ecdf_says_optimality_gap_only_against_certified_references(run_dir):
    """The velocity problem is graded against qp-velocity (certified by its KKT residuals):
    "optimality gap"; the same run with its references marked best known (as the
    position level's reference-global is for force-norm): "gap to the best known"."""
    run = load.load_run(run_dir)
    problem, rows = load.problem_groups(run)[0]
    assert set(run.summary.iloc[list(rows)]["reference_kind"]) == {"certified"}

    def ecdf(run):
        figures = contents.problem_figures(run, 0, problem, rows)
        return next(f for f in figures if f.name.endswith("gap-ecdf"))

    certified = ecdf(run)
    assert certified.title == "ECDF of the optimality gap"
    assert "optimality gap" in certified.figure.panels[0].xlabel
    run.summary = run.summary.assign(reference_kind="best known")
    best = ecdf(run)
    assert best.title == "ECDF of the gap to the best known"
    assert "best known" in best.figure.panels[0].xlabel
    assert "optimality" not in best.figure.panels[0].xlabel + best.title
    assert "not a proven optimum" in best.caption
