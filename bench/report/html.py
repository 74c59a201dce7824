"""The report's page: its sections, tables and metadata, every text escaped.

:func:`page` assembles one self-contained HTML document from a :class:`~rrbench.report.load.Run`
and its figure sections already drawn (:func:`rrbench.report.render.render_sections`):

- the run's metadata: config as given and as resolved, versions, git commit, machine,
  date, seeds, wall time;
- the summary table, one row per scenario, sortable by any column, with the best value of
  each column marked (objective columns: best among the scenarios of the same problem;
  scenarios that stopped early are not candidates);
- every scenario that did not end ``ok``, with its status and reason;
- the suites, the comparisons problem by problem, and the scenarios, each with its figures.

Every text that comes from a config or a plugin is escaped with :func:`esc`. The style
sheet and scripts are package data in ``assets/`` (:func:`asset`).
"""

from __future__ import annotations

import html
import json
import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rrbench.core import STOPPED, Status
from rrbench.report import figures as figs
from rrbench.report import suites as suite_report
from rrbench.report.load import PROBLEM_KEYS, UNRANKED, Run, objective_units, problem_groups
from rrbench.report.sanitize import sanitize_figure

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
    ("reference_kind", "reference (certified: gap to the optimum, or best known)", None),
    ("median_gap", "median gap to the reference [1]", "min"),
    ("max_gap", "max gap to the reference [1]", "min"),
    ("max_certified_gap", "reference's largest certified gap [1]", None),
    ("max_joint_step", "largest joint step [m or rad]", None),
    ("basin_jumps", "basin jumps [steps]", None),
    ("gap_within_1e-06", "steps with gap ≤ 1e-6 [1]", "max"),
    ("gap_within_0.0001", "steps with gap ≤ 1e-4 [1]", "max"),
    ("gap_within_0.01", "steps with gap ≤ 1e-2 [1]", "max"),
    ("path_gap", "path gap to the whole-path optimum [1]", "min"),
    ("converged_fraction", "converged steps [1]", "max"),
    ("median_step_time", "median step time [s]", "min"),
    ("p95_step_time", "p95 step time [s]", "min"),
    ("median_step_cpu_time", "median step CPU time [s]", "min"),
    ("ran_alone", "ran alone (wall-clock budget)", None),
    ("total_time", "total time [s]", "min"),
    ("grading_time", "grading time [s] (the framework's)", None),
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
    "path_gap",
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

#: The rule of every figure's axes, said once above the comparisons.
AXIS_RULE_LONG = (
    "Axes of every figure: the range of the scenarios that ran to the end, cut at Tukey's "
    "fences (3 IQR beyond the quartiles of all their values), so that a wild or diverged "
    "scenario does not flatten the others; values beyond the axis are drawn as triangles "
    "on its edge and counted in red."
)


def scenario_id(index: int) -> str:
    return f"scenario-{index + 1}"


def problem_id(index: int) -> str:
    return f"problem-{index + 1}"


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


#: Values of a ranked column within TIE_TOLERANCE x max(1, |best|) of the best tie with it:
#: the resolution of the verdict (a step within 1e-6 of its reference counts as optimal,
#: and a feasible answer may sit 1e-6 off the manifold, moving its objective by as much
#: along the descent direction), so no star is won on a difference the tolerance allows.
TIE_TOLERANCE = 1e-6


def best_cells(run: Run) -> dict[str, set[int]]:
    """Rows holding the best value of each ranked summary column (ties all marked).

    Only scenarios that ran to the end with every step feasible compete; ``min-problem``
    columns are ranked within each problem, since objectives do not compare across them.
    A value within ``TIE_TOLERANCE x max(1, |best|)`` of the best ties with it.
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
            band = TIE_TOLERANCE * max(1.0, abs(target))
            marked.update(i for i in candidates if abs(values[i] - target) <= band)
        best[column] = marked
    return best


def _as_float(value: object) -> float:
    return float(value) if _is_number(value) else math.nan  # type: ignore[arg-type]


def task_unit_heading(run: Run) -> str:
    """The unit of the task-error columns' heading: the one every model's task has, else
    "task units" (read from the recorded motions, which say what a model declares)."""
    units = set()
    first = run.summary.reset_index(drop=True).groupby("manipulator", sort=False).head(1)
    for index in first.index:
        units.add(figs.task_units(run.motion(int(index)), ["x"])[0])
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
    task_unit = task_unit_heading(run)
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
                link = f'<a href="#{scenario_id(int(i))}">{breakable}</a>'
                cells.append(
                    f'<td data-v="{esc(value)}"><span class="swatch" '
                    f'style="background:{colour}"></span>{link}</td>'
                )
                continue
            if column == "status":
                cells.append(f'<td data-v="{esc(value)}">{_status_badge(str(value))}</td>')
                continue
            text = cell_text(row, column)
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
        if _is_number(below) and below > 0:  # a finding about the reference (rrbench.run.reference)
            rows.append(
                f"<tr><td>{_status_badge('below reference')}</td><td><a "
                f'href="#{scenario_id(int(i))}">{esc(row["scenario"])}</a></td><td>-</td>'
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
            f'<tr><td>{_status_badge(status)}</td><td><a href="#{scenario_id(int(i))}">'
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


def _load_text(env: dict, summary: Any) -> str:
    """The run's 1-minute load averages (start, end, and around the scenarios run alone),
    the warning of :func:`rrbench.run.environment.load_warning`, and how many scenarios
    ran alone."""
    from rrbench.run.environment import load_warning

    load = env.get("load_average") or {}
    names = {"start": "start", "alone_start": "alone from", "alone_end": "to", "end": "end"}
    parts = [f"{label} {load[k][0]:.2f}" for k, label in names.items() if load.get(k)]
    text = ", ".join(parts) or "-"
    if "ran_alone" in summary:
        alone = int(summary["ran_alone"].fillna(False).astype(bool).sum())
        if alone:
            text += f"; {alone} scenario(s) under a wall-clock budget ran alone"
    warning = load_warning(env)
    return f"{text}. Warning: {warning}" if warning else text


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
        ("load average", _load_text(env, run.summary)),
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


#: The page's style sheet and scripts, package data beside this module (bench/report/assets):
#: report.css; error-catcher.js, run before anything else (errors of the page's scripts,
#: failed resources and console.error calls are written into the DOM, data-rr-errors and
#: #rr-errors); report.js, table sorting, the animation players and the readiness marker
#: for tests.
ASSETS = Path(__file__).with_name("assets")


def asset(name: str) -> str:
    """The text of one of the report's assets (``report.css``, ``report.js``, ...)."""
    return (ASSETS / name).read_text(encoding="utf-8")


def page(run: Run, sections: dict[str, list[str]]) -> str:
    """The whole report as one HTML document, with the figures of each section drawn
    (``sections``: section id to its figures' HTML fragments, as
    :func:`rrbench.report.render.render_sections` returns them). Every fragment enters the
    page through :func:`rrbench.report.sanitize.sanitize_figure`: a figure is data, whoever
    drew or cached it."""
    sections = {sid: [sanitize_figure(f) for f in parts] for sid, parts in sections.items()}
    name = run.resolved.get("name", run.directory.name)
    toc = [
        '<li><a href="#run">Run</a></li>',
        '<li><a href="#summary">Summary</a></li>',
        '<li><a href="#failures">Not ok</a></li>',
    ]
    suite_page = suite_html(run, sections)
    if suite_page:
        toc.insert(1, '<li><a href="#suites">Suites</a></li>')
    groups = problem_groups(run)
    comparison = []
    for g, (problem, rows) in enumerate(groups):
        pid = problem_id(g)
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
        sid = scenario_id(int(i))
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
        collapsed(
            run,
            "comparisons",
            "Methods compared, problem by problem",
            [f'<p class="note">{esc(AXIS_RULE_LONG)}</p>', *comparison],
        )
    }
{collapsed(run, "scenarios", "Scenarios", scenarios)}
<footer>Written by rrbench from {esc(run.directory)}; every number is recomputed by the
framework from the joint trajectories the methods returned.</footer>
</main>
<script>{asset("report.js")}</script>
</body>
</html>
"""


def cell_text(row: Any, column: str) -> str:
    """A summary cell as text; the objective integral with its unit (it varies by row)."""
    text = format_value(row[column])
    if column == "objective_integral" and text != "-":
        text += " " + figs.integral_units(objective_units(str(row["objective"])))
    return text


def suite_html(run: Run, sections: dict[str, list[str]]) -> str:
    """The report's suite page: per suite group (:func:`rrbench.report.suites.suite_groups`)
    its table and figures ('' without suites)."""
    groups = suite_report.suite_groups(run.summary)
    if not groups:
        return ""
    parts = ['<h2 id="suites">Suites</h2>']
    parts.append(
        '<p class="note">Statistics over every instance, step and seed of each named suite '
        "(rrbench.suites). Within ε: fraction of all planned steps graded, feasible and with gap "
        f"≤ ε; success: runs that reached the end with ≥ {suite_report.SUCCESS_FRACTION:.0%} of "
        "their steps within 1e-6; times: median and interquartile range over the runs.</p>"
    )
    for k, group in enumerate(groups):
        table = suite_report.suite_table(run, group)
        head = (
            "<tr><th>method</th><th>instances</th><th>seeds</th><th>≤ 1e-6</th><th>≤ 1e-4</th>"
            "<th>≤ 1e-2</th><th>feasible</th><th>success</th><th>max task error</th>"
            "<th>total time [s] median (IQR)</th>"
            "<th>step time [ms] median (IQR)</th><th>≤ 1e-6 across seeds, 95 % CI</th></tr>"
        )
        body = []
        for _, r in table.iterrows():
            ci = (
                f"{r['within_1e-06_seed_mean']:.3f} [{r['within_1e-06_ci_low']:.3f}, "
                f"{r['within_1e-06_ci_high']:.3f}]"
                if np.isfinite(r["within_1e-06_ci_low"])
                else "–"
            )
            body.append(
                f"<tr><td>{esc(r['method'])}</td><td>{r['instances']}</td><td>{r['seeds']}</td>"
                + "".join(f"<td>{r[f'within_{t:g}']:.3f}</td>" for t in suite_report.GAP_TARGETS)
                + f"<td>{r['feasible_fraction']:.3f}</td>"
                + f"<td>{r['success_runs']} of {r['runs']}</td><td>{r['max_task_error']:.2g}</td>"
                f"<td>{r['total_time_median']:.3g} ({r['total_time_q25']:.3g}–"
                f"{r['total_time_q75']:.3g})</td>"
                f"<td>{1e3 * r['step_time_median']:.3g} ({1e3 * r['step_time_q25']:.3g}–"
                f"{1e3 * r['step_time_q75']:.3g})</td><td>{ci}</td></tr>"
            )
        figures = "".join(sections.get(f"suite-{k + 1}", []))
        parts.append(
            f'<section class="suite" id="suite-{k + 1}"><h3>{esc(group.title)}</h3>'
            f'<div class="table-wrap"><table class="suite-table"><thead>{head}</thead>'
            f"<tbody>{''.join(body)}</tbody></table></div>"
            f'<div class="figs">{figures}</div></section>'
        )
    return "".join(parts)


def collapsed(run: Run, anchor: str, title: str, parts: Sequence[str]) -> str:
    """A report part under its heading. Above SCENARIO_FIGURE_LIMIT scenarios no
    per-problem or per-scenario figures are drawn: the part becomes a note and, for the
    scenarios, one collapsed list of one line each (label, status, steps, reason), so that
    the page stays small and opens at its summary."""
    if suite_report.report_scenarios(run):
        return f'<h2 id="{anchor}">{title}</h2>\n{"".join(parts)}'
    note = (
        f'<p class="note">{len(run.summary)} scenarios: per-problem and per-scenario figures '
        f"are drawn up to {suite_report.SCENARIO_FIGURE_LIMIT} scenarios; for them, report a "
        "run of a subset (<code>rrbench run --filter</code>).</p>"
    )
    if anchor != "scenarios":
        return f'<h2 id="{anchor}">{title}</h2>\n{note}'
    lines = []
    for i, row in run.summary.iterrows():
        reason = row.get("reason", "")
        reason = f" · {esc(reason)}" if isinstance(reason, str) and reason else ""
        lines.append(
            # the summary table's links land here (a browser opens the <details> for them)
            f'<li id="scenario-{int(i) + 1}">{esc(row["scenario"])} · '
            f"<b>{esc(row['status'])}</b> · steps "
            f"{esc(row.get('steps_done', ''))} of {esc(row.get('steps', ''))}{reason}</li>"
        )
    return (
        f'<h2 id="{anchor}">{title}</h2>\n{note}<details><summary>{len(lines)} scenarios'
        f"</summary><ol>{''.join(lines)}</ol></details>"
    )
