"""Execute the numbered notebooks with papermill (``python -m labkit reproduce``).

Each ``notebooks/NN_name.ipynb`` runs in the ``labkit`` Jupyter kernel (registered for the
project's virtual environment by the set-up) with the parameters ``QUICK``, ``OUT_DIR`` and
``SEED`` injected into its ``parameters`` cell. Executed copies go to
``reports/notebooks/``, figures and tables to ``reports/figures/NN_name/`` (what an earlier
run left there is removed first), and the run ends with ``reports/index.html``
(:mod:`labkit.runner.report`), which links them all. A notebook that stops on a
:class:`~labkit.errors.DatasetNotFoundError` is reported as skipped with that message.

Notebooks are independent (each writes only its own folder), so they run two at a time on a
2-core machine (``--jobs``, ``LABKIT_NOTEBOOK_JOBS``; :func:`resolve_jobs`), the longest of
the previous run first, each on one thread (:func:`_one_thread_each`: two kernels that each
spread over both cores spin in each other's way). What a notebook computes does not depend on
it; the times it measures (processing seconds, per-model inference) do, since another
notebook shares the CPU: ``--jobs 1`` gives each notebook the machine to itself.

The simulated camera's render cache is on for these runs: :func:`reproduce` sets
``LABKIT_RENDER_CACHE`` (inherited by the kernels) to ``~/.cache/labkit/renders``
(``$XDG_CACHE_HOME/labkit/renders`` when that is set) unless it is set already, so frames
rendered by an earlier run or another notebook are read back (bit-identical) instead of
rendered again. ``LABKIT_RENDER_CACHE=off python -m labkit reproduce`` turns it off,
``LABKIT_RENDER_CACHE=/some/folder`` moves it, ``LABKIT_RENDER_CACHE_MAX_GB`` bounds it
(default 12 GB); see :func:`labkit.devices.sim.default_renderer`. Everywhere else (tests,
``labkit run``, a notebook opened by hand) the cache is off unless the variable is set.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import time
from pathlib import Path
from typing import Any

from labkit.atomic import atomic_write_text
from labkit.errors import ConfigError
from labkit.runner.experiment import REPO_ROOT

NOTEBOOK_DIR = REPO_ROOT / "notebooks"
REPORTS_DIR = REPO_ROOT / "reports"
KERNEL_NAME = "labkit"
RENDER_CACHE_ENV = "LABKIT_RENDER_CACHE"


@dataclasses.dataclass
class NotebookResult:
    name: str
    status: str  # "ok", "skipped" or "failed"
    seconds: float
    figures: int
    message: str = ""

    def summary(self) -> str:
        head = f"{self.name}: {self.status} in {self.seconds:.1f} s, {self.figures} figure(s)"
        return head + (f" - {self.message}" if self.message else "")


def notebooks(directory: Path = NOTEBOOK_DIR) -> list[Path]:
    return sorted(directory.glob("[0-9][0-9]_*.ipynb"))


class _FrontendNotices(logging.Filter):
    """Drops nbclient's notice that no frontend handles the comm Dash opens in every kernel.

    ``import open3d`` imports Dash (Open3D's plotly viewer), and Dash opens a ``dash`` comm
    whenever it finds IPython, for JupyterLab's Dash extension. papermill's client is not a
    JupyterLab, so it printed "No handler found for comm target 'dash'" for every notebook,
    a warning about nothing the notebook does. Any other record passes."""

    def filter(self, record: logging.LogRecord) -> bool:
        return record.getMessage() != "No handler found for comm target 'dash'"


def quiet_frontend_notices() -> None:
    """Install :class:`_FrontendNotices` on papermill's logger (once)."""
    log = logging.getLogger("papermill")
    if not any(isinstance(f, _FrontendNotices) for f in log.filters):
        log.addFilter(_FrontendNotices())


def _kernel_manager_options() -> dict[str, Any]:
    """papermill's ``kernel_manager_class``: :class:`_QuietShutdownKernelManager`, which

    - gives the kernel CurveZMQ keys where its kernelspec supports them (ipykernel 7.3 and
      later warn on every start over plain TCP: "Kernel is running over TCP without
      encryption"; nothing changes where this jupyter_client has no transport encryption);
    - sends no interrupt before the shutdown request of a kernel that finished its notebook.
      jupyter_client interrupts (SIGINT) every kernel it shuts down, to stop a busy one; a
      kernel that is handling a message at that moment logs "KeyboardInterrupt caught in
      kernel." to the terminal of a run that went well. A kernel that does not stop within
      ``shutdown_wait_time`` is still terminated and then killed.
    """
    from jupyter_client.manager import AsyncKernelManager
    from traitlets import default

    encryption = "transport_encryption" in AsyncKernelManager.class_trait_names()

    class _QuietShutdownKernelManager(AsyncKernelManager):
        async def _async_interrupt_kernel(self) -> None:
            if self.shutting_down:
                return
            await super()._async_interrupt_kernel()

        if encryption:

            @default("transport_encryption")
            def _default_transport_encryption(self) -> str:
                return "auto"

    return {"kernel_manager_class": _QuietShutdownKernelManager}


def kernel_name() -> str:
    """The ``labkit`` kernel when registered, else the current environment's ``python3``."""
    from jupyter_client.kernelspec import KernelSpecManager

    specs = KernelSpecManager().find_kernel_specs()
    return KERNEL_NAME if KERNEL_NAME in specs else "python3"


#: what a notebook run writes into its figures folder (and what a new run removes first)
OUTPUT_SUFFIXES = (".png", ".csv", ".json", ".ply", ".stl", ".npz", ".md")


def clear_outputs(out_dir: Path) -> None:
    """Remove the files an earlier run of a notebook left in ``out_dir`` (only files with
    :data:`OUTPUT_SUFFIXES`, only at its top level), so that the report lists this run's
    figures and tables and none that a changed notebook no longer makes."""
    if not out_dir.is_dir():
        return
    for p in out_dir.iterdir():
        if p.is_file() and p.suffix.lower() in OUTPUT_SUFFIXES:
            p.unlink()


def execute(
    path: Path,
    out_notebook: Path,
    out_dir: Path,
    *,
    quick: bool,
    seed: int = 0,
    seeds: int | None = None,
    timeout_s: int | None = None,
) -> NotebookResult:
    """Execute one notebook; failures are returned as results, skips recognised. ``seeds``:
    the ``SEEDS`` parameter of a notebook that has one (its studies over seeds,
    :mod:`labkit.runner.seed_studies`); None leaves the notebook's default."""
    import papermill as pm

    quiet_frontend_notices()
    clear_outputs(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    out_notebook.parent.mkdir(parents=True, exist_ok=True)
    # the kernel runs in the notebook's folder: a relative LABKIT_DATA must not change meaning
    roots = os.environ.get("LABKIT_DATA", "")
    if roots:
        os.environ["LABKIT_DATA"] = os.pathsep.join(
            str(Path(p).expanduser().resolve()) for p in roots.split(os.pathsep) if p
        )
    t0 = time.perf_counter()
    status, message = "ok", ""
    # a papermill kernel is never an interactive JupyterLab one, even when `labkit reproduce`
    # runs from a JupyterLab terminal or cell (whose JPY_SESSION_NAME the kernel would inherit:
    # progress bars and trame views are for a person at the notebook)
    session = os.environ.pop("JPY_SESSION_NAME", None)
    parameters = {"QUICK": bool(quick), "OUT_DIR": str(out_dir), "SEED": int(seed)}
    if seeds is not None and "SEEDS" in notebook_parameter_names(path):
        parameters["SEEDS"] = int(seeds)
    if timeout_s is None:  # a cell's limit: 30 minutes a seed of its studies
        timeout_s = CELL_TIMEOUT_S * max(1, int(parameters.get("SEEDS", 1)))
    try:
        pm.execute_notebook(
            str(path),
            str(out_notebook),
            parameters=parameters,
            kernel_name=kernel_name(),
            language="python",
            cwd=str(path.parent),
            progress_bar=False,
            execution_timeout=timeout_s,
            **_kernel_manager_options(),
        )
    except pm.PapermillExecutionError as exc:
        if exc.ename == "DatasetNotFoundError":
            status, message = "skipped", exc.evalue
        else:
            status, message = "failed", f"{exc.ename}: {exc.evalue} (cell {exc.exec_count})"
    finally:
        if session is not None:
            os.environ["JPY_SESSION_NAME"] = session
    figures = len(list(out_dir.glob("*.png")))  # the notebook's own (not its sweeps' cells)
    return NotebookResult(path.stem, status, time.perf_counter() - t0, figures, message)


def default_render_cache() -> Path:
    """``$XDG_CACHE_HOME/labkit/renders``, or ``~/.cache/labkit/renders``."""
    base = os.environ.get("XDG_CACHE_HOME", "").strip()
    root = Path(base).expanduser() if base else Path.home() / ".cache"
    return root / "labkit" / "renders"


def _render_cache_env() -> str:
    """Turn the render cache on for the kernels unless ``LABKIT_RENDER_CACHE`` is set
    (to a folder or to off); returns the line to print about it."""
    from labkit.devices.sim import RENDER_CACHE_OFF

    value = os.environ.get(RENDER_CACHE_ENV)
    if value is None:
        folder = default_render_cache()
        os.environ[RENDER_CACHE_ENV] = str(folder)
    elif value.strip().lower() in RENDER_CACHE_OFF:
        return f"render cache: off ({RENDER_CACHE_ENV}={value!r})"
    else:  # the kernels run in the notebooks' folder: a relative path must not move
        folder = Path(value.strip()).expanduser().resolve()
        os.environ[RENDER_CACHE_ENV] = str(folder)
    return (
        f"render cache: {folder} (frames rendered before are read back; "
        f"{RENDER_CACHE_ENV}=off turns it off)"
    )


#: the longest a notebook cell may run (per seed of its studies), seconds
CELL_TIMEOUT_S = 1800


def notebook_parameter_names(path: Path) -> set[str]:
    """The names assigned in a notebook's ``parameters`` cell."""
    import ast

    nb = json.loads(Path(path).read_text(encoding="utf-8"))
    for cell in nb.get("cells", []):
        if "parameters" in cell.get("metadata", {}).get("tags", []):
            tree = ast.parse("".join(cell.get("source", [])))
            return {t.id for node in tree.body if isinstance(node, ast.Assign)
                    for t in node.targets if isinstance(t, ast.Name)}
    return set()


def reproduce(
    *,
    quick: bool = False,
    only: list[str] | None = None,
    seed: int = 0,
    seeds: int | None = None,
    reports: Path = REPORTS_DIR,
    jobs: int | None = None,
) -> list[NotebookResult]:
    """Execute every notebook (or those whose name contains one of ``only``), ``jobs`` at a
    time (default: one per core, at most :data:`MAX_JOBS`; :func:`resolve_jobs`). ``seeds``:
    the notebooks' studies over that many seeds from ``seed`` (``SEEDS``; None: the
    notebooks' default, 2 in QUICK mode and 1 in full mode).

    The render cache is on unless ``LABKIT_RENDER_CACHE`` says otherwise (module docstring);
    the variable is restored afterwards.
    """
    saved = os.environ.get(RENDER_CACHE_ENV)
    try:
        print(_render_cache_env(), flush=True)
        if seeds is not None and (isinstance(seeds, bool) or not isinstance(seeds, int)
                                  or seeds < 1):
            raise ConfigError(f"--seeds {seeds!r}: give a positive number of seeds, e.g. 10")
        return _reproduce(
            quick=quick, only=only, seed=seed, seeds=seeds, reports=reports,
            jobs=resolve_jobs(jobs),
        )
    finally:
        if saved is None:
            os.environ.pop(RENDER_CACHE_ENV, None)
        else:
            os.environ[RENDER_CACHE_ENV] = saved


#: notebooks executed at once by default (one per core up to this)
MAX_JOBS = 2
JOBS_ENV = "LABKIT_NOTEBOOK_JOBS"


def resolve_jobs(jobs: int | None = None) -> int:
    """How many notebooks run at once: ``jobs``, else ``LABKIT_NOTEBOOK_JOBS``, else one per
    core (:func:`labkit.parallel.available_cores`) up to :data:`MAX_JOBS`."""
    from labkit.errors import ConfigError
    from labkit.parallel import available_cores, env_count

    if jobs is None:
        jobs = env_count(JOBS_ENV) or min(MAX_JOBS, available_cores())
    if int(jobs) < 1:
        raise ConfigError(f"jobs={jobs!r}: at least one notebook at a time (--jobs 1: serial)")
    return int(jobs)


#: seconds each notebook took in a full run one at a time (2026-12-18, 2-core CPU): only the
#: order in which a first run starts them, before a ``summary.json`` of its own exists (on a
#: fresh clone in file order, the depth study started last and ran alone at the end: 493 s
#: against 449 s longest first)
TYPICAL_SECONDS = {
    "04_depth_study": 165.3,
    "03_mobile_scan": 152.8,
    "02_room_scan": 129.2,
    "01_figure_scan": 106.3,
    "06_depth_real": 29.6,
    "00_calibration": 19.4,
    "05_real_sequence": 12.9,
    "00_rgbd_basics": 6.2,
}


def longest_first(paths: list[Path], reports: Path) -> list[Path]:
    """``paths`` in the order to start them when several run at once: the longest first by
    the run times of the previous run in ``reports/summary.json``, or by
    :data:`TYPICAL_SECONDS` when there is none (a notebook neither lists counts as the
    longest; ties keep their own order)."""
    try:
        previous = {
            r["name"]: float(r["seconds"])
            for r in json.loads((reports / "summary.json").read_text())
        }
    except (OSError, ValueError, KeyError, TypeError):
        previous = TYPICAL_SECONDS
    rank = {p: previous.get(p.stem, float("inf")) for p in paths}
    return sorted(paths, key=lambda p: -rank[p])


def _one_thread_each() -> dict[str, str | None]:
    """Environment for kernels that run side by side: one thread each for Open3D, torch,
    OpenCV (``LABKIT_THREADS``, :func:`labkit.parallel.apply_thread_limit`), OpenMP and
    BLAS, and one process for the studies' pools (``LABKIT_WORKERS``), unless the caller
    set them; returns what to restore."""
    from labkit.parallel import THREAD_VARIABLES, THREADS_ENV

    names = (THREADS_ENV, "LABKIT_WORKERS", *THREAD_VARIABLES)
    saved = {k: os.environ.get(k) for k in names}
    for k in names:
        os.environ.setdefault(k, "1")
    return saved


def _execute_all(
    paths: list[Path], reports: Path, *, quick: bool, seed: int, jobs: int,
    seeds: int | None = None,
) -> list[NotebookResult]:
    """Every notebook of ``paths`` through :func:`execute`; with ``jobs > 1`` on a pool of
    ``spawn`` processes (each notebook has its own kernel process either way, and its own
    figures folder), longest first. The results come back in the order of ``paths``."""
    from concurrent.futures import ProcessPoolExecutor, as_completed

    from tqdm import tqdm

    def args(path: Path) -> tuple:
        return (path, reports / "notebooks" / path.name, reports / "figures" / path.stem)

    kw = {"quick": quick, "seed": seed, "seeds": seeds}
    bar = tqdm(total=len(paths), desc="notebooks", unit="nb")
    done: dict[Path, NotebookResult] = {}
    if jobs <= 1 or len(paths) <= 1:
        for path in paths:
            bar.set_postfix_str(path.stem)
            done[path] = execute(*args(path), **kw)
            tqdm.write(done[path].summary())
            bar.update()
    else:
        import multiprocessing

        from labkit.parallel import restore_environ

        ctx = multiprocessing.get_context("spawn")
        saved = _one_thread_each()
        try:
            with ProcessPoolExecutor(min(jobs, len(paths)), mp_context=ctx) as pool:
                running = {
                    pool.submit(execute, *args(p), **kw): p
                    for p in longest_first(paths, reports)
                }
                for fut in as_completed(running):
                    done[running[fut]] = fut.result()
                    tqdm.write(done[running[fut]].summary())
                    bar.update()
        finally:
            restore_environ(saved)
    bar.close()
    return [done[p] for p in paths]


def _reproduce(
    *, quick: bool, only: list[str] | None, seed: int, reports: Path, jobs: int = 1,
    seeds: int | None = None,
) -> list[NotebookResult]:
    every = notebooks()
    if not every:
        raise ConfigError(f"no notebooks NN_*.ipynb in {NOTEBOOK_DIR}")
    unmatched = [o for o in only or () if not any(o in p.stem for p in every)]
    if unmatched:  # before anything is written: the last report stays as it was
        raise ConfigError(
            f"--only {' '.join(unmatched)}: no notebook's name contains "
            f"{' or '.join(map(repr, unmatched))}; notebooks: {', '.join(p.stem for p in every)}"
        )
    paths = [p for p in every if not only or any(o in p.stem for o in only)]
    t0 = time.perf_counter()
    print(f"notebooks: {len(paths)}, {jobs} at a time", flush=True)
    results = _execute_all(paths, reports, quick=quick, seed=seed, jobs=jobs, seeds=seeds)
    wall = time.perf_counter() - t0
    print(f"all notebooks: {wall:.1f} s ({jobs} at a time)", flush=True)
    atomic_write_text(
        reports / "summary.json",
        json.dumps([dataclasses.asdict(r) for r in results], indent=2) + "\n",
    )
    from labkit.runner.report import write_report

    report = write_report(results, reports, quick=quick, seed=seed, jobs=jobs, wall_s=wall)
    print(f"report: {report}", flush=True)
    return results
