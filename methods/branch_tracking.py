"""Branch tracking: follow every local optimum met along the path, keep the best.

At the position level the step problem (7.49)-(7.60),

    minimise phi(q)  s.t.  f(q) = x_d, g(q) = 0,  q_min <= q <= q_max,

has several local minima over a task point (one per basin of the objective on
the self-motion manifold). Along a path they move continuously, appear (a fold
opens a new basin) and disappear (a basin closes, or runs into a limit), and the
global optimum can jump from one to another: a warm-started local method then
stays on a branch that is no longer the best. This method keeps the set of
branches, as configurations with their last values, and at every step

1. moves each branch to the new task point: a predictor (minimum-norm
   Gauss-Newton onto the manifold over the new point, ``assemble``, with the
   joints that sit on a limit held there, so that a branch in a corner of the
   feasible set stays in it), then SLSQP from there (the ``slsqp`` plugin's
   step; ``ftol``, ``maxiter``, ``constraint_tol``). The branch of the last
   answer goes first; with ``lazy``, another branch whose value is so far above
   the best that it cannot have come down to it since it was last solved (see
   ``_stale``) is left as it is for this step. A branch whose solve fails,
   leaves the limits, or lands on another (max joint difference below
   ``merge_tol``, revolute joints compared modulo 2 pi) is dropped;
2. scans the model's chart of the self-motion manifold (``chart_names``,
   ``chart(target, coords)``, as ``reference-global`` does) on a coarse
   ``scan`` ^ r grid, masked by the joint limits, and takes its local minima
   (cells no larger than their 3^r neighbourhood). A grid minimum may be a new
   basin when no branch lies within KNOWN_CELLS cells of it (a branch's cell is
   the feasible grid configuration nearest to it in joint space); it is polished
   by SLSQP if its lower bound (the cell's value less twice the largest variation
   to its feasible neighbours, the bound of ``reference-global``) is below the
   best branch, i.e. it could hold the better optimum. A polish that ends on a
   tracked branch marks its cell as that branch's for CLAIM_STEPS steps;
3. re-seeds when the landscape changed under the answer: at the first step, and
   when the branch of the last answer was dropped (its basin closed or merged),
   the ``seeds`` best untracked minima of a finer ``seed_grid`` ^ r grid are
   polished and added;
4. returns the lowest of the branches solved at this step; the branch of the
   last answer keeps the lead on a tie (relative TIE), so the trajectory does not
   hop between equal optima. At most ``branches`` branches are kept, the lowest.

Cost per step: one SLSQP solve per branch that could matter, the coarse scan
(``scan`` ^ 2 chart points in one numpy batch), and polishing only where a basin
may have opened or the answer's basin closed; ``reference-global`` pays a 256^2
grid and up to eight polishes at every step. The method relies on the grids: a
basin that opens narrower than a ``scan`` cell (a sliver of the feasible set
between two limits, say) is seen only once it is wider. On a model without a
chart, steps 2 and 3 draw ``seeds`` random feasible starts instead (as
``slsqp-multistart`` does), at the first step and when the answer's branch is
dropped; no basin opening is then seen.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from bench.manipulator import Manipulator
from bench.method import METHODS, Method, StepResult
from bench.objectives import Objective
from bench.problem import StepProblem
from bench.trajectory import TaskTrajectory
from methods.slsqp import SLSQP
from methods.slsqp_multistart import inside_limits, random_feasible_starts, unwrap_revolute

#: Relative objective difference under which the previous step's branch keeps the lead.
TIE = 1e-9
#: A grid minimum within this many cells (per chart axis) of a branch's cell is that branch.
KNOWN_CELLS = 2
#: Safety factor on how fast a branch's value may approach the best one (see ``_stale``).
LAZY_SAFETY = 3.0
#: Steps over which the largest per-step change of a branch value is remembered.
RATE_STEPS = 5
#: A joint this close to a limit [m or rad] has that limit active.
LIMIT_SLACK = 1e-7
#: Steps for which a coarse-grid minimum whose polish ended on a tracked branch is not re-polished.
CLAIM_STEPS = 20


def _revolute_mask(model: Manipulator) -> np.ndarray:
    return np.array([j.kind == "revolute" for j in model.joints])


def joint_distance(model: Manipulator, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """max_i |a_i - b_i| over the joints, revolute differences wrapped into [-pi, pi) [m or rad].

    Broadcasts over leading axes. Every objective is 2 pi-periodic in an unlimited revolute
    joint and a limited one cannot wrap, so wrapping every revolute joint is safe.
    """
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    revolute = _revolute_mask(model)
    d = np.where(revolute, np.mod(d + np.pi, 2 * np.pi) - np.pi, d)
    return np.max(np.abs(d), axis=-1)


def on_limit(model: Manipulator, q: np.ndarray, tol: float = LIMIT_SLACK) -> bool:
    """True when some joint of ``q`` is within ``tol`` of one of its (finite) limits."""
    q = np.asarray(q, dtype=float)
    return bool(np.any((q - model.lower <= tol) | (model.upper - q <= tol)))


class ChartGrid:
    """A regular grid over a model's chart at one task point: phi per cell, +inf where masked."""

    def __init__(self, problem: StepProblem, points: int) -> None:
        model = problem.model
        axes, periodic = [], []
        for lo, hi in np.asarray(model.chart_bounds, dtype=float):
            wraps = math.isclose(hi - lo, 2 * math.pi, rel_tol=1e-12)
            axes.append(np.linspace(lo, hi, points, endpoint=not wraps))
            periodic.append(wraps)
        self.axes, self.periodic = axes, periodic
        self.shape = tuple(len(a) for a in axes)
        coords = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(axes))
        self.q = model.chart(problem.target, coords)
        feasible = inside_limits(model, self.q)
        values = np.full(len(coords), np.inf)
        if feasible.any():
            with np.errstate(all="ignore"):
                phi = np.asarray(problem.cost(self.q[feasible]), dtype=float)
            values[feasible] = np.where(np.isfinite(phi), phi, np.inf)
        self.values = values.reshape(self.shape)

    def minima(self) -> tuple[np.ndarray, np.ndarray]:
        """Local minima of the masked grid, best first: cell indices (c, r) and lower bounds (c,).

        Lower bound of a cell: phi_c - 2 max |phi_c - phi_j| over its feasible 3^r
        neighbours j, the first-order bound of ``reference-global``.
        """
        from scipy.ndimage import maximum_filter, minimum_filter

        values = self.values
        feasible = np.isfinite(values)
        modes = ["wrap" if w else "nearest" for w in self.periodic]
        local = feasible & (values <= minimum_filter(values, size=3, mode=modes))
        cells = np.argwhere(local)
        order = np.argsort(values[tuple(cells.T)], kind="stable")
        cells = cells[order]
        finite = np.where(feasible, values, -np.inf)
        highest = maximum_filter(finite, size=3, mode=modes)  # largest feasible neighbour
        at = tuple(cells.T)
        floors = values[at] - 2.0 * (highest[at] - values[at])
        return cells, floors

    def configuration(self, cell: np.ndarray) -> np.ndarray:
        return self.q[np.ravel_multi_index(tuple(cell), self.shape)]

    def cells_of(self, model: Manipulator, qs: list[np.ndarray]) -> list[np.ndarray]:
        """For each of ``qs``, the cell of the nearest feasible grid configuration (joint space)."""
        feasible = np.flatnonzero(np.isfinite(self.values.ravel()))
        if not qs or not feasible.size:
            return [np.zeros(len(self.shape), dtype=int) for _ in qs]
        d = joint_distance(model, self.q[feasible][None, :, :], np.asarray(qs)[:, None, :])
        nearest = feasible[np.argmin(d, axis=1)]
        return [np.array(np.unravel_index(int(i), self.shape)) for i in nearest]

    def near(self, cell: np.ndarray, others: list[np.ndarray]) -> bool:
        """True when ``cell`` is within KNOWN_CELLS of one of ``others`` on every axis."""
        shape = np.array(self.shape)
        for other in others:
            d = np.abs(np.asarray(cell) - other)
            d = np.where(self.periodic, np.minimum(d, shape - d), d)
            if np.all(d <= KNOWN_CELLS):
                return True
        return False


@dataclass
class Branch:
    """A tracked local optimum: its configuration and value when last solved, at ``step``."""

    q: np.ndarray
    value: float
    step: int


@METHODS.register
class BranchTracking(Method):
    """Warm-started SLSQP on every tracked local optimum, new basins found by a coarse scan."""

    name = "branch-tracking"
    description = (
        "tracks every local optimum met by warm-started SLSQP; coarse chart scan for new basins"
    )
    levels = ("position",)
    parameters = {
        "scan": 48,
        "seed_grid": 128,
        "seeds": 6,
        "branches": 6,
        "ftol": 1e-10,
        "maxiter": 200,
        "constraint_tol": 1e-9,
        "merge_tol": 1e-4,
        "lazy": True,
    }

    def setup(
        self,
        model: Manipulator,
        level: str,
        objective: Objective,
        trajectory: TaskTrajectory,
        rng: np.random.Generator,
    ) -> None:
        super().setup(model, level, objective, trajectory, rng)
        self._solver = SLSQP(
            ftol=float(self.params["ftol"]),
            maxiter=int(self.params["maxiter"]),
            constraint_tol=float(self.params["constraint_tol"]),
        )
        # the tracked branches, the last answer first
        self._branches: list[Branch] = []
        self._rates: list[float] = []  # largest change of a branch value per step, lately
        # coarse-grid minima whose polish ended on a tracked branch -> step it happened
        self._claimed: dict[tuple[int, ...], int] = {}

    # -- local solves ----------------------------------------------------------------
    def _solve(self, problem: StepProblem, start: np.ndarray) -> tuple[np.ndarray, float, int]:
        """SLSQP from ``start``: (q, phi or +inf if it failed, iterations)."""
        copy = replace(problem, u0=np.array(start, dtype=float))
        out = self._solver.step(copy)
        problem.evaluations += copy.evaluations
        problem.gradient_evaluations += copy.gradient_evaluations
        q = np.asarray(out.solution, dtype=float)
        value = math.inf
        if out.converged and np.all(np.isfinite(q)) and inside_limits(problem.model, q):
            value = float(copy.cost(q))
            problem.evaluations += 1
        return q, (value if math.isfinite(value) else math.inf), int(out.iterations)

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
        tol = float(self.params["merge_tol"])
        return all(joint_distance(model, q, other) > tol for other in kept)

    # -- the step --------------------------------------------------------------------
    def _stale(self, branch: Branch, best: float, k: int) -> bool:
        """Whether ``branch`` can be left unsolved at step ``k``: it cannot have become the best.

        Its value, last computed at step k_i, can have come down to the best value by at
        most LAZY_SAFETY x rate x (k - k_i + 1), rate the largest change of a branch's
        value per step seen in the last RATE_STEPS steps [objective units / step].
        """
        if not self.params["lazy"] or not self._rates:
            return False
        reach = LAZY_SAFETY * max(self._rates) * (k - branch.step + 1)
        return branch.value - best > reach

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
            q, value, its = self._solve(problem, self._predict(problem, branch.q))
            iterations += its
            solves += 1
            if math.isfinite(value) and self._is_new(model, q, [b.q for b in fresh]):
                fresh.append(Branch(unwrap_revolute(model, q, branch.q), value, k))
                rates.append(abs(value - branch.value) / max(1, k - branch.step))
            elif i == 0:
                lost = True  # the basin of the answer closed: the landscape changed
        tracked = len(fresh) + len(stale)
        self._rates = (self._rates + [max(rates, default=0.0)])[-RATE_STEPS:]

        opened = 0
        if model.chart_names:
            if lost:
                self._claimed = {}
            grids = [(int(self.params["scan"]), False)]
            if lost:
                grids.append((int(self.params["seed_grid"]), True))
            for points, reseed in grids:
                known = [b.q for b in fresh + stale]
                best = min((b.value for b in fresh), default=math.inf)
                for cell, start in self._scan(problem, known, best, points, reseed):
                    q, value, its = self._solve(problem, start)
                    iterations += its
                    solves += 1
                    if math.isfinite(value) and self._is_new(model, q, [b.q for b in fresh]):
                        fresh.append(Branch(q, value, k))
                        opened += 1
                    elif not reseed:
                        # that grid minimum is a known basin's: skip it for a while
                        self._claimed[tuple(cell)] = k
        elif lost:
            count = int(self.params["seeds"])
            for start in random_feasible_starts(model, problem.target, count, self.rng, problem.u0):
                q, value, its = self._solve(problem, start)
                iterations += its
                solves += 1
                if math.isfinite(value) and self._is_new(model, q, [b.q for b in fresh]):
                    fresh.append(Branch(q, value, k))
                    opened += 1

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
        others = [fresh[i] for i in order if i != best] + stale
        others.sort(key=lambda b: b.value)
        self._branches = [answer, *others][: max(1, int(self.params["branches"]))]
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
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        """Grid cells and their configurations to polish: untracked minima, maybe better basins.

        With ``reseed``, the ``seeds`` best untracked minima; otherwise those whose lower
        bound is under the best branch, less the cells claimed by a known basin within the
        last CLAIM_STEPS steps.
        """
        model = problem.model
        grid = ChartGrid(problem, points)
        cells, floors = grid.minima()
        known = grid.cells_of(model, kept)
        if not reseed:
            self._claimed = {
                c: k for c, k in self._claimed.items() if problem.step - k <= CLAIM_STEPS
            }
            known += [np.array(c) for c in self._claimed]
        picked: list[tuple[np.ndarray, np.ndarray]] = []
        limit = int(self.params["seeds"]) if reseed else len(cells)
        for cell, floor in zip(cells, floors, strict=True):
            if len(picked) >= limit:
                break
            if grid.near(cell, known):
                continue
            if reseed or floor < best:
                picked.append((cell, grid.configuration(cell)))
                known.append(cell)
        return picked
