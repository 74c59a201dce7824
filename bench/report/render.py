"""Drawing the report's figures: in this process or in a pool of fresh worker processes,
each figure kept in a cache for the next report.

:func:`render_sections` returns every section's figures as HTML fragments (figures embedded
as base64 PNG, the charts of the run's timings as base64 SVG, animations as inline SVG
players). With many figures to draw, it runs
``python -m bench.report.render --worker RUN_DIR MODULES SECTION...`` processes
(:func:`_worker_main`); :class:`FigureCache` keeps each embedded figure under a digest of the
code and data that drew it.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from pathlib import Path

from bench.report import figures as figs
from bench.report.contents import section_figures, section_ids
from bench.report.html import esc
from bench.report.load import Run, load_run


class FigureCache:
    """Embedded figures (the ``<img>`` or player of each) by a digest of what drew them:
    the code (the modules that choose and draw figures: :mod:`bench.report.load`,
    :mod:`~bench.report.contents`, this one, :mod:`~bench.report.figures`,
    :mod:`~bench.report.charts`, :mod:`~bench.report.suites` and :mod:`bench.objectives`;
    matplotlib's version and the sources of the run's manipulator classes), the figure's
    name and its data. A file per figure under ``DIRECTORY``, written atomically; an
    unreadable one is redrawn."""

    def __init__(self, directory: Path) -> None:
        self.directory = Path(directory)
        self._code: str | None = None

    def code_version(self, run: Run) -> str:
        """Digest of the code that draws the figures of ``run``."""
        if self._code is None:
            import hashlib
            import inspect

            import matplotlib

            digest = hashlib.sha256(matplotlib.__version__.encode())
            from bench import objectives
            from bench.report import charts, contents, load, style, suites

            modules = (load, contents, figs, charts, style, suites, objectives)
            files = {Path(m.__file__ or "") for m in modules}
            files.add(Path(__file__))
            for identity in run.summary["manipulator"].unique():
                model = run.model(str(identity))
                if model is not None:
                    try:
                        files.add(Path(inspect.getfile(type(model))))
                    except (TypeError, OSError):
                        digest.update(str(identity).encode())
            for path in sorted(files):
                try:
                    digest.update(path.read_bytes())
                except OSError:
                    digest.update(str(path).encode())
            self._code = digest.hexdigest()
        return self._code

    def key(self, name: str, data: object, run: Run) -> str:
        """The cache key of figure ``name`` drawn from ``data`` (any repr-able value)."""
        import hashlib

        text = f"{self.code_version(run)}\n{name}\n{data!r}"
        return hashlib.sha256(text.encode()).hexdigest()[:40]

    def get(self, key: str) -> str | None:
        """The embedded figure stored under ``key``, or None."""
        try:
            return (self.directory / f"{key}.html").read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError):
            return None

    def put(self, key: str, body: str) -> None:
        """Store an embedded figure (silently not, if the directory is not writable)."""
        import os

        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            tmp = self.directory / f".{key}.{os.getpid()}.tmp"
            tmp.write_text(body, encoding="utf-8")
            tmp.replace(self.directory / f"{key}.html")
        except OSError:
            pass


def default_figure_cache() -> FigureCache | None:
    """The figure cache under the model cache (``$RRBENCH_CACHE_DIR/report-figures``);
    None when ``RRBENCH_REPORT_CACHE=0``."""
    import os

    if os.environ.get("RRBENCH_REPORT_CACHE", "1").strip() == "0":
        return None
    from bench.codegen import cache_dir

    return FigureCache(cache_dir() / "report-figures")


def _figure_html(figure: figs.ReportFigure, anchor: str, cache: FigureCache | None = None) -> str:
    body, kind = _figure_body(figure)
    if cache is not None and figure.key is not None and figure.embedded is None:
        cache.put(figure.key, body)
    return (
        f'<figure class="rr-figure {kind} {esc(figure.name.rsplit("-", 1)[-1])}" '
        f'id="{esc(anchor)}">{body}<figcaption><b>{esc(figure.title)}.</b> '
        f"{esc(figure.caption)}</figcaption></figure>"
    )


def _figure_body(figure: figs.ReportFigure) -> tuple[str, str]:
    """The embedded form of a figure (an ``<img>`` or an animation player) and its kind."""
    if figure.embedded is not None:
        return figure.embedded, ("animation" if "rr-player" in figure.embedded else "image")
    if figure.svg is not None:
        duration = re.search(r'dur="([0-9.eE+-]+)s"', figure.svg)
        seconds = float(duration.group(1)) if duration else 1.0
        body = (
            f'<div class="rr-player" data-duration="{seconds:.6g}">{figure.svg}'
            '<div class="controls"><button type="button">Pause</button>'
            f'<input type="range" min="0" max="{seconds:.6g}" step="any" value="0" '
            'aria-label="time"><output>t = 0.00 s</output></div></div>'
        )
        kind = "animation"
    else:
        body = figs.image_html(figure.figure, esc(figure.title))
        kind = "image"
    return body, kind


def section_html(run: Run, section: str) -> list[str]:
    """The rendered figures of one section as HTML fragments (each figure freed once drawn)."""
    out = []
    for k, figure in enumerate(section_figures(run, section)):
        try:
            out.append(_figure_html(figure, f"{section}-fig-{k + 1}", run.cache))
        finally:
            figs.close(figure.figure)
    return out


#: At most this many figures to draw (the others from the cache): drawn in this process.
IN_PROCESS_FIGURES = 48


def _missing_figures(run: Run, section: str) -> int:
    """How many figures of ``section`` the figure cache does not hold, light ones aside
    (none is drawn)."""
    run.probe = True
    try:
        return sum(
            f.embedded is None and f.svg is None and not f.light
            for f in section_figures(run, section)
        )
    finally:
        run.probe = False


def _default_workers(sections: int) -> int:
    import os

    env = os.environ.get("RRBENCH_REPORT_WORKERS", "")
    if env.strip().isdigit():
        return max(1, int(env))
    return max(1, min(os.cpu_count() or 1, 8, sections // 2))


def _plugin_modules(run: Run) -> list[str]:
    """Modules that define the run's method and manipulator classes here, so that a
    worker registers the same plugins (also those not found by discovery)."""
    from bench.manipulator import MANIPULATORS
    from bench.method import METHODS

    modules = []
    for registry, column in ((METHODS, "method"), (MANIPULATORS, "manipulator")):
        for identity in run.summary[column].unique():
            try:
                modules.append(registry.class_of(str(identity)).__module__)
            except Exception:  # not installed here: the figures do without it
                continue
    return [m for m in dict.fromkeys(modules) if m != "__main__"]


def _draw_in_subprocesses(
    run_dir: Path, chunks: Sequence[Sequence[str]], modules: Sequence[str] = ()
) -> dict[str, list[str]]:
    """Draw each chunk of sections in a fresh ``python -m bench.report.render --worker`` process.

    Fresh interpreters rather than multiprocessing: nothing of the caller's main module
    is re-imported (an unguarded script would run again under spawn), and no process
    is forked from one that holds library threads (pyarrow's). A worker sees this
    process's ``sys.path`` and imports ``modules`` (those of the run's plugins) first.
    """
    import os
    import subprocess
    import sys

    env = dict(os.environ)
    paths = [str(Path(__file__).resolve().parents[2])] + [p for p in sys.path if p]
    env["PYTHONPATH"] = os.pathsep.join(dict.fromkeys(paths))
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "bench.report.render",
                "--worker",
                str(run_dir),
                ",".join(modules),
            ]
            + list(chunk),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env=env,
        )
        for chunk in chunks
    ]
    out: dict[str, list[str]] = {}
    failures = []
    for proc in procs:
        stdout, stderr = proc.communicate()
        if proc.returncode:
            failures.append(stderr.decode(errors="replace").strip()[-600:])
            continue
        out.update(json.loads(stdout.decode("utf-8")))
    if failures:
        raise RuntimeError("; ".join(failures))
    return out


def render_sections(run: Run, workers: int | None = None) -> dict[str, list[str]]:
    """Every section's figures as HTML, drawn in ``workers`` processes (default: one per
    CPU, at most 8, at least two sections per process; ``RRBENCH_REPORT_WORKERS``
    overrides). Matplotlib draws in one thread, so processes are what scale; a worker
    that fails leaves its sections to this process, with a warning."""
    ids = section_ids(run)
    todo = ids
    if workers is None and run.cache is not None:
        # Worker processes cost a second or two each to start (imports, reading the run):
        # worth it only for many figures to draw, not for the few of a warm cache.
        missing = {s: _missing_figures(run, s) for s in ids}
        todo = [s for s in ids if missing[s]]
        if sum(missing.values()) <= IN_PROCESS_FIGURES:
            workers = 1
    workers = _default_workers(len(todo)) if workers is None else max(1, int(workers))
    done: dict[str, list[str]] = {}
    if workers > 1 and len(todo) > 1:
        chunks = [todo[i::workers] for i in range(min(workers, len(todo)))]
        try:
            modules = _plugin_modules(run)
            done = _draw_in_subprocesses(run.directory.resolve(), chunks, modules)
        except (OSError, RuntimeError, ValueError) as exc:
            import warnings

            warnings.warn(f"report: drawing in one process ({exc})", RuntimeWarning, 2)
    return {s: done[s] if s in done else section_html(run, s) for s in ids}


def _worker_main(argv: Sequence[str]) -> int:
    """``python -m bench.report.render --worker RUN_DIR MODULES SECTION...``: the sections' HTML
    as JSON on stdout; MODULES (comma-separated, may be empty) are imported first."""
    import importlib
    import sys

    if len(argv) < 3 or argv[0] != "--worker":
        print(
            "usage: python -m bench.report.render --worker RUN_DIR MODULES SECTION...",
            file=sys.stderr,
        )
        return 2
    for name in filter(None, argv[2].split(",")):
        try:
            importlib.import_module(name)
        except Exception as exc:  # drawn without that plugin, as the main process would
            print(f"report worker: cannot import {name}: {exc}", file=sys.stderr)
    run = load_run(Path(argv[1]))
    run.cache = default_figure_cache()
    result = {section: section_html(run, section) for section in argv[3:]}
    sys.stdout.buffer.write(json.dumps(result).encode("utf-8"))
    return 0


if __name__ == "__main__":  # the drawing worker of render_sections
    import sys

    sys.exit(_worker_main(sys.argv[1:]))
