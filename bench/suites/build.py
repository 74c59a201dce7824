"""Build the data files of the ``singular``, ``limits`` and ``random`` suites (seeded).

    python -m rrbench.suites.build [--seed 0] [--only NAME]

Every instance is checked before it is kept: its trajectory must start (the
any-start rule of :func:`rrbench.run.scenario.start_state` assembles a configuration
inside the joint limits) and the property its suite names must hold, measured
and stored with it under ``found``:

- ``random``: seeded random lines whose sampled points are all reachable
  (thesis-planar-4dof: >= MIN_CELLS feasible cells of a 64 x 64 chart grid;
  planar-nr: radius in [0.8, 2.7] m, direction within 20-120 deg; panda-7dof: a
  box around the initial flange at its height);
- ``limits`` (thesis-planar-4dof): random reachable lines along which the
  reference's optimum of the potential energy has a stroke within 1e-6 m of a
  limit at each of 6 sampled points (``on_limit`` lists the strokes);
- ``singular``: on thesis-planar-4dof, 0.5 m lines in 8 directions from the
  published start (relative trajectories: they start from the published initial
  configuration, whose passive Jacobian g_p is near singular, see ``found``);
  on planar-nr (reach 3 m), lines from inside radially onto the boundary
  (``through``: the stretched arm, where the task Jacobian loses rank), full
  circles inside the reach that touch it once, at full speed halfway
  (``through``, within 1e-5 m of the reach), and chords tangent to the circle of
  radius 2.95 m (``near``).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from rrbench.suites import DATA
from rrbench.suites.search_basin_switch import DURATION, STEPS, candidate, canonical, reachable

THESIS = "thesis-planar-4dof"
PLANAR = "planar-nr"
PANDA = "panda-7dof"
POSITION = {"levels": ["position"], "objectives": ["potential"]}
VELOCITY = {"levels": ["velocity"], "objectives": ["kinetic"]}
VELOCITY_METHODS = ["pseudoinverse", "damped-least-squares", "qp-velocity", "slsqp"]
#: How far inside the reach [m] the touching circles of ``singular`` aim (rounding keeps
#: them reachable).
TOUCH = 2e-6


def _line(start: np.ndarray, end: np.ndarray) -> str:
    a = [float(v) for v in np.round(start, 3)]
    b = [float(v) for v in np.round(end, 3)]
    return canonical(
        f"line[start=({a[0]!r},{a[1]!r}),end=({b[0]!r},{b[1]!r}),"
        f"steps={STEPS},duration={DURATION!r}]"
    )


def _starts(manipulator: str, trajectory: str, level: str, objective: str) -> bool:
    """Whether the any-start rule assembles a start configuration for the instance."""
    from rrbench.manipulator import MANIPULATORS
    from rrbench.objectives import OBJECTIVES
    from rrbench.run.scenario import start_state
    from rrbench.trajectory import TRAJECTORIES

    model = MANIPULATORS.create(manipulator)
    gen = TRAJECTORIES.create(trajectory)
    traj = gen.generate(model.task(model.initial_configuration()))
    try:
        start_state(model, level, traj, OBJECTIVES.create(objective), gen.starts_anywhere())
    except RuntimeError:
        return False
    return True


def _serial_line(rng: np.random.Generator, radius: tuple[float, float]) -> np.ndarray:
    r, a = rng.uniform(*radius), math.radians(rng.uniform(20.0, 120.0))
    return r * np.array([math.cos(a), math.sin(a)])


def build_random(rng: np.random.Generator, count: int = 6) -> list[dict[str, object]]:
    """Seeded random reachable lines on every model."""
    from rrbench.manipulator import MANIPULATORS

    out: list[dict[str, object]] = []
    model = MANIPULATORS.create(THESIS)
    while sum(i["manipulator"] == THESIS for i in out) < count:
        name = candidate(rng, model, 21)
        if name is not None and _starts(THESIS, name, "position", "potential"):
            out.append({"manipulator": THESIS, "trajectory": name, "kind": "line"})
    while sum(i["manipulator"] == PLANAR for i in out) < count:
        a, b = _serial_line(rng, (0.8, 2.7)), _serial_line(rng, (0.8, 2.7))
        s = np.linspace(0, 1, 21)[:, None]
        radii = np.linalg.norm(a + s * (b - a), axis=1)
        name = _line(a, b)
        if radii.min() >= 0.8 and _starts(PLANAR, name, "velocity", "kinetic"):
            out.append({"manipulator": PLANAR, "trajectory": name, "kind": "line"})
    panda = MANIPULATORS.create(PANDA)
    flange = panda.task(panda.initial_configuration())
    while sum(i["manipulator"] == PANDA for i in out) < count:
        a = flange[:2] + rng.uniform([-0.15, -0.15], [0.1, 0.15])
        b = flange[:2] + rng.uniform([-0.15, -0.15], [0.1, 0.15])
        name = _line(a, b)
        if np.linalg.norm(b - a) >= 0.05 and _starts(PANDA, name, "velocity", "kinetic"):
            out.append({"manipulator": PANDA, "trajectory": name, "kind": "line"})
    return out


def build_limits(rng: np.random.Generator, count: int = 6) -> list[dict[str, object]]:
    """Reachable lines on thesis-planar-4dof whose optimum has a stroke on its limit throughout."""
    from rrbench.manipulator import MANIPULATORS
    from rrbench.method import METHODS
    from rrbench.objectives import OBJECTIVES
    from rrbench.problem import State, build_step
    from rrbench.trajectory import TRAJECTORIES

    model = MANIPULATORS.create(THESIS)
    objective = OBJECTIVES.create("potential")
    ref = METHODS.create("reference-global[grid=96,polish=4]")
    out: list[dict[str, object]] = []
    strokes = [model.joint_names.index(s) for s in ("s1", "s2", "s3")]
    while len(out) < count:
        name = candidate(rng, model, 21)
        if name is None:
            continue
        traj = TRAJECTORIES.create(name).generate(model.task(model.initial_configuration()))
        ref.prepare(model)
        on_limit: list[list[str]] = []
        q = model.initial_configuration()
        for k in np.linspace(0, traj.n_steps - 1, 6).astype(int):
            problem = build_step(model, "position", objective, traj.sample(k), State(q), q.copy())
            result = ref.step(problem)
            u = np.asarray(result.solution)
            active = [
                model.joint_names[j]
                for j in strokes
                if min(u[j] - model.lower[j], model.upper[j] - u[j]) <= 1e-6
            ]
            if not result.converged or not active:
                break
            on_limit.append(active)
        if len(on_limit) == 6 and _starts(THESIS, name, "position", "potential"):
            found = {"on_limit": sorted({s for a in on_limit for s in a})}
            out.append({"manipulator": THESIS, "trajectory": name, "kind": "line", "found": found})
    return out


def build_singular(rng: np.random.Generator) -> list[dict[str, object]]:
    """Lines near the published start's near-singularity (thesis) and onto the reach (planar)."""
    from rrbench.manipulator import MANIPULATORS

    out: list[dict[str, object]] = []
    model = MANIPULATORS.create(THESIS)
    q = model.assemble(model.initial_configuration()).q
    gp = model.loop_closure_jacobian(q)[:, model.passive]
    sv = np.linalg.svd(gp, compute_uv=False)
    found = {"gp_singular_value_ratio_at_start": float(sv[-1] / sv[0])}
    for a in np.arange(8) * math.pi / 4:
        dx, dy = (float(v) + 0.0 for v in np.round(0.5 * np.array([math.cos(a), math.sin(a)]), 4))
        name = canonical(f"line[dx={dx!r},dy={dy!r},steps={STEPS},duration={DURATION!r}]")
        if reachable(model, model.task(q) + np.linspace(0, 1, 21)[:, None] * [dx, dy]).all():
            out.append({"manipulator": THESIS, "trajectory": name, "kind": "near", "found": found})
    planar = MANIPULATORS.create(PLANAR)
    reach = float(planar.params["n"]) * float(planar.params["link_length"])
    for _ in range(4):
        a = math.radians(rng.uniform(30.0, 110.0))
        e = np.array([math.cos(a), math.sin(a)])
        name = _line(rng.uniform(1.8, 2.4) * e, reach * e)
        if _starts(PLANAR, name, "velocity", "kinetic"):
            out.append({"manipulator": PLANAR, "trajectory": name, "kind": "through"})
        tangent = np.array([-e[1], e[0]])
        name = _line(2.95 * e - 0.3 * tangent, 2.95 * e + 0.3 * tangent)
        if _starts(PLANAR, name, "velocity", "kinetic"):
            out.append({"manipulator": PLANAR, "trajectory": name, "kind": "near"})
    for _ in range(4):
        # a full circle inside the reach that touches it once, at full speed halfway (an odd
        # number of samples puts one on the touch)
        a, r = math.radians(rng.uniform(30.0, 110.0)), float(np.round(rng.uniform(0.3, 0.5), 3))
        e = np.array([math.cos(a), math.sin(a)])
        start = [float(v) for v in np.round((reach - TOUCH - 2 * r) * e, 6)]
        name = canonical(
            f"circle[start=({start[0]!r},{start[1]!r}),radius={r!r},start_angle={a + math.pi!r},"
            f"sweep={2 * math.pi!r},steps={STEPS + 1},duration={DURATION!r}]"
        )
        traj = _trajectory(PLANAR, name)
        closest = reach - float(np.max(np.linalg.norm(traj.x, axis=1)))
        if 0.0 <= closest <= 1e-5 and _starts(PLANAR, name, "velocity", "kinetic"):
            found = {"closest_to_reach": closest}
            out.append(
                {"manipulator": PLANAR, "trajectory": name, "kind": "through", "found": found}
            )
    return out


def _trajectory(manipulator: str, name: str) -> object:
    from rrbench.manipulator import MANIPULATORS
    from rrbench.trajectory import TRAJECTORIES

    model = MANIPULATORS.create(manipulator)
    return TRAJECTORIES.create(name).generate(model.task(model.initial_configuration()))


SUITES = {
    "random": (
        "seeded random reachable straight lines on every model, for statistics",
        build_random,
        [
            {"manipulators": [THESIS], **POSITION, "methods": ["slsqp", "reference-global"]},
            {"manipulators": [PLANAR, PANDA], **VELOCITY, "methods": VELOCITY_METHODS},
        ],
    ),
    "limits": (
        "lines on thesis-planar-4dof along which the potential-energy optimum has a stroke on "
        "its joint limit",
        build_limits,
        [{"manipulators": [THESIS], **POSITION, "methods": ["slsqp", "reference-global"]}],
    ),
    "singular": (
        "paths near and through singularities: from the published thesis start (passive "
        "Jacobian near singular); onto, through and near the reach of planar-nr (stretched arm)",
        build_singular,
        [
            {"manipulators": [THESIS], **POSITION, "methods": ["slsqp", "reference-global"]},
            {
                "manipulators": [THESIS, PLANAR],
                **VELOCITY,
                # open loop drifts where the path meets the singularity: closed loop beside it
                "methods": [*VELOCITY_METHODS, "slsqp[feedback_gain=10.0]"],
            },
        ],
    ),
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--only", choices=sorted(SUITES))
    parser.add_argument("--out", type=Path, default=DATA)
    args = parser.parse_args(argv)
    for offset, (name, (description, build, grids)) in enumerate(sorted(SUITES.items())):
        if args.only and name != args.only:
            continue
        rng = np.random.default_rng([args.seed, offset])
        instances = build(rng)
        record = {
            "description": description,
            "grids": grids,
            "seeds": [0],
            "search": {"script": "python -m rrbench.suites.build", "seed": args.seed},
            "instances": instances,
        }
        (args.out / f"{name}.json").write_text(json.dumps(record, indent=1) + "\n")
        print(f"{name}: {len(instances)} instances")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
