"""Certified position-level reference: branch and bound over the chart with interval bounds.

For a model with a symbolic chart of its self-motion manifold (``chart_expressions``,
e.g. ``thesis-planar-4dof``'s (theta, phi) on a 2-torus) and an objective with a closed
form (``Objective.expression``: ``potential``, ``joint-limit``), the step problem

    minimise F(c) = phi(chart(x_d, c))  s.t.  q_min <= q(c) <= q_max (7.55)-(7.60),
    the step's own box (drive limits: :func:`rrbench.problem.build_step`) included,

over the chart coordinates c is solved with a proven lower bound. For every box B of
chart coordinates (centre c0, half widths h) two compiled interval functions
(rrbench.chart.Enclosure, rrbench.interval) enclose, over B, F, its gradient dF/dc,
every limited joint coordinate q_j(c) and its gradient, and, at the point c0 (without
derivatives, the cheaper function), F and q_j. Every enclosure holds by the mean-value
theorem and outward rounding: for c in B, F(c) = F(c0) + dF/dc(xi) (c - c0) with xi in
B, so dF/dc(xi) lies in the enclosure dF/dc(B), and every operation's result is widened
past its rounding error. From these

- q_j(B) is enclosed by the intersection of its natural extension and its mean-value form
  q_j(c0) + dq_j/dc(B) [-h, h] (its ends rounded outward); a box where some q_j is
  certainly outside [lower_j - ``limit_tol``, upper_j + ``limit_tol``] holds no feasible
  point (pruned); a NaN end (inf - inf) leaves the other form's;
- F over B is bounded below by the larger of its natural extension and its mean-value
  form F(c0) - sum_i h_i max |dF/dc_i(B)| (rrbench.interval.lower_of_linear, rounded
  down), the latter second order in h near a stationary point; near an optimum ON limits
  (a vertex of the feasible set, where dF/dc does not vanish) by the same form of the
  Lagrangian
  L(c) = F(c) - sum_j mu_j (q_j(c) - lower_j) - sum_j nu_j (upper_j - q_j(c)), mu, nu >= 0
  the multipliers of the incumbent's active limits (least squares, clipped at 0), which is
  <= F at every feasible point (weak duality: each term subtracted is >= 0 there, for any
  mu, nu >= 0, so no property of the multipliers is needed for the bound to hold) and
  stationary at the incumbent, where it makes the bound tight;
- a box within the limits throughout (every q_j(B) inside them) on which F is strictly
  monotone along an axis (dF/dc_i(B) excludes 0), the face it descends to inside the
  window, holds no global minimiser but on that face, where a box beyond it that crosses
  a limit holds it too (:meth:`ReferenceCertified._monotone`): it is dropped with no
  floor (a long shallow valley, as joint-limit's along trajectory 1, needs no fine boxes
  along its floor);
- the centre of a box whose q_j lie within the limits is feasible: its enclosed F is an
  upper bound; local solves (Newton on the KKT system, ``branch-tracking``'s) from the
  last step's answer and the most promising boxes' centres make it tight.

Boxes whose lower bound is above the incumbent less the tolerance are dropped, the others
split k ways per axis (k^r about ``batch`` / boxes kept, 2 <= k <= 64: few boxes left are
cut finely, so that a round costs one numpy batch), from ``grid`` ^ r boxes over
``chart_bounds`` (along a trajectory, with the boxes near the incumbent polished from the
last step's answer split NEST_SPLIT ways per axis, NEST_LEVELS deep: a mesh graded
towards the optimum, so that a step takes about two rounds), until the
certified relative gap

    (F_upper - F_lower) / max(1, |F_upper|)  <=  ``gap``

or ``max_rounds`` refinements have run (the gap reached is reported either way). F_lower is
a lower bound of the problem with the limits widened by ``limit_tol``; F_upper is the value
of a point that satisfies them so widened. A feasible sliver narrower than any grid cell
is never lost: a box is dropped only when it provably holds nothing feasible or nothing
better. The answer, its lower bound and the gap are the step's ``diagnostics``
(``lower_bound``, ``certified_gap``) and are kept per step by the framework's grading.

What is proven: the bound holds for F as the sympy expressions define it, evaluated in
interval arithmetic that rounds outward (rrbench.interval); the model's numpy functions,
which grade the methods, agree with those expressions to rounding (about 1e-15
relative), which the kit's ``chart enclosures`` check samples. The incumbent is a chart
point, on the manifold by construction, within the limits widened by ``limit_tol``.

Where the model has no symbolic chart, or the objective no closed form, there is no
certificate: ``certifies`` says no, and grading uses the best-known reference instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from rrbench.chart import Enclosure, enclosure_of, has_certificate, periodic_axes
from rrbench.interval import lower_of_linear
from rrbench.manipulator import Manipulator
from rrbench.method import METHODS, Method, StepResult
from rrbench.methods._position import newton_kkt, unwrap_revolute
from rrbench.objectives import OBJECTIVES
from rrbench.params import TOLERANCE, Interval, Param
from rrbench.problem import StepProblem

#: Local solves per step at most (from the warm start and promising box centres).
MAX_POLISH = 6
#: Depth and split of the finer boxes around the polished incumbent (see ``_nest``).
NEST_LEVELS, NEST_SPLIT = 5, 4
#: Limits within this of the incumbent's joint [m or rad] count as active for the multipliers.
ACTIVE_TOL = 1e-7


@dataclass(frozen=True)
class Certificate:
    """One step's branch and bound: the incumbent's chart point and value, the lower bound."""

    coords: np.ndarray
    upper: float
    lower: float
    gap: float
    rounds: int
    boxes: int
    polished: int


@METHODS.register
class ReferenceCertified(Method):
    """Branch and bound over the chart with interval bounds: an optimum with a lower bound."""

    name = "reference-certified"
    description = "certified position-level reference: chart branch and bound, interval bounds"
    levels = ("position",)
    references = {"position": ("potential", "joint-limit")}
    parameters = {
        "gap": Param(5e-9, TOLERANCE),
        "grid": Param(16, Interval(int, 1, 4096)),
        "batch": Param(768, Interval(int, 4, 10**6)),
        "max_rounds": Param(60, Interval(int, 1, 10**4)),
        "max_boxes": Param(200000, Interval(int, 1, 10**8)),
        "limit_tol": Param(1e-9, TOLERANCE),
    }

    last_certificate: Certificate | None = None

    @classmethod
    def certifies(cls, model: Manipulator, objective: str | None = None) -> bool:
        """Certified where the model gives a symbolic chart and the objective a closed form
        (``objective`` None: for its default parameters, any of ``references``)."""
        names = cls.references["position"] if objective is None else (objective,)
        return any(has_certificate(model, OBJECTIVES.create(name)) for name in names)

    def setup(self, model: Manipulator) -> None:
        super().setup(model)
        self._previous: np.ndarray | None = None  # the last step's chart point

    def step(self, problem: StepProblem) -> StepResult:
        model = problem.model
        if not has_certificate(model, problem.objective):
            return StepResult(
                problem.u0,
                converged=False,
                message=f"no certificate for {problem.objective.identity} on {model.identity}",
            )
        cert = self.certify(problem)
        self.last_certificate = cert
        if not math.isfinite(cert.upper):
            return StepResult(
                problem.u0,
                converged=False,
                message=f"no feasible point found; lower bound {cert.lower:.10g}",
                diagnostics={"lower_bound": cert.lower, "certified_gap": math.inf},
            )
        self._previous = cert.coords
        q = model.chart(problem.target, cert.coords)
        return StepResult(
            unwrap_revolute(model, q, problem.u0),
            converged=cert.gap <= self.params["gap"],
            iterations=cert.rounds,
            evaluations=cert.boxes,
            message=(
                f"branch and bound over ({', '.join(model.chart_names)}): {cert.boxes} boxes "
                f"in {cert.rounds} rounds, {cert.polished} local solves; optimum "
                f"{cert.upper:.12g}, lower bound {cert.lower:.12g}, certified gap {cert.gap:.3g}"
            ),
            diagnostics={"lower_bound": cert.lower, "certified_gap": cert.gap},
        )

    # -- the branch and bound ------------------------------------------------------
    def certify(self, problem: StepProblem) -> Certificate:
        """Branch and bound at ``problem``'s task point; see the module docstring.

        One enclosure call per round evaluates, in one batch, the round's boxes, their
        centres and the candidate points of the last local solves (as point boxes).
        """
        model = problem.model
        enc = enclosure_of(model, problem.objective)
        target = np.asarray(problem.target, dtype=float)
        tol_lim = self.params["limit_tol"]
        low = np.asarray(problem.lower, dtype=float)[enc.limited] - tol_lim
        high = np.asarray(problem.upper, dtype=float)[enc.limited] + tol_lim
        periodic = np.array(periodic_axes(model))
        bounds = self._window(model, enc, problem, periodic)
        r = len(bounds)
        want = self.params["gap"]
        batch = self.params["batch"]

        best: dict[str, Any] = {"c": None, "f": math.inf, "polished": 0}
        mu = np.zeros(len(enc.limited))

        def polish(coords: np.ndarray) -> np.ndarray | None:
            """A local solve from the chart point ``coords``: its end point's chart point."""
            if best["polished"] >= MAX_POLISH:
                return None
            best["polished"] += 1
            start = model.chart(target, coords)
            out = newton_kkt(replace(problem, u0=start), start)
            if not np.all(np.isfinite(out.q)):
                return None
            return self._wrap(model.chart_coordinates(out.q)[None, :], bounds, periodic)[0]

        # candidates: the last step's answer and the framework's warm start, polished
        pending = [model.chart_coordinates(np.asarray(problem.u0, dtype=float))]
        if self._previous is not None:
            pending.insert(0, self._previous)
        pending = list(self._wrap(np.array(pending), bounds, periodic))
        solved = polish(pending[0])
        if solved is not None:
            pending.append(solved)

        n0 = self.params["grid"]
        edges = [np.linspace(lo, hi, n0 + 1) for lo, hi in bounds]
        box_lo = np.stack(np.meshgrid(*[e[:-1] for e in edges], indexing="ij"), -1).reshape(-1, r)
        box_hi = np.stack(np.meshgrid(*[e[1:] for e in edges], indexing="ij"), -1).reshape(-1, r)
        # along a trajectory the optimum moves little: the boxes around the last answer
        # start finer (nested NEST_LEVELS deep, NEST_SPLIT ways), so that few rounds refine
        if self._previous is not None:
            period = np.where(periodic, bounds[:, 1] - bounds[:, 0], 0.0)
            box_lo, box_hi = self._nest(box_lo, box_hi, pending[-1], period)
        lower, boxes, rounds = -math.inf, 0, 0
        floor = math.inf  # the lowest bound of a box dropped for its bound
        while rounds < self.params["max_rounds"]:
            rounds += 1
            boxes += len(box_lo)
            b = len(box_lo)
            centre = 0.5 * (box_lo + box_hi)
            half = np.maximum(centre - box_lo, box_hi - centre)
            extra = np.array(pending).reshape(-1, r)
            pending = []
            # the boxes and the candidates (as point boxes) with derivatives; the centres
            # without (the mean-value forms need F and q at the centre only), and only of
            # the boxes whose natural joint enclosure meets the limits
            out = enc(target, np.concatenate([box_lo, extra]), np.concatenate([box_hi, extra]))
            cen = self._centres(enc, target, centre, out["q"][:, :b], low, high)
            points = np.concatenate([centre, extra])
            f_p = np.concatenate([cen["f"], out["f"][:, b:]], axis=1)
            q_p = np.concatenate([cen["q"], out["q"][:, b:]], axis=1)
            # every point (centres, candidates) that satisfies the limits: upper bounds
            p_ok = np.all((q_p[0] >= low) & (q_p[1] <= high), axis=-1)
            p_val = np.where(p_ok & np.isfinite(f_p[1]), f_p[1], np.inf)
            improved = False
            if p_val.size and p_val.min() < best["f"]:
                i = int(np.argmin(p_val))
                best["c"], best["f"] = points[i].copy(), float(p_val[i])
                improved = True
                # the multipliers of the incumbent's active limits (see _multipliers)
                at = out if i >= b else enc(target, points[i : i + 1], points[i : i + 1])
                row = i if i >= b else 0
                mu = self._multipliers(q_p[1, i], at["df"][1, row], at["dq"][1, row], low, high)
            if improved and i < b:  # a box centre beat the incumbent: polish it
                solved = polish(points[i])
                if solved is not None:
                    pending.append(solved)
            # joints over each box: natural extension and mean-value form, intersected
            q_c, dq_box = cen["q"], out["dq"][:, :b]
            wide = np.broadcast_to(half[:, None, :], dq_box.shape[1:])
            with np.errstate(invalid="ignore"):
                # fmax / fmin: a NaN mean-value end (inf - inf) leaves the natural one
                q_lo = np.fmax(out["q"][0, :b], lower_of_linear(q_c[0], dq_box, wide))
                q_hi = np.fmin(out["q"][1, :b], -lower_of_linear(-q_c[1], dq_box, wide))
            possible = np.all((q_hi >= low) & (q_lo <= high), axis=-1)
            # lower bounds of F over each box
            df_box, f_c = out["df"][:, :b], cen["f"]
            with np.errstate(invalid="ignore"):
                bound = np.fmax(out["f"][0, :b], lower_of_linear(f_c[0], df_box, half))
                if np.any(mu != 0):
                    lag = self._lagrangian(f_c, df_box, q_c, dq_box, mu, low, high)
                    bound = np.fmax(bound, lower_of_linear(lag[0][0], lag[1], half))
            bound = np.where(np.isnan(bound), -np.inf, bound)
            best_f = best["f"]
            tol = want * max(1.0, abs(best_f)) if math.isfinite(best_f) else 0.0
            low_enough = bound < best_f - tol
            dropped = possible & ~low_enough  # for its bound: the floor holds it
            keep = possible & low_enough
            # and those that go for monotony (see _monotone): no floor needed
            keep &= ~self._monotone(box_lo, box_hi, bounds, q_lo, q_hi, low, high, df_box)
            if dropped.any():
                floor = min(floor, float(np.min(bound[dropped])))
            lower = min(best_f, floor, float(np.min(bound[keep])) if keep.any() else math.inf)
            if not keep.any() and not pending:
                break
            if math.isfinite(best_f) and (best_f - lower) / max(1.0, abs(best_f)) <= want:
                if not pending:
                    break
            kept = int(keep.sum())
            if kept:
                # the box of the lowest bound, when its centre is not feasible: a sliver's
                # optimum on limits may lie there; a local solve from it
                j = int(np.argmin(np.where(keep, bound, np.inf)))
                if not p_ok[j] and best["polished"] < MAX_POLISH and rounds % 2 == 0:
                    solved = polish(centre[j])
                    if solved is not None:
                        pending.append(solved)
                split = int(np.clip(int((batch / kept) ** (1.0 / r)), 2, 64))
                if kept * split**r > self.params["max_boxes"]:
                    break
                box_lo, box_hi = self._split(box_lo[keep], box_hi[keep], split)
            else:
                box_lo, box_hi = box_lo[:0], box_hi[:0]
        best_f = best["f"]
        gap = (best_f - lower) / max(1.0, abs(best_f)) if math.isfinite(best_f) else math.inf
        coords = best["c"] if best["c"] is not None else np.full(r, np.nan)
        return Certificate(coords, best_f, lower, max(gap, 0.0), rounds, boxes, best["polished"])

    @staticmethod
    def _window(
        model: Manipulator, enc: Enclosure, problem: StepProblem, periodic: np.ndarray
    ) -> np.ndarray:
        """The chart box to search: ``chart_bounds``, but a periodic axis that is itself an
        unlimited revolute joint bounded in this step (drive limits: q_{k-1} +- v dt) is
        searched over the 2 pi window centred on that box, so the box needs no wrapping."""
        bounds = np.array(model.chart_bounds, dtype=float)
        for i, j in enumerate(enc.axis_joint):
            if j < 0 or not periodic[i] or np.isfinite([model.lower[j], model.upper[j]]).any():
                continue
            lo, hi = float(problem.lower[j]), float(problem.upper[j])
            if math.isfinite(lo) and math.isfinite(hi):
                mid = 0.5 * (lo + hi)
                bounds[i] = mid - math.pi, mid + math.pi
        return bounds

    @classmethod
    def _nest(
        cls, box_lo: np.ndarray, box_hi: np.ndarray, at: np.ndarray, period: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The partition with the boxes near ``at`` (within their own width of it, on
        every axis; across the window's edge on a periodic axis, ``period`` [rad] there,
        0 elsewhere) split NEST_SPLIT ways per axis, the finer boxes near it split again,
        NEST_LEVELS times: a mesh graded towards ``at``, still a cover of the chart box."""
        images = at + np.array([-1.0, 0.0, 1.0])[:, None] * period  # (3, r)
        # a box left whole at one level is as far from ``at`` at the next: only the
        # boxes just cut are looked at again
        settled_lo, settled_hi = [], []
        for _ in range(NEST_LEVELS):
            width = box_hi - box_lo
            close = (box_lo - width <= images[:, None, :]) & (images[:, None, :] <= box_hi + width)
            near = np.all(np.any(close, axis=0), axis=-1)
            settled_lo.append(box_lo[~near])
            settled_hi.append(box_hi[~near])
            box_lo, box_hi = cls._split(box_lo[near], box_hi[near], NEST_SPLIT)
            if not len(box_lo):
                break
        return np.concatenate([*settled_lo, box_lo]), np.concatenate([*settled_hi, box_hi])

    @staticmethod
    def _centres(
        enc: Enclosure,
        target: np.ndarray,
        centre: np.ndarray,
        q_box: np.ndarray,
        low: np.ndarray,
        high: np.ndarray,
    ) -> dict[str, np.ndarray]:
        """F and q_J at the centres (``Enclosure.at``) of the boxes whose natural joint
        enclosure ``q_box`` (2, b, l) meets the limits; the whole line at the others
        (certainly infeasible boxes, pruned whatever their centre holds)."""
        meets = np.flatnonzero(np.all((q_box[1] >= low) & (q_box[0] <= high), axis=-1))
        b, nl = len(centre), q_box.shape[-1]
        f = np.empty((2, b))
        f[0], f[1] = -np.inf, np.inf
        q = np.empty((2, b, nl))
        q[0], q[1] = -np.inf, np.inf
        if meets.size:
            part = enc.at(target, centre[meets])
            f[:, meets], q[:, meets] = part["f"], part["q"]
        return {"f": f, "q": q}

    @staticmethod
    def _monotone(
        box_lo: np.ndarray,
        box_hi: np.ndarray,
        window: np.ndarray,
        q_lo: np.ndarray,
        q_hi: np.ndarray,
        low: np.ndarray,
        high: np.ndarray,
        df: np.ndarray,
    ) -> np.ndarray:
        """The boxes that hold no minimiser off their descent face: within the limits
        throughout (q_J(B) inside [low, high]) and F strictly monotone along some axis
        (dF/dc_i(B) > 0 or < 0), the face it descends to not on the window's edge.

        Why they may go: were a global minimiser x* in such a box, moving along -sign
        (dF/dc_i) would lower F; inside the box every point is feasible, so x* lies on
        that face, and just beyond it (inside the window) the points are infeasible, or
        they would be lower still. So x* is also in a box beyond the face that is not
        within the limits throughout: never dropped this way, it is kept or dropped with
        a bound <= F(x*), and the lower bound stands.
        """
        within = np.all((q_lo >= low) & (q_hi <= high), axis=-1)
        rising = (df[0] > 0) & (box_lo > window[:, 0])  # descends to its low face
        falling = (df[1] < 0) & (box_hi < window[:, 1])  # to its high face
        return within & np.any(rising | falling, axis=-1)

    @staticmethod
    def _wrap(coords: np.ndarray, bounds: np.ndarray, periodic: np.ndarray) -> np.ndarray:
        lo, hi = bounds[:, 0], bounds[:, 1]
        wrapped = lo + np.mod(coords - lo, hi - lo)
        return np.where(periodic, wrapped, np.clip(coords, lo, hi))

    @staticmethod
    def _split(lo: np.ndarray, hi: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Every box cut into k^r equal boxes."""
        r = lo.shape[1]
        steps = np.stack(np.meshgrid(*[np.arange(k)] * r, indexing="ij"), -1).reshape(-1, r)
        width = (hi - lo) / k
        new_lo = lo[:, None, :] + steps[None, :, :] * width[:, None, :]
        new_hi = np.where(steps[None] == k - 1, hi[:, None, :], new_lo + width[:, None, :])
        return new_lo.reshape(-1, r), new_hi.reshape(-1, r)

    @staticmethod
    def _multipliers(
        q: np.ndarray, grad: np.ndarray, jac: np.ndarray, low: np.ndarray, high: np.ndarray
    ) -> np.ndarray:
        """Signed multipliers m_j of the incumbent's active limits (0 for inactive ones).

        ``q`` (l,) the limited joints at the incumbent, ``grad`` dF/dc (r,), ``jac``
        dq/dc (l, r). m_j > 0 on a lower limit, m_j < 0 on an upper one: dF/dc =
        sum_j m_j dq_j/dc at a KKT point; least squares over the active joints, each sign
        then enforced (0 otherwise). Any m gives a valid bound; these make it tight.
        """
        at_low = np.abs(q - low) <= ACTIVE_TOL
        at_high = np.abs(q - high) <= ACTIVE_TOL
        active = np.flatnonzero(at_low | at_high)
        m = np.zeros(len(q))
        if not active.size or not np.all(np.isfinite(jac[active])):
            return m
        sol = np.linalg.lstsq(jac[active].T, grad, rcond=None)[0]
        sol = np.where(at_low[active], np.maximum(sol, 0.0), np.minimum(sol, 0.0))
        m[active] = np.where(np.isfinite(sol), sol, 0.0)
        return m

    @staticmethod
    def _lagrangian(
        f_c: np.ndarray,
        df: np.ndarray,
        q_c: np.ndarray,
        dq: np.ndarray,
        m: np.ndarray,
        low: np.ndarray,
        high: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The enclosures of L at the centres (2, b) and of dL/dc over the boxes (2, b, r).

        L = F - sum_{m_j > 0} m_j (q_j - low_j) - sum_{m_j < 0} |m_j| (high_j - q_j)
          = F - sum_j m_j q_j + const,  const = sum_{m>0} m_j low_j - sum_{m<0} |m_j| high_j,
        <= F wherever low <= q <= high. ``f_c``, ``q_c`` at the centres, ``df``, ``dq``
        over the boxes (interval arrays).
        """
        from rrbench.interval import TINY, ULP, add, scale, shift

        with np.errstate(invalid="ignore"):
            terms = np.where(m > 0, m * low, 0.0) + np.where(m < 0, m * high, 0.0)
        # rounded down (products and sum each within ULP of exact): L stays <= F
        const = float(np.sum(terms))
        const -= float(np.sum(np.abs(terms))) * ULP * (len(terms) + 2) + TINY
        value, grad = shift(const, f_c), df
        for j in np.flatnonzero(m):
            value = add(value, scale(-float(m[j]), q_c[:, :, j]))
            grad = add(grad, scale(-float(m[j]), dq[:, :, j, :]))
        return value, grad
