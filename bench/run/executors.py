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
  Python API :func:`bench.run.runner.run`.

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
:func:`bench.run.runner.run` with a worker executor needs the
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

from bench.core import Status
from bench.errors import ConfigError, RRBenchError

if TYPE_CHECKING:  # the command line imports this module: keep it free of numpy
    import numpy as np

    from bench.run.config import Scenario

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
WARM_IMPORTS = (
    "bench.run.metrics",
    "bench.run.reference",
    "scipy.optimize",
    "scipy.linalg",
    "cvxpy",
)
#: Seconds between two progress messages of a worker.
PROGRESS_INTERVAL = 0.1
#: Seconds a worker is given to start (import the framework and discover plugins).
STARTUP_TIMEOUT = 120.0
#: Seconds to connect to a Dask scheduler before the run gives up.
SCHEDULER_TIMEOUT = 3.0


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
        except KeyboardInterrupt:
            raise
        except BaseException as exc:  # SystemExit at import too: skipped, not fatal
            failed[name] = _describe_exception(exc)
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
        METHODS.class_of(scenario.method),
        MANIPULATORS.class_of(scenario.manipulator),
        OBJECTIVES.class_of(scenario.objective),
        TRAJECTORIES.class_of(scenario.trajectory),
    )
    return tuple(dict.fromkeys(cls.__module__ for cls in classes))


#: Symbols that set and get the thread count of the OpenBLAS builds numpy and scipy load.
_BLAS_THREADS = (
    ("scipy_openblas_set_num_threads64_", "scipy_openblas_get_num_threads64_"),
    ("scipy_openblas_set_num_threads", "scipy_openblas_get_num_threads"),
    ("openblas_set_num_threads64_", "openblas_get_num_threads64_"),
    ("openblas_set_num_threads", "openblas_get_num_threads"),
)


def _blas_libraries() -> list[tuple[Any, Any]]:
    """(set, get) thread-count functions of every OpenBLAS loaded in this process (Linux)."""
    import ctypes

    try:
        with open("/proc/self/maps") as maps:
            paths = {line.split()[-1] for line in maps if "openblas" in line.lower()}
    except OSError:
        return []
    found = []
    for path in sorted(paths):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for set_name, get_name in _BLAS_THREADS:
            if hasattr(lib, set_name) and hasattr(lib, get_name):
                found.append((getattr(lib, set_name), getattr(lib, get_name)))
                break
    return found


class ProcessState:
    """The process-wide state a plugin can change and a result can depend on.

    Captured once (:meth:`capture`, before the first scenario of a process) and
    put back before every scenario (:meth:`restore`): numpy's floating-point error
    state and handler, the warning filters, the global random generators
    (``random`` and ``numpy.random``, seeded 0), the BLAS thread count and the
    working directory. So a scenario's result never depends on what ran before
    it in the same process (``np.seterr(all="raise")`` in a plugin does not reach
    the next scenario), on any executor. Restoring costs microseconds; a fresh
    worker per scenario would cost a fork and the plugin discovery each time.
    """

    def __init__(self) -> None:
        import numpy as np

        self.errstate = np.geterr()
        self.errcall = np.geterrcall()
        self.filters = list(warnings.filters)
        self.blas = [(set_, get()) for set_, get in _blas_libraries()]
        self.cwd = os.getcwd()

    def restore(self) -> None:
        import random

        import numpy as np

        np.seterr(**self.errstate)
        np.seterrcall(self.errcall)
        warnings.filters[:] = self.filters
        getattr(warnings, "_filters_mutated", lambda: None)()
        random.seed(0)
        np.random.seed(0)
        for set_, threads in self.blas:
            set_(threads)
        try:
            os.chdir(self.cwd)
        except OSError:
            pass


_STATE: ProcessState | None = None


def reset_process_state() -> None:
    """Put back the process state captured before this process's first scenario."""
    global _STATE
    if _STATE is None:
        _STATE = ProcessState()
    _STATE.restore()


def execute_task(
    task: ScenarioTask,
    on_step: Callable[[int, int], None] | None = None,
    on_phase: Callable[[str], None] | None = None,
) -> ScenarioOutcome:
    """Run ``task`` in this process, from the process's first state (never raises for a
    failing plugin)."""
    from bench.run import scenario

    reset_process_state()
    tic = time.perf_counter()
    cache = Path(task.reference_cache) if task.reference_cache else None
    extra = {} if on_phase is None else {"on_phase": on_phase}
    try:
        steps, summary = scenario.run_scenario(
            task.scenario, on_step, reference_cache=cache, **extra
        )
    finally:
        if _STATE is not None:
            _STATE.restore()  # the caller of an inline run gets its own state back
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
    summary = {"status": Status.TIMEOUT, "reason": reason, "total_time": seconds}
    return ScenarioOutcome(task.index, {}, summary, seconds, worker)


def _describe_exception(exc: BaseException) -> str:
    """``Type: message``, safe for an exception whose ``str()`` itself raises."""
    try:
        text = str(exc)
    except Exception:
        text = "(its message cannot be printed)"
    if isinstance(exc, SystemExit):
        return f"the plugin called sys.exit({exc.code!r}) (SystemExit)"
    if isinstance(exc, KeyboardInterrupt):
        return "the plugin raised KeyboardInterrupt"
    return f"{type(exc).__name__}: {text}"


def _died_outcome(
    task: ScenarioTask,
    seconds: float,
    code: int | None,
    worker: str,
    phase: str = "method",
    step: int | None = None,
) -> ScenarioOutcome:
    if code is not None and code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        how = f"killed by {name}"
        if -code in (signal.SIGSEGV, signal.SIGBUS, signal.SIGILL, signal.SIGFPE, signal.SIGABRT):
            how += ": a crash in compiled code"
        elif -code == signal.SIGKILL:
            how += " (from outside the run: out of memory, or a user)"
    else:
        how = f"exit code {code}: the plugin called os._exit, or compiled code exited"
    where = {"setup": "setting the scenario up", "grading": "grading the method's answer"}.get(
        phase, "the method's loop" + (f", after step {step}" if step else "")
    )
    summary = {
        "status": Status.ERROR,
        "reason": f"worker process died during {where} ({how})",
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
    "from bench.run.executors import subprocess_worker_main\n"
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


#: Seconds between two looks of a worker's reaper at the run and at its worker.
REAPER_INTERVAL = 0.2
_PR_SET_PDEATHSIG = 1


def _start_time(pid: int) -> str | None:
    """The start time of process ``pid`` (Linux: field 22 of /proc/PID/stat), None if gone.

    A zombie (a killed run not yet reaped by its shell) counts as gone. Where /proc
    does not exist, "" for a live process (``os.kill(pid, 0)``).
    """
    try:
        with open(f"/proc/{pid}/stat", "rb") as stat:
            fields = stat.read().rsplit(b")", 1)[1].split()
    except FileNotFoundError:
        return None
    except OSError:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return None
        except PermissionError:
            pass
        return ""
    if fields[0] in (b"Z", b"X"):
        return None
    return fields[19].decode()


def _die_with_parent() -> None:
    """Linux: have the kernel send SIGKILL to this process when its parent dies."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):  # pragma: no cover - no prctl in this libc
        pass


def _isolate(owner: int) -> None:
    """Make this worker the leader of a process group of its own, watched by a reaper.

    The worker's group holds the worker, every process a plugin starts (unless it
    leaves the group on purpose) and the reaper: a small forked process that looks
    every ``REAPER_INTERVAL`` s at ``owner`` (the run that started the worker, not
    the fork server in between) and at the worker, and kills the whole group with
    SIGKILL as soon as either is gone. It needs neither the worker's interpreter
    (a plugin that hangs holding the GIL cannot stop it) nor the fork server, so
    neither a SIGKILL of the run nor a worker that dies leaves a process behind;
    the run kills the same group at a timeout. The worker also asks the kernel
    for SIGKILL at its parent's death (``PR_SET_PDEATHSIG``).
    Call before the process starts any thread.
    """
    if os.name != "posix":  # pragma: no cover - no process groups on Windows
        return
    if os.getpgid(0) != os.getpid():
        os.setsid()
    _die_with_parent()
    owner_start = _start_time(owner)
    worker = os.getpid()
    if os.fork() == 0:  # the reaper
        try:
            os.closerange(3, 4096)
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            while (
                owner_start is not None  # None: the run was gone before the worker started
                and os.getppid() == worker
                and _start_time(owner) == owner_start
            ):
                time.sleep(REAPER_INTERVAL)
            os.killpg(worker, signal.SIGKILL)
        finally:
            os._exit(0)


def _children() -> dict[int, list[tuple[int, str]]]:
    """Live processes by parent pid, as (pid, start time) (Linux /proc)."""
    children: dict[int, list[tuple[int, str]]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat", "rb") as stat:
                fields = stat.read().rsplit(b")", 1)[1].split()
        except OSError:
            continue
        if fields[0] not in (b"Z", b"X"):
            children.setdefault(int(fields[1]), []).append((int(entry), fields[19].decode()))
    return children


#: Environment variable marking the processes started during an inline run.
INLINE_RUN_ENV = "RRBENCH_INLINE_RUN"


def _tagged(token: str) -> list[tuple[int, str]]:
    """Processes whose environment holds ``INLINE_RUN_ENV=token``, as (pid, start time)."""
    mark = f"{INLINE_RUN_ENV}={token}".encode() + b"\0"
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit() and int(entry) != os.getpid():
            try:
                with open(f"/proc/{entry}/environ", "rb") as env:
                    if mark in env.read() + b"\0":
                        start = _start_time(int(entry))
                        if start is not None:
                            found.append((int(entry), start))
            except OSError:
                continue
    return found


def inline_reaper_main(owner: int, token: str = "", interval: float = 0.5) -> None:
    """Watch an inline run (process ``owner``); if it dies, SIGKILL what it had started.

    An inline run has no worker whose process group could be killed: a plugin's
    child process is the run's own child, which outlives a SIGKILL of the run.
    This reaper, a process of its own started by :class:`InlineExecutor`, notes
    the run's descendants every ``interval`` s and, once the run is gone, kills
    them (those still alive with the same start time) and every process whose
    environment carries the run's ``token`` (what the run started since its last
    look). It ends quietly when its standard input closes while the run is alive
    (the run ended normally and wrote "done" first).
    """
    import select

    owner_start = _start_time(owner)
    known: list[tuple[int, str]] = []
    while owner_start is not None:  # None: the run was gone before its reaper started
        ready, _, _ = select.select([sys.stdin], [], [], interval)
        if ready:
            if sys.stdin.buffer.read1(4096).endswith(b"done"):
                return  # the run ended normally
            break  # end of input without "done": the run died (its files are closed)
        if _start_time(owner) != owner_start:
            break
        tree, todo, found = _children(), [owner], []
        while todo:
            for pid, start in tree.get(todo.pop(), []):
                if pid != os.getpid():
                    found.append((pid, start))
                    todo.append(pid)
        known = found
    if token:
        known += _tagged(token)
    for pid, start in known:
        if _start_time(pid) == start:
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass


def _start_inline_reaper() -> subprocess.Popen | None:
    """The reaper of an inline run in this process (Linux), or None where it cannot run.

    Marks this process's environment (inherited by what a plugin starts) with a
    token of the run; :meth:`InlineExecutor.execute` removes it at the end.
    """
    if not os.path.isdir("/proc/self"):
        return None
    token = f"{os.getpid()}-{time.time_ns()}"
    os.environ[INLINE_RUN_ENV] = token
    code = (  # this process's sys.path: the reaper imports the same bench as the run
        f"import sys; sys.path[:] = {list(sys.path)!r}; "
        "from bench.run.executors import inline_reaper_main; "
        f"inline_reaper_main({os.getpid()}, {token!r})"
    )
    try:
        return subprocess.Popen(
            [sys.executable, "-c", code],
            stdin=subprocess.PIPE,
            start_new_session=True,  # a Ctrl-C of the run must not stop its reaper
        )
    except OSError:
        return None


def kill_group(proc: Any) -> None:
    """SIGKILL the process group that worker ``proc`` leads (else ``proc`` alone)."""
    pid = proc.pid
    try:
        if pid is not None and os.name == "posix" and os.getpgid(pid) == pid:
            os.killpg(pid, signal.SIGKILL)
            return
    except (ProcessLookupError, PermissionError):
        pass
    try:
        proc.kill()
    except (OSError, ValueError, AttributeError):
        pass  # already gone


def _worker_loop(receive: Callable[[], object | None], send: Callable[[object], None]) -> None:
    """Receive a task, run it, answer; return at the end of the input.

    Standard output must already point at standard error: whatever a plugin prints
    goes to the terminal, and the answers travel on a private channel.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides what an interrupt stops
    # the run warned once about the plugins it could not load; its workers do not repeat it
    warnings.filterwarnings("ignore", message="skipping .*plugin", category=RuntimeWarning)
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
        except BaseException as exc:  # SystemExit, KeyboardInterrupt from a plugin: a status
            summary = {
                "status": Status.ERROR,
                "reason": f"worker: {_describe_exception(exc)}",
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
    _isolate(os.getppid())
    _worker_loop(lambda: _receive(inbox), lambda m: _send(outbox, m))


def _forked_worker_main(tasks: Any, answers: Any, sys_path: list[str], owner: int) -> None:
    """Entry point of a worker forked by the fork server (see :class:`WorkerProcess`).

    ``owner`` is the process id of the run, which the worker's reaper watches. The
    worker drops its copy of the fork server's "alive" pipe, so that the server
    ends as soon as the run does, instead of waiting for its own children.
    """
    from multiprocessing import forkserver

    alive = forkserver._forkserver._forkserver_alive_fd
    if alive is not None:
        try:
            os.close(alive)
        except OSError:
            pass
        forkserver._forkserver._forkserver_alive_fd = None
    _isolate(owner)

    def receive() -> object | None:
        try:
            return tasks.recv()
        except (EOFError, OSError):
            return None

    sys.path[:] = sys_path
    sys.stdout.flush()
    os.dup2(2, 1)
    _worker_loop(receive, answers.send)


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
            ctx.set_forkserver_preload(["bench.run.executors", "bench.run.scenario", *WARM_IMPORTS])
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
        self.last_step = 0
        self.spawned_at = time.monotonic()
        ctx = _fork_context() if forked else None
        path = list(sys_path) if sys_path is not None else list(sys.path)
        if ctx is not None:
            tasks_r, tasks_w = ctx.Pipe(duplex=False)
            answers_r, answers_w = ctx.Pipe(duplex=False)
            self.proc: Any = ctx.Process(
                target=_forked_worker_main, args=(tasks_r, answers_w, path, os.getpid())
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
                start_new_session=True,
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
        self.last_step = 0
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
        elif message[0] == "step":
            self.last_step = message[1]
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

    def died(self, seconds: float, code: int | None) -> ScenarioOutcome:
        """The ``error`` outcome of the current task, whose process ended with ``code``."""
        assert self.task is not None
        return _died_outcome(self.task, seconds, code, self.name, self.phase, self.last_step)

    def exit_code(self) -> int | None:
        """Wait for the process to end; its exit code (negative: killed by that signal)."""
        if isinstance(self.proc, subprocess.Popen):
            return self.proc.wait()
        self.proc.join()
        return self.proc.exitcode

    def kill(self) -> None:
        """Kill the process and its process group now (SIGKILL), and reap it."""
        kill_group(self.proc)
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
        reaper = _start_inline_reaper() if tasks else None
        try:
            for task in tasks:
                listener.started(task)
                outcome = execute_task(task, lambda k, n, task=task: listener.stepped(task, k, n))
                outcome.worker = "inline"
                listener.finished(task, outcome)
        finally:
            os.environ.pop(INLINE_RUN_ENV, None)
            if reaper is not None:
                assert reaper.stdin is not None
                try:
                    reaper.stdin.write(b"done")
                    reaper.stdin.close()
                except OSError:  # the reaper is gone already
                    pass
                reaper.wait()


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
                            listener.finished(worker.task, worker.died(seconds, code))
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
                        worker.note(message)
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
            return worker.died(time.monotonic() - worker.sent_at, code)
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
                client = Client(self.scheduler, timeout=SCHEDULER_TIMEOUT)
        except Exception as exc:  # OSError, TimeoutError, ValueError for a bad address...
            if cluster is not None:
                cluster.close()
            where = self.scheduler or "(a local cluster)"
            raise ExecutorError(
                f"--scheduler: cannot reach the Dask scheduler {where}: "
                f"{type(exc).__name__}: {exc} (an address like tcp://HOST:8786)"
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
                    summary = {
                        "status": Status.ERROR,
                        "reason": f"dask: {type(exc).__name__}: {exc}",
                    }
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
