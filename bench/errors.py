"""Exceptions of rrbench.

Every error the user can fix (bad configuration, unknown plugin name) is an
:class:`RRBenchError`; the CLI prints its message without a traceback and exits with status 2.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import ClassVar


class RRBenchError(Exception):
    """A user-facing error: the CLI prints its message (no traceback) and exits with status 2."""


class ConfigError(RRBenchError):
    """A bad value of a configuration key: a config file's entry or a plugin's parameter.

    ``str()`` reads like ``config key 'levels[1]': unknown level 'pos'; accepted: position,
    velocity, acceleration``; the ``accepted`` part appears only when ``accepted`` is given.
    What the key is comes from the class, never from its spelling: a command-line option
    is an :class:`OptionError`, an environment variable an :class:`EnvironmentVariableError`,
    a run directory that cannot be read a :class:`RunDirectoryError`, a plugin that
    cannot run on a model :class:`Refused`.
    """

    #: What ``key`` names, in the message.
    what: ClassVar[str] = "config key"

    def __init__(self, key: str, message: str, accepted: Sequence[str] | None = None) -> None:
        self.key = key
        self.message = message
        self.accepted = None if accepted is None else list(accepted)
        text = f"{self.what} '{key}': {message}"
        if self.accepted is not None:
            text += f"; accepted: {', '.join(self.accepted) or '(none)'}"
        super().__init__(text)


class OptionError(ConfigError):
    """A bad command-line option: ``option '--timeout': expected a positive number ...``
    (a :class:`ConfigError` of the command line, caught where one is)."""

    what = "option"


class EnvironmentVariableError(ConfigError):
    """A bad environment variable: ``environment variable 'RRBENCH_PLUGIN_MODULES': ...``."""

    what = "environment variable"


class RunDirectoryError(RRBenchError):
    """A run directory, or a file in it, that cannot be used: missing, damaged, not
    rrbench's, someone else's files, or in use by another run.

    ``str()`` reads like ``runs/a/summary.parquet: not a readable Parquet file ...``:
    ``path`` (the directory or the file at fault), then what is wrong with it.
    """

    def __init__(self, path: object, message: str) -> None:
        self.path = str(path)
        self.message = message
        super().__init__(f"{path}: {message}")


class Refused(RRBenchError):
    """A plugin that cannot run here: on this model (a serial-URDF solver given a closed
    chain), or at all (an optional extra not installed). Not a bad key: the configuration
    is well formed, the plugin declines it.

    ``str()`` reads like ``trac-ik cannot run on 3-rprr: needs a serial urdf model``, or
    ``trac-ik cannot run: pytracik is not installed: ...`` when no model is named.
    """

    def __init__(self, plugin: str, reason: str, model: str = "") -> None:
        self.plugin = plugin
        self.reason = reason
        self.model = model
        where = f" on {model}" if model else ""
        super().__init__(f"{plugin} cannot run{where}: {reason}")


class UnknownPluginError(RRBenchError):
    """A plugin name that is not registered.

    ``str()`` reads like ``unknown method 'foo'; registered methods: a, b, c``.
    """

    def __init__(self, kind: str, name: str, registered: Sequence[str]) -> None:
        self.kind = kind
        self.name = name
        self.registered = list(registered)
        listing = ", ".join(self.registered) or "(none)"
        super().__init__(f"unknown {kind} '{name}'; registered {kind}s: {listing}")
