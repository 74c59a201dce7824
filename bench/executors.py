"""Where the scenarios of a run execute: this process, local worker processes, or a Dask cluster.

Executors (``rrbench run --executor NAME``):

- ``processes`` (the default of ``rrbench run``): a pool of worker processes,
  one per core unless ``--workers`` says otherwise;
- ``serial``: one worker process, the scenarios one after another in config order;
- ``dask``: a Dask distributed cluster (``--scheduler tcp://HOST:PORT``; without an
  address, a local cluster on the loopback interface); each Dask task runs its
  scenario in a worker process of its own, under the same timeout. Needs the
  optional dependency ``pip install 'rrbench[dask]'``;
- ``inline``: in the calling process, with no worker and no hard timeout (the
  method loop checks the timeout between steps only). For a debugger or a
  profiler, and for tests that patch plugins in memory; the default of the
  Python API :func:`bench.runner.run`.

A worker process runs one scenario at a time and answers with progress and
the scenario's step columns and summary over a private channel (its standard
output goes to standard error, so a plugin that prints cannot corrupt the
exchange). Local workers are forks of a multiprocessing fork server that loaded
the framework, numpy and the solver libraries once, so N workers, or the
replacement of a killed one, start in milliseconds; in a Dask worker (a
daemonic process) they are fresh interpreters started with ``subprocess``. A
worker takes the parent's ``sys.path`` (a local executor's), imports the
modules that registered the scenario's plugins and those named in
``RRBENCH_PLUGIN_MODULES`` (comma-separated), so a plugin registered from any
importable module runs there. As with multiprocessing, a script that calls
:func:`bench.runner.run` with a worker executor needs the
``if __name__ == "__main__":`` guard. BLAS thread pools are limited to one
thread per worker (``OMP_NUM_THREADS`` and friends, unless set): the workers do
not oversubscribe the cores, and since the thread count changes the last bits
of a linear solve, every executor computes the same numbers (``rrbench run``
sets the same for an inline run).

Timeouts: a scenario with ``timeout`` T [s] gives its method loop T seconds
(checked between steps, keeping the steps done); a worker still in the method
``T + kill_grace(T)`` seconds after the loop began (a step that does not return)
is killed, the scenario is recorded as ``timeout``, and a fresh worker takes
its place. The set-up before it (building the model, which may derive and
compile its code on a first run, closing the start state) and the framework's
grading after it (metrics, optimality gaps against a reference) have limits of
their own, the same T each, so that neither a first derivation nor a slow
reference turns a method's run into a timeout.
A worker that dies (a crash in compiled code, ``os._exit``) records its
scenario as ``error``. The run goes on either way.

Results are the same, bit for bit except the timing columns, whichever executor
ran them: a scenario is a pure function of its description and seed, and the
parent writes every file.
"""

from __future__ import annotations

import importlib
import os
import pickle
import queue
import signal
import struct
import subprocess
import sys
import threading
import time
import warnings
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, ClassVar, Protocol

from bench.errors import ConfigError, RRBenchError

if TYPE_CHECKING:  # the command line imports this module: keep it free of numpy
    import numpy as np

    from bench.config import Scenario

#: Names accepted by ``--executor``, in the order ``--help`` lists them.
EXECUTORS = ("processes", "serial", "dask", "inline")
DEFAULT_EXECUTOR = "processes"
#: Environment variable naming extra plugin modules (comma-separated) for every process.
PLUGIN_MODULES_ENV = "RRBENCH_PLUGIN_MODULES"
#: BLAS and OpenMP thread pools of a worker: one thread each, unless the user set them.
THREAD_VARIABLES = (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
    "NUMEXPR_NUM_THREADS",
)
#: Imported by a worker before it takes a scenario: the framework's grading and the
#: solver libraries that methods import inside ``step``, whose first import would
#: otherwise be timed as part of the first step of the worker's first scenario.
WARM_IMPORTS = ("bench.metrics", "bench.reference", "scipy.optimize", "scipy.linalg", "cvxpy")
#: Seconds between two progress messages of a worker.
PROGRESS_INTERVAL = 0.1
#: Seconds a worker is given to start (import the framework and discover plugins).
STARTUP_TIMEOUT = 120.0


class ExecutorError(RRBenchError):
    """The executor itself cannot run (a worker that cannot start, an unreachable scheduler)."""


def kill_grace(timeout: float) -> float:
    """Seconds past a scenario's timeout before its worker is killed: max(1 s, 5 % of it).

    The margin lets a method loop that stopped at its timeout between steps hand
    back the steps it did; only a worker that is still busy after it is killed.
    """
    return max(1.0, 0.05 * timeout)


@dataclass(frozen=True)
class ScenarioTask:
    """One scenario to run: its position in the config, its cache key, where references go.

    ``plugin_modules`` are the modules that define the scenario's method and
    manipulator classes; a worker imports them before it looks the names up.
    """

    index: int
    key: str
    scenario: Scenario
    reference_cache: str | None = None
    plugin_modules: tuple[str, ...] = ()


@dataclass
class ScenarioOutcome:
    """What running a scenario gave: its step columns and summary, and its wall time [s]."""

    index: int
    steps: dict[str, np.ndarray]
    summary: dict[str, Any]
    seconds: float
    worker: str = ""


class Listener(Protocol):
    """Receives the events of an execution, always in the calling thread."""

    def started(self, task: ScenarioTask) -> None: ...

    def stepped(self, task: ScenarioTask, step: int, steps: int) -> None: ...

    def finished(self, task: ScenarioTask, outcome: ScenarioOutcome) -> None: ...


# -- running one scenario (in whichever process) -----------------------------------------


def import_plugin_modules(names: Iterable[str] | None = None) -> dict[str, str]:
    """Import plugin modules: ``names``, or those of ``RRBENCH_PLUGIN_MODULES`` when None.

    Importing a plugin module registers its plugins. Returns the modules that failed
    to import with the reason (they are skipped with a warning, as the registry
    skips a broken plugin module).
    """
    if names is None:
        names = [n.strip() for n in os.environ.get(PLUGIN_MODULES_ENV, "").split(",")]
    failed: dict[str, str] = {}
    for name in names:
        if not name or name == "__main__" or name in sys.modules:
            continue
        try:
            importlib.import_module(name)
        except Exception as exc:
            failed[name] = f"{type(exc).__name__}: {exc}"
            warnings.warn(
                f"skipping plugin module '{name}': {failed[name]}", RuntimeWarning, stacklevel=2
            )
    return failed


def plugin_modules(scenario: Scenario) -> tuple[str, ...]:
    """Modules defining the method, manipulator, objective and trajectory of ``scenario``."""
    from bench.manipulator import MANIPULATORS
    from bench.method import METHODS
    from bench.objectives import OBJECTIVES
    from bench.trajectory import TRAJECTORIES

    classes = (
        METHODS.get(scenario.method.split("[")[0]),
        MANIPULATORS.get(scenario.manipulator.split("[")[0]),
        OBJECTIVES.get(scenario.objective.split("[")[0]),
        TRAJECTORIES.get(scenario.trajectory.split("[")[0]),
    )
    return tuple(dict.fromkeys(cls.__module__ for cls in classes))


def execute_task(
    task: ScenarioTask,
    on_step: Callable[[int, int], None] | None = None,
    on_phase: Callable[[str], None] | None = None,
) -> ScenarioOutcome:
    """Run ``task`` in this process (never raises for a failing plugin)."""
    from bench import runner

    tic = time.perf_counter()
    cache = Path(task.reference_cache) if task.reference_cache else None
    extra = {} if on_phase is None else {"on_phase": on_phase}
    steps, summary = runner.run_scenario(task.scenario, on_step, reference_cache=cache, **extra)
    return ScenarioOutcome(task.index, steps, summary, time.perf_counter() - tic)


def _timeout_outcome(
    task: ScenarioTask, seconds: float, worker: str, phase: str = "method"
) -> ScenarioOutcome:
    limit = task.scenario.timeout
    what = {
        "setup": "setting the scenario up (building the model, closing the start) did not end",
        "method": "the method was still running (a step that does not return)",
        "grading": "the method finished, but grading it against the reference did not end",
    }[phase]
    reason = f"killed after {seconds:.1f} s (timeout {limit:g} s): {what}"
    summary = {"status": "timeout", "reason": reason, "total_time": seconds}
    return ScenarioOutcome(task.index, {}, summary, seconds, worker)


def _died_outcome(
    task: ScenarioTask, seconds: float, code: int | None, worker: str
) -> ScenarioOutcome:
    how = f"killed by signal {-code}" if code is not None and code < 0 else f"exit code {code}"
    summary = {
        "status": "error",
        "reason": f"worker process died during the scenario ({how})",
        "total_time": seconds,
    }
    return ScenarioOutcome(task.index, {}, summary, seconds, worker)


# -- worker processes ------------------------------------------------------------------------

_HEADER = struct.Struct(">Q")

#: First lines of a worker started as a subprocess: read the parent's sys.path
#: (one frame on standard input), then run the worker loop.
_BOOTSTRAP = (
    "import os, pickle, struct, sys\n"
    "_f = os.fdopen(os.dup(0), 'rb')\n"
    "_n = struct.unpack('>Q', _f.read(8))[0]\n"
    "sys.path[:] = pickle.loads(_f.read(_n)) or sys.path\n"
    "from bench.executors import subprocess_worker_main\n"
    "subprocess_worker_main(_f)\n"
)


def _send(stream: IO[bytes], message: object) -> None:
    data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(_HEADER.pack(len(data)) + data)
    stream.flush()


def _read_exact(stream: IO[bytes], size: int) -> bytes | None:
    chunks, left = [], size
    while left:
        chunk = stream.read(left)
        if not chunk:
            return None
        chunks.append(chunk)
        left -= len(chunk)
    return b"".join(chunks)


def _receive(stream: IO[bytes]) -> object | None:
    """The next framed message, or None at the end of the stream."""
    head = _read_exact(stream, _HEADER.size)
    if head is None:
        return None
    body = _read_exact(stream, _HEADER.unpack(head)[0])
    return None if body is None else pickle.loads(body)


def worker_environment() -> dict[str, str]:
    """The environment of a worker process: this one's, with one BLAS thread unless set."""
    env = dict(os.environ)
    for name in THREAD_VARIABLES:
        env.setdefault(name, "1")
    return env


def _watch_parent(parent: int) -> None:
    """Exit when the parent is gone (a worker must not outlive a killed run)."""
    while True:
        time.sleep(0.5)
        if os.getppid() != parent:
            os._exit(3)


def _worker_loop(
    receive: Callable[[], object | None], send: Callable[[object], None], parent: int
) -> None:
    """Receive a task, run it, answer; return at the end of the input.

    Standard output must already point at standard error: whatever a plugin prints
    goes to the terminal, and the answers travel on a private channel.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides what an interrupt stops
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()
    warnings.filterwarnings("ignore", message="skipping .* plugin", category=RuntimeWarning)
    import_plugin_modules()
    from bench.manipulator import MANIPULATORS
    from bench.method import METHODS
    from bench.objectives import OBJECTIVES
    from bench.trajectory import TRAJECTORIES

    for registry in (METHODS, MANIPULATORS, OBJECTIVES, TRAJECTORIES):
        registry.names()  # discover now, so that no scenario's clock counts it
    for name in WARM_IMPORTS:
        try:
            importlib.import_module(name)
        except ImportError:
            pass

    send(("ready", os.getpid()))
    while True:
        task = receive()
        if task is None:
            return
        assert isinstance(task, ScenarioTask)
        last = [0.0]

        def on_step(k: int, n: int, last: list[float] = last) -> None:
            now = time.perf_counter()
            if now - last[0] >= PROGRESS_INTERVAL or k == n:
                last[0] = now
                send(("step", k, n))

        tic = time.perf_counter()
        try:
            import_plugin_modules(task.plugin_modules)
            outcome = execute_task(task, on_step, lambda phase: send(("phase", phase)))
            pickle.dumps(outcome)  # an unpicklable summary is a plugin bug, reported below
        except Exception as exc:
            summary = {
                "status": "error",
                "reason": f"worker: {type(exc).__name__}: {exc}",
                "total_time": time.perf_counter() - tic,
            }
            outcome = ScenarioOutcome(task.index, {}, summary, time.perf_counter() - tic)
        outcome.worker = f"pid {os.getpid()}"
        send(("done", outcome))


def subprocess_worker_main(inbox: IO[bytes]) -> None:
    """Entry point of a worker started as ``python -c _BOOTSTRAP`` (see :class:`WorkerProcess`)."""
    outbox = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    devnull = os.open(os.devnull, os.O_RDONLY)
    os.dup2(devnull, 0)  # a plugin that reads stdin must not eat the tasks
    os.close(devnull)
    _worker_loop(lambda: _receive(inbox), lambda m: _send(outbox, m), os.getppid())


def _forked_worker_main(tasks: Any, answers: Any, sys_path: list[str]) -> None:
    """Entry point of a worker forked by the fork server (see :class:`WorkerProcess`)."""

    def receive() -> object | None:
        try:
            return tasks.recv()
        except (EOFError, OSError):
            return None

    sys.path[:] = sys_path
    sys.stdout.flush()
    os.dup2(2, 1)
    _worker_loop(receive, answers.send, os.getppid())


_FORKSERVER_LOCK = threading.Lock()


def _fork_context() -> Any:
    """The multiprocessing fork-server context, its server started with the framework loaded.

    The server imports the framework, numpy and the solver libraries once, with
    one BLAS thread; a new worker is a fork of it, ready in milliseconds, so
    replacing a killed worker costs nothing and N workers start as fast as one.
    None where fork servers do not exist (Windows): workers are then subprocesses.
    """
    import multiprocessing

    if "forkserver" not in multiprocessing.get_all_start_methods():
        return None
    ctx = multiprocessing.get_context("forkserver")
    with _FORKSERVER_LOCK:
        from multiprocessing import forkserver

        if forkserver._forkserver._forkserver_pid is None:
            ctx.set_forkserver_preload(["bench.executors", "bench.runner", *WARM_IMPORTS])
            saved = {name: os.environ.get(name) for name in THREAD_VARIABLES}
            os.environ.update(
                {k: v for k, v in worker_environment().items() if k in THREAD_VARIABLES}
            )
            try:
                forkserver.ensure_running()
            finally:
                for name, value in saved.items():
                    if value is None:
                        os.environ.pop(name, None)
                    else:
                        os.environ[name] = value
    return ctx


class WorkerProcess:
    """A worker process; its answers are put on ``events`` as ``(worker, message)``.

    The message None means the process ended. ``forked`` workers come from the
    fork server of this process (local executors); the others are fresh
    interpreters (``subprocess``), which a daemonic process such as a Dask worker
    may start.
    """

    def __init__(
        self, events: queue.Queue, sys_path: Sequence[str] | None = None, forked: bool = True
    ) -> None:
        self.events = events
        self.ready = False
        self.task: ScenarioTask | None = None
        self.sent_at = 0.0
        self.clock = 0.0  # start of the current task's timed phase
        self.phase = "setup"
        self.spawned_at = time.monotonic()
        ctx = _fork_context() if forked else None
        path = list(sys_path) if sys_path is not None else list(sys.path)
        if ctx is not None:
            tasks_r, tasks_w = ctx.Pipe(duplex=False)
            answers_r, answers_w = ctx.Pipe(duplex=False)
            self.proc: Any = ctx.Process(
                target=_forked_worker_main, args=(tasks_r, answers_w, path)
            )
            self.proc.start()
            tasks_r.close()
            answers_w.close()
            self._tasks = tasks_w
            self.pid = self.proc.pid
            reader = threading.Thread(target=self._read_connection, args=(answers_r,))
        else:
            self.proc = subprocess.Popen(
                [sys.executable, "-c", _BOOTSTRAP],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                env=worker_environment(),
            )
            assert self.proc.stdin is not None and self.proc.stdout is not None
            self._tasks = self.proc.stdin
            self.pid = self.proc.pid
            _send(self._tasks, path)
            reader = threading.Thread(target=self._read_stream, args=(self.proc.stdout,))
        self.name = f"pid {self.pid}"
        reader.daemon = True
        reader.start()

    def _read_stream(self, stream: IO[bytes]) -> None:
        try:
            while True:
                try:
                    message = _receive(stream)
                except (OSError, EOFError, pickle.UnpicklingError):
                    message = None
                self.events.put((self, message))
                if message is None:
                    return
        finally:
            stream.close()

    def _read_connection(self, connection: Any) -> None:
        try:
            while True:
                try:
                    message = connection.recv()
                except (OSError, EOFError, pickle.UnpicklingError):
                    message = None
                self.events.put((self, message))
                if message is None:
                    return
        finally:
            connection.close()

    def submit(self, task: ScenarioTask) -> None:
        self.task = task
        self.sent_at = self.clock = time.monotonic()
        self.phase = "setup"
        if isinstance(self.proc, subprocess.Popen):
            _send(self._tasks, task)
        else:
            self._tasks.send(task)

    def deadline(self) -> float:
        """Monotonic time at which the current task is overdue (inf without a timeout)."""
        if self.task is None:
            return self.spawned_at + STARTUP_TIMEOUT if not self.ready else float("inf")
        limit = self.task.scenario.timeout
        if limit is None:
            return float("inf")
        return self.clock + limit + kill_grace(limit)

    def note(self, message: tuple) -> ScenarioOutcome | None:
        """Take in a message about the current task; the outcome if it is the answer."""
        if message[0] == "phase":
            self.phase, self.clock = message[1], time.monotonic()
        elif message[0] == "done":
            self.task = None
            return message[1]
        return None

    def overdue(self) -> ScenarioOutcome:
        """Kill the process: its task overran; the task's ``timeout`` outcome."""
        assert self.task is not None
        self.kill()
        seconds = time.monotonic() - self.sent_at
        return _timeout_outcome(self.task, seconds, self.name, self.phase)

    def exit_code(self) -> int | None:
        """Wait for the process to end; its exit code (negative: killed by that signal)."""
        if isinstance(self.proc, subprocess.Popen):
            return self.proc.wait()
        self.proc.join()
        return self.proc.exitcode

    def kill(self) -> None:
        """Kill the process now (SIGKILL) and reap it."""
        try:
            self.proc.kill()
        except (OSError, ValueError):
            pass  # already gone
        self.exit_code()

    def close(self, wait: float = 5.0) -> None:
        """Ask the process to exit (end of its input), killing it if it does not."""
        try:
            self._tasks.close()
        except OSError:
            pass
        if isinstance(self.proc, subprocess.Popen):
            try:
                self.proc.wait(timeout=wait)
            except subprocess.TimeoutExpired:
                self.kill()
        else:
            self.proc.join(wait)
            if self.proc.exitcode is None:
                self.kill()


# -- executors -------------------------------------------------------------------------------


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


class InlineExecutor(Executor):
    """In the calling process, one scenario after another; no hard timeout."""

    name = "inline"

    def execute(self, tasks: Sequence[ScenarioTask], listener: Listener) -> None:
        for task in tasks:
            listener.started(task)
            outcome = execute_task(task, lambda k, n, task=task: listener.stepped(task, k, n))
            outcome.worker = "inline"
            listener.finished(task, outcome)


@dataclass
class ProcessExecutor(Executor):
    """A pool of ``workers`` worker processes; a hung or dead worker is replaced."""

    workers: int = field(default_factory=lambda: os.cpu_count() or 1)
    name: ClassVar[str] = "processes"

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "workers": self.workers}

    def prepare(self) -> None:
        _fork_context()  # the fork server loads the framework while the config is read

    def execute(self, tasks: Sequence[ScenarioTask], listener: Listener) -> None:
        pending = deque(tasks)
        if not pending:
            return
        events: queue.Queue = queue.Queue()
        pool: list[WorkerProcess] = []
        failed_starts = 0

        def spawn() -> None:
            pool.append(WorkerProcess(events, sys.path))

        try:
            for _ in range(min(self.workers, len(pending))):
                spawn()
            while pending or any(w.task is not None for w in pool):
                for worker in pool:
                    if worker.ready and worker.task is None and pending:
                        task = pending.popleft()
                        worker.submit(task)
                        listener.started(task)
                now = time.monotonic()
                wait = min([w.deadline() for w in pool] + [now + 0.5]) - now
                try:
                    worker, message = events.get(timeout=max(wait, 0.0))
                except queue.Empty:
                    worker, message = None, None
                if worker is not None and worker in pool:
                    if message is None:  # the process ended
                        pool.remove(worker)
                        code = worker.exit_code()
                        if worker.task is not None:
                            seconds = time.monotonic() - worker.sent_at
                            listener.finished(
                                worker.task, _died_outcome(worker.task, seconds, code, worker.name)
                            )
                        elif not worker.ready:
                            failed_starts += 1
                            if failed_starts >= 3:
                                raise ExecutorError(
                                    f"worker processes exit before they are ready (exit code "
                                    f"{code}); see the messages above"
                                )
                        if pending:
                            spawn()
                    elif message[0] == "ready":
                        worker.ready = True
                    elif message[0] == "step" and worker.task is not None:
                        listener.stepped(worker.task, message[1], message[2])
                    elif worker.task is not None:
                        task = worker.task
                        outcome = worker.note(message)
                        if outcome is not None:
                            listener.finished(task, outcome)
                now = time.monotonic()
                for worker in list(pool):
                    if worker.deadline() <= now:
                        pool.remove(worker)
                        if worker.task is not None:
                            listener.finished(worker.task, worker.overdue())
                        else:
                            worker.kill()
                            raise ExecutorError(
                                f"a worker process did not start within {STARTUP_TIMEOUT:g} s"
                            )
                        if pending:
                            spawn()
        finally:
            for worker in pool:
                if worker.task is not None:
                    worker.kill()  # interrupted: do not wait for a scenario nobody will record
                else:
                    worker.close()


@dataclass
class SerialExecutor(ProcessExecutor):
    """One worker process: the scenarios one after another, in config order."""

    workers: int = 1
    name: ClassVar[str] = "serial"

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "workers": 1}


def run_in_worker(task: ScenarioTask, sys_path: Sequence[str] | None = None) -> ScenarioOutcome:
    """Run ``task`` in a worker process of this process's pool and wait for it (blocking).

    Used by the Dask executor inside a Dask worker: idle worker processes are kept
    for the next task; one that overruns the timeout is killed and dropped.
    """
    events: queue.Queue = queue.Queue()
    with _LOCAL_LOCK:
        worker = _LOCAL_IDLE.pop() if _LOCAL_IDLE else None
    if worker is None or worker.proc.poll() is not None:
        worker = WorkerProcess(events, sys_path, forked=False)
    worker.events = events
    while not worker.ready:
        try:
            _, message = events.get(timeout=max(worker.deadline() - time.monotonic(), 0.0))
        except queue.Empty:
            worker.kill()
            raise ExecutorError(
                f"a worker process did not start within {STARTUP_TIMEOUT:g} s"
            ) from None
        if message is None:
            raise ExecutorError(f"a worker process exited (code {worker.exit_code()}) at start")
        worker.ready = message[0] == "ready"
    worker.submit(task)
    while True:
        try:
            _, message = events.get(timeout=max(worker.deadline() - time.monotonic(), 0.0))
        except queue.Empty:
            return worker.overdue()
        if message is None:
            code = worker.exit_code()
            return _died_outcome(task, time.monotonic() - worker.sent_at, code, worker.name)
        outcome = worker.note(message)
        if outcome is not None:
            with _LOCAL_LOCK:
                _LOCAL_IDLE.append(worker)
            return outcome


_LOCAL_LOCK = threading.Lock()
_LOCAL_IDLE: list[WorkerProcess] = []


def _dask_run(task: ScenarioTask) -> ScenarioOutcome:
    """The function a Dask worker runs for one scenario (importable by reference)."""
    import socket

    outcome = run_in_worker(task, sys.path)
    outcome.worker = f"{socket.gethostname()} {outcome.worker}"
    return outcome


@dataclass
class DaskExecutor(Executor):
    """Scenarios as tasks of a Dask distributed cluster (``scheduler``: its address).

    Without an address, a local cluster of ``workers`` processes is started on
    the loopback interface for the run. Progress is reported per scenario.
    """

    scheduler: str | None = None
    workers: int | None = None
    name: ClassVar[str] = "dask"

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "scheduler": self.scheduler, "workers": self.workers}

    def execute(self, tasks: Sequence[ScenarioTask], listener: Listener) -> None:
        if not tasks:
            return
        try:
            from distributed import Client, LocalCluster, as_completed
        except ImportError:
            raise ExecutorError(
                "the dask executor needs Dask distributed: pip install 'rrbench[dask]'"
            ) from None
        cluster = None
        try:
            if self.scheduler is None:
                cluster = LocalCluster(
                    n_workers=self.workers or os.cpu_count() or 1,
                    threads_per_worker=1,
                    processes=True,
                    host="127.0.0.1",
                    dashboard_address=None,
                )
                client = Client(cluster)
            else:
                client = Client(self.scheduler, timeout=30)
        except OSError as exc:
            if cluster is not None:
                cluster.close()
            raise ExecutorError(
                f"cannot reach the Dask scheduler {self.scheduler}: {exc}"
            ) from None
        by_future = {}
        try:
            for task in tasks:
                future = client.submit(_dask_run, task, pure=False, retries=0)
                by_future[future] = task
            for future in as_completed(list(by_future)):
                task = by_future[future]
                try:
                    outcome = future.result()
                except Exception as exc:  # a lost Dask worker, a task that could not run
                    summary = {"status": "error", "reason": f"dask: {type(exc).__name__}: {exc}"}
                    outcome = ScenarioOutcome(task.index, {}, summary, 0.0, "dask")
                listener.started(task)
                listener.finished(task, outcome)
        finally:
            for future in by_future:
                future.cancel()
            client.close()
            if cluster is not None:
                cluster.close()


def make_executor(
    name: str | None = None, workers: int | None = None, scheduler: str | None = None
) -> Executor:
    """The executor called ``name`` (default ``processes``); ConfigError for a bad option."""
    name = name or DEFAULT_EXECUTOR
    if name not in EXECUTORS:
        raise ConfigError("--executor", f"unknown executor {name!r}", accepted=EXECUTORS)
    if workers is not None and (
        isinstance(workers, bool) or not isinstance(workers, int) or workers < 1
    ):
        raise ConfigError("--workers", f"expected a positive number of workers, got {workers!r}")
    if scheduler is not None and name != "dask":
        raise ConfigError("--scheduler", "a scheduler address is for --executor dask only")
    if name == "inline":
        return InlineExecutor()
    if name == "serial":
        return SerialExecutor()
    if name == "processes":
        return ProcessExecutor(workers or os.cpu_count() or 1)
    return DaskExecutor(scheduler, workers)
