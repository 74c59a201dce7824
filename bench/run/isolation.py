"""Nothing a run starts outlives it: process groups, reapers and the kill of a worker.

A worker process leads a process group of its own, watched by a small forked reaper
(:func:`isolate`) that kills the group once the run or the worker is gone; an inline run,
which has no worker, is watched by a reaper process of its own
(:func:`start_inline_reaper`, :func:`inline_reaper_main`). :func:`kill_group` is how the
run kills a worker at its timeout. Linux is the platform these are written for (``/proc``,
``PR_SET_PDEATHSIG``); elsewhere they do what the platform allows.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterable
from typing import Any

#: Seconds between two looks of a worker's reaper at the run and at its worker.
REAPER_INTERVAL = 0.2
#: Looks between two notes of the worker's process tree by its reaper (a scan of /proc,
#: tens of milliseconds on a loaded machine): what it kills if the worker itself dies.
TREE_EVERY = 5


_PR_SET_PDEATHSIG = 1
_PR_SET_CHILD_SUBREAPER = 36
_PR_GET_CHILD_SUBREAPER = 37
#: Rounds of :func:`kill_descendants`: a process forking as fast as it is killed is
#: stopped before its children are looked for again.
KILL_ROUNDS = 20


def _prctl(option: int, value: int) -> bool:
    """prctl(option, value) through ctypes (Linux); whether it succeeded."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(option, value, 0, 0, 0) == 0
    except (OSError, AttributeError):  # pragma: no cover - no prctl in this libc
        return False


def become_subreaper(flag: bool = True) -> bool:
    """Make this process a child subreaper (Linux ``PR_SET_CHILD_SUBREAPER``), or no
    longer one (``flag`` false).

    A descendant whose parent dies (a double-forked daemon, a child that left the process
    group or session) is then reparented to this process instead of init, so it stays in
    this process's tree, where :func:`kill_descendants` finds it. Returns whether the
    kernel accepted (False elsewhere).
    """
    return _prctl(_PR_SET_CHILD_SUBREAPER, int(flag))


def is_subreaper() -> bool:
    """Whether this process is a child subreaper (Linux; False elsewhere)."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        flag = ctypes.c_int(0)
        libc.prctl(_PR_GET_CHILD_SUBREAPER, ctypes.byref(flag), 0, 0, 0)
        return bool(flag.value)
    except (OSError, AttributeError):  # pragma: no cover - no prctl in this libc
        return False


def descendants(pid: int) -> list[tuple[int, str]]:
    """The live descendants of ``pid`` (children, theirs, ...), as (pid, start time) (/proc)."""
    tree, todo, found = _children(), [pid], []
    while todo:
        for child, start in tree.get(todo.pop(), []):
            found.append((child, start))
            todo.append(child)
    return found


def kill_descendants(pid: int, spare: tuple[int, ...] = ()) -> int:
    """SIGKILL every descendant of ``pid`` but ``spare``, until none is left; how many.

    Each round stops the descendants found (SIGSTOP: a stopped process forks no more)
    and then kills them; a subreaper ``pid`` keeps orphans in its tree, so new-session,
    new-group and double-forked children are all found. A process is signalled only
    while its start time is the one seen, so a recycled pid is never hit. Where ``pid``
    is this process, the killed children are reaped.
    """
    killed: set[int] = set()
    for _ in range(KILL_ROUNDS):
        found = [(p, t) for p, t in descendants(pid) if p not in spare]
        if not found:
            break
        for sig in (signal.SIGSTOP, signal.SIGKILL):
            for child, start in found:
                if start_time(child) == start:
                    try:
                        os.kill(child, sig)
                        killed.add(child)
                    except OSError:
                        pass
        if pid == os.getpid():
            for child, _ in found:
                if child in killed:
                    _reap(child)
        else:
            time.sleep(0.005)
    return len(killed)


#: Seconds :func:`kill_descendants` waits for a child it killed to be reapable.
REAP_WAIT = 5.0


def _reap(child: int) -> None:
    """Reap ``child`` if it is this process's and has ended, waiting at most
    :data:`REAP_WAIT` s: a SIGKILLed child ends at once, and no wait may block on one
    that was not killed (it would last as long as that process)."""
    deadline = time.monotonic() + REAP_WAIT
    while True:
        try:
            done, _ = os.waitpid(child, os.WNOHANG)
        except OSError:  # not our child (a grandchild): init or its parent reaps it
            return
        if done or time.monotonic() > deadline:
            return
        time.sleep(0.002)


def kill_tree(pid: int) -> None:
    """Stop process ``pid``, SIGKILL all its descendants (:func:`kill_descendants`), then it
    and its process group."""
    try:
        os.kill(pid, signal.SIGSTOP)
    except OSError:
        return
    kill_descendants(pid)
    try:
        if os.name == "posix" and os.getpgid(pid) == pid:
            os.killpg(pid, signal.SIGKILL)
        else:
            os.kill(pid, signal.SIGKILL)
    except OSError:
        pass


def start_time(pid: int) -> str | None:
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


def die_with_parent(parent: int) -> None:
    """Have the kernel SIGKILL this process when its parent dies, and end it now if its
    parent is no longer ``parent`` (it died before the request took effect). For the
    helper processes of a command (the report's drawing workers), so that a SIGKILL of
    the command leaves none running."""
    _die_with_parent()
    if os.getppid() != parent:
        os._exit(1)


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


def isolate(owner: int) -> int:
    """Make this worker the leader of a process group of its own, watched by a reaper.

    The worker's group holds the worker, every process a plugin starts (unless it
    leaves the group on purpose) and the reaper: a small forked process that looks
    every ``REAPER_INTERVAL`` s at ``owner`` (the run that started the worker, not
    the fork server in between) and at the worker, and kills the whole group with
    SIGKILL as soon as either is gone. It needs neither the worker's interpreter
    (a plugin that hangs holding the GIL cannot stop it) nor the fork server, so
    neither a SIGKILL of the run nor a worker that dies leaves a process behind;
    the run kills the same group at a timeout. The worker also asks the kernel
    for SIGKILL at its parent's death (``PR_SET_PDEATHSIG``). The worker is a child
    subreaper (:func:`become_subreaper`): every descendant, even one in a session of its
    own or a double-forked daemon, stays in its tree, and the reaper and a timeout kill
    that tree (:func:`kill_tree`), not only the group.
    Call before the process starts any thread. Returns the reaper's pid (0 where there is
    none).
    """
    if os.name != "posix":  # pragma: no cover - no process groups on Windows
        return 0
    if os.getpgid(0) != os.getpid():
        os.setsid()
    _die_with_parent()
    become_subreaper()
    owner_start = start_time(owner)
    worker = os.getpid()
    reaper = os.fork()
    if reaper == 0:  # the reaper
        try:
            os.closerange(3, 4096)
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            known: list[tuple[int, str]] = []
            looks = 0
            while (
                owner_start is not None  # None: the run was gone before the worker started
                and os.getppid() == worker
                and start_time(owner) == owner_start
            ):
                time.sleep(REAPER_INTERVAL)
                looks += 1
                if looks % TREE_EVERY == 0:  # a look at all of /proc: not at every turn
                    # the worker's tree as last seen: if the worker dies, its orphans leave it
                    known = [d for d in descendants(worker) if d[0] != os.getpid()]
            try:
                os.kill(worker, signal.SIGSTOP)
            except OSError:
                pass
            kill_descendants(worker, spare=(os.getpid(),))
            kill_known(known)
            os.killpg(worker, signal.SIGKILL)
        finally:
            os._exit(0)
    return reaper


def kill_group(proc: Any) -> None:
    """SIGKILL worker ``proc``, all its descendants and its group (:func:`kill_tree`)."""
    pid = proc.pid
    if pid is not None and os.name == "posix" and start_time(pid) is not None:
        kill_tree(pid)
    try:
        proc.kill()
    except (OSError, ValueError, AttributeError):
        pass  # already gone


#: Environment variable marking the processes started during an inline run.
INLINE_RUN_ENV = "RRBENCH_INLINE_RUN"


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


def tagged(token: str) -> list[tuple[int, str]]:
    """Processes whose environment holds ``INLINE_RUN_ENV=token``, as (pid, start time)."""
    mark = f"{INLINE_RUN_ENV}={token}".encode() + b"\0"
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit() and int(entry) != os.getpid():
            try:
                with open(f"/proc/{entry}/environ", "rb") as env:
                    if mark in env.read() + b"\0":
                        start = start_time(int(entry))
                        if start is not None:
                            found.append((int(entry), start))
            except OSError:
                continue
    return found


def kill_known(known: Iterable[tuple[int, str]]) -> int:
    """SIGKILL each process (pid, start time) of ``known`` that is still that process (a
    pid reused since has another start time); how many it killed."""
    killed = 0
    for pid, start in known:
        if start_time(pid) == start:
            try:
                os.kill(pid, signal.SIGKILL)
                killed += 1
            except OSError:
                pass
    return killed


def kill_new_tagged(token: str, spare: set[int], rounds: int = 20) -> int:
    """SIGKILL every process whose environment holds ``INLINE_RUN_ENV=token`` but those
    in ``spare`` (what carried it before), again until none is left (at most ``rounds``
    looks 0.05 s apart: a double-forked daemon's grandchild can appear after its parent
    was killed, orphaned to init, out of reach of the subreaper); how many it killed."""
    killed = 0
    for _ in range(rounds):
        found = [(pid, start) for pid, start in tagged(token) if pid not in spare]
        if not found:
            break
        killed += kill_known(found)
        time.sleep(0.05)
    return killed


def inline_reaper_main(owner: int, token: str = "", interval: float = 0.5) -> None:
    """Watch an inline run (process ``owner``); if it dies, SIGKILL what it had started.

    An inline run has no worker whose process group could be killed: a plugin's
    child process is the run's own child, which outlives a SIGKILL of the run.
    This reaper, a process of its own started by :class:`rrbench.run.local.InlineExecutor`, notes
    the run's descendants every ``interval`` s and, once the run is gone, kills
    them (those still alive with the same start time) and every process whose
    environment carries the run's ``token`` (what the run started since its last
    look). It ends quietly when its standard input closes while the run is alive
    (the run ended normally and wrote "done" first).
    """
    import select

    owner_start = start_time(owner)
    known: list[tuple[int, str]] = []
    while owner_start is not None:  # None: the run was gone before its reaper started
        ready, _, _ = select.select([sys.stdin], [], [], interval)
        if ready:
            if sys.stdin.buffer.read1(4096).endswith(b"done"):
                return  # the run ended normally
            break  # end of input without "done": the run died (its files are closed)
        if start_time(owner) != owner_start:
            break
        tree, todo, found = _children(), [owner], []
        while todo:
            for pid, start in tree.get(todo.pop(), []):
                if pid != os.getpid():
                    found.append((pid, start))
                    todo.append(pid)
        known = found
    if token:
        known += tagged(token)
    kill_known(known)


def start_inline_reaper() -> subprocess.Popen | None:
    """The reaper of an inline run in this process (Linux), or None where it cannot run.

    Marks this process's environment (inherited by what a plugin starts) with a
    token of the run; :meth:`rrbench.run.local.InlineExecutor.execute` removes it at the end.
    """
    if not os.path.isdir("/proc/self"):
        return None
    token = f"{os.getpid()}-{time.time_ns()}"
    os.environ[INLINE_RUN_ENV] = token
    code = (  # this process's sys.path: the reaper imports the same rrbench as the run
        f"import sys; sys.path[:] = {list(sys.path)!r}; "
        "from rrbench.run.isolation import inline_reaper_main; "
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
