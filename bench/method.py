"""The method plugin contract, and the stepping loop that every method shares.

A method declares ``name``, the ``levels`` it supports and its ``parameters``
with defaults, and writes :meth:`Method.step`: given the
:class:`~rrbench.problem.StepProblem` of one step it returns a :class:`StepResult`.
Everything else lives here, once: building each step's problem, timing the step
(only ``step`` is timed; ``setup`` is not), integrating velocity- and
acceleration-level solutions forward with the thesis's explicit scheme
(7.103), (7.113)-(7.115) or, at the acceleration level, the semi-implicit
(symplectic) Euler or the trapezoidal step, optionally damping the self-motion and projecting the
state back onto the loop-closure manifold, and turning exceptions, non-finite or
mis-shaped answers into a status instead of a crash.

Integration at the acceleration level, from (q_k, qd_k) with the answer qdd_k:

- ``integrator="explicit"`` (the thesis): q_{k+1} = q_k + qd_k dt,
  qd_{k+1} = qd_k + qdd_k dt (7.113), (7.115);
- ``integrator="semi-implicit"``: qd_{k+1} = qd_k + qdd_k dt, then
  q_{k+1} = q_k + qd_{k+1} dt (symplectic Euler: the new rates move the
  configuration, so the position update is consistent with the acceleration
  constraint to first order, and energy does not drift secularly);
- ``integrator="trapezoidal"``: q_{k+1} = q_k + (qd_k + qd_{k+1}) dt / 2
  = q_k + qd_k dt + qdd_k dt^2 / 2, qd_{k+1} = qd_k + qdd_k dt: the position
  update is exact for a constant acceleration over the step. The two Euler
  schemes leave a per-step task error of about dt^2 / 2 |fdot_q qd|, which
  feedback K holds at about dt |fdot_q qd| / K; with the trapezoidal step the
  feedback sees only the velocity update's error.

Measured along trajectory 1 (least-squares accelerations, tests/methods/test_acceleration.py):
open loop every scheme drifts at first order in dt, the semi-implicit one by half
as much as the explicit; with K = 10 the two Euler schemes are alike and the
trapezoidal step leaves about a thirtieth of their task error.

The step's acceleration bounds follow the scheme (rrbench.problem.acceleration_bounds).

Self-motion damping ``null_damping`` = K_v [1/s]: the framework adds
qdd_null = -K_v W N qd_a to the method's answer, N the null-space projector of
the task Jacobian J = f_q W (5.26) in actuator coordinates and W = dq/dq_a, so
that the task and loop-closure rows (A qdd = b) still hold exactly. With
``null_metric="inertia"`` N = I - M_a^-1 J^T (J M_a^-1 J^T)^-1 J,
M_a = W^T M W (the dynamically consistent projector: the added term removes
self-motion kinetic energy, qd_a^T M_a qdd_null = -K_v |N qd_a|_M^2 <= 0);
with ``"identity"`` N = I - J^+ J. The term is scaled down (by the largest
factor in [0, 1]) where it would leave the step's bounds, and the message says
so. It is the standard remedy of local acceleration and torque schemes
(Hollerbach and Suh, 1987); the grading still compares the damped answer with
the exact optimum of the undamped step, so its gap is the price of the damping.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from rrbench.core import Status
from rrbench.errors import RRBenchError
from rrbench.manipulator import Manipulator
from rrbench.objectives import Objective
from rrbench.params import Flag, Interval, Options, Param
from rrbench.problem import INTEGRATORS, State, StepProblem, acceleration_bounds, build_step
from rrbench.registry import Plugin, Registry
from rrbench.trajectory import TaskTrajectory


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
    #: CPU time of each step [s]: this process's, all its threads (``time.process_time``).
    cpu_time: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: How the run ended (a :class:`~rrbench.core.Status`).
    status: str = Status.OK
    reason: str = ""
    setup_time: float = 0.0
    steps_done: int = 0
    diagnostics: dict[str, object] = field(default_factory=dict)


class Method(Plugin):
    """Base class of resolver plugins; a subclass writes :meth:`step` (and maybe :meth:`setup`)."""

    levels: ClassVar[tuple[str, ...]] = ()
    #: Problems this method solves exactly, by level: {"velocity": ("kinetic",)}. The
    #: framework grades other methods against it (rrbench.run.reference); declare only
    #: what is certified (a convex problem solved to tolerance, or a global search
    #: with a stated resolution).
    references: ClassVar[dict[str, tuple[str, ...]]] = {}

    @classmethod
    def certifies(cls, model: Manipulator, objective: str | None = None) -> bool:
        """Whether this method's ``references`` are certified on ``model`` (for ``objective``,
        one of them; None: any): its answer is the optimum, or carries a proven bound."""
        return True

    @classmethod
    def best_known(cls, model: Manipulator, objective: str | None = None) -> bool:
        """Whether, where it does not certify, its ``references`` still give a best-known
        value worth grading against on ``model`` (gaps then read "gap to best known")."""
        return False

    #: False for a method whose answer depends on more than its seed (a wall-clock
    #: budget, racing threads: TRAC-IK); the conformance kit then checks that two runs
    #: under one seed reach the same statuses rather than the same states.
    deterministic: ClassVar[bool] = True

    #: The parameter that holds a wall-clock budget [s] (TRAC-IK's ``timeout``), or "" for
    #: none: where it is > 0 (:meth:`wall_clock_budgeted`) the answers depend on how much of
    #: the CPU the method gets, and the runner runs its scenarios with no other scenario
    #: beside them (:func:`rrbench.run.runner.runs_alone`).
    wall_clock_budget: ClassVar[str] = ""

    def wall_clock_budgeted(self) -> bool:
        """Whether this instance's answers are bounded by a wall-clock budget > 0."""
        key = self.wall_clock_budget
        if not key:
            return False
        try:
            return float(self.params.get(key, 0.0)) > 0  # type: ignore[arg-type]
        except (TypeError, ValueError):
            return False

    #: Parameters of the shared integrator, added to every method that supports a
    #: velocity or acceleration level: task-space feedback gain K [1/s] (closed-loop
    #: inverse kinematics at the velocity level) and projection of each integrated
    #: state onto the loop-closure manifold.
    integrator_parameters: ClassVar[dict[str, Param]] = {
        "feedback_gain": Param(0.0, Interval(float, 0.0, 1e6)),
        "project": Param(False, Flag()),
    }
    #: Parameters added to every method that supports the acceleration level: the
    #: integration scheme (one of rrbench.problem.INTEGRATORS), the self-motion damping
    #: gain K_v [1/s] and the metric of its null-space projector ("inertia" or
    #: "identity"); see the module docstring.
    acceleration_parameters: ClassVar[dict[str, Param]] = {
        "integrator": Param("explicit", Options(INTEGRATORS)),
        "null_damping": Param(0.0, Interval(float, 0.0, 1e6)),
        "null_metric": Param("inertia", Options(("inertia", "identity"))),
    }

    def __init_subclass__(cls, **kwargs: object) -> None:
        super().__init_subclass__(**kwargs)
        own = dict(cls.__dict__.get("parameters", {}))
        levels = cls.__dict__.get("levels", ())
        shared: dict[str, Param] = {}
        if any(level != "position" for level in levels):
            shared.update(Method.integrator_parameters)
        if "acceleration" in levels:
            shared.update(Method.acceleration_parameters)
        for key, declared in shared.items():
            own.setdefault(key, declared)
        cls.parameters = own
        _check_setup_signature(cls)

    def prepare(self, model: Manipulator, seed: int | np.random.Generator = 0) -> None:
        """What the framework does once per scenario before the first step, untimed.

        Sets ``self.rng`` to ``numpy.random.default_rng(seed)`` (the scenario's seeded
        generator; a Generator is taken as it is), then calls :meth:`setup` with ``model``.
        """
        self.rng = np.random.default_rng(seed)
        self.setup(model)

    def setup(self, model: Manipulator) -> None:
        """Untimed preparation, once per scenario (build solvers, draw random starts).

        ``self.rng`` is already the scenario's seeded generator (:meth:`prepare`); the
        level, objective and targets of each step come with its :class:`StepProblem`.
        """

    def plan(
        self, trajectory: TaskTrajectory, level: str, objective: Objective, state: State
    ) -> None:
        """Optional: see the whole task before the first step (a whole-path method).

        Called once per scenario after :meth:`setup`, with the trajectory, the level, the
        objective and the start state (q0, qd0); its time counts in the scenario's
        ``setup_time`` (and so in ``total_time``). The default does nothing: a local
        method sees one step at a time. The framework still integrates every step's
        answer, so a plan is graded like any other resolution.
        """

    def step(self, problem: StepProblem) -> StepResult:
        """Solve one step; see :class:`~rrbench.problem.StepProblem`."""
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

        Each position step starts where the last ended, except along independent
        targets (``trajectory.independent``, e.g. random-targets): there every step
        starts from q0, and only the position level is accepted.
        At the integrated levels a state whose loop-closure residual or task error
        exceeds ``divergence`` [m, task units] stops the scenario as ``diverged``:
        past that point the integration no longer describes the mechanism.
        ``model`` builds the step problems and integrates; ``method_model`` (default
        ``model``) is the instance of the same model that the method is handed in
        ``setup`` and as ``problem.model``, so that what a method does to its own
        instance moves nothing the framework records (rrbench.run.scenario passes one).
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
            cpu_time=np.full(steps, np.nan),
        )
        if trajectory.independent and level != "position":
            res.status = Status.ERROR
            res.reason = f"setup: {trajectory.name} holds independent targets: position level only"
            return res
        start = time.perf_counter()
        # the integration options, checked against their domains when the method was made
        gain = self.params.get("feedback_gain", 0.0)
        project = self.params.get("project", False)
        integrator = self.params.get("integrator", "explicit")
        damping = self.params.get("null_damping", 0.0)
        metric = self.params.get("null_metric", "inertia")
        try:
            handed = model if method_model is None else method_model
            self.prepare(handed, seed)
            start_qd = None if level == "position" else (np.zeros(n) if qd0 is None else qd0)
            self.plan(trajectory, level, objective, State(np.array(q0, dtype=float), start_qd))
        except (Exception, SystemExit) as exc:  # a plugin bug is recorded, not raised
            res.status, res.reason = Status.ERROR, f"setup: {_exception_text(exc)}"
            return res
        res.setup_time = time.perf_counter() - start

        q = np.array(q0, dtype=float)
        qd = np.zeros(n) if qd0 is None else np.array(qd0, dtype=float)
        # warm start of step 0: the given configuration, rates, or zero accelerations
        u_prev = {"position": q, "velocity": qd}.get(level, np.zeros(n)).copy()
        for k in range(steps):
            if timeout is not None and time.perf_counter() - start > timeout:
                res.status, res.reason = Status.TIMEOUT, f"step {k}: exceeded {timeout:g} s"
                break
            if trajectory.independent:  # every target from the same seed configuration
                q = np.array(q0, dtype=float)
                u_prev = q.copy()
            problem = build_step(
                model,
                level,
                objective,
                trajectory.sample(k),
                State(q, qd),
                u_prev.copy(),
                feedback_gain=gain,
                integrator=integrator if level == "acceleration" else "explicit",
            )
            problem = handed_problem(problem, handed)
            cpu, tic = time.process_time(), time.perf_counter()
            try:
                out = self.step(problem)
            except (Exception, SystemExit) as exc:
                res.status, res.reason = Status.ERROR, f"step {k}: {_exception_text(exc)}"
                break
            res.wall_time[k] = time.perf_counter() - tic
            res.cpu_time[k] = time.process_time() - cpu
            checked = check_result(out, n)  # u is a copy: the method keeps no handle
            if isinstance(checked, str):
                res.status, res.reason = Status.INVALID, f"step {k}: {checked}"
                break
            u, message = checked
            if not np.all(np.isfinite(u)):
                res.status, res.reason = Status.DIVERGED, f"step {k}: non-finite solution"
                break
            res.converged[k] = bool(out.converged)
            res.iterations[k] = int(out.iterations)
            res.evaluations[k] = problem.evaluations
            res.messages[k] = message
            if level == "acceleration" and damping > 0:
                # from the loop's own state and bounds, not from the problem the method held
                lower, upper = acceleration_bounds(model, q, qd, dt, integrator)
                u, scale = damp_self_motion(model, q, qd, lower, upper, u, damping, metric)
                if scale < 1.0:
                    res.messages[k] += f"; self-motion damping scaled by {scale:.3g} (bounds)"
            if out.diagnostics:
                res.diagnostics.setdefault("steps", {})[k] = out.diagnostics
            if level == "position":
                q_rows[k] = u
            elif level == "velocity":
                q_rows[k], qd_rows[k] = q, u
            else:
                q_rows[k], qd_rows[k], qdd_rows[k] = q, qd, u
            q, qd = integrate(model, level, q, qd, u, dt, integrator, project)
            u_prev = u
            res.steps_done = k + 1
            if on_step is not None:
                on_step(k)
            if level != "position":
                drift = _drift(model, q_rows[k], trajectory.x[k])
                if not drift <= divergence:
                    res.status = Status.DIVERGED
                    res.reason = (
                        f"step {k}: state left the task or loop-closure manifold by {drift:.3g} "
                        f"(> {divergence:g})"
                    )
                    break
        if res.status == Status.OK and not res.converged[: res.steps_done].all():
            bad = int((~res.converged[: res.steps_done]).sum())
            first = int(np.argmin(res.converged[: res.steps_done]))
            res.status = Status.UNCONVERGED
            res.reason = f"{bad} of {res.steps_done} steps did not converge (first: step {first}: "
            res.reason += f"{res.messages[first]})"
        return res


class SetupSignatureError(RRBenchError, TypeError):
    """A method class whose ``setup`` cannot be called as ``setup(model)``, raised when the
    class is defined (so that discovery skips it with this message and the CLI prints it)."""


def _check_setup_signature(cls: type) -> None:
    """Refuse ``cls`` if its own ``setup`` does not accept ``setup(model)``, naming both.

    The old ``setup(self, model, level, objective, trajectory, rng)`` is refused rather
    than adapted: none of the methods read more than ``model``, its ``super().setup``
    call with five arguments cannot reach the new base anyway, and the fix is one line.
    """
    import inspect

    setup = cls.__dict__.get("setup")
    if setup is None:
        return
    try:
        signature = inspect.signature(setup)
    except (TypeError, ValueError):  # a builtin or an odd descriptor: nothing to read
        return
    try:
        signature.bind(cls, None)
    except TypeError:
        raise SetupSignatureError(
            f"method class {cls.__module__}.{cls.__qualname__}: setup{signature} cannot be "
            "called as setup(model); write `def setup(self, model: Manipulator) -> None` "
            "(and `super().setup(model)`): the framework sets self.rng, the scenario's seeded "
            "generator, before it calls setup, and each step's level, objective and targets "
            "come with its StepProblem"
        ) from None


#: Longest step message kept [characters]; the rest is cut, with a note of how much.
MESSAGE_LIMIT = 2000


def _exception_text(exc: BaseException) -> str:
    """``Type: message`` of an exception a plugin raised (even one whose ``str()`` raises)."""
    if isinstance(exc, SystemExit):
        return f"the method called sys.exit({exc.code!r}) (SystemExit)"
    try:
        text = str(exc)
    except Exception:
        text = "(its message cannot be printed)"
    return f"{type(exc).__name__}: {text[:MESSAGE_LIMIT]}"


#: Largest iteration or evaluation count a step may report (the int64 columns hold it).
COUNT_LIMIT = 2**53


def check_result(out: object, n: int) -> tuple[np.ndarray, str] | str:
    """The solution (real, shape (n,)) and message of a step's answer, or why it is invalid.

    ``solution`` must be real numbers (a complex or string array is refused, not
    cast), ``converged`` a bool, ``iterations`` and ``evaluations`` integers in
    [0, :data:`COUNT_LIMIT`], and ``message`` a string (a subclass is copied to a plain
    ``str``; cut to :data:`MESSAGE_LIMIT` characters).
    """
    import numbers

    if not isinstance(out, StepResult):
        return f"returned {type(out).__name__}"
    try:
        raw = np.asarray(out.solution)
    except Exception as exc:
        return f"solution is not an array ({type(exc).__name__})"
    if raw.dtype == object or not (
        np.issubdtype(raw.dtype, np.floating) or np.issubdtype(raw.dtype, np.integer)
    ):
        return f"solution must be real numbers, got dtype {raw.dtype}"
    if raw.shape != (n,):
        return f"solution has shape {raw.shape}, expected ({n},)"
    if not isinstance(out.converged, (bool, np.bool_)):
        return f"converged must be a bool, got {type(out.converged).__name__}"
    for name in ("iterations", "evaluations"):
        value = getattr(out, name)
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
            return f"{name} must be an integer, got {type(value).__name__}"
        if not 0 <= int(value) <= COUNT_LIMIT:
            shown = f"{int(value)}" if abs(int(value)) < 10**12 else f"{float(value):.3g}"
            return f"{name} must be a count in [0, {COUNT_LIMIT}], got {shown}"
    if not isinstance(out.message, str):
        return f"message must be a string, got {type(out.message).__name__}"
    message = str.__str__(out.message)  # a plain str: a subclass's methods never run again
    if len(message) > MESSAGE_LIMIT:
        message = message[:MESSAGE_LIMIT] + f"... [{len(message) - MESSAGE_LIMIT} more characters]"
    return raw.astype(float), message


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


def integrate(
    model: Manipulator,
    level: str,
    q: np.ndarray,
    qd: np.ndarray,
    u: np.ndarray,
    dt: float,
    integrator: str = "explicit",
    project: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """The next state (q_{k+1}, qd_{k+1}) from (q_k, qd_k) and a step's answer u [rad, m, s].

    Position level: q_{k+1} = u (qd unchanged). Velocity level: q_{k+1} = q_k + u dt
    (7.103). Acceleration level, by ``integrator`` (see the module docstring):
    explicit (7.113), (7.115), semi-implicit (symplectic) Euler or trapezoidal. With
    ``project`` the new q is projected onto the loop-closure manifold
    (:func:`project_onto_loops`) and, at the acceleration level, the new qd onto the
    tangent space, qd - g_q^+ g_q qd. The one integration of the framework: the method
    loop (:meth:`Method.resolve`) and the grading's replay of it
    (:func:`rrbench.run.integrity.replay`) both call it.
    """
    if level == "position":
        return u, qd
    if level == "velocity":
        q = q + u * dt  # (7.103)
        return (project_onto_loops(model, q) if project else q), qd
    if integrator == "explicit":
        q, qd = q + qd * dt, qd + u * dt  # (7.113), (7.115)
    elif integrator == "semi-implicit":  # symplectic Euler
        qd = qd + u * dt
        q = q + qd * dt
    else:  # trapezoidal: q_{k+1} = q_k + (qd_k + qd_{k+1}) dt / 2
        q, qd = q + qd * dt + 0.5 * u * dt**2, qd + u * dt
    if project:
        q = project_onto_loops(model, q)
        gq = model.loop_closure_jacobian(q)
        qd = qd - np.linalg.lstsq(gq, gq @ qd, rcond=None)[0]
    return q, qd


def project_onto_loops(model: Manipulator, q: np.ndarray) -> np.ndarray:
    """The closed configuration nearest q (minimum-norm Gauss-Newton, Manipulator.assemble),
    kept inside the joint limits: the bounds kept q inside them, and a joint the
    projection pushed out is put back on its limit and held there while the others
    close the loops again."""
    closed = model.assemble(q).q
    over = (closed < model.lower) | (closed > model.upper)
    if not over.any():
        return closed
    clipped = np.clip(closed, model.lower, model.upper)
    again = model.assemble(clipped, free=np.flatnonzero(~over))
    return again.q if again.converged else closed


def null_space_projector(model: Manipulator, q: np.ndarray, metric: str = "inertia") -> np.ndarray:
    """N (n_a x n_a), J N = 0 with J = f_q W (5.26): the self-motion projector of the actuators.

    ``"inertia"``: N = I - M_a^-1 J^T (J M_a^-1 J^T)^-1 J with M_a = W^T M W, so that
    M_a N is symmetric (N is M_a-orthogonal); ``"identity"``: N = I - J^+ J.
    """
    w = model.velocity_map(q)
    jac = model.task_jacobian(q) @ w
    eye = np.eye(w.shape[1])
    if metric == "identity":
        return eye - np.linalg.pinv(jac) @ jac
    mass_a = w.T @ model.mass_matrix(q) @ w
    inv_jt = np.linalg.solve(mass_a, jac.T)
    return eye - inv_jt @ np.linalg.solve(jac @ inv_jt, jac)


def damp_self_motion(
    model: Manipulator,
    q: np.ndarray,
    qd: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    u: np.ndarray,
    gain: float,
    metric: str = "inertia",
) -> tuple[np.ndarray, float]:
    """u + s qdd_null with qdd_null = -K_v W N qd_a at the state (q, qd), and the scale s.

    s = 1 unless the full term would leave the step's bounds [lower, upper], in which
    case s in [0, 1] is the largest factor keeping u + s qdd_null inside them (0 if u
    is outside already). A qdd_null = 0 exactly: W spans the null space of g_q and
    J N = 0.
    """
    null = null_space_projector(model, q, metric)
    w = model.velocity_map(q)
    delta = -gain * (w @ (null @ qd[model.active]))
    if not np.all(np.isfinite(delta)):
        return u, 0.0
    scale = 1.0
    with np.errstate(divide="ignore", invalid="ignore"):
        up = np.where(delta > 0, (upper - u) / delta, np.inf)
        down = np.where(delta < 0, (lower - u) / delta, np.inf)
    scale = float(np.clip(min(np.min(up), np.min(down), 1.0), 0.0, 1.0))
    return u + scale * delta, scale


def _drift(model: Manipulator, q: np.ndarray, target: np.ndarray) -> float:
    """Largest of the task error (model.task_error) and the loop-closure residual max |g(q)|."""
    task = float(model.task_error(q, target))
    loop = float(np.max(np.abs(model.loop_closure(q)))) if model.n_loops else 0.0
    return max(task, loop)


METHODS: Registry[Method] = Registry(
    "method", package="rrbench.methods", entry_point_group="rrbench.methods"
)
