"""Inside a worker process: one scenario's method, or one scenario's grading, and nothing else.

A worker process is forked fresh for each scenario (from the fork server of
:mod:`rrbench.run.local`, which loaded the framework and its own plugins once,
:mod:`rrbench.run.warm`) and ends with it, so no state a plugin changes (environment
variables, ``sys.path``, the umask, patched functions, threads, a pending alarm)
reaches another scenario. It plays one of two roles (:func:`_one_task`):

- ``method``: imports the modules that registered the scenario's plugins and those named
  in ``RRBENCH_PLUGIN_MODULES`` (comma-separated), checks that the code it loaded hashes
  to the task's key (:func:`check_key`), runs the method loop and answers with the
  method's run (states, answers, what the method said) and no verdict; before it answers
  it kills every process the plugin started (it is a child subreaper,
  :mod:`rrbench.run.isolation`);
- ``grader``: grades such a run where no plugin code ever ran: its registries load no
  entry point, and it imports only the third-party modules of the scenario's model,
  objective and trajectory (none for the project's own).

Answers travel over a private channel (its standard output goes to standard error, so a
plugin that prints cannot corrupt the exchange; see :mod:`rrbench.run.protocol`) and are
read by the runner as data only. BLAS thread pools are limited to one thread per worker
(``OMP_NUM_THREADS`` and friends, unless set, :func:`worker_environment`): the workers do
not oversubscribe the cores, and since the thread count changes the last bits of a
linear solve, every executor computes the same numbers (``rrbench run`` sets the same
for an inline run), given the same BLAS kernel: the workers inherit
``OPENBLAS_CORETYPE``, which also changes the last bits. An inline run
(:func:`execute_task` in the runner's own process) puts back the process state a plugin
can change before every scenario (:class:`ProcessState`).

The entry points are :func:`subprocess_worker_main` (a fresh interpreter started with
:data:`BOOTSTRAP`, where no fork server exists) and :func:`forked_worker_main` (a fork of
the fork server).
"""

from __future__ import annotations

import importlib
import os
import pickle
import signal
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from rrbench.core import Status
from rrbench.registry import PLUGIN_MODULES_ENV, builtins_only
from rrbench.run.isolation import isolate
from rrbench.run.protocol import (
    GradeTask,
    ScenarioOutcome,
    ScenarioTask,
    receive_message,
    send_message,
)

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
    from rrbench.method import METHODS

    classes = (METHODS.class_of(scenario.method), *_graded_classes(scenario))
    return tuple(dict.fromkeys(cls.__module__ for cls in classes))


def _graded_classes(scenario: Scenario) -> list[type]:
    from rrbench.manipulator import MANIPULATORS
    from rrbench.objectives import OBJECTIVES
    from rrbench.trajectory import TRAJECTORIES

    return [
        MANIPULATORS.class_of(scenario.manipulator),
        OBJECTIVES.class_of(scenario.objective),
        TRAJECTORIES.class_of(scenario.trajectory),
    ]


def grading_modules(scenario: Scenario) -> tuple[str, ...]:
    """The third-party modules a grading process must import for ``scenario``: those of
    its manipulator, objective and trajectory classes that are not the project's own
    (:meth:`rrbench.registry.Registry.is_builtin`); never the method's, unless it is one of
    them. Their code can change the verdicts of the scenarios on that model, objective
    or trajectory only, and runs in a grading process of that one scenario."""
    from rrbench.manipulator import MANIPULATORS

    return tuple(
        dict.fromkeys(
            cls.__module__
            for cls in _graded_classes(scenario)
            if not MANIPULATORS.is_builtin(cls) and cls.__module__ != "__main__"
        )
    )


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
    (``random`` and ``numpy.random``, seeded 0), the BLAS thread count, the
    working directory, the environment variables, ``sys.path``, the umask and a pending
    ``alarm`` (cancelled). Functions a plugin patched and threads it left running are
    beyond it: only a fresh process is rid of them. A worker process serves one scenario
    and needs none of it; an inline run, where every scenario runs in the runner's
    process, does: a plugin's ``np.seterr(all="raise")`` does not reach the next
    scenario there either.
    """

    def __init__(self) -> None:
        import numpy as np

        self.errstate = np.geterr()
        self.errcall = np.geterrcall()
        self.filters = list(warnings.filters)
        self.blas = [(set_, get()) for set_, get in _blas_libraries()]
        self.cwd = os.getcwd()
        self.environ = dict(os.environ)
        self.path = list(sys.path)
        self.umask = os.umask(0o022)
        os.umask(self.umask)
        self.alarm = signal.getsignal(signal.SIGALRM) if hasattr(signal, "SIGALRM") else None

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
        if os.environ != self.environ:
            os.environ.clear()
            os.environ.update(self.environ)
        sys.path[:] = self.path
        os.umask(self.umask)
        if hasattr(signal, "SIGALRM"):
            signal.alarm(0)  # a pending alarm would kill the next scenario
            if threading.current_thread() is threading.main_thread():
                signal.signal(signal.SIGALRM, self.alarm or signal.SIG_DFL)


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
    state: ProcessState | None = None,
) -> ScenarioOutcome:
    """Run the method of ``task`` in this process, from ``state`` (default: the process's
    first, :func:`reset_process_state`), put back before and after (never raises for a
    failing plugin); the outcome carries the method's run, to be graded."""
    from rrbench.run import scenario

    if state is None:
        reset_process_state()
        state = _STATE
    else:
        state.restore()
    tic = time.perf_counter()
    try:
        run = scenario.run_method(task.scenario, on_step, on_phase)
    finally:
        if state is not None:
            state.restore()  # the caller of an inline run gets its own state back
    summary = dict(run.failure) if run.failure is not None else {}
    return ScenarioOutcome(task.index, {}, summary, time.perf_counter() - tic, method=run)


def grade_task(job: GradeTask) -> ScenarioOutcome:
    """Grade a worker's outcome in this process (:func:`rrbench.run.scenario.grade_run`).

    The graded outcome's ``observed`` gains ``grading_wall`` and ``grading_cpu`` [s] (the
    grading's own wall and CPU time) and ``grader_cpu`` [s] (this process's CPU time
    since it was forked: what grading out of process costs beyond the grading is the
    difference).
    """
    from rrbench.run import scenario

    task, outcome = job.task, job.outcome
    tic, cpu = time.perf_counter(), time.process_time()
    cache = Path(task.reference_cache) if task.reference_cache else None
    if outcome.method is None:  # the worker died or was killed: its outcome is the verdict
        return outcome
    motion: dict[str, Any] = {}
    steps, summary = scenario.grade_run(
        task.scenario,
        outcome.method,
        cache,
        dict(task.method_params),
        outcome.observed,
        sources=task.sources,
        motion=motion,
    )
    graded = ScenarioOutcome(task.index, steps, summary, outcome.seconds, outcome.worker)
    graded.motion = motion or None
    graded.observed = dict(
        outcome.observed or {},
        grading_wall=time.perf_counter() - tic,
        grading_cpu=time.process_time() - cpu,
        grader_cpu=time.process_time(),  # this process's since its fork
    )
    return graded


def check_key(task: ScenarioTask) -> str:
    """ "" if the code this process loaded hashes to the task's key, else why not.

    The key is the runner's hash of the scenario and of its plugins' sources
    (:func:`rrbench.run.scenario.scenario_key`); a plugin file edited after the run
    computed it (or an old copy of a module left in a long-lived process) would run
    code that is not the code the key names, and its result be cached under that key.
    """
    from rrbench.run.scenario import scenario_key

    try:
        key = scenario_key(task.scenario)
    except Exception as exc:
        return f"the scenario's key cannot be computed here ({_describe_exception(exc)})"
    if key != task.key:
        return (
            f"the plugin code this worker loaded hashes to key {key}, not to the run's "
            f"{task.key}: a plugin file changed since the run started; run it again"
        )
    return ""


def _import_grading_modules(task: ScenarioTask) -> None:
    """Import the third-party modules the grading of ``task`` needs (its model's,
    objective's and trajectory's), and load an entry point by name for a plugin that
    none of them registers; nothing else of a third party."""
    from rrbench.manipulator import MANIPULATORS
    from rrbench.objectives import OBJECTIVES
    from rrbench.params import parse_name
    from rrbench.trajectory import TRAJECTORIES

    for name in task.grading_modules:
        importlib.import_module(name)
    scenario = task.scenario
    for registry, spec in (
        (MANIPULATORS, scenario.manipulator),
        (OBJECTIVES, scenario.objective),
        (TRAJECTORIES, scenario.trajectory),
    ):
        name = parse_name(spec)[0]
        if name not in registry:
            registry.load_entry_point(name)


def _one_task(
    role: str,
    receive: Callable[[], object | None],
    send: Callable[[object], None],
    reaper: int,
) -> None:
    """Receive one task, run it, answer, and end: a worker process serves one scenario.

    ``role`` "method": import the scenario's plugin modules, check that they hash to
    the task's key, run the method (:func:`execute_task`), kill every process it left
    behind, and answer with the method's run. ``role`` "grader": a process where no
    plugin code runs (its registries load no entry point; it imports only the
    third-party modules of the scenario's model, objective and trajectory), which
    grades a method's run (:func:`grade_task`).

    Standard output must already point at standard error: whatever a plugin prints
    goes to the terminal, and the answers travel on a private channel.
    """
    from rrbench.run.isolation import kill_descendants

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides what an interrupt stops
    # the run warned once about the plugins it could not load; its workers do not repeat it
    warnings.filterwarnings("ignore", message="skipping .*plugin", category=RuntimeWarning)
    if role == "grader":
        builtins_only()
    send(("ready", os.getpid()))
    job = receive()
    if job is None:
        return
    if role == "grader":
        assert isinstance(job, GradeTask)
        try:
            _import_grading_modules(job.task)
            outcome = grade_task(job)
        except BaseException as exc:  # an import of a third-party model failed
            summary = {"status": Status.ERROR, "reason": f"grading: {_describe_exception(exc)}"}
            outcome = ScenarioOutcome(job.task.index, {}, summary, job.outcome.seconds)
        outcome.worker = job.outcome.worker
        send(("done", outcome))
        return
    assert isinstance(job, ScenarioTask)
    task = job
    last = [0.0]

    def on_step(k: int, n: int, last: list[float] = last) -> None:
        now = time.perf_counter()
        if now - last[0] >= PROGRESS_INTERVAL or k == n:
            last[0] = now
            send(("step", k, n))

    tic = time.perf_counter()
    try:
        if task.sandbox:  # before any of the scenario's plugin code runs; never undone
            enter_sandbox(task)
        import_plugin_modules()
        import_plugin_modules(task.plugin_modules)
        stale = check_key(task)
        if stale:
            summary = {"status": Status.ERROR, "reason": f"worker: {stale}", "total_time": 0.0}
            outcome = ScenarioOutcome(task.index, {}, summary, time.perf_counter() - tic)
        else:
            outcome = execute_task(task, on_step, lambda phase: send(("phase", phase)))
        pickle.dumps(outcome)  # an unpicklable record is a plugin bug, reported below
    except BaseException as exc:  # SystemExit, KeyboardInterrupt from a plugin: a status
        summary = {
            "status": Status.ERROR,
            "reason": f"worker: {_describe_exception(exc)}",
            "total_time": time.perf_counter() - tic,
        }
        outcome = ScenarioOutcome(task.index, {}, summary, time.perf_counter() - tic)
    kill_descendants(os.getpid(), spare=(reaper,))  # nothing the plugin started outlives it
    outcome.worker = f"pid {os.getpid()}"
    send(("done", outcome))
    receive()  # until the parent closes the channel: it reads this process's CPU time first


#: First lines of a worker started as a subprocess: read the parent's sys.path
#: (one frame on standard input), then run the worker loop.
BOOTSTRAP = (
    "import os, pickle, struct, sys\n"
    "_f = os.fdopen(os.dup(0), 'rb')\n"
    "_n = struct.unpack('>Q', _f.read(8))[0]\n"
    "_path, _role = pickle.loads(_f.read(_n))\n"
    "sys.path[:] = _path or sys.path\n"
    "from rrbench.run.worker import subprocess_worker_main\n"
    "subprocess_worker_main(_f, _role)\n"
)


def subprocess_worker_main(inbox: IO[bytes], role: str = "method") -> None:
    """Entry point of a worker started as ``python -c BOOTSTRAP``.

    See :class:`rrbench.run.local.WorkerProcess`.
    """
    outbox = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    devnull = os.open(os.devnull, os.O_RDONLY)
    os.dup2(devnull, 0)  # a plugin that reads stdin must not eat the tasks
    os.close(devnull)
    reaper = isolate(os.getppid())
    importlib.import_module("rrbench.run.warm")
    _one_task(
        role,
        lambda: receive_message(inbox, trusted=True),
        lambda m: send_message(outbox, m),
        reaper,
    )


def forked_worker_main(
    tasks: Any, answers: Any, sys_path: list[str], owner: int, role: str = "method"
) -> None:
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
    reaper = isolate(owner)

    def receive() -> object | None:
        try:
            return tasks.recv()
        except (EOFError, OSError):
            return None

    def send(message: object) -> None:
        answers.send_bytes(pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL))

    if sys_path:
        sys.path[:] = sys_path
    sys.stdout.flush()
    os.dup2(2, 1)
    _one_task(role, receive, send, reaper)
