"""The convex machinery of the exact references ``qp-velocity``, ``qp-acceleration``,
``qp-force`` and ``lp-acceleration``: an exact active-set solve, a cvxpy fallback, a KKT polish.

Each of them solves, at a step, a problem of the form

    minimise    1/2 u^T H u + c^T u     (H = R^T R, positive semidefinite)
    subject to  A u = b,  lower <= u <= upper  (inf = no bound)

with A u = b the step's equality rows (the task and the loop closure, with feedback if
any) and the bounds those of its level. :func:`solve_box_qp` solves it exactly in
numpy (active sets or vertices, batched, in the null space of A) and certifies the
answer by its KKT residuals (:class:`KKTResiduals`); :func:`solve_exact` falls back to
Clarabel where it cannot. :class:`BoxQP` holds the Clarabel problem, built once per
scenario (per pattern of finite bounds) as DPP, so that each step only refreshes the
parameter values; Clarabel solves it to 1e-10 gap and feasibility tolerances (once more,
cold, at its default tolerances if that ends without a verdict). Then
:func:`active_set_polish` solves the active set it found exactly, as an
equality-constrained KKT system, and accepts the result when it is feasible and its bound
multipliers have the right signs: a KKT certificate of optimality.
:func:`solve_and_polish` is the two in sequence, as a step's :class:`~rrbench.method.StepResult`.
(A module whose name starts with ``_`` is not a plugin: discovery skips it.)
"""

from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from rrbench.manipulator import Manipulator
from rrbench.method import StepResult
from rrbench.problem import StepProblem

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
    residuals: KKTResiduals | None = None
    note: str = ""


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
    or release the worst-signed one and retry (at most 2n + 2 times). Every bound
    is checked, the other bound of a joint held at one included; an empty box (some
    lower > upper) is never certified. Returns a :class:`Polished`; its point is the
    given ``u`` when uncertified.
    """
    n = len(u)
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    has_lower, has_upper = np.isfinite(lower), np.isfinite(upper)
    empty = empty_box(lower, upper)
    if empty:  # no point satisfies the bounds: nothing to certify
        return Polished(np.asarray(u, float), False, (), np.zeros(0), note=empty)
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
        # primal violation of every bound but the one a joint is held at (a joint held at
        # one bound must still satisfy the other), relative to the bound's size
        below = np.where(
            has_lower & ~at_lower, (np.where(has_lower, lower, 0.0) - x) / lower_scale, -np.inf
        )
        above = np.where(
            has_upper & ~at_upper, (x - np.where(has_upper, upper, 0.0)) / upper_scale, -np.inf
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
            held = tuple(active[i] for i in order)
            # the certificate is the KKT residuals', as for solve_box_qp
            residuals, mu = kkt_residuals(H, c, A, b, lower, upper, x, held)
            if not residuals.certifies():
                break
            return Polished(x, True, held, mu, residuals, "active-set polish")
        if np.max(violation) > 1e-10:
            j = int(np.argmax(violation))
            if at_lower[j] or at_upper[j]:  # held at one bound, beyond the other: no exchange
                break
            at_lower[j], at_upper[j] = bool(below[j] >= above[j]), bool(below[j] < above[j])
        else:
            j = int(np.argmax(sign_error))
            at_lower[j] = at_upper[j] = False
    return Polished(np.asarray(u, float), False, (), np.zeros(0))


#: Tolerances of the KKT certificate (:class:`KKTResiduals`), each relative: primal to
#: max(1, |b|) and 1 + |bound|, the dual ones to g = max(1, |H u|_inf, |c|_inf).
KKT_TOLERANCES = {"primal": 1e-10, "stationarity": 1e-9, "dual": 1e-9, "complementarity": 1e-9}
#: Most active sets :func:`solve_box_qp` enumerates before it gives up (exchanges instead).
ENUMERATION_LIMIT = 4096


def empty_box(lower: np.ndarray, upper: np.ndarray) -> str:
    """The empty string when lower <= upper on every joint, else which joint's box is
    empty (by index) and its bounds."""
    bad = np.flatnonzero(np.asarray(lower, float) > np.asarray(upper, float))  # NaN: False
    if not bad.size:
        return ""
    j = int(bad[0])
    return f"empty box: joint {j} lower {float(lower[j]):.6g} > upper {float(upper[j]):.6g}"


@dataclass(frozen=True)
class KKTResiduals:
    """The KKT conditions of min 1/2 u^T H u + c^T u, A u = b, lower <= u <= upper at a point.

    With multipliers lam (equations) and mu >= 0 (the active bounds, signed +e_j for
    an upper bound and -e_j for a lower one) fitted by least squares to
    H u + c + A^T lam + E^T mu = 0:

    - ``primal`` = max(||A u - b||_inf / max(1, ||b||_inf), max_j violation_j / (1 + |bound_j|));
    - ``stationarity`` = ||H u + c + A^T lam + E^T mu||_inf / g;
    - ``dual`` = max(0, -min mu) / g (a joint fixed by lower = upper: either sign);
    - ``complementarity`` = max_j mu_j |u_j - bound_j| / (g (1 + |bound_j|)),

    g = max(1, ||H u||_inf, ||c||_inf) [objective units per unit of u]. Together, within
    :data:`KKT_TOLERANCES`, they certify a global optimum of the convex problem.
    """

    primal: float
    stationarity: float
    dual: float
    complementarity: float

    def certifies(self) -> bool:
        """Every residual within its tolerance of :data:`KKT_TOLERANCES` (NaN fails)."""
        return all(getattr(self, k) <= tol for k, tol in KKT_TOLERANCES.items())


def kkt_residuals(
    H: np.ndarray,
    c: np.ndarray,
    A: np.ndarray,
    b: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    u: np.ndarray,
    active: tuple[tuple[int, str], ...],
) -> tuple[KKTResiduals, np.ndarray]:
    """The :class:`KKTResiduals` of ``u`` with the bounds ``active`` ((joint, side)) held,
    and those bounds' multipliers mu (same order), fitted by least squares."""
    n = len(u)
    hu = H @ u
    gradient = hu + c
    g = max(1.0, np.abs(hu).max(initial=0.0), np.abs(c).max(initial=0.0))
    k, rows = len(active), A.shape[0]
    joints = np.fromiter((j for j, _ in active), dtype=int, count=k)
    upper_side = np.fromiter((side == "upper" for _, side in active), dtype=bool, count=k)
    bound = np.where(upper_side, upper[joints], lower[joints])
    system = np.zeros((n, rows + k))
    system[:, :rows] = A.T
    system[joints, rows + np.arange(k)] = np.where(upper_side, 1.0, -1.0)
    try:  # least squares by the normal equations (a certificate: the residual is checked)
        sol = np.linalg.solve(system.T @ system, -(system.T @ gradient))
    except np.linalg.LinAlgError:
        sol = np.linalg.lstsq(system, -gradient, rcond=None)[0]
    mu = sol[rows:]
    station = np.abs(system @ sol + gradient).max() / g
    fixed = lower[joints] == upper[joints]
    dual = np.where(fixed, 0.0, -mu).max(initial=0.0) / g
    comp = (np.abs(mu) * np.abs(u[joints] - bound) / (1.0 + np.abs(bound))).max(initial=0.0)
    with np.errstate(invalid="ignore"):
        below = np.where(np.isfinite(lower), (lower - u) / (1.0 + np.abs(lower)), 0.0)
        above = np.where(np.isfinite(upper), (u - upper) / (1.0 + np.abs(upper)), 0.0)
    equations = np.abs(A @ u - b).max(initial=0.0) / max(1.0, np.abs(b).max(initial=0.0))
    primal = max(equations, below.max(initial=0.0), above.max(initial=0.0))
    residuals = KKTResiduals(float(primal), float(station), float(dual), float(comp / g))
    return residuals, mu


def _null_space(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(u_p, Z): a solution of A u = b and an orthonormal basis of null(A) (by SVD), or
    None when the equations have no solution (1e-10 relative)."""
    n = A.shape[1]
    if A.shape[0] == 0:
        return np.zeros(n), np.eye(n)
    left, sv, vt = np.linalg.svd(A)
    rank = int(np.sum(sv > max(A.shape) * _EPS * sv[0])) if sv.size else 0
    u_p = vt[:rank].T @ ((left[:, :rank].T @ b) / sv[:rank])
    if np.max(np.abs(A @ u_p - b)) > 1e-10 * max(1.0, float(np.max(np.abs(b)))):
        return None
    return u_p, vt[rank:].T


_EPS = float(np.finfo(float).eps)


def _candidate_sets(
    bounded: np.ndarray, finite_lower: np.ndarray, finite_upper: np.ndarray, size: int
) -> tuple[np.ndarray, np.ndarray]:
    """Every set of ``size`` bounds on distinct joints of ``bounded``: joints (N, size) and
    sides (N, size, True = upper); read-only arrays, made once per pattern of bounds."""
    sides = tuple(
        (bool(finite_lower[j]), bool(finite_upper[j])) for j in np.asarray(bounded).tolist()
    )
    return _sets(tuple(np.asarray(bounded).tolist()), sides, size)


@functools.lru_cache(maxsize=256)
def _sets(
    bounded: tuple[int, ...], finite: tuple[tuple[bool, bool], ...], size: int
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_candidate_sets` for one pattern (cached)."""
    from itertools import combinations, product

    finite_lower = dict(zip(bounded, (lo for lo, _ in finite), strict=True))
    finite_upper = dict(zip(bounded, (hi for _, hi in finite), strict=True))
    if size == 0:
        return np.zeros((1, 0), dtype=int), np.zeros((1, 0), dtype=bool)
    joints, sides = [], []
    for combo in combinations(bounded, size):
        options = [
            [s for s, ok in ((False, finite_lower[j]), (True, finite_upper[j])) if ok]
            for j in combo
        ]
        for chosen in product(*options):
            joints.append(combo)
            sides.append(chosen)
    out = (
        np.array(joints, dtype=int).reshape(-1, size),
        np.array(sides, dtype=bool).reshape(-1, size),
    )
    for array in out:
        array.setflags(write=False)
    return out


def _feasible(x: np.ndarray, lower: np.ndarray, upper: np.ndarray, tol: float) -> np.ndarray:
    """Which rows of x (N, n) satisfy every bound within ``tol`` (1 + |bound|)."""
    slack_lower = tol * (1.0 + np.abs(lower))  # inf where unbounded: always satisfied
    slack_upper = tol * (1.0 + np.abs(upper))
    return np.all((lower - x <= slack_lower) & (x - upper <= slack_upper), axis=-1)


def solve_box_qp(
    H: np.ndarray,
    c: np.ndarray,
    A: np.ndarray,
    b: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    limit: int = ENUMERATION_LIMIT,
) -> Polished:
    """Exact min 1/2 u^T H u + c^T u, A u = b, lower <= u <= upper, by active sets, in numpy.

    The joints with lower = upper join the equations; u = u_p + Z y with Z an
    orthonormal basis of the null space of the equations (dimension r), and the
    reduced Hessian H_r = Z^T H Z:

    - H_r positive definite (a strictly convex problem): with u_f the optimum of the
      equations alone and P = Z H_r^-1 Z^T, holding the bounds S at their values gives
      u = u_f - P[:, S] nu with P_SS nu = u_f,S - bound_S; the sets of at most r bounds
      on distinct joints are solved as one batch per size, smallest first, and the
      first whose point satisfies every bound and whose multipliers have the right
      signs is the unique optimum;
    - H_r = 0 (a linear program): every vertex (r bounds on distinct joints with Z_S
      invertible) is solved as one batch; the feasible vertex of least cost whose
      multipliers have the right signs is an optimum.

    Either way the answer is certified only by its :class:`KKTResiduals` in the full
    space (:func:`kkt_residuals`). Uncertified (``note`` says why): an empty box,
    equations with no solution, an indefinite or singular nonzero H_r, more than
    ``limit`` sets to try, no vertex, or an unbounded or infeasible problem; the
    point is then NaN.
    """
    n = len(c)
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    nothing = np.full(n, np.nan)

    def failed(note: str) -> Polished:
        return Polished(nothing, False, (), np.zeros(0), note=note)

    empty = empty_box(lower, upper)
    if empty:
        return failed(empty)
    fixed = np.isfinite(lower) & (lower == upper)
    a_all, b_all = A, b
    if fixed.any():
        a_all = np.concatenate([A, np.eye(n)[fixed]])
        b_all = np.concatenate([b, lower[fixed]])
    basis = _null_space(a_all, b_all)
    if basis is None:
        return failed("the step's equations have no solution")
    u_p, z = basis
    r = z.shape[1]
    finite_lower, finite_upper = np.isfinite(lower) & ~fixed, np.isfinite(upper) & ~fixed
    bounded = np.flatnonzero(finite_lower | finite_upper)
    h_r = z.T @ H @ z
    scale = max(1.0, float(np.max(np.abs(H), initial=0.0)))
    eigen = np.linalg.eigvalsh(h_r) if r else np.zeros(0)
    linear_program = r > 0 and float(np.max(np.abs(eigen))) <= 1e-13 * scale
    if r and not linear_program and float(np.min(eigen)) <= 1e-12 * scale:
        return failed("reduced Hessian not positive definite")
    sizes = [r] if linear_program else range(min(r, bounded.size) + 1)
    tried = 0
    if not linear_program:
        gradient = z.T @ (H @ u_p + c)  # of the reduced objective at y = 0
        free = u_p - z @ np.linalg.solve(h_r, gradient) if r else u_p
        g = max(1.0, float(np.max(np.abs(c), initial=0.0)), float(np.max(np.abs(H @ free))))
    for size in sizes:
        if size and tried + _count_sets(finite_lower, finite_upper, bounded, size) > limit:
            return failed(f"more than {limit} active sets")
        joints, sides = _candidate_sets(bounded, finite_lower, finite_upper, size)
        tried += len(joints)
        if not len(joints):
            continue
        bound = np.where(sides, upper[joints], lower[joints])  # (N, size)
        if linear_program:
            zs = z[joints]  # (N, r, r)
            ok = np.abs(np.linalg.det(zs)) > 1e-12
            if not np.any(ok):
                continue
            joints, sides, bound, zs = joints[ok], sides[ok], bound[ok], zs[ok]
            y = np.linalg.solve(zs, (bound - u_p[joints])[..., None])[..., 0]
            x = u_p + y @ z.T
            cost = x @ c
            order = np.argsort(cost, kind="stable")
        else:
            if size:
                # the reduced KKT system [H_r Z_S^T; Z_S 0] [y; nu] = [-g_r; bound_S - u_p,S]
                zs = z[joints]  # (N, size, r)
                ok = np.abs(np.linalg.det(zs @ zs.transpose(0, 2, 1))) > 1e-12
                joints, sides, bound, zs = joints[ok], sides[ok], bound[ok], zs[ok]
                if not len(joints):
                    continue
                kkt = np.zeros((len(joints), r + size, r + size))
                kkt[:, :r, :r] = h_r
                kkt[:, :r, r:] = zs.transpose(0, 2, 1)
                kkt[:, r:, :r] = zs
                rhs = np.concatenate(
                    [np.broadcast_to(-gradient, (len(joints), r)), bound - u_p[joints]], axis=1
                )
                sol = np.linalg.solve(kkt, rhs[..., None])[..., 0]
                x, nu = u_p + sol[:, :r] @ z.T, sol[:, r:]
                # upper bounds: nu >= 0; lower bounds: nu <= 0 (1e-9 relative slack)
                right = np.all(np.where(sides, nu, -nu) >= -1e-9 * g, axis=-1)
            else:
                x, right = free[None], np.ones(1, dtype=bool)
            order = np.flatnonzero(right)
        feasible = _feasible(x[order], lower, upper, KKT_TOLERANCES["primal"])
        for i in order[feasible]:
            if linear_program and x[i] @ c > x[order[feasible][0]] @ c + 1e-9 * max(
                1.0, abs(float(x[order[feasible][0]] @ c))
            ):
                break  # past the least-cost vertices: no certificate among them
            active = tuple(
                sorted(
                    (int(j), "upper" if side else "lower")
                    for j, side in zip(joints[i], sides[i], strict=True)
                )
            )
            residuals, mu = kkt_residuals(H, c, a_all, b_all, lower, upper, x[i], active)
            if residuals.certifies():
                note = f"active-set KKT solve ({tried} sets)"
                return Polished(x[i].copy(), True, active, mu, residuals, note)
    kind = "vertices" if linear_program else "active sets"
    return failed(f"no certified point among {tried} {kind} (infeasible, unbounded or degenerate)")


def _count_sets(
    finite_lower: np.ndarray, finite_upper: np.ndarray, bounded: np.ndarray, size: int
) -> int:
    """How many sets :func:`_candidate_sets` gives: the sum over joint subsets of the
    product of each joint's number of finite sides (elementary symmetric polynomial)."""
    sides = (finite_lower.astype(int) + finite_upper.astype(int))[bounded]
    poly = np.zeros(size + 1)
    poly[0] = 1.0
    for m in sides:
        poly[1:] = poly[1:] + m * poly[:-1]
    return int(poly[size])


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


def empty_box_result(problem: StepProblem) -> StepResult | None:
    """``converged=False``, "infeasible: the step's box is empty (s1 lower .. > upper ..)",
    where some lower bound of the step exceeds its upper bound; None otherwise."""
    lower, upper = problem.lower, problem.upper
    bad = np.flatnonzero(lower > upper)
    if not bad.size:
        return None
    j = int(bad[0])
    return StepResult(
        np.asarray(problem.u0, float),
        converged=False,
        message=(
            f"infeasible: the step's box is empty ({problem.model.joint_names[j]} lower "
            f"{lower[j]:.6g} > upper {upper[j]:.6g})"
        ),
    )


#: How the exact references solve a step (their ``solver`` parameter): the numpy
#: active-set solve with Clarabel where it cannot certify, or Clarabel (then polished).
SOLVERS = ("active-set", "clarabel")


def solve_exact(
    qp: BoxQP,
    problem: StepProblem,
    hessian: np.ndarray,
    c: np.ndarray | None = None,
    solver: str = "active-set",
    polish: bool = True,
) -> StepResult:
    """The step's QP min 1/2 u^T H u + c^T u, A u = b, lower <= u <= upper, exactly.

    ``solver="active-set"``: :func:`solve_box_qp`, KKT-certified; an empty box is
    ``converged=False`` (infeasible for every answer: the problem's); where the
    active-set solve cannot certify a point, Clarabel (:func:`solve_and_polish`), and
    the message says so. ``solver="clarabel"``: Clarabel only, polished if ``polish``.
    """
    linear = np.zeros(problem.n) if c is None else c
    if solver == "active-set":
        lower, upper = problem.lower, problem.upper
        exact = solve_box_qp(hessian, linear, problem.A, problem.b, lower, upper)
        if exact.certified:
            active = describe_active(problem.model, exact.active)
            note = f"{exact.note}; KKT-certified ({active})"
            return StepResult(exact.u, converged=True, iterations=1, message=note)
        refused = empty_box_result(problem)
        if refused is not None:
            return refused
        out = solve_and_polish(qp, problem, hessian, mass_factor(hessian), c, polish)
        message = f"active-set solve uncertified ({exact.note}), Clarabel fallback: {out.message}"
        return StepResult(out.solution, out.converged, iterations=out.iterations, message=message)
    return solve_and_polish(qp, problem, hessian, mass_factor(hessian), c, polish)
