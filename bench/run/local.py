"""The executors of this machine (``inline``, ``processes``, ``serial``) and their workers.

Local workers (:class:`WorkerProcess`) are forks of a multiprocessing fork server that
loaded the framework, numpy and the solver libraries once (:func:`fork_context`), so N
workers, or the replacement of a killed one, start in milliseconds; in a daemonic
process such as a Dask worker they are fresh interpreters started with ``subprocess``
(:func:`run_in_worker`). As with multiprocessing, a script that calls
:func:`rrbench.run.runner.run` with a worker executor needs the
``if __name__ == "__main__":`` guard.

The parent supervises each worker: a worker still in a phase of its scenario (set-up,
method, grading) ``T + kill_grace(T)`` seconds after the phase began, T the scenario's
``timeout``, is killed with its process group and the scenario recorded as ``timeout``;
a worker that dies records its scenario as ``error``; a fresh worker takes its place
either way.
"""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

from rrbench.core import Status
from rrbench.run.isolation import INLINE_RUN_ENV, kill_group, start_inline_reaper
from rrbench.run.protocol import (
    Executor,
    ExecutorError,
    GradeTask,
    Listener,
    ScenarioOutcome,
    ScenarioTask,
    loads,
    receive_message,
    send_message,
)
from rrbench.run.worker import (
    BOOTSTRAP,
    THREAD_VARIABLES,
    execute_task,
    forked_worker_main,
    worker_environment,
)

#: Seconds a worker is given to start: the first of a process waits for its fork server
#: to load the framework and the project's plugins (rrbench.run.warm: 15 s on the idle
#: 2-core machine, minutes when it is loaded).
STARTUP_TIMEOUT = 900.0


def kill_grace(timeout: float) -> float:
    """Seconds past a scenario's timeout before its worker is killed: max(1 s, 5 % of it).

    The margin lets a method loop that stopped at its timeout between steps hand
    back the steps it did; only a worker that is still busy after it is killed.
    """
    return max(1.0, 0.05 * timeout)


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


_FORKSERVER_LOCK = threading.Lock()


def fork_context() -> Any:
    """The multiprocessing fork-server context, its server started with the framework loaded.

    The server imports the framework, numpy, the solver libraries and the project's
    own plugins once (:mod:`rrbench.run.warm`), with one BLAS thread; a new worker is a
    fork of it, ready in milliseconds, so every scenario gets a fresh one. The server
    is a fresh interpreter with this process's ``sys.path`` and environment at the
    time it starts: ``rrbench run`` starts it before it imports any plugin module, so
    that a grading process forked from it holds no third-party code. None where fork
    servers do not exist (Windows): workers are then subprocesses.
    """
    import multiprocessing

    if "forkserver" not in multiprocessing.get_all_start_methods():
        return None
    ctx = multiprocessing.get_context("forkserver")
    with _FORKSERVER_LOCK:
        from multiprocessing import forkserver

        if forkserver._forkserver._forkserver_pid is None:
            ctx.set_forkserver_preload(["rrbench.run.worker", "rrbench.run.warm"])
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


def process_cpu(pid: int) -> float:
    """CPU time [s] process ``pid`` has used: its own (every thread) and that of the children
    it has reaped (Linux /proc/PID/stat utime, stime, cutime, cstime); NaN if unknown.

    The kernel's accounting, read from outside the process: a plugin cannot change it.
    """
    try:
        with open(f"/proc/{pid}/stat", "rb") as stat:
            fields = stat.read().rsplit(b")", 1)[1].split()
        ticks = os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError):
        return float("nan")
    return sum(int(f) for f in fields[11:15]) / ticks


class WorkerProcess:
    """A worker process for one task; its answers are put on ``events`` as ``(worker, message)``.

    The message None means the process ended. ``role`` is "method" (runs the plugin) or
    "grader" (grades where no plugin code ran; see :mod:`rrbench.run.worker`). ``forked``
    workers come from the fork server (:func:`fork_context`); the others are fresh
    interpreters (``subprocess``), where no fork server exists. What a worker sends is read
    as data only (:func:`rrbench.run.protocol.loads`). The wall and CPU times of the method
    loop are measured here, outside the worker (:attr:`observed`).
    """

    def __init__(
        self,
        events: queue.Queue,
        sys_path: Sequence[str] | None = None,
        forked: bool = True,
        role: str = "method",
    ) -> None:
        self.events = events
        self.role = role
        self.ready = False
        self.task: ScenarioTask | None = None
        self.sent_at = 0.0
        self.clock = 0.0  # start of the current task's timed phase
        self.phase = "setup"
        self.last_step = 0
        self.observed: dict[str, float] = {}
        self.spawned_at = time.monotonic()
        ctx = fork_context() if forked else None
        path = list(sys_path) if sys_path is not None else list(sys.path)
        if ctx is not None:
            tasks_r, tasks_w = ctx.Pipe(duplex=False)
            answers_r, answers_w = ctx.Pipe(duplex=False)
            self.proc: Any = ctx.Process(
                target=forked_worker_main, args=(tasks_r, answers_w, path, os.getpid(), role)
            )
            _start_child(self.proc, keep_main=role == "method")
            tasks_r.close()
            answers_w.close()
            self._tasks = tasks_w
            self.pid = self.proc.pid
            reader = threading.Thread(
                target=self._forward,
                args=(lambda: loads(answers_r.recv_bytes()), answers_r.close),
            )
        else:
            self.proc = subprocess.Popen(
                [sys.executable, "-c", BOOTSTRAP],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                env=worker_environment(),
                start_new_session=True,
            )
            assert self.proc.stdin is not None and self.proc.stdout is not None
            self._tasks = self.proc.stdin
            self.pid = self.proc.pid
            send_message(self._tasks, (path, role))
            stream = self.proc.stdout
            reader = threading.Thread(
                target=self._forward, args=(lambda: receive_message(stream), stream.close)
            )
        self.name = f"pid {self.pid}"
        reader.daemon = True
        reader.start()

    def _forward(self, receive: Callable[[], object | None], close: Callable[[], None]) -> None:
        """Put each message ``receive`` gives on ``events``, and None once the channel ends.

        A message that is not data (:func:`rrbench.run.protocol.loads` refused it) or not of
        the protocol's shapes ends the channel too: the worker is then killed and its
        scenario recorded as an error."""
        try:
            while True:
                try:
                    message = receive()
                except Exception:  # OSError, EOFError, UnpicklingError, a malformed frame
                    message = None
                if message is not None and not _well_formed(message):
                    message = None
                self.events.put((self, message))
                if message is None:
                    return
        finally:
            close()

    def submit(self, task: ScenarioTask | GradeTask) -> None:
        self.task = task.task if isinstance(task, GradeTask) else task
        self.sent_at = self.clock = time.monotonic()
        self.phase = "setup" if self.role == "method" else "grading"
        self.last_step = 0
        if isinstance(self.proc, subprocess.Popen):
            send_message(self._tasks, task)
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
        """Take in a message about the current task; the outcome if it is the answer.

        The first ``("phase", "method")`` starts the method loop's clocks (wall and the
        worker's CPU, read from /proc); later ones are ignored, so that a plugin cannot
        shorten the loop's measured time by sending its own."""
        if message[0] == "phase":
            if message[1] == "method" and "method_start" not in self.observed:
                self.phase, self.clock = "method", time.monotonic()
                self.observed["method_start"] = self.clock
                self.observed["method_cpu_start"] = process_cpu(self.pid)
                self.observed["setup_wall"] = self.clock - self.sent_at
        elif message[0] == "step":
            self.last_step = message[1]
        elif message[0] == "done":
            self.task = None
            outcome: ScenarioOutcome = message[1]
            if self.role == "method":
                start = self.observed.pop("method_start", None)
                cpu = self.observed.pop("method_cpu_start", float("nan"))
                whole = process_cpu(self.pid)  # the worker's since its fork or start
                if start is not None:
                    self.observed["method_wall"] = time.monotonic() - start
                    self.observed["method_cpu"] = whole - cpu
                self.observed["worker_cpu"] = whole
                outcome.observed = dict(self.observed)
            return outcome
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
        """Kill the process, every process it started and its group now (SIGKILL), and reap it."""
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


_START_LOCK = threading.Lock()


def _start_child(proc: Any, keep_main: bool = True) -> None:
    """``proc.start()``, also in a daemonic process (a Dask worker), whose children
    multiprocessing refuses: a worker needs no join at exit, since it dies with its
    parent (:func:`rrbench.run.isolation.isolate`).

    Without ``keep_main`` the child does not import the caller's ``__main__`` (which
    multiprocessing otherwise runs again in every child, as ``__mp_main__``): a grading
    process must not run a script's code, and a script without the
    ``if __name__ == "__main__":`` guard may then grade inline.
    """
    import multiprocessing
    from multiprocessing import spawn

    config = multiprocessing.current_process()._config
    with _START_LOCK:
        daemonic = config.get("daemon")
        original = spawn.get_preparation_data
        if daemonic:
            config["daemon"] = False
        if not keep_main:

            def without_main(name: str) -> dict[str, Any]:
                return {
                    "name": name,
                    "authkey": multiprocessing.current_process().authkey,
                    "dir": os.getcwd(),
                }

            spawn.get_preparation_data = without_main
        try:
            proc.start()
        finally:
            spawn.get_preparation_data = original
            if daemonic:
                config["daemon"] = daemonic


def _well_formed(message: object) -> bool:
    """Whether ``message`` is one of the worker protocol's (rrbench.run.protocol)."""
    if not isinstance(message, tuple) or not message or not isinstance(message[0], str):
        return False
    kind = message[0]
    if kind == "ready" or kind == "phase":
        return len(message) == 2
    if kind == "step":
        return len(message) == 3 and all(type(v) is int for v in message[1:])
    if kind == "done":
        return (
            len(message) == 2
            and isinstance(message[1], ScenarioOutcome)
            and isinstance(message[1].summary, dict)
            and isinstance(message[1].steps, dict)
        )
    return False


#: Seconds a grading process is given beyond the scenario's timeout when it has none.
GRADING_TIMEOUT = 3600.0


def grade_in_process(
    task: ScenarioTask, outcome: ScenarioOutcome, sys_path: Sequence[str] | None = None
) -> ScenarioOutcome:
    """Grade a worker's ``outcome`` in a fresh grading process and wait for it (blocking).

    The grading process (a fork of the fork server, role "grader" of
    :mod:`rrbench.run.worker`) loads no third-party plugin but the scenario's model,
    objective and trajectory modules; it has the scenario's timeout (its own, after the
    method's) and is killed past it. An outcome with nothing to grade (a failure
    before the first step, a worker that died or timed out) is returned as it is.
    """
    run = outcome.method
    if run is None or getattr(run, "failure", None) is not None:
        summary = dict(outcome.summary)
        if run is not None and run.failure is not None:
            summary = dict(run.failure)
        graded = ScenarioOutcome(task.index, {}, summary, outcome.seconds, outcome.worker)
        graded.observed = outcome.observed
        return graded
    events: queue.Queue = queue.Queue()
    # without third-party modules to import, the fork server's sys.path (the run's before
    # any plugin module was imported); else the run's, to find them
    path = list(sys_path or sys.path) if task.grading_modules else []
    grader = WorkerProcess(events, path, role="grader")
    try:
        while not grader.ready:
            try:
                _, message = events.get(timeout=max(grader.deadline() - time.monotonic(), 0.0))
            except queue.Empty:
                raise ExecutorError(
                    f"a grading process did not start within {STARTUP_TIMEOUT:g} s"
                ) from None
            if message is None:
                raise ExecutorError(
                    f"a grading process exited (code {grader.exit_code()}) at start"
                )
            grader.ready = message[0] == "ready"
        grader.submit(GradeTask(task, outcome))
        while True:
            wait = grader.deadline() - time.monotonic()
            if wait == float("inf"):
                wait = GRADING_TIMEOUT
            try:
                _, message = events.get(timeout=max(wait, 0.0))
            except queue.Empty:
                late = grader.overdue()
                late.worker = outcome.worker
                return late
            if message is None:
                died = grader.died(time.monotonic() - grader.sent_at, grader.exit_code())
                died.worker = outcome.worker
                return died
            graded = grader.note(message)
            if graded is not None:
                return graded
    finally:
        grader.close()


class Graders:
    """Grading processes for the outcomes of an executor, at most ``size`` at once.

    :meth:`submit` grades an outcome in a thread of its own (:func:`grade_in_process`)
    and puts ``(self, ("graded", task, outcome))`` on ``events`` when done, so that an
    executor's loop, which waits on ``events``, reports it in its own thread.
    """

    def __init__(self, events: queue.Queue, size: int) -> None:
        self.events = events
        self.slots = threading.Semaphore(max(1, size))
        self.pending = 0
        self.sys_path = list(sys.path)

    def submit(self, task: ScenarioTask, outcome: ScenarioOutcome) -> None:
        self.pending += 1

        def grade() -> None:
            with self.slots:
                try:
                    graded = grade_in_process(task, outcome, self.sys_path)
                except Exception as exc:  # ExecutorError: the grading process did not start
                    summary = {"status": Status.ERROR, "reason": f"grading: {exc}"}
                    graded = ScenarioOutcome(task.index, {}, summary, outcome.seconds)
            self.events.put((self, ("graded", task, graded)))

        threading.Thread(target=grade, daemon=True).start()


class InlineExecutor(Executor):
    """The methods in the calling process, one scenario after another; no hard timeout.

    The documented exception to the isolation of :mod:`rrbench.run.executors`: a plugin
    runs in the runner's own process, so nothing stops it from reaching the runner
    (for a debugger, a profiler, tests). Its answers are still graded in a grading
    process of their own (:func:`grade_in_process`), and a process it starts is killed
    when its scenario ends (the run is a child subreaper meanwhile).
    """

    name = "inline"

    def execute(self, tasks: Sequence[ScenarioTask], listener: Listener) -> None:
        from rrbench.run.isolation import (
            become_subreaper,
            descendants,
            is_subreaper,
            kill_descendants,
            kill_new_tagged,
            tagged,
        )
        from rrbench.run.worker import ProcessState

        reaper = start_inline_reaper() if tasks else None
        token = os.environ.get(INLINE_RUN_ENV, "")
        was_subreaper = is_subreaper()
        state = ProcessState()  # this run's: the caller's environment and sys.path as now
        try:
            for task in tasks:
                listener.started(task)
                before = tuple(pid for pid, _ in descendants(os.getpid()))
                tagged_before = {pid for pid, _ in tagged(token)} if token else set()
                become_subreaper()  # while the plugin runs: its orphans stay our descendants
                try:
                    outcome = execute_task(
                        task, lambda k, n, task=task: listener.stepped(task, k, n), state=state
                    )
                    kill_descendants(os.getpid(), spare=before)  # what the plugin started
                    if token:  # and what escaped the tree (a daemon's late grandchild)
                        kill_new_tagged(token, tagged_before)
                finally:
                    if not was_subreaper:  # the grading's helpers are not ours to reap
                        become_subreaper(False)
                outcome.worker = "inline"
                listener.finished(task, grade_in_process(task, outcome, sys.path))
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
    """A fresh worker process for each scenario, ``workers`` at once; graded out of process."""

    workers: int = field(default_factory=lambda: os.cpu_count() or 1)
    name: ClassVar[str] = "processes"

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "workers": self.workers}

    def prepare(self) -> None:
        fork_context()  # the fork server loads the framework while the config is read

    def execute(self, tasks: Sequence[ScenarioTask], listener: Listener) -> None:
        pending = deque(tasks)
        if not pending:
            return
        events: queue.Queue = queue.Queue()
        graders = Graders(events, self.workers)
        pool: list[WorkerProcess] = []
        failed_starts = 0

        def refill() -> None:
            """Start workers for the pending tasks that no idle worker will take."""
            while len(pool) < self.workers and len(pending) > sum(w.task is None for w in pool):
                pool.append(WorkerProcess(events, sys.path))

        try:
            refill()
            while pending or any(w.task is not None for w in pool) or graders.pending:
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
                if worker is graders:
                    graders.pending -= 1
                    listener.finished(message[1], message[2])
                elif worker is not None and worker in pool:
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
                        refill()
                    elif message[0] == "ready":
                        worker.ready = True
                    elif message[0] == "step" and worker.task is not None:
                        worker.note(message)
                        listener.stepped(worker.task, message[1], message[2])
                    elif worker.task is not None:
                        task = worker.task
                        outcome = worker.note(message)
                        if outcome is not None:  # one task a process: the next gets a new one
                            pool.remove(worker)
                            worker.close()
                            graders.submit(task, outcome)
                            refill()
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
                        refill()
        finally:
            for worker in pool:
                if worker.task is not None:
                    worker.kill()  # interrupted: do not wait for a scenario nobody will record
                else:
                    worker.close()


@dataclass
class SerialExecutor(ProcessExecutor):
    """One worker process at a time: the scenarios one after another, in config order."""

    workers: int = 1
    name: ClassVar[str] = "serial"

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "workers": 1}


def run_in_worker(
    task: ScenarioTask,
    sys_path: Sequence[str] | None = None,
    cancelled: Callable[[], bool] | None = None,
) -> ScenarioOutcome:
    """Run the method of ``task`` in a fresh worker process and wait for it (blocking).

    Used by the Dask executor inside a Dask worker: the worker process is forked from a
    fork server of that Dask worker, serves this task only and is killed (with every
    process it started) at its timeout, or as soon as ``cancelled()`` says the task is
    no longer wanted (looked at every half second). The outcome carries the method's
    run, to be graded by the caller.
    """
    events: queue.Queue = queue.Queue()
    worker = WorkerProcess(events, sys_path)
    try:
        while not worker.ready:
            try:
                _, message = events.get(timeout=max(worker.deadline() - time.monotonic(), 0.0))
            except queue.Empty:
                raise ExecutorError(
                    f"a worker process did not start within {STARTUP_TIMEOUT:g} s"
                ) from None
            if message is None:
                raise ExecutorError(f"a worker process exited (code {worker.exit_code()}) at start")
            worker.ready = message[0] == "ready"
        worker.submit(task)
        while True:
            wait = min(worker.deadline() - time.monotonic(), 0.5)
            try:
                _, message = events.get(timeout=max(wait, 0.0))
            except queue.Empty:
                if worker.deadline() <= time.monotonic():
                    return worker.overdue()
                if cancelled is not None and cancelled():
                    worker.kill()
                    summary = {"status": Status.ERROR, "reason": "cancelled: the run is gone"}
                    return ScenarioOutcome(task.index, {}, summary, 0.0, worker.name)
                continue
            if message is None:
                code = worker.exit_code()
                return worker.died(time.monotonic() - worker.sent_at, code)
            outcome = worker.note(message)
            if outcome is not None:
                return outcome
    finally:
        worker.close()
