"""labkit.runner.sweep: (grid point, seed) cells of a real experiment on Dask distributed give the
serial run's metrics; a killed sweep resumes; failures are recorded; intervals are right.

The cells are QUICK calibrations cut down to 4-5 views without supersampling (about 2 s each),
the cheapest real experiment; the cluster tests share one serial reference sweep.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from labkit.cli import main
from labkit.errors import ConfigError
from labkit.runner import sweep
from labkit.runner.experiment import code_hash

EXPERIMENT = "calibration"
FIXED = {"supersample": 1, "min_views": 3}
GRID = {"views": [4, 5]}
SEEDS = [0, 1]
CELLS = ["views=4/seed-0", "views=4/seed-1", "views=5/seed-0", "views=5/seed-1"]


def _sweep(out: Path, **kw):
    kw.setdefault("seeds", SEEDS)
    kw.setdefault("grid", GRID)
    kw.setdefault("overrides", FIXED)
    return sweep.run_sweep(
        EXPERIMENT,
        kw.pop("grid"),
        kw.pop("seeds"),
        quick=True,
        out_dir=out,
        progress=False,
        **kw,
    )


def _timeless(table: pd.DataFrame) -> pd.DataFrame:
    """The table without the run times (the only numbers that differ between two runs)."""
    keep = ~table["metric"].str.startswith("time_")
    return table[keep].sort_values(["cell", "metric"]).reset_index(drop=True)


def _wait_for(check, what: str, timeout_s: float = 120.0, proc=None):
    """Poll ``check()`` until it returns something truthy (a file appeared, a status
    changed); fail after ``timeout_s`` or when ``proc`` exits first."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        found = check()
        if found:
            return found
        if proc is not None and proc.poll() is not None:
            pytest.fail(f"{what}: the process exited first (rc {proc.returncode})")
        time.sleep(0.02)
    pytest.fail(f"{what}: not within {timeout_s} s")


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    """The 2 x 2 sweep (views 4, 5 x seeds 0, 1) in this process, one cell after another."""
    return _sweep(tmp_path_factory.mktemp("serial"), scheduler="serial")


def _stop(proc: subprocess.Popen) -> None:
    """Stop a process this test started (its own session): SIGTERM, then SIGKILL."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)


@pytest.fixture
def dask_cluster(tmp_path):
    """A ``dask scheduler`` on 127.0.0.1 (a port the OS picks, read from its scheduler file)
    and a ``dask worker`` of two single-threaded processes, stopped afterwards."""
    dask = str(Path(sys.executable).with_name("dask"))
    info = tmp_path / "scheduler.json"
    logs = [open(tmp_path / f"{n}.log", "w") for n in ("scheduler", "worker")]  # noqa: SIM115
    procs = []
    try:
        procs.append(
            subprocess.Popen(
                [
                    dask,
                    "scheduler",
                    "--host",
                    "127.0.0.1",
                    "--port",
                    "0",
                    "--no-dashboard",
                    "--scheduler-file",
                    str(info),
                ],
                stdout=logs[0],
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        )
        text = _wait_for(
            lambda: info.is_file() and info.read_text(), "scheduler file", proc=procs[0]
        )
        address = json.loads(text)["address"]
        procs.append(
            subprocess.Popen(
                [
                    dask,
                    "worker",
                    address,
                    "--nworkers",
                    "2",
                    "--nthreads",
                    "1",
                    "--no-dashboard",
                    "--host",
                    "127.0.0.1",
                    "--death-timeout",
                    "60",
                ],
                stdout=logs[1],
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        )
        yield address
    finally:
        for proc in reversed(procs):
            _stop(proc)
        for log in logs:
            log.close()


def test_the_serial_sweep_writes_a_run_folder_per_cell_and_the_tables(serial):
    assert [o.cell.name for o in serial.outcomes] == CELLS
    assert {o.status for o in serial.outcomes} == {"ok"}
    for o in serial.outcomes:
        record = json.loads((o.cell.folder / "run.json").read_text())
        assert record["status"] == "ok" and record["seed"] == o.cell.seed
        assert record["config"]["views"] == o.cell.point["views"]
        assert sweep.config_hash(EXPERIMENT, record["config"]) == o.cell.config_hash
    table = serial.table
    assert list(table.columns) == [
        "experiment",
        "point",
        "cell",
        "views",
        "seed",
        "metric",
        "value",
        "status",
        "error",
    ]
    rms = table[table["metric"] == "rms_px"]
    assert rms["cell"].tolist() == CELLS and (rms["value"] > 0).all()
    assert len(set(rms["value"])) == 4  # every cell its own numbers (views and seeds matter)
    pd.testing.assert_frame_equal(pd.read_parquet(serial.out_dir / "results.parquet"), table)
    summary = pd.read_csv(serial.out_dir / "summary.csv")
    row = summary[(summary["point"] == "views=4") & (summary["metric"] == "rms_px")].iloc[0]
    values = rms[rms["views"] == 4]["value"]
    assert row["n"] == 2 and row["mean"] == pytest.approx(values.mean())
    assert row["ci_low"] == pytest.approx(values.min()) and row["ci_high"] == pytest.approx(
        values.max()
    )  # two values: the bootstrap means are a, (a + b) / 2 or b
    manifest = json.loads((serial.out_dir / "sweep.json").read_text())
    assert manifest["ran_on"] == "serial" and len(manifest["cells"]) == 4


def test_a_2x2_sweep_on_a_two_worker_local_cluster_gives_the_serial_metrics(serial, tmp_path):
    events = []
    result = _sweep(tmp_path, workers=2, on_cell=events.append)
    assert sorted(e.cell.name for e in events) == CELLS
    assert {e.status for e in events} == {"ok"}
    pd.testing.assert_frame_equal(_timeless(result.table), _timeless(serial.table))
    assert json.loads((tmp_path / "sweep.json").read_text())["ran_on"].startswith("LocalCluster")


def _worker_threads() -> tuple:
    import cv2
    import open3d as o3d

    with sweep.pinned_threads():
        threads = cv2.getNumThreads(), int(o3d.utility.get_max_threads())
    env = os.environ.get("OMP_NUM_THREADS"), os.environ.get("MALLOC_TRIM_THRESHOLD_")
    return os.getpid(), *env, *threads


def test_the_local_cluster_has_one_single_threaded_process_per_worker(monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "4")
    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_", raising=False)
    with sweep.running._client(None, 2, 2) as client:
        found = client.run(_worker_threads)
    assert len(found) == 2 and len({v[0] for v in found.values()}) == 2
    # OMP / BLAS on one thread, glibc's malloc left adaptive, OpenCV and Open3D on one thread
    assert all(v[0] != os.getpid() and v[1:] == ("1", None, 1, 1) for v in found.values())
    assert os.environ["OMP_NUM_THREADS"] == "4" and "PYTHONHASHSEED" not in os.environ


def test_pinned_threads_restores_the_previous_counts():
    import cv2

    before = cv2.getNumThreads()
    with sweep.pinned_threads():
        assert cv2.getNumThreads() == 1
    assert cv2.getNumThreads() == before


def test_the_same_sweep_on_a_separate_scheduler_gives_the_serial_metrics(
    serial, dask_cluster, tmp_path
):
    from distributed import Client

    with Client(dask_cluster, timeout="60s") as client:
        client.wait_for_workers(2, timeout=120)
    result = _sweep(tmp_path, scheduler=dask_cluster)
    assert [o.status for o in result.outcomes] == ["ok"] * 4
    pd.testing.assert_frame_equal(_timeless(result.table), _timeless(serial.table))
    assert json.loads((tmp_path / "sweep.json").read_text())["ran_on"] == dask_cluster


def _status(folder: Path) -> str | None:
    try:
        return json.loads((folder / "run.json").read_text())["status"]
    except (OSError, ValueError, KeyError):
        return None


def test_a_killed_sweep_resumes_and_skips_the_completed_cells(serial, tmp_path):
    out = tmp_path / "sweep"
    cmd = [
        sys.executable,
        "-m",
        "labkit",
        "sweep",
        EXPERIMENT,
        "--quick",
        "--grid",
        "views=4,5",
        "--seeds",
        "0",
        "--set",
        "supersample=1",
        "--set",
        "min_views=3",
        "--workers",
        "0",
        "--out",
        str(out),
    ]
    folders = {n: out / "cells" / n for n in CELLS[::2]}  # views=4 and views=5, seed 0
    proc = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    try:
        _wait_for(
            lambda: any(_status(f) == "ok" for f in folders.values()),
            "first cell complete",
            proc=proc,
        )
    finally:
        proc.kill()
        proc.wait(timeout=30)
    done = {n for n, f in folders.items() if _status(f) == "ok"}
    assert done and len(done) < 2, "kill after the first cell, before the second one"
    assert not (out / "results.csv").exists()  # killed before the tables
    events = []
    result = _sweep(out, seeds=[0], scheduler="serial", on_cell=events.append)
    assert {e.cell.name for e in events if e.status == "skipped"} == done
    assert {e.cell.name for e in events if e.status == "ok"} == set(folders) - done
    assert all(_status(f) == "ok" for f in folders.values())
    expected = serial.table[serial.table["seed"] == 0]
    pd.testing.assert_frame_equal(_timeless(result.table), _timeless(expected))
    again = _sweep(out, seeds=[0], scheduler="serial")  # complete: nothing runs again
    assert [o.status for o in again.outcomes] == ["skipped", "skipped"]
    # a cell that older labkit code ran (another source hash in its run.json) runs again
    stale = folders[CELLS[0]] / "run.json"
    record = json.loads(stale.read_text())
    assert record["code_sha256"] == code_hash()
    stale.write_text(json.dumps({**record, "code_sha256": "0" * 64}))
    rerun = _sweep(out, seeds=[0], scheduler="serial")
    assert {o.cell.name: o.status for o in rerun.outcomes} == {
        CELLS[0]: "ok", CELLS[2]: "skipped"
    }
    changed = _sweep(
        out,
        seeds=[0],
        grid={"views": [4]},
        scheduler="serial",
        overrides={**FIXED, "max_tilt_deg": 30.0},
    )  # another config: runs
    assert [o.status for o in changed.outcomes] == ["ok"]


def test_a_failing_cell_is_recorded_and_the_others_go_on(tmp_path, capsys):
    argv = [
        "sweep",
        EXPERIMENT,
        "--quick",
        "--grid",
        "min_views=9,3",
        "--seeds",
        "0",
        "--set",
        "views=4",
        "--set",
        "supersample=1",
        "--workers",
        "0",
        "--out",
        str(tmp_path),
    ]
    assert main(argv) == 1  # min_views=9 of 4 views: the calibration refuses
    printed = capsys.readouterr().out
    assert "1 ok, 0 skipped, 1 failed" in printed and "failed min_views=9/seed-0" in printed
    table = pd.read_csv(tmp_path / "results.csv", keep_default_na=False)
    bad = table[table["status"] == "failed"]
    assert bad["cell"].tolist() == ["min_views=9/seed-0"]
    assert "min_views=9" in bad["error"].iloc[0] and bad["value"].iloc[0] == ""
    assert "rms_px" in set(table[table["cell"] == "min_views=3/seed-0"]["metric"])
    folder = tmp_path / "cells" / "min_views=9" / "seed-0"
    assert "ConfigError" in (folder / "error.txt").read_text()
    assert _status(folder) == "failed"
    summary = pd.read_csv(tmp_path / "summary.csv")
    assert set(summary["point"]) == {"min_views=3"}
    # a rerun tries the failed cell again and skips the complete one
    assert main(argv) == 1
    assert "0 ok, 1 skipped, 1 failed" in capsys.readouterr().out


@pytest.mark.parametrize(
    "args, message",
    [
        (["--grid", "viewz=4,5"], "has no key 'viewz'.*did you mean 'views'"),
        (["--grid", "views=4.5"], "views is an integer"),
        (["--grid", "views=0"], "--grid point views=0: views=0 is out of range"),
        (["--grid", "seed=1,2"], "give seed with --seeds"),
        (["--grid", "views"], "expected key=v1,v2"),
        (["--seeds", "3-1"], "runs backwards"),
        (["--scheduler", "localhost"], "give a Dask address like tcp://host:8786"),
        (["--grid", "views=4,4"], "the value '4' is given twice"),
        (["--grid", "views=5, 4,5"], "given twice"),
    ],
)
def test_a_bad_grid_is_refused_before_any_work(args, message, tmp_path, capsys):
    assert main(["sweep", EXPERIMENT, *args, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert re.search(message, err), err
    assert not (tmp_path / "out" / "cells").exists()


def test_seeds_and_grid_values_parse():
    assert sweep.parse_seeds("0-3,7") == [0, 1, 2, 3, 7]
    assert sweep.parse_seeds("0,3,5") == [0, 3, 5] and sweep.parse_seeds(4) == [4]
    with pytest.raises(ConfigError, match="seed 2 is given twice"):
        sweep.parse_seeds("0-2,2")
    grid = sweep.parse_grid(["crop_size=[0.2, 0.2, 0.2],[0.3, 0.3, 0.3]", "icp=true,false"])
    assert grid == {"crop_size": [[0.2, 0.2, 0.2], [0.3, 0.3, 0.3]], "icp": [True, False]}
    cells = sweep.plan_cells("figure-scan", grid, [0], quick=True, out_dir="x")
    assert [c.slug for c in cells] == [
        "crop_size=0.2_0.2_0.2,icp=true",
        "crop_size=0.2_0.2_0.2,icp=false",
        "crop_size=0.3_0.3_0.3,icp=true",
        "crop_size=0.3_0.3_0.3,icp=false",
    ]


def _outcome(point: str, seed: int, value: float | None) -> sweep.CellOutcome:
    cell = sweep.Cell(
        EXPERIMENT,
        {"views": point},
        seed,
        f"views={point}",
        Path(f"/x/{point}/{seed}"),
        {},
        True,
        "h",
    )
    if value is None:
        return sweep.CellOutcome(cell, "failed", {}, "ValueError: broken")
    return sweep.CellOutcome(cell, "ok", {"err": value, "label": "text", "flag": True})


def test_the_bootstrap_summary_matches_a_hand_computed_case():
    # [0, 0, 0, 4]: a resample's mean is 4 with p = 1/256 (0.4 % < 2.5 %) and at least 3 with
    # p = 13/256 (5.1 %): the 97.5th percentile is 3; the mean is 0 with p = (3/4)^4 = 32 %
    assert sweep.bootstrap_ci([0.0, 0.0, 0.0, 4.0]) == (0.0, 3.0)
    assert sweep.bootstrap_ci([2.0, 6.0]) == (2.0, 6.0)  # means 2, 4, 6 with p 1/4, 1/2, 1/4
    assert sweep.bootstrap_ci([3.0, 3.0, 3.0]) == (3.0, 3.0)
    assert all(math.isnan(v) for v in sweep.bootstrap_ci([5.0]))  # n = 1: no interval
    assert sweep.bootstrap_ci([1.0, 2.0, 7.0]) == sweep.bootstrap_ci([1.0, 2.0, 7.0])  # seeded
    outcomes = [_outcome("a", s, v) for s, v in enumerate([0.0, 0.0, 0.0, 4.0])]
    outcomes += [_outcome("b", 0, 5.0), _outcome("b", 1, None)]
    table = sweep.cells_table(outcomes, ["views"])
    assert set(table["metric"]) == {"err", ""}  # strings and flags are labels, not metrics
    summary = sweep.summarise(table, ["views"]).set_index("point")
    a, b = summary.loc["views=a"], summary.loc["views=b"]
    assert (a["mean"], a["std"], a["n"], a["ci_low"], a["ci_high"]) == (1.0, 2.0, 4, 0.0, 3.0)
    assert a["n_failed"] == 0 and b["n_failed"] == 1
    assert (b["mean"], b["n"]) == (5.0, 1)
    assert math.isnan(b["std"]) and math.isnan(b["ci_low"]) and math.isnan(b["ci_high"])


def test_a_cells_log_goes_to_its_folder_not_to_the_console(tmp_path, caplog):
    import logging

    log = logging.getLogger("labkit.recon.registration")
    with caplog.at_level(logging.WARNING), sweep.cell._cell_log(tmp_path):
        log.warning("ICP refinement view 3 rejected: fitness 0.1 < 0.3")
    assert "view 3 rejected" not in caplog.text  # not repeated on the console
    assert (tmp_path / sweep.LOG_FILE).read_text() == (
        "WARNING labkit.recon.registration: ICP refinement view 3 rejected: fitness 0.1 < 0.3\n"
    )
    log.warning("after the cell")
    assert "after the cell" in caplog.text  # propagation restored


def test_summary_csv_has_the_same_bytes_fresh_fully_reused_and_half_reused(serial, tmp_path):
    """Times aside (they are measurements), the tables of the same sweep have the same bytes
    whichever of its cells were reused. (In this process, one cell after another: which
    scheduler ran a cell does not change its numbers, tested above.)"""
    import shutil

    def timeless_bytes(folder: Path) -> bytes:
        table = pd.read_csv(folder / "summary.csv")
        return table[~table["metric"].str.startswith("time_")].to_csv(index=False).encode()

    shutil.copytree(serial.out_dir, tmp_path / "a")  # the fresh sweep
    first = (tmp_path / "a" / "summary.csv").read_bytes()
    reused = _sweep(tmp_path / "a", scheduler="serial")  # every cell skipped
    assert reused.count("skipped") == 4
    half = tmp_path / "b"
    shutil.copytree(tmp_path / "a", half)
    for cell in CELLS[1::2]:
        shutil.rmtree(half / "cells" / cell)
    again = _sweep(half, scheduler="serial")
    assert again.count("skipped") == 2 and again.count("ok") == 2
    assert (tmp_path / "a" / "summary.csv").read_bytes() == first
    assert timeless_bytes(tmp_path / "a") == timeless_bytes(half)
    order = pd.read_csv(half / "summary.csv")[["point", "metric"]]
    assert list(order["point"]) == sorted(order["point"], key=["views=4", "views=5"].index)
    for _, rows in order.groupby("point", sort=False):
        assert list(rows["metric"]) == sorted(rows["metric"])


def test_a_scheduler_without_workers_is_reported_not_waited_on(tmp_path):
    from distributed import LocalCluster

    with LocalCluster(n_workers=0, processes=False, dashboard_address=None) as cluster:
        message = r"no workers joined in 2 s.*dask worker .* --nthreads 1.*--wait-workers"
        with pytest.raises(ConfigError, match=message):
            _sweep(tmp_path / "out", scheduler=cluster.scheduler_address, wait_workers_s=2.0)
    cells = tmp_path / "out" / "cells"
    assert not cells.exists() or not any(cells.rglob("metrics.json"))
