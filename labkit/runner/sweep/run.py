"""The sweep: plan, run (reusing finished cells), tables."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

from labkit.runner.experiment import (
    _utc_now,
    atomic_write_text,
    check_out_dir,
)
from labkit.runner.sweep._common import CellOutcome, SweepResult
from labkit.runner.sweep.cell import _previous
from labkit.runner.sweep.plan import parse_seeds, plan_cells
from labkit.runner.sweep.running import _execute
from labkit.runner.sweep.tables import _manifest, cells_table, summarise

# --------------------------------------------------------------------------------------------
# The sweep
# --------------------------------------------------------------------------------------------


def run_sweep(
    experiment: str,
    grid: Mapping[str, list],
    seeds: str | int | Iterable[int],
    *,
    quick: bool = False,
    scheduler: Any = None,
    workers: int | None = None,
    out_dir: Path | str,
    progress: bool | None = None,
    overrides: Mapping[str, Any] | None = None,
    on_cell: Callable[[CellOutcome], None] | None = None,
    wait_workers_s: float = 30.0,
) -> SweepResult:
    """Run ``experiment`` on every (grid point, seed) cell and tabulate the metrics.

    Parameters
    ----------
    experiment
        A name of :data:`labkit.runner.experiment.EXPERIMENTS` (``labkit run``'s experiments).
    grid
        ``{config key: [values]}``; the cells are the product of the values (in key order)
        times the seeds. ``{}``: one point, the config itself.
    seeds
        ``"0-9"``, ``"0,3,5"``, an integer or a list (:func:`parse_seeds`).
    quick
        QUICK mode (the TOML's ``[quick]`` values) for every cell.
    scheduler
        None: a local cluster of ``workers`` single-threaded processes (default: one per
        core). ``"tcp://host:8786"``: an existing Dask cluster; a ``distributed.Client``:
        that client's. ``"serial"``: in this process, one cell after the other.
    workers
        The local cluster's size; 0 means ``scheduler="serial"``. Not with ``scheduler``.
    out_dir
        The sweep's folder: ``cells/<point>/seed-<n>/`` run folders, ``results.csv`` (and
        ``.parquet``), ``summary.csv`` (and ``.parquet``), ``sweep.json``. A rerun skips the
        cells already complete with the same config.
    progress
        A bar over the cells: None shows it on a terminal or in JupyterLab
        (:func:`labkit.progress.progress_enabled`), True / False force it.
    overrides
        Fixed ``--set`` values of every cell (type- and range-checked like ``--set``).
    on_cell
        Called with each cell's :class:`CellOutcome` as it is known (skipped cells first).
    wait_workers_s
        With ``scheduler``: how long to wait for its first worker before failing.

    Returns
    -------
    SweepResult

    Raises
    ------
    ConfigError
        Before any work: a bad experiment, grid key or value, seeds, folder or scheduler.
    """
    cells = plan_cells(experiment, grid, seeds, quick=quick, overrides=overrides, out_dir=out_dir)
    out = check_out_dir(out_dir).resolve()
    outcomes: dict[str, CellOutcome] = {}

    def report(outcome: CellOutcome) -> None:
        outcomes[outcome.cell.name] = outcome
        if on_cell is not None:
            on_cell(outcome)

    todo = []
    for cell in cells:
        previous, used = _previous(cell)
        if previous is not None:
            report(previous)
        else:
            todo.append((cell, used))
    started = _utc_now()
    where = _execute(
        todo, report, scheduler=scheduler, workers=workers, bar=progress,
        wait_workers_s=wait_workers_s,
    )
    ordered = [outcomes[c.name] for c in cells]
    table = _stable_order(cells_table(ordered, list(grid)))
    summary = _stable_order(summarise(table, list(grid)))
    paths = _write_outputs(out, table, summary)
    manifest = _manifest(
        experiment,
        grid,
        ordered,
        out,
        seeds=parse_seeds(seeds),
        quick=bool(quick),
        overrides=dict(overrides or {}),
        ran_on=where,
        started=started,
        finished=_utc_now(),
    )
    text = json.dumps(manifest, indent=2, default=str) + "\n"
    paths.append(atomic_write_text(out / "sweep.json", text))
    return SweepResult(experiment, out, ordered, table, summary, paths)


def _stable_order(table):
    """Rows in an order that depends only on the sweep's plan: grid points as planned, then
    seed and metric name (a reused cell's metrics come back in another order than a fresh
    cell's, which changed the bytes of summary.csv)."""
    if table.empty or "point" not in table:
        return table
    rank = {p: i for i, p in enumerate(dict.fromkeys(table["point"]))}
    keys = table.assign(_rank=table["point"].map(rank))
    by = ["_rank", *(c for c in ("seed", "metric") if c in table)]
    keys = keys.sort_values(by, kind="mergesort", na_position="first")
    return table.loc[keys.index].reset_index(drop=True)


def _write_outputs(out: Path, table, summary) -> list[Path]:
    from labkit.results import write_table

    return [*write_table(table, out, "results"), *write_table(summary, out, "summary")]
