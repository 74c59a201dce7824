"""Inside a worker process: the loop that runs scenario tasks, and what it puts back first.

A worker process runs one scenario at a time and answers with progress and the
scenario's step columns and summary over a private channel (its standard output goes to
standard error, so a plugin that prints cannot corrupt the exchange; see
:mod:`rrbench.run.protocol`). A worker takes the parent's ``sys.path``, imports the modules
that registered the scenario's plugins and those named in ``RRBENCH_PLUGIN_MODULES``
(comma-separated), so a plugin registered from any importable module runs there.

Before every scenario, in whichever process it runs, the process state a plugin can
change is put back (:class:`ProcessState`). BLAS thread pools are limited to one thread
per worker (``OMP_NUM_THREADS`` and friends, unless set, :func:`worker_environment`): the
workers do not oversubscribe the cores, and since the thread count changes the last bits
of a linear solve, every executor computes the same numbers (``rrbench run`` sets the
same for an inline run), given the same BLAS kernel: the workers inherit
``OPENBLAS_CORETYPE``, which also changes the last bits.

The entry points are :func:`subprocess_worker_main` (a fresh interpreter started with
:data:`BOOTSTRAP`) and :func:`forked_worker_main` (a fork of the fork server of
:mod:`rrbench.run.local`).
"""

from __future__ import annotations

import importlib
import os
import pickle
import signal
import sys
import time
import warnings
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from rrbench.core import Status
from rrbench.registry import PLUGIN_MODULES_ENV
from rrbench.run.isolation import isolate
from rrbench.run.protocol import ScenarioOutcome, ScenarioTask, receive_message, send_message

if TYPE_CHECKING:
    from rrbench.run.config import Scenario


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
#: otherwise be timed as part of the first step of the worker's first scenario, and
#: sympy, which a model's symbolic spec (``describe``) and the certified reference's
#: chart import in every worker (0.3 s each; once in the fork server instead).
WARM_IMPORTS = (
    "rrbench.run.metrics",
    "rrbench.run.reference",
    "scipy.optimize",
    "scipy.linalg",
    "cvxpy",
    "sympy",
)


#: Seconds between two progress messages of a worker.
PROGRESS_INTERVAL = 0.1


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
    from rrbench.manipulator import MANIPULATORS
    from rrbench.method import METHODS
    from rrbench.objectives import OBJECTIVES
    from rrbench.trajectory import TRAJECTORIES

    classes = (
        METHODS.class_of(scenario.method),
        MANIPULATORS.class_of(scenario.manipulator),
        OBJECTIVES.class_of(scenario.objective),
        TRAJECTORIES.class_of(scenario.trajectory),
    )
    return tuple(dict.fromkeys(cls.__module__ for cls in classes))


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


def worker_environment() -> dict[str, str]:
    """The environment of a worker process: this one's, with one BLAS thread unless set."""
    env = dict(os.environ)
    for name in THREAD_VARIABLES:
        env.setdefault(name, "1")
    return env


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

    Captured once (when made, before the first scenario of a process) and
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


def enter_sandbox(task: ScenarioTask) -> None:
    """Enter the sandbox of ``task`` (:func:`rrbench.run.sandbox.enter`): the model cache and
    the run's reference cache stay readable; the user's key does not."""
    from rrbench import files
    from rrbench.codegen import cache_dir
    from rrbench.run import sandbox

    readable = (str(cache_dir()), str(Path(task.reference_cache or ".").parent))
    sandbox.enter(task.sandbox, readable)
    files._SECRETS.clear()  # read again, and refused: this process can sign nothing now


def execute_task(
    task: ScenarioTask,
    on_step: Callable[[int, int], None] | None = None,
    on_phase: Callable[[str], None] | None = None,
) -> ScenarioOutcome:
    """Run ``task`` in this process, from the process's first state (never raises for a
    failing plugin)."""
    from rrbench.run import scenario

    if task.sandbox:  # before any of the scenario's plugin code runs; never undone
        enter_sandbox(task)
    reset_process_state()
    tic = time.perf_counter()
    cache = Path(task.reference_cache) if task.reference_cache else None
    extra: dict[str, Any] = {} if on_phase is None else {"on_phase": on_phase}
    if task.sources is not None:
        extra["sources"] = task.sources
    motion: dict[str, Any] = {}
    try:
        steps, summary = scenario.run_scenario(
            task.scenario, on_step, reference_cache=cache, motion=motion, **extra
        )
    finally:
        if _STATE is not None:
            _STATE.restore()  # the caller of an inline run gets its own state back
    seconds = time.perf_counter() - tic
    return ScenarioOutcome(task.index, steps, summary, seconds, motion=motion or None)


def _worker_loop(receive: Callable[[], object | None], send: Callable[[object], None]) -> None:
    """Receive a task, run it, answer; return at the end of the input.

    Standard output must already point at standard error: whatever a plugin prints
    goes to the terminal, and the answers travel on a private channel.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides what an interrupt stops
    # the run warned once about the plugins it could not load; its workers do not repeat it
    warnings.filterwarnings("ignore", message="skipping .*plugin", category=RuntimeWarning)
    import_plugin_modules()
    from rrbench.manipulator import MANIPULATORS
    from rrbench.method import METHODS
    from rrbench.objectives import OBJECTIVES
    from rrbench.trajectory import TRAJECTORIES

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


#: First lines of a worker started as a subprocess: read the parent's sys.path
#: (one frame on standard input), then run the worker loop.
BOOTSTRAP = (
    "import os, pickle, struct, sys\n"
    "_f = os.fdopen(os.dup(0), 'rb')\n"
    "_n = struct.unpack('>Q', _f.read(8))[0]\n"
    "sys.path[:] = pickle.loads(_f.read(_n)) or sys.path\n"
    "from rrbench.run.worker import subprocess_worker_main\n"
    "subprocess_worker_main(_f)\n"
)


def subprocess_worker_main(inbox: IO[bytes]) -> None:
    """Entry point of a worker started as ``python -c BOOTSTRAP``.

    See :class:`rrbench.run.local.WorkerProcess`.
    """
    outbox = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    devnull = os.open(os.devnull, os.O_RDONLY)
    os.dup2(devnull, 0)  # a plugin that reads stdin must not eat the tasks
    os.close(devnull)
    isolate(os.getppid())
    _worker_loop(lambda: receive_message(inbox), lambda m: send_message(outbox, m))


def forked_worker_main(tasks: Any, answers: Any, sys_path: list[str], owner: int) -> None:
    """Entry point of a worker forked by the fork server (see
    :class:`rrbench.run.local.WorkerProcess`).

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
    isolate(owner)

    def receive() -> object | None:
        try:
            return tasks.recv()
        except (EOFError, OSError):
            return None

    sys.path[:] = sys_path
    sys.stdout.flush()
    os.dup2(2, 1)
    _worker_loop(receive, answers.send)
