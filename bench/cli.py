"""The ``rrbench`` command line: list, run, show, report, compare, solve.

Exit status: 0 success; 1 a run in which some scenario errored, returned an
invalid answer or timed out (the run still finished and wrote its tables); 2 a
user error (unknown plugin, bad config value, bad argument), reported in one
line without a traceback.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from rrbench.commands import listing, run, show, solve
from rrbench.core import inert
from rrbench.errors import RRBenchError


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
    listing.add_arguments(p)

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
        epilog=run.RUN_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    run.add_arguments(p)

    p = sub.add_parser("show", help="print the summary table of a run directory")
    show.add_arguments(p)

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
    solve.add_arguments(p)
    return parser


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
            return listing.main(args)
        if args.command == "run":
            return run.main(args)
        if args.command == "show":
            return show.main(args)
        if args.command == "report":
            from rrbench.report import main as report_main

            return report_main(args)
        if args.command == "compare":
            from rrbench.report.compare import main as compare_main

            return compare_main(args)
        return solve.main(args)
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
