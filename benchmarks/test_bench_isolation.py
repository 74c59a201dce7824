"""What isolation costs a scenario: its fresh worker process, and its grading out of process.

For each scenario, in one run of this module, in wall and in CPU seconds:

- ``fresh``: what a fresh worker process adds to the method's run: the fork of the fork
  server until the worker is ready, plus the time between the task's arrival and the
  start of its method loop that is not the scenario's own set-up (the plugin imports,
  the key check, the seal), plus the worker's exit; its CPU: the worker's CPU time as the
  kernel counts it, less the method loop's and the set-up's;
- ``grading``: what grading in a grading process adds to the grading itself: the wall
  time of :func:`rrbench.run.local.grade_in_process` less the grading's own time inside
  that process (``grading_wall``); its CPU: the grading process's CPU time less the
  grading's own (``grader_cpu - grading_cpu``);

and, for scale, the method loop's and the grading's own wall and CPU times. Their medians
over the scenarios, with the load average, are in the benchmark's ``extra_info`` and
printed (``-s``)::

    python -m pytest benchmarks/test_bench_isolation.py --benchmark-only -s

The verdict of each scenario graded out of process is checked against the same run
graded in this process.
"""

from __future__ import annotations

import os
import statistics
import sys
import time
from typing import Any

SCENARIOS = [
    ("position", "potential", "slsqp"),
    ("position", "potential", "lagrange-position"),
    ("velocity", "kinetic", "pseudoinverse"),
    ("velocity", "kinetic", "slsqp[feedback_gain=5.0]"),
    ("velocity", "kinetic", "qp-velocity"),
    ("acceleration", "power", "qp-acceleration"),
]
TRAJECTORY = "thesis-trajectory-1[steps=40]"


def _tasks() -> list[Any]:
    from rrbench.method import METHODS
    from rrbench.run.config import Scenario
    from rrbench.run.protocol import ScenarioTask
    from rrbench.run.scenario import scenario_key
    from rrbench.run.worker import grading_modules, plugin_modules

    tasks = []
    for index, (level, objective, method) in enumerate(SCENARIOS):
        scenario = Scenario("thesis-planar-4dof", TRAJECTORY, level, objective, method, 0)
        tasks.append(
            ScenarioTask(
                index,
                scenario_key(scenario),
                scenario,
                plugin_modules=plugin_modules(scenario),
                method_params=tuple(METHODS.create(method).params.items()),
                grading_modules=grading_modules(scenario),
            )
        )
    return tasks


def _costs() -> dict[str, Any]:
    import queue

    from rrbench.run.local import WorkerProcess, grade_in_process
    from rrbench.run.scenario import grade_run

    fresh, grading, fresh_cpu, grading_cpu, rows = [], [], [], [], []
    load = [os.getloadavg()[0]]
    for task in _tasks():
        events: queue.Queue = queue.Queue()
        tic = time.monotonic()
        worker = WorkerProcess(events, sys.path)
        while events.get()[1][0] != "ready":
            pass
        ready = time.monotonic() - tic
        worker.ready = True
        worker.submit(task)
        outcome = None
        while outcome is None:
            outcome = worker.note(events.get()[1])
        tic = time.monotonic()
        worker.close()
        closing = time.monotonic() - tic
        run = outcome.method
        extra_setup = outcome.observed["setup_wall"] - run.setup_seconds
        tic = time.monotonic()
        graded = grade_in_process(task, outcome, sys.path)
        grading_total = time.monotonic() - tic
        own = graded.observed["grading_wall"]
        _, inline = grade_run(task.scenario, run, None, dict(task.method_params))
        for column in ("status", "objective_integral", "max_task_error", "feasible_fraction"):
            assert graded.summary[column] == inline[column], (task.scenario.label, column)
        fresh.append(ready + extra_setup + closing)
        grading.append(grading_total - own)
        seen = outcome.observed
        fresh_cpu.append(seen["worker_cpu"] - seen["method_cpu"] - run.setup_cpu)
        own_cpu = graded.observed["grading_cpu"]
        grading_cpu.append(graded.observed["grader_cpu"] - own_cpu)
        rows.append(
            (
                task.scenario.label,
                fresh[-1],
                fresh_cpu[-1],
                run.loop_seconds,
                seen["method_cpu"],
                grading[-1],
                grading_cpu[-1],
                own,
                own_cpu,
            )
        )
    load.append(os.getloadavg()[0])
    return {
        "fresh_process_s": statistics.median(fresh),
        "fresh_process_cpu_s": statistics.median(fresh_cpu),
        "grading_out_of_process_s": statistics.median(grading),
        "grading_out_of_process_cpu_s": statistics.median(grading_cpu),
        "method_loop_s": statistics.median(r[3] for r in rows),
        "method_loop_cpu_s": statistics.median(r[4] for r in rows),
        "grading_s": statistics.median(r[7] for r in rows),
        "grading_cpu_s": statistics.median(r[8] for r in rows),
        "load_average": load,
        "rows": rows,
    }


def test_isolation_costs(benchmark: Any) -> None:
    from rrbench.run.local import fork_context

    fork_context()
    costs = benchmark.pedantic(_costs, rounds=1, iterations=1)
    benchmark.group = "isolation"
    benchmark.extra_info.update({k: v for k, v in costs.items() if k != "rows"})
    print()
    print(
        "scenario | fresh worker [s] | its CPU [s] | method loop [s] | its CPU [s] | "
        "grading process [s] | its CPU [s] | grading [s] | its CPU [s]"
    )
    for label, *times in costs["rows"]:
        print(label, "|", " | ".join(f"{t:.3f}" for t in times))
    print(
        f"median a scenario: fresh worker {costs['fresh_process_s']:.3f} s "
        f"({costs['fresh_process_cpu_s']:.3f} CPU s), grading out of process "
        f"{costs['grading_out_of_process_s']:.3f} s ({costs['grading_out_of_process_cpu_s']:.3f}"
        f" CPU s); the method loop {costs['method_loop_s']:.3f} s "
        f"({costs['method_loop_cpu_s']:.3f} CPU s), the grading {costs['grading_s']:.3f} s "
        f"({costs['grading_cpu_s']:.3f} CPU s); load average "
        f"{costs['load_average'][0]:.1f} -> {costs['load_average'][1]:.1f}"
    )
