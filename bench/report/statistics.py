"""The statistics the report's comparison figures draw, in numpy (no drawing here).

- :func:`gap_ecdf`: the COCO-style empirical distribution of the per-step optimality gap
  gap_k = (phi_k - phi_ref,k) / max(1, |phi_ref,k|) (rrbench.run.reference): the fraction
  of all planned steps whose gap is at most each target epsilon, over log-spaced
  targets, steps never run or never graded counting as reaching none;
- :func:`pareto_front`: the scenarios no other beats in both cost and quality;
- :func:`performance_profile`: the Dolan-More profile of times over instances;
- :func:`cumulative_integral`: the running integral of an objective, C(t).
"""

from __future__ import annotations

import math

import numpy as np

#: Targets of the optimality-gap ECDF: 5 per decade from 1e-9 to 1e1 (COCO's spacing).
GAP_ECDF_TARGETS = np.logspace(-9, 1, 51)


def gap_ecdf(gaps: np.ndarray, planned: int, targets: np.ndarray = GAP_ECDF_TARGETS) -> np.ndarray:
    """Fraction of the ``planned`` steps whose optimality gap is at most each target.

    Steps beyond ``len(gaps)`` (never run) and NaN gaps (not graded) count as not
    reaching any target; negative gaps (below the reference within its tolerance)
    reach every target.
    """
    gaps = np.asarray(gaps, dtype=float)
    graded = gaps[np.isfinite(gaps)]
    if planned <= 0:
        return np.zeros(len(targets))
    return np.sum(graded[None, :] <= np.asarray(targets)[:, None], axis=1) / planned


def pareto_front(cost: np.ndarray, quality: np.ndarray) -> np.ndarray:
    """Indices of the non-dominated points when both cost and quality are minimised,
    ordered by increasing cost (ties: the better quality first)."""
    cost, quality = np.asarray(cost, dtype=float), np.asarray(quality, dtype=float)
    ok = np.flatnonzero(np.isfinite(cost) & np.isfinite(quality))
    order = ok[np.lexsort((quality[ok], cost[ok]))]
    front: list[int] = []
    best = math.inf
    for i in order:
        if quality[i] < best:
            front.append(int(i))
            best = quality[i]
    return np.array(front, dtype=int)


def performance_profile(times: np.ndarray, taus: np.ndarray) -> np.ndarray:
    """Dolan-More profile: rho_s(tau) = fraction of instances p with t_ps / min_s t_ps <= tau.

    ``times`` has shape (instances, methods), +inf where a method failed; instances
    that no method solved count against every method. Returns (methods, len(taus)).
    """
    best = np.min(times, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(np.isfinite(best), times / best, np.inf)
    return np.array([[np.mean(ratio[:, s] <= tau) for tau in taus] for s in range(times.shape[1])])


def cumulative_integral(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The running trapezoidal integral of y dt from t_0, shape (len(t),) [y units x s]:
    its last value is the summary's ``objective_integral``."""
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    return np.concatenate([[0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t))])
