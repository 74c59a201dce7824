import importlib
import sys
import textwrap
import uuid
import warnings
from importlib.metadata import EntryPoint

import pytest

from rrbench import registry as registry_module
from rrbench.errors import ConfigError, UnknownPluginError
from rrbench.params import Param, Text
from rrbench.registry import Plugin, Registry

GROUP = "rrbench.test-widgets"


def write(path, text):
    path.write_text(textwrap.dedent(text))


@pytest.fixture
def plugins(tmp_path, monkeypatch):
    """A fresh plugin package on sys.path: two plugin modules, a broken one, a private one, and
    an out-of-package module for entry points. Yields the package name."""
    pkg = f"widgets_{uuid.uuid4().hex[:8]}"
    root = tmp_path / pkg
    root.mkdir()
    write(
        root / "__init__.py",
        f"""
        from rrbench.registry import Registry
        WIDGETS = Registry("widget", package=__name__, entry_point_group="{GROUP}")
        """,
    )
    write(
        root / "xmod.py",
        f"""
        from rrbench.params import Interval, Param, Text
        from rrbench.registry import Plugin
        from {pkg} import WIDGETS

        @WIDGETS.register
        class X(Plugin):
            name = "x"
            description = "the x widget"
            parameters = {{
                "a": Param(1, Interval(int, 0, 100)),
                "b": Param(0.5, Interval(float, 0.0, 10.0)),
                "tag": Param("plain", Text()),
            }}
        """,
    )
    write(
        root / "ymod.py",
        f"""
        from rrbench.registry import Plugin
        from {pkg} import WIDGETS

        @WIDGETS.register
        class Y(Plugin):
            name = "y"
        """,
    )
    write(root / "broken.py", "raise RuntimeError('boom')\n")
    write(root / "_private.py", "raise AssertionError('private modules must not be imported')\n")
    write(
        tmp_path / f"{pkg}_ext.py",
        f"""
        from rrbench.params import Flag, Param
        from rrbench.registry import Plugin
        from {pkg} import WIDGETS

        class Z(Plugin):  # not decorated: the entry point registers it
            name = "z"
            parameters = {{"on": Param(False, Flag())}}

        @WIDGETS.register
        class W(Plugin):  # decorated: pointing the entry point at the module registers it
            name = "w"
        """,
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    yield pkg
    for module in [m for m in sys.modules if m.startswith(pkg)]:
        del sys.modules[module]


def widgets(pkg):
    return importlib.import_module(pkg).WIDGETS


def discover_quietly(reg):
    with pytest.warns(RuntimeWarning, match="boom"):
        return reg.names()


def test_package_discovery_is_lazy_and_records_broken_modules(plugins):
    reg = widgets(plugins)
    assert f"{plugins}.xmod" not in sys.modules
    with pytest.warns(RuntimeWarning, match=r"broken.*RuntimeError: boom"):
        assert reg.names() == ["x", "y"]
    assert reg.broken == {f"{plugins}.broken": "RuntimeError: boom"}
    assert f"{plugins}._private" not in sys.modules
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # discovery runs once: no second warning
        assert reg.names() == ["x", "y"]
        assert len(reg) == 2
    assert reg.get("x").__module__ == f"{plugins}.xmod"
    assert [cls.name for cls in reg] == ["x", "y"]
    assert "x" in reg and reg.get("y") in reg and "nope" not in reg


def test_create_resolves_parameters_and_canonical_identity(plugins):
    reg = widgets(plugins)
    discover_quietly(reg)
    widget = reg.create("x[a=2]")
    assert type(widget) is reg.get("x")
    assert widget.params == {"a": 2, "b": 0.5, "tag": "plain"}
    assert widget.identity == "x[a=2]"
    assert reg.create("x[ b = 5e-1 , a=1 ]").identity == "x"
    assert reg.create("x[tag=fancy, b=2, a=3]").identity == "x[a=3,b=2.0,tag=fancy]"
    assert repr(reg.create("y")) == "<Y y>"


def test_class_of_reads_the_name_of_an_identity_with_the_one_parser(plugins):
    reg = widgets(plugins)
    discover_quietly(reg)
    x = reg.get("x")
    assert reg.class_of("x") is x
    assert reg.class_of(reg.create("x[a=3,tag=fancy]").identity) is x
    assert reg.class_of(" x [ a = (1, 2) ]") is x  # parse_name's whitespace and tuple rules
    assert reg.class_of("x[c=3]") is x  # parameters are not resolved: no key is checked
    with pytest.raises(UnknownPluginError, match="unknown widget 'nope'"):
        reg.class_of("nope[a=1]")
    with pytest.raises(ConfigError, match="missing ']'"):
        reg.class_of("x[a=1")


def test_unknown_name_lists_registered_names(plugins):
    reg = widgets(plugins)
    discover_quietly(reg)
    with pytest.raises(UnknownPluginError) as info:
        reg.create("nope[a=1]")
    assert str(info.value) == "unknown widget 'nope'; registered widgets: x, y"
    assert info.value.registered == ["x", "y"]


def test_unknown_parameter_lists_accepted_keys(plugins):
    reg = widgets(plugins)
    discover_quietly(reg)
    with pytest.raises(ConfigError) as info:
        reg.create("x[c=3]")
    assert info.value.key == "x[c]"
    assert info.value.accepted == ["a", "b", "tag"]
    assert "accepted: a, b, tag" in str(info.value)
    with pytest.raises(ConfigError) as info:
        reg.get("x")(c=3)  # direct construction checks keys too
    assert info.value.accepted == ["a", "b", "tag"]
    with pytest.raises(ConfigError, match="expected an int, got 'two'"):
        reg.create("x[a=two]")


def test_entry_points_register_classes_and_import_modules(plugins, monkeypatch):
    ext = f"{plugins}_ext"
    points = [
        EntryPoint("z", f"{ext}:Z", GROUP),
        EntryPoint("w", ext, GROUP),
        EntryPoint("gone", "no_such_module_rrbench:Thing", GROUP),
        EntryPoint("odd", f"{ext}:WIDGETS", GROUP),
    ]

    def fake_entry_points(*, group):
        return [ep for ep in points if ep.group == group]

    monkeypatch.setattr(registry_module, "entry_points", fake_entry_points)
    reg = widgets(plugins)
    with pytest.warns(RuntimeWarning) as record:
        assert reg.names() == ["w", "x", "y", "z"]
    assert set(reg.broken) == {f"{plugins}.broken", "gone", "odd"}
    assert reg.broken["gone"].startswith("ModuleNotFoundError: ")
    assert reg.broken["odd"].startswith("TypeError: ")
    assert len(record) == 3
    assert reg.create("z[on=yes]").identity == "z[on=true]"


def test_duplicate_names_and_reloads(plugins):
    reg = widgets(plugins)
    discover_quietly(reg)
    old_x = reg.get("x")

    class Impostor(Plugin):
        name = "x"

    with pytest.raises(ValueError, match="already taken"):
        reg.register(Impostor)
    assert reg.register(old_x) is old_x
    module = importlib.reload(sys.modules[f"{plugins}.xmod"])
    assert module.X is not old_x
    assert reg.get("x") is module.X


def test_register_rejects_invalid_plugins():
    reg: Registry[Plugin] = Registry("widget")

    class NoName(Plugin):
        pass

    class BadName(Plugin):
        name = "a[b=1]"

    class BadDefault(Plugin):
        name = "bad"
        parameters = {"values": Param([1, 2], Text())}

    for cls in (NoName, BadName, BadDefault):
        with pytest.raises(ValueError):
            reg.register(cls)
    with pytest.raises(TypeError):
        reg.register(dict)
    assert reg.names() == []


def test_a_name_clash_is_refused_the_same_way_on_both_routes(plugins, monkeypatch, tmp_path):
    from rrbench.registry import PluginClashError

    write(
        tmp_path / f"{plugins}_clash.py",
        """
        from rrbench.registry import Plugin

        class OtherX(Plugin):
            name = "x"
        """,
    )
    clash = importlib.import_module(f"{plugins}_clash")
    # the entry-point route: loaded after the package, it meets the package's x
    monkeypatch.setattr(
        registry_module,
        "entry_points",
        lambda *, group: [EntryPoint("x", f"{plugins}_clash:OtherX", group)],
    )
    reg = widgets(plugins)
    for _ in range(2):  # refused now and on every later use, not skipped
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # the broken module's warning
            with pytest.raises(PluginClashError) as err:
                reg.names()
        text = str(err.value)
        assert f"{plugins}.xmod.X" in text and f"{plugins}_clash.OtherX" in text
        assert "xmod.py" in text and "_clash.py" in text
    # the module route (RRBENCH_PLUGIN_MODULES, a script): registered before discovery, it
    # still meets the package's x first, whichever is imported first
    monkeypatch.setattr(registry_module, "entry_points", lambda *, group: [])
    for module in [m for m in sys.modules if m.startswith(f"{plugins}.") or m == plugins]:
        del sys.modules[module]
    fresh = widgets(plugins)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        with pytest.raises(PluginClashError) as err:
            fresh.register(clash.OtherX)
    assert f"{plugins}.xmod.X" in str(err.value) and "OtherX" in str(err.value)
    assert fresh.get("x").__module__ == f"{plugins}.xmod"  # the package's x stays
