"""The thesis's hybrid genetic algorithm (ch. 8) at the position, velocity and acceleration levels.

At every step, the level's whole unknown u (joint positions, rates or
accelerations) is encoded as a real-number chromosome in a search box, and:

1. a raw population of guesses is matured -- every chromosome moved to a local
   optimum of the step problem by a local constrained optimizer, ALAG with
   Levenberg-Marquardt (``maturer="alag"``) or MSQP (``maturer="msqp"``);
2. for t = 0 .. T-1: linear rank scaling (8.2)-(8.3) with the best and worst
   probabilities q/P and q0/P, roulette-wheel selection of P parents, average
   convex crossover (8.6)-(8.7) of consecutive pairs with probability pc, non-
   uniform mutation (8.8)-(8.10) of every gene with probability pm, degree b,
   and maturation of the new raw population;
3. the answer is the best member of the last matured population; ties (within
   ``tie_tol``, relative) go to the member closest to the warm start.

Choices the thesis leaves open, and their defaults:

- population P = ``population`` (20) at the first step: the warm start and P - 1
  chromosomes drawn uniformly in the box; at later steps P = ``population_warm``
  (6): the distinct optima of the previous step (best first, the warm start
  among them) and uniform draws to fill. The generations are T = ``generations``
  (8) at the first step and ``generations_warm`` (2) later: a warm-started step
  begins from the previous step's optima, a small move away, each already a
  member of its basin. A step after one that found no KKT point starts afresh,
  as a first step.
- rank scaling: q = 1.6, q0 = 0.4 in units of 1/P (they sum to 2/P, as (8.2)-(8.3)
  need for probabilities that sum to 1; another pair is rescaled to sum to 1,
  keeping the ratio q / q0);
- ``elite`` = 1: the best matured chromosome passes unchanged into the next
  population (0 is the thesis's plain replacement), so the answer never gets
  worse from one generation to the next;
- a raw chromosome that is an unchanged copy of a converged matured parent (not
  crossed, not mutated) is a KKT point already and is not matured again; the two
  identical offspring of an average crossover are matured once.
- search box, position level: the joint limits; unlimited revolute joints
  u0 +- pi (one turn around the warm start, periodic: matured angles are wrapped
  back into it, so the answer stays within half a turn of the previous step);
  unlimited prismatic joints u0 +- ``prismatic_halfwidth`` [m]. Velocity and
  acceleration levels: problem.lower/upper, their infinite entries replaced by
  u0 +- s, s = ``box_scale`` max(||u_mn||_inf, ||u0||_inf) + ``box_floor``, with
  u_mn = A^+ b the minimum-norm solution of the step's constraints (the scale of
  the trajectory's rates or accelerations) [rad/s, m/s or their derivatives].
- maturation tolerances: VIOL <= ``viol_tol`` times :meth:`constraint_scale`
  (the constraints' units: m at the position level); ||grad F_ALAG||_inf <=
  ``grad_tol`` on the objective scaled by 1 / max(1, |phi(u0)|); initial
  penalties ``penalty`` (in those scaled units per squared constraint unit); at most
  ``max_outer`` ALAG passes of at most ``max_inner`` LM iterations, and at most
  ``max_iterations`` LM iterations per chromosome in all: a raw chromosome that
  does not mature within that budget stays immature (ranked below every KKT
  point, by its violation), which bounds the cost of a generation.
- distinct optima: converged matured chromosomes further apart than
  ``optimum_tol`` (max norm, angles compared modulo 2 pi); all met during the
  step are kept in ``self.last_optima`` as (objective, u), best first, and the
  message lists them.

The acceleration-level power problem is a linear program: its optimum lies on
the bounds (7.119)-(7.120) (bang-bang), and at rest every feasible acceleration
is optimal (the power is zero), where the tie-break picks the matured point
closest to the warm start (zero accelerations at the first step).

``iterations`` of a step is the number of local-optimizer (LM) iterations summed
over all chromosomes matured in it; ``evaluations`` the objective evaluations,
counted by the step problem.
"""

from __future__ import annotations

import math

import numpy as np

from rrbench.errors import ConfigError
from rrbench.ga.alag import alag
from rrbench.ga.maturation import Maturation, NonlinearProgram
from rrbench.ga.msqp import msqp
from rrbench.ga.operators import (
    SearchBox,
    average_crossover,
    nonuniform_mutation,
    rank_probabilities,
    roulette_select,
)
from rrbench.lie import wrap_angle
from rrbench.manipulator import Manipulator
from rrbench.method import METHODS, Method, StepResult
from rrbench.params import (
    ITERATIONS,
    NON_NEGATIVE,
    POSITIVE,
    PROBABILITY,
    TOLERANCE,
    Interval,
    Options,
    Param,
)
from rrbench.problem import StepProblem

MATURERS = ("alag", "msqp")


@METHODS.register
class HybridGA(Method):
    """Hybrid genetic algorithm of the thesis: GA over matured chromosomes (ch. 8)."""

    name = "hybrid-ga"
    description = "thesis hybrid genetic algorithm: rank/roulette/average crossover + ALAG-LM"
    levels = ("position", "velocity", "acceleration")
    parameters = {
        "population": Param(20, Interval(int, 2, 10**5)),
        "generations": Param(8, Interval(int, 0, 10**5)),
        "population_warm": Param(6, Interval(int, 2, 10**5)),
        "generations_warm": Param(2, Interval(int, 0, 10**5)),
        "q": Param(1.6, Interval(float, 0.0, 1e3, closed="right")),
        "q0": Param(0.4, Interval(float, 0.0, 1e3)),
        "pc": Param(0.8, PROBABILITY),
        "pm": Param(0.001, PROBABILITY),
        "b": Param(3.0, Interval(float, 0.0, 1e3)),
        "elite": Param(1, Interval(int, 0, 10**5)),
        "maturer": Param("alag", Options(MATURERS)),
        "penalty": Param(1.0, NON_NEGATIVE),
        "viol_tol": Param(1e-10, TOLERANCE),
        "grad_tol": Param(1e-9, TOLERANCE),
        "max_outer": Param(30, ITERATIONS),
        "max_inner": Param(60, ITERATIONS),
        "max_iterations": Param(120, ITERATIONS),
        "optimum_tol": Param(1e-4, TOLERANCE),
        "tie_tol": Param(1e-9, TOLERANCE),
        "box_scale": Param(2.0, POSITIVE),
        "box_floor": Param(1.0, NON_NEGATIVE),
        "prismatic_halfwidth": Param(1.0, POSITIVE),
    }

    def __init__(self, **params: object) -> None:
        super().__init__(**params)
        p = self.params  # the framework checked each domain; q >= q0 relates two of them
        if not p["q"] >= p["q0"]:
            raise ConfigError(f"{self.name}[q]", "rank scaling needs q >= q0 >= 0 and q > 0")
        self.last_optima: list[tuple[float, np.ndarray]] = []
        self._carried: list[np.ndarray] = []

    def setup(self, model: Manipulator) -> None:
        """Untimed: the framework's seeded generator (``self.rng``), and no optima carried."""
        super().setup(model)
        self.last_optima = []
        self._carried = []

    # -- the step -------------------------------------------------------------------------
    def step(self, problem: StepProblem) -> StepResult:
        p = self.params
        rng = getattr(self, "rng", None)
        if rng is None:  # step() without setup(): still reproducible
            rng = self.rng = np.random.default_rng(0)
        box = self.search_box(problem)
        u0 = np.asarray(problem.u0, dtype=float)
        start_value = abs(float(problem.cost(u0)))
        scale = 1.0 / max(1.0, start_value) if np.isfinite(start_value) else 1.0
        program = _step_program(problem, scale)
        viol_tol = p["viol_tol"] * self.constraint_scale(problem)
        first = not self._carried
        size = p["population"] if first else p["population_warm"]
        generations = p["generations"] if first else p["generations_warm"]
        guesses = [box.wrap(u0)] + [box.wrap(u) for u in self._carried]
        guesses = _distinct(np.array(guesses), box, p["optimum_tol"])[: max(1, size)]
        fill = size - len(guesses)
        raw = np.concatenate([guesses, box.sample(rng, fill)]) if fill > 0 else guesses
        size = len(raw)

        met = _Optima(box, p["optimum_tol"])
        iterations = 0
        pop = self._mature(program, raw, box, viol_tol)
        iterations += int(pop.iterations.sum())
        met.add(pop)
        probabilities = rank_probabilities(size, p["q"] / size, p["q0"] / size)
        elite = min(p["elite"], size)
        for t in range(generations):
            order = _fitness_order(pop)
            ranked = _take(pop, order)
            parents = roulette_select(probabilities, size, rng)
            offspring, crossed = average_crossover(ranked.x[parents], p["pc"], rng)
            offspring, mutated = nonuniform_mutation(
                offspring, box, t, generations, rng, pm=p["pm"], b=p["b"]
            )
            changed = crossed | mutated.any(axis=-1) | ~ranked.converged[parents]
            carried = _take(ranked, parents)
            if elite:
                offspring[:elite] = ranked.x[:elite]
                changed[:elite] = False
                carried = _replace(carried, np.arange(elite), _take(ranked, np.arange(elite)))
            pop = carried
            if changed.any():
                todo = np.flatnonzero(changed)
                unique, inverse = _unique_rows(offspring[todo])
                fresh = self._mature(program, unique, box, viol_tol)
                iterations += int(fresh.iterations.sum())
                met.add(fresh)
                pop = _replace(pop, todo, _take(fresh, inverse))

        best = _answer(pop, u0, box, p["tie_tol"])
        answer = pop.x[best]
        if problem.level == "position":
            answer = box.wrap(answer)
        self.last_optima = [(v / scale, u) for v, u in met.sorted()]
        self._carried = [u for _, u in met.sorted()]
        converged = bool(pop.converged[best])
        values = ", ".join(f"{v:.6g}" for v, _ in self.last_optima[:6])
        more = "" if len(self.last_optima) <= 6 else ", ..."
        message = f"{len(self.last_optima)} optima [{values}{more}]; P={size}, T={generations}"
        if not converged:
            message = f"best not a KKT point (VIOL {pop.violation[best]:.3g}); " + message
        extra = {}
        if "diagnostics" in getattr(StepResult, "__dataclass_fields__", {}):
            extra["diagnostics"] = {
                "optima": [[v, u.tolist()] for v, u in self.last_optima],
                "population": size,
                "generations": generations,
            }
        return StepResult(
            solution=answer,
            converged=converged,
            iterations=iterations,
            evaluations=problem.evaluations,
            message=message,
            **extra,
        )

    # -- parts ----------------------------------------------------------------------------
    def search_box(self, problem: StepProblem) -> SearchBox:
        """The encoding box of the step; see the module docstring for each level."""
        u0 = np.asarray(problem.u0, dtype=float)
        lower, upper = np.array(problem.lower, float), np.array(problem.upper, float)
        periodic = np.zeros(problem.n, dtype=bool)
        if problem.level == "position":
            model = problem.model
            revolute = model.revolute
            unlimited = ~np.isfinite(lower) & ~np.isfinite(upper)
            periodic = revolute & unlimited
            half = np.where(periodic, math.pi, self.params["prismatic_halfwidth"])
        else:
            size = max(float(np.max(np.abs(_minimum_norm(problem)))), float(np.max(np.abs(u0))))
            s = self.params["box_scale"] * size + self.params["box_floor"]
            half = np.full(problem.n, s)
        centre = np.clip(u0, np.where(np.isfinite(lower), lower, -np.inf), upper)
        lo = np.where(np.isfinite(lower), lower, centre - half)
        hi = np.where(np.isfinite(upper), upper, centre + half)
        hi = np.where(periodic, lo + 2 * math.pi, np.maximum(hi, lo + 1e-12))
        return SearchBox(lo, hi, periodic)

    def constraint_scale(self, problem: StepProblem) -> float:
        """Magnitude of the terms of c(u), by which ``viol_tol`` is multiplied.

        1 at the position level (metres of task and loop error); at the linear levels
        max(1, ||b||_inf, max|A_ij| max(||u0||_inf, ||u_mn||_inf)), since A u - b is
        computed from terms that large (accelerations reach 1e4 on the bounds).
        """
        if not problem.linear:
            return 1.0
        size = max(float(np.max(np.abs(problem.u0))), float(np.max(np.abs(_minimum_norm(problem)))))
        a_max, b_max = float(np.max(np.abs(problem.A))), float(np.max(np.abs(problem.b)))
        return max(1.0, b_max, a_max * size)

    def _mature(
        self, program: NonlinearProgram, raw: np.ndarray, box: SearchBox, viol_tol: float
    ) -> Maturation:
        p = self.params
        if p["maturer"] == "msqp":
            out = msqp(program, raw, viol_tol=viol_tol)
        else:
            out = alag(
                program,
                raw,
                penalty=p["penalty"],
                viol_tol=viol_tol,
                grad_tol=p["grad_tol"],
                max_outer=p["max_outer"],
                max_inner=p["max_inner"],
                max_iterations=p["max_iterations"],
            )
        if box.periodic.any():
            out.x = box.wrap(out.x)
        return out


def _minimum_norm(problem: StepProblem) -> np.ndarray:
    """u_mn = A^+ b, the smallest joint motion that meets the step's linear constraints."""
    return np.linalg.lstsq(np.asarray(problem.A, float), np.asarray(problem.b, float), rcond=None)[
        0
    ]


def _step_program(problem: StepProblem, scale: float) -> NonlinearProgram:
    """The step problem for the maturers, objective multiplied by ``scale``."""
    return NonlinearProgram(
        objective=lambda u: scale * problem.cost(u),
        gradient=lambda u: scale * problem.cost_gradient(u),
        equality=problem.equality,
        equality_jacobian=problem.equality_jacobian,
        lower=problem.lower,
        upper=problem.upper,
        linear_equality=problem.linear,
    )


def _periodic_difference(a: np.ndarray, b: np.ndarray, box: SearchBox) -> np.ndarray:
    d = np.asarray(a, float) - np.asarray(b, float)
    d[..., box.periodic] = wrap_angle(d[..., box.periodic])
    return d


def _distinct(points: np.ndarray, box: SearchBox, tol: float) -> np.ndarray:
    """Points (in order) with the later near-duplicates (max norm <= tol) removed."""
    keep: list[int] = []
    for i in range(len(points)):
        if not keep:
            keep.append(i)
            continue
        d = np.max(np.abs(_periodic_difference(points[keep], points[i], box)), axis=-1)
        if np.all(d > tol):
            keep.append(i)
    return points[keep]


def _unique_rows(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exactly repeated rows once, and the index of each row among them."""
    unique, index, inverse = np.unique(x, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(index)  # keep first-occurrence order (reproducible, not sorted)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return unique[order], rank[np.ravel(inverse)]


def _take(m: Maturation, index: np.ndarray) -> Maturation:
    return Maturation(
        x=m.x[index].copy(),
        objective=m.objective[index].copy(),
        violation=m.violation[index].copy(),
        converged=m.converged[index].copy(),
        equality_multipliers=m.equality_multipliers[index].copy(),
        bound_multipliers=m.bound_multipliers[index].copy(),
        iterations=m.iterations[index].copy(),
    )


def _replace(m: Maturation, index: np.ndarray, new: Maturation) -> Maturation:
    out = _take(m, np.arange(len(m.x)))
    for name in (
        "x",
        "objective",
        "violation",
        "converged",
        "equality_multipliers",
        "bound_multipliers",
        "iterations",
    ):
        getattr(out, name)[index] = getattr(new, name)
    return out


def _fitness_order(m: Maturation) -> np.ndarray:
    """Best first: KKT points by objective, then the others by constraint violation."""
    key = np.where(m.converged, m.objective, m.violation)
    key = np.where(np.isfinite(key), key, np.inf)
    return np.lexsort((key, ~m.converged))


def _answer(m: Maturation, u0: np.ndarray, box: SearchBox, tie_tol: float) -> int:
    """Index of the best member; ties within tie_tol (relative) go to the closest to u0."""
    order = _fitness_order(m)
    best = order[0]
    if not m.converged[best]:
        return int(best)
    f = m.objective
    tied = m.converged & (f <= f[best] + tie_tol * max(1.0, abs(f[best])))
    candidates = np.flatnonzero(tied)
    dist = np.linalg.norm(_periodic_difference(m.x[candidates], u0, box), axis=-1)
    return int(candidates[np.argmin(dist)])


class _Optima:
    """Distinct KKT points met during a step: (scaled objective, u), deduplicated."""

    def __init__(self, box: SearchBox, tol: float) -> None:
        self.box, self.tol = box, tol
        self.values: list[float] = []
        self.points: list[np.ndarray] = []

    def add(self, m: Maturation) -> None:
        for i in np.flatnonzero(m.converged & np.isfinite(m.objective)):
            u = m.x[i]
            if self.points:
                d = _periodic_difference(np.array(self.points), u, self.box)
                close = np.max(np.abs(d), axis=-1) <= self.tol
                if close.any():
                    j = int(np.flatnonzero(close)[0])
                    if m.objective[i] < self.values[j]:
                        self.values[j], self.points[j] = float(m.objective[i]), u.copy()
                    continue
            self.values.append(float(m.objective[i]))
            self.points.append(u.copy())

    def sorted(self) -> list[tuple[float, np.ndarray]]:
        order = np.argsort(self.values, kind="stable")
        return [(self.values[i], self.points[i]) for i in order]
