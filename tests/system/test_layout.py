"""The package's layout: its import graph has no cycle, and the light modules stay light.

The graph is read from the source with :mod:`ast` (nothing is imported): an edge for every
``import`` and ``from ... import`` of a module of the package, at module level or inside a
function, with ``from rrbench.x import y`` pointing at the submodule ``rrbench.x.y`` where one
exists. Imports under ``if TYPE_CHECKING:`` never run and are not edges.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def module_files(package_dir: Path, package: str | None = None) -> dict[str, Path]:
    """Every module of the package in ``package_dir`` (imported as ``package``, by default
    the folder's name), by dotted name."""
    modules = {}
    for path in sorted(package_dir.rglob("*.py")):
        parts = [package or package_dir.name, *path.relative_to(package_dir).with_suffix("").parts]
        if parts[-1] == "__init__":
            parts.pop()
        modules[".".join(parts)] = path
    return modules


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imports(tree: ast.AST) -> list[ast.Import | ast.ImportFrom]:
    """Every import statement of ``tree`` at any depth, but those under ``if TYPE_CHECKING:``."""
    found: list[ast.Import | ast.ImportFrom] = []
    todo = [tree]
    while todo:
        node = todo.pop()
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            found.append(node)
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            todo.extend(node.orelse)
            continue
        todo.extend(ast.iter_child_nodes(node))
    return found


def import_graph(package_dir: Path, package: str | None = None) -> dict[str, set[str]]:
    """Module name -> the modules of the same package it imports (module or function level)."""
    modules = module_files(package_dir, package)
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for name, path in modules.items():
        is_package = path.name == "__init__.py"
        for node in _imports(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            else:
                if node.level:  # relative: from the module's own package, up level - 1
                    package = name.split(".") if is_package else name.split(".")[:-1]
                    package = package[: len(package) - (node.level - 1)]
                    source = ".".join(package + ([node.module] if node.module else []))
                else:
                    source = node.module or ""
                targets = []
                for alias in node.names:
                    sub = f"{source}.{alias.name}"
                    targets.append(sub if sub in modules else source)
            graph[name].update(t for t in targets if t in modules and t != name)
    return graph


def _components(graph: dict[str, set[str]]) -> list[set[str]]:
    """The strongly connected components of ``graph`` (Tarjan), each a set of nodes."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    components: list[set[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component: set[str] = set()
            while node not in component:
                component.add(stack.pop())
            components.append(component)

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return components


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One shortest cycle ``[a, b, ..., a]`` through each group of mutually importing modules
    (a strongly connected component of ``graph`` with more than one module), sorted."""
    cycles = []
    for component in _components(graph):
        if len(component) < 2:
            continue
        start = min(component)
        parents: dict[str, str] = {start: start}
        frontier = [start]
        while frontier:
            node = frontier.pop(0)
            if start in graph[node]:
                path = [node]
                while path[-1] != start:
                    path.append(parents[path[-1]])
                cycles.append(path[::-1] + [start])
                break
            for nxt in sorted(graph[node] & component):
                if nxt not in parents:
                    parents[nxt] = node
                    frontier.append(nxt)
    return sorted(cycles)


#: Groups of mutually importing modules being taken apart this session, each with whose
#: work removes it. The test fails as soon as one is gone, so the list only ever shrinks.
PENDING_CYCLES = {}


def test_the_bench_package_has_no_import_cycle():
    graph = import_graph(ROOT / "bench", "rrbench")
    assert "rrbench.run.scenario" in graph["rrbench.run.runner"]  # the graph sees the pipeline
    groups = {frozenset(c) for c in _components(graph) if len(c) > 1}
    group_of = {module: group for group in groups for module in group}
    cycles = [c for c in find_cycles(graph) if group_of[c[0]] not in PENDING_CYCLES]
    assert not cycles, (
        "import cycles:\n"
        + "\n".join(" -> ".join(c) for c in cycles)
        + "\nmodules that import each other: "
        + "; ".join(", ".join(sorted(g)) for g in groups if g not in PENDING_CYCLES)
    )
    gone = [", ".join(sorted(g)) for g in PENDING_CYCLES if g not in groups]
    assert not gone, f"no longer a cycle, delete it from PENDING_CYCLES: {gone}"


def test_the_executors_never_import_the_runner():
    graph = import_graph(ROOT / "bench", "rrbench")
    reached, todo = set(), ["rrbench.run.executors"]
    while todo:
        for nxt in graph[todo.pop()] - reached:
            reached.add(nxt)
            todo.append(nxt)
    assert {"rrbench.run.local", "rrbench.run.worker", "rrbench.run.scenario"} <= reached
    assert "rrbench.run.runner" not in reached


def _toy(root: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root / "toy"


def test_a_cycle_through_a_function_level_import_is_found(tmp_path):
    package = _toy(
        tmp_path,
        {
            "toy/__init__.py": "",
            "toy/a.py": "from toy import b\n",  # b is a submodule: the edge goes to toy.b
            "toy/b.py": "def late():\n    from toy.sub.c import thing\n    return thing\n",
            "toy/sub/__init__.py": "",
            "toy/sub/c.py": "from ..a import name\nthing = 1\n",  # relative, two levels up
            "toy/d.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import toy.a\n",
        },
    )
    graph = import_graph(package)
    assert graph["toy.a"] == {"toy.b"}
    assert graph["toy.sub.c"] == {"toy.a"}
    assert graph["toy.d"] == set()  # a TYPE_CHECKING import never runs
    assert find_cycles(graph) == [["toy.a", "toy.b", "toy.sub.c", "toy.a"]]


def test_an_acyclic_toy_package_passes(tmp_path):
    package = _toy(
        tmp_path,
        {
            "toy/__init__.py": "",
            "toy/a.py": "import toy.b\nfrom toy import c\n",
            "toy/b.py": "def f():\n    from toy.c import x\n",
            "toy/c.py": "x = 1\n",
        },
    )
    graph = import_graph(package)
    assert graph == {"toy": set(), "toy.a": {"toy.b", "toy.c"}, "toy.b": {"toy.c"}, "toy.c": set()}
    assert find_cycles(graph) == []


@pytest.mark.parametrize(
    "module", ["rrbench.core", "rrbench.run.config", "rrbench.run.executors", "rrbench.cli"]
)
def test_parsing_a_config_and_choosing_an_executor_do_not_import_numpy(module):
    # rrbench.cli sets one BLAS thread before numpy loads; configs parse without the model layer
    code = f"import {module}, sys; assert 'numpy' not in sys.modules, 'numpy was imported'"
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr


def _top_level_entries(files: list[str]) -> set[str]:
    """The entries a distribution's file list puts beside the other packages of
    site-packages: first path components, without the metadata folder and the scripts
    (``../../bin/rrbench``)."""
    tops = set()
    for name in files:
        first = name.replace("\\", "/").split("/")[0]
        if first != ".." and not first.endswith((".dist-info", ".egg-info")):
            tops.add(first)
    return tops


def test_a_plain_install_adds_only_rrbench_to_the_import_path():
    import sysconfig
    from importlib import metadata

    # the installed one, not the build's rrbench.egg-info a source checkout may hold
    purelib = sysconfig.get_paths()["purelib"]
    found = list(metadata.Distribution.discover(name="rrbench", path=[purelib]))
    if not found:
        pytest.skip(f"rrbench is not installed in {purelib} (run from a source tree)")
    dist = found[0]
    direct = dist.read_text("direct_url.json") or ""
    if '"editable": true' in direct.replace(" ", "").replace('":true', '": true'):
        pytest.skip("an editable install: its file list is a finder, not the packages")
    tops = _top_level_entries([str(f) for f in dist.files or ()])
    assert tops == {"rrbench"}, f"the install puts {sorted(tops)} on the import path"
    installed = {str(f).replace("\\", "/") for f in dist.files or ()}
    assert "rrbench/methods/slsqp.py" in installed
    assert "rrbench/manipulators/thesis_planar_4dof.py" in installed
    assert not any(f.startswith(("benchmarks/", "tests/")) for f in installed)


def test_the_top_level_check_sees_a_stray_package():
    files = ["rrbench/__init__.py", "rrbench-0.1.0.dist-info/RECORD", "../../bin/rrbench"]
    assert _top_level_entries(files) == {"rrbench"}
    assert _top_level_entries([*files, "benchmarks/conftest.py"]) == {"rrbench", "benchmarks"}


def test_every_package_folder_is_installed():
    """pyproject.toml lists the packages under the import root one by one (package-dir
    maps folders onto names, which ``packages.find`` cannot): a new folder must be added."""
    import tomllib

    listed = set(
        tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    )
    folders = {
        "bench": "rrbench",
        "methods": "rrbench.methods",
        "manipulators": "rrbench.manipulators",
    }
    found = set()
    for folder, name in folders.items():
        for init in (ROOT / folder).rglob("__init__.py"):
            parts = init.parent.relative_to(ROOT / folder).parts
            found.add(".".join([name, *parts]))
    assert listed == found


#: Modules tested under another name: module -> (the test file that tests it, a name the
#: module defines or a check it covers, which that file must contain). Every other module
#: ``x.py`` has a ``test_x.py`` (or ``test_<package>_x.py``) in a room of tests/.
TESTED_ELSEWHERE = {
    "rrbench.commands.listing": ("tests/run/test_cli.py", "list"),
    "rrbench.commands.run": ("tests/run/test_cli_options.py", "canonical_filter"),
    "rrbench.commands.show": ("tests/run/test_cli.py", "show"),
    "rrbench.commands.solve": ("tests/run/test_cli_options.py", "solve"),
    "rrbench.report.terminal": ("tests/run/test_terminal_summary.py", "terminal_summary"),
    "rrbench.errors": ("tests/run/test_config.py", "ConfigError"),
    "rrbench.manipulator": ("tests/core/test_model.py", "Manipulator"),
    "rrbench.velocity_tools": ("tests/methods/test_velocity_methods.py", "pseudo_inverse"),
    "rrbench.shipped": ("tests/core/test_codegen.py", "default_models"),
    "rrbench.report.comparison": ("tests/report/test_report.py", "objective_overlay_figure"),
    "rrbench.report.contents": ("tests/report/test_report.py", "method_obstacles"),
    "rrbench.report.encoding": ("tests/report/test_charts.py", "image_html"),
    "rrbench.report.export": ("tests/report/test_report.py", "save_figures"),
    "rrbench.report.figures": ("tests/report/test_charts.py", "PALETTE"),
    "rrbench.report.html": ("tests/report/test_report.py", "best_cells"),
    "rrbench.report.load": ("tests/report/test_suite_report.py", "Run"),
    "rrbench.report.mechanism": ("tests/report/test_report.py", "Motion"),
    "rrbench.report.render": ("tests/report/test_report.py", "section_html"),
    "rrbench.report.svg": ("tests/report/test_charts.py", "nice_ticks"),
    "rrbench.report.series": ("tests/report/test_charts.py", "step_time_figure"),
    "rrbench.report.statistics": ("tests/report/test_report.py", "gap_ecdf"),
    "rrbench.report.style": ("tests/report/test_report.py", "new_figure"),
    "rrbench.run.dask_backend": ("tests/run/test_executors.py", "DaskExecutor"),
    "rrbench.run.isolation": (
        "tests/system/test_faults.py",
        "test_a_timeout_kills_the_workers_whole_process_group",
    ),
    "rrbench.run.integrity": ("tests/run/test_isolation.py", "timing_findings"),
    "rrbench.run.sources": ("tests/run/test_scenario.py", "grading_version"),
    "rrbench.run.directory": ("tests/core/test_errors.py", "read_run"),
    "rrbench.run.environment": ("tests/run/test_runner.py", "blas_kernels"),
    "rrbench.run.local": ("tests/run/test_executors.py", "ProcessExecutor"),
    "rrbench.run.metrics": ("tests/system/test_verdicts.py", "metrics"),
    "rrbench.run.worker": ("tests/run/test_executors.py", "import_plugin_modules"),
    "rrbench.suites.build": ("tests/run/test_suites.py", "build"),
    "rrbench.suites.search_basin_switch": ("tests/run/test_suites.py", "basin-switch"),
    "rrbench.testing.checks": ("tests/testing/test_testing_kit.py", "CheckSkipped"),
    "rrbench.testing.declarations": ("tests/testing/test_testing_kit.py", "declaration"),
    "rrbench.testing.differences": ("tests/manipulators/test_three_rprr.py", "central_difference"),
    "rrbench.testing.manipulators": ("tests/testing/test_testing_kit.py", "check_manipulator"),
    "rrbench.testing.methods": ("tests/testing/test_testing_kit.py", "iter_method_checks"),
    "rrbench.testing.parametrize": ("tests/core/test_model.py", "parametrize_with_checks"),
    "rrbench.methods._urdf_ik": ("tests/methods/test_trac_ik.py", "orientation"),
    "rrbench.ga.alag": ("tests/methods/test_ga_maturation.py", "AugmentedLagrangian"),
    "rrbench.ga.msqp": ("tests/methods/test_ga_maturation.py", "qp_active_set"),
    "rrbench.methods._position": ("tests/methods/test_branch_tracking.py", "newton_kkt"),
    "rrbench.methods._path_plan": ("tests/methods/test_path_global.py", "trapezoid_weights"),
    "rrbench.methods._path_position": ("tests/methods/test_path_global.py", "plan_position"),
    "rrbench.methods._path_sqp": ("tests/methods/test_path_global.py", "PathProblem"),
    "rrbench.methods._path_velocity": ("tests/methods/test_path_global.py", "plan_velocity"),
    "rrbench.methods.augmented_jacobian": (
        "tests/methods/test_velocity_methods.py",
        '"augmented-jacobian',
    ),
    "rrbench.methods.configuration_control": (
        "tests/methods/test_velocity_methods.py",
        '"configuration-control',
    ),
    "rrbench.methods.damped_least_squares": (
        "tests/methods/test_velocity_methods.py",
        '"damped-least-squares',
    ),
    "rrbench.methods.lagrange_position": (
        "tests/methods/test_position_methods.py",
        '"lagrange-position',
    ),
    "rrbench.methods.lp_acceleration": ("tests/methods/test_references.py", '"lp-acceleration'),
    "rrbench.methods.pseudoinverse": ("tests/methods/test_velocity_methods.py", '"pseudoinverse'),
    "rrbench.methods.qp_acceleration": ("tests/methods/test_references.py", '"qp-acceleration'),
    "rrbench.methods.qp_force": ("tests/methods/test_acceleration.py", '"qp-force'),
    "rrbench.methods.qp_velocity": ("tests/methods/test_references.py", '"qp-velocity'),
    "rrbench.methods.reference_global": (
        "tests/methods/test_references.py",
        '"reference-global',
    ),
    "rrbench.methods.singularity_avoidance": (
        "tests/methods/test_position_methods.py",
        '"singularity-avoidance',
    ),
    "rrbench.methods.slsqp": ("tests/methods/test_position_methods.py", '"slsqp'),
    "rrbench.methods.slsqp_multistart": (
        "tests/methods/test_position_methods.py",
        '"slsqp-multistart',
    ),
    "rrbench.manipulators._platform": (
        "tests/manipulators/test_thesis_planar_4dof.py",
        "test_platform_inertia_is_the_corrected_one",
    ),
}

#: The rooms of tests/, one per room of the code, and ``system`` for what crosses them.
TEST_ROOMS = {"core", "run", "report", "testing", "methods", "manipulators", "system"}

_FOLDERS = {
    "bench": "rrbench",
    "methods": "rrbench.methods",
    "manipulators": "rrbench.manipulators",
}


def _modules() -> dict[str, Path]:
    """Every module of the code (not ``__init__`` nor shipped generated code), by name."""
    found = {}
    for folder, package in _FOLDERS.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT / folder)
            if path.name != "__init__.py" and rel.parts[0] != "generated":
                found[".".join([package, *rel.with_suffix("").parts])] = path
    return found


def test_the_tests_live_in_the_rooms():
    tests = ROOT / "tests"
    loose = sorted(p.name for p in tests.glob("test_*.py"))
    assert not loose, f"test modules outside a room of tests/: {loose}"
    rooms = {p.parent.name for p in tests.rglob("test_*.py")}
    assert rooms <= TEST_ROOMS, f"test rooms that are not rooms: {sorted(rooms - TEST_ROOMS)}"


def test_every_module_has_a_test_module_or_says_where_it_is_tested():
    stems = {p.stem for p in (ROOT / "tests").rglob("test_*.py")}
    missing, wrong = [], []
    for name, path in _modules().items():
        stem = path.stem.lstrip("_")
        package = path.parent.name
        if name in TESTED_ELSEWHERE:
            where, evidence = TESTED_ELSEWHERE[name]
            test = ROOT / where
            if not test.is_file() or evidence not in test.read_text(encoding="utf-8"):
                wrong.append(f"{name}: {where} does not contain {evidence!r}")
        elif not {f"test_{stem}", f"test_{package}_{stem}"} & stems:
            missing.append(name)
    assert not missing, f"modules with no test module and no TESTED_ELSEWHERE entry: {missing}"
    assert not wrong, "TESTED_ELSEWHERE entries that do not hold:\n" + "\n".join(wrong)
    stale = sorted(set(TESTED_ELSEWHERE) - set(_modules()))
    assert not stale, f"TESTED_ELSEWHERE names modules that do not exist: {stale}"


#: The largest a module may grow [lines]: past it, a module holds more than one idea.
MAX_MODULE_LINES = 700

#: Modules over the limit, each being split this session; the list only shrinks (the test
#: fails when one is back under the limit, so that its entry is deleted).
OVERSIZED: set[str] = set()


def test_no_module_is_over_the_size_limit():
    sizes = {
        name: len(path.read_text(encoding="utf-8").splitlines())
        for name, path in _modules().items()
    }
    over = {name for name, n in sizes.items() if n > MAX_MODULE_LINES}
    new = sorted(f"{name} ({sizes[name]} lines)" for name in over - OVERSIZED)
    assert not new, f"modules over {MAX_MODULE_LINES} lines: {new}"
    fixed = sorted(OVERSIZED - over)
    assert not fixed, f"back under {MAX_MODULE_LINES} lines, delete from OVERSIZED: {fixed}"
