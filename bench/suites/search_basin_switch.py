"""Search the reachable workspace of thesis-planar-4dof for basin-switch paths.

A basin-switch path is a straight line along which the global optimum of the
position-level potential energy (7.1) jumps from one basin of the self-motion
manifold to another, so that warm-started local ``slsqp``, started at the
global optimum of the first point (the any-start rule of
:func:`rrbench.run.scenario.start_state`), ends at least ``--threshold`` (1 %) above the
optimum on part of the path:

    max_k  gap_k >= threshold,   gap_k = (U(q_k) - U*_k) / max(1, |U*_k|)

with U*_k the certified ``reference-global`` optimum (the framework's grading).

Candidates: seeded random straight lines with both ends and ``--samples``
points between them inside the reachable workspace (a task point is reachable
when at least ``MIN_CELLS`` cells of a 64 x 64 grid over the (theta, phi) chart
are inside the stroke limits), start uniform in the box BOX, direction uniform,
length uniform in LENGTHS [m], coordinates rounded to the millimetre. Each
candidate is screened cheaply (slsqp along the path; a coarse 96 x 96
reference at 11 evenly spaced steps; kept if the screened gap exceeds half the
threshold), then verified with the framework itself (:func:`rrbench.run.scenario.run_scenario`,
every step graded by the full reference). Verified instances are written as
the suite's data file (the first ``--keep``), with the numbers that qualified them;
the search record states how many of the screened lines qualified.

    python -m rrbench.suites.search_basin_switch --candidates 300 --seed 0 \
        --out bench/suites/data/basin-switch.json
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

MANIPULATOR = "thesis-planar-4dof"
#: Box [m] that contains the reachable workspace of the thesis manipulator.
BOX = ((0.0, 8.5), (0.0, 9.5))
#: Range of path lengths [m].
LENGTHS = (0.5, 3.0)
#: Feasible cells of the 64 x 64 chart grid for a task point to count as reachable.
MIN_CELLS = 20
STEPS = 50
DURATION = 5.0
DESCRIPTION = (
    "straight lines on thesis-planar-4dof along which the global optimum of the position-level "
    "potential energy jumps to another basin of the self-motion manifold, so that warm-started "
    "slsqp ends >= 1 % above it on part of the path"
)
#: What `rrbench run --suite basin-switch` runs: the local baseline and the global methods,
#: the stochastic ones over two seeds.
GRIDS = [
    {
        "manipulators": [MANIPULATOR],
        "levels": ["position"],
        "objectives": ["potential"],
        "methods": ["slsqp", "reference-global"],
    },
    {
        "manipulators": [MANIPULATOR],
        "levels": ["position"],
        "objectives": ["potential"],
        "methods": ["slsqp-multistart", "hybrid-ga"],
        "seeds": [0, 1],
    },
]


def reachable(model: object, points: np.ndarray, grid: int = 64) -> np.ndarray:
    """True where at least MIN_CELLS chart cells over each point (shape (p, 2)) are feasible."""
    from rrbench.methods._position import inside_limits

    axis = np.linspace(0.0, 2 * math.pi, grid, endpoint=False)
    cells = np.stack(np.meshgrid(axis, axis, indexing="ij"), -1).reshape(-1, 2)
    q = model.chart(points[:, None, :], cells[None, :, :])  # type: ignore[attr-defined]
    return inside_limits(model, q).sum(axis=-1) >= MIN_CELLS  # type: ignore[arg-type]


def candidate(rng: np.random.Generator, model: object, samples: int) -> str | None:
    """A random reachable straight line as a trajectory name, or None if it leaves the workspace."""
    lo, hi = np.array(BOX).T
    start = rng.uniform(lo, hi)
    angle, length = rng.uniform(0, 2 * math.pi), rng.uniform(*LENGTHS)
    end = start + length * np.array([math.cos(angle), math.sin(angle)])
    start, end = [float(v) for v in np.round(start, 3)], [float(v) for v in np.round(end, 3)]
    s = np.linspace(0.0, 1.0, samples)[:, None]
    a, b = np.array(start), np.array(end)
    if not reachable(model, a + s * (b - a)).all():
        return None
    return canonical(
        f"line[start=({start[0]!r},{start[1]!r}),end=({end[0]!r},{end[1]!r}),"
        f"steps={STEPS},duration={DURATION!r}]"
    )


def canonical(trajectory: str) -> str:
    """The canonical identity of a trajectory name (what scenarios and reports carry)."""
    from rrbench.trajectory import TRAJECTORIES

    return TRAJECTORIES.create(trajectory).identity


def screen(trajectory: str, threshold: float) -> float:
    """Largest gap of warm-started slsqp at 11 steps against a coarse reference (cheap)."""
    from rrbench.manipulator import MANIPULATORS
    from rrbench.method import METHODS
    from rrbench.objectives import OBJECTIVES
    from rrbench.problem import State, build_step
    from rrbench.run.scenario import start_state
    from rrbench.trajectory import TRAJECTORIES

    model = MANIPULATORS.create(MANIPULATOR)
    objective = OBJECTIVES.create("potential")
    gen = TRAJECTORIES.create(trajectory)
    traj = gen.generate(model.task(model.initial_configuration()))
    q0, _ = start_state(model, "position", traj, objective, anywhere=True)
    res = METHODS.create("slsqp").resolve(model, traj, "position", objective, q0, seed=0)
    if res.steps_done < traj.n_steps:
        return math.nan
    ref = METHODS.create("reference-global[grid=96,polish=4]")
    ref.prepare(model)
    worst = -math.inf
    zeros = np.zeros(model.n_joints)
    for k in np.linspace(0, traj.n_steps - 1, 11).astype(int):
        problem = build_step(
            model, "position", objective, traj.sample(k), State(res.q[k], zeros), res.q[k].copy()
        )
        out = ref.step(problem)
        if not out.converged:
            continue
        best = float(problem.cost(out.solution))
        value = float(problem.cost(res.q[k]))
        worst = max(worst, (value - best) / max(1.0, abs(best)))
    return worst


def verify(trajectory: str, cache: Path) -> dict[str, float]:
    """The framework's own grading of warm-started slsqp along the path."""
    from rrbench.run.config import Scenario
    from rrbench.run.scenario import run_scenario

    scenario = Scenario(MANIPULATOR, trajectory, "position", "potential", "slsqp", 0)
    steps, summary = run_scenario(scenario, reference_cache=cache)
    gap = np.asarray(steps["optimality_gap"], dtype=float)
    return {
        "max_gap": float(np.nanmax(gap)),
        "fraction_above_1e-2": float(np.mean(gap >= 1e-2)),
        "first_step_above_1e-2": int(np.argmax(gap >= 1e-2)) if np.any(gap >= 1e-2) else -1,
        "gap_within_1e-06": float(summary.get("gap_within_1e-06", math.nan)),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--candidates", type=int, default=300, help="reachable lines to screen")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threshold", type=float, default=1e-2)
    parser.add_argument("--samples", type=int, default=21, help="reachability samples per line")
    parser.add_argument("--keep", type=int, default=10, help="instances written (the first found)")
    parser.add_argument("--out", type=Path, default=None, help="write the data file here")
    parser.add_argument("--cache", type=Path, default=Path("reports/.basin-switch-search"))
    args = parser.parse_args(argv)

    from rrbench.manipulator import MANIPULATORS

    model = MANIPULATORS.create(MANIPULATOR)
    rng = np.random.default_rng(args.seed)
    found, screened, drawn, tic = [], 0, 0, time.perf_counter()
    while screened < args.candidates:
        drawn += 1
        name = candidate(rng, model, args.samples)
        if name is None:
            continue
        screened += 1
        worst = screen(name, args.threshold)
        if not worst >= 0.5 * args.threshold:
            continue
        numbers = verify(name, args.cache)
        ok = numbers["max_gap"] >= args.threshold
        print(f"[{screened}] screened {worst:.3g}, graded {numbers} {'KEEP' if ok else ''}")
        if ok:
            found.append(
                {"manipulator": MANIPULATOR, "trajectory": name, "kind": "line", "found": numbers}
            )
    seconds = time.perf_counter() - tic
    print(
        f"{len(found)} basin-switch paths among {screened} reachable lines "
        f"({drawn} drawn) in {seconds:.0f} s"
    )
    if args.out is not None:
        record = {
            "description": DESCRIPTION,
            "grids": GRIDS,
            "seeds": [0],
            "search": {
                "script": "python -m rrbench.suites.search_basin_switch",
                "seed": args.seed,
                "threshold": args.threshold,
                "screened": screened,
                "drawn": drawn,
                "found": len(found),
                "seconds": round(seconds, 1),
            },
            "instances": found[: args.keep],
        }
        args.out.write_text(json.dumps(record, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
