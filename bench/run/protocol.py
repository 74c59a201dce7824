"""What passes between the runner, an executor and a worker process.

- :class:`ScenarioTask` (a scenario to run, with its cache key) goes to an executor and
  on to a worker; :class:`ScenarioOutcome` (its step columns and summary) comes back;
- an :class:`Executor` runs tasks and reports their events to a :class:`Listener` (the
  runner's recorder), always in the calling thread;
- on a pipe, a message is framed as its length (8 bytes, big-endian) followed by its
  pickle (:func:`send_message`, :func:`receive_message`). A worker answers with the
  messages ``("ready", pid)``, ``("phase", name)``, ``("step", k, n)`` and
  ``("done", outcome)``.

This module imports neither an executor nor the runner, so that both can import it.
"""

from __future__ import annotations

import pickle
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import IO, TYPE_CHECKING, Any, ClassVar, Protocol

from rrbench.errors import RRBenchError

if TYPE_CHECKING:  # the command line imports the executors: keep them free of numpy
    import numpy as np

    from rrbench.run.config import Scenario


class ExecutorError(RRBenchError):
    """The executor itself cannot run (a worker that cannot start, an unreachable scheduler)."""


@dataclass(frozen=True)
class ScenarioTask:
    """One scenario to run: its position in the config, its cache key, where references go.

    ``plugin_modules`` are the modules that define the scenario's method and
    manipulator classes; a worker imports them before it looks the names up.
    ``sources`` are the source hashes the key was made of
    (:func:`rrbench.run.metrics.source_identity`), so that the worker does not hash them again.
    """

    index: int
    key: str
    scenario: Scenario
    reference_cache: str | None = None
    plugin_modules: tuple[str, ...] = ()
    sources: dict[str, str] | None = None
    #: Under ``--sandbox``: the scratch root beneath which the worker makes its own
    #: directory, the only place it may write (:func:`rrbench.run.sandbox.enter`); "" none.
    sandbox: str = ""


@dataclass
class ScenarioOutcome:
    """What running a scenario gave: its step columns and summary, and its wall time [s]."""

    index: int
    steps: dict[str, np.ndarray]
    summary: dict[str, Any]
    seconds: float
    worker: str = ""
    #: The mechanism's recorded motion, JSON values
    #: (:func:`rrbench.report.mechanism.motion_record`), which the report draws without
    #: building the model; None when there is none.
    motion: dict[str, Any] | None = None


class Listener(Protocol):
    """Receives the events of an execution, always in the calling thread."""

    def started(self, task: ScenarioTask) -> None: ...

    def stepped(self, task: ScenarioTask, step: int, steps: int) -> None: ...

    def finished(self, task: ScenarioTask, outcome: ScenarioOutcome) -> None: ...


class Executor:
    """Runs scenario tasks and reports their events to a :class:`Listener`."""

    name: ClassVar[str] = ""

    def execute(self, tasks: Sequence[ScenarioTask], listener: Listener) -> None:
        """Run every task; return when all have finished (each reported exactly once)."""
        raise NotImplementedError

    def describe(self) -> dict[str, Any]:
        """What ran the scenarios, for environment.json."""
        return {"name": self.name}

    def prepare(self) -> None:
        """Start what takes long to start (in the background), before the scenarios are known."""


_HEADER = struct.Struct(">Q")


def send_message(stream: IO[bytes], message: object) -> None:
    """Write ``message`` to ``stream``: its pickle's length (8 bytes, big-endian), then it."""
    data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(_HEADER.pack(len(data)) + data)
    stream.flush()


def _read_exact(stream: IO[bytes], size: int) -> bytes | None:
    """The next ``size`` bytes of ``stream``, or None if it ends first."""
    chunks, left = [], size
    while left:
        chunk = stream.read(left)
        if not chunk:
            return None
        chunks.append(chunk)
        left -= len(chunk)
    return b"".join(chunks)


def receive_message(stream: IO[bytes]) -> object | None:
    """The next framed message, or None at the end of the stream."""
    head = _read_exact(stream, _HEADER.size)
    if head is None:
        return None
    body = _read_exact(stream, _HEADER.unpack(head)[0])
    return None if body is None else pickle.loads(body)
