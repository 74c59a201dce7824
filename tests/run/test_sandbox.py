"""rrbench.run.sandbox: what a process may do once it entered the sandbox (in a fork)."""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path

import pytest

from rrbench.run import sandbox

needs_sandbox = pytest.mark.skipif(
    sandbox.unsupported() is not None, reason="this kernel cannot sandbox"
)


def _in_sandbox(tmp_path: Path, probes: dict[str, str]) -> dict[str, str]:
    """Run each probe (Python source of one statement) in a forked child after
    :func:`sandbox.enter`; how each went: "done" or the exception's type name."""
    read_end, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: enter, probe, report, leave without cleanup handlers
        try:
            os.close(read_end)
            own = sandbox.enter(tmp_path / "scratch")
            results = {}
            for name, source in probes.items():
                try:
                    exec(source, {"own": own, "os": os, "socket": socket, "Path": Path})
                    results[name] = "done"
                except Exception as exc:
                    results[name] = type(exc).__name__
            os.write(write_end, json.dumps(results).encode())
        finally:
            os._exit(0)
    os.close(write_end)
    with os.fdopen(read_end, "rb") as pipe:
        data = pipe.read()
    os.waitpid(pid, 0)
    return json.loads(data)


@needs_sandbox
def test_a_sandboxed_process_writes_only_its_scratch_and_opens_no_socket(tmp_path, monkeypatch):
    key = tmp_path / "state" / "key"
    key.parent.mkdir()
    key.write_bytes(os.urandom(32))
    monkeypatch.setenv("RRBENCH_KEY_FILE", str(key))
    outside = tmp_path / "outside"
    outside.mkdir()
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen()
    port = server.getsockname()[1]
    try:
        got = _in_sandbox(
            tmp_path,
            {
                "scratch": "(own / 'f').write_text('x')",
                "tmpfile": "__import__('tempfile').NamedTemporaryFile().close()",
                "outside": f"Path({str(outside / 'f')!r}).write_text('x')",
                "key": f"Path({str(key)!r}).read_bytes()",
                "tcp": f"socket.create_connection(('127.0.0.1', {port}), timeout=5)",
                "udp": "socket.socket(socket.AF_INET, socket.SOCK_DGRAM)",
                "inet6": "socket.socket(socket.AF_INET6, socket.SOCK_STREAM)",
                "unix pair": "socket.socketpair()",
                "import": "__import__('scipy.optimize')",
                "devnull": "open(os.devnull, 'w').write('x')",
            },
        )
    finally:
        server.close()
    assert got == {
        "scratch": "done",
        "tmpfile": "done",
        "outside": "PermissionError",
        "key": "PermissionError",
        "tcp": "PermissionError",
        "udp": "PermissionError",
        "inet6": "PermissionError",
        "unix pair": "done",
        "import": "done",
        "devnull": "done",
    }
    assert not (outside / "f").exists()


def test_no_readable_directory_holds_the_key(tmp_path, monkeypatch):
    monkeypatch.setenv("RRBENCH_KEY_FILE", str(tmp_path / "deep" / "state" / "key"))
    monkeypatch.syspath_prepend(str(tmp_path))  # a sys.path entry above the key
    monkeypatch.syspath_prepend(str(tmp_path / "deep" / "lib"))  # and one beside it
    (tmp_path / "deep" / "lib").mkdir(parents=True)
    paths = sandbox.read_paths()
    assert tmp_path.resolve() not in paths and (tmp_path / "deep").resolve() not in paths
    assert (tmp_path / "deep" / "lib").resolve() in paths
    assert Path("/") not in paths


def test_the_socket_filter_allows_unix_and_refuses_every_other_family():
    if sandbox.platform.machine() not in sandbox._SECCOMP_ARCH:
        pytest.skip("no seccomp numbers for this architecture")
    program = sandbox.socket_filter()
    returns = [f.k for f in program if f.code == 0x06]
    assert 0x7FFF0000 in returns  # allow
    assert 0x00050000 | 13 in returns  # EACCES for a foreign socket family
    assert all(f.jt + f.jf < len(program) for f in program)  # every jump lands inside


def test_unsupported_names_what_is_missing(monkeypatch):
    monkeypatch.setattr(sandbox, "landlock_abi", lambda: 0)
    assert "needs Landlock" in sandbox.unsupported()
    monkeypatch.setattr(sandbox, "landlock_abi", lambda: 3)
    monkeypatch.setattr(sandbox, "seccomp_available", lambda: False)
    assert "ABI 4 or seccomp" in sandbox.unsupported()
    monkeypatch.setattr(sandbox, "seccomp_available", lambda: True)
    assert sandbox.unsupported() is None
