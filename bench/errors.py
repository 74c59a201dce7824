"""Exceptions of rrbench.

Every error the user can fix (bad configuration, unknown plugin name) is an
:class:`RRBenchError`; the CLI prints its message without a traceback and exits with status 2.
"""

from __future__ import annotations

from collections.abc import Sequence


class RRBenchError(Exception):
    """A user-facing error: the CLI prints its message (no traceback) and exits with status 2."""


class ConfigError(RRBenchError):
    """A bad configuration value.

    ``str()`` reads like ``config key 'levels[1]': unknown level 'pos'; accepted: position,
    velocity, acceleration``; the ``accepted`` part appears only when ``accepted`` is given.
    A key that starts with "-" is called an option (``option '--timeout': ...``), one in
    capitals an environment variable.
    """

    def __init__(self, key: str, message: str, accepted: Sequence[str] | None = None) -> None:
        self.key = key
        self.message = message
        self.accepted = None if accepted is None else list(accepted)
        if key.startswith("-"):  # a command-line option, e.g. --timeout
            what = "option"
        elif key.isupper() and key.replace("_", "").isalnum():  # RRBENCH_PLUGIN_MODULES
            what = "environment variable"
        else:
            what = "config key"
        text = f"{what} '{key}': {message}"
        if self.accepted is not None:
            text += f"; accepted: {', '.join(self.accepted) or '(none)'}"
        super().__init__(text)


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
