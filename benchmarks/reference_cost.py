"""Per-step cost of the position-level references, measured side by side in one run.

    python benchmarks/reference_cost.py [--steps N] [--methods "a;b"]

walks ``thesis-trajectory-1`` (400 steps, or the first N) with each reference as the
framework's grading does (rrbench.run.reference.reference_table: each step warm-started
at its own previous answer, from the model's initial configuration), and prints, per
reference, the median and 90th percentile of the wall and CPU time of a step [ms], the
total, the value at the last step and, for ``reference-certified``, the largest certified
gap; with the load average (``os.getloadavg``) before and after. Compare the references
as a ratio within one run: the shared machine's load moves absolute times.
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
from rrbench.trajectory import TRAJECTORIES


def walk(spec: str, steps: int | None, objective_name: str = "potential") -> dict[str, object]:
    """Times of every step of reference ``spec`` along thesis-trajectory-1 [s]."""
    model = MANIPULATORS.create("thesis-planar-4dof")
    objective = OBJECTIVES.create(objective_name)
    trajectory = TRAJECTORIES.create("thesis-trajectory-1").generate_for(model)
    ref = METHODS.create(spec)
    ref.prepare(model)
    n = trajectory.n_steps if steps is None else min(steps, trajectory.n_steps)
    u = model.initial_configuration()
    wall, cpu, values, gaps = [], [], [], []
    for k in range(n):
        problem = build_step(
            model, "position", objective, trajectory.sample(k), State(u, np.zeros_like(u)), u
        )
        t0, c0 = time.perf_counter(), time.process_time()
        out = ref.step(problem)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        u = np.asarray(out.solution, dtype=float)
        values.append(float(objective.value(model, "position", u, None, u)))
        gaps.append(float((out.diagnostics or {}).get("certified_gap", np.nan)))
    return {"wall": np.array(wall), "cpu": np.array(cpu), "values": values, "gaps": gaps}


def main() -> None:
    """Run the references named by --methods and print their per-step costs."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=None)
    parser.add_argument("--methods", default="reference-global;reference-certified")
    args = parser.parse_args()
    print(f"load average before: {os.getloadavg()}")
    for spec in args.methods.split(";"):
        walk(spec, 2)  # warm: generated code and caches
        out = walk(spec, args.steps)
        wall, cpu = out["wall"] * 1e3, out["cpu"] * 1e3
        gaps = np.array(out["gaps"])
        print(
            f"{spec}: {len(wall)} steps, wall median {np.median(wall):.1f} ms "
            f"(p90 {np.percentile(wall, 90):.1f}), cpu median {np.median(cpu):.1f} ms "
            f"(p90 {np.percentile(cpu, 90):.1f}), total wall {wall.sum() / 1e3:.1f} s; "
            f"last value {out['values'][-1]:.10g}; "
            f"max certified gap {np.nanmax(gaps) if np.isfinite(gaps).any() else np.nan:.3g}"
        )
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
