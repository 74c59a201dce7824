"""Config parsing: grids expand, bad values name their key and the accepted values."""

from __future__ import annotations

from pathlib import Path

import pytest

from rrbench.errors import ConfigError, RRBenchError, UnknownPluginError
from rrbench.method import METHODS
from rrbench.run.config import load_config, parse_config

DATA = Path(__file__).parents[1] / "data"


def _grid(**over):
    grid = {
        "manipulators": ["thesis-planar-4dof"],
        "trajectories": ["thesis-trajectory-1"],
        "levels": ["position"],
        "objectives": ["potential"],
        "methods": ["slsqp"],
    }
    grid.update(over)
    return {"grid": [grid]}


def test_default_config_has_every_registered_method_at_a_supported_level():
    config = load_config()
    assert config.name == "default"
    used = {METHODS.class_of(s.method).name for s in config.scenarios}
    # methods that need an optional extra (``requirements``: the robots' peers) run in
    # their own configs (bench/configs/ik.toml), so that the quick start stays light
    light = {n for n in METHODS.names() if not getattr(METHODS.get(n), "requirements", ())}
    assert used == light
    for s in config.scenarios:
        assert s.level in METHODS.class_of(s.method).levels


def test_thesis_resolutions_are_in_the_default_benchmark():
    pairs = {(s.level, s.objective) for s in load_config().scenarios if s.method == "slsqp"}
    assert {("position", "potential"), ("velocity", "kinetic"), ("acceleration", "power")} <= pairs


def test_grid_expansion_keeps_compatible_combinations():
    config = load_config(DATA / "small.toml")
    # 2 methods x (position/potential + velocity/kinetic); the 4 mismatched pairs are skipped
    assert len(config.scenarios) == 4
    assert config.skipped == 4
    assert {s.method for s in config.scenarios} == {"slsqp", "slsqp[ftol=1e-12]"}


def test_names_are_canonicalised_and_duplicates_dropped():
    config = parse_config(_grid(methods=["slsqp", "slsqp[ftol=1e-9]", "slsqp[ ftol = 1e-10 ]"]))
    assert [s.method for s in config.scenarios] == ["slsqp", "slsqp[ftol=1e-10]"]


@pytest.mark.parametrize(
    "data, key, accepted",
    [
        ({"grid": [], "extra": 1}, "extra", ("run", "grid")),
        (
            {"run": {"nme": "x"}, **_grid()},
            "run.nme",
            ("name", "seeds", "timeout", "description", "figures"),
        ),
        (_grid(levels=["pos"]), "grid[0].levels[0]", ("position", "velocity", "acceleration")),
        (_grid(methods=["slsqp[ftoll=1]"]), "grid[0].methods[0] (slsqp[ftoll])", None),
        (_grid(methods=["slsqp[ftol=abc]"]), "grid[0].methods[0] (slsqp[ftol])", None),
        (_grid(levels=["velocity"]), "grid[0]", None),
        ({"run": {"seeds": [-1]}, **_grid()}, "run.seeds", None),
        ({"run": {"timeout": 0}, **_grid()}, "run.timeout", None),
        ({"run": {}}, "grid", None),
    ],
)
def test_bad_values_name_their_key(data, key, accepted):
    with pytest.raises(ConfigError) as info:
        parse_config(data)
    assert info.value.key == key
    if accepted is not None:
        assert tuple(info.value.accepted) == accepted


def test_unknown_parameter_lists_the_accepted_ones():
    with pytest.raises(ConfigError) as info:
        parse_config(_grid(methods=["slsqp[ftoll=1]"]))
    assert "ftol" in info.value.accepted and "maxiter" in info.value.accepted


def test_unknown_plugin_lists_registered_names():
    with pytest.raises(UnknownPluginError) as info:
        parse_config(_grid(manipulators=["thesis-planar-5dof"]))
    assert "thesis-planar-4dof" in info.value.registered
    assert "thesis-planar-5dof" in str(info.value)


def test_unreadable_files_are_user_errors(tmp_path):
    with pytest.raises(RRBenchError, match="config file not found"):
        load_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[[grid]\n")
    with pytest.raises(RRBenchError, match="invalid TOML"):
        load_config(bad)


def test_figure_sets_are_validated():
    config = parse_config({"run": {"figures": ["thesis"]}, **_grid()})
    assert config.figures == ["thesis"]
    with pytest.raises(ConfigError) as info:
        parse_config({"run": {"figures": ["thesys"]}, **_grid()})
    assert info.value.key == "run.figures[0]"
    assert tuple(info.value.accepted) == ("thesis",)
    assert load_config(Path(__file__).parents[2] / "bench/configs/thesis.toml").figures == [
        "thesis"
    ]
