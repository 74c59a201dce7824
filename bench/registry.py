"""Plugin base class and name -> class registries with lazy discovery.

A plugin is a :class:`Plugin` subclass registered in a :class:`Registry` with the
:meth:`Registry.register` decorator. A registry finds its plugins lazily, once, on first use: it
imports every public module of its ``package`` (modules register their classes on import) and
then loads the entry points of its ``entry_point_group``, so third-party packages can add
plugins. A plugin that fails to import is recorded in ``Registry.broken`` and reported by one
warning; it never breaks the registry.
"""

from __future__ import annotations

import importlib
import pkgutil
import warnings
from collections.abc import Iterable, Iterator
from importlib.metadata import entry_points
from types import ModuleType
from typing import Any, ClassVar, Generic, TypeVar

from rrbench.errors import EnvironmentVariableError, RRBenchError, UnknownPluginError
from rrbench.params import Domain, Param, canonical_name, parse_name, resolve_params, typed_params

_SUPPORTED_DEFAULTS = (bool, int, float, str, tuple, type(None))


class Plugin:
    """Base of every plugin. Class attributes declare what it is (a plugin file reads like a form):

    name: ClassVar[str] -- the registry name, e.g. "slsqp";
    parameters: ClassVar[dict[str, Param]] = {} -- each parameter once, as
        ``Param(default, domain)`` (rrbench.params), in declaration order (which is the order
        of the canonical name); the default's type (bool, int, float, str, tuple) decides how
        raw strings are coerced, the domain (Interval, Options, Flag, Text, TupleOf) which
        values are accepted and their type;
    description: ClassVar[str] = "" -- one line, for listings.

    An instance holds its full, resolved parameters in ``self.params``, each value checked
    against its domain and of the domain's type (a float parameter is a float): a plugin
    neither checks nor casts them.
    """

    name: ClassVar[str]
    parameters: ClassVar[dict[str, Param]] = {}
    #: Pairs (a, b) of parameters with a < b required (e.g. a stroke's lower and upper limit).
    ordered: ClassVar[tuple[tuple[str, str], ...]] = ()
    description: ClassVar[str] = ""

    def __init__(self, **params: object) -> None:
        """Store the declared defaults updated with ``params``, checked and typed
        (:func:`~rrbench.params.typed_params`); an undeclared key or a value outside its
        domain raises :class:`~rrbench.errors.ConfigError`. A class whose declarations are not all
        :class:`~rrbench.params.Param` (one written before domains were required, never
        registered) gets the registry's one-line ``ValueError`` saying what to change."""
        if hasattr(self, "domains") or not all(
            isinstance(declared, Param) for declared in self.parameters.values()
        ):
            check_declarations(type(self))
        self.params: dict[str, Any] = typed_params(self.name, params, self.parameters, self.ordered)

    @classmethod
    def defaults(cls) -> dict[str, object]:
        """The declared default of each parameter, in declaration order."""
        return {key: declared.default for key, declared in cls.parameters.items()}

    @property
    def identity(self) -> str:
        """The canonical parametrized name, e.g. ``slsqp[ftol=1e-10]`` (:func:`canonical_name`)."""
        return canonical_name(self.name, self.params, self.parameters)

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.identity}>"


P = TypeVar("P", bound=Plugin)


class Registry(Generic[P]):
    """Plugins of one kind (e.g. "method"), by name.

    ``package`` (dotted name) is a package whose public modules are imported on discovery;
    ``entry_point_group`` is an ``importlib.metadata`` entry-point group whose entry points name
    plugin classes (registered if not already) or modules (importing them registers).
    Iterating yields the plugin classes sorted by name; ``x in registry`` accepts a name or a class.
    """

    def __init__(
        self, kind: str, package: str | None = None, entry_point_group: str | None = None
    ) -> None:
        self.kind = kind
        self.package = package
        self.entry_point_group = entry_point_group
        self.broken: dict[str, str] = {}
        self._classes: dict[str, type[P]] = {}
        #: create()'s parsed names: spec -> (name, class, resolved parameters).
        self._created: dict[str, tuple[str, type[P], dict[str, object]]] = {}
        self._discovered = False
        self._builtins_discovered = False
        self._clash: PluginClashError | None = None

    def register(self, cls: type[P]) -> type[P]:
        """Register ``cls`` under ``cls.name``; usable as a class decorator (returns ``cls``).

        A name already taken by a different class raises ``ValueError``; re-registering the same
        class, or its new version after a module reload (same module and qualified name), is
        fine and keeps the newest class.
        """
        if not (isinstance(cls, type) and issubclass(cls, Plugin)):
            raise TypeError(f"{self.kind} plugins must be Plugin subclasses, got {cls!r}")
        name = getattr(cls, "name", None)
        if not isinstance(name, str) or parse_name(name) != (name, {}):
            raise ValueError(f"{cls.__qualname__}: invalid {self.kind} name {name!r}")
        check_declarations(cls)
        if not self._discovered and not self.is_builtin(cls):
            # A plugin from outside the package (RRBENCH_PLUGIN_MODULES, a test, a script)
            # meets the built-ins first, so that a name clash is refused as it is for an
            # entry point, whatever the order of the imports.
            self._discover()
        old = self._classes.get(name)
        if old is not None and _qualified(old) != _qualified(cls):
            raise PluginClashError(self.kind, name, old, cls)
        self._classes[name] = cls
        return cls

    def is_builtin(self, cls: type) -> bool:
        """Whether ``cls`` is the project's own: defined in this registry's package or in
        the framework (``rrbench``), not loaded from an entry point or another module."""
        return _inside(cls, self.package) or _inside(cls, "rrbench")

    def names(self) -> list[str]:
        """Sorted names of all registered plugins (runs discovery on first use)."""
        self._discover()
        return sorted(self._classes)

    def get(self, name: str) -> type[P]:
        """The class registered as ``name``; :class:`UnknownPluginError` lists the registered
        names."""
        self._discover()
        try:
            return self._classes[name]
        except KeyError:
            raise UnknownPluginError(self.kind, name, self.names()) from None

    def class_of(self, identity: str) -> type[P]:
        """The class that a parametrized name such as ``slsqp[ftol=1e-10]`` names (here, the
        class registered as ``slsqp``); its parameters are neither read nor checked. The one
        parser of identities, :func:`~rrbench.params.parse_name`, reads the name: malformed
        text raises :class:`~rrbench.errors.ConfigError`, an unknown name
        :class:`UnknownPluginError`."""
        return self.get(parse_name(identity)[0])

    def create(self, spec: str) -> P:
        """Instantiate a parametrized name such as ``slsqp[ftol=1e-10]`` (raw values coerced to the
        types of the declared defaults).

        The name is parsed and its values checked once per process: the class and the
        resolved parameters are kept for ``spec`` while the name stays registered to that
        class, so that the config, the worker and the grading that build a scenario's
        plugins do not parse and check them again."""
        self._discover()
        known = self._created.get(spec)
        if known is None or self._classes.get(known[0]) is not known[1]:
            name, raw = parse_name(spec)
            cls = self.get(name)
            known = (name, cls, resolve_params(self.kind, name, raw, cls.parameters))
            self._created[spec] = known
        return known[1](**known[2])

    def __iter__(self) -> Iterator[type[P]]:
        return (self._classes[name] for name in self.names())

    def __contains__(self, item: object) -> bool:
        self._discover()
        if isinstance(item, str):
            return item in self._classes
        return any(cls is item for cls in self._classes.values())

    def __len__(self) -> int:
        self._discover()
        return len(self._classes)

    def _discover(self) -> None:
        """Import the package modules and load the entry points, once. A name clash
        (:class:`PluginClashError`) is not a broken plugin: it is raised, now and on every
        later use of the registry, until one of the two definitions is renamed."""
        if self._clash is not None:
            raise self._clash
        if self._discovered:
            return
        self._discovered = True  # set first: plugin modules may use the registry on import
        self.discover_builtins()
        if self.entry_point_group is not None and not _BUILTINS_ONLY:
            for ep in entry_points(group=self.entry_point_group):
                try:
                    obj = ep.load()
                    if isinstance(obj, type):
                        self.register(obj)  # a no-op if its module registered it already
                    elif not isinstance(obj, ModuleType):
                        raise TypeError(f"{ep.value} is neither a plugin class nor a module")
                except PluginClashError as exc:
                    self._clash = exc
                    raise
                except KeyboardInterrupt:
                    raise
                except BaseException as exc:  # even SystemExit: a broken plugin is skipped
                    self._mark_broken(ep.name, exc)

    def discover_builtins(self) -> None:
        """Import the modules of the registry's package (the project's own plugins), once,
        without the entry points: what a process that must load no third-party plugin
        (the fork server, a grading process) discovers."""
        if self._builtins_discovered:
            return
        self._builtins_discovered = True
        if self.package is not None:
            self._discover_package(self.package)

    def load_entry_point(self, name: str) -> bool:
        """Load the entry point called ``name`` of this registry's group, alone; whether one
        was found. For a process that needs one third-party plugin (a grading process
        needs the scenario's model) and must not import the others."""
        if self.entry_point_group is None:
            return False
        for ep in entry_points(group=self.entry_point_group, name=name):
            obj = ep.load()
            if isinstance(obj, type):
                self.register(obj)
            return True
        return False

    def _discover_package(self, package: str) -> None:
        try:
            pkg = importlib.import_module(package)
        except KeyboardInterrupt:
            raise
        except BaseException as exc:
            self._mark_broken(package, exc)
            return
        for info in pkgutil.iter_modules(getattr(pkg, "__path__", []), prefix=f"{package}."):
            if info.name.rpartition(".")[2].startswith("_"):
                continue
            try:
                importlib.import_module(info.name)
            except PluginClashError as exc:
                self._clash = exc
                raise
            except KeyboardInterrupt:
                raise
            except BaseException as exc:
                self._mark_broken(info.name, exc)

    def _mark_broken(self, name: str, exc: BaseException) -> None:
        self.broken[name] = f"{type(exc).__name__}: {exc}"
        warnings.warn(
            f"skipping {self.kind} plugin '{name}': {self.broken[name]}", RuntimeWarning, 3
        )


_BUILTINS_ONLY = False


def builtins_only() -> None:
    """From now on, no registry of this process loads an entry point on discovery: it
    finds the project's own plugins (and those imported on purpose) only. A grading
    process calls it before its first look-up, so that no third-party plugin's code runs
    where verdicts are computed."""
    global _BUILTINS_ONLY
    _BUILTINS_ONLY = True


def check_declarations(cls: type[Plugin]) -> None:
    """Refuse (``ValueError``, one line saying what to change) a plugin whose parameters are
    not each declared once as ``Param(default, domain)`` with the default inside its domain.

    A plugin written before domains were required (bare defaults in ``parameters`` and
    a separate ``domains`` dict) is told to merge the two; it does not run half-checked.
    """
    name = getattr(cls, "name", cls.__qualname__)
    parameters = getattr(cls, "parameters", None)
    if not isinstance(parameters, dict):
        raise ValueError(f"{name}: `parameters` must be a dict of Param(default, domain)")
    if hasattr(cls, "domains"):
        raise ValueError(
            f"{name}: the `domains` dict is no longer read: declare each parameter once, "
            f'"key": Param(default, domain) (rrbench.params), and delete `domains`'
        )
    for key, declared in parameters.items():
        if not isinstance(key, str) or not key.isidentifier():
            raise ValueError(f"{name}: parameter name {key!r} is not an identifier")
        if not isinstance(declared, Param):
            raise ValueError(
                f"{name}: parameter {key}={declared!r} has no domain: declare it as "
                f'"{key}": Param({declared!r}, <domain>) (rrbench.params: Interval, Options, '
                "Flag, Text, TupleOf)"
            )
        default, domain = declared.default, declared.domain
        if not isinstance(default, _SUPPORTED_DEFAULTS):
            raise ValueError(f"{name}: unsupported parameter {key}={default!r}")
        if not isinstance(domain, Domain):
            raise ValueError(f"{name}: the domain of {key} is {domain!r}, not a Domain")
        if not domain.contains(default):
            raise ValueError(
                f"{name}: the default {key}={default!r} is outside its domain ({domain.describe()})"
            )


def _qualified(cls: type) -> str:
    return f"{cls.__module__}.{cls.__qualname__}"


def _inside(cls: type, package: str | None) -> bool:
    module = str(getattr(cls, "__module__", ""))
    return package is not None and (module == package or module.startswith(package + "."))


def _where(cls: type) -> str:
    """A plugin class and the file that defines it, for messages."""
    import inspect

    try:
        return f"{_qualified(cls)} ({inspect.getfile(cls)})"
    except (TypeError, OSError):
        return _qualified(cls)


class PluginClashError(RRBenchError, ValueError):
    """Two plugin classes under one name: refused on every route (package, entry point,
    RRBENCH_PLUGIN_MODULES), naming both definitions."""

    def __init__(self, kind: str, name: str, old: type, new: type) -> None:
        self.name, self.old, self.new = name, old, new
        super().__init__(
            f"{kind} name '{name}' of {_where(new)} is already taken by {_where(old)}: "
            "rename one of them"
        )


#: Environment variable naming plugin modules to import (comma-separated), in every command.
PLUGIN_MODULES_ENV = "RRBENCH_PLUGIN_MODULES"


def load_plugin_modules(names: Iterable[str] | None = None) -> list[str]:
    """Import the plugin modules ``names`` (default: those of RRBENCH_PLUGIN_MODULES), so
    that they register their plugins; the modules imported. A module that cannot be
    imported is an EnvironmentVariableError naming it (a misspelt name must not end as "unknown
    method"); a name clash with a registered plugin is a :class:`PluginClashError`.
    Every command of the CLI calls this first, so that list, solve and run see the same
    plugins."""
    import os
    import sys

    if names is None:
        names = os.environ.get(PLUGIN_MODULES_ENV, "").split(",")
    loaded = []
    for name in (n.strip() for n in names):
        if not name or name == "__main__":
            continue
        if name not in sys.modules:
            try:
                importlib.import_module(name)
            except RRBenchError:
                raise
            except (Exception, SystemExit) as exc:
                raise EnvironmentVariableError(
                    PLUGIN_MODULES_ENV,
                    f"cannot import plugin module '{name}': {type(exc).__name__}: {exc}",
                ) from None
        loaded.append(name)
    return loaded


def plugin_files(classes: Iterable[type]) -> dict[str, str]:
    """The file that defines each plugin class, by its ``module.QualName``."""
    import inspect

    out = {}
    for cls in classes:
        try:
            out[_qualified(cls)] = inspect.getfile(cls)
        except (TypeError, OSError):
            out[_qualified(cls)] = "<unknown>"
    return out


def source_hash(cls: type) -> str:
    """sha256 (16 hex digits) of the source of the module defining ``cls``.

    Part of every cache key that involves a plugin: editing a plugin's file
    invalidates what was computed with it.
    """
    import hashlib
    import inspect

    try:
        source = inspect.getsource(inspect.getmodule(cls))  # type: ignore[arg-type]
    except (OSError, TypeError):
        source = getattr(cls, "__qualname__", repr(cls))
    return hashlib.sha256(source.encode()).hexdigest()[:16]
