"""labkit.parallel: independent runs on a process pool give the serial run's numbers."""

import os
import subprocess
import sys

import numpy as np
import pytest

from labkit import parallel
from labkit.config import load_config
from labkit.errors import ConfigError
from labkit.scans import experiments as scan_experiments


def _square_and_pid(x: int) -> tuple[int, int, str | None, str | None]:
    return x * x, os.getpid(), os.environ.get("OMP_NUM_THREADS"), os.environ.get(
        "LABKIT_PROGRESS")


def _fails(x: int) -> int:
    if x == 2:
        raise ValueError(f"job {x} failed")
    return x


def test_workers_come_from_the_argument_then_the_environment_then_the_cores(monkeypatch):
    monkeypatch.delenv("LABKIT_WORKERS", raising=False)
    assert parallel.resolve_workers(3) == 3
    assert parallel.resolve_workers(3, jobs=2) == 2  # never more processes than jobs
    assert parallel.resolve_workers() == parallel.available_cores()
    monkeypatch.setenv("LABKIT_WORKERS", "1")
    assert parallel.resolve_workers() == 1
    monkeypatch.setenv("LABKIT_WORKERS", "two")
    with pytest.raises(ConfigError, match="LABKIT_WORKERS='two'"):
        parallel.resolve_workers()
    with pytest.raises(ConfigError, match="workers=0"):
        parallel.resolve_workers(0)


def test_jobs_run_in_worker_processes_in_order_on_one_thread_each(monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "4")
    out = parallel.map_jobs(_square_and_pid, [(k,) for k in range(6)], workers=2)
    assert [r[0] for r in out] == [k * k for k in range(6)]
    assert os.getpid() not in {r[1] for r in out}  # not in this process
    assert {r[2] for r in out} == {"1"}  # BLAS / OpenMP pinned to one thread per worker
    assert {r[3] for r in out} == {"0"}  # no bars in the workers: the parent's counts jobs
    assert os.environ["OMP_NUM_THREADS"] == "4"  # and this process's setting restored
    # one worker: in this process, no pool
    assert {r[1] for r in parallel.map_jobs(_square_and_pid, [(1,), (2,)], workers=1)} == {
        os.getpid()
    }


def test_a_failing_job_raises_its_error_here():
    with pytest.raises(ValueError, match="job 2 failed"):
        parallel.map_jobs(_fails, [(1,), (2,), (3,)], workers=2)


def test_a_study_on_two_workers_gives_the_serial_numbers():
    cfg = load_config(
        "room-scan", quick=True, seed=0, overrides={"width": 64, "height": 48, "gt_samples": 5000}
    )
    serial = scan_experiments.room_step_study(cfg, (120, 180), workers=1, long=True)
    pooled = scan_experiments.room_step_study(cfg, (120, 180), workers=2, long=True)
    timeless = [m for m in serial["metric"].unique() if not m.startswith("time_processing")]
    assert len(serial) == len(pooled) and len(timeless) >= 5
    a = serial[serial["metric"].isin(timeless)].reset_index(drop=True)
    b = pooled[pooled["metric"].isin(timeless)].reset_index(drop=True)
    assert a.equals(b)  # bit-identical: seeds in the jobs, reductions single-threaded


def test_labkit_threads_limits_open3d_torch_and_opencv(monkeypatch):
    import cv2
    import open3d as o3d
    import torch

    before = (o3d.utility.get_max_threads(), torch.get_num_threads(), cv2.getNumThreads())
    monkeypatch.delenv("LABKIT_THREADS", raising=False)
    assert parallel.apply_thread_limit() is None
    try:
        monkeypatch.setenv("LABKIT_THREADS", "1")
        assert parallel.apply_thread_limit() == 1
        assert o3d.utility.get_max_threads() == 1
        assert torch.get_num_threads() == 1
        assert cv2.getNumThreads() == 1
        monkeypatch.setenv("LABKIT_THREADS", "none")
        with pytest.raises(ConfigError, match="LABKIT_THREADS='none'"):
            parallel.apply_thread_limit()
    finally:
        o3d.utility.set_max_threads(before[0])
        torch.set_num_threads(before[1])
        cv2.setNumThreads(before[2])


def test_labkit_threads_reaches_a_torch_imported_later_without_importing_it():
    """A scan notebook does not pay torch's import (seconds) for its thread count: torch,
    imported after the limit, starts on it all the same (OMP_NUM_THREADS set to it)."""
    code = (
        "import sys\n"
        "from labkit import parallel\n"
        "assert parallel.apply_thread_limit() == 1\n"
        "assert 'torch' not in sys.modules\n"
        "import torch\n"
        "print(torch.get_num_threads())\n"
    )
    env = {**os.environ, "LABKIT_THREADS": "1", "OMP_NUM_THREADS": "2"}
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "1"


def test_side_by_side_kernels_get_one_thread_each_unless_told(monkeypatch):
    from labkit.runner import reproduce

    for k in ("LABKIT_THREADS", "LABKIT_WORKERS", *parallel.THREAD_VARIABLES):
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("LABKIT_WORKERS", "2")  # the caller's choice stays
    saved = reproduce._one_thread_each()
    assert os.environ["LABKIT_THREADS"] == "1" and os.environ["OMP_NUM_THREADS"] == "1"
    assert os.environ["LABKIT_WORKERS"] == "2"
    parallel.restore_environ(saved)
    assert "LABKIT_THREADS" not in os.environ and "OMP_NUM_THREADS" not in os.environ
    assert os.environ["LABKIT_WORKERS"] == "2"


def _map_in_child(queue):
    queue.put(parallel.map_jobs(pow, [(2, 3), (3, 2)], workers=2))


def test_map_jobs_in_a_daemonic_process_runs_serially():
    # a Dask worker (or any pool worker) is daemonic and may not start a pool of its own:
    # the depth study swept by `labkit sweep` failed on every cell before this
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    queue = ctx.Queue()
    child = ctx.Process(target=_map_in_child, args=(queue,), daemon=True)
    child.start()
    try:
        assert queue.get(timeout=120) == [8, 9]
    finally:
        child.join(timeout=60)
    assert child.exitcode == 0


def test_thread_map_keeps_the_order_and_follows_the_thread_variables(monkeypatch):
    import threading

    seen = set()

    def work(x):
        seen.add(threading.get_ident())
        return np.sort(np.random.default_rng(x).normal(size=20_000))[:3]

    items = list(range(8))
    serial = [work(x) for x in items]
    monkeypatch.delenv("LABKIT_THREADS", raising=False)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert parallel.thread_count() == parallel.available_cores()
    seen.clear()
    threaded = parallel.thread_map(work, items)
    assert all(np.array_equal(a, b) for a, b in zip(serial, threaded, strict=True))
    # a worker (OMP_NUM_THREADS=1) or a notebook beside another (LABKIT_THREADS=1): serial
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert parallel.thread_count() == 1
    monkeypatch.setenv("LABKIT_THREADS", "3")
    assert parallel.thread_count() == 3  # labkit's own variable first
    monkeypatch.setenv("LABKIT_THREADS", "1")
    seen.clear()
    assert all(
        np.array_equal(a, b) for a, b in zip(serial, parallel.thread_map(work, items), strict=True)
    )
    assert seen == {threading.get_ident()}  # in this thread, no pool
    monkeypatch.setenv("LABKIT_THREADS", "two")
    with pytest.raises(ConfigError, match="LABKIT_THREADS"):
        parallel.thread_map(work, items)
