"""A notebook study on one process and on a pool of workers, side by side in one run.

Runs the figure scan's fragmentation variants (:func:`labkit.scans.experiments.figure_variants`,
QUICK config unless ``--full``) serially and on ``--workers`` processes
(:func:`labkit.parallel.map_jobs`), checks that the two tables are identical (processing
times aside) and prints both wall times, their ratio and the pool's start-up overhead (a pool
of trivial jobs).

    .venv/bin/python experiments/benchmarks/bench_parallel_studies.py [--workers 2] [--full]
"""

from __future__ import annotations

import argparse
import os
import time

from labkit import parallel
from labkit.config import load_config
from labkit.runner import benchlog
from labkit.scans import experiments as scan_experiments

NAME, TITLE = "bench_parallel_studies", "A seed study serial and on a worker pool"

VARIANTS = {
    "study: 6 stops": {},
    "radius 25 mm off": {"radius_error_m": 0.025},
    "radius 25 mm off + ICP": {"radius_error_m": 0.025, "icp": True},
    "12 stops": {"stops": 12},
}


def _noop(k: int) -> int:
    return k


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--full", action="store_true", help="the full-resolution config")
    args = p.parse_args(argv)
    figure = scan_experiments.FIGURE_SCAN.experiment
    config = {**load_config(figure, quick=not args.full, seed=0), "mesh": False}
    t0 = time.perf_counter()
    parallel.map_jobs(_noop, [(k,) for k in range(args.workers)], workers=args.workers)
    overhead = time.perf_counter() - t0
    times, tables = {}, {}
    for n in (1, args.workers):
        t0 = time.perf_counter()
        tables[n] = scan_experiments.figure_variants(config, VARIANTS, workers=n)
        times[n] = time.perf_counter() - t0
    cols = [c for c in tables[1].columns if not c.startswith("time_")]
    same = tables[1][cols].equals(tables[args.workers][cols])
    print(f"{len(VARIANTS)} figure-scan variants, cores available: {parallel.available_cores()}")
    print(f"  serial          {times[1]:7.1f} s")
    print(f"  {args.workers} workers       {times[args.workers]:7.1f} s")
    print(f"  ratio           {times[1] / times[args.workers]:7.2f} x  (serial / pooled)")
    print(f"  pool start-up   {overhead:7.1f} s  ({args.workers} workers, trivial jobs)")
    print(f"  identical numbers: {same}")
    print(f"  load average: {os.getloadavg()[0]:.2f}")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(benchlog.run_main(NAME, TITLE, main))
