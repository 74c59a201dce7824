import math

import pytest

from rrbench.errors import ConfigError, UnknownPluginError
from rrbench.params import (
    ITERATIONS,
    TOLERANCE,
    Flag,
    Param,
    Text,
    TupleOf,
    canonical_name,
    coerce,
    format_value,
    parse_name,
    resolve_params,
)

DEFAULTS = {"ftol": 1e-6, "maxiter": 100, "warm": True, "mode": "fast", "joints": ("s1",)}
DECLARED = {
    "ftol": Param(1e-6, TOLERANCE),
    "maxiter": Param(100, ITERATIONS),
    "warm": Param(True, Flag()),
    "mode": Param("fast", Text()),
    "joints": Param(("s1",), TupleOf(Text())),
}


def test_config_error_message_and_attributes():
    err = ConfigError("levels[1]", "unknown level 'pos'", ["position", "velocity", "acceleration"])
    assert str(err) == (
        "config key 'levels[1]': unknown level 'pos'; accepted: position, velocity, acceleration"
    )
    assert err.key == "levels[1]"
    assert err.accepted == ["position", "velocity", "acceleration"]
    assert str(ConfigError("a", "bad")) == "config key 'a': bad"
    assert ConfigError("a", "bad").accepted is None


def test_unknown_plugin_error_message():
    err = UnknownPluginError("method", "foo", ["a", "b", "c"])
    assert str(err) == "unknown method 'foo'; registered methods: a, b, c"
    assert (err.kind, err.name, err.registered) == ("method", "foo", ["a", "b", "c"])


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("slsqp", ("slsqp", {})),
        ("  slsqp  ", ("slsqp", {})),
        ("slsqp[]", ("slsqp", {})),
        ("slsqp[ftol=1e-10,maxiter=50]", ("slsqp", {"ftol": "1e-10", "maxiter": "50"})),
        (" slsqp [ ftol = 1e-10 , maxiter=50 ] ", ("slsqp", {"ftol": "1e-10", "maxiter": "50"})),
        ("hold[joints=(s1,theta)]", ("hold", {"joints": "(s1,theta)"})),
        ("hold[joints=(s1, theta), k=2]", ("hold", {"joints": "(s1, theta)", "k": "2"})),
        ("pinv-damped[lam=0.1]", ("pinv-damped", {"lam": "0.1"})),
    ],
)
def test_parse_name(text, expected):
    assert parse_name(text) == expected


@pytest.mark.parametrize(
    ("text", "complaint"),
    [
        ("slsqp[ftol=1", "missing ']'"),
        ("slsqp]", "unbalanced ']'"),
        ("slsqp[ftol=1]]", "after ']'"),
        ("slsqp[ftol=1]x", "unexpected text 'x'"),
        ("slsqp[[ftol=1]]", "nested '['"),
        ("slsqp[ftol]", "missing '='"),
        ("slsqp[=1]", "empty parameter key"),
        ("slsqp[ftol=1,ftol=2]", "duplicate parameter 'ftol'"),
        ("slsqp[ftol=]", "missing value"),
        ("slsqp[ftol=1,]", "stray ','"),
        ("hold[joints=(s1,theta]", "unbalanced '('"),
        ("hold[joints=s1)]", "unbalanced ')'"),
        ("[ftol=1]", "missing plugin name"),
        ("sl sqp", "invalid plugin name"),
        ("slsqp[1x=2]", "invalid parameter key"),
    ],
)
def test_parse_name_rejects_malformed_text(text, complaint):
    with pytest.raises(ConfigError) as info:
        parse_name(text)
    assert info.value.key == text
    assert complaint in str(info.value)


@pytest.mark.parametrize(
    ("raw", "default", "expected"),
    [
        ("true", False, True),
        ("YES", False, True),
        ("1", False, True),
        ("False", True, False),
        ("no", True, False),
        ("0", True, False),
        ("50", 100, 50),
        (" -3 ", 100, -3),
        ("1e-10", 1e-6, 1e-10),
        ("2", 1e-6, 2.0),
        ("inf", 1.0, math.inf),
        ("-inf", 1.0, -math.inf),
        ("slow", "fast", "slow"),
        ("(s1,theta)", ("a",), ("s1", "theta")),
        ("( 1, 2 ,3 )", (0,), (1, 2, 3)),
        ("(0.5,2)", (1.0,), (0.5, 2.0)),
        ("(a,)", (), ("a",)),
        ("(a)", (), ("a",)),
        ("a", (), ("a",)),
        ("()", ("x",), ()),
        ("none", None, None),
        ("None", None, None),
        ("0.25", None, 0.25),
        ("auto", None, "auto"),
    ],
)
def test_coerce(raw, default, expected):
    value = coerce("k", raw, default)
    assert value == expected
    assert type(value) is type(expected)
    if isinstance(expected, tuple):
        assert [type(e) for e in value] == [type(e) for e in expected]


@pytest.mark.parametrize(
    ("raw", "default", "message"),
    [
        ("abc", 1.0, "expected a float, got 'abc'"),
        ("nan", 1.0, "NaN"),
        ("1.5", 3, "expected an int, got '1.5'"),
        ("maybe", True, "expected a bool"),
        ("(1,x)", (0,), "expected an int, got 'x'"),
        ("(1,,2)", (0,), "empty element"),
        ("((1,2),3)", (0,), "flat tuple"),
    ],
)
def test_coerce_rejects_bad_values(raw, default, message):
    with pytest.raises(ConfigError) as info:
        coerce("slsqp[k]", raw, default)
    assert info.value.key == "slsqp[k]"
    assert message in str(info.value)


def test_coerce_rejects_unsupported_default_type():
    with pytest.raises(TypeError):
        coerce("k", "1", [1])


@pytest.mark.parametrize(
    ("value", "text"),
    [
        (True, "true"),
        (False, "false"),
        (50, "50"),
        (100.0, "100.0"),
        (1e-10, "1e-10"),
        (0.1, "0.1"),
        (math.inf, "inf"),
        (("s1", "theta"), "(s1,theta)"),
        ((1.0, 2), "(1.0,2)"),
        ((), "()"),
        ("fast", "fast"),
        (None, "none"),
    ],
)
def test_format_value(value, text):
    assert format_value(value) == text


@pytest.mark.parametrize(
    ("value", "default"),
    [(True, False), (7, 1), (1e-10, 1.0), (100.0, 1.0), (("a", "b"), ("x",)), ((), ("x",))],
)
def test_format_value_round_trips_through_coerce(value, default):
    assert coerce("k", format_value(value), default) == value


def test_canonical_name_keeps_only_changed_params_in_declaration_order():
    assert canonical_name("slsqp", DEFAULTS, DECLARED) == "slsqp"
    assert canonical_name("slsqp", {}, DECLARED) == "slsqp"
    params = {**DEFAULTS, "maxiter": 50, "ftol": 1e-10}
    assert canonical_name("slsqp", params, DECLARED) == "slsqp[ftol=1e-10,maxiter=50]"
    params = {**DEFAULTS, "joints": ("s1", "theta"), "warm": False}
    assert canonical_name("slsqp", params, DECLARED) == "slsqp[warm=false,joints=(s1,theta)]"


def test_canonical_name_rejects_undeclared_params():
    with pytest.raises(ValueError):
        canonical_name("slsqp", {"bogus": 1}, DECLARED)


def test_resolve_params_coerces_and_fills_defaults():
    params = resolve_params("method", "slsqp", {"ftol": "1e-10", "joints": "(a,b)"}, DECLARED)
    assert params == {**DEFAULTS, "ftol": 1e-10, "joints": ("a", "b")}
    assert list(params) == list(DEFAULTS)


def test_default_valued_spec_is_canonically_the_bare_name():
    name, raw = parse_name("slsqp[ftol=1e-6, maxiter=100]")
    assert canonical_name(name, resolve_params("method", name, raw, DECLARED), DECLARED) == "slsqp"


def test_canonical_name_is_a_fixed_point():
    spec = "slsqp[ joints=( q1 ,q2 ), ftol=1E-10, warm=no ]"
    name, raw = parse_name(spec)
    canonical = canonical_name(name, resolve_params("method", name, raw, DECLARED), DECLARED)
    assert canonical == "slsqp[ftol=1e-10,warm=false,joints=(q1,q2)]"
    name, raw = parse_name(canonical)
    assert canonical_name(name, resolve_params("method", name, raw, DECLARED), DECLARED) == (
        canonical
    )


def test_resolve_params_rejects_unknown_key_listing_accepted():
    with pytest.raises(ConfigError) as info:
        resolve_params("method", "slsqp", {"tol": "1"}, DECLARED)
    assert info.value.key == "slsqp[tol]"
    assert info.value.accepted == list(DEFAULTS)
    assert "unknown parameter 'tol'" in str(info.value)
    assert "accepted: ftol, maxiter, warm, mode, joints" in str(info.value)


def test_resolve_params_reports_bad_value_with_parametrized_key():
    with pytest.raises(ConfigError) as info:
        resolve_params("method", "slsqp", {"ftol": "abc"}, DECLARED)
    assert str(info.value) == "config key 'slsqp[ftol]': expected a float, got 'abc'"


# -- declared domains, checked by the framework -------------------------------------------


def _builtin_plugins():
    from rrbench.manipulator import MANIPULATORS
    from rrbench.method import METHODS
    from rrbench.objectives import OBJECTIVES
    from rrbench.trajectory import TRAJECTORIES

    for registry in (METHODS, MANIPULATORS, OBJECTIVES, TRAJECTORIES):
        for cls in registry:
            if cls.__module__.split(".")[0] == "rrbench":
                yield registry, cls


def test_every_builtin_parameter_is_declared_with_a_domain_that_holds_its_default():
    from rrbench.registry import check_declarations

    plugins = list(_builtin_plugins())
    assert len(plugins) > 30
    for _, cls in plugins:
        check_declarations(cls)  # raises, naming the plugin and key, if one is not
        for key, declared in cls.parameters.items():
            assert isinstance(declared, Param), (cls.name, key)
            assert declared.domain.contains(declared.default), (cls.name, key)


def test_values_outside_a_declared_domain_are_refused_naming_plugin_key_and_domain():
    """The kit's way (scikit-learn): generate invalid values from each declaration."""
    from rrbench.params import format_value

    tried = 0
    for registry, cls in _builtin_plugins():
        for key, declared in cls.parameters.items():
            for bad in declared.domain.invalid():
                with pytest.raises(ConfigError) as err:
                    registry.create(f"{cls.name}[{key}={format_value(bad)}]")
                assert err.value.key == f"{cls.name}[{key}]"
                assert f"{cls.name}'s parameter {key} must be" in str(err.value)
                tried += 1
    assert tried > 100


@pytest.mark.parametrize(
    "spec, key",
    [
        ("slsqp[ftol=inf]", "ftol"),
        ("slsqp[ftol=-1]", "ftol"),
        ("slsqp[maxiter=0]", "maxiter"),
        ("slsqp-multistart[starts=-1]", "starts"),
        ("reference-global[grid=0]", "grid"),
        ("pseudoinverse[feedback_gain=inf]", "feedback_gain"),
        ("pseudoinverse[feedback_gain=-10]", "feedback_gain"),
    ],
)
def test_the_issues_bad_method_parameters_are_refused(spec, key):
    from rrbench.method import METHODS

    with pytest.raises(ConfigError, match=rf"parameter {key} must be"):
        METHODS.create(spec)


@pytest.mark.parametrize(
    "kind, spec, key",
    [
        ("objective", "joint-limit[p=-inf]", "p"),
        ("manipulator", "thesis-planar-4dof[L1=inf]", "L1"),
        ("manipulator", "thesis-planar-4dof[L1=-2]", "L1"),
        ("manipulator", "thesis-planar-4dof[s2_min=9.0]", "s2_max"),  # inverted stroke limits
        ("trajectory", "circle[radius=1e300]", "radius"),
        ("trajectory", "line[steps=100000000000]", "steps"),
    ],
)
def test_the_issues_bad_model_and_task_parameters_are_refused(kind, spec, key):
    from rrbench.manipulator import MANIPULATORS
    from rrbench.objectives import OBJECTIVES
    from rrbench.trajectory import TRAJECTORIES

    registry = {"objective": OBJECTIVES, "manipulator": MANIPULATORS, "trajectory": TRAJECTORIES}
    with pytest.raises(ConfigError) as err:
        registry[kind].create(spec)
    assert err.value.key.endswith(f"[{key}]")


def test_tuple_elements_take_the_declared_type_even_with_an_empty_default():
    from rrbench.params import Interval, TupleOf, coerce

    domain = TupleOf(Interval(float, -10.0, 10.0), multiple_of=3)
    assert coerce("k", "(1,2,0.5)", (), domain) == (1.0, 2.0, 0.5)
    assert coerce("k", "(a,b)", ()) == ("a", "b")  # no domain: strings, as before
    with pytest.raises(ConfigError):
        coerce("k", "(x,2,3)", (), domain)
    assert not domain.contains((1.0, 2.0))


def test_a_plugin_whose_default_is_outside_its_domain_is_refused_at_registration():
    from rrbench.params import Interval
    from rrbench.registry import Plugin, Registry

    class Bad(Plugin):
        name = "bad"
        parameters = {"x": Param(-1.0, Interval(float, 0.0, 1.0))}

    with pytest.raises(ValueError, match="outside its domain"):
        Registry("thing").register(Bad)


def test_a_plugin_declared_the_old_way_is_refused_in_one_line_saying_what_to_change():
    """Bare defaults (and a separate ``domains`` dict) were the declaration before
    domains were required: the registry, and creating one unregistered, refuse it."""
    from rrbench.params import Interval
    from rrbench.registry import Plugin, Registry

    class Bare(Plugin):
        name = "bare"
        parameters = {"ftol": 1e-9}

    class TwoDicts(Plugin):
        name = "two-dicts"
        parameters = {"ftol": 1e-9}
        domains = {"ftol": Interval(float, 0.0, 1.0)}

    with pytest.raises(ValueError) as err:
        Registry("thing").register(Bare)
    assert str(err.value) == (
        'bare: parameter ftol=1e-09 has no domain: declare it as "ftol": Param(1e-09, '
        "<domain>) (rrbench.params: Interval, Options, Flag, Text, TupleOf)"
    )
    with pytest.raises(ValueError, match="two-dicts: the `domains` dict is no longer read"):
        Registry("thing").register(TwoDicts)
    for cls in (Bare, TwoDicts):
        with pytest.raises(ValueError, match="Param\\(default, domain\\)|Param\\(1e-09"):
            cls()
        assert "\n" not in str(pytest.raises(ValueError, cls).value)


def test_values_come_back_as_the_declared_type():
    """An int given to a float parameter is a float, a numpy integer an int: plugins do
    not cast."""
    import numpy as np

    from rrbench.method import METHODS

    slsqp = METHODS.get("slsqp")(maxiter=np.int64(50))
    assert type(slsqp.params["maxiter"]) is int and slsqp.identity == "slsqp[maxiter=50]"
    dls = METHODS.get("damped-least-squares")(lam=1)
    assert type(dls.params["lam"]) is float and dls.identity == "damped-least-squares[lam=1.0]"
    control = METHODS.get("configuration-control")(obstacles=(1, 2, 3))
    assert control.params["obstacles"] == (1.0, 2.0, 3.0)
    assert all(type(v) is float for v in control.params["obstacles"])


def test_the_issues_undeclared_branch_tracking_values_are_refused():
    """branch-tracking[ftol=-1.0,penalty=-5.0,merge_tol=-1.0] was accepted."""
    from rrbench.method import METHODS

    for key in ("ftol", "penalty", "merge_tol"):
        with pytest.raises(ConfigError, match=rf"branch-tracking's parameter {key} must be"):
            METHODS.create(f"branch-tracking[{key}=-1.0]")
    with pytest.raises(ConfigError, match="must be one of newton, slsqp, got bfgs"):
        METHODS.create("branch-tracking[solver=bfgs]")
