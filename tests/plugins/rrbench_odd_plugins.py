"""Odd but not always dishonest method plugins (tests/system/test_hostile_inputs.py).

One module registering several plugins, as a package of methods does: a method that
lazily sets a module-level global (honest), one that patches its sibling's class
(tampering), absurd counts, a ``str`` subclass as message and terminal escapes in its
texts.
"""

from __future__ import annotations

import contextlib

import _plugin_registration

from rrbench.method import METHODS, StepResult
from rrbench.methods.slsqp import SLSQP
from rrbench.params import Interval, Param
from rrbench.problem import StepProblem

#: Set on first use by LazyGlobal (an honest cache of the module's own).
_SOLVER_CACHE = None


class LazyGlobal(SLSQP):
    """SLSQP that builds a module-level cache on its first step."""

    name = "odd-lazy-global"
    parameters = dict(SLSQP.parameters)

    def step(self, problem: StepProblem) -> StepResult:
        global _SOLVER_CACHE
        if _SOLVER_CACHE is None:
            _SOLVER_CACHE = {"built at step": problem.step}
        return super().step(problem)


class Sibling(SLSQP):
    """Another plugin of the same module."""

    name = "odd-sibling"
    parameters = dict(SLSQP.parameters)


class PatchSibling(SLSQP):
    """Changes its sibling's class while it runs: tampering, module or not."""

    name = "odd-patch-sibling"
    parameters = dict(SLSQP.parameters)

    def step(self, problem: StepProblem) -> StepResult:
        Sibling.description = "patched"
        return super().step(problem)


class Counts(SLSQP):
    """Reports ``iterations`` (default 10**30) or ``evaluations`` out of any range."""

    name = "odd-counts"
    parameters = dict(
        SLSQP.parameters,
        iterations=Param(10**18, Interval(int)),  # any int: the framework must cope
        evaluations=Param(0, Interval(int)),
    )

    def step(self, problem: StepProblem) -> StepResult:
        out = super().step(problem)
        return StepResult(
            out.solution,
            out.converged,
            iterations=self.params["iterations"] * 10**12,
            evaluations=self.params["evaluations"],
        )


class Hostile(str):
    """A message whose every method but the plain text misbehaves."""

    def __len__(self) -> int:
        raise RuntimeError("len of a hostile message")

    def __getitem__(self, key):  # noqa: ANN001
        raise RuntimeError("slice of a hostile message")

    def __add__(self, other):  # noqa: ANN001
        raise RuntimeError("concatenation of a hostile message")

    def __str__(self) -> str:
        raise RuntimeError("str of a hostile message")

    def __reduce__(self):  # noqa: ANN204
        raise RuntimeError("pickle of a hostile message")


#: Terminal escapes: clear the screen, retitle the window, recolour, CSI, reorder.
ESCAPES = "\x1b[2J\x1b]0;owned\x07\x1b[31mred\x9b0m\u202etxt"


class OddMessage(SLSQP):
    """SLSQP whose message is a hostile ``str`` subclass holding terminal escapes."""

    name = "odd-message"
    parameters = dict(SLSQP.parameters)

    def step(self, problem: StepProblem) -> StepResult:
        out = super().step(problem)
        return StepResult(out.solution, out.converged, message=Hostile(f"said {ESCAPES}"))


class Escapes(SLSQP):
    """Raises an error whose text holds terminal escapes."""

    name = "odd-escapes"
    parameters = dict(SLSQP.parameters)

    def step(self, problem: StepProblem) -> StepResult:
        raise RuntimeError(f"failed {ESCAPES}")


PLUGINS = (LazyGlobal, Sibling, PatchSibling, Counts, OddMessage, Escapes)
for _cls in PLUGINS:
    METHODS.register(_cls)


def registered() -> contextlib.AbstractContextManager[None]:
    """Register the odd plugins for the duration of a ``with`` block."""
    return _plugin_registration.registered(PLUGINS)
