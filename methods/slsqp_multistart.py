"""SciPy SLSQP from N random feasible starts plus the warm start; the best answer is kept.

At every step of the position level: minimise phi(q) subject to f(q) = x_d,
g(q) = 0 (7.49)-(7.54) and the joint limits (7.55)-(7.60), by SLSQP (the
``slsqp`` plugin's step) from the previous step's answer and from ``starts``
random configurations drawn afresh from the scenario's seeded generator. The
lowest objective among the converged runs wins; the warm start's answer is
kept unless another is lower by more than TIE (1e-9) relative, so the
trajectory does not hop between equal optima. This is the global-search
baseline a user would write by hand.

Random feasible starts, drawn in one numpy batch:

- on a model with a closed-form chart of its self-motion manifold
  (``chart_names``, ``chart(target, coords)``), chart coordinates uniform in
  ``chart_bounds``; the configurations inside the joint limits are kept (exactly
  on the manifold, exactly feasible);
- otherwise joint vectors uniform in the joint limits (unlimited revolute joints
  uniform over one turn around the warm start, unlimited prismatic joints the
  warm start plus a standard normal [m]), each closed onto the manifold over the
  target with :meth:`~rrbench.manipulator.Manipulator.assemble`; the assemblies
  that converge inside the limits are kept (at most ASSEMBLY_ATTEMPTS per start
  wanted are tried).

The chosen configuration's unlimited revolute joints are shifted by whole turns
to the turn nearest the warm start (the configuration and every objective are
2 pi-periodic in them), so a position-level trajectory does not jump by 2 pi
when a different start wins.
"""

from __future__ import annotations

import math

import numpy as np

from rrbench.manipulator import Manipulator
from rrbench.method import METHODS, Method, StepResult
from rrbench.params import ITERATIONS, TOLERANCE, Interval, Param
from rrbench.problem import StepProblem

#: Rejection-sampling rounds of chart starts before giving up on the missing ones.
CHART_ROUNDS = 20
#: Relative objective difference under which the warm start's answer is kept.
TIE = 1e-9
#: Random joint vectors assembled per start wanted, on models without a chart.
ASSEMBLY_ATTEMPTS = 4


def unwrap_revolute(model: Manipulator, q: np.ndarray, near: np.ndarray) -> np.ndarray:
    """``q`` with its unlimited revolute joints moved by whole turns to lie within pi of ``near``.

    q_i <- near_i + wrap(q_i - near_i), wrap into [-pi, pi) [rad]; other joints unchanged.
    """
    q = np.array(q, dtype=float)
    near = np.asarray(near, dtype=float)
    turn = np.array(
        [j.kind == "revolute" and math.isinf(j.lower) and math.isinf(j.upper) for j in model.joints]
    )
    delta = np.mod(q[turn] - near[turn] + np.pi, 2 * np.pi) - np.pi
    q[turn] = near[turn] + delta
    return q


def inside_limits(model: Manipulator, q: np.ndarray) -> np.ndarray:
    """True where every joint of ``q`` (shape (..., n)) is finite and within its limits."""
    q = np.asarray(q, dtype=float)
    return np.all(np.isfinite(q) & (q >= model.lower) & (q <= model.upper), axis=-1)


def random_feasible_starts(
    model: Manipulator,
    target: np.ndarray,
    count: int,
    rng: np.random.Generator,
    near: np.ndarray,
) -> np.ndarray:
    """Up to ``count`` random configurations over ``target`` within the joint limits, (c, n).

    See the module docstring for the two sampling schemes. Fewer than ``count``
    rows come back only when feasible configurations are too rare to find (chart:
    after CHART_ROUNDS batches; no chart: among ASSEMBLY_ATTEMPTS * ``count``
    assemblies).
    """
    n = model.n_joints
    if count <= 0:
        return np.zeros((0, n))
    if model.chart_names:
        bounds = np.asarray(model.chart_bounds, dtype=float)
        found: list[np.ndarray] = []
        have = 0
        batch = max(256, 16 * count)
        for _ in range(CHART_ROUNDS):
            coords = rng.uniform(bounds[:, 0], bounds[:, 1], size=(batch, len(bounds)))
            q = model.chart(target, coords)
            q = q[inside_limits(model, q)]
            found.append(q)
            have += len(q)
            if have >= count:
                break
        return np.concatenate(found)[:count]
    lower, upper = model.lower, model.upper
    limited = np.isfinite(lower) & np.isfinite(upper)
    revolute = np.array([j.kind == "revolute" for j in model.joints])
    attempts = ASSEMBLY_ATTEMPTS * count
    q = np.asarray(near, dtype=float) + np.where(
        revolute,
        rng.uniform(-np.pi, np.pi, size=(attempts, n)),
        rng.standard_normal(size=(attempts, n)),
    )
    box = rng.uniform(np.where(limited, lower, 0.0), np.where(limited, upper, 1.0), (attempts, n))
    q = np.where(limited, box, q)
    starts = []
    for row in q:
        assembly = model.assemble(row, target=target, tol=1e-10)
        if assembly.converged and inside_limits(model, assembly.q):
            starts.append(assembly.q)
            if len(starts) == count:
                break
    return np.array(starts).reshape(-1, n)


def local_solves(
    problem: StepProblem, starts: np.ndarray, **slsqp_params: object
) -> tuple[list[StepResult], np.ndarray]:
    """The ``slsqp`` plugin's step from each row of ``starts``: the results and objective values.

    A run that did not converge has value +inf, so that it never wins. Each run
    solves a copy of ``problem`` with its own warm start; the copies' evaluation
    counts are added to ``problem``'s, which is otherwise left untouched.
    """
    from dataclasses import replace

    from rrbench.methods.slsqp import SLSQP

    solver = SLSQP(**slsqp_params)
    results, values = [], []
    for start in starts:
        copy = replace(problem, u0=np.array(start, dtype=float))
        out = solver.step(copy)
        results.append(out)
        value = float(copy.cost(out.solution)) if out.converged else math.inf
        values.append(value if math.isfinite(value) else math.inf)
        problem.evaluations += copy.evaluations
        problem.gradient_evaluations += copy.gradient_evaluations
    return results, np.array(values, dtype=float)


@METHODS.register
class SLSQPMultistart(Method):
    """Best of SLSQP runs from the warm start and ``starts`` random feasible configurations."""

    name = "slsqp-multistart"
    description = "SciPy SLSQP from N random feasible starts plus the warm start, best kept"
    levels = ("position",)
    parameters = {
        "starts": Param(20, Interval(int, 0, 10**5)),
        "ftol": Param(1e-9, TOLERANCE),
        "maxiter": Param(200, ITERATIONS),
        "constraint_tol": Param(1e-7, TOLERANCE),
    }

    def step(self, problem: StepProblem) -> StepResult:
        model = problem.model
        count = self.params["starts"]
        random = random_feasible_starts(model, problem.target, count, self.rng, problem.u0)
        starts = np.concatenate([problem.u0[None, :], random])
        results, values = local_solves(
            problem,
            starts,
            ftol=self.params["ftol"],
            maxiter=self.params["maxiter"],
            constraint_tol=self.params["constraint_tol"],
        )
        iterations = sum(r.iterations for r in results)
        evaluations = sum(r.evaluations for r in results)
        ok = np.isfinite(values)
        if not ok.any():
            return StepResult(
                results[0].solution,
                converged=False,
                iterations=iterations,
                evaluations=evaluations,
                message=f"no start of {len(starts)} converged; warm start: {results[0].message}",
            )
        best = int(np.argmin(values))
        if values[0] <= values[best] + TIE * max(1.0, abs(values[best])):
            best = 0  # a tie goes to the warm start: the trajectory stays on its branch
        solution = unwrap_revolute(model, results[best].solution, problem.u0)
        origin = "warm start" if best == 0 else f"random start {best} of {len(random)}"
        return StepResult(
            solution,
            converged=True,
            iterations=iterations,
            evaluations=evaluations,
            message=f"best of {int(ok.sum())}/{len(starts)} converged runs: {origin}",
        )
