"""The ``rrbench`` command line: list, run, show, report, compare, solve.

Exit status: 0 success; 1 a run in which some scenario errored, returned an
invalid answer or timed out (the run still finished and wrote its tables); 2 a
user error (unknown plugin, bad config value, bad argument), reported in one
line without a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rrbench.core import FAILED, LEVELS, STOPPED, Status, inert
from rrbench.errors import OptionError, RRBenchError
from rrbench.run.executors import DEFAULT_EXECUTOR, EXECUTORS

RUN_EPILOG = """\
exit status:
  0    every scenario ran; a method that diverged, did not converge or left a
       feasibility tolerance at some step is a result (status diverged,
       unconverged or infeasible, with its reason)
  1    some scenario failed: error (the plugin raised, or its worker died),
       invalid (an answer of the wrong type or shape, or a change to the
       framework's or a plugin's code while it ran) or timeout (killed at its
       time limit); the run still went on and wrote its tables
  2    a user error (unknown plugin, bad config key or value, bad option), or
       an executor that cannot start (unreachable Dask scheduler, workers that
       exit at start), reported in one line
  130  interrupted; the finished scenarios are kept in the run directory

With --strict, any scenario whose status is not ok (unconverged, infeasible,
diverged as well as the failures above) makes the exit status 1: for CI, where
a method that returns NaN must not pass.

Plugin modules named in RRBENCH_PLUGIN_MODULES (comma-separated) are imported
first, in this process and in every worker.
"""


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rrbench",
        description=(
            "Benchmark redundancy-resolution methods for kinematically redundant serial and "
            "parallel manipulators, at the position, velocity and acceleration levels."
        ),
        epilog="Run 'rrbench COMMAND --help' for the options of a command.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("list", help="list registered plugins with their levels and parameters")
    p.add_argument(
        "kind",
        nargs="?",
        choices=("methods", "manipulators", "objectives", "trajectories", "suites"),
        help="only this kind of plugin",
    )

    p = sub.add_parser(
        "run",
        help="run a benchmark config (default: the built-in benchmark)",
        description=(
            "Expand a TOML config into scenarios, run each with a progress bar, and write a run "
            "directory with Parquet and CSV tables. Finished scenarios are kept: running the "
            "same config into the same directory resumes where it stopped, and re-runs the "
            "scenarios that aborted. Each scenario runs in a worker process that is killed at "
            "its timeout."
        ),
        epilog=RUN_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("config", nargs="?", help="TOML config file (default: the built-in benchmark)")
    p.add_argument(
        "--suite",
        metavar="NAME",
        help="run the named problem suite instead of a config ('rrbench list suites')",
    )
    p.add_argument("--out", type=Path, help="run directory (default: reports/NAME-DATE-TIME)")
    p.add_argument("--force", action="store_true", help="re-run scenarios that are already done")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument(
        "--no-report", action="store_true", help="do not write report.html at the end of the run"
    )
    p.add_argument(
        "--filter",
        action="append",
        metavar="TEXT",
        help="run only scenarios whose label contains TEXT (repeatable; all must match)",
    )
    p.add_argument(
        "--executor",
        choices=EXECUTORS,
        default=DEFAULT_EXECUTOR,
        help=(
            "where scenarios run: a pool of worker processes (processes, the default), one "
            "worker process (serial), a Dask cluster (dask), or this process with no hard "
            "timeout, for debugging (inline)"
        ),
    )
    p.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="worker processes of 'processes' (default: one per core) or of a local Dask cluster",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="Dask scheduler, e.g. tcp://10.0.0.5:8786 (default: a local cluster on loopback)",
    )
    p.add_argument(
        "--timeout",
        type=float,
        metavar="SECONDS",
        help="time limit of every scenario, replacing the config's [run] and grid timeouts",
    )
    p.add_argument(
        "--strict",
        action="store_true",
        help="exit with status 1 unless every scenario is ok (for CI)",
    )
    p.add_argument(
        "--wait",
        action="store_true",
        help="if another run is writing into --out, wait for it to end instead of refusing",
    )
    p.add_argument(
        "--sandbox",
        action="store_true",
        help=(
            "workers may write only their scratch directory and open no network connection "
            "(Linux: Landlock, and seccomp where available; refused where the kernel cannot)"
        ),
    )

    p = sub.add_parser("show", help="print the summary table of a run directory")
    p.add_argument("run_dir", type=Path)
    p.add_argument("--all-columns", action="store_true", help="every summary column")

    p = sub.add_parser(
        "report",
        help="write the self-contained HTML report of a run directory",
        description=(
            "One HTML file with every figure embedded (no network access needed to view it); "
            "optionally the same figures and the tables as files, for papers."
        ),
    )
    from rrbench.report import add_arguments as report_arguments

    report_arguments(p)

    from rrbench.report.compare import COMPARE_EPILOG
    from rrbench.report.compare import add_arguments as compare_arguments

    p = sub.add_parser(
        "compare",
        help="compare two run directories, scenario by scenario",
        description=(
            "Per scenario common to both runs: the change in status, objective integral,\n"
            "gap fractions, feasibility and step time (a ratio, with the spread of repeated\n"
            "steps as its noise band); scenarios in only one run are listed."
        ),
        epilog=COMPARE_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    compare_arguments(p)

    p = sub.add_parser(
        "solve",
        help="one resolution at one task point",
        description=(
            "Solve one step from the manipulator's initial configuration (at rest): at the "
            "position level TARGET is the task point, at the velocity level the task velocity, "
            "at the acceleration level the task acceleration."
        ),
    )
    p.add_argument(
        "--manipulator", default="thesis-planar-4dof", help="manipulator (default: %(default)s)"
    )
    p.add_argument("--method", default="slsqp", help="method (default: %(default)s)")
    p.add_argument(
        "--level",
        default="position",
        choices=LEVELS,
        help="level (default: %(default)s)",
    )
    p.add_argument(
        "--objective",
        default=None,
        help="default: the level's thesis objective (potential, kinetic, power)",
    )
    p.add_argument(
        "--target",
        required=True,
        help="comma-separated task values, e.g. 4.5,6.0 or -0.1,0.2 (rates may be negative)",
    )
    p.add_argument(
        "--dt", type=float, default=0.025, help="time step of the rate bounds [s] (default: 0.025)"
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    return parser


def _list(kind: str | None) -> int:
    from rrbench.manipulator import MANIPULATORS
    from rrbench.method import METHODS
    from rrbench.objectives import OBJECTIVES
    from rrbench.params import format_value
    from rrbench.trajectory import TRAJECTORIES

    sections = {
        "methods": METHODS,
        "manipulators": MANIPULATORS,
        "objectives": OBJECTIVES,
        "trajectories": TRAJECTORIES,
    }
    for title, registry in sections.items():
        if kind and kind != title:
            continue
        print(f"{title}:")
        for cls in registry:
            levels = getattr(cls, "levels", None)
            head = f"  {cls.name}"
            if levels:
                head += f"  [{', '.join(levels)}]"
            print(head)
            if cls.description:
                print(f"      {cls.description}")
            if cls.parameters:
                params = ", ".join(f"{k}={format_value(v)}" for k, v in cls.defaults().items())
                print(f"      parameters: {params}")
        for name, reason in registry.broken.items():
            print(f"  {name}  (failed to load: {reason})")
        print()
    if kind in (None, "suites"):
        from rrbench import suites

        print("suites:")
        for name in suites.names():
            suite = suites.get(name)
            count = ", ".join(f"{len(suite.trajectories(m))} on {m}" for m in suite.manipulators)
            print(f"  {name}  ({count})\n      {suite.description}")
        print()
    return 0


#: An "ok" scenario whose max task error exceeds this [task units] is marked in the summary:
#: it ran to the end without tracking its task (configuration-control's 0.27 m, say).
TASK_ERROR_MARK = 1e-2
#: Terminal summary columns, most important first: (column, heading). The last ones are
#: dropped first when the terminal is too narrow.
TERMINAL_COLUMNS = (
    ("method", "method"),
    ("problem", "level/objective"),  # pos, vel, acc
    ("status", "status"),
    ("feasible_fraction", "feasible"),
    ("max_task_error", "task err"),
    ("max_loop_residual", "loop res"),
    ("objective_integral", "obj integral"),
    ("gap_within_1e-06", "gap<=1e-6"),
    ("path_gap", "path gap"),
    ("total_time", "time [s]"),
    ("manipulator", "manipulator"),
    ("trajectory", "trajectory"),
    ("seed", "seed"),
)
#: Levels as the terminal summary writes them.
LEVEL_SHORT = {"position": "pos", "velocity": "vel", "acceleration": "acc"}
#: Columns summed or averaged over the steps done: partial for a stopped scenario (†).
PARTIAL = ("objective_integral", "gap_within_1e-06", "feasible_fraction")


def _cell(value: object) -> str:
    import numpy as np

    if isinstance(value, (float, np.floating)):
        return f"{float(value):.3g}" if math.isfinite(float(value)) else "-"
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return str(int(value))
    text = inert(value)  # a plugin's text: no control character reaches the terminal
    return "-" if text in ("nan", "None", "") else text


def _fit(text: str, width: int) -> str:
    return text if len(text) <= width else text[: max(width - 1, 0)] + "…"


def terminal_summary(summary: Any, width: int | None = None, reasons: bool = True) -> str:
    """The summary table for a terminal ``width`` characters wide (default: this
    terminal's, shutil.get_terminal_size), then the scenarios that did not end ok with
    their reasons. Columns are dropped from the least important (TERMINAL_COLUMNS) and
    method names shortened with "…" until every line fits; identity columns with one
    value for the whole run are said once above the table. "ok*" marks an ok scenario
    whose max task error exceeds TASK_ERROR_MARK; "†" a number of a stopped scenario
    that covers the steps it did only."""
    import shutil

    width = max(int(width or shutil.get_terminal_size((100, 24)).columns), 40)
    rows = []
    for _, r in summary.iterrows():
        row = {c: _cell(r[c]) if c in r else "-" for c, _ in TERMINAL_COLUMNS if c != "problem"}
        level = str(r.get("level", ""))
        row["problem"] = f"{LEVEL_SHORT.get(level, level)}/{r.get('objective', '')}"
        status = str(r.get("status", ""))
        error = float(r["max_task_error"]) if "max_task_error" in r else math.nan
        if status == Status.OK and error > TASK_ERROR_MARK:
            row["status"] = "ok*"
        if status in STOPPED:
            for c in PARTIAL:
                if row.get(c, "-") != "-":
                    row[c] += "†"
        rows.append(row)
    present = [(c, h) for c, h in TERMINAL_COLUMNS if c == "problem" or c in summary]
    constant = [
        (c, h)
        for c, h in present
        if c in ("manipulator", "trajectory", "seed") and len({r[c] for r in rows}) <= 1
    ]
    columns = [ch for ch in present if ch not in constant]

    def widths(cols: list[tuple[str, str]]) -> list[int]:
        return [max([len(h)] + [len(r[c]) for r in rows]) for c, h in cols]

    def total(w: list[int]) -> int:
        return sum(w) + 2 * (len(w) - 1)

    w = widths(columns)
    if total(w) > width:  # shorten the method names first, then drop the last columns
        w[0] = min(w[0], max(20, width // 5))
    while len(columns) > 3 and total(w) > width:
        columns, w = columns[:-1], w[:-1]
    if total(w) > width:
        w[0] = max(8, w[0] - (total(w) - width))
    right = {c for c, _ in columns[3:] if c not in ("manipulator", "trajectory")}

    def line(cells: list[str]) -> str:
        out = []
        for (c, _), k, text in zip(columns, w, cells, strict=True):
            text = _fit(text, k)
            out.append(text.rjust(k) if c in right else text.ljust(k))
        return _fit("  ".join(out).rstrip(), width)

    lines = []
    if constant:
        lines.append(_fit(", ".join(f"{h}: {rows[0][c]}" for c, h in constant), width))
    lines.append(line([h for _, h in columns]))
    lines += [line([r[c] for c, _ in columns]) for r in rows]
    dropped = [h for c, h in present if (c, h) not in columns and (c, h) not in constant]
    notes = []
    if any(r["status"] == "ok*" for r in rows):
        notes.append(f"ok*: ran to the end, but its max task error is above {TASK_ERROR_MARK:g}")
    if any("†" in v for r in rows for v in r.values()):
        notes.append("†: over the steps done before the scenario stopped")
    if dropped:
        notes.append("not shown at this width: " + ", ".join(dropped))
    if notes:
        lines += [""] + [_fit(n, width) for n in notes]
    text = "\n".join(lines)
    return text + ("\n" + not_ok_summary(summary, width).rstrip("\n") if reasons else "")


def not_ok_summary(summary: Any, width: int | None = None) -> str:
    """The scenarios that did not end ok, one wrapped paragraph each with its reason,
    after a blank line and a heading ("" when every scenario ended ok)."""
    import shutil
    import textwrap

    width = max(int(width or shutil.get_terminal_size((100, 24)).columns), 40)
    bad = [r for _, r in summary.iterrows() if str(r.get("status", "")) != Status.OK]
    if not bad:
        return ""
    lines = ["", f"not ok ({len(bad)} of {len(summary)}):"]
    several = "manipulator" in summary and summary["manipulator"].nunique() > 1
    for r in bad:
        head = inert(f"  {r['status']}: {r['method']} {r['level']}/{r['objective']}")
        if several:
            head += inert(f" on {r['manipulator']}")
        text = f"{head}: {_cell(r.get('reason', ''))}"
        lines += textwrap.wrap(text, width, subsequent_indent="      ", break_on_hyphens=False)
    return "\n".join(lines) + "\n"


def canonical_filter(text: str) -> str | None:
    """The canonical name of a ``--filter`` that names a plugin configuration (e.g.
    ``pseudoinverse[k=2]`` gives ``pseudoinverse[k=2.0]``, as scenario labels write it),
    or None if it names none."""
    from rrbench.manipulator import MANIPULATORS
    from rrbench.method import METHODS
    from rrbench.objectives import OBJECTIVES
    from rrbench.params import canonical_name, parse_name, resolve_params
    from rrbench.trajectory import TRAJECTORIES

    try:
        name, raw = parse_name(text.strip())
    except RRBenchError:
        return None
    for registry in (METHODS, MANIPULATORS, TRAJECTORIES, OBJECTIVES):
        if name in registry:
            cls = registry.get(name)
            try:
                params = resolve_params(registry.kind, name, raw, cls.parameters)
            except RRBenchError:
                return None
            return canonical_name(name, params, cls.parameters)
    return None


def _matches(label: str, text: str, canonical: str | None) -> bool:
    """A scenario label matches a filter that it contains, or whose canonical plugin
    name is one of its parts (``method | manipulator | trajectory | level/objective``)."""
    if text in label:
        return True
    parts = [p.strip() for p in label.split("|")]
    parts += [q for p in parts for q in p.split("/")]
    return canonical is not None and canonical in parts


def run_exit_status(summary: Any, strict: bool = False) -> int:
    """Exit status of ``rrbench run`` for its summary table: 1 if a scenario failed, else 0.

    ``strict``: 1 unless every scenario is ``ok``.
    """
    if strict:
        return 0 if summary["status"].eq(Status.OK).all() else 1
    return 1 if summary["status"].isin(FAILED).any() else 0


def verdict_warnings(summary: Any) -> list[str]:
    """One line per scenario whose feasible steps beat the certified reference (a finding)."""
    if "below_reference_steps" not in summary:
        return []
    lines = []
    for _, row in summary[summary["below_reference_steps"].fillna(0) > 0].iterrows():
        lines.append(
            f"{row['method']} {row['level']}/{row['objective']}: "
            f"{int(row['below_reference_steps'])} feasible steps below the reference "
            f"{row.get('reference', '')} (its certificate failed there; not graded)"
        )
    return lines


def _record_report_time(out: Path, seconds: float) -> str:
    """Record the report's time [s] in the run's environment.json (``report_time``)
    and say it, with its ratio to the run's scenario time (``wall_time``)."""
    from rrbench.files import atomic_write

    path = out / "environment.json"
    env = json.loads(path.read_text())
    env["report_time"] = seconds
    atomic_write(path, json.dumps(env, indent=2))
    wall = env.get("wall_time")
    if isinstance(wall, (int, float)) and wall > 0:
        return f"{seconds:.1f} s, {seconds / wall:.2f} of the scenarios' {wall:.1f} s"
    return f"{seconds:.1f} s"


def _run(args: argparse.Namespace) -> int:
    from rrbench import api
    from rrbench.run.config import DEFAULT_CONFIG, load_config
    from rrbench.run.executors import make_executor
    from rrbench.run.runner import default_run_dir, load_warning
    from rrbench.run.worker import import_plugin_modules

    if args.timeout is not None and not (math.isfinite(args.timeout) and args.timeout > 0):
        raise OptionError("--timeout", f"expected a positive number of seconds, got {args.timeout}")
    executor = make_executor(args.executor, args.workers, args.scheduler)
    finished = args.out is not None and (Path(args.out) / "summary.parquet").is_file()
    if args.force or not finished:  # a re-run of a finished run may have nothing to run
        executor.prepare()  # the fork server loads the framework while the config is read
    import_plugin_modules()
    path = Path(args.config) if args.config else DEFAULT_CONFIG
    if args.suite is not None:
        from rrbench import suites
        from rrbench.run.config import parse_config

        if args.config:
            raise OptionError("--suite", "give either a config file or --suite, not both")
        suite = suites.get(args.suite)
        config = parse_config(suite.config(), source=f"{suites.PREFIX}{suite.name}")
        config_text = suite.config_text()
    else:
        config = load_config(path)
        config_text = path.read_text()
    if args.workers is not None and args.executor in ("serial", "inline"):
        raise OptionError(
            "--workers", f"--executor {args.executor} runs one scenario at a time: drop --workers"
        )
    if args.filter:
        wanted = [(f, canonical_filter(f)) for f in args.filter]
        config.scenarios = [
            s for s in config.scenarios if all(_matches(s.label, f, c) for f, c in wanted)
        ]
        if not config.scenarios:
            raise OptionError("--filter", "no scenario label contains " + " and ".join(args.filter))
    out = args.out or default_run_dir(config)
    summary = api.run(
        config,
        out,
        force=args.force,
        progress=not args.quiet,
        config_text=config_text,
        executor=executor,
        timeout=args.timeout,
        wait=args.wait,
        sandbox=args.sandbox,
    ).summary
    from rrbench.report.suites import terminal_tables

    print(terminal_summary(summary, reasons=False))
    print(terminal_tables(out), end="")
    print(not_ok_summary(summary), end="")
    for line in verdict_warnings(summary):
        print(f"rrbench: warning: {inert(line)}", file=sys.stderr)
    loaded = load_warning(json.loads(summary.attrs.get("environment", "{}")))
    if loaded:
        print(f"rrbench: warning: {loaded}", file=sys.stderr)
    print(f"\nrun directory: {out}")
    if not args.no_report:
        from rrbench.report import write_report

        try:
            import time

            tic = time.perf_counter()
            written = write_report(out)
            print(f"report: {written} ({_record_report_time(out, time.perf_counter() - tic)})")
        except Exception as exc:  # a broken figure must not lose the run's tables
            print(f"rrbench: warning: no report ({type(exc).__name__}: {exc})", file=sys.stderr)
    if "thesis" in config.figures:
        from rrbench.report.thesis_figures import write_thesis_figures

        try:
            paths = write_thesis_figures(out, out / "thesis-figures")
            print(f"thesis figures: {len(paths)} files in {out / 'thesis-figures'}")
        except Exception as exc:
            print(
                f"rrbench: warning: no thesis figures ({type(exc).__name__}: {exc})",
                file=sys.stderr,
            )
    return run_exit_status(summary, strict=args.strict)


def _show(args: argparse.Namespace) -> int:

    from rrbench import api

    result = api.load(args.run_dir)  # one line naming a damaged or missing file
    summary = result.summary
    if args.all_columns:  # every column, in blocks as wide as the terminal
        import shutil

        width = shutil.get_terminal_size((100, 24)).columns
        text = summary.to_string(index=False, line_width=width, max_colwidth=width // 3)
        print(inert(text))
    else:
        from rrbench.report.suites import terminal_tables

        print(terminal_summary(summary, reasons=False))
        print(terminal_tables(args.run_dir), end="")
        print(not_ok_summary(summary), end="")
    if result.partial:
        print(
            f"partial run (interrupted): {len(summary)} of {len(summary) + len(result.missing)} "
            "scenarios finished; run the config again into this directory to finish it"
        )
    return 0


DEFAULT_OBJECTIVE = {"position": "potential", "velocity": "kinetic", "acceleration": "power"}


class _Collect:
    """A listener that keeps the outcomes of an executor (``rrbench solve``'s one scenario)."""

    def __init__(self) -> None:
        self.outcomes: dict[int, Any] = {}

    def started(self, task: Any) -> None:
        pass

    def stepped(self, task: Any, step: int, steps: int) -> None:
        pass

    def finished(self, task: Any, outcome: Any) -> None:
        self.outcomes[task.index] = outcome


def _solve(args: argparse.Namespace) -> int:
    """``rrbench solve``: one step, run and graded as a scenario of ``rrbench run`` is.

    The step is the first of the ``target`` trajectory (rrbench.trajectory.Target): the
    method runs in a worker process of its own, and the answer is graded in a process
    where no plugin code ran (rrbench.run.local); the verdict (``ok``, ``infeasible``,
    ``error``, ...) is the framework's, and the exit status 0 only for ``ok``.
    """
    import numpy as np

    from rrbench.manipulator import MANIPULATORS
    from rrbench.method import METHODS
    from rrbench.objectives import OBJECTIVES
    from rrbench.run.config import Scenario
    from rrbench.run.local import SerialExecutor
    from rrbench.run.protocol import ScenarioTask
    from rrbench.run.scenario import scenario_key
    from rrbench.run.worker import grading_modules, plugin_modules

    model = MANIPULATORS.create(args.manipulator)
    method = METHODS.create(args.method)
    objective = OBJECTIVES.create(args.objective or DEFAULT_OBJECTIVE[args.level])
    if args.level not in method.levels:
        raise OptionError("--level", f"{method.name} does not support {args.level}", method.levels)
    objective.check(args.level)
    try:
        target = np.array([float(v) for v in args.target.split(",")])
    except ValueError:
        raise OptionError(
            "--target", f"expected comma-separated numbers, got {args.target!r}"
        ) from None
    if not np.all(np.isfinite(target)):
        raise OptionError("--target", f"expected finite numbers, got {args.target!r}")
    if args.seed < 0:
        raise OptionError("--seed", f"expected a non-negative integer, got {args.seed}")
    if target.shape != (model.task_dim,):
        raise OptionError(
            "--target",
            f"{model.name} has a {model.task_dim}-dimensional task "
            f"({', '.join(model.task_names)}), got {target.size} values",
        )
    if not math.isfinite(args.dt) or args.dt <= 0:
        raise OptionError("--dt", f"expected a positive time step, got {args.dt}")
    which = {"position": "x", "velocity": "xd", "acceleration": "xdd"}[args.level]
    point = "(" + ",".join(repr(float(v)) for v in target) + ")"
    trajectory = f"target[{which}={point},dt={float(args.dt)!r}]"
    scenario = Scenario(
        model.identity, trajectory, args.level, objective.identity, method.identity, args.seed
    )
    task = ScenarioTask(
        0,
        scenario_key(scenario),
        scenario,
        plugin_modules=plugin_modules(scenario),
        method_params=tuple(method.params.items()),
        grading_modules=grading_modules(scenario),
    )
    collect = _Collect()
    SerialExecutor().execute([task], collect)
    outcome = collect.outcomes[0]
    summary, steps = outcome.summary, outcome.steps
    status = str(summary.get("status", "error"))
    record: dict[str, Any] = {
        "manipulator": model.identity,
        "method": method.identity,
        "level": args.level,
        "objective": objective.identity,
        "target": target.tolist(),
        "status": status,
        "reason": str(summary.get("reason") or ""),
    }
    if steps:
        unknown = {"position": "q", "velocity": "qd", "acceleration": "qdd"}[args.level]
        residual = "task_error" if args.level == "position" else "equation_residual"
        record.update(
            joints={n: float(steps[f"{unknown}_{n}"][0]) for n in model.joint_names},
            objective_value=float(steps["objective_value"][0]),
            task_residual=float(steps[residual][0]),
            loop_closure_residual=float(steps["loop_residual"][0]),
            bound_violation=float(steps["limit_violation"][0]),
            converged=bool(steps["converged"][0]),
            iterations=int(steps["iterations"][0]),
            evaluations=int(steps["evaluations"][0]),
            message=str(steps["message"][0]),
        )
        # a certified reference's proof, the framework's own (not what the method says)
        for key in ("lower_bound", "certified_gap"):
            value = steps.get(f"reference_{key}")
            if value is not None and np.isfinite(value[0]):
                record[key] = float(value[0])
    if args.json:
        print(json.dumps(record, indent=2))
    else:
        unit = {"position": "", "velocity": " (rates)", "acceleration": " (accelerations)"}
        print(f"{status}: {inert(record['reason'])}" if record["reason"] else status)
        if "joints" in record:
            said = "converged" if record["converged"] else "not converged"
            message = inert(record["message"].strip())
            print(f"the method says: {said}" + (f" ({message})" if message else ""))
            print(f"joints{unit[args.level]}:")
            for name, value in record["joints"].items():
                print(f"  {name:>12} = {value: .6f}")
            for key in (
                "objective_value",
                "task_residual",
                "loop_closure_residual",
                "bound_violation",
            ):
                print(f"{key.replace('_', ' ')}: {record[key]:.6g}")
            for key in ("lower_bound", "certified_gap"):
                if key in record:
                    print(f"{key.replace('_', ' ')}: {record[key]:.12g}")
    return 0 if status == "ok" else 1


#: Options whose value may start with "-" (a negative number): argparse would take it for
#: an option, so ``--target -0.1,0.2`` is read as ``--target=-0.1,0.2``.
NEGATIVE_VALUE_OPTIONS = ("--target",)


def _join_negative_values(argv: Sequence[str]) -> list[str]:
    out: list[str] = []
    args = list(argv)
    i = 0
    while i < len(args):
        if args[i] in NEGATIVE_VALUE_OPTIONS and i + 1 < len(args):
            value = args[i + 1]
            if value.startswith("-") and value[1:2].replace(".", "0").isdigit():
                out.append(f"{args[i]}={value}")
                i += 2
                continue
        out.append(args[i])
        i += 1
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``rrbench`` console script."""
    from rrbench.run.worker import THREAD_VARIABLES

    # One BLAS thread, as in every worker (unless the user chose): the thread count
    # changes the last bits of a result, and an inline run must match the others.
    # Set before anything imports numpy (building the parser imports rrbench.report.export).
    if "numpy" not in sys.modules:
        for name in THREAD_VARIABLES:
            os.environ.setdefault(name, "1")
    parser = _parser()
    args = parser.parse_args(_join_negative_values(sys.argv[1:] if argv is None else argv))
    if args.command is None:
        parser.print_help()
        return 2
    try:
        if args.command in ("run", "solve"):
            from rrbench.run.local import fork_context

            # the grading processes are forks of this server: it must start before any
            # plugin module is imported here (it gets this process's sys.path and
            # environment), so that it holds the framework and its own plugins only
            fork_context()
        if args.command in ("list", "run", "solve"):
            from rrbench.registry import load_plugin_modules

            load_plugin_modules()  # RRBENCH_PLUGIN_MODULES, the same way in every command
        if args.command == "list":
            return _list(args.kind)
        if args.command == "run":
            return _run(args)
        if args.command == "show":
            return _show(args)
        if args.command == "report":
            from rrbench.report import main as report_main

            return report_main(args)
        if args.command == "compare":
            from rrbench.report.compare import main as compare_main

            return compare_main(args)
        return _solve(args)
    except RRBenchError as exc:
        print(f"rrbench: error: {inert(exc)}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into a pager or `head` that closed early
        sys.stderr.close()
        return 0
    except OSError as exc:  # e.g. an unwritable --out directory
        where = f": {exc.filename}" if exc.filename else ""
        print(f"rrbench: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            "rrbench: interrupted; finished scenarios are kept in the run directory",
            file=sys.stderr,
        )
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
