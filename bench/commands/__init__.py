"""The commands of the ``rrbench`` command line, a module each: ``list`` (listing), ``run``,
``show`` and ``solve``; ``report`` and ``compare`` live with the report
(:mod:`rrbench.report`, :mod:`rrbench.report.compare`). Each gives ``add_arguments`` and
``main``; :mod:`rrbench.cli` dispatches to them."""
