"""Resumable scans (issue 15): every scan keeps its frames in ``DIR/frames``, and ``--resume``
continues a killed run from its last completed view with the metrics of an uninterrupted run.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from labkit import cli, io, scans
from labkit.config import load_config
from labkit.devices.sim import SimCamera
from labkit.errors import ConfigError
from labkit.runner import experiment
from labkit.scans import experiments as scan_experiments

ROOT = Path(__file__).resolve().parent.parent


class CableCut(RuntimeError):
    """The fault a test injects into the camera."""


def _cut_after(monkeypatch, k: int) -> list[int]:
    """Make ``SimCamera.capture`` raise after ``k`` successful calls; returns the call log."""
    calls: list[int] = []
    capture = SimCamera.capture

    def flaky(self):
        if len(calls) >= k:
            raise CableCut(f"USB cable pulled after {k} frames")
        calls.append(self.n_frames)
        return capture(self)

    monkeypatch.setattr(SimCamera, "capture", flaky)
    return calls


def _count_captures(monkeypatch) -> list[int]:
    calls: list[int] = []
    capture = SimCamera.capture

    def counted(self):
        calls.append(self.n_frames)
        return capture(self)

    monkeypatch.setattr(SimCamera, "capture", counted)
    return calls


def _labkit_run(*args: str) -> subprocess.CompletedProcess:
    """``python -m labkit run ...`` with one OpenMP thread (Open3D's Poisson sums in thread
    order: one thread makes two runs bit-identical)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, "-m", "labkit", "run", *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


def _not_time(metrics: dict) -> dict:
    return {k: v for k, v in metrics.items() if not k.startswith("time_")}


def test_a_killed_room_scan_resumes_to_the_metrics_of_an_uninterrupted_run(
    tmp_path, monkeypatch, quick_scans
):
    whole, cut = quick_scans("room-scan").out, tmp_path / "cut"  # the uninterrupted run

    calls = _cut_after(monkeypatch, 2)
    with pytest.raises(CableCut):
        experiment.run_experiment("room-scan", cut, quick=True)
    assert len(calls) == 2
    record = json.loads((cut / "run.json").read_text())
    assert record["status"] == "failed" and "CableCut" in record["error"]
    saved = list(io.read_capture(cut / "frames"))
    assert [f.meta["view"] for f in saved] == [0, 1]
    assert [f.meta["servo_angle_deg"] for f in saved] == [0.0, 60.0]
    first = {p: (cut / "frames" / p).read_bytes() for p in ("depth/000000.png", "manifest.jsonl")}

    # the numbers only: the figures play no part in what a resume must reproduce
    resumed = _labkit_run("room-scan", "--quick", "--out", str(cut), "--resume", "--no-figures")
    assert resumed.returncode == 0, resumed.stderr
    a = json.loads((whole / "metrics.json").read_text())
    b = json.loads((cut / "metrics.json").read_text())
    assert _not_time(a) == _not_time(b)
    assert len(_not_time(a)) > 20
    assert a["time_acquisition_sim_s"] == b["time_acquisition_sim_s"]
    # the two saved frames were read back, not captured again: the session only grew
    assert (cut / "frames" / "depth/000000.png").read_bytes() == first["depth/000000.png"]
    manifest = (cut / "frames" / "manifest.jsonl").read_bytes()
    assert manifest.startswith(first["manifest.jsonl"])
    # --quick: 60 deg steps
    assert [f.meta["view"] for f in io.read_capture(cut / "frames")] == list(range(6))
    record = json.loads((cut / "run.json").read_text())
    assert record["status"] == "ok" and record["resumed"] is True
    assert [t["status"] for t in record["attempts"]] == ["failed"]
    listed = {o["path"] for o in record["outputs"]}
    assert {"frames/depth/000000.png", "frames/depth/000005.png", "metrics.json"} <= listed


@pytest.mark.parametrize("k", [0, 2, 5])
def test_replayed_frames_leave_the_twin_where_the_captures_would_have(k, monkeypatch):
    cfg = {
        **load_config("room-scan", quick=True),
        "width": 64,
        "height": 48,
        "mesh": False,
    }
    whole, _, _ = scan_experiments.room_scan_sim(cfg)
    calls = _count_captures(monkeypatch)
    sim = scan_experiments.make_room_rig(cfg)
    with sim:
        kw = scan_experiments.scan_kwargs(cfg, "room")
        part = scans.room_scan(sim.camera, sim.servo, sim.rig, replay=whole.frames[:k], **kw)
    assert len(calls) == len(whole.frames) - k
    for f, g in zip(whole.frames, part.frames, strict=True):
        assert np.array_equal(f.depth, g.depth) and np.array_equal(f.rgb, g.rgb)
        assert f.meta["sim_state"] == g.meta["sim_state"]
    assert np.array_equal(whole.true_poses, part.true_poses)
    assert np.array_equal(np.asarray(whole.cloud.points), np.asarray(part.cloud.points))


def test_replay_reads_back_the_saved_pngs_exactly(tmp_path):
    cfg = {**load_config("mobile-scan", quick=True), "width": 64, "height": 48}
    cfg |= {"stops": 2, "pan_stops": 2, "mesh": False}
    with scan_experiments.scan_frames(
        tmp_path, "mobile-scan", cfg, save_frames=True, resume=False
    ) as capture:
        whole, _, _ = scan_experiments.mobile_scan_sim(cfg, **capture)
    saved = list(io.read_capture(tmp_path / "frames"))
    assert [(f.meta["rover_stop"], f.meta["stop"]) for f in saved] == [
        (0, 0),
        (0, 1),
        (1, 0),
        (1, 1),
    ]
    assert saved[2].meta["T_world_base"] == whole.extra["odometry_base"][1].tolist()
    with scan_experiments.scan_frames(
        tmp_path, "mobile-scan", cfg, save_frames=True, resume=True
    ) as capture:
        assert len(capture["replay"]) == 4
        again, _, _ = scan_experiments.mobile_scan_sim(cfg, **capture)
    for f, g in zip(whole.frames, again.frames, strict=True):
        assert np.array_equal(f.depth, g.depth)
    assert np.array_equal(whole.poses, again.poses)


def test_a_capture_of_another_scan_is_refused(tmp_path):
    cfg = {**load_config("room-scan", quick=True), "width": 64, "height": 48}
    cfg["mesh"] = False
    with scan_experiments.scan_frames(
        tmp_path, "room-scan", cfg, save_frames=True, resume=False
    ) as capture:
        scan_experiments.room_scan_sim(cfg, **capture)
    with scan_experiments.scan_frames(
        tmp_path, "room-scan", cfg, save_frames=True, resume=True
    ) as capture:
        with pytest.raises(ConfigError, match="view 1 .*another scan"):
            scan_experiments.room_scan_sim({**cfg, "step_deg": 90.0}, **capture)
    saved = list(io.read_capture(tmp_path / "frames"))
    sim = scan_experiments.make_room_rig(cfg)
    with sim, pytest.raises(ConfigError, match="1 frames more than the 6"):
        kw = scan_experiments.scan_kwargs(cfg, "room")
        scans.room_scan(sim.camera, sim.servo, sim.rig, replay=saved + saved[:1], **kw)


def _failed_run(out: Path, name: str = "room-scan", **overrides) -> None:
    """A run folder left by a failed run (no work done)."""
    config = load_config(name, overrides, quick=True)
    folder = experiment.RunFolder(out, name, config, overrides, 0).prepare()
    folder.finish(CableCut("gone"))


def test_resume_refusals(tmp_path):
    with pytest.raises(ConfigError, match="holds no run .run.json is missing"):
        experiment.run_experiment("room-scan", tmp_path / "empty", quick=True, resume=True)
    with pytest.raises(ConfigError, match="--resume and --overwrite together"):
        experiment.run_experiment(
            "room-scan", tmp_path / "x", quick=True, resume=True, overwrite=True
        )
    with pytest.raises(ConfigError, match="'calibration' keeps no frames"):
        experiment.run_experiment("calibration", tmp_path / "c", resume=True)
    out = tmp_path / "run"
    _failed_run(out)
    with pytest.raises(ConfigError, match=r"voxel_m: 0\.02 -> 0\.03"):
        experiment.run_experiment(
            "room-scan", out, quick=True, resume=True, overrides={"voxel_m": 0.03}
        )
    with pytest.raises(ConfigError, match="quick: True -> False"):
        experiment.run_experiment("room-scan", out, resume=True)
    with pytest.raises(ConfigError, match="seed 0, this run has 3"):
        experiment.run_experiment("room-scan", out, quick=True, seed=3, resume=True)
    with pytest.raises(ConfigError, match="experiment 'room-scan', this run has 'mobile-scan'"):
        experiment.run_experiment("mobile-scan", out, quick=True, resume=True)
    # the same run, but it died before its first frame: nothing to read back
    with pytest.raises(ConfigError, match="holds no capture session"):
        experiment.run_experiment("room-scan", out, quick=True, resume=True)
    assert json.loads((out / "run.json").read_text())["status"] == "failed"


def test_a_finished_run_is_not_resumed(tmp_path):
    out = tmp_path / "ok"
    config = load_config("room-scan", quick=True)
    experiment.RunFolder(out, "room-scan", config, {}, 0).prepare().finish()
    with pytest.raises(ConfigError, match="finished .status ok"):
        experiment.run_experiment("room-scan", out, quick=True, resume=True)


def test_cli_resume_flags(tmp_path, capsys):
    out = tmp_path / "r"
    argv = ["run", "room-scan", "--quick", "--out", str(out)]
    assert cli.main([*argv, "--resume", "--overwrite"]) == 2
    assert "--resume and --overwrite together" in capsys.readouterr().err
    assert cli.main([*argv, "--resume", "--no-save-frames"]) == 2
    assert "--no-save-frames" in capsys.readouterr().err
    assert cli.main(["run", "calibration", "--out", str(out), "--save-frames"]) == 2
    assert "captures no frames" in capsys.readouterr().err
    assert cli.main(["run", "calibration", "--out", str(out), "--no-figures"]) == 2
    assert "Drop --no-figures" in capsys.readouterr().err
    assert not (out / "run.json").exists()
