"""Running a benchmark: from a config file to a directory of tidy tables.

The layers, each a module of this package:

- :mod:`bench.run.config`: the TOML grid, parsed and checked into
  :class:`~bench.run.config.Scenario` records (no numpy, no model layer).
- :mod:`bench.run.scenario`: one scenario, from its description to its graded step table
  (its cache key, its start state, :func:`~bench.run.scenario.run_scenario`), the pipeline
  the runner, the executors' workers and the plugin kit share.
- :mod:`bench.run.runner`: the run directory (marker, lock, cached records, tables,
  ``environment.json``) and the loop that hands scenarios to an executor.
- :mod:`bench.run.metrics` and :mod:`bench.run.reference`: the framework's verdict,
  computed from state the method never held, and the certified references it grades
  against.
- :mod:`bench.run.executors`: where scenarios run (in this process, in worker processes,
  on a Dask cluster), made of :mod:`bench.run.protocol` (tasks, outcomes, framed
  messages), :mod:`bench.run.worker` (inside a worker process), :mod:`bench.run.isolation`
  (nothing a run starts outlives it), :mod:`bench.run.local` (this machine's executors)
  and :mod:`bench.run.dask_backend` (a Dask cluster). None of them imports the runner.
"""
