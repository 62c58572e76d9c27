"""One cell: an experiment's run in its own folder, its log and its error kept."""

from __future__ import annotations

import contextlib
import json
import logging
import os
import traceback
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from labkit.parallel import (
    restore_environ,
    restore_library_threads,
    set_library_threads,
)
from labkit.runner.experiment import (
    SCAN_EXPERIMENTS,
    atomic_write_text,
    code_hash,
    resolve,
    run_experiment,
)
from labkit.runner.sweep._common import ERROR_FILE, LOG_FILE, Cell, CellOutcome
from labkit.runner.sweep.plan import config_hash

log = logging.getLogger(__name__)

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
