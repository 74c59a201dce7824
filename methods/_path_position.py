"""The position-level whole-path plan of ``path-global`` (:func:`plan_position`): dynamic
programming over the chart grid, then the whole-path SQP of :mod:`rrbench.methods._path_sqp`
from its route. Not a plugin (a leading underscore).

1. dynamic programming over a ``grid`` ^ r grid of the chart (:func:`rrbench.chart.chart_axes`)
   at every sample (numpy batches; cells outside the joint limits masked). Without drive
   limits the problem separates: each step's ``candidates`` best grid minima
   (:func:`rrbench.chart.grid_minima`) are kept. With drive limits the DP runs over
   macro-steps of m samples (m the least whole number with one cell per macro-step moving
   the driven joints by at most half their limit per sample, by their largest |dq/dc| row
   sum at the start), with a move of at most one cell per axis per macro-step (a 3^r
   min-filter of the cost-to-go, its argmin kept for the backward pass), the first node at
   the start's cell; its route, interpolated linearly in c between the nodes, is a starting
   path, holding the start's chart point the other;
2. the whole-path SQP (:func:`~rrbench.methods._path_sqp.polish_path`) from each;
3. where neither ends feasible (the macro-step route never checks a transition, and the
   task's own motion can take a held chart point faster than the drives), the per-sample
   DP of :func:`drive_route` over a grid twice as fine, every transition checked exactly
   at its two grid points: its route is a feasible path, polished by the SQP and kept
   if the polish is not better. When it finds no route either, the plan raises with the
   sample no grid path gets past: that is no proof of infeasibility (the grid is an inner
   approximation), only the statement that neither the SQP nor the grid found a path.

What is exact and what is not. Every returned configuration is on the manifold to
rounding (closed-form chart), inside the joint limits and within the drive limits to
``FEASIBILITY`` (1e-9), so the integral is that of a feasible path: an upper bound on
the whole-path optimum, never a claim below it. Without drive limits the answer is the
sum of the per-step optima to the resolution of a per-step grid reference: the polished
point of the best grid basin at each step (a basin narrower than a grid cell, spacing
2 pi / ``grid`` rad, can be missed: the same limit as ``reference-global``'s grid, and
the tests compare the two). With drive limits there is no lower bound: the DP's route
is resolution-limited (one cell per macro-step, h = 2 pi / ``grid``), the polish is a
local optimum of the whole-path problem from that route, so the value is "best known";
the message states the grid, the macro-step and the SQP's last predicted decrease (its
first-order stationarity).
"""

from __future__ import annotations

import math

import numpy as np

from rrbench.chart import ChartGrid, chart_axes, grid_coords, grid_minima
from rrbench.lie import joint_difference
from rrbench.manipulator import Manipulator
from rrbench.methods._path_plan import FEASIBILITY, PathPlan, position_values, trapezoid_weights
from rrbench.methods._path_sqp import PathProblem, PolishReport, path_derivatives, polish_path
from rrbench.methods._position import unwrap_revolute
from rrbench.objectives import Objective
from rrbench.problem import State, build_step
from rrbench.trajectory import TaskTrajectory

#: Configurations evaluated per numpy batch in the grid stage.
BATCH = 1 << 18


def _grid_values(problem: PathProblem, axes: list[np.ndarray]) -> np.ndarray:
    """phi on the chart grid at every sample, +inf outside the joint limits, (N, G, .., G)."""
    model = problem.model
    coords = grid_coords(axes)
    n_steps = len(problem.targets)
    values = np.full((n_steps, len(coords)), np.inf)
    chunk = max(1, BATCH // len(coords))
    for start in range(0, n_steps, chunk):
        x = problem.targets[start : start + chunk]
        q = model.chart(x[:, None, :], coords[None])
        inside = np.all(np.isfinite(q) & (q >= model.lower) & (q <= model.upper), axis=-1)
        phi = position_values(model, problem.objective, q)
        values[start : start + chunk] = np.where(inside & np.isfinite(phi), phi, np.inf)
    return values.reshape((n_steps,) + tuple(len(a) for a in axes))


def _shifts(r: int) -> np.ndarray:
    return np.stack(np.meshgrid(*[[-1, 0, 1]] * r, indexing="ij"), -1).reshape(-1, r)


def _shifted(values: np.ndarray, shift: np.ndarray, periodic: list[bool]) -> np.ndarray:
    """values[cell + shift] at every cell (wrapping periodic axes, +inf off the others)."""
    out = values
    for axis, (s, wraps) in enumerate(zip(shift, periodic, strict=True)):
        if s == 0:
            continue
        out = np.roll(out, -int(s), axis=axis)
        if not wraps:
            index = [slice(None)] * out.ndim
            index[axis] = slice(-1, None) if s > 0 else slice(0, 1)
            out = out.copy()
            out[tuple(index)] = np.inf
    return out


def drive_route(
    problem: PathProblem, points: int, origin: np.ndarray, window: int = 3
) -> tuple[np.ndarray | None, int]:
    """A path of grid points, feasible at every sample, of least sum w_k phi_k among them:
    (N, r) chart coordinates and N, or (None, k) when no grid path reaches sample k.

    Dynamic programming sample by sample (no macro-steps) over a ``points`` ^ r grid of
    the chart, its periodic axes shifted so that ``origin`` (the start's chart point) is a
    grid point; a move of at most ``window`` cells per axis per sample, and on an axis that
    is a driven joint (q_j = c_d) at most floor(v_j dt / h) cells, allowed only where the
    driven joints' wrapped differences |q_k - q_{k-1}| <= v dt hold exactly at the two grid
    points, and each grid point within the joint limits. So the route is an exactly feasible
    path (an inner approximation: a path between grid points, or faster than ``window``
    cells a sample, is not seen); N x 3^r-ish numpy passes over the grid, the
    configurations one sample at a time.
    """
    model = problem.model
    axes, periodic = chart_axes(model, points)
    axes = [
        a + (origin[d] - a[0]) % (a[1] - a[0]) if wraps else a
        for d, (a, wraps) in enumerate(zip(axes, periodic, strict=True))
    ]
    shape = tuple(len(a) for a in axes)
    coords = grid_coords(axes)
    driven, limit = problem.driven, problem.step_limit
    revolute = problem.revolute[driven]
    q_start = model.chart(problem.targets[0], coords)
    reach = []
    for d, a in enumerate(axes):
        h = float(a[1] - a[0])
        same = joint_difference(q_start[:, driven], coords[:, d : d + 1], revolute)
        is_joint = np.all(np.isfinite(same), axis=0) & np.all(np.abs(same) < 1e-9, axis=0)
        joints = np.flatnonzero(is_joint)
        reach.append(int(limit[joints[0]] // h) if joints.size else window)
    moves = np.stack(np.meshgrid(*[range(-w, w + 1) for w in reach], indexing="ij"), -1)
    moves = moves.reshape(-1, len(axes))

    def sample(k: int) -> tuple[np.ndarray, np.ndarray]:
        q = q_start if k == 0 else model.chart(problem.targets[k], coords)
        with np.errstate(invalid="ignore"):
            inside = np.all(np.isfinite(q) & (q >= model.lower) & (q <= model.upper), axis=-1)
        phi = position_values(model, problem.objective, q)
        phi = np.where(inside & np.isfinite(phi), phi, np.inf)
        return q[:, driven].reshape(shape + (len(driven),)), phi.reshape(shape)

    def moved(values: np.ndarray, move: np.ndarray, fill: float) -> np.ndarray:
        """values[cell - move] at every cell (periodic axes wrap, +fill off the others)."""
        for axis, step in enumerate(move):
            if step:
                values = np.roll(values, int(step), axis=axis)
                if not periodic[axis]:
                    index = [slice(None)] * values.ndim
                    index[axis] = slice(0, step) if step > 0 else slice(step, None)
                    values = values.copy()
                    values[tuple(index)] = fill
        return values

    q, phi = sample(0)
    first = np.all(np.abs(joint_difference(q, problem.start[driven], revolute)) <= limit, axis=-1)
    cost = np.where(first, problem.weights[0] * phi, np.inf)
    n_steps = len(problem.targets)
    choices = np.zeros((n_steps,) + shape, dtype=np.int16)
    for k in range(1, n_steps):
        q_next, phi = sample(k)
        best = np.full(shape, np.inf)
        for j, move in enumerate(moves):
            ok = np.abs(joint_difference(q_next, moved(q, move, np.nan), revolute)) <= limit
            found = np.where(np.all(ok, axis=-1), moved(cost, move, np.inf), np.inf)
            better = found < best
            best = np.where(better, found, best)
            choices[k][better] = j
        cost, q = problem.weights[k] * phi + best, q_next
        if not np.isfinite(cost).any():
            return None, k
    cell = np.array(np.unravel_index(int(np.argmin(cost)), shape))
    route = [cell]
    for k in range(n_steps - 1, 0, -1):
        cell = cell - moves[choices[k][tuple(cell)]]
        cell = np.where(periodic, np.mod(cell, shape), cell)
        route.append(cell)
    cells = np.array(route[::-1])
    c = np.stack([axes[d][cells[:, d]] for d in range(len(axes))], axis=-1)
    return np.where(periodic, np.unwrap(c, axis=0), c), n_steps


def dp_route(
    values: np.ndarray, weights: np.ndarray, nodes: np.ndarray, periodic: list[bool], first: object
) -> np.ndarray:
    """Cells (len(nodes), r) of the least weighted sum over the node samples, moving at most
    one cell per axis between consecutive nodes; ``first`` is a boolean mask of the cells
    allowed at the first node. ``weights`` are the nodes' (summed over the samples they stand for).
    """
    shifts = _shifts(values.ndim - 1)
    cost = weights[-1] * values[nodes[-1]]
    choices = []
    for j in range(len(nodes) - 2, -1, -1):
        stacked = np.stack([_shifted(cost, s, periodic) for s in shifts])
        best = np.argmin(stacked, axis=0)
        choices.append(best)
        with np.errstate(invalid="ignore"):
            cost = weights[j] * values[nodes[j]] + np.min(stacked, axis=0)
    choices.reverse()
    start = np.where(first, cost, np.inf)
    cell = np.array(np.unravel_index(int(np.argmin(start)), start.shape))
    shape = np.array(start.shape)
    route = [cell]
    for best in choices:
        cell = cell + shifts[best[tuple(cell)]]
        cell = np.where(periodic, np.mod(cell, shape), np.clip(cell, 0, shape - 1))
        route.append(cell)
    return np.array(route)


def per_step_candidates(
    values: np.ndarray, periodic: list[bool], count: int
) -> tuple[np.ndarray, np.ndarray]:
    """The ``count`` best local minima of each sample's grid (:func:`rrbench.chart.grid_minima`),
    (count, N, r), and their floors (count, N) (reference-global's pruning bound); a sample
    with fewer minima repeats its last one and gets +inf floors for the missing ones."""
    n_steps, r = len(values), values.ndim - 1
    out = np.zeros((count, n_steps, r), dtype=int)
    floors = np.full((count, n_steps), np.inf)
    for k in range(n_steps):
        cells, low = grid_minima(values[k], periodic)
        if not len(cells):
            cells, low = np.argwhere(values[k] == np.min(values[k]))[:1], np.full(1, np.inf)
        cells, low = cells[:count], low[:count]
        floors[: len(cells), k] = low
        out[:, k] = cells[np.minimum(np.arange(count), len(cells) - 1)]
    return out, floors


def plan_position(
    model: Manipulator,
    trajectory: TaskTrajectory,
    objective: Objective,
    start: np.ndarray,
    grid: int = 64,
    candidates: int = 4,
    iterations: int = 60,
) -> PathPlan:
    """The position-level whole-path optimum of the module docstring (charted models)."""
    if not model.chart_names:
        raise ValueError(f"{model.identity} has no chart of its self-motion manifold")
    targets = np.asarray(trajectory.x, dtype=float)
    weights = trapezoid_weights(trajectory.t)
    problem = PathProblem(
        model, objective, targets, weights, np.asarray(start, float), trajectory.dt
    )
    axes, periodic = chart_axes(model, grid)
    spacing = max(float(a[1] - a[0]) for a in axes)
    values = _grid_values(problem, axes)

    def coords(cells: np.ndarray) -> np.ndarray:
        return np.stack([axes[d][cells[..., d]] for d in range(len(axes))], axis=-1)

    n_steps = len(targets)
    if not problem.driven.size:
        found, floors = per_step_candidates(values, periodic, candidates)
        best_c, best_v = coords(found[0]), np.full(n_steps, np.inf)
        reports, polished = [], 0
        for j, cells in enumerate(found):
            # a basin whose floor is above the best polished value cannot win: skip it
            need = np.flatnonzero(floors[j] < best_v)
            if not need.size:
                continue
            polished += need.size
            sub = PathProblem(model, objective, targets[need], weights[need], problem.start, 0.0)
            c, report = polish_path(sub, coords(cells[need]), spacing, iterations)
            q = sub.configurations(c)
            ok = np.max(sub.constraints(q), axis=1) <= FEASIBILITY
            phi = np.where(ok, position_values(model, objective, q), np.inf)
            take = phi < best_v[need]
            best_c[need[take]] = c[take]
            best_v[need[take]] = phi[take]
            reports.append(report)
        c = best_c
        how = (
            f"per-step grid {grid}^{len(axes)} (spacing {spacing:.3g} rad), "
            f"up to {candidates} basins a step ({polished} polished, the others pruned by "
            f"their floor) by the whole-path SQP "
            f"(last predicted decrease {max(r.predicted for r in reports):.2g})"
        )
        certified = True
    else:
        step0 = build_step(
            model, "position", objective, trajectory.sample(0), State(problem.start), problem.start
        )
        start_cell = ChartGrid(step0, grid).cells_of(model, [problem.start])[0]
        c_start, lever = _start_coords(problem, coords(start_cell))
        # macro-steps long enough that one cell per macro-step moves the driven joints by at
        # most half their limit per sample (lever: their largest |dq/dc| row sum at the start)
        reach = float(np.min(problem.step_limit))
        stride = max(1, math.ceil(2.0 * spacing * lever / reach))
        nodes = np.unique(np.append(np.arange(0, n_steps, stride), n_steps - 1))
        owner = np.clip(np.searchsorted((nodes[1:] + nodes[:-1]) / 2, np.arange(n_steps)), 0, None)
        node_weights = np.bincount(owner, weights=weights, minlength=len(nodes))
        first = np.zeros(values.shape[1:], dtype=bool)
        first[tuple(start_cell)] = True
        route = coords(dp_route(values, node_weights, nodes, periodic, first))
        route[0] = c_start
        route = np.where(periodic, np.unwrap(route, axis=0), route)
        c0 = np.stack(
            [np.interp(np.arange(n_steps), nodes, route[:, d]) for d in range(len(axes))], -1
        )
        tries = {"DP route": c0, "hold": np.tile(c_start, (n_steps, 1))}
        best = None
        for label, path in tries.items():
            c, report = polish_path(problem, path, spacing, iterations)
            if best is None or (
                report.violation <= FEASIBILITY
                and (best[2].violation > FEASIBILITY or report.value < best[2].value)
            ):
                best = (label, c, report)
        label, c, report = best
        fine = 2 * grid
        if report.violation > FEASIBILITY:
            # no feasible path from the macro-step route: the exactly checked per-sample DP
            route, reached = drive_route(problem, fine, c_start)
            label = f"no feasible grid {fine}^{len(axes)} path past sample {reached}"
            if route is not None:
                q_route = problem.configurations(route)
                plain = PolishReport(
                    0,
                    math.nan,
                    float(np.max(problem.constraints(q_route))),
                    float(weights @ position_values(model, objective, q_route)),
                )
                c, report = polish_path(problem, route, spacing / 2, iterations)
                label = f"the per-sample DP over grid {fine}^{len(axes)}"
                if not (report.violation <= FEASIBILITY and report.value <= plain.value):
                    c, report = route, plain  # the route itself is feasible
                    label = f"the per-sample DP's route over grid {fine}^{len(axes)}"
        how = (
            f"DP over macro-steps of {stride} samples, grid {grid}^{len(axes)} "
            f"(spacing {spacing:.3g} rad, one cell a macro-step); the whole-path SQP from "
            f"its route and from holding the start's chart point, then, where neither is "
            f"feasible, from the per-sample DP over grid {fine}^{len(axes)} with every "
            f"transition checked; best feasible: {label} "
            f"({report.iterations} iterations, last predicted decrease {report.predicted:.2g}, "
            f"worst violation {report.violation:.2g}): best known, no lower bound"
        )
        certified = False
    q = problem.configurations(c)
    violation = float(np.max(problem.constraints(q)))
    if not violation <= FEASIBILITY:
        raise RuntimeError(f"no feasible path found: worst violation {violation:.3g} ({how})")
    path = np.empty_like(q)
    near = np.asarray(start, dtype=float)
    for k in range(n_steps):
        path[k] = near = unwrap_revolute(model, q[k], near)
    integral = float(weights @ position_values(model, objective, path))
    return PathPlan(path, integral, f"path-global: integral {integral:.10g}; {how}", certified)


def _start_coords(problem: PathProblem, guess: np.ndarray) -> tuple[np.ndarray, float]:
    """Chart point over x_0 nearest the start q0 (Gauss-Newton on the wrapped joint
    differences from ``guess``), and the driven joints' largest row sum of |dq/dc| there."""
    one = PathProblem(
        problem.model,
        problem.objective,
        problem.targets[:1],
        problem.weights[:1],
        problem.start,
        problem.dt,
    )
    c = np.array(guess, dtype=float)[None, :]
    for _ in range(20):
        jac = path_derivatives(one, c)[3][0]
        residual = joint_difference(one.configurations(c)[0], problem.start, problem.revolute)
        move = np.linalg.lstsq(jac, -residual, rcond=None)[0]
        c = c + move
        if np.max(np.abs(move)) < 1e-13:
            break
    jac = path_derivatives(one, c)[3][0]
    lever = (
        float(np.max(np.sum(np.abs(jac[problem.driven]), axis=1))) if problem.driven.size else 1.0
    )
    return c[0], max(lever, 1e-9)
