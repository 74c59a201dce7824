"""The convex machinery of the exact references ``qp-velocity``, ``qp-acceleration``,
``qp-force`` and ``lp-acceleration``: one parametrised cvxpy problem and one KKT polish.

Each of them solves, at a step, a problem of the form

    minimise    1/2 u^T H u + c^T u     (H = R^T R, positive semidefinite)
    subject to  A u = b,  lower <= u <= upper  (inf = no bound)

with A u = b the step's equality rows (the task and the loop closure, with feedback if
any) and the bounds those of its level. :class:`BoxQP` holds the problem, built once per
scenario (per pattern of finite bounds) as DPP, so that each step only refreshes the
parameter values; Clarabel solves it to 1e-10 gap and feasibility tolerances (once more,
cold, at its default tolerances if that ends without a verdict). Then
:func:`active_set_polish` solves the active set it found exactly, as an
equality-constrained KKT system, and accepts the result when it is feasible and its bound
multipliers have the right signs: a KKT certificate of optimality.
:func:`solve_and_polish` is the two in sequence, as a step's :class:`~bench.method.StepResult`.
(A module whose name starts with ``_`` is not a plugin: discovery skips it.)
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from bench.manipulator import Manipulator
from bench.method import StepResult
from bench.problem import StepProblem

#: cvxpy statuses that are an answer.
SOLVED = ("optimal", "optimal_inaccurate")


def solved(status: str) -> bool:
    """True for an answer: optimal or optimal_inaccurate, at either tolerance."""
    return status.split(" ")[0] in SOLVED


#: Clarabel tolerances for references (duality gap and feasibility, absolute and relative).
CLARABEL_OPTIONS = {
    "tol_gap_abs": 1e-10,
    "tol_gap_rel": 1e-10,
    "tol_feas": 1e-10,
    "tol_ktratio": 1e-8,
}


def mass_factor(mass: np.ndarray) -> np.ndarray:
    """R with R^T R = M: the transposed Cholesky factor, or sqrt(max(w, 0)) V^T if M is not PD."""
    try:
        return np.linalg.cholesky(mass).T
    except np.linalg.LinAlgError:
        w, v = np.linalg.eigh(0.5 * (mass + mass.T))
        return np.sqrt(np.maximum(w, 0.0))[:, None] * v.T


@dataclass(frozen=True)
class ConvexAnswer:
    """A solved :class:`BoxQP`: status, point, bound multipliers (>= 0) and iteration count."""

    status: str
    u: np.ndarray | None
    lower_dual: np.ndarray
    upper_dual: np.ndarray
    iterations: int


class BoxQP:
    """min 1/2 ||R u||^2 + c^T u  s.t.  A u = b,  lower <= u <= upper, built once as DPP.

    ``quadratic`` / ``linear`` say which objective terms exist (an LP has no R, a
    least-kinetic-energy QP no c). The bounds exist on the joints where they were
    finite when the problem was built; :meth:`solve` rebuilds for a new pattern
    (kept in a cache, so each pattern is canonicalised once).
    """

    def __init__(self, n: int, rows: int, quadratic: bool, linear: bool) -> None:
        self.n, self.rows, self.quadratic, self.linear = n, rows, quadratic, linear
        self._problems: dict[tuple[bytes, bytes], tuple[Any, dict[str, Any], list[Any]]] = {}

    @classmethod
    def for_model(cls, model: Manipulator, quadratic: bool, linear: bool) -> BoxQP:
        """The problem sized for the steps of ``model``: u of its n joints, A u = b of its
        m task rows and l loop-closure rows."""
        return cls(model.n_joints, model.task_dim + model.n_loops, quadratic, linear)

    def _build(self, lower_mask: np.ndarray, upper_mask: np.ndarray) -> tuple[Any, dict, list]:
        import cvxpy as cp

        u = cp.Variable(self.n, name="u")
        par: dict[str, Any] = {
            "A": cp.Parameter((self.rows, self.n), name="A"),
            "b": cp.Parameter(self.rows, name="b"),
        }
        cost = 0
        if self.quadratic:
            par["R"] = cp.Parameter((self.n, self.n), name="R")
            cost = cost + 0.5 * cp.sum_squares(par["R"] @ u)
        if self.linear:
            par["c"] = cp.Parameter(self.n, name="c")
            cost = cost + par["c"] @ u
        constraints = [par["A"] @ u == par["b"]]
        bound_constraints: list[Any] = [None, None]
        lo, hi = np.flatnonzero(lower_mask), np.flatnonzero(upper_mask)
        if lo.size:
            par["lower"] = cp.Parameter(lo.size, name="lower")
            bound_constraints[0] = u[lo] >= par["lower"]
            constraints.append(bound_constraints[0])
        if hi.size:
            par["upper"] = cp.Parameter(hi.size, name="upper")
            bound_constraints[1] = u[hi] <= par["upper"]
            constraints.append(bound_constraints[1])
        problem = cp.Problem(cp.Minimize(cost), constraints)
        if not problem.is_dpp():  # a programming error: every step would re-canonicalise
            raise RuntimeError("BoxQP is not DPP")
        par["u"] = u
        return problem, par, bound_constraints

    def problem(self, lower: np.ndarray, upper: np.ndarray) -> Any:
        """The cvxpy problem for this pattern of finite bounds (for inspection: is_dpp())."""
        return self._entry(lower, upper)[0]

    def _entry(self, lower: np.ndarray, upper: np.ndarray) -> tuple[Any, dict, list]:
        lower_mask, upper_mask = np.isfinite(lower), np.isfinite(upper)
        key = (lower_mask.tobytes(), upper_mask.tobytes())
        if key not in self._problems:
            self._problems[key] = self._build(lower_mask, upper_mask)
        return self._problems[key]

    def solve(
        self,
        A: np.ndarray,
        b: np.ndarray,
        lower: np.ndarray,
        upper: np.ndarray,
        R: np.ndarray | None = None,
        c: np.ndarray | None = None,
    ) -> ConvexAnswer:
        """Set the parameters and solve with Clarabel (warm start of the canonicalisation).

        With the reference tolerances first; if that ends in neither optimal nor
        infeasible nor unbounded (an iteration limit, a numerical failure, an
        inaccurate answer), once more at Clarabel's default tolerances, and the
        status says so ("optimal (at Clarabel's default tolerances)").
        """
        import cvxpy as cp

        problem, par, bounds = self._entry(lower, upper)
        par["A"].value, par["b"].value = np.asarray(A, float), np.asarray(b, float)
        if self.quadratic:
            par["R"].value = np.asarray(R, float)
        if self.linear:
            par["c"].value = np.asarray(c, float)
        lo, hi = np.isfinite(lower), np.isfinite(upper)
        if "lower" in par:
            par["lower"].value = np.asarray(lower, float)[lo]
        if "upper" in par:
            par["upper"].value = np.asarray(upper, float)[hi]
        iterations = 0
        # tight tolerances first; Clarabel's defaults if those end without a verdict
        for options in (CLARABEL_OPTIONS, {}):
            try:
                with warnings.catch_warnings():  # "may be inaccurate": the status says so
                    warnings.simplefilter("ignore", UserWarning)
                    retry = options is not CLARABEL_OPTIONS  # cold: no state of the failure
                    problem.solve(solver=cp.CLARABEL, warm_start=not retry, **options)
                status = str(problem.status)
            except cp.error.SolverError:
                status = "solver_error"
            stats = problem.solver_stats
            iterations += int(stats.num_iters) if stats is not None and stats.num_iters else 0
            if status in ("optimal", "infeasible", "unbounded"):
                break
        if options is not CLARABEL_OPTIONS:
            status += " (at Clarabel's default tolerances)"
        u = par["u"].value
        lower_dual, upper_dual = np.zeros(self.n), np.zeros(self.n)
        if solved(status) and u is not None:
            if bounds[0] is not None and bounds[0].dual_value is not None:
                lower_dual[lo] = np.asarray(bounds[0].dual_value, float)
            if bounds[1] is not None and bounds[1].dual_value is not None:
                upper_dual[hi] = np.asarray(bounds[1].dual_value, float)
        answer = None if u is None else np.asarray(u, dtype=float).copy()
        return ConvexAnswer(status, answer, lower_dual, upper_dual, iterations)


@dataclass(frozen=True)
class Polished:
    """An active-set polished point: ``certified`` when it satisfies the KKT conditions.

    ``active`` lists the bounds held, as (joint index, "lower" | "upper"), and
    ``multipliers`` their multipliers mu >= 0 in the same order [objective units
    per unit of u]; a bound with mu > 0 is active at every optimum.
    """

    u: np.ndarray
    certified: bool
    active: tuple[tuple[int, str], ...]
    multipliers: np.ndarray


def active_set_polish(
    H: np.ndarray,
    c: np.ndarray,
    A: np.ndarray,
    b: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    u: np.ndarray,
    active_tol: float = 1e-6,
) -> Polished:
    """Exact optimum of min 1/2 u^T H u + c^T u, A u = b, lower <= u <= upper, near ``u``.

    Starting from the bounds active at ``u`` (within ``active_tol`` (1 + |bound|)),
    solve the KKT system [H E^T; E 0] [u; nu] = [-c; e] with E the rows of A and
    of the active bounds; accept when the point is feasible (1e-10 relative) and
    the multipliers have the right signs (lower: nu <= 0, upper: nu >= 0, with a
    1e-9 relative slack) -- then it satisfies the KKT conditions of the convex
    problem, a certificate of optimality. Otherwise add the most violated bound
    or release the worst-signed one and retry (at most 2n + 2 times). Returns a
    :class:`Polished`; its point is the given ``u`` when uncertified.
    """
    n = len(u)
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    has_lower, has_upper = np.isfinite(lower), np.isfinite(upper)
    fixed = has_lower & has_upper & (lower == upper)
    lower_scale = np.where(has_lower, 1.0 + np.abs(lower), 1.0)
    upper_scale = np.where(has_upper, 1.0 + np.abs(upper), 1.0)
    with np.errstate(invalid="ignore"):
        at_lower = has_lower & (u - lower <= active_tol * lower_scale)
        at_upper = has_upper & (upper - u <= active_tol * upper_scale) & ~at_lower
    g_scale = max(1.0, float(np.max(np.abs(c))), float(np.max(np.abs(H @ u))))
    rows, eye = A.shape[0], np.eye(n)
    for _ in range(2 * n + 2):
        lo_idx, hi_idx = np.flatnonzero(at_lower), np.flatnonzero(at_upper)
        e_mat = np.concatenate([A, eye[lo_idx], eye[hi_idx]])
        e_rhs = np.concatenate([b, lower[lo_idx], upper[hi_idx]])
        k = len(e_mat)
        kkt = np.block([[H, e_mat.T], [e_mat, np.zeros((k, k))]])
        if k > n or np.linalg.cond(kkt) > 1e14:
            break
        sol = np.linalg.solve(kkt, np.concatenate([-c, e_rhs]))
        if not np.all(np.isfinite(sol)):
            break
        x, nu = sol[:n], sol[n:]
        # primal violation of the inactive bounds, relative to the bound's size
        free = ~(at_lower | at_upper)
        below = np.where(
            has_lower & free, (np.where(has_lower, lower, 0.0) - x) / lower_scale, -np.inf
        )
        above = np.where(
            has_upper & free, (x - np.where(has_upper, upper, 0.0)) / upper_scale, -np.inf
        )
        violation = np.maximum(below, above)
        # wrong-signed multipliers of the active bounds (a fixed joint's may have either sign)
        sign_error = np.full(n, -np.inf)
        sign_error[lo_idx] = nu[rows : rows + len(lo_idx)] / g_scale
        sign_error[hi_idx] = -nu[rows + len(lo_idx) :] / g_scale
        sign_error[fixed] = -np.inf
        if np.max(violation) <= 1e-10 and np.max(sign_error) <= 1e-9:
            active = [(int(i), "lower") for i in lo_idx] + [(int(i), "upper") for i in hi_idx]
            mu = np.concatenate([-nu[rows : rows + len(lo_idx)], nu[rows + len(lo_idx) :]])
            order = sorted(range(len(active)), key=lambda i: active[i])
            return Polished(x, True, tuple(active[i] for i in order), mu[order])
        if np.max(violation) > 1e-10:
            j = int(np.argmax(violation))
            at_lower[j], at_upper[j] = bool(below[j] >= above[j]), bool(below[j] < above[j])
        else:
            j = int(np.argmax(sign_error))
            at_lower[j] = at_upper[j] = False
    return Polished(np.asarray(u, float), False, (), np.zeros(0))


def describe_active(model: Manipulator, active: tuple[tuple[int, str], ...]) -> str:
    """The active bounds in the model's joint names, e.g. "bounds active: s1 upper"."""
    if not active:
        return "no bound active"
    return "bounds active: " + ", ".join(f"{model.joint_names[i]} {side}" for i, side in active)


def clarabel_failure(problem: StepProblem, status: str, iterations: int) -> StepResult:
    """``converged=False`` at the step's initial guess, with Clarabel's ``status`` as message."""
    return StepResult(
        np.asarray(problem.u0, float),
        converged=False,
        iterations=iterations,
        message=f"Clarabel: {status}",
    )


def solve_and_polish(
    qp: BoxQP,
    problem: StepProblem,
    hessian: np.ndarray,
    R: np.ndarray,
    c: np.ndarray | None = None,
    polish: bool = True,
) -> StepResult:
    """min 1/2 u^T H u + c^T u (H = R^T R), A u = b, lower <= u <= upper, by Clarabel, polished.

    ``qp`` is solved at the step's A, b and bounds; a status that is no answer is
    :func:`clarabel_failure`. With ``polish``, the active set of Clarabel's point is
    solved exactly (:func:`active_set_polish`, c = 0 when None): a certified point
    replaces Clarabel's, else Clarabel's is kept; the message says which, with the
    status, the iteration count and the active bounds.
    """
    answer = qp.solve(problem.A, problem.b, problem.lower, problem.upper, R=R, c=c)
    if not solved(answer.status) or answer.u is None:
        return clarabel_failure(problem, answer.status, answer.iterations)
    u, note = answer.u, f"Clarabel {answer.status} in {answer.iterations} iterations"
    if polish:
        linear = np.zeros(problem.n) if c is None else c
        polished = active_set_polish(
            hessian, linear, problem.A, problem.b, problem.lower, problem.upper, u
        )
        if polished.certified:
            u = polished.u
            note += f"; KKT-certified ({describe_active(problem.model, polished.active)})"
        else:
            note += "; active-set polishing failed, solver's point kept"
    return StepResult(u, converged=True, iterations=answer.iterations, message=note)
