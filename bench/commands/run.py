"""``rrbench run``: expand a config (or a named suite) into scenarios, run them, write the
run directory and its report, and print the summary; the exit status says how it ended.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from rrbench.core import FAILED, Status, inert
from rrbench.errors import OptionError, RRBenchError
from rrbench.report.terminal import not_ok_summary, terminal_summary
from rrbench.run.executors import DEFAULT_EXECUTOR, EXECUTORS


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``rrbench run``."""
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


def main(args: argparse.Namespace) -> int:
    """``rrbench run`` with the parsed ``args``; the exit status."""
    from rrbench import api
    from rrbench.run.config import DEFAULT_CONFIG, load_config
    from rrbench.run.environment import load_warning
    from rrbench.run.executors import make_executor
    from rrbench.run.runner import default_run_dir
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
