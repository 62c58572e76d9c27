"""Time the test suite as `make test` runs it (and, with --fast, as `make test-fast` does).

Run: ``.venv/bin/python experiments/benchmarks/bench_test_suite.py [--fast] [--cov] [--record]``.
Runs pytest in a child process (one xdist worker per core, a file's tests on one worker) and
prints its wall time, the CPU time of it and its children, the tests' outcome, the slowest
tests and, with ``--cov``, the line coverage of ``labkit/`` measured in the pytest processes
(notebook kernels and Dask workers are separate processes and are not measured). The target
is a property of the machine as much as of labkit: state it against a baseline measured on
the same machine (``git stash``, or a clean clone of the earlier commit).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from labkit.runner import benchlog

NAME, TITLE = "bench_test_suite", "The test suite (make test, make test-fast)"
ROOT = Path(__file__).resolve().parents[2]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--fast", action="store_true", help='the unit tests only (-m "not slow")')
    p.add_argument("--cov", action="store_true", help="line coverage of labkit/ (pytest-cov)")
    p.add_argument("--slowest", type=int, default=12, help="slowest tests listed")
    args = p.parse_args(argv)
    cmd = [sys.executable, "-m", "pytest", "-q", "-ra", "-n", "auto", "--dist", "loadfile",
           f"--durations={args.slowest}", "-p", "no:cacheprovider"]
    if args.fast:
        cmd += ["-m", "not slow"]
    with tempfile.TemporaryDirectory(prefix="bench_suite_") as tmp:
        cov_json = Path(tmp) / "coverage.json"
        if args.cov:
            cmd += ["--cov=labkit", "--cov-report=", f"--cov-report=json:{cov_json}"]
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        coverage = None
        if args.cov and cov_json.exists():
            coverage = json.loads(cov_json.read_text())["totals"]
    out = proc.stdout.splitlines()
    summary = next((line for line in reversed(out) if re.search(r"\d+ (passed|failed)", line)),
                   "(no summary line)")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    label = "make test-fast" if args.fast else "make test"
    print(f"{label}: {wall:.1f} s of pytest ({wall / 60:.1f} min) on {os.cpu_count()} cores, "
          f"{cpu / 60:.1f} CPU minutes; {summary.strip('= ')}")
    if coverage is not None:
        print(f"line coverage of labkit/ in the pytest processes: "
              f"{coverage['percent_covered']:.1f} % ({coverage['covered_lines']} of "
              f"{coverage['num_statements']} statements)")
    slow = [line for line in out if re.match(r"^\d+\.\d+s (call|setup|teardown)", line)]
    if slow:
        print(f"slowest {len(slow)}:")
        for line in slow:
            print(f"  {line}")
    print(f"load average (1 min) at the end: {os.getloadavg()[0]:.2f}")
    if proc.returncode != 0:
        print(proc.stdout[-3000:] + proc.stderr[-2000:], file=sys.stderr)
    return proc.returncode


if __name__ == "__main__":
    raise SystemExit(benchlog.run_main(NAME, TITLE, main))
