"""Parameter sweeps: every (grid point, seed) cell of an experiment as one task on Dask
distributed, one long-form table of all cells' metrics and a summary with 95 % intervals.

A cell is one ``labkit run EXPERIMENT --seed N --set key=value ...`` (:func:`run_cell`: the
experiment's function through :func:`labkit.runner.experiment.run_experiment`, into its own run
folder ``OUT/cells/<point>/seed-<N>/`` with ``metrics.json`` and ``run.json``). The cells
share nothing, so :func:`run_sweep` hands them to Dask distributed:

* default: a :class:`distributed.LocalCluster` on this machine, one single-threaded worker
  process per core (:func:`labkit.parallel.available_cores`, ``workers=`` to choose), no
  dashboard;
* ``scheduler="tcp://host:8786"``: the same tasks on a running cluster (``dask scheduler`` and
  ``dask worker tcp://host:8786 --nthreads 1``). The workers must import this labkit and see
  ``out_dir`` at the same path (a shared file system);
* ``scheduler="serial"`` (or ``workers=0``): one cell after the other in this process, without
  Dask (debugging, tests).

Every cell runs its numerical libraries on one thread (:func:`pinned_threads`: Open3D,
OpenCV and torch inside the task; BLAS / OpenMP through the environment of the local
cluster's workers, Dask's own defaults on other clusters), so two workers do not
oversubscribe two cores and a cell gives the same metrics serially, on the local cluster and
on a separate scheduler (tested; timings such as ``time_total_s`` aside).

Outputs (``out_dir``)
---------------------
``results.csv`` / ``results.parquet`` (Parquet when pyarrow imports)
    Long form, a row per cell and numeric metric: ``experiment, point, cell, <grid keys>,
    seed, metric, value, status, error``. A failed cell has one row, ``status = "failed"``,
    no metric, no value and its error (the traceback is in its folder's ``error.txt``).
``summary.csv`` / ``summary.parquet``
    Per grid point and metric over the seeds that ran: ``mean``, ``std`` (ddof 1), ``n``,
    ``ci_low`` / ``ci_high`` (:func:`bootstrap_ci`: a percentile bootstrap of the mean, 10 000
    resamples, fixed seed, so the interval is reproducible; NaN where ``n = 1``, a single
    value having no spread to resample; ``std`` is NaN there too) and ``n_failed``.
``sweep.json``
    The plan and the outcome of every cell (``ok``, ``skipped``, ``failed``) with its config
    hash.

Resuming: a rerun with the same ``out_dir`` skips every cell whose ``run.json`` says ``ok``
for the same experiment and effective config (:func:`config_hash` of the recorded config,
seed and ``quick`` included) and the same labkit source
(:func:`labkit.runner.experiment.code_hash`), and reads its ``metrics.json`` back; a cell that was
killed, failed, has another config or was run by other code is run again from scratch (its
previous outputs are removed first, as ``labkit run --overwrite`` does).

The package: :mod:`~labkit.runner.sweep.plan` (seeds, grid, cells),
:mod:`~labkit.runner.sweep.cell` (one cell's run), :mod:`~labkit.runner.sweep.running` (serial
or on Dask), :mod:`~labkit.runner.sweep.tables` (metrics and the summary over seeds),
:mod:`~labkit.runner.sweep.run` (:func:`run_sweep`) and :mod:`~labkit.runner.sweep.targets`
(targets against their intervals).
"""

from labkit.runner.sweep._common import (  # noqa: F401
    ERROR_FILE,
    LOG_FILE,
    SERIAL,
    Cell,
    CellOutcome,
    SweepResult,
)
from labkit.runner.sweep.cell import (
    pinned_threads,
    run_cell,
)
from labkit.runner.sweep.plan import (
    config_hash,
    parse_grid,
    parse_seeds,
    plan_cells,
)
from labkit.runner.sweep.run import (
    run_sweep,
)
from labkit.runner.sweep.tables import (
    bootstrap_ci,
    cells_table,
    summarise,
)
from labkit.runner.sweep.targets import target_intervals  # noqa: F401

__all__ = [
    "SERIAL",
    "Cell",
    "CellOutcome",
    "SweepResult",
    "parse_seeds",
    "parse_grid",
    "plan_cells",
    "config_hash",
    "pinned_threads",
    "run_cell",
    "run_sweep",
    "cells_table",
    "bootstrap_ci",
    "summarise",
]
