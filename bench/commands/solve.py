"""``rrbench solve``: one resolution at one task point, from the manipulator's initial
configuration at rest, graded by the framework's verdict.
"""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

from rrbench.core import LEVELS, inert
from rrbench.errors import OptionError


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``rrbench solve``."""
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


def main(args: argparse.Namespace) -> int:
    """``rrbench solve`` with the parsed ``args``; the exit status."""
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
