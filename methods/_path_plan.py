"""What the whole-path planners of ``path-global`` share: the integral they minimise, the
tolerance of a feasible path, and the plan they return. Not a plugin (a leading
underscore).

The integral is the one the framework reports (``objective_integral`` of
:mod:`rrbench.run.metrics`), the trapezoidal sum over the samples t_0 .. t_{N-1}

    I = sum_k w_k phi_k,   w_0 = (t_1 - t_0)/2,  w_k = (t_{k+1} - t_{k-1})/2,
    w_{N-1} = (t_{N-1} - t_{N-2})/2   [objective units x s].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rrbench.manipulator import Manipulator
from rrbench.objectives import Objective

#: Largest constraint violation of a path accepted as feasible [m or rad].
FEASIBILITY = 1e-9


def trapezoid_weights(t: np.ndarray) -> np.ndarray:
    """w_k of the trapezoidal rule over the sample times ``t`` [s], shape (N,)."""
    t = np.asarray(t, dtype=float)
    w = np.zeros(len(t))
    if len(t) >= 2:
        dt = np.diff(t)
        w[:-1] += dt / 2
        w[1:] += dt / 2
    return w


def position_values(model: Manipulator, objective: Objective, q: np.ndarray) -> np.ndarray:
    """phi(q) of a position-level objective at configurations (..., n), the rates zero;
    NaN, not a warning, where it is undefined."""
    with np.errstate(all="ignore"):
        zeros = np.zeros_like(q)
        return np.asarray(objective.value(model, "position", q, zeros, q), dtype=float)


@dataclass(frozen=True)
class PathPlan:
    """A planned resolution: the level's unknown per step, its integral, how it was found."""

    solution: np.ndarray
    integral: float
    message: str
    certified: bool
