"""What passes between the runner, an executor and a worker process.

- :class:`ScenarioTask` (a scenario to run, with its cache key) goes to an executor and
  on to a worker; :class:`ScenarioOutcome` (its step columns and summary) comes back;
- an :class:`Executor` runs tasks and reports their events to a :class:`Listener` (the
  runner's recorder), always in the calling thread;
- on a pipe, a message is framed as its length (8 bytes, big-endian) followed by its
  pickle (:func:`send_message`, :func:`receive_message`). A worker answers with the
  messages ``("ready", pid)``, ``("phase", name)``, ``("step", k, n)`` and
  ``("done", outcome)``;
- what a worker sends is read with :func:`loads`, an unpickler that builds only data
  (numbers, strings, containers, numpy arrays, the records of this protocol): a plugin
  that writes its own bytes onto the channel can make the runner build no object of its
  choosing, let alone run code there.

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
    (:func:`rrbench.run.sources.source_identity`), so that the worker does not hash them again.
    """

    index: int
    key: str
    scenario: Scenario
    reference_cache: str | None = None
    plugin_modules: tuple[str, ...] = ()
    #: The method's resolved parameters (the grading reads its integrator and gain, and
    #: makes no method).
    method_params: tuple[tuple[str, Any], ...] = ()
    #: Third-party modules the grading must import: those of the scenario's model,
    #: objective and trajectory that are not the project's own.
    grading_modules: tuple[str, ...] = ()
    sources: dict[str, str] | None = None
    #: Under ``--sandbox``: the scratch root beneath which the worker makes its own
    #: directory, the only place it may write (:func:`rrbench.run.sandbox.enter`); "" none.
    sandbox: str = ""


@dataclass
class ScenarioOutcome:
    """What running a scenario gave: its step columns and summary, and its wall time [s].

    A worker's outcome carries the method's half (``method``, a
    :class:`~rrbench.run.scenario.MethodRun`) and no verdict; the grading's fills ``steps``
    and ``summary``. ``observed`` holds the wall and CPU times [s] of the method's process
    measured from outside it (``method_wall``, ``method_cpu``, ``setup_wall``).
    """

    index: int
    steps: dict[str, np.ndarray]
    summary: dict[str, Any]
    seconds: float
    worker: str = ""
    method: Any = None
    observed: dict[str, float] | None = None
    #: The mechanism's recorded motion, JSON values
    #: (:func:`rrbench.report.mechanism.motion_record`), which the report draws without
    #: building the model; None when there is none.
    motion: dict[str, Any] | None = None


@dataclass(frozen=True)
class GradeTask:
    """A method's run to grade: the scenario's task and the worker's outcome."""

    task: ScenarioTask
    outcome: ScenarioOutcome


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


#: The globals :func:`loads` may build: numpy arrays and scalars, and this protocol's records.
SAFE_GLOBALS = {
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy.core.numeric", "_frombuffer"),
    ("numpy._core.numeric", "_frombuffer"),
    ("copyreg", "_reconstructor"),
    ("builtins", "object"),
    ("builtins", "complex"),
    ("builtins", "frozenset"),
    ("builtins", "set"),
    ("builtins", "slice"),
    ("rrbench.core", "Status"),
    ("rrbench.method", "Resolution"),
    ("rrbench.run.scenario", "MethodRun"),
    ("rrbench.run.protocol", "ScenarioOutcome"),
}


class _DataUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        if (module, name) not in SAFE_GLOBALS:
            raise pickle.UnpicklingError(f"{module}.{name} is not data")
        return super().find_class(module, name)


def loads(data: bytes) -> object:
    """Unpickle ``data`` building only :data:`SAFE_GLOBALS` (pickle.UnpicklingError otherwise).

    A record built so may still hold fields of the wrong type or shape: the grading
    checks them (:func:`rrbench.run.integrity.record_findings`).
    """
    import io

    return _DataUnpickler(io.BytesIO(data)).load()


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


def receive_message(stream: IO[bytes], trusted: bool = False) -> object | None:
    """The next framed message, or None at the end of the stream.

    Read with :func:`loads` (data only), unless ``trusted``: a worker reading the tasks
    its runner sends."""
    head = _read_exact(stream, _HEADER.size)
    if head is None:
        return None
    body = _read_exact(stream, _HEADER.unpack(head)[0])
    if body is None:
        return None
    return pickle.loads(body) if trusted else loads(body)
