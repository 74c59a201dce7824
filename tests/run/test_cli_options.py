"""Small things a new user met on the command line: negative targets, defaults in
--help, options called options, combinations of options that cannot mean anything, and
--filter matching the canonical names that labels use."""

from __future__ import annotations

import pytest

from rrbench.cli import main
from rrbench.commands.run import _matches, canonical_filter
from rrbench.errors import ConfigError, EnvironmentVariableError, OptionError


def test_a_negative_target_needs_no_equals_sign(capsys):
    status = main(
        ["solve", "--method", "pseudoinverse", "--level", "velocity"] + ["--target", "-0.1,0.2"]
    )
    out = capsys.readouterr().out
    assert status == 0
    first, said = out.splitlines()[:2]
    assert first == "ok"  # the verdict, and no "ok: " with an empty reason
    assert said == "the method says: converged"  # no "()" for an empty message


def test_solve_help_shows_the_defaults(capsys):
    with pytest.raises(SystemExit):
        main(["solve", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for default in ("(default: thesis-planar-4dof)", "(default: slsqp)", "(default: position)"):
        assert default in text
    assert "(default: 0.025)" in text


@pytest.mark.parametrize(
    "argv, option",
    [
        (["run", "--executor", "serial", "--workers", "4"], "--workers"),
        (["run", "--executor", "inline", "--workers", "2"], "--workers"),
        (["report", ".", "--format", "svg"], "--format"),
    ],
)
def test_options_that_mean_nothing_together_are_refused(argv, option, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"option '{option}'" in err and "config key" not in err


def test_option_errors_say_option_and_config_errors_say_config_key():
    """The class says what the key is, never its spelling."""
    assert str(OptionError("--timeout", "bad")) == "option '--timeout': bad"
    assert str(ConfigError("levels[1]", "bad")) == "config key 'levels[1]': bad"
    assert str(ConfigError("-x", "bad")) == "config key '-x': bad"
    assert str(ConfigError("RUN_DIR", "bad")) == "config key 'RUN_DIR': bad"
    variable = EnvironmentVariableError("RRBENCH_PLUGIN_MODULES", "bad")
    assert str(variable) == "environment variable 'RRBENCH_PLUGIN_MODULES': bad"


def test_filter_matches_canonical_names():
    rest = " | thesis-planar-4dof | thesis-trajectory-1 | velocity/kinetic | seed 0"
    label = "pseudoinverse[k=2.0]" + rest
    assert canonical_filter("pseudoinverse[k=2]") == "pseudoinverse[k=2.0]"
    assert _matches(label, "pseudoinverse[k=2]", canonical_filter("pseudoinverse[k=2]"))
    assert _matches(label, "velocity/kin", None)  # plain text: a substring, as before
    assert not _matches(label, "pseudoinverse[k=3]", canonical_filter("pseudoinverse[k=3]"))
    # defaults drop out of canonical names: the default configuration is its bare name
    plain = "pseudoinverse" + rest
    assert canonical_filter("pseudoinverse[k=1.0]") == "pseudoinverse"
    assert _matches(plain, "pseudoinverse[k=1.0]", "pseudoinverse")
    assert canonical_filter("no-such-plugin[a=1]") is None
