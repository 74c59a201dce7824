"""What a new user waits for: the first ``rrbench run``, its report, a re-run, a small report.

A benchmark script (not a timed test): it runs ``rrbench`` in child processes of this one
and measures CPU seconds of the whole process tree (``getrusage(RUSAGE_CHILDREN)``: the
command, its scenario workers and anything they start, once waited for), which the load of
a shared machine moves much less than wall time; it gives wall time and the load average
(1 min, before and after) beside them. The scenario workers are forks of a fork server
that outlives the command by a moment and is never waited for by it: this process makes
itself the subreaper of its descendants (Linux ``PR_SET_CHILD_SUBREAPER``), so that such
orphans are reparented to it and waited for here, their CPU time counted (elsewhere the
script says that it could not, and counts less). From the repository root::

    python benchmarks/first_run.py [--config CONFIG] [--out DIR] [--rounds N] [--json FILE]
                                   [--checkout DIR]

measures, in this order, with model, reference and figure caches empty at the start
(``RRBENCH_CACHE_DIR`` is a new directory under DIR):

1. ``first run``: ``rrbench run CONFIG --out DIR/run`` (default config: the default
   benchmark), and the time of its report as the run prints it (``report: ... (S s, R of
   the scenarios' W s)``);
2. ``re-run``: the same command again, every scenario cached (median of N);
3. ``fixed cost``: CPU seconds of what every run pays besides its scenarios and report
   (the libraries it loads anyway loaded first), each round in a new process (this script
   with ``--fixed-only``), so that nothing a round computed is kept for the next: the
   run's environment (:func:`rrbench.run.environment.environment`), the source hashes of its
   scenarios' cache keys, and the suite tables of its summary (median of N);
4. ``report of 10``: ``rrbench report`` of a run directory holding the first 10 scenarios
   of the first run, every figure drawn (``RRBENCH_REPORT_CACHE=0``: a checkout that has a
   figure cache does not use it) (median of N).

``--checkout DIR`` measures another checkout of rrbench (e.g. an older commit, for a
before-and-after comparison on one machine) with this script, run by the Python
environment that installs that checkout (``pip install -e DIR``): the script refuses,
in one line, a checkout that is not the ``rrbench`` its commands import.

The goals of issue 22: first run <= 30 CPU s with its report <= 10 % of the scenarios'
time; re-run <= 3 CPU s; fixed cost <= 0.5 s; report of 10 <= 2 s. The script prints each
with its goal and exits 0 whatever they are: it measures, it does not judge the machine.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
#: (what, goal, unit) of each measurement, in the order they are printed.
GOALS = (
    ("first run", 30.0, "CPU s"),
    ("first run's report / scenarios", 0.10, "ratio"),
    ("re-run", 3.0, "CPU s"),
    ("fixed cost", 0.5, "s"),
    ("report of 10", 2.0, "s"),
)


def become_subreaper() -> bool:
    """Make this process the reaper of its orphaned descendants (Linux); whether it is."""
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        return libc.prctl(36, 1, 0, 0, 0) == 0  # PR_SET_CHILD_SUBREAPER
    except (OSError, AttributeError):
        return False


def reap(timeout: float = 30.0) -> None:
    """Wait for every descendant reparented to this process (see :func:`become_subreaper`)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            pid, _ = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            time.sleep(0.05)


def _cpu_now() -> float:
    """CPU seconds of this process and of its waited-for children so far."""
    return time.process_time() + _children_cpu()


def _children_cpu() -> float:
    """CPU seconds (user + system) of every waited-for descendant so far."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def timed(cmd: list[str], env: dict[str, str]) -> dict[str, Any]:
    """Run ``cmd``; its CPU seconds (process tree), wall seconds, load and output."""
    load = os.getloadavg()[0]
    cpu, tic = _children_cpu(), time.perf_counter()
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - tic
    reap()
    if done.returncode not in (0, 1):  # 1: a scenario failed, still a run
        raise RuntimeError(f"{' '.join(cmd)} exited {done.returncode}: {done.stderr[-2000:]}")
    return {
        "cpu": _children_cpu() - cpu,
        "wall": wall,
        "load": [load, os.getloadavg()[0]],
        "stdout": done.stdout,
        "stderr": done.stderr,
    }


def rrbench(*args: str) -> list[str]:
    """The ``rrbench`` command of this checkout (``python -c`` on its CLI)."""
    return [
        sys.executable,
        "-c",
        "import sys; from rrbench.cli import main; sys.exit(main())",
        *args,
    ]


def report_seconds(stdout: str) -> tuple[float, float] | None:
    """(report seconds, scenarios' seconds) as ``rrbench run`` prints them."""
    found = re.search(
        r"^report: .*\(([\d.]+) s, [\d.]+ of the scenarios' ([\d.]+) s\)", stdout, re.M
    )
    return (float(found.group(1)), float(found.group(2))) if found else None


def subset_run(source: Path, target: Path, count: int) -> Path:
    """A run directory holding the first ``count`` scenarios of the run ``source``."""
    import pandas as pd

    target.mkdir(parents=True)
    summary = pd.read_parquet(source / "summary.parquet").iloc[:count]
    steps = pd.read_parquet(source / "steps.parquet")
    steps = steps[steps["scenario"].isin(summary["scenario"])]
    summary.to_parquet(target / "summary.parquet", index=False)
    steps.to_parquet(target / "steps.parquet", index=False)
    resolved = json.loads((source / "resolved.json").read_text())
    keys = set(summary["key"])
    resolved["scenarios"] = [s for s in resolved["scenarios"] if s.get("key") in keys]
    (target / "resolved.json").write_text(json.dumps(resolved))
    for name in ("config.toml", "environment.json", ".rrbench-run"):
        if (source / name).exists():
            shutil.copy(source / name, target / name)
    for folder in ("scenarios", "motions"):  # the records, and the motions drawn from
        (target / folder).mkdir()
        for path in (source / folder).glob("*") if (source / folder).is_dir() else ():
            if path.name.split(".")[0] in keys:
                shutil.copy(path, target / folder / path.name)
    return target


def fixed_cost(config_path: Path, run_dir: Path) -> dict[str, float]:
    """CPU seconds of what every run pays in this process (and the git it runs), besides
    scenarios and report, once
    the libraries it imports anyway are loaded (pandas, pyarrow, the plugins) and with
    this process's caches of source closures emptied: what a new process would pay."""
    import pandas  # noqa: F401  (loaded before anything is timed)
    import pyarrow.parquet  # noqa: F401

    from rrbench.report.suites import terminal_tables
    from rrbench.run import sources
    from rrbench.run.config import load_config
    from rrbench.run.environment import environment
    from rrbench.run.worker import import_plugin_modules

    import_plugin_modules()
    config = load_config(config_path)
    sources.source_closure.cache_clear()
    sources.grading_version.cache_clear()
    out = {}
    tic = _cpu_now()
    environment(config)
    out["environment"] = _cpu_now() - tic
    tic = _cpu_now()
    memo: dict[Any, Any] = {}
    try:
        for scenario in config.scenarios:
            sources.source_identity(scenario, memo)
    except TypeError:  # a checkout before the per-run memo
        for scenario in config.scenarios:
            sources.source_identity(scenario)
    out["source hashes"] = _cpu_now() - tic
    tic = _cpu_now()
    terminal_tables(run_dir)
    out["suite tables"] = _cpu_now() - tic
    out["total"] = sum(out.values())
    return out


def fixed_cost_in_a_new_process(root: Path, config: Path, work: Path) -> dict[str, float]:
    """:func:`fixed_cost` measured once in a new process (this script, ``--fixed-only``):
    what a run pays, none of it computed by an earlier round (imports, lazily built
    symbolic tables)."""
    out = work / "fixed-cost.json"
    cmd = [sys.executable, __file__, "--fixed-only", "--rounds", "1", "--json", str(out)]
    cmd += ["--checkout", str(root), "--config", str(config), "--out", str(work)]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    return json.loads(out.read_text())[0]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--config", type=Path, default=None, help="default: the default benchmark")
    parser.add_argument(
        "--out", type=Path, default=None, help="work directory (default: a new one)"
    )
    parser.add_argument("--rounds", type=int, default=3, help="repeats of the warm measurements")
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    parser.add_argument("--checkout", type=Path, default=ROOT, help="the rrbench tree measured")
    parser.add_argument(
        "--fixed-only", action="store_true", help="only the fixed cost, on the run in --out"
    )
    args = parser.parse_args(argv)
    root = args.checkout.resolve()
    sys.path.insert(0, str(root))  # the fixed cost is measured in this process
    args.config = args.config or root / "bench" / "configs" / "default.toml"
    work = args.out or Path(tempfile.mkdtemp(prefix="rrbench-first-run-"))
    work.mkdir(parents=True, exist_ok=True)
    cache, run_dir = work / "cache", work / "run"
    if args.fixed_only:  # on the run a whole measurement left in --out
        os.environ["RRBENCH_CACHE_DIR"] = str(cache)
        costs = [fixed_cost(args.config, run_dir) for _ in range(args.rounds)]
        for k in costs[0]:
            print(f"fixed cost {k}: " + ", ".join(f"{c[k]:.3f}" for c in costs) + " s")
        if args.json:
            args.json.write_text(json.dumps(costs))
        return 0
    shutil.rmtree(cache, ignore_errors=True)
    shutil.rmtree(run_dir, ignore_errors=True)
    env = dict(os.environ, RRBENCH_CACHE_DIR=str(cache))
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(root), env.get("PYTHONPATH", "")]))
    imported = _imported_tree(env)
    if imported is None or not imported.is_relative_to(root):
        print(
            f"first_run.py: rrbench here is imported from {imported}, not from --checkout {root}: "
            "measure a tree with the Python environment that installs it (pip install -e TREE)",
            file=sys.stderr,
        )
        return 2
    results: dict[str, Any] = {"commit": _commit(root), "cpus": os.cpu_count()}
    results["whole tree"] = become_subreaper()

    first = timed(rrbench("run", str(args.config), "--out", str(run_dir)), env)
    seconds = report_seconds(first["stdout"])
    results["first run"] = {k: first[k] for k in ("cpu", "wall", "load")}
    if seconds:
        results["first run"].update(report=seconds[0], scenarios=seconds[1])
    reruns = [
        timed(rrbench("run", str(args.config), "--out", str(run_dir)), env)
        for _ in range(args.rounds)
    ]
    results["re-run"] = _median(reruns)
    costs = [fixed_cost_in_a_new_process(root, args.config, work) for _ in range(args.rounds)]
    results["fixed cost"] = {k: statistics.median(c[k] for c in costs) for k in costs[0]}
    small = subset_run(run_dir, work / "run-10", 10)
    every = dict(env, RRBENCH_REPORT_CACHE="0")
    reports = [
        timed(rrbench("report", str(small), "--out", str(work / "report-10.html")), every)
        for _ in range(args.rounds)
    ]
    results["report of 10"] = _median(reports)

    print(f"commit {results['commit']}, {results['cpus']} CPUs; work directory {work}")
    if not results["whole tree"]:
        print("not a subreaper here: the fork server's workers are not counted")
    f = results["first run"]
    print(
        f"first run      {f['cpu']:7.1f} CPU s  {f['wall']:7.1f} s wall  load {_load(f)}"
        + (
            f"; report {f['report']:.1f} s of scenarios' {f['scenarios']:.1f} s "
            f"({f['report'] / f['scenarios']:.3f})"
            if "report" in f
            else ""
        )
    )
    for name in ("re-run", "report of 10"):
        r = results[name]
        print(f"{name:<14} {r['cpu']:7.2f} CPU s  {r['wall']:7.2f} s wall  load {_load(r)}")
    c = results["fixed cost"]
    print("fixed cost     " + ", ".join(f"{k} {v:.3f} s" for k, v in c.items()))
    measured = {
        "first run": f["cpu"],
        "first run's report / scenarios": f["report"] / f["scenarios"] if "report" in f else None,
        "re-run": results["re-run"]["cpu"],
        "fixed cost": c["total"],
        "report of 10": results["report of 10"]["cpu"],
    }
    for what, goal, unit in GOALS:
        value = measured[what]
        verdict = "n/a" if value is None else ("met" if value <= goal else "NOT met")
        shown = "n/a" if value is None else f"{value:.3g}"
        print(f"  goal {what}: {shown} (goal <= {goal:g} {unit}): {verdict}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2, default=str))
    return 0


def _median(samples: list[dict[str, Any]]) -> dict[str, Any]:
    return {
        "cpu": statistics.median(s["cpu"] for s in samples),
        "wall": statistics.median(s["wall"] for s in samples),
        "load": [min(s["load"][0] for s in samples), max(s["load"][1] for s in samples)],
        "rounds": len(samples),
    }


def _load(sample: dict[str, Any]) -> str:
    return f"{sample['load'][0]:.1f}-{sample['load'][1]:.1f}"


def _imported_tree(env: dict[str, str]) -> Path | None:
    """The folder of the ``rrbench`` package a child process with ``env`` imports, or None.

    Since the one import root, a tree's root on ``PYTHONPATH`` does not make its ``bench/``
    importable as ``rrbench``: the installed one (an editable install) is what runs."""
    done = subprocess.run(
        [sys.executable, "-c", "import rrbench; print(rrbench.__file__)"],
        env=env,
        capture_output=True,
        text=True,
    )
    path = done.stdout.strip()
    return Path(path).resolve().parent if done.returncode == 0 and path else None


def _commit(root: Path) -> str:
    done = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True
    )
    return done.stdout.strip() or "unknown"


if __name__ == "__main__":
    sys.exit(main())
