"""The benchmark's vocabulary: scenario statuses and resolution levels, and the one rule
for printing a plugin's text on a terminal (:func:`inert`) (no numpy).

Modules that only need these names (parsing a config, reading a run's tables,
the CLI's summary) import them from here, without loading the model layer.

A :class:`Status` is a ``str``: ``Status.OK == "ok"``, and ``str()``, formatting
and JSON write its plain value, so that the tables hold the same strings
whichever side wrote them.
"""

from __future__ import annotations

import enum
import re

#: The resolution levels, in order: the level's unknown is the configuration q
#: (position), the joint rates qd (velocity) or the joint accelerations qdd
#: (acceleration).
LEVELS: tuple[str, ...] = ("position", "velocity", "acceleration")


class Status(str, enum.Enum):
    """How a scenario ended, as its summary's ``status`` column writes it.

    ``ok`` every step converged; ``unconverged`` some step did not converge (the
    run went on, and the step is in the data); ``infeasible`` (set by the
    framework's grading, :func:`rrbench.run.metrics.grade`) the scenario ran to the
    end but some recorded step failed a feasibility test. The others stopped the
    scenario at the step named in its reason (:data:`STOPPED`): ``error`` the
    plugin raised (or its worker died), ``diverged`` a non-finite or runaway
    solution, ``invalid`` an answer of the wrong type or shape, or a change to
    sealed code while it ran, ``timeout`` killed at its time limit.
    """

    OK = "ok"
    UNCONVERGED = "unconverged"
    INFEASIBLE = "infeasible"
    ERROR = "error"
    DIVERGED = "diverged"
    INVALID = "invalid"
    TIMEOUT = "timeout"

    # The plain value, on every Python version (3.12 formats a mixed-in enum as its name).
    __str__ = str.__str__
    __format__ = str.__format__


#: Statuses of scenarios that stopped before the end of their trajectory: their sums
#: cover part of it, and they are ranked below every scenario that ran to the end.
STOPPED: tuple[Status, ...] = (Status.ERROR, Status.DIVERGED, Status.INVALID, Status.TIMEOUT)
#: Statuses that are failures of the plugin or of the run, not results: the plugin
#: broke or hung. They are not cached (running again may give another answer) and
#: make ``rrbench run`` exit with status 1. ``diverged`` is a result.
FAILED: tuple[Status, ...] = (Status.ERROR, Status.INVALID, Status.TIMEOUT)


#: Characters a terminal would act on rather than show: the C0 controls but newline and
#: tab, DEL, the C1 controls (CSI among them) and the bidirectional overrides and
#: isolates (which reorder what is shown).
_ACTIVE = re.compile("[\x00-\x08\x0b-\x1f\x7f-\x9f\u202a-\u202e\u2066-\u2069]")


def inert(text: object) -> str:
    """``text`` (any value, as ``str``) safe to print on a terminal: every character of
    :data:`_ACTIVE` written as its Python escape (ESC as ``\\x1b``, U+202E as
    ``\\u202e``), so that a name or reason cannot move the cursor, recolour, retitle or
    clear the terminal, or reorder the line; newline and tab stay."""
    return _ACTIVE.sub(
        lambda m: repr(m.group())[1:-1], str.__str__(text) if isinstance(text, str) else str(text)
    )
