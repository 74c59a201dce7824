"""The framework's files: written through no symbolic link, and verified when read.

Two guarantees for every file the framework writes, in a run directory or a cache:

- **No link followed.** :func:`atomic_write` refuses a destination that is a symbolic
  link (:class:`LinkedEntryError`, one line naming it: the CLI exits 2), writes a
  temporary file it creates itself (``O_CREAT | O_EXCL | O_NOFOLLOW``, a random name in
  the same directory) and renames it over the destination; :func:`real_directory` and
  :func:`open_lock` refuse a linked directory or lock file the same way. A run directory
  shared or downloaded with a link in it (``config.toml -> ~/.bashrc``) is refused, not
  written through.
- **Keyed digests.** :func:`keyed_digest` is an HMAC-SHA256 under a per-user secret
  (:func:`secret`: 32 random bytes in ``$RRBENCH_KEY_FILE``, default
  ``$XDG_STATE_HOME/rrbench/key`` or ``~/.local/state/rrbench/key``, mode 0600, made on
  first use). The framework signs what it writes (scenario records, reference values,
  generated model code) and checks the signature when it reads them: a file rewritten by
  a process without the key, its plain hash recomputed, no longer verifies. A worker
  under ``--sandbox`` cannot read the key (:mod:`rrbench.run.sandbox`); an unsandboxed
  plugin runs as the same user and could read it, which is why the sandbox exists.
"""

from __future__ import annotations

import errno
import hashlib
import hmac
import os
import secrets
from collections.abc import Callable
from pathlib import Path
from typing import IO

from rrbench.errors import RRBenchError

#: Environment variable naming the per-user key file (default: see :func:`key_path`).
KEY_ENV = "RRBENCH_KEY_FILE"
#: Bytes of the per-user key.
KEY_BYTES = 32


class LinkedEntryError(RRBenchError):
    """A file or directory the framework would write is a symbolic link: refused."""

    def __init__(self, path: Path | str) -> None:
        super().__init__(
            f"{path}: is a symbolic link; rrbench writes nothing through a link "
            "(remove it, or choose another directory)"
        )
        self.path = str(path)


def text_path(path: Path | str, what: str) -> Path:
    """``path``, refused (:class:`~rrbench.errors.RRBenchError` naming ``what``, one line)
    unless its name is valid text: a name with bytes that are not UTF-8 (which Python
    holds as surrogates) cannot be handed to the table library nor printed."""
    try:
        str(path).encode("utf-8")
    except UnicodeEncodeError:
        shown = os.fsencode(path)
        raise RRBenchError(
            f"{what} {shown!r}: the path is not valid UTF-8; choose a name in UTF-8"
        ) from None
    return Path(path)


def refuse_link(path: Path | str) -> None:
    """Raise :class:`LinkedEntryError` if ``path`` is a symbolic link (dangling or not)."""
    if os.path.islink(path):
        raise LinkedEntryError(path)


def real_directory(path: Path | str) -> Path:
    """``path`` as a directory that is no link, made (with its parents) if missing."""
    path = Path(path)
    refuse_link(path)
    path.mkdir(parents=True, exist_ok=True)
    refuse_link(path)  # made meanwhile as a link by someone else
    return path


def _file_mode() -> int:
    """The mode of a new file under this process's umask (what ``open`` would give)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


def open_new(path: Path | str, mode: int | None = None) -> int:
    """A descriptor of a new file at ``path``, created here: never an existing file or
    the target of a link (``O_CREAT | O_EXCL | O_NOFOLLOW``; ``FileExistsError`` if
    something is there)."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0)
    flags |= getattr(os, "O_CLOEXEC", 0)
    return os.open(path, flags, _file_mode() if mode is None else mode)


def atomic_write(
    path: Path | str, data: bytes | str | Callable[[IO[bytes]], None], mode: int | None = None
) -> None:
    """Write ``data`` (bytes, text as UTF-8, or a function given the binary handle) to
    ``path`` at once: a new temporary file beside it, then a rename over it.

    The destination must not be a symbolic link (:class:`LinkedEntryError`); the file
    gets the mode of any new file (``mode`` overrides it); a reader sees the old file or
    the new one, never half of one; the temporary file is gone whatever happens.
    """
    path = Path(path)
    refuse_link(path)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")
    fd = open_new(tmp, mode)
    try:
        with os.fdopen(fd, "wb") as handle:
            if isinstance(data, str):
                handle.write(data.encode("utf-8"))
            elif isinstance(data, bytes):
                handle.write(data)
            else:
                data(handle)
        refuse_link(path)  # a link put there while the file was written
        os.replace(tmp, path)  # a rename replaces a link, it never writes through one
    finally:
        if os.path.lexists(tmp):
            os.unlink(tmp)


def open_lock(path: Path | str) -> IO[str]:
    """The lock file ``path`` opened for reading and writing, created if missing; a link
    there is refused (:class:`LinkedEntryError`), never followed."""
    flags = os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags, _file_mode())
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise LinkedEntryError(path) from None
        raise
    return os.fdopen(fd, "r+")


def read_no_link(path: Path | str) -> bytes:
    """The bytes of the regular file ``path``, opened without following a link
    (``OSError`` for a link, as for a missing file)."""
    flags = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    fd = os.open(path, flags)
    with os.fdopen(fd, "rb") as handle:
        return handle.read()


def key_path() -> Path:
    """The per-user key file: ``$RRBENCH_KEY_FILE``, else ``$XDG_STATE_HOME/rrbench/key``,
    else ``~/.local/state/rrbench/key``."""
    env = os.environ.get(KEY_ENV)
    if env:
        return Path(env)
    state = os.environ.get("XDG_STATE_HOME") or os.path.join(
        os.path.expanduser("~"), ".local", "state"
    )
    return Path(state) / "rrbench" / "key"


_SECRETS: dict[str, bytes | None] = {}


def secret() -> bytes | None:
    """The per-user key (made on first use, mode 0600), or None where it cannot be read
    or made (a sandboxed worker): then nothing is signed and nothing verifies."""
    path = key_path()
    if str(path) in _SECRETS:
        return _SECRETS[str(path)]
    value: bytes | None = None
    try:
        value = read_no_link(path)
    except FileNotFoundError:
        try:
            path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
            tmp = path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")
            fd = open_new(tmp, 0o600)
            with os.fdopen(fd, "wb") as handle:
                handle.write(secrets.token_bytes(KEY_BYTES))
            try:
                os.link(tmp, path)  # never replaces a key another process made first
            except FileExistsError:
                pass
            finally:
                os.unlink(tmp)
            value = read_no_link(path)
        except OSError:
            value = None
    except OSError:
        value = None
    if value is not None and len(value) < KEY_BYTES:
        value = None  # a truncated or foreign file signs nothing
    _SECRETS[str(path)] = value
    return value


def keyed_digest(purpose: str, *parts: bytes | str) -> str | None:
    """HMAC-SHA256 (hex) under :func:`secret` of ``purpose`` and ``parts`` (each length-
    prefixed, so no two sequences collide); None without a key."""
    key = secret()
    if key is None:
        return None
    mac = hmac.new(key, purpose.encode() + b"\0", hashlib.sha256)
    for part in parts:
        raw = part.encode("utf-8") if isinstance(part, str) else bytes(part)
        mac.update(len(raw).to_bytes(8, "big") + raw)
    return mac.hexdigest()


def verify_digest(digest: object, purpose: str, *parts: bytes | str) -> bool:
    """Whether ``digest`` is :func:`keyed_digest` of ``purpose`` and ``parts``
    (compared in constant time; False without a key)."""
    expected = keyed_digest(purpose, *parts)
    return (
        expected is not None and isinstance(digest, str) and hmac.compare_digest(expected, digest)
    )
