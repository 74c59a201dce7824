"""The method plugin contract, and the stepping loop that every method shares.

A method declares ``name``, the ``levels`` it supports and its ``parameters``
with defaults, and writes :meth:`Method.step`: given the
:class:`~bench.problem.StepProblem` of one step it returns a :class:`StepResult`.
Everything else lives here, once: building each step's problem, timing the step
(only ``step`` is timed; ``setup`` is not), integrating velocity- and
acceleration-level solutions forward with the thesis's explicit scheme
(7.103), (7.113)-(7.115), optionally projecting the state back onto the
loop-closure manifold, and turning exceptions, non-finite or mis-shaped answers
into a status instead of a crash.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from bench.manipulator import Manipulator
from bench.objectives import Objective
from bench.problem import StepProblem, build_step
from bench.registry import Plugin, Registry
from bench.trajectory import TaskTrajectory

#: Scenario statuses: ``ok`` every step converged; ``unconverged`` some step did
#: not converge (the run went on, and the step is in the data); ``infeasible`` (set by
#: the framework's grading, bench.metrics.grade) the scenario ran to the end but some
#: recorded step failed a feasibility test; the others stopped the scenario at the
#: step named in the reason.
STATUSES = ("ok", "unconverged", "infeasible", "error", "diverged", "invalid", "timeout")
#: Statuses of scenarios that stopped before the end of their trajectory.
ABORTED = ("error", "diverged", "invalid", "timeout")


@dataclass(frozen=True)
class StepResult:
    """What a method returns for one step: the level's unknown and how it got there.

    ``solution`` is the new configuration (position level), joint rates
    (velocity) or joint accelerations (acceleration), shape (n,), all joints in
    the model's order. A failure to converge is ``converged=False`` with a
    ``message``, never an exception.
    """

    solution: np.ndarray
    converged: bool
    iterations: int = 0
    evaluations: int = 0
    message: str = ""
    #: Optional structured detail of the step (e.g. the distinct local optima a
    #: global method met); kept in Resolution.diagnostics["steps"][k].
    diagnostics: dict[str, object] | None = None


@dataclass
class Resolution:
    """The states a method produced along a trajectory, step by step."""

    q: np.ndarray
    qd: np.ndarray | None
    qdd: np.ndarray | None
    converged: np.ndarray
    iterations: np.ndarray
    evaluations: np.ndarray
    wall_time: np.ndarray
    messages: list[str]
    status: str = "ok"
    reason: str = ""
    setup_time: float = 0.0
    steps_done: int = 0
    diagnostics: dict[str, object] = field(default_factory=dict)


class Method(Plugin):
    """Base class of resolver plugins; a subclass writes :meth:`step` (and maybe :meth:`setup`)."""

    levels: ClassVar[tuple[str, ...]] = ()
    #: Problems this method solves exactly, by level: {"velocity": ("kinetic",)}. The
    #: framework grades other methods against it (bench.reference); declare only
    #: what is certified (a convex problem solved to tolerance, or a global search
    #: with a stated resolution).
    references: ClassVar[dict[str, tuple[str, ...]]] = {}

    @classmethod
    def certifies(cls, model: Manipulator) -> bool:
        """Whether this method's ``references`` hold on ``model`` (e.g. it needs a chart)."""
        return True

    #: False for a method whose answer depends on more than its seed (a wall-clock
    #: budget, racing threads: TRAC-IK); the conformance kit then checks that two runs
    #: under one seed reach the same statuses rather than the same states.
    deterministic: ClassVar[bool] = True

    #: Parameters of the shared integrator, added to every method that supports a
    #: velocity or acceleration level: task-space feedback gain K [1/s] (closed-loop
    #: inverse kinematics at the velocity level) and projection of each integrated
    #: state onto the loop-closure manifold.
    integrator_parameters: ClassVar[dict[str, object]] = {"feedback_gain": 0.0, "project": False}

    def __init_subclass__(cls, **kwargs: object) -> None:
        super().__init_subclass__(**kwargs)
        own = dict(cls.__dict__.get("parameters", {}))
        if any(level != "position" for level in cls.__dict__.get("levels", ())):
            for key, value in Method.integrator_parameters.items():
                own.setdefault(key, value)
        cls.parameters = own

    def setup(
        self,
        model: Manipulator,
        level: str,
        objective: Objective,
        trajectory: TaskTrajectory,
        rng: np.random.Generator,
    ) -> None:
        """Untimed preparation, once per scenario (build solvers, draw random starts)."""
        self.rng = rng

    def step(self, problem: StepProblem) -> StepResult:
        """Solve one step; see :class:`~bench.problem.StepProblem`."""
        raise NotImplementedError

    def resolve(
        self,
        model: Manipulator,
        trajectory: TaskTrajectory,
        level: str,
        objective: Objective,
        q0: np.ndarray,
        qd0: np.ndarray | None = None,
        seed: int = 0,
        timeout: float | None = None,
        on_step: Callable[[int], None] | None = None,
        divergence: float = 1.0,
        method_model: Manipulator | None = None,
    ) -> Resolution:
        """Run the method along ``trajectory`` from the state (q0, qd0).

        At the integrated levels a state whose loop-closure residual or task error
        exceeds ``divergence`` [m, task units] stops the scenario as ``diverged``:
        past that point the integration no longer describes the mechanism.
        ``model`` builds the step problems and integrates; ``method_model`` (default
        ``model``) is the instance of the same model that the method is handed in
        ``setup`` and as ``problem.model``, so that what a method does to its own
        instance moves nothing the framework records (bench.runner passes one).
        Each step's arrays reach the method as private read-only copies
        (:func:`handed_problem`), and its answer is copied on return.
        """
        n, steps, dt = model.n_joints, trajectory.n_steps, trajectory.dt
        q_rows = np.full((steps, n), np.nan)
        qd_rows = np.full((steps, n), np.nan) if level != "position" else None
        qdd_rows = np.full((steps, n), np.nan) if level == "acceleration" else None
        res = Resolution(
            q=q_rows,
            qd=qd_rows,
            qdd=qdd_rows,
            converged=np.zeros(steps, dtype=bool),
            iterations=np.zeros(steps, dtype=int),
            evaluations=np.zeros(steps, dtype=int),
            wall_time=np.full(steps, np.nan),
            messages=[""] * steps,
        )
        if trajectory.independent and level != "position":
            res.status = "error"
            res.reason = f"setup: {trajectory.name} holds independent targets: position level only"
            return res
        start = time.perf_counter()
        try:
            handed = model if method_model is None else method_model
            self.setup(handed, level, objective, trajectory, np.random.default_rng(seed))
        except Exception as exc:  # a plugin bug is recorded, not raised
            res.status, res.reason = "error", f"setup: {type(exc).__name__}: {exc}"
            return res
        res.setup_time = time.perf_counter() - start

        gain = float(self.params.get("feedback_gain", 0.0))
        project = bool(self.params.get("project", False))
        q = np.array(q0, dtype=float)
        qd = np.zeros(n) if qd0 is None else np.array(qd0, dtype=float)
        # warm start of step 0: the given configuration, rates, or zero accelerations
        u_prev = {"position": q, "velocity": qd}.get(level, np.zeros(n)).copy()
        for k in range(steps):
            if timeout is not None and time.perf_counter() - start > timeout:
                res.status, res.reason = "timeout", f"step {k}: exceeded {timeout:g} s"
                break
            if trajectory.independent:  # every target from the same seed configuration
                q = np.array(q0, dtype=float)
                u_prev = q.copy()
            problem = build_step(
                model,
                level,
                objective,
                k,
                float(trajectory.t[k]),
                dt,
                q,
                qd,
                trajectory.x[k],
                trajectory.xd[k],
                trajectory.xdd[k],
                u_prev.copy(),
                feedback_gain=gain,
            )
            problem = handed_problem(problem, handed)
            tic = time.perf_counter()
            try:
                out = self.step(problem)
            except Exception as exc:
                res.status, res.reason = "error", f"step {k}: {type(exc).__name__}: {exc}"
                break
            res.wall_time[k] = time.perf_counter() - tic
            if not isinstance(out, StepResult):
                res.status, res.reason = "invalid", f"step {k}: returned {type(out).__name__}"
                break
            u = np.array(out.solution, dtype=float)  # a copy: the method keeps no handle
            if u.shape != (n,):
                res.status = "invalid"
                res.reason = f"step {k}: solution has shape {u.shape}, expected ({n},)"
                break
            if not np.all(np.isfinite(u)):
                res.status, res.reason = "diverged", f"step {k}: non-finite solution"
                break
            res.converged[k] = bool(out.converged)
            res.iterations[k] = int(out.iterations)
            res.evaluations[k] = problem.evaluations
            res.messages[k] = str(out.message)
            if out.diagnostics:
                res.diagnostics.setdefault("steps", {})[k] = out.diagnostics
            if level == "position":
                q_rows[k] = u
                q = u
            elif level == "velocity":
                q_rows[k], qd_rows[k] = q, u
                q = q + u * dt  # (7.103)
                if project:
                    q = model.assemble(q).q
            else:
                q_rows[k], qd_rows[k], qdd_rows[k] = q, qd, u
                q, qd = q + qd * dt, qd + u * dt  # (7.113), (7.115)
                if project:
                    q = model.assemble(q).q
                    gq = model.loop_closure_jacobian(q)
                    qd = qd - np.linalg.lstsq(gq, gq @ qd, rcond=None)[0]
            u_prev = u
            res.steps_done = k + 1
            if on_step is not None:
                on_step(k)
            if level != "position":
                drift = _drift(model, q_rows[k], trajectory.x[k])
                if not drift <= divergence:
                    res.status = "diverged"
                    res.reason = (
                        f"step {k}: state left the task or loop-closure manifold by {drift:.3g} "
                        f"(> {divergence:g})"
                    )
                    break
        if res.status == "ok" and not res.converged[: res.steps_done].all():
            bad = int((~res.converged[: res.steps_done]).sum())
            first = int(np.argmin(res.converged[: res.steps_done]))
            res.status = "unconverged"
            res.reason = f"{bad} of {res.steps_done} steps did not converge (first: step {first}: "
            res.reason += f"{res.messages[first]})"
        return res


#: The arrays of a StepProblem that a method receives as private read-only copies.
HANDED_ARRAYS = (
    "q",
    "qd",
    "target",
    "target_rate",
    "target_accel",
    "lower",
    "upper",
    "u0",
    "A",
    "b",
)


def handed_problem(problem: StepProblem, model: Manipulator) -> StepProblem:
    """``problem`` as a method receives it: its arrays private read-only copies, ``model``.

    A method that writes into ``problem.q`` gets a ValueError (numpy's "assignment
    destination is read-only"), recorded as an ``error``; one that makes a copy
    writeable again changes only that copy. The framework keeps its own arrays.
    """
    import dataclasses

    frozen: dict[str, object] = {}
    for name in HANDED_ARRAYS:
        value = getattr(problem, name)
        if value is not None:
            copy = np.array(value, dtype=float)
            copy.flags.writeable = False
            frozen[name] = copy
    return dataclasses.replace(problem, model=model, **frozen)


def _drift(model: Manipulator, q: np.ndarray, target: np.ndarray) -> float:
    """Largest of the task error (model.task_error) and the loop-closure residual max |g(q)|."""
    task = float(model.task_error(q, target))
    loop = float(np.max(np.abs(model.loop_closure(q)))) if model.n_loops else 0.0
    return max(task, loop)


METHODS: Registry[Method] = Registry(
    "method", package="methods", entry_point_group="rrbench.methods"
)
