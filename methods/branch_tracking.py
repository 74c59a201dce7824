"""Branch tracking: follow every local optimum met along the path, keep the best.

At the position level the step problem (7.49)-(7.60),

    minimise phi(q)  s.t.  f(q) = x_d, g(q) = 0,  q_min <= q <= q_max,

has several local minima over a task point (one per basin of the objective on
the self-motion manifold). Along a path they move continuously, appear (a fold
opens a new basin) and disappear (a basin closes, or runs into a limit), and the
global optimum can jump from one to another: a warm-started local method then
stays on a branch that is no longer the best. This method keeps the set of
branches, as configurations with their last values, and at every step

1. moves each branch to the new task point by a local solve from its previous
   configuration: Newton on the KKT system, the joints on a limit kept there
   while the constraints are restored (so a branch in a corner of the feasible
   set stays in it); where Newton does not certify a minimum, a predictor
   (minimum-norm Gauss-Newton onto the manifold over the new point,
   ``assemble``, limit joints held) and SLSQP from there (the ``slsqp``
   plugin's step; ``ftol``, ``maxiter``, ``constraint_tol``). The branch of the last
   answer goes first; with ``lazy`` (off by default), another branch whose value
   is so far above the best that it cannot have come down to it since it was last
   solved (see ``_stale``) is left as it is for this step: about a fifth faster on
   the basin-switch suite, but a rate seen in the past bounds the future only
   where the landscape changes smoothly (the force-norm criterion's does not).
   A branch whose solve fails, leaves the limits, or lands on another (max joint
   difference below ``merge_tol``, revolute joints compared modulo 2 pi) is
   dropped;
2. scans the model's chart of the self-motion manifold (``chart_names``,
   ``chart(target, coords)``, as ``reference-global`` does) on a coarse
   ``scan`` ^ r grid (see :class:`ChartGrid`) and takes its local minima
   (cells no larger than their 3^r neighbourhood). On the grid masked by the
   joint limits, a minimum may be a new basin when no branch lies within
   KNOWN_CELLS cells of it (a branch's cell is the feasible grid configuration
   nearest to it); it is polished (a local solve from it) if its lower bound
   (the cell's value less twice the largest variation to its feasible
   neighbours, the bound of ``reference-global``) is below the best branch, i.e.
   it could hold the better optimum. A polish that ends on a tracked branch marks
   its cell as that branch's for CLAIM_STEPS steps. Known or not, a minimum whose
   value is below the best branch is polished (that branch is beaten). A basin
   that opens as a sliver of the feasible set between two limits, too thin to
   hold a feasible cell, is seen on the same grid under an l1 penalty of the
   limit violation, M = ``penalty`` x max |d phi/dq| at the best branch (an exact
   penalty once M exceeds the bound multipliers): its minima outside the limits
   whose penalized value is below the best branch are polished as well;
3. re-seeds when the landscape changed under the answer: at the first step, and
   when the branch of the last answer was dropped (its basin closed or merged),
   the ``seeds`` best untracked minima of a finer ``seed_grid`` ^ r grid are
   polished and added;
4. returns the lowest of the branches solved at this step; the branch of the
   last answer keeps the lead on a tie (relative TIE), so the trajectory does not
   hop between equal optima. At most ``branches`` branches are kept, the lowest.

The local solves are Newton's method on the KKT system with an active set of
bounds (:func:`newton_kkt`), and SLSQP where Newton does not certify a local
minimum (``solver`` "slsqp": SLSQP only).

Cost per step: one local solve per branch that could matter, the coarse scan
(``scan`` ^ 2 chart points in one numpy batch), and polishing only where a basin
may have opened or the answer's basin closed; ``reference-global`` pays a 256^2
grid and up to eight polishes at every step. The method relies on the grids: a
basin that opens narrower than a ``scan`` cell, and is not a limit corner the
penalty shows, is seen only once it is wider. On a model without a
chart, steps 2 and 3 draw ``seeds`` random feasible starts instead (as
``slsqp-multistart`` does), at the first step and when the answer's branch is
dropped; no basin opening is then seen.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from rrbench.chart import ChartGrid
from rrbench.manipulator import Manipulator
from rrbench.method import METHODS, Method, StepResult
from rrbench.methods._position import (
    LIMIT_SLACK,
    inside_limits,
    joint_distance,
    newton_kkt,
    random_feasible_starts,
    unwrap_revolute,
)
from rrbench.methods.slsqp import SLSQP
from rrbench.params import ITERATIONS, TOLERANCE, Flag, Interval, Options, Param
from rrbench.problem import StepProblem

#: Relative objective difference under which the previous step's branch keeps the lead.
TIE = 1e-9
#: A grid minimum within this many cells (per chart axis) of a branch's cell is that branch.
KNOWN_CELLS = 2
#: Safety factor on how fast a branch's value may approach the best one (see ``_stale``).
LAZY_SAFETY = 3.0
#: Steps over which the largest per-step change of a branch value is remembered.
RATE_STEPS = 5
#: Steps for which a coarse-grid minimum whose polish ended on a tracked branch is not re-polished.
CLAIM_STEPS = 20


def on_limit(model: Manipulator, q: np.ndarray, tol: float = LIMIT_SLACK) -> bool:
    """True when some joint of ``q`` is within ``tol`` of one of its (finite) limits."""
    q = np.asarray(q, dtype=float)
    return bool(np.any((q - model.lower <= tol) | (model.upper - q <= tol)))


@dataclass
class Branch:
    """A tracked local optimum: its configuration and value when last solved, at ``step``."""

    q: np.ndarray
    value: float
    step: int
    rate: float = 0.0  # |change of value| per step at its last solve


@METHODS.register
class BranchTracking(Method):
    """Warm-started SLSQP on every tracked local optimum, new basins found by a coarse scan."""

    name = "branch-tracking"
    description = (
        "tracks every local optimum met by warm-started SLSQP; coarse chart scan for new basins"
    )
    levels = ("position",)
    SOLVERS = ("newton", "slsqp")
    parameters = {
        # chart grids: points per axis of the coarse scan and of the re-seeding grid
        "scan": Param(48, Interval(int, 3, 4096)),
        "seed_grid": Param(128, Interval(int, 3, 4096)),
        "seeds": Param(6, Interval(int, 1, 10**4)),
        "branches": Param(6, Interval(int, 1, 10**4)),
        # the local solves (the slsqp plugin's parameters)
        "ftol": Param(1e-10, TOLERANCE),
        "maxiter": Param(200, ITERATIONS),
        "constraint_tol": Param(1e-9, TOLERANCE),
        # max joint difference [m or rad] under which two branches are one
        "merge_tol": Param(1e-4, Interval(float, 0.0, math.pi, closed="right")),
        "lazy": Param(False, Flag()),
        "solver": Param("newton", Options(SOLVERS)),
        # the limit penalty's factor on max |d phi/dq| at the best branch
        "penalty": Param(2.0, Interval(float, 0.0, 1e6)),
    }

    def setup(self, model: Manipulator) -> None:
        super().setup(model)
        self._solver = SLSQP(
            ftol=self.params["ftol"],
            maxiter=self.params["maxiter"],
            constraint_tol=self.params["constraint_tol"],
        )
        # the tracked branches, the last answer first
        self._branches: list[Branch] = []
        self._rates: list[float] = []  # largest change of a branch value per step, lately
        # coarse-grid minima whose polish ended on a tracked branch -> step it happened
        self._claimed: dict[tuple[int, ...], int] = {}

    # -- local solves ----------------------------------------------------------------
    def _solve(
        self, problem: StepProblem, start: np.ndarray, predict: bool = False
    ) -> tuple[np.ndarray, float, int]:
        """A local solve from ``start``: (q, phi or +inf if it failed, iterations).

        With ``solver`` "newton", :func:`newton_kkt` first, and SLSQP from the same start
        (after the predictor, with ``predict``) only if Newton does not certify a minimum.
        """
        iterations = 0
        if self.params["solver"] == "newton":
            out = newton_kkt(problem, start)
            iterations += out.iterations
            if out.converged and inside_limits(problem.model, out.q):
                value = float(problem.cost(out.q))
                if math.isfinite(value):
                    return out.q, value, iterations
        if predict:
            start = self._predict(problem, start)
        copy = replace(problem, u0=np.array(start, dtype=float))
        out = self._solver.step(copy)
        problem.evaluations += copy.evaluations
        problem.gradient_evaluations += copy.gradient_evaluations
        q = np.asarray(out.solution, dtype=float)
        value = math.inf
        if out.converged and np.all(np.isfinite(q)) and inside_limits(problem.model, q):
            value = float(copy.cost(q))
            problem.evaluations += 1
        value = value if math.isfinite(value) else math.inf
        return q, value, iterations + int(out.iterations)

    def _predict(self, problem: StepProblem, q: np.ndarray) -> np.ndarray:
        """Warm start for a branch at the new task point: ``q`` moved onto its manifold.

        Minimum-norm Gauss-Newton (``assemble``) with the joints on a limit held there, so
        a branch in a corner of the feasible set starts in the same corner; falls back to
        moving every joint, then to ``q`` itself.
        """
        model = problem.model
        q = np.asarray(q, dtype=float)
        lower, upper = model.lower, model.upper
        pinned = (q - lower <= LIMIT_SLACK) | (upper - q <= LIMIT_SLACK)
        free = np.flatnonzero(~pinned)
        tries = [free] if pinned.any() and len(free) >= model.task_dim + model.n_loops else []
        for cols in [*tries, None]:
            out = model.assemble(q, target=problem.target, tol=1e-10, max_iter=12, free=cols)
            if out.converged and np.all(np.isfinite(out.q)):
                return np.clip(out.q, lower, upper)
        return q

    def _is_new(self, model: Manipulator, q: np.ndarray, kept: list[np.ndarray]) -> bool:
        tol = self.params["merge_tol"]
        return all(joint_distance(model, q, other) > tol for other in kept)

    def _open(
        self, problem: StepProblem, start: np.ndarray, fresh: list[Branch]
    ) -> tuple[bool, int]:
        """Solve from ``start``: a finite optimum distinct from every branch of ``fresh`` opens
        a branch (appended to ``fresh``). Returns (whether it opened one, the solver's
        iterations)."""
        q, value, its = self._solve(problem, start)
        new = math.isfinite(value) and self._is_new(problem.model, q, [b.q for b in fresh])
        if new:
            fresh.append(Branch(q, value, problem.step))
        return new, its

    # -- the step --------------------------------------------------------------------
    def _stale(self, branch: Branch, best: float, k: int) -> bool:
        """Whether ``branch`` can be left unsolved at step ``k``: it cannot have become the best.

        Its value, last computed at step k_i, can have come down to the best value by at
        most LAZY_SAFETY x (r_i + r) x (k - k_i + 1), with r_i its own change per step when
        last solved and r the largest change of a branch value per step seen in the last
        RATE_STEPS steps [objective units / step].
        """
        if not self.params["lazy"] or not self._rates:
            return False
        reach = LAZY_SAFETY * (branch.rate + max(self._rates)) * (k - branch.step + 1)
        return branch.value - best > reach

    def _penalty(self, problem: StepProblem, fresh: list[Branch]) -> float:
        """M of the scan's l1 penalty: ``penalty`` x max |d phi/dq| at the best branch.

        The bound multipliers of an optimum are of the size of the objective's gradient;
        ``penalty`` 0 (or no branch yet) masks the infeasible cells instead (M = inf).
        """
        factor = self.params["penalty"]
        if factor <= 0 or not fresh:
            return math.inf
        best = min(fresh, key=lambda b: b.value)
        slope = float(np.max(np.abs(problem.cost_gradient(best.q))))
        return factor * slope if math.isfinite(slope) and slope > 0 else math.inf

    def step(self, problem: StepProblem) -> StepResult:
        model = problem.model
        k = problem.step
        iterations, solves = 0, 0
        fresh: list[Branch] = []  # solved at this step, distinct
        stale: list[Branch] = []  # left where they were: too far above the best to matter yet
        rates: list[float] = []
        lost = not self._branches  # the first step: nothing tracked yet
        # the lead (the last answer) first: it sets the best value the others are held against
        for i, branch in enumerate(self._branches):
            best = min((b.value for b in fresh), default=math.inf)
            if i > 0 and self._stale(branch, best, k):
                stale.append(branch)
                continue
            q, value, its = self._solve(problem, branch.q, predict=True)
            iterations += its
            solves += 1
            if math.isfinite(value) and self._is_new(model, q, [b.q for b in fresh]):
                rate = abs(value - branch.value) / max(1, k - branch.step)
                fresh.append(Branch(unwrap_revolute(model, q, branch.q), value, k, rate))
                rates.append(rate)
            elif i == 0:
                lost = True  # the basin of the answer closed: the landscape changed
        tracked = len(fresh) + len(stale)
        self._rates = (self._rates + [max(rates, default=0.0)])[-RATE_STEPS:]

        opened = 0
        if model.chart_names:
            if lost:
                self._claimed = {}
            grids = [(self.params["scan"], False)]
            if lost:
                grids.append((self.params["seed_grid"], True))
            for points, reseed in grids:
                known = [b.q for b in fresh + stale]
                best = min((b.value for b in fresh), default=math.inf)
                penalty = self._penalty(problem, fresh)
                for cell, start in self._scan(problem, known, best, points, reseed, penalty):
                    new, its = self._open(problem, start, fresh)
                    iterations, solves, opened = iterations + its, solves + 1, opened + new
                    if not new and not reseed:
                        # that grid minimum is a known basin's: skip it for a while
                        self._claimed[tuple(cell)] = k
        elif lost:
            count = self.params["seeds"]
            for start in random_feasible_starts(model, problem.target, count, self.rng, problem.u0):
                new, its = self._open(problem, start, fresh)
                iterations, solves, opened = iterations + its, solves + 1, opened + new

        if not fresh:
            self._branches = []
            return StepResult(
                problem.u0,
                converged=False,
                iterations=iterations,
                message=f"no branch: every local solve failed ({solves} solves)",
            )
        order = sorted(range(len(fresh)), key=lambda i: fresh[i].value)
        best = order[0]
        lead_kept = not lost and self._branches and fresh[0].step == k and tracked
        if lead_kept and fresh[0].value <= fresh[best].value + TIE * max(
            1.0, abs(fresh[best].value)
        ):
            best = 0  # a tie goes to the last answer's branch: no hopping between equal optima
        answer = fresh[best]
        # the solved branches first, lowest first: a stale value is out of date
        others = [fresh[i] for i in order if i != best] + sorted(stale, key=lambda b: b.value)
        self._branches = [answer, *others][: self.params["branches"]]
        message = (
            f"best of {len(fresh)} branches solved ({tracked} tracked, {len(stale)} left, "
            f"{opened} new{', re-seeded' if lost else ''}; {solves} solves); "
            f"phi {answer.value:.10g}"
        )
        return StepResult(
            unwrap_revolute(model, answer.q, problem.u0),
            converged=True,
            iterations=iterations,
            message=message,
            diagnostics={"branches": len(self._branches), "solves": solves},
        )

    def _scan(
        self,
        problem: StepProblem,
        kept: list[np.ndarray],
        best: float,
        points: int,
        reseed: bool,
        penalty: float = math.inf,
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        """Grid cells and their configurations to polish: untracked minima, maybe better basins.

        With ``reseed``, the ``seeds`` best untracked minima of ``values``; otherwise those
        whose lower bound is under the best branch, less the cells claimed by a known basin
        within the last CLAIM_STEPS steps; known or not, a minimum whose value is below the
        best branch (which is then not the global optimum); and the minima of ``search``
        outside the limits whose penalized value is below the best branch (with an exact
        penalty, a feasible basin below it lies nearby: a sliver the grid does not see).
        """
        model = problem.model
        grid = ChartGrid(problem, points, penalty)
        cells, floors = grid.minima()
        known = grid.cells_of(model, kept)
        if not reseed:
            self._claimed = {
                c: k for c, k in self._claimed.items() if problem.step - k <= CLAIM_STEPS
            }
            known += [np.array(c) for c in self._claimed]
        below = best - TIE * max(1.0, abs(best))
        picked: list[tuple[np.ndarray, np.ndarray]] = []
        limit = self.params["seeds"] if reseed else len(cells)
        for cell, floor in zip(cells, floors, strict=True):
            if len(picked) >= limit:
                break
            beaten = grid.values[tuple(cell)] < below
            if grid.near(cell, known, KNOWN_CELLS) and not beaten:
                continue
            if reseed or floor < best:
                picked.append((cell, grid.configuration(cell)))
                known.append(cell)
        if not reseed and grid.search is not grid.values:
            cells, _ = grid.minima(penalized=True)
            for cell in cells:
                at = tuple(cell)
                if grid.search[at] >= below:
                    break
                if np.isinf(grid.values[at]):  # a minimum of the penalty outside the limits
                    picked.append((cell, grid.configuration(cell)))
        return picked
