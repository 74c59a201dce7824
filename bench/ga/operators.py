"""Genetic operators of the thesis's hybrid genetic algorithm (ch. 8.1), on numpy batches.

A chromosome is the real-number encoding of the level's whole unknown vector
(joint positions, rates or accelerations), a point of a :class:`SearchBox`; a
population is an array of shape (P, n). The operators, each a function of its
own so that each can be checked against its formula:

- linear rank scaling (8.2)-(8.3): p_k = q - (k - 1) r, r = (q - q0) / (P - 1),
  k = 1 the best chromosome;
- roulette-wheel selection with replacement, spun P times on those probabilities;
- arithmetic crossover (8.6)-(8.7): x1' = l1 x1 + l2 x2, x2' = l1 x2 + l2 x1, in
  its average convex form l1 = l2 = 1/2, both offspring the parents' midpoint;
- non-uniform mutation (8.8)-(8.10): a selected gene x_k becomes
  x_k + D(t, x_k^U - x_k) or x_k - D(t, x_k - x_k^L) with equal chance, where
  D(t, y) = y r (1 - t/T)^b, r uniform in [0, 1].

Randomness comes only from the ``numpy.random.Generator`` passed in, so a seed
fixes every draw.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SearchBox:
    """The box lower <= x <= upper that chromosomes are drawn from and mutated in.

    Every bound is finite (units of the level's unknown: rad, m, and their rates).
    ``periodic`` marks coordinates that are angles of unlimited revolute joints
    (position level): their box spans one turn, upper - lower = 2 pi, and
    :meth:`wrap` maps any value to the same angle inside it.
    """

    lower: np.ndarray
    upper: np.ndarray
    periodic: np.ndarray

    def __post_init__(self) -> None:
        lower = np.array(self.lower, dtype=float)
        upper = np.array(self.upper, dtype=float)
        periodic = np.broadcast_to(np.asarray(self.periodic, dtype=bool), lower.shape).copy()
        if lower.shape != upper.shape or lower.ndim != 1:
            raise ValueError("lower and upper must be vectors of one shape")
        if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))):
            raise ValueError("a search box needs finite bounds")
        if not np.all(lower < upper):
            raise ValueError("every lower bound of the search box must be below its upper bound")
        if not np.allclose((upper - lower)[periodic], 2 * math.pi):
            raise ValueError("a periodic coordinate's box must span one turn (2 pi)")
        for name, value in (("lower", lower), ("upper", upper), ("periodic", periodic)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def n(self) -> int:
        return int(self.lower.size)

    @property
    def width(self) -> np.ndarray:
        """upper - lower, shape (n,)."""
        return self.upper - self.lower

    def sample(self, rng: np.random.Generator, size: int) -> np.ndarray:
        """``size`` chromosomes drawn uniformly in the box, shape (size, n)."""
        return self.lower + rng.random((size, self.n)) * self.width

    def clip(self, x: np.ndarray) -> np.ndarray:
        """x with every coordinate clipped into [lower, upper]."""
        return np.clip(x, self.lower, self.upper)

    def wrap(self, x: np.ndarray) -> np.ndarray:
        """x with its periodic coordinates moved by whole turns into [lower, lower + 2 pi)."""
        x = np.array(x, dtype=float)
        turn = 2 * math.pi
        x[..., self.periodic] = self.lower[self.periodic] + np.mod(
            x[..., self.periodic] - self.lower[self.periodic], turn
        )
        return x

    def contains(self, x: np.ndarray, tol: float = 0.0) -> np.ndarray:
        """True where every coordinate lies in [lower - tol, upper + tol], shape (...)."""
        return np.all((x >= self.lower - tol) & (x <= self.upper + tol), axis=-1)


def rank_probabilities(pop_size: int, q: float, q0: float) -> np.ndarray:
    """Linear-ranking selection probabilities (8.2)-(8.3), best chromosome first.

    p_k = q - (k - 1) r with r = (q - q0) / (pop_size - 1), k = 1 .. pop_size, where
    q is the probability of the best chromosome and q0 that of the worst. They sum
    to pop_size (q + q0) / 2, which is 1 exactly when q + q0 = 2 / pop_size; other
    (q, q0) are rescaled by that sum, so that only the ratio q / q0 is then kept.
    Requires q >= q0 >= 0 and q > 0. Shape (pop_size,), dimensionless.
    """
    if pop_size < 1:
        raise ValueError("the population needs at least one chromosome")
    if not (q >= q0 >= 0.0 and q > 0.0):
        raise ValueError(f"rank scaling needs q >= q0 >= 0 and q > 0, got q={q}, q0={q0}")
    if pop_size == 1:
        return np.ones(1)
    r = (q - q0) / (pop_size - 1)  # (8.3)
    p = q - np.arange(pop_size) * r  # (8.2)
    return p / p.sum()


def roulette_select(probabilities: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """Spin the roulette wheel ``count`` times: indices drawn with replacement, shape (count,).

    Slot k of the wheel has the width ``probabilities[k]`` (they must sum to 1); a
    uniform number in [0, 1) falls in slot k with that probability.
    """
    p = np.asarray(probabilities, dtype=float)
    wheel = np.cumsum(p)
    wheel[-1] = 1.0  # guard the last slot against rounding
    return np.searchsorted(wheel, rng.random(count), side="right").clip(0, p.size - 1)


def arithmetic_crossover(
    x1: np.ndarray, x2: np.ndarray, lambda1: float = 0.5, lambda2: float = 0.5
) -> tuple[np.ndarray, np.ndarray]:
    """Arithmetic crossover (8.6)-(8.7): x1' = l1 x1 + l2 x2 and x2' = l1 x2 + l2 x1.

    Convex when l1, l2 >= 0 and l1 + l2 = 1; average when l1 = l2 (= 1/2 for the
    convex form), where both offspring are the midpoint of their parents. Batched
    over the leading axes of the parents.
    """
    x1, x2 = np.asarray(x1, dtype=float), np.asarray(x2, dtype=float)
    return lambda1 * x1 + lambda2 * x2, lambda1 * x2 + lambda2 * x1


def average_crossover(
    parents: np.ndarray, pc: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Pair parents (0, 1), (2, 3), ... and cross each pair with probability ``pc``.

    A crossed pair is replaced by two copies of its midpoint (average convex
    crossover, (8.6)-(8.7) with l1 = l2 = 1/2); an uncrossed pair is copied. With
    an odd count the last parent is copied. Returns the offspring, shape (P, n),
    and which of them came from a crossing, shape (P,).
    """
    parents = np.asarray(parents, dtype=float)
    offspring = parents.copy()
    crossed = np.zeros(len(parents), dtype=bool)
    pairs = len(parents) // 2
    if pairs == 0:
        return offspring, crossed
    cross = rng.random(pairs) < pc
    a, b = parents[0 : 2 * pairs : 2], parents[1 : 2 * pairs : 2]
    child1, child2 = arithmetic_crossover(a, b)
    offspring[0 : 2 * pairs : 2] = np.where(cross[:, None], child1, a)
    offspring[1 : 2 * pairs : 2] = np.where(cross[:, None], child2, b)
    crossed[0 : 2 * pairs : 2] = cross
    crossed[1 : 2 * pairs : 2] = cross
    return offspring, crossed


def nonuniform_delta(t: float, T: float, y: np.ndarray, r: np.ndarray, b: float) -> np.ndarray:
    """D(t, y) = y r (1 - t/T)^b (8.10): in [0, y], shrinking to 0 as t approaches T."""
    if not 0.0 <= t <= T or T <= 0:
        raise ValueError(f"need 0 <= t <= T and T > 0, got t={t}, T={T}")
    return np.asarray(y, dtype=float) * np.asarray(r, dtype=float) * (1.0 - t / T) ** b


def nonuniform_mutation(
    population: np.ndarray,
    box: SearchBox,
    t: float,
    T: float,
    rng: np.random.Generator,
    pm: float = 0.001,
    b: float = 3.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Non-uniform mutation (8.8)-(8.10) of every gene with probability ``pm``.

    A selected gene x_k (inside the box) becomes x_k + D(t, x_k^U - x_k) (8.8) or
    x_k - D(t, x_k - x_k^L) (8.9), each with probability 1/2, so it stays in
    [x_k^L, x_k^U]; t is the generation number (0 for the first bred), T the number
    of generations, b the degree of non-uniformity. Genes outside the box are first
    clipped into it when mutated. Returns the mutated population and the mask of
    mutated genes, both of shape (P, n).
    """
    x = np.array(population, dtype=float)
    mutate = rng.random(x.shape) < pm
    up = rng.random(x.shape) < 0.5
    r = rng.random(x.shape)
    inside = box.clip(x)
    raised = inside + nonuniform_delta(t, T, box.upper - inside, r, b)  # (8.8)
    lowered = inside - nonuniform_delta(t, T, inside - box.lower, r, b)  # (8.9)
    x = np.where(mutate, np.where(up, raised, lowered), x)
    return x, mutate
