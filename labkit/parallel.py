"""Independent runs on all cores: an order-preserving process pool whose results equal the
serial run's.

The notebooks' studies run one scan per variant (stops, pan step, rig errors, registration);
the variants share nothing, so :func:`map_jobs` hands them to a pool of worker processes
(``spawn``: a fresh interpreter each, safe beside Open3D's and PyTorch's threads). Each worker
runs its numerical libraries on one thread (BLAS / OpenMP through the environment it starts
with, Open3D through :func:`labkit.determinism.set_deterministic`), so two workers do not
oversubscribe two cores, and the numbers are those of the serial run: the seeds are in the
jobs, and the order-dependent reductions are single-threaded in both (tested).

The number of workers is ``workers=`` where given, else ``LABKIT_WORKERS``, else the cores
this process may run on; one worker (or one job) runs in this process, without a pool.
"""

from __future__ import annotations

import importlib
import logging
import multiprocessing
import os
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from typing import Any

from labkit.errors import ConfigError
from labkit.progress import progress

__all__ = ["available_cores", "resolve_workers", "map_jobs", "thread_count", "thread_map"]

log = logging.getLogger(__name__)

#: thread-count variables of the numerical libraries, set to 1 in every worker
THREAD_VARIABLES = (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "NUMEXPR_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
)


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity where the OS has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - macOS, Windows
        return max(1, os.cpu_count() or 1)


def resolve_workers(workers: int | None = None, jobs: int | None = None) -> int:
    """How many worker processes to use: ``workers``, else ``$LABKIT_WORKERS``, else
    :func:`available_cores`; never more than ``jobs``.

    Raises
    ------
    ConfigError
        ``workers`` (or ``LABKIT_WORKERS``) that is not a positive integer.
    """
    source = "workers"
    if workers is None and os.environ.get("LABKIT_WORKERS", "").strip():
        source, workers = "LABKIT_WORKERS", env_count("LABKIT_WORKERS")
    if workers is None:
        workers = available_cores()
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"{source}={workers!r}: give a positive integer number of processes")
    return min(workers, jobs) if jobs else workers


def _spawnable() -> bool:
    """Whether a spawned worker can prepare this process's ``__main__`` (a script file, a
    Jupyter kernel or an interpreter without one; not code read from stdin)."""
    main_file = getattr(sys.modules.get("__main__"), "__file__", None)
    return main_file is None or os.path.isfile(main_file)


def _worker_init() -> None:
    from labkit.determinism import set_deterministic

    set_deterministic()
    os.environ["LABKIT_PROGRESS"] = "0"  # the parent's bar counts the jobs; none per worker


def map_jobs(
    fn: Callable[..., Any],
    jobs: Sequence[tuple],
    workers: int | None = None,
    desc: str = "jobs",
    unit: str = "job",
) -> list:
    """``[fn(*job) for job in jobs]``, on a pool of :func:`resolve_workers` processes.

    ``fn`` must be importable (a module-level function) and the jobs and results picklable.
    The results come back in the order of ``jobs``; an exception in a job is raised here
    (the other jobs are cancelled). A progress bar (``desc``, ``unit``;
    :func:`labkit.progress.progress`) counts the finished jobs, serial or pooled; the
    workers draw none of their own.
    """
    jobs = list(jobs)
    n = resolve_workers(workers, len(jobs))
    if n > 1 and not _spawnable():
        log.info("__main__ is not a file a worker can import (stdin?): running serially")
        n = 1
    if n > 1 and multiprocessing.current_process().daemon:
        # a daemonic process (a Dask worker's, a pool's) may not start processes of its own
        log.info("map_jobs in a daemonic worker process: running its %d jobs serially", len(jobs))
        n = 1
    if n <= 1:
        return [fn(*job) for job in progress(jobs, desc=desc, unit=unit)]
    saved = {k: os.environ.get(k) for k in THREAD_VARIABLES}
    os.environ.update({k: "1" for k in THREAD_VARIABLES})  # inherited by the workers
    try:
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(n, mp_context=context, initializer=_worker_init) as pool:
            futures = [pool.submit(fn, *job) for job in jobs]
            try:
                return [f.result() for f in progress(futures, desc=desc, unit=unit)]
            except BaseException:
                for f in futures:
                    f.cancel()
                raise
    finally:
        restore_environ(saved)


def restore_environ(saved: dict[str, str | None]) -> None:
    """Put environment variables back as ``saved`` (name -> value, None: unset) recorded."""
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


#: threads per process for Open3D, torch and OpenCV (``labkit reproduce`` sets it to 1 for
#: its kernels when notebooks run side by side; see :func:`apply_thread_limit`)
THREADS_ENV = "LABKIT_THREADS"


def thread_count() -> int:
    """Threads for this process's own per-item work (:func:`thread_map`):
    ``$LABKIT_THREADS`` where set (notebooks side by side: 1), else ``$OMP_NUM_THREADS``
    where set (a pool or Dask worker: 1), else :func:`available_cores`."""
    n = env_count(THREADS_ENV)
    if n is None:
        try:
            n = env_count("OMP_NUM_THREADS")
        except ConfigError:  # not ours to police: OpenMP reads it itself
            n = None
    return n or available_cores()


def thread_map(func: Callable[[Any], Any], items: Sequence[Any]) -> list[Any]:
    """``[func(x) for x in items]`` on :func:`thread_count` threads, results in the order of
    ``items``. For per-item numpy work that releases the GIL (array arithmetic, sorting):
    each item is computed as it would be alone, so the results equal the serial ones."""
    n = min(thread_count(), len(items))
    if n <= 1:
        return [func(x) for x in items]
    with ThreadPoolExecutor(n) as pool:
        return list(pool.map(func, items))


def apply_thread_limit() -> int | None:
    """Limit this process's Open3D (TBB), torch and OpenCV thread pools to
    ``$LABKIT_THREADS`` threads when it is set (a notebook calls this through
    :func:`labkit.runner.experiment.notebook_parameters`); returns the limit, or None when unset.
    torch is limited now when imported already, else through ``OMP_NUM_THREADS`` (set to
    the limit), which it reads when it is imported.

    Two notebooks that each run their libraries on both cores of a 2-core machine take
    turns on them and spin in each other's way; on one thread each they share the machine
    (OpenMP / BLAS read ``OMP_NUM_THREADS`` and the like, which the caller sets as well).
    Per-point work (normals, outlier removal, down-sampling, TSDF) gives the same numbers
    on any number of threads; the order-dependent reductions are single-threaded anyway
    (:mod:`labkit.determinism`).

    Raises
    ------
    ConfigError
        ``LABKIT_THREADS`` that is not a positive integer.
    """
    n = env_count(THREADS_ENV)
    if n is None:
        return None
    import cv2  # noqa: F401  (cheap to import: limited now, as Open3D)
    import open3d as o3d

    o3d.utility.set_max_threads(n)
    if "torch" not in sys.modules:
        # torch is not imported for its thread count (4.4 s of a scan notebook's start on a
        # 2-core VM): imported later, it takes its intra-op count from OMP_NUM_THREADS
        os.environ["OMP_NUM_THREADS"] = str(n)
    set_library_threads(n, imported_only=True)
    return n


def env_count(name: str) -> int | None:
    """The positive integer in environment variable ``name``; None when it is unset or empty.

    Raises
    ------
    ConfigError
        Naming the variable, when it holds anything else.
    """
    text = os.environ.get(name, "").strip()
    if not text:
        return None
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise ConfigError(f"{name}={text!r}: give a positive integer (e.g. {name}=1)")
    return n


def set_library_threads(n: int, *, imported_only: bool = False) -> dict[str, int]:
    """Set torch's and OpenCV's thread pools to ``n`` threads (with ``imported_only``, only
    those this process has imported already); returns their previous counts, for
    :func:`restore_library_threads`. Open3D's limit is set apart
    (``open3d.utility.set_max_threads``, :mod:`labkit.determinism`)."""
    previous: dict[str, int] = {}
    for name in ("torch", "cv2"):
        if imported_only and name not in sys.modules:
            continue
        try:
            module = importlib.import_module(name)
        except ImportError:  # pragma: no cover - both are in environment.txt
            continue
        if name == "torch":
            previous[name] = module.get_num_threads()
            module.set_num_threads(n)
        else:
            previous[name] = module.getNumThreads()
            module.setNumThreads(n)
    return previous


def restore_library_threads(previous: dict[str, int]) -> None:
    """Put back the counts :func:`set_library_threads` returned."""
    for name, n in previous.items():
        module = sys.modules[name]
        if name == "torch":
            module.set_num_threads(n)
        else:
            module.setNumThreads(n)
