"""The built-in IK against its best peer, interleaved on the same targets in one process.

    python benchmarks/ik_ratio.py [--robot panda] [--n 200] [--seed 0] [--rounds 3]
        [--methods "levenberg-marquardt[refine=0]" rtb-ik]

The classical IK protocol of ``bench/configs/ik.toml``: ``random-targets[n,seed]`` on
``urdf[robot=ROBOT,task=pose]``, every target solved from the model's initial configuration.
Each round solves every target once with every method, the methods taking turns target by
target (so that a change of load moves both alike), and times each step in CPU seconds of
this process (``time.process_time``). Success is the framework's verdict at its default
tolerances (``rrbench.run.metrics.Tolerances``): the model's ``task_error`` (for a pose,
sqrt(|p_t - p|^2 + theta^2) [m, rad], theta the angle of R_t^T R) within ``task`` and every
joint within its limits to ``limit``. Printed per method: success, the median and p90 step time
[ms] (the median over rounds of each round's median), the mean iterations (the step's
``iterations``) and CPU time per iteration [us] (total time over total iterations); then the
ratio of each other method's median to the second's, per round and its median, and the load
average (``os.getloadavg``) at the start and the end. Issue 24's goal: the ratio <= 2 with
success >= the peer's.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from rrbench.manipulator import MANIPULATORS
from rrbench.method import METHODS
from rrbench.objectives import OBJECTIVES
from rrbench.problem import State, build_step
from rrbench.run.metrics import Tolerances
from rrbench.trajectory import TRAJECTORIES


def main(argv: list[str] | None = None) -> int:
    """Run the interleaved comparison and print its table; returns the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--robot", default="panda")
    parser.add_argument("--n", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--methods", nargs="+", default=["levenberg-marquardt[refine=0]", "rtb-ik"])
    args = parser.parse_args(argv)
    load_start = os.getloadavg()
    model = MANIPULATORS.create(f"urdf[robot={args.robot},task=pose]")
    trajectory = TRAJECTORIES.create(f"random-targets[n={args.n},seed={args.seed}]")
    path = trajectory.generate_for(model)
    objective = OBJECTIVES.create("joint-limit")
    q0 = model.initial_configuration()
    problems = [
        build_step(model, "position", objective, path.sample(k), State(q0), q0.copy())
        for k in range(path.n_steps)
    ]
    verdict = Tolerances()
    methods = [METHODS.create(name) for name in args.methods]
    for method in methods:
        method.prepare(model, args.seed)
        method.step(problems[0])  # imports and caches are not timed
    count = len(methods)
    times = np.zeros((args.rounds, count, len(problems)))
    iterations = np.zeros((args.rounds, count, len(problems)))
    solved = np.zeros((args.rounds, count, len(problems)), dtype=bool)
    clock = time.process_time
    for r in range(args.rounds):
        for k, problem in enumerate(problems):
            for i, method in enumerate(methods):
                start = clock()
                result = method.step(problem)
                times[r, i, k] = clock() - start
                iterations[r, i, k] = result.iterations
                q = np.asarray(result.solution, dtype=float)
                error = float(model.task_error(q, problem.target))
                over = np.maximum(model.lower - q, q - model.upper).max()
                solved[r, i, k] = error <= verdict.task and over <= verdict.limit
    load_end = os.getloadavg()
    medians = np.median(times, axis=2)  # (rounds, methods)
    print(f"urdf[robot={args.robot},task=pose], random-targets[n={args.n},seed={args.seed}]")
    print(f"{args.rounds} rounds, CPU time (time.process_time), methods interleaved per target")
    print("method | success % | median ms | p90 ms | iterations | us / iteration")
    for i, name in enumerate(args.methods):
        per_iteration = times[:, i].sum() / max(iterations[:, i].sum(), 1) * 1e6
        print(
            f"{name} | {100 * solved[:, i].mean():.1f} | {1e3 * np.median(medians[:, i]):.3f} | "
            f"{1e3 * np.median(np.percentile(times[:, i], 90, axis=1)):.3f} | "
            f"{iterations[:, i].mean():.1f} | {per_iteration:.1f}"
        )
    for i in range(count if count >= 2 else 0):
        if i == 1:
            continue
        ratios = medians[:, i] / medians[:, 1]
        shown = ", ".join(f"{x:.2f}" for x in ratios)
        print(f"ratio of medians {args.methods[i]} / {args.methods[1]}: {np.median(ratios):.2f}")
        print(f"  per round: {shown}")
    print(f"load average at start {load_start[0]:.2f}, at end {load_end[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
