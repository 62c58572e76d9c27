"""Running the cells: serially, on a local Dask cluster or on a given scheduler."""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Callable, Iterator, Mapping
from typing import Any

from labkit.errors import ConfigError, LabkitError
from labkit.parallel import (
    THREAD_VARIABLES,
    resolve_workers,
    restore_environ,
)
from labkit.progress import progress as _progress
from labkit.runner.sweep._common import SERIAL, Cell, CellOutcome
from labkit.runner.sweep.cell import _write_error, run_cell

# --------------------------------------------------------------------------------------------
# Running the cells
# --------------------------------------------------------------------------------------------


@contextlib.contextmanager
def _client(
    scheduler: Any, workers: int | None, n_cells: int, wait_workers_s: float = 30.0
) -> Iterator[Any]:
    """A Dask client: the one given, one connected to ``scheduler`` (an address; at least one
    worker must join within ``wait_workers_s``), or one of a
    :class:`distributed.LocalCluster` of single-threaded worker processes."""
    if hasattr(scheduler, "submit"):  # a distributed.Client of the caller's
        yield scheduler
        return
    try:
        from distributed import Client, LocalCluster
    except ImportError as exc:
        raise LabkitError(
            f"sweeps need Dask distributed ({exc}); install the extra: pip install -e '.[sweep]'"
            ", or run the cells in this process with scheduler='serial' (--workers 0)"
        ) from exc
    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="30s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise ConfigError(
                f"--scheduler {scheduler}: no Dask scheduler answers there ({exc}); start one "
                f"(dask scheduler) and its workers (dask worker {scheduler} --nthreads 1)"
            ) from exc
        with client:
            try:
                client.wait_for_workers(1, timeout=wait_workers_s)
            except (TimeoutError, OSError) as exc:
                raise ConfigError(
                    f"--scheduler {scheduler}: no workers joined in {wait_workers_s:g} s, so no "
                    f"cell could run; start one (dask worker {scheduler} --nthreads 1), or "
                    "--wait-workers S to wait longer on purpose"
                ) from exc
            yield client
        return
    n = resolve_workers(workers, n_cells)
    with (
        _local_worker_environment(),
        LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=logging.WARNING,
            env={k: "1" for k in THREAD_VARIABLES},
        ) as cluster,
        Client(cluster) as client,
    ):
        yield client


#: variables a Dask nanny writes into this process's environment before it spawns a worker
_NANNY_VARIABLES = (*THREAD_VARIABLES, "MALLOC_TRIM_THRESHOLD_", "PYTHONHASHSEED")


@contextlib.contextmanager
def _local_worker_environment() -> Iterator[None]:
    """The environment the local cluster's workers start with, this process's restored after.

    BLAS / OpenMP on one thread (they read it once, at start-up), and glibc's own malloc
    thresholds: Dask's nannies set ``MALLOC_TRIM_THRESHOLD_=65536`` by default, which also
    switches off glibc's adaptive mmap threshold, so that every large numpy array is mapped
    and unmapped afresh; a calibration cell ran 1.5-1.9x slower so (measured 2026-12-18,
    3.7-3.9 s against 2.1-2.4 s). A nanny writes its variables into ``os.environ`` of the
    process that starts it (this one); they are put back as they were on leaving.
    """
    import dask

    saved = {k: os.environ.get(k) for k in _NANNY_VARIABLES}
    os.environ.update({k: "1" for k in THREAD_VARIABLES})
    os.environ.pop("MALLOC_TRIM_THRESHOLD_", None)
    spawn = {f"distributed.nanny.pre-spawn-environ.{k}": 1 for k in THREAD_VARIABLES}
    spawn["distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_"] = None
    try:
        with dask.config.set(spawn):
            yield
    finally:
        restore_environ(saved)


def _outcome(cell: Cell, result: Mapping[str, Any]) -> CellOutcome:
    return CellOutcome(cell, result["status"], dict(result["metrics"]), result["error"])


def _run_serial(
    todo: list[tuple[Cell, bool]], report: Callable[[CellOutcome], None], bar: bool | None
) -> None:
    for cell, overwrite in _progress(todo, desc="cells", unit="cell", enabled=bar):
        report(_outcome(cell, run_cell(cell.spec(overwrite))))


def _run_dask(
    client: Any,
    todo: list[tuple[Cell, bool]],
    report: Callable[[CellOutcome], None],
    bar: bool | None,
) -> None:
    from distributed import as_completed

    futures = {client.submit(run_cell, c.spec(o), pure=False): c for c, o in todo}
    done = as_completed(list(futures))
    for future in _progress(done, total=len(futures), desc="cells", unit="cell", enabled=bar):
        cell = futures.pop(future)
        try:
            result = future.result()
        except Exception as exc:  # the worker died (KilledWorker) or the task was lost
            error = f"{type(exc).__name__}: {exc}"
            _write_error(cell.folder, error + "\n")
            result = {"status": "failed", "metrics": {}, "error": error}
        future.release()
        report(_outcome(cell, result))


def _execute(
    todo: list[tuple[Cell, bool]],
    report: Callable[[CellOutcome], None],
    *,
    scheduler: Any,
    workers: int | None,
    bar: bool | None,
    wait_workers_s: float = 30.0,
) -> str:
    """Run the cells of ``todo`` (``(cell, overwrite)``); returns where they ran."""
    if scheduler not in (None, SERIAL) and workers is not None:
        raise ConfigError(
            f"scheduler={scheduler!r} and workers={workers!r}: give one of them (--scheduler "
            "sends the cells to a running cluster, --workers sizes the local one)"
        )
    if scheduler == SERIAL or workers == 0:
        _run_serial(todo, report, bar)
        return SERIAL
    if isinstance(scheduler, str) and "://" not in scheduler:
        raise ConfigError(
            f"--scheduler {scheduler!r}: give a Dask address like tcp://host:8786 (or "
            f"{SERIAL!r} to run the cells in this process)"
        )
    if not todo:
        return "nothing to run"
    with _client(scheduler, workers, len(todo), wait_workers_s) as client:
        where = str(getattr(client.scheduler, "address", scheduler))
        _run_dask(client, todo, report, bar)
    return where if scheduler is not None else f"LocalCluster ({where})"
