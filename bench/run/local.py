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
import pickle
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
    Listener,
    ScenarioOutcome,
    ScenarioTask,
    receive_message,
    send_message,
)
from rrbench.run.worker import (
    BOOTSTRAP,
    THREAD_VARIABLES,
    WARM_IMPORTS,
    execute_task,
    forked_worker_main,
    worker_environment,
)

#: Seconds a worker is given to start (import the framework and discover plugins).
STARTUP_TIMEOUT = 120.0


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
            ctx.set_forkserver_preload(
                ["rrbench.run.worker", "rrbench.run.scenario", *WARM_IMPORTS]
            )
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
        ctx = fork_context() if forked else None
        path = list(sys_path) if sys_path is not None else list(sys.path)
        if ctx is not None:
            tasks_r, tasks_w = ctx.Pipe(duplex=False)
            answers_r, answers_w = ctx.Pipe(duplex=False)
            self.proc: Any = ctx.Process(
                target=forked_worker_main, args=(tasks_r, answers_w, path, os.getpid())
            )
            self.proc.start()
            tasks_r.close()
            answers_w.close()
            self._tasks = tasks_w
            self.pid = self.proc.pid
            reader = threading.Thread(target=self._forward, args=(answers_r.recv, answers_r.close))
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
            send_message(self._tasks, path)
            stream = self.proc.stdout
            reader = threading.Thread(
                target=self._forward, args=(lambda: receive_message(stream), stream.close)
            )
        self.name = f"pid {self.pid}"
        reader.daemon = True
        reader.start()

    def _forward(self, receive: Callable[[], object | None], close: Callable[[], None]) -> None:
        """Put each message ``receive`` gives on ``events``, and None once the channel ends."""
        try:
            while True:
                try:
                    message = receive()
                except (OSError, EOFError, pickle.UnpicklingError):
                    message = None
                self.events.put((self, message))
                if message is None:
                    return
        finally:
            close()

    def submit(self, task: ScenarioTask) -> None:
        self.task = task
        self.sent_at = self.clock = time.monotonic()
        self.phase = "setup"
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


class InlineExecutor(Executor):
    """In the calling process, one scenario after another; no hard timeout."""

    name = "inline"

    def execute(self, tasks: Sequence[ScenarioTask], listener: Listener) -> None:
        reaper = start_inline_reaper() if tasks else None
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
        fork_context()  # the fork server loads the framework while the config is read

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
