"""The plugin kit: the conformance checks that define a valid method or manipulator plugin.

The kit is a list of small named checks. :func:`iter_method_checks` and
:func:`iter_manipulator_checks` yield them as :class:`Check` objects, each run by
calling it; :func:`parametrize_with_checks` gives each its own pytest id, so that one
failure hides none of the others::

    from rrbench.testing import parametrize_with_checks

    @parametrize_with_checks(MyModel, amplitude=0.3, rtol=1e-7)
    def test_kit(check):
        check()

:func:`check_method` and :func:`check_manipulator` run every check in a loop, for a
plugin's own tests or a quick look, and raise one ``AssertionError`` that lists all the
failures::

    from rrbench.testing import check_method
    check_method(MyMethod)

Each failure reads ``<plugin>: <check>: <detail>``, e.g. ``method 'mine': no mutation:
velocity step 0 changed problem.q in place``. A check that cannot run says why by
raising :class:`CheckSkipped` (a :class:`unittest.SkipTest`, so pytest reports it as a
skip with its reason): a value of a parameter that the plugin refuses (nothing to name),
a distribution of an optional extra that is not installed. :func:`check_method` and
:func:`check_manipulator` return the skipped checks with their reasons.

The method checks are listed in :mod:`rrbench.testing.methods`, the manipulator checks in
:mod:`rrbench.testing.manipulators`. The package's modules, each one idea:

- :mod:`rrbench.testing.checks`: the :class:`Check` object, :class:`CheckSkipped`, the loop
  :func:`run_checks` and :func:`check_params`;
- :mod:`rrbench.testing.declarations`: the declaration and identity checks every plugin
  shares;
- :mod:`rrbench.testing.methods`: the method checks (:func:`iter_method_checks`,
  :func:`check_method`);
- :mod:`rrbench.testing.manipulators`: the manipulator checks
  (:func:`iter_manipulator_checks`, :class:`ManipulatorOptions`, :func:`check_manipulator`);
- :mod:`rrbench.testing.differences`: the finite-difference and manifold helpers
  (:func:`central_difference`, :func:`manifold_difference`, :func:`manifold_motion`,
  :func:`energy_rate`, :func:`follow_path`);
- :mod:`rrbench.testing.parametrize`: :func:`parametrize_with_checks`.

This package re-exports the public names: they are the plugin API.
"""

from rrbench.testing.checks import Check, CheckSkipped, check_params, run_checks
from rrbench.testing.differences import (
    central_difference,
    energy_rate,
    follow_path,
    manifold_difference,
    manifold_motion,
)
from rrbench.testing.manipulators import (
    BUILTIN_TOLERANCES,
    DEFAULT_TOLERANCES,
    ManipulatorOptions,
    check_manipulator,
    iter_manipulator_checks,
)
from rrbench.testing.methods import KIT_OBJECTIVES, KIT_TRAJECTORY, check_method, iter_method_checks
from rrbench.testing.parametrize import parametrize_with_checks

__all__ = [
    "BUILTIN_TOLERANCES",
    "DEFAULT_TOLERANCES",
    "KIT_OBJECTIVES",
    "KIT_TRAJECTORY",
    "Check",
    "CheckSkipped",
    "ManipulatorOptions",
    "central_difference",
    "check_manipulator",
    "check_method",
    "check_params",
    "energy_rate",
    "follow_path",
    "iter_manipulator_checks",
    "iter_method_checks",
    "manifold_difference",
    "manifold_motion",
    "parametrize_with_checks",
    "run_checks",
]
