"""labkit.parallel: independent runs on a process pool give the serial run's numbers."""

import os

import pytest

from labkit import parallel, scan_experiments
from labkit.errors import ConfigError
from labkit.experiment import load_config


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
