"""Sweep throughput on Dask distributed: 1 against N local workers, and the cost of a task.

Runs the same CPU-bound sweep (QUICK calibrations cut to ``--views`` views without
supersampling, ``--cells`` seeds) through :func:`labkit.runner.sweep.run_sweep` on a local
cluster of 1 and of ``--workers`` single-threaded worker processes, each cluster started and
warmed up (labkit imported in every worker) before the clock starts, and prints side by side:

* cells per second on each cluster and their ratio (the parallel speed-up), with the clusters'
  start-up times apart, how many cores the workers got (their CPU seconds over the wall
  time: on a shared machine the second core may be busy with someone else's work) and the CPU
  seconds a cell took on each (a cell that needs more CPU time beside another one is slowed
  by the machine, caches and memory, not by the scheduler);
* that the two sweeps gave identical metrics (run times aside);
* the machine's own ceiling: the same ratio for a pure Python loop (no memory traffic, no
  library) run once in one process and twice in two; on a VM whose two vCPUs share a physical
  core (hyper-threads) this is well under 2x, and no sweep engine can beat it;
* the per-task overhead: the median round trip of a trivial Dask task (submit, run, result)
  on the warm cluster, and what ``labkit run``'s bookkeeping (config, run.json with git state
  and checksums, metrics, targets, tables) adds to a cell beyond the experiment function,
  from a serial sweep (wall time per cell minus the cell's own ``time_total_s``).

    .venv/bin/python experiments/benchmarks/bench_sweep.py [--workers 2] [--cells 8] [--repeats 2]

A benchmark, not a test: the numbers depend on the machine and on what else runs on it.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

from labkit import calibration, parallel
from labkit.runner import benchlog, sweep

NAME, TITLE = "bench_sweep", "labkit sweep on 1 and 2 Dask workers"

EXPERIMENT = calibration.EXPERIMENT


def _noop(k: int) -> int:
    return k


def _warm() -> int:
    import labkit.calibration  # noqa: F401  (the experiment's imports: cv2, the twin)

    return os.getpid()


def _timeless(table):
    keep = ~table["metric"].str.startswith("time_")
    return table[keep].sort_values(["cell", "metric"]).reset_index(drop=True)


def _timed_sweep(scheduler, out: Path, args) -> tuple[float, object]:
    t0 = time.perf_counter()
    result = sweep.run_sweep(
        EXPERIMENT,
        {},
        range(args.cells),
        quick=True,
        scheduler=scheduler,
        out_dir=out,
        progress=False,
        overrides={"views": args.views, "min_views": 3, "supersample": 1},
    )
    return time.perf_counter() - t0, result


def _cpu_s() -> float:
    return time.process_time()


def _on_cluster(n: int, out: Path, args) -> dict:
    """Start a local cluster of ``n`` workers, warm it up, run the sweep and the round trips;
    the workers' CPU seconds during the sweep tell how many cores the machine gave them."""
    t0 = time.perf_counter()
    with sweep.running._client(None, n, n) as client:
        client.run(_warm)
        start_s = time.perf_counter() - t0
        cpu0 = sum(client.run(_cpu_s).values())
        wall_s, result = _timed_sweep(client, out, args)
        cpu_s = sum(client.run(_cpu_s).values()) - cpu0
        trips = []
        for k in range(args.round_trips):
            t1 = time.perf_counter()
            client.submit(_noop, k, pure=False).result()
            trips.append(time.perf_counter() - t1)
    failed = [o.cell.name for o in result.failed]
    if failed:
        raise SystemExit(f"cells failed on {n} worker(s): {failed}")
    return {
        "start_s": start_s,
        "wall_s": wall_s,
        "cpu_s": cpu_s,
        "table": result.table,
        "trip_s": trips,
    }


def _bookkeeping_s(out: Path, args) -> tuple[float, float]:
    """Serial sweep: (wall per cell, wall per cell minus the experiment function's time)."""
    _warm()  # the imports are paid once per process, not per cell
    wall_s, result = _timed_sweep(sweep.SERIAL, out, args)
    inner = [o.metrics["time_total_s"] for o in result.outcomes]
    per_cell = wall_s / len(inner)
    return per_cell, per_cell - statistics.mean(inner)


def _spin(n: int) -> int:
    total = 0
    for i in range(n):
        total += i * i
    return total


def _ceiling(n_procs: int, loops: int = 20_000_000) -> float:
    """Throughput of ``n_procs`` processes over one on a pure Python loop (the machine's
    parallel ceiling for CPU-bound work), best of two tries."""
    import multiprocessing

    ratios = []
    with multiprocessing.get_context("spawn").Pool(n_procs) as pool:
        pool.map(_spin, [1000] * n_procs)  # started
        for _ in range(2):
            t0 = time.perf_counter()
            _spin(loops)
            one = time.perf_counter() - t0
            t0 = time.perf_counter()
            pool.map(_spin, [loops] * n_procs)
            ratios.append(n_procs * one / (time.perf_counter() - t0))
    return max(ratios)


def _report(
    runs: list[dict[int, dict]], per_cell: float, overhead: float, ceiling: float, args
) -> bool:
    n = args.workers
    print(
        f"{args.cells} {EXPERIMENT} cells (QUICK, {args.views} views, supersample 1), "
        f"cores available: {parallel.available_cores()}"
    )
    print(f"{'':28}{'1 worker':>12}{f'{n} workers':>12}{'ratio':>8}")
    for k, run in enumerate(runs, 1):
        rate = {w: args.cells / r["wall_s"] for w, r in run.items()}
        cores = {w: r["cpu_s"] / r["wall_s"] for w, r in run.items()}
        print(f"run {k}: start + warm-up s   {run[1]['start_s']:12.1f}{run[n]['start_s']:12.1f}")
        print(f"       sweep wall s        {run[1]['wall_s']:12.1f}{run[n]['wall_s']:12.1f}")
        print(f"       cells per second    {rate[1]:12.3f}{rate[n]:12.3f}{rate[n] / rate[1]:7.2f}x")
        print(f"       cores the workers got{cores[1]:11.2f}{cores[n]:12.2f}")
        cpu = {w: r["cpu_s"] / args.cells for w, r in run.items()}
        print(f"       CPU s per cell      {cpu[1]:12.2f}{cpu[n]:12.2f}{cpu[n] / cpu[1]:7.2f}x")
    print(
        f"machine ceiling: {n} processes of a pure Python loop run {ceiling:.2f}x the "
        f"throughput of one (best of two), the sweep's best "
        f"{max(args.cells / r[n]['wall_s'] / (args.cells / r[1]['wall_s']) for r in runs):.2f}x"
    )
    trips = [t * 1e3 for run in runs for r in run.values() for t in r["trip_s"]]
    print(
        f"trivial task round trip {statistics.median(trips):.2f} ms median "
        f"({len(trips)} sequential submit + result on the warm clusters)"
    )
    print(
        f"serial cell {per_cell:.2f} s, of which labkit run's bookkeeping "
        f"{overhead * 1e3:.0f} ms (wall minus the experiment's time_total_s)"
    )
    first = _timeless(runs[0][1]["table"])
    same = all(_timeless(r["table"]).equals(first) for run in runs for r in run.values())
    print(f"identical metrics on 1 and {n} workers: {same}")
    print(f"load average: {os.getloadavg()[0]:.2f}")
    return same


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--cells", type=int, default=8, help="cells (seeds) of the sweep")
    p.add_argument("--views", type=int, default=5, help="chessboard views per cell")
    p.add_argument("--round-trips", type=int, default=50)
    p.add_argument("--repeats", type=int, default=1, help="1 / N worker runs, alternated")
    args = p.parse_args(argv)
    runs = []
    with tempfile.TemporaryDirectory(prefix="bench_sweep_") as tmp:
        for k in range(args.repeats):
            runs.append(
                {n: _on_cluster(n, Path(tmp) / f"r{k}w{n}", args) for n in (1, args.workers)}
            )
        per_cell, overhead = _bookkeeping_s(Path(tmp) / "serial", args)
    ceiling = _ceiling(args.workers)
    return 0 if _report(runs, per_cell, overhead, ceiling, args) else 1


if __name__ == "__main__":
    raise SystemExit(benchlog.run_main(NAME, TITLE, main))
