"""Whole-path optimal resolution (``path-global``): the least integral of the objective.

Every other method, and every per-step reference, decides one step at a time. This one sees
the whole trajectory (:meth:`~rrbench.method.Method.plan`) and minimises the integral the
framework reports (:func:`~rrbench.methods._path_plan.trapezoid_weights`), under the same
constraints as the methods it is compared with:

- position level (models with a chart of their self-motion manifold, ``chart_names``): the
  least sum of w_k phi(q_k) over paths on the manifold within the joint limits and, where
  the model declares them, the drive limits |q_k - q_{k-1}| <= v dt; dynamic programming
  over the chart grid, then a whole-path SQP (:mod:`rrbench.methods._path_position`, the
  problem and the SQP in :mod:`rrbench.methods._path_sqp`). Without drive limits it is
  the sum of the per-step optima to the grid's resolution ("certified" as the per-step
  grid reference is); with them, best known;
- velocity level (kinetic energy only): the discrete optimal-control problem from the start
  state, a whole-path SQP over exactly feasible rollouts
  (:mod:`rrbench.methods._path_velocity`); best known.

What each stage guarantees, and to what resolution, is in those modules' docstrings.
"""

from __future__ import annotations

from rrbench.manipulator import Manipulator
from rrbench.method import METHODS, Method, StepResult
from rrbench.methods._path_plan import PathPlan
from rrbench.methods._path_position import plan_position
from rrbench.methods._path_velocity import plan_velocity
from rrbench.objectives import Objective
from rrbench.params import ITERATIONS, Interval, Param
from rrbench.problem import State, StepProblem
from rrbench.trajectory import TaskTrajectory


@METHODS.register
class PathGlobal(Method):
    """The whole-path optimum of the scenario's integral: chart DP plus a whole-path SQP."""

    name = "path-global"
    description = "whole-path optimum of the objective's integral (chart DP, whole-path SQP)"
    levels = ("position", "velocity")
    path_references = {
        "position": ("potential", "joint-limit", "force-norm"),
        "velocity": ("kinetic",),
    }
    parameters = {
        "grid": Param(64, Interval(int, 4, 4096)),
        "candidates": Param(4, Interval(int, 1, 64)),
        "iterations": Param(60, ITERATIONS),
    }

    @classmethod
    def certifies(cls, model: Manipulator, objective: str | None = None) -> bool:
        """A whole-path plan needs the model's chart (the position level's DP does)."""
        return bool(model.chart_names)

    def setup(self, model: Manipulator) -> None:
        self.model = model
        self.planned: PathPlan | None = None

    def plan(
        self, trajectory: TaskTrajectory, level: str, objective: Objective, state: State
    ) -> None:
        """Solve the whole path once; :meth:`step` then hands out its samples."""
        if level == "velocity":
            if objective.name != "kinetic":
                raise ValueError(f"the velocity level plans kinetic only, not {objective.name!r}")
            if self.params["project"]:
                raise ValueError("project=true is not planned: the plan integrates open loop")
            self.planned = plan_velocity(
                self.model,
                trajectory,
                state.q,
                gain=self.params["feedback_gain"],
                iterations=self.params["iterations"],
            )
            return
        self.planned = plan_position(
            self.model,
            trajectory,
            objective,
            state.q,
            grid=self.params["grid"],
            candidates=self.params["candidates"],
            iterations=self.params["iterations"],
        )

    def step(self, problem: StepProblem) -> StepResult:
        if self.planned is None:
            return StepResult(problem.u0, converged=False, message="no plan")
        return StepResult(
            self.planned.solution[problem.step].copy(),
            converged=True,
            message=self.planned.message if problem.step == 0 else "",
        )
