"""Parameter sweeps: every (grid point, seed) cell of an experiment as one task on Dask
distributed, one long-form table of all cells' metrics and a summary with 95 % intervals.

A cell is one ``labkit run EXPERIMENT --seed N --set key=value ...`` (:func:`run_cell`: the
experiment's function through :func:`labkit.experiment.run_experiment`, into its own run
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
(:func:`labkit.experiment.code_hash`), and reads its ``metrics.json`` back; a cell that was
killed, failed, has another config or was run by other code is run again from scratch (its
previous outputs are removed first, as ``labkit run --overwrite`` does).
"""

from __future__ import annotations

import contextlib
import dataclasses
import difflib
import hashlib
import itertools
import json
import logging
import math
import os
import re
import traceback
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

from labkit.errors import ConfigError, LabkitError
from labkit.experiment import (
    SCAN_EXPERIMENTS,
    _utc_now,
    atomic_write_text,
    check_out_dir,
    check_type,
    code_hash,
    load_config,
    parse_value,
    resolve,
    run_experiment,
)
from labkit.parallel import (
    THREAD_VARIABLES,
    resolve_workers,
    restore_environ,
    restore_library_threads,
    set_library_threads,
)
from labkit.progress import progress as _progress
from labkit.results import _is_number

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

log = logging.getLogger(__name__)

#: ``scheduler=`` value that runs the cells one after the other in this process
SERIAL = "serial"
#: resamples and generator seed of the summary's bootstrap intervals
BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 0
#: the file a failed cell leaves its traceback in
ERROR_FILE = "error.txt"
#: the file a cell's log records (labkit's loggers, INFO and above) go to
LOG_FILE = "cell.log"
#: columns of the long-form table besides the grid keys
TABLE_COLUMNS = ("experiment", "point", "cell", "seed", "metric", "value", "status", "error")
#: config keys a grid cannot sweep (they have flags of their own)
_NOT_GRID = {"seed": "--seeds", "quick": "--quick"}


@dataclasses.dataclass(frozen=True)
class Cell:
    """One (grid point, seed) of a sweep.

    Attributes
    ----------
    experiment : the experiment's name
    point : the grid values of this cell, in the grid's key order
    seed : the seed
    slug : the grid point's folder name (``views=4,supersample=1``; ``default`` for an
        empty grid)
    folder : the cell's run folder, absolute
    overrides : the ``--set`` overrides of its run (the sweep's fixed ones, then the point)
    quick : QUICK mode
    config_hash : :func:`config_hash` of its effective config
    """

    experiment: str
    point: dict[str, Any]
    seed: int
    slug: str
    folder: Path
    overrides: dict[str, Any]
    quick: bool
    config_hash: str

    @property
    def name(self) -> str:
        """``<slug>/seed-<seed>``, the cell's name in the tables."""
        return f"{self.slug}/seed-{self.seed}"

    def spec(self, overwrite: bool) -> dict[str, Any]:
        """What a worker needs to run it (:func:`run_cell`): plain, picklable values."""
        return {
            "experiment": self.experiment,
            "folder": str(self.folder),
            "quick": self.quick,
            "seed": self.seed,
            "overrides": dict(self.overrides),
            "overwrite": overwrite,
        }


@dataclasses.dataclass
class CellOutcome:
    """What became of a cell: ``status`` ``"ok"`` (ran now), ``"skipped"`` (complete from an
    earlier sweep, its metrics read back) or ``"failed"`` (``error`` says why)."""

    cell: Cell
    status: str
    metrics: dict[str, Any]
    error: str | None = None


@dataclasses.dataclass
class SweepResult:
    """The outcome of :func:`run_sweep`: one :class:`CellOutcome` per cell (in grid, then
    seed order), the long-form ``table``, the ``summary`` and the files written."""

    experiment: str
    out_dir: Path
    outcomes: list[CellOutcome]
    table: Any
    summary: Any
    paths: list[Path]

    def count(self, status: str) -> int:
        """How many cells have ``status`` (``"ok"``, ``"skipped"``, ``"failed"``)."""
        return sum(o.status == status for o in self.outcomes)

    @property
    def failed(self) -> list[CellOutcome]:
        return [o for o in self.outcomes if o.status == "failed"]


# --------------------------------------------------------------------------------------------
# Parsing and planning
# --------------------------------------------------------------------------------------------


def parse_seeds(seeds: str | int | Iterable[int]) -> list[int]:
    """Seeds from ``"0-9"`` (inclusive), ``"0,3,5"``, ``"0-3,7"``, an integer or a list.

    Raises
    ------
    ConfigError
        A spelling that is none of these, a range that runs backwards, a seed given twice or
        no seed, naming the value and the spelling to use.
    """
    how = 'give a range like 0-9 (inclusive), a list like 0,3,5 or both ("0-3,7")'
    if isinstance(seeds, bool):
        raise ConfigError(f"--seeds {seeds!r}: {how}")
    if isinstance(seeds, int):
        out = [seeds]
    elif isinstance(seeds, str):
        out = []
        for part in (p.strip() for p in seeds.split(",")):
            m = re.fullmatch(r"(\d+)(?:\s*-\s*(\d+))?", part)
            if not m:
                raise ConfigError(f"--seeds {seeds!r}: {part!r} is not a seed or range; {how}")
            lo, hi = int(m[1]), int(m[2] if m[2] is not None else m[1])
            if hi < lo:
                raise ConfigError(f"--seeds {seeds!r}: {part!r} runs backwards; write {hi}-{lo}")
            out.extend(range(lo, hi + 1))
    else:
        out = list(seeds)
        bad = [s for s in out if isinstance(s, bool) or not isinstance(s, int) or s < 0]
        if bad:
            raise ConfigError(f"seeds {out!r}: {bad[0]!r} is not an integer >= 0")
    dup = sorted({s for s in out if out.count(s) > 1})
    if dup:
        raise ConfigError(f"--seeds {seeds!r}: seed {dup[0]} is given twice; give each once")
    if not out:
        raise ConfigError(f"--seeds {seeds!r}: no seed; {how}")
    return out


def _split_values(text: str) -> list[str]:
    """``text`` split at the commas outside brackets, braces and quotes (``[1, 2],[3, 4]``)."""
    parts, depth, quote, start = [], 0, "", 0
    for i, ch in enumerate(text):
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    parts.append(text[start:])
    return [p.strip() for p in parts]


def parse_grid(items: Iterable[str]) -> dict[str, list]:
    """The grid of ``--grid key=v1,v2`` items: each value parsed as TOML
    (:func:`labkit.experiment.parse_value`; lists keep their commas: ``crop=[1, 2],[3, 4]``).

    Raises
    ------
    ConfigError
        An item without ``=``, without a value, or a key given twice.
    """
    grid: dict[str, list] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--grid {item!r}: expected key=v1,v2 (e.g. --grid views=4,5)")
        key, text = (s.strip() for s in item.split("=", 1))
        values = _split_values(text)
        if not key or any(v == "" for v in values):
            raise ConfigError(
                f"--grid {item!r}: give a key and comma-separated values, e.g. --grid views=4,5"
            )
        if key in grid:
            raise ConfigError(f"--grid {key}=... is given twice; give all its values in one")
        parsed = [parse_value(v) for v in values]
        seen: dict[str, str] = {}
        for raw, value in zip(values, parsed, strict=True):
            label = json.dumps(value, sort_keys=True, default=str)
            if label in seen:
                raise ConfigError(
                    f"--grid {item!r}: the value {raw.strip()!r} is given twice (as "
                    f"{seen[label]!r} before); two cells of one point would share a folder. "
                    "Give each value once"
                )
            seen[label] = raw.strip()
        grid[key] = parsed
    return grid


def _check_grid(experiment: str, grid: Mapping[str, list], base: dict[str, Any]) -> None:
    """Refuse a grid key the experiment's config lacks, a swept ``seed`` / ``quick``, an
    empty value list or a value of the wrong type, naming the key and the fix."""
    toml = f"experiments/{experiment.replace('-', '_')}.toml"
    for key, values in grid.items():
        if key in _NOT_GRID:
            raise ConfigError(f"--grid {key}=...: give {key} with {_NOT_GRID[key]}, not --grid")
        if key not in base:
            close = difflib.get_close_matches(key, list(base), n=1)
            hint = f"did you mean {close[0]!r}? " if close else ""
            raise ConfigError(
                f"--grid {key}=...: experiment {experiment!r} has no key {key!r} ({toml}); "
                f"{hint}keys: {sorted(k for k in base if k not in _NOT_GRID)}"
            )
        if key in TABLE_COLUMNS:
            raise ConfigError(f"--grid {key}=...: {key!r} is a column of the sweep's table")
        if isinstance(values, (str, bytes)) or not isinstance(values, Iterable):
            raise ConfigError(f"grid[{key!r}] = {values!r}: give a list of values")
        if len(list(values)) == 0:
            raise ConfigError(f"--grid {key}=: give at least one value")
        for value in values:
            check_type(key, value, base[key], where="--grid")


def _label(value: Any) -> str:
    """A grid value as the tables and folder names show it (TOML-like)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_label(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {_label(v)}" for k, v in value.items()) + "}"
    return str(value)


def _slug(point: Mapping[str, Any]) -> str:
    if not point:
        return "default"
    parts = []
    for key, value in point.items():
        text = re.sub(r"[^A-Za-z0-9._+-]+", "_", _label(value)).strip("_") or "_"
        parts.append(f"{key}={text}")
    return ",".join(parts)


def config_hash(experiment: str, config: Mapping[str, Any]) -> str:
    """SHA-256 of the experiment's name and its effective config (seed and quick included),
    as ``run.json`` records it (JSON, keys sorted): what makes two cells the same run."""
    recorded = json.loads(json.dumps(dict(config), default=str))
    text = json.dumps({"experiment": experiment, "config": recorded}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def plan_cells(
    experiment: str,
    grid: Mapping[str, list],
    seeds: str | int | Iterable[int],
    *,
    quick: bool = False,
    overrides: Mapping[str, Any] | None = None,
    out_dir: Path | str = ".",
) -> list[Cell]:
    """The cells of a sweep, every config checked (keys, types, ``[limits]``) before any
    work: the grid's points (the product of its values, in key order) times ``seeds``.

    Raises
    ------
    ConfigError
        An unknown experiment, grid key or ``overrides`` key, a value of the wrong type or
        out of range (naming the grid point), bad seeds.
    """
    resolve(experiment)
    seeds = parse_seeds(seeds)
    fixed = dict(overrides or {})
    base = load_config(experiment, fixed, quick=quick, seed=seeds[0])
    _check_grid(experiment, grid, base)
    keys = list(grid)
    points = [
        dict(zip(keys, combo, strict=True)) for combo in itertools.product(*(grid[k] for k in keys))
    ]
    slugs = [_slug(p) for p in points]
    if len(set(slugs)) < len(slugs) or any(len(s) > 120 for s in slugs):
        slugs = [f"{s[:100]}-{hashlib.sha256(s.encode()).hexdigest()[:8]}" for s in slugs]
    root = Path(out_dir).resolve() / "cells"
    cells = []
    for point, slug in zip(points, slugs, strict=True):
        for seed in seeds:
            merged = {**fixed, **point}
            try:
                config = load_config(experiment, merged, quick=quick, seed=seed)
            except ConfigError as exc:
                shown = ", ".join(f"{k}={_label(v)}" for k, v in point.items())
                raise ConfigError(f"--grid point {shown}: {exc}") from exc
            cells.append(
                Cell(
                    experiment,
                    dict(point),
                    seed,
                    slug,
                    root / slug / f"seed-{seed}",
                    merged,
                    bool(quick),
                    config_hash(experiment, config),
                )
            )
    return cells


# --------------------------------------------------------------------------------------------
# One cell
# --------------------------------------------------------------------------------------------


@contextlib.contextmanager
def pinned_threads() -> Iterator[None]:
    """Run the block with one thread in Open3D (:func:`labkit.determinism.single_threaded`),
    one process for the experiment's own pools (``LABKIT_WORKERS=1``: a Dask worker is
    daemonic and may not start any) and, where this process has imported them, torch
    (``torch.set_num_threads(1)``) and OpenCV (``cv2.setNumThreads(1)``); their previous
    counts are restored afterwards.
    BLAS / OpenMP read their thread counts once, from the environment a worker starts with
    (:data:`labkit.parallel.THREAD_VARIABLES`)."""
    from labkit.determinism import single_threaded

    saved_workers = {"LABKIT_WORKERS": os.environ.get("LABKIT_WORKERS")}
    os.environ["LABKIT_WORKERS"] = "1"  # a cell is one core: its studies' pools run serially
    previous = set_library_threads(1, imported_only=True)
    try:
        with single_threaded():
            yield
    finally:
        restore_library_threads(previous)
        restore_environ(saved_workers)


def _plain(metrics: Mapping[str, Any]) -> dict[str, Any]:
    return {k: (v.item() if hasattr(v, "item") else v) for k, v in metrics.items()}


def run_cell(spec: Mapping[str, Any]) -> dict[str, Any]:
    """Run one cell (:meth:`Cell.spec`) into its folder; the task each worker runs.

    Returns ``{"status": "ok", "metrics": {...}, "error": None}``, or ``status "failed"``
    with the error (``Type: message``; the traceback goes to ``<folder>/error.txt``): an
    exception in a cell never reaches the scheduler, so the other cells go on.
    """
    folder = Path(spec["folder"])
    (folder / ERROR_FILE).unlink(missing_ok=True)
    (folder / LOG_FILE).unlink(missing_ok=True)
    try:
        resolve(spec["experiment"])  # its imports first, so that torch / cv2 get pinned
        with pinned_threads(), _cell_log(folder):
            metrics = run_experiment(
                spec["experiment"],
                folder,
                quick=spec["quick"],
                seed=spec["seed"],
                overrides=spec["overrides"],
                overwrite=spec["overwrite"],
                **_cell_options(spec["experiment"]),
            )
        return {"status": "ok", "metrics": _plain(metrics), "error": None}
    except Exception as exc:
        _write_error(folder, traceback.format_exc())
        return {"status": "failed", "metrics": {}, "error": f"{type(exc).__name__}: {exc}"}


@contextlib.contextmanager
def _cell_log(folder: Path) -> Iterator[None]:
    """labkit's log records of a cell go to its folder's :data:`LOG_FILE` (written after the
    run), not to the console of the process running it: a notebook's serial sweep would
    otherwise repeat every rejected ICP refinement of every seed."""
    records: list[logging.LogRecord] = []

    class _Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            records.append(record)

    root = logging.getLogger("labkit")
    handler, propagate = _Keep(logging.INFO), root.propagate
    root.addHandler(handler)
    root.propagate = False
    try:
        yield
    finally:
        root.removeHandler(handler)
        root.propagate = propagate
        if records and folder.is_dir():
            fmt = logging.Formatter("%(levelname)s %(name)s: %(message)s")
            atomic_write_text(folder / LOG_FILE, "".join(fmt.format(r) + "\n" for r in records))


def _cell_options(experiment: str) -> dict[str, Any]:
    """A cell keeps its numbers: a scan saves no raw frames (a killed cell runs again from
    scratch) and writes no figures, clouds or meshes."""
    return {"save_frames": False, "figures": False} if experiment in SCAN_EXPERIMENTS else {}


def _write_error(folder: Path, text: str) -> None:
    try:
        folder.mkdir(parents=True, exist_ok=True)
        atomic_write_text(folder / ERROR_FILE, text)
    except OSError as exc:  # the error stays in the table either way
        log.warning("could not write %s: %s", folder / ERROR_FILE, exc)


def _previous(cell: Cell) -> tuple[CellOutcome | None, bool]:
    """``(outcome, used)``: the cell's complete earlier run with the same config hash (None
    when there is none) and whether its folder holds a run at all (to be overwritten)."""
    record_path, metrics_path = cell.folder / "run.json", cell.folder / "metrics.json"
    used = record_path.is_file() or metrics_path.is_file()
    try:
        record = json.loads(record_path.read_text())
        same = (
            record.get("status") == "ok"
            and record.get("experiment") == cell.experiment
            and config_hash(record["experiment"], record["config"]) == cell.config_hash
            and record.get("code_sha256") == code_hash()  # not a result of older code
        )
        if same:
            metrics = json.loads(metrics_path.read_text())
            return CellOutcome(cell, "skipped", metrics), used
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        pass
    return None, used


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


# --------------------------------------------------------------------------------------------
# Tables
# --------------------------------------------------------------------------------------------


def cells_table(outcomes: Iterable[CellOutcome], grid_keys: Iterable[str]):
    """The long-form table of a sweep: a row per cell and numeric metric (see the module);
    a failed cell is one row with ``status "failed"``, its ``error`` and no value.

    Grid values are shown as given (lists and tables in TOML spelling); booleans and
    strings of a cell's metrics are labels, not measurements, and are left out.
    """
    import pandas as pd

    keys = list(grid_keys)
    rows = []
    for o in outcomes:
        c = o.cell
        label = {k: (c.point[k] if _is_number(c.point[k]) else _label(c.point[k])) for k in keys}
        head = {"experiment": c.experiment, "point": c.slug, "cell": c.name, **label}
        head["seed"] = c.seed
        if o.status == "failed":
            rows.append(
                {
                    **head,
                    "metric": "",
                    "value": math.nan,
                    "status": "failed",
                    "error": o.error or "",
                }
            )
            continue
        for metric, value in o.metrics.items():
            if _is_number(value) and math.isfinite(float(value)):
                rows.append(
                    {**head, "metric": metric, "value": float(value), "status": "ok", "error": ""}
                )
    columns = ["experiment", "point", "cell", *keys, "seed", "metric", "value", "status", "error"]
    table = pd.DataFrame(rows, columns=columns)
    table["value"] = table["value"].astype(float)
    return table


def bootstrap_ci(
    values: Iterable[float],
    confidence: float = 0.95,
    resamples: int = BOOTSTRAP_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of ``values``.

    ``resamples`` resamples of ``len(values)`` values drawn with replacement by
    ``numpy.random.default_rng(seed)`` (the same interval on every run); the interval is
    the ``(1 - confidence) / 2`` and ``(1 + confidence) / 2`` percentiles of their means
    (numpy's linear interpolation). Fewer than two values: ``(nan, nan)`` (one value has no
    spread to resample).
    """
    import numpy as np

    x = np.asarray(list(values), dtype=float)
    if x.size < 2:
        return math.nan, math.nan
    if not 0 < confidence < 1:
        raise ConfigError(f"confidence={confidence!r}: give a fraction in (0, 1), e.g. 0.95")
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, x.size, size=(int(resamples), x.size))].mean(axis=1)
    lo, hi = np.percentile(means, [50 * (1 - confidence), 50 * (1 + confidence)])
    return float(lo), float(hi)


def summarise(table, grid_keys: Iterable[str] = (), **bootstrap: Any):
    """Per grid point and metric of a :func:`cells_table`: ``mean``, ``std`` (ddof 1, NaN for
    one value), ``n``, ``ci_low`` / ``ci_high`` (:func:`bootstrap_ci`, ``bootstrap``
    passed on) and ``n_failed`` (the point's failed cells, which have no metrics)."""
    import pandas as pd

    keys = ["point", *grid_keys]
    ok = table[table["status"] == "ok"]
    failed = table[table["status"] == "failed"].groupby("point")["cell"].nunique()
    rows = []
    for group, frame in ok.groupby([*keys, "metric"], sort=False, dropna=False):
        values = frame["value"].to_numpy(dtype=float)
        lo, hi = bootstrap_ci(values, **bootstrap)
        rows.append(
            {
                **dict(zip([*keys, "metric"], group, strict=True)),
                "mean": float(values.mean()),
                "std": float(values.std(ddof=1)) if values.size > 1 else math.nan,
                "n": int(values.size),
                "ci_low": lo,
                "ci_high": hi,
                "n_failed": int(failed.get(frame["point"].iloc[0], 0)),
            }
        )
    columns = [*keys, "metric", "mean", "std", "n", "ci_low", "ci_high", "n_failed"]
    return pd.DataFrame(rows, columns=columns)


def _manifest(experiment, grid, outcomes, out, **info: Any) -> dict[str, Any]:
    return {
        "experiment": experiment,
        "grid": {k: [_label(v) for v in vs] for k, vs in grid.items()},
        **info,
        "cells": [
            {
                "cell": o.cell.name,
                "point": o.cell.point,
                "seed": o.cell.seed,
                "status": o.status,
                "error": o.error,
                "config_hash": o.cell.config_hash,
                "folder": o.cell.folder.relative_to(out).as_posix(),
            }
            for o in outcomes
        ],
    }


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
        A name of :data:`labkit.experiment.EXPERIMENTS` (``labkit run``'s experiments).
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


# --------------------------------------------------------------------------------------------
# Targets over seeds
# --------------------------------------------------------------------------------------------


def target_intervals(sweep_dirs: Iterable[Path | str]):
    """Each sweep's experiment's ``[targets]`` against the 95 % intervals of its
    ``summary.csv`` (:func:`labkit.results.check_targets_interval`), one table for all:
    ``experiment``, ``point`` (the grid point; one row per point and target) and the
    columns of that function. A sweep folder without ``sweep.json`` / ``summary.csv`` is
    refused with the fix.
    """
    import pandas as pd

    from labkit.results import check_targets_interval, load_targets

    frames = []
    for folder in map(Path, sweep_dirs):
        manifest, summary_csv = folder / "sweep.json", folder / "summary.csv"
        if not manifest.is_file() or not summary_csv.is_file():
            raise ConfigError(
                f"{folder}: no sweep.json / summary.csv; run `python -m labkit sweep "
                f"EXPERIMENT --seeds 0-9 --out {folder}` first"
            )
        experiment = json.loads(manifest.read_text())["experiment"]
        summary = pd.read_csv(summary_csv)
        targets = load_targets(experiment)
        for point, part in summary.groupby("point", sort=False, dropna=False):
            table = check_targets_interval(part, targets).reset_index()
            table.insert(0, "point", "" if pd.isna(point) else str(point))
            table.insert(0, "experiment", experiment)
            frames.append(table)
    columns = ["experiment", "point", "target", "what", "mean", "ci_low", "ci_high", "n",
               "limit", "status", "source"]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=columns)
