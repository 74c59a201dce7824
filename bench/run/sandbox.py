"""``rrbench run --sandbox``: worker processes that may write only their scratch directory
and open no network connection (Linux: Landlock, and seccomp where available).

:func:`enter` restricts the calling process, irreversibly, and everything it starts:

- **Landlock** (:func:`landlock_abi` >= 1): reading and executing only beneath the
  system's and Python's directories, ``sys.path``, the framework's tree, the model cache
  and the run's reference cache; writing, creating and removing only beneath the scratch
  directory (and writing ``/dev/null``). Nothing that holds the user's key
  (:func:`rrbench.files.key_path`) is readable: a directory above it is left out even if
  ``sys.path`` names it. From ABI 4, binding and connecting TCP sockets are denied; from
  ABI 6, connecting to abstract Unix sockets outside the sandbox too.
- **seccomp** (a BPF filter): ``socket()`` of any family but ``AF_UNIX`` fails with
  ``EACCES`` (UDP, raw and netlink sockets as well as TCP), ``io_uring_setup`` with
  ``EPERM``, and every system call of another ABI (32-bit calls from a 64-bit process)
  with ``EPERM``.

:func:`unsupported` says why a kernel cannot do this (no Landlock; or neither Landlock's
network rules nor seccomp); ``--sandbox`` is then refused with that reason. Other
platforms have no sandbox. A sandbox guards what runs after it is entered, in the
worker: a plugin module's top-level code runs when the registry discovers it, before.
"""

from __future__ import annotations

import ctypes
import os
import platform
import stat
import sys
from pathlib import Path

#: System call numbers of Landlock (the same on every Linux architecture).
_SYS_CREATE_RULESET, _SYS_ADD_RULE, _SYS_RESTRICT_SELF = 444, 445, 446
_CREATE_RULESET_VERSION = 1
_RULE_PATH_BENEATH = 1
_PR_SET_NO_NEW_PRIVS = 38
_PR_GET_SECCOMP = 21
_PR_SET_SECCOMP = 22
_SECCOMP_MODE_FILTER = 2

# Landlock file-system rights, by the ABI that introduced them.
_EXECUTE, _WRITE_FILE, _READ_FILE, _READ_DIR = 1 << 0, 1 << 1, 1 << 2, 1 << 3
_WRITE_DIR_RIGHTS = sum(1 << b for b in range(4, 13))  # remove/make dir, file, sock, fifo...
_REFER, _TRUNCATE = 1 << 13, 1 << 14
_NET_BIND_TCP, _NET_CONNECT_TCP = 1 << 0, 1 << 1
_SCOPE_ABSTRACT_UNIX_SOCKET = 1 << 0

#: (audit architecture, socket, io_uring_setup) system call numbers of this machine.
_SECCOMP_ARCH = {
    "x86_64": (0xC000003E, 41, 425),
    "aarch64": (0xC00000B7, 198, 425),
}
_AF_UNIX = 1
_EACCES, _EPERM = 13, 1


class _RulesetAttr(ctypes.Structure):
    _fields_ = [
        ("handled_access_fs", ctypes.c_uint64),
        ("handled_access_net", ctypes.c_uint64),
        ("scoped", ctypes.c_uint64),
    ]


class _PathBeneathAttr(ctypes.Structure):
    _pack_ = 1
    _fields_ = [("allowed_access", ctypes.c_uint64), ("parent_fd", ctypes.c_int32)]


class _SockFilter(ctypes.Structure):
    _fields_ = [
        ("code", ctypes.c_uint16),
        ("jt", ctypes.c_uint8),
        ("jf", ctypes.c_uint8),
        ("k", ctypes.c_uint32),
    ]


class _SockFprog(ctypes.Structure):
    _fields_ = [("len", ctypes.c_uint16), ("filter", ctypes.POINTER(_SockFilter))]


class SandboxError(RuntimeError):
    """The sandbox could not be entered (the worker records its scenario as an error)."""


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL(None, use_errno=True)


def landlock_abi() -> int:
    """The Landlock ABI version of this kernel (``landlock_create_ruleset`` with
    ``LANDLOCK_CREATE_RULESET_VERSION``); 0 where there is none (or not Linux)."""
    if not sys.platform.startswith("linux"):
        return 0
    try:
        version = _libc().syscall(
            _SYS_CREATE_RULESET, None, ctypes.c_size_t(0), _CREATE_RULESET_VERSION
        )
    except (OSError, AttributeError):
        return 0
    return max(int(version), 0)


def seccomp_available() -> bool:
    """Whether this kernel filters system calls (``PR_GET_SECCOMP`` answers) on an
    architecture whose numbers the filter knows."""
    if not sys.platform.startswith("linux") or platform.machine() not in _SECCOMP_ARCH:
        return False
    try:
        return _libc().prctl(_PR_GET_SECCOMP, 0, 0, 0, 0) >= 0
    except (OSError, AttributeError):
        return False


def unsupported() -> str | None:
    """Why ``--sandbox`` cannot run here, or None when it can."""
    if not sys.platform.startswith("linux"):
        return f"needs Linux (Landlock and seccomp); this is {sys.platform}"
    abi = landlock_abi()
    if abi < 1:
        return (
            "needs Landlock to keep workers from writing outside their scratch "
            f"directory, and kernel {platform.release()} has none (or it is disabled: "
            "lsm= boot option)"
        )
    if abi < 4 and not seccomp_available():
        return (
            f"needs Landlock ABI 4 or seccomp to deny network connections; kernel "
            f"{platform.release()} has Landlock ABI {abi} and no seccomp"
        )
    return None


def _fs_rights(abi: int) -> int:
    rights = _EXECUTE | _WRITE_FILE | _READ_FILE | _READ_DIR | _WRITE_DIR_RIGHTS
    if abi >= 2:
        rights |= _REFER
    if abi >= 3:
        rights |= _TRUNCATE
    return rights


def read_paths(extra: tuple[str, ...] = ()) -> list[Path]:
    """The directories a sandboxed worker may read and execute beneath: the system's,
    Python's, ``sys.path``, the framework's tree and ``extra``, less any that holds the
    user's key (:func:`rrbench.files.key_path`)."""
    from rrbench import files
    from rrbench.files import key_path

    # the key's directory and those above it, as (device, inode): a candidate that is one
    # of them, under whatever name or link, is left out
    above: set[tuple[int, int]] = set()
    for directory in [key_path().absolute().parent, *key_path().absolute().parents]:
        try:
            info = os.stat(directory)
        except OSError:
            continue
        above.add((info.st_dev, info.st_ino))
    candidates = ["/usr", "/lib", "/lib64", "/lib32", "/bin", "/sbin", "/etc", "/opt"]
    candidates += ["/proc", "/sys", "/dev", "/run"]
    candidates += [sys.prefix, sys.base_prefix, sys.exec_prefix, *sys.path, os.getcwd()]
    candidates += [os.path.dirname(os.path.dirname(os.path.abspath(files.__file__))), *extra]
    found: dict[tuple[int, int], Path] = {}
    for entry in candidates:
        if not entry:
            continue
        try:
            info = os.stat(entry)
        except OSError:
            continue
        ident = (info.st_dev, info.st_ino)
        if stat.S_ISDIR(info.st_mode) and ident not in above:
            found.setdefault(ident, Path(os.path.abspath(entry)))
    return list(found.values())


def _add_rule(libc: ctypes.CDLL, ruleset: int, path: Path, rights: int) -> None:
    fd = os.open(path, os.O_PATH | os.O_CLOEXEC)
    try:
        attr = _PathBeneathAttr(rights, fd)
        if libc.syscall(_SYS_ADD_RULE, ruleset, _RULE_PATH_BENEATH, ctypes.byref(attr), 0):
            error = ctypes.get_errno()
            raise SandboxError(f"landlock_add_rule {path}: {os.strerror(error)}")
    finally:
        os.close(fd)


def _landlock(scratch: Path, readable: list[Path]) -> None:
    libc = _libc()
    abi = landlock_abi()
    handled = _fs_rights(abi)
    attr = _RulesetAttr(handled, 0, 0)
    size = 8
    if abi >= 4:
        attr.handled_access_net = _NET_BIND_TCP | _NET_CONNECT_TCP
        size = 16
    if abi >= 6:
        attr.scoped = _SCOPE_ABSTRACT_UNIX_SOCKET
        size = 24
    ruleset = libc.syscall(_SYS_CREATE_RULESET, ctypes.byref(attr), ctypes.c_size_t(size), 0)
    if ruleset < 0:
        raise SandboxError(f"landlock_create_ruleset: {os.strerror(ctypes.get_errno())}")
    try:
        for path in readable:
            _add_rule(libc, ruleset, path, _EXECUTE | _READ_FILE | _READ_DIR)
        _add_rule(libc, ruleset, scratch, handled)
        null_rights = _WRITE_FILE | _READ_FILE | (_TRUNCATE if abi >= 3 else 0)
        _add_rule(libc, ruleset, Path(os.devnull), null_rights)
        if libc.prctl(_PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0):
            raise SandboxError(f"PR_SET_NO_NEW_PRIVS: {os.strerror(ctypes.get_errno())}")
        if libc.syscall(_SYS_RESTRICT_SELF, ruleset, 0):
            raise SandboxError(f"landlock_restrict_self: {os.strerror(ctypes.get_errno())}")
    finally:
        os.close(ruleset)


def _bpf(code: int, k: int, jt: int = 0, jf: int = 0) -> _SockFilter:
    return _SockFilter(code, jt, jf, k)


def socket_filter() -> list[_SockFilter]:
    """The seccomp program: deny ``socket()`` but ``AF_UNIX``, ``io_uring_setup`` and
    every system call of a foreign ABI; allow the rest."""
    arch, socket_nr, uring_nr = _SECCOMP_ARCH[platform.machine()]
    ld_w_abs, jeq_k, ret_k = 0x20, 0x15, 0x06
    jset_k = 0x45
    allow, errno_base = 0x7FFF0000, 0x00050000
    program = [
        _bpf(ld_w_abs, 4),  # seccomp_data.arch
        _bpf(jeq_k, arch, jt=1, jf=0),
        _bpf(ret_k, errno_base | _EPERM),  # another ABI: refused
        _bpf(ld_w_abs, 0),  # seccomp_data.nr
    ]
    if platform.machine() == "x86_64":  # x32 calls share the arch, with this bit set
        program += [_bpf(jset_k, 0x40000000, jt=0, jf=1), _bpf(ret_k, errno_base | _EPERM)]
    program += [
        _bpf(jeq_k, uring_nr, jt=0, jf=1),
        _bpf(ret_k, errno_base | _EPERM),
        _bpf(jeq_k, socket_nr, jt=1, jf=0),
        _bpf(ret_k, allow),
        _bpf(ld_w_abs, 16),  # args[0], low 32 bits (little-endian): the family
        _bpf(jeq_k, _AF_UNIX, jt=0, jf=1),
        _bpf(ret_k, allow),
        _bpf(ret_k, errno_base | _EACCES),
    ]
    return program


def _seccomp() -> None:
    libc = _libc()
    program = socket_filter()
    array = (_SockFilter * len(program))(*program)
    prog = _SockFprog(len(program), ctypes.cast(array, ctypes.POINTER(_SockFilter)))
    if libc.prctl(_PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0):
        raise SandboxError(f"PR_SET_NO_NEW_PRIVS: {os.strerror(ctypes.get_errno())}")
    if libc.prctl(_PR_SET_SECCOMP, _SECCOMP_MODE_FILTER, ctypes.byref(prog), 0, 0):
        raise SandboxError(f"seccomp filter: {os.strerror(ctypes.get_errno())}")


#: Set in a process once :func:`enter` has restricted it (the restriction cannot be undone).
_ENTERED: list[str] = []


def enter(scratch: str | Path, readable: tuple[str, ...] = ()) -> Path:
    """Restrict this process (and what it starts) for good: write only beneath a fresh
    directory under ``scratch`` (made here, ``TMPDIR`` pointed at it), read beneath
    :func:`read_paths` (``readable`` added), no network connection. Returns the
    directory; a second call in the same process returns the first's.
    :class:`SandboxError` when the kernel refuses."""
    if _ENTERED:
        return Path(_ENTERED[0])
    reason = unsupported()
    if reason is not None:
        raise SandboxError(reason)
    root = Path(scratch)
    root.mkdir(parents=True, exist_ok=True)
    own = root / f"worker-{os.getpid()}"
    own.mkdir(exist_ok=True)
    readable_paths = read_paths(readable)
    if seccomp_available():
        _seccomp()
    _landlock(own.resolve(), readable_paths)
    os.environ["TMPDIR"] = str(own)
    import tempfile

    tempfile.tempdir = None  # the next temporary file goes to TMPDIR
    _ENTERED.append(str(own))
    return own
