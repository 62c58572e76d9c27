"""Reconstruction of sequences: trajectory metrics, odometry, loop closure, TSDF, the CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

o3d = pytest.importorskip("open3d")

from labkit import recon as R  # noqa: E402
from labkit import sim  # noqa: E402
from labkit.camera import Intrinsics  # noqa: E402
from labkit.errors import ConfigError  # noqa: E402
from labkit.metrics import align_umeyama, trajectory_errors  # noqa: E402
from labkit.poses import invert, make_pose, rot_z  # noqa: E402

# ------------------------------------------------------------------------------------------
# trajectory metrics
# ------------------------------------------------------------------------------------------


def _path(n=20, seed=0):
    rng = np.random.default_rng(seed)
    poses = []
    for i in range(n):
        R_ = rot_z(0.05 * i) @ sim.look_at((0, 0, 0), (1, 0, 0))[:3, :3]
        poses.append(make_pose(R_, [0.03 * i, 0.01 * math.sin(i), 0.002 * i]))
    return np.array(poses), rng


def test_ate_is_zero_for_a_rigidly_moved_copy_and_rpe_ignores_the_frame():
    gt, _ = _path()
    S = make_pose(rot_z(0.7), [1.0, -2.0, 0.5])
    est = np.array([S @ T for T in gt])
    e = trajectory_errors(est, gt)
    assert e["ate_rmse_m"] < 1e-9 and e["ate_max_m"] < 1e-9
    assert e["rpe_trans_m"] < 1e-9 and e["rpe_rot_deg"] < 1e-6
    np.testing.assert_allclose(align_umeyama(est, gt) @ S, np.eye(4), atol=1e-9)
    assert e["path_length_m"] == pytest.approx(
        np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1).sum()
    )


def test_ate_and_rpe_of_known_errors():
    gt, rng = _path(40)
    noise = rng.normal(0, 0.01, (40, 3))
    est = gt.copy()
    est[:, :3, 3] += noise - noise.mean(0)  # zero-mean: the alignment cannot absorb it
    e = trajectory_errors(est, gt)
    # the ATE is the RMS of the (centred) offsets; the rotation fit can only take a little off
    expected = np.sqrt(np.mean(np.sum((noise - noise.mean(0)) ** 2, axis=1)))
    assert 0.9 * expected <= e["ate_rmse_m"] <= expected + 1e-12
    # a constant extra step of 1 cm per frame along the camera's x: RPE 1 cm, ATE > 0
    drift = [gt[0]]
    for i in range(39):
        drift.append(drift[-1] @ invert(gt[i]) @ gt[i + 1] @ make_pose(None, [0.01, 0, 0]))
    drift = np.array(drift)
    d = trajectory_errors(drift, gt)
    assert d["rpe_trans_m"] == pytest.approx(0.01, rel=1e-6)
    assert d["rpe_rot_deg"] < 1e-6
    # frames without ground truth are left out
    valid = np.ones(40, bool)
    valid[::3] = False
    v = trajectory_errors(est, gt, valid=valid)
    assert v["gt_frames"] == valid.sum()


def test_trajectory_errors_refuse_mismatches():
    gt, _ = _path(5)
    with pytest.raises(ConfigError, match="4 estimated poses for 5"):
        trajectory_errors(gt[:4], gt)
    with pytest.raises(ConfigError, match="at least 3"):
        trajectory_errors(gt[:2], gt[:2])


# ------------------------------------------------------------------------------------------
# a synthetic sequence from the twin with known poses
# ------------------------------------------------------------------------------------------


def _twin_frames(poses, width=640, height=480, seed=0, scene="room"):
    from labkit.sim.sensor import DepthSensorConfig

    scene = sim.room(seed=0) if scene == "room" else sim.figurine(seed=0)
    intr = Intrinsics(640, 480, 390.431, 390.431, 319.5, 239.5).scaled(width, height)
    cfg = DepthSensorConfig(intrinsics=intr)
    return [sim.render_frame(scene, T, seed + i, depth_config=cfg).to_frame() for i, T in
            enumerate(poses)]


def _arc(n, step_deg, radius=0.15, height=1.3):
    """A camera on a small circle in the room, looking outwards, turning ``step_deg`` a frame."""
    poses = []
    for i in range(n):
        a = math.radians(step_deg * i)
        eye = np.array([radius * math.cos(a), radius * math.sin(a), height])
        poses.append(sim.look_at(eye, eye + [math.cos(a), math.sin(a), -0.15]))
    return np.array(poses)


@pytest.fixture(scope="module")
def loop_frames():
    """A pan of 100 deg out and back in 5 deg steps (41 frames at 640x480): the sequence
    returns to its start, so its last keyframes see what its first ones saw."""
    out = _arc(21, 5.0)
    return _twin_frames(np.concatenate([out, out[-2::-1]]))


def test_tsdf_from_true_poses_lies_on_the_room():
    frames = _twin_frames(_arc(73, 5.0)[::6], width=320, height=240)
    poses = np.array([f.T_world_cam for f in frames])
    vol = R.integrate(frames, poses, R.ReconstructionParams(), voxel_m=0.04, progress=False)
    mesh = vol.mesh()
    assert vol.voxel_m == pytest.approx(0.02)
    verts = np.asarray(mesh.vertices)
    # the room spans x >= -2, y >= -1.75, z >= 0 (north and east have a door and windows)
    lo = np.percentile(verts, 1, axis=0)
    np.testing.assert_allclose(lo, [-2.0, -1.75, 0.0], atol=0.06)
    # the plain walls (west x = -2, south y = -1.75): the mesh lies on them, within the
    # sensor's noise at 320x240 (about 3 cm RMS per frame at 2 m), with no bias
    for axis, coord in ((0, -2.0), (1, -1.75)):
        w = verts[np.abs(verts[:, axis] - coord) < 0.06]
        w = w[(np.abs(w[:, 1 - axis]) < 1.0) & (w[:, 2] > 0.3) & (w[:, 2] < 2.2)]
        assert len(w) > 5000
        assert abs(np.median(w[:, axis] - coord)) < 0.005
        assert np.sqrt(np.mean((w[:, axis] - coord) ** 2)) < 0.025


def test_odometry_on_the_twin_follows_the_true_path(loop_frames):
    frames = loop_frames[:21]
    gt = np.array([f.T_world_cam for f in frames])
    p = R.ReconstructionParams(loop_closure=False)
    odo = R.run_odometry(frames, p, T0=gt[0], progress=False)
    assert odo.lost_frames == 0 and odo.tracked.all()
    e = trajectory_errors(odo.poses, gt)
    # 21 frames, 100 deg of turn, D435 noise: measured 4-5 mm
    assert e["ate_rmse_m"] < 0.01, e
    assert e["rpe_rot_deg"] < 0.3, e
    assert 3 <= len(odo.keyframes) <= 21
    assert odo.keyframe_of[0] == 0 and (np.diff(odo.keyframe_of) >= 0).all()


def test_loop_closure_finds_the_return_to_the_start_and_the_graph_uses_it(loop_frames):
    gt = np.array([f.T_world_cam for f in loop_frames])
    p = R.ReconstructionParams()
    rec = R.reconstruct(loop_frames, p, progress=False)
    loops = rec.accepted_loops
    kf_index = [kf.index for kf in rec.odometry.keyframes]
    n = len(loop_frames)
    closing = [e for e in loops if kf_index[e.i] < 10 and kf_index[e.j] > n - 10]
    assert closing, [(kf_index[e.i], kf_index[e.j], e.reason) for e in rec.loop_edges]
    # the last frame returns to the first: the loop takes the end-to-start error down
    def end_error(poses):
        rel = invert(poses[0]) @ poses[-1]
        return np.linalg.norm(rel[:3, 3] - (invert(gt[0]) @ gt[-1])[:3, 3])

    assert end_error(rec.poses) < 0.6 * end_error(rec.odometry.poses)
    assert end_error(rec.poses) < 0.006  # measured 3.5 mm (odometry alone 10 mm)
    e_final = trajectory_errors(rec.poses, gt)
    e_odo = trajectory_errors(rec.odometry.poses, gt)
    assert e_final["ate_rmse_m"] <= e_odo["ate_rmse_m"] + 1e-4
    assert rec.summary()["loop_edges"] == len(loops)
    assert len(rec.mesh().vertices) > 1000


def _elsewhere():
    return _twin_frames([sim.look_at((0.45, 0.0, 0.3), (0.0, 0.0, 0.08))], scene="figurine")[0]


def test_lost_tracking_keeps_the_last_pose_and_is_counted(loop_frames):
    # a frame of something else (the figurine on its table): nothing overlaps, the gates
    # must refuse it
    frames = [loop_frames[0], loop_frames[1], _elsewhere(), loop_frames[2]]
    odo = R.run_odometry(frames, R.ReconstructionParams(), progress=False)
    assert not odo.tracked[2] and odo.lost_frames >= 1
    np.testing.assert_array_equal(odo.poses[2], odo.poses[1])
    assert odo.tracked[3]


def test_params_are_checked():
    with pytest.raises(ConfigError, match="odometry"):
        R.ReconstructionParams(odometry="magic")
    with pytest.raises(ConfigError, match="icp_points"):
        R.ReconstructionParams(icp_points=0)
    with pytest.raises(ConfigError, match="unknown reconstruction settings"):
        R.ReconstructionParams.from_config({"voxl_m": 0.01})
    with pytest.raises(ConfigError, match="depth_min_m"):
        R.ReconstructionParams(depth_min_m=5.0, depth_max_m=4.0)


def test_settings_refuse_wrong_types_with_the_toml_spelling():
    from labkit.runner.reconstruct import load_settings

    with pytest.raises(ConfigError, match="true/false"):
        load_settings({"loop_closure": "False"})
    with pytest.raises(ConfigError, match="an integer"):
        load_settings({"icp_points": 2.5})
    with pytest.raises(ConfigError, match="reconstruct.toml has no key 'loop_closer'"):
        load_settings({"loop_closer": True})
    seq, p = load_settings({"loop_closure": False, "voxel_m": 0.01}, quick=True)
    assert seq["max_frames"] == 12 and p.loop_closure is False and p.voxel_m == 0.01
    with pytest.raises(ConfigError, match="stride >= 1"):
        load_settings({"stride": 0})


def test_the_toml_is_the_one_home_of_the_reconstruction_defaults():
    import dataclasses
    import tomllib

    from labkit.config import CONFIG_DIR
    from labkit.runner.reconstruct import load_settings

    with (CONFIG_DIR / "reconstruct.toml").open("rb") as fh:
        toml = tomllib.load(fh)
    fields = {f.name for f in dataclasses.fields(R.ReconstructionParams)}
    assert fields <= set(toml), f"no value in reconstruct.toml: {fields - set(toml)}"
    default = R.ReconstructionParams()
    assert default == R.ReconstructionParams.from_config({k: toml[k] for k in fields})
    assert default.voxel_m is None and toml["voxel_m"] == 0.0  # 0.0 there: derived
    seq, loaded = load_settings()
    assert loaded == default and seq == {"stride": toml["stride"], "max_frames": toml["max_frames"]}


def test_hybrid_odometry_needs_registered_colour(loop_frames):
    f = loop_frames[0]
    grey = type(f)(None, f.depth, f.intrinsics)
    with pytest.raises(ConfigError, match="registered"):
        R.run_odometry([grey, grey], R.ReconstructionParams(odometry="hybrid"), progress=False)


# ------------------------------------------------------------------------------------------
# real data and the command line
# ------------------------------------------------------------------------------------------


def test_cli_reconstructs_the_shelf_bin_in_quick_mode(tmp_path, capsys):
    from conftest import require_dataset

    from labkit import io
    from labkit.cli import main

    folder = require_dataset("shelf_bin")
    out = tmp_path / "run"
    rc = main(["reconstruct", str(folder), "--quick", "--out", str(out)])
    assert rc == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["frames"] == 12 and m["sequence_format"] == "frames"
    for key in ("keyframes", "loop_edges", "time_per_frame_s", "mesh_vertices", "rpe_rot_deg",
                "time_per_frame_first10_s", "time_per_frame_last10_s"):
        assert key in m
    assert 50 < m["peak_rss_mb"] < 24 * 1024  # the process's own peak, in MB
    # 12 frames of the arm's sweep: millimetres against the arm's poses
    assert m["ate_rmse_m"] < 0.006 and m["ate_max_m"] < 0.012, m
    assert m["mesh_vertices"] > 10000
    ts, poses = io.read_tum_trajectory(out / "trajectory.txt")
    assert len(ts) == 12 and np.allclose(poses[0], np.eye(4), atol=1e-9)
    assert io.read_mesh(out / "mesh.ply") and io.read_point_cloud(out / "cloud.ply")
    assert (out / "trajectory.png").stat().st_size > 10000
    assert "ate_rmse_m" in capsys.readouterr().out


def test_cli_refuses_a_bad_setting_before_reading_anything(tmp_path, capsys):
    from labkit.cli import main

    rc = main(["reconstruct", str(tmp_path), "--set", "loop_closure=yes"])
    assert rc == 2
    assert "loop_closure" in capsys.readouterr().err


def test_given_poses_are_used_as_they_are_and_fused(loop_frames):
    frames = loop_frames[:8]
    gt = np.array([f.T_world_cam for f in frames])
    rec = R.reconstruct(frames, R.ReconstructionParams(odometry="given", loop_closure=False),
                        progress=False)
    np.testing.assert_array_equal(rec.poses, gt)
    assert trajectory_errors(rec.poses, gt)["ate_rmse_m"] < 1e-12
    assert rec.volume.frames_integrated == 8


def test_lost_frames_are_not_fused(loop_frames):
    frames = [loop_frames[0], loop_frames[1], _elsewhere(), loop_frames[2]]
    rec = R.reconstruct(frames, R.ReconstructionParams(loop_closure=False), progress=False)
    assert rec.odometry.lost_frames == 1
    assert rec.volume.frames_integrated == 3


def test_depth_consistency_separates_right_from_wrong_registrations(loop_frames):
    f = loop_frames[0]
    p = R.prepare_frame(f, 0.05)
    assert R.depth_consistency(p.cloud, p.cloud, np.eye(4), f.intrinsics, 0.05) == 1.0
    moved = make_pose(None, [0.0, 0.0, 0.5])  # half a metre along the optical axis
    assert R.depth_consistency(p.cloud, p.cloud, moved, f.intrinsics, 0.05) < 0.2


def test_a_view_icp_would_accept_is_refused_by_depth_consistency(loop_frames):
    # after 20 frames of the pan, the view from the far side of the room: ICP alone locks
    # onto the floor with fitness above its gate; the depth-consistency gate refuses it
    far = _twin_frames(_arc(37, 5.0)[-1:])[0]
    odo = R.run_odometry(list(loop_frames[:20]) + [far], R.ReconstructionParams(),
                         progress=False)
    assert odo.tracked[:20].all() and not odo.tracked[20]
