"""What runs the experiments and keeps their results.

- :mod:`~labkit.runner.registry`: one record per experiment, the only dispatch;
- :mod:`~labkit.runner.experiment`: run folders (:class:`~labkit.runner.experiment.RunFolder`)
  and :func:`~labkit.runner.experiment.run_experiment` (``labkit run``);
- :mod:`~labkit.runner.reconstruct`: ``labkit reconstruct`` (settings, run folder, outputs of
  :func:`labkit.recon.reconstruct`);
- :mod:`~labkit.runner.sweep`: parameter grids and seeds on Dask (``labkit sweep``);
- :mod:`~labkit.runner.seed_studies`: the notebooks' studies over seeds;
- :mod:`~labkit.runner.reproduce` and :mod:`~labkit.runner.report`: every notebook executed,
  the HTML report;
- :mod:`~labkit.runner.benchlog`: benchmarks that record what they print in
  ``docs/benchmarks.md``.

Nothing below this package imports it; the CLI (:mod:`labkit.cli`) sits above it.
"""
