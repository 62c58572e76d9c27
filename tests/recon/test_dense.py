"""Dense frame-to-model tracking: the raycast it registers against, and tracking on the twin."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

o3d = pytest.importorskip("open3d")

from labkit import recon as R  # noqa: E402
from labkit import sim  # noqa: E402
from labkit.metrics import trajectory_errors  # noqa: E402
from labkit.recon.dense import DenseTracker, prime_raycast, raycast_offset_voxels  # noqa: E402
from labkit.recon.fusion import TsdfVolume  # noqa: E402
from tests.test_reconstruction import _arc, _twin_frames  # noqa: E402


def _frames(poses, width=320, height=240):
    """The twin's room seen from ``poses`` at ``width`` x ``height`` (D435 noise model)."""
    return _twin_frames(poses, width=width, height=height)


@pytest.fixture(scope="module")
def arc_frames():
    return _frames(_arc(16, 3.0))


def _tracker(frame, voxel=0.01):
    vol = TsdfVolume(voxel, depth_max_m=4.0, device="cpu")
    return vol, DenseTracker(
        vol, frame.intrinsics, depth_min_m=0.1, depth_max_m=4.0, depth_diff_m=0.08
    )


def test_the_raycast_lies_on_the_fused_depth_without_open3ds_half_voxel_bias(arc_frames):
    f = arc_frames[0]
    vol, tr = _tracker(f, voxel=0.02)
    vol.integrate(f, f.T_world_cam)
    depth, _ = tr.raycast(f.T_world_cam, downsample=1)
    both = (depth > 0) & (f.depth > 0)
    assert both.mean() > 0.5
    bias = float(np.median(depth[both] - f.depth[both]))
    # Open3D 0.20 renders about 0.8 voxel (16 mm at 2 cm) behind the surface unshifted;
    # with the measured shift the median lies within a quarter voxel
    assert abs(bias) < 0.25 * vol.voxel_m, bias
    assert raycast_offset_voxels() in (0.0, 0.5)


def test_a_primed_grid_renders_the_same_depth_on_the_first_raycast_as_on_the_second(arc_frames):
    vol = TsdfVolume(0.01, depth_max_m=4.0, device="cpu")
    prime_raycast(vol.grid)
    for f in arc_frames[:6]:
        vol.integrate(f, f.T_world_cam)
    _, tr = None, DenseTracker(
        vol, arc_frames[0].intrinsics, depth_min_m=0.1, depth_max_m=4.0, depth_diff_m=0.08
    )
    first, _ = tr.raycast(arc_frames[5].T_world_cam)
    second, _ = tr.raycast(arc_frames[5].T_world_cam)
    np.testing.assert_array_equal(first, second)


@pytest.mark.xfail(
    strict=True,
    reason="on the twin's 16-frame arc at 320x240 (3 deg a frame, one wall and the floor in "
    "view) dense tracking ends 3-5 cm off (sparse ICP at 640x480: 4.8 mm): projective "
    "association needs smaller steps (at 1 deg a frame and 640x480 it follows the arc to 5.0 "
    "mm ATE, as sparse ICP does); see docs/decisions.md, 'Dense tracking on the twin'",
)
def test_dense_tracking_follows_the_twins_arc(arc_frames):
    gt = np.array([f.T_world_cam for f in arc_frames])
    p = R.ReconstructionParams(odometry="dense", loop_closure=False)
    odo = R.run_odometry(arc_frames, p, T0=gt[0], progress=False)
    assert odo.count("ok") == len(arc_frames)  # frame 0 counts as ok
    e = trajectory_errors(odo.poses, gt)
    assert e["ate_rmse_m"] < 0.01, e
    assert odo.volume is not None and odo.volume.frames_integrated == len(arc_frames)
    # the TSDF voxel follows the sensor: 2 pixel footprints at the scene depth
    assert odo.volume.voxel_m == pytest.approx(
        min(0.5 * odo.voxel_m, 2.0 * odo.scene_depth_m / arc_frames[0].intrinsics.fx)
    )


def test_dense_tracking_follows_the_twin_at_video_rate_steps():
    # 1 degree a frame (hand-held video moves about 0.5): projective association holds; the
    # photometric term is off by default (docs/decisions.md, "Dense tracking on the twin")
    frames = _frames(_arc(30, 1.0))
    gt = np.array([f.T_world_cam for f in frames])
    p = R.ReconstructionParams(odometry="dense", loop_closure=False)
    assert p.dense_photometric is False and p.dense_iterations == (10, 5, 3)
    odo = R.run_odometry(frames, p, T0=gt[0], progress=False)
    assert odo.count("lost") == 0
    assert trajectory_errors(odo.poses, gt)["ate_rmse_m"] < 0.015  # 9.3 mm on 2026-12-22


def test_a_frame_dense_tracking_cannot_take_goes_to_the_sparse_path(arc_frames):
    # a frame of the figurine scene in the middle of the room's arc: nothing in the model
    # matches it; dense fails, the sparse fallback fails, the frame is lost and not fused
    from labkit.sim.sensor import DepthSensorConfig

    intr = arc_frames[0].intrinsics
    other = sim.render_frame(
        sim.figurine(seed=0), sim.look_at((0.45, 0.0, 0.3), (0.0, 0.0, 0.08)), 99,
        depth_config=DepthSensorConfig(intrinsics=intr),
    ).to_frame()
    frames = list(arc_frames[:5]) + [other] + list(arc_frames[5:8])
    p = R.ReconstructionParams(odometry="dense", loop_closure=False)
    odo = R.run_odometry(frames, p, T0=frames[0].T_world_cam, progress=False)
    assert odo.states[5] == "lost" and not odo.tracked[5]
    assert odo.volume.frames_integrated == len(frames) - 1
    assert all(s in ("ok", "recovered", "relocalised") for s in odo.states[6:])


def test_dense_settings_are_checked():
    from labkit.errors import ConfigError

    with pytest.raises(ConfigError, match="dense_iterations"):
        R.ReconstructionParams(dense_iterations=())
    with pytest.raises(ConfigError, match="dense_downsample"):
        R.ReconstructionParams(dense_downsample=-1)


def test_nearest_rigid_projects_a_sheared_rotation_and_keeps_the_translation():
    from labkit.poses import nearest_rigid, rotation

    T = np.eye(4)
    T[:3, :3] = rotation([0.3, -1.0, 0.2], 0.7) @ (np.eye(3) + 1e-3 * np.arange(9).reshape(3, 3))
    T[:3, 3] = [0.1, -2.0, 0.5]
    out = nearest_rigid(T)
    R = out[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_array_equal(out[:3, 3], T[:3, 3])
    assert np.abs(R - T[:3, :3]).max() < 0.02  # the nearest rotation, not any rotation


def test_dense_tracking_follows_real_kinect_frames_and_its_poses_stay_rigid():
    # on 7-Scenes redkitchen the rotation's rounding error used to triple each frame (the
    # increment starts from invert(T_ref) @ T_pred): |R R^T - I| reached 0.1 by frame 30
    # and the tracker slid 20 cm in three frames
    from labkit.sequences import open_sequence
    from tests.conftest import require_dataset

    seq = open_sequence(require_dataset("sevenscenes_redkitchen"), max_frames=40)
    frames, gt = list(seq), seq.ground_truth
    p = R.ReconstructionParams(odometry="dense", loop_closure=False)
    odo = R.run_odometry(frames, p, T0=gt[0], progress=False)
    rot = odo.poses[:, :3, :3]
    shear = np.abs(rot @ rot.transpose(0, 2, 1) - np.eye(3)).max()
    assert shear < 1e-12, shear
    assert odo.count("ok") == len(frames)
    e = trajectory_errors(odo.poses, gt)
    assert e["ate_rmse_m"] < 0.006, e  # 4.0 mm measured; sparse ICP 4.6 mm


def test_the_model_carries_colour_only_where_the_frames_do(arc_frames):
    """Frames without colour registered to depth (7-Scenes: ``rgb`` None) fuse depth alone,
    in the tracker's model and in the rebuilt volume (grey colours cost 40 % more to
    integrate); the twin's registered colour is fused and meshed, and the dense tracker
    renders colour only for its photometric term."""
    grey = [dataclasses.replace(f, rgb=None) for f in arc_frames[:4]]
    p = R.ReconstructionParams(odometry="dense", loop_closure=False, dense_photometric=False)
    bare = R.reconstruct(grey, p, progress=False)
    assert not bare.volume.color and not bare.mesh().has_vertex_colors()
    coloured = R.reconstruct(arc_frames[:4], p, progress=False)
    assert coloured.volume.color and coloured.mesh().has_vertex_colors()
    assert coloured.odometry.volume is coloured.volume
    vol, tracker = _tracker(arc_frames[0])
    vol.integrate(arc_frames[0], arc_frames[0].T_world_cam)
    depth, colour = tracker.raycast(arc_frames[0].T_world_cam)
    assert colour is None and np.count_nonzero(depth) > 0.5 * depth.size


def test_a_sieve_of_depth_goes_to_the_sparse_path_before_any_raycast(monkeypatch):
    """Depth reprojected into a larger colour grid (a lattice of one-pixel holes, as in the
    shared shelf bin) leaves too few pixels with a normal to pass the fitness gate: such a
    frame goes to sparse ICP without the raycast, and the sequence is still followed."""
    from labkit.recon.dense import normal_share

    def sieve(frame):
        d = frame.depth.copy()
        a, b = np.meshgrid(np.arange(0, d.shape[0], 2), np.arange(0, d.shape[1], 2),
                           indexing="ij")
        hole = (a // 2 + b // 2) % 2 == 1  # a checkerboard on the tracker's stride-2 grid
        d[a[hole], b[hole]] = 0
        return dataclasses.replace(frame, depth=d)

    arc = _frames(_arc(6, 1.0), 640, 480)  # tracked at a stride of 2
    frames = [arc[0]] + [sieve(f) for f in arc[1:]]
    assert normal_share(frames[0].depth[::2, ::2]) > 0.8
    assert normal_share(frames[1].depth[::2, ::2]) < 0.3
    assert normal_share(np.zeros((1, 5))) == 0.0
    raycasts = []
    real = DenseTracker.raycast
    monkeypatch.setattr(DenseTracker, "raycast",
                        lambda self, *a, **k: raycasts.append(1) or real(self, *a, **k))
    p = R.ReconstructionParams(odometry="dense", loop_closure=False)
    odo = R.run_odometry(frames, p, T0=frames[0].T_world_cam, progress=False)
    assert odo.states[1:] == ["recovered"] * 5 and raycasts == []
    e = trajectory_errors(odo.poses, np.array([f.T_world_cam for f in frames]))
    assert e["ate_rmse_m"] < 0.02, e
