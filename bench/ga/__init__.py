"""The thesis's hybrid genetic algorithm (ch. 8): genetic operators and maturation by local search.

:mod:`rrbench.ga.operators` holds the encoding box and the genetic operators
(rank scaling, roulette selection, average crossover, non-uniform mutation);
:mod:`rrbench.ga.maturation` the problem a maturer solves and its record, and
:mod:`rrbench.ga.alag` and :mod:`rrbench.ga.msqp` the local constrained optimizers that
mature a raw chromosome into a local optimum (ALAG with Levenberg-Marquardt, and MSQP
with the damped BFGS update and a golden-section line search). The method plugin
that assembles them is ``methods/hybrid_ga.py`` (``hybrid-ga``).
"""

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

__all__ = [
    "Maturation",
    "NonlinearProgram",
    "SearchBox",
    "alag",
    "average_crossover",
    "msqp",
    "nonuniform_mutation",
    "rank_probabilities",
    "roulette_select",
]
