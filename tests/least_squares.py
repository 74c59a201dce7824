"""A valid method that optimises nothing: the positive control of the method tests.

u = A^+ b, the least-squares rates or accelerations of A u = b (exact tracking, no
objective), shared by the tests of the stepping loop (test_method) and of the kit
(test_testing_kit), whose hostile methods subclass it.
"""

from __future__ import annotations

import numpy as np

from rrbench.method import Method, StepResult
from rrbench.problem import StepProblem


class LeastSquares(Method):
    """Least-squares rates or accelerations of A u = b: exact tracking, no optimisation."""

    name = "test-least-squares-rates"
    levels = ("velocity", "acceleration")

    def step(self, problem: StepProblem) -> StepResult:
        u = np.linalg.lstsq(problem.A, problem.b, rcond=None)[0]
        return StepResult(u, converged=True, iterations=1)
