"""Reading a run: the self-contained HTML report, its figures, and run comparisons.

- :mod:`bench.report.build`: loads a run directory, chooses the figures, writes
  ``report.html`` and exports figures and tables (``rrbench report``).
- :mod:`bench.report.figures`: the matplotlib figures of one run.
- :mod:`bench.report.thesis_figures`, :mod:`bench.report.accel_figures`: the stand-ins for
  the thesis's figures and the acceleration study.
- :mod:`bench.report.suites`: suite-level tables and figures.
- :mod:`bench.report.compare`: ``rrbench compare RUN_A RUN_B``.

The page's style sheet and scripts are package data in ``assets/``.
"""
