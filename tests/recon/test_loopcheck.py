"""The loop-closure check: a closure that raises the keyframes' residual is undone."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

o3d = pytest.importorskip("open3d")

from labkit import recon as R  # noqa: E402
from labkit.metrics import trajectory_errors  # noqa: E402
from labkit.poses import make_pose, rot_z  # noqa: E402
from labkit.recon.loopcheck import check_loop_closure, overlapping_pairs  # noqa: E402


def _room_clouds(poses, seed=0):
    """Camera-frame clouds of a box room (4 x 3.5 x 2.5 m) seen from ``poses``: the wall points
    in front of each camera, within 3 m."""
    rng = np.random.default_rng(seed)
    pts = []
    for axis, lo, hi in ((0, -2.0, 2.0), (1, -1.75, 1.75), (2, 0.0, 2.5)):
        for value in (lo, hi):
            p = rng.uniform([-2.0, -1.75, 0.0], [2.0, 1.75, 2.5], size=(6000, 3))
            p[:, axis] = value
            pts.append(p)
    world = np.concatenate(pts)
    clouds = []
    for T in poses:
        cam = (world - T[:3, 3]) @ T[:3, :3]
        keep = (cam[:, 2] > 0.2) & (np.linalg.norm(cam, axis=1) < 3.0)
        keep &= np.abs(cam[:, 0] / cam[:, 2]) < 0.6
        keep &= np.abs(cam[:, 1] / cam[:, 2]) < 0.45
        clouds.append(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cam[keep])))
    return clouds


def _pan(n=12):
    base = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)  # camera z along world x
    return np.array([make_pose(rot_z(2 * np.pi * k / n) @ base, [0.1, 0.0, 1.2]) for k in range(n)])


def test_overlapping_pairs_follow_distance_and_viewing_angle():
    poses = _pan(12)
    pairs = overlapping_pairs(poses, radius_m=0.5, max_angle_deg=35.0)
    assert (0, 1) in pairs and (10, 11) in pairs and (0, 11) in pairs  # 30 deg apart
    assert (0, 2) not in pairs  # 60 deg apart


def test_a_closure_that_moves_keyframes_off_the_surfaces_is_undone():
    truth = _pan(12)
    clouds = _room_clouds(truth)
    wrong = truth.copy()
    for k in range(4, 9):  # the middle of the loop pushed 6 cm sideways
        wrong[k] = make_pose(np.eye(3), [0.0, 0.06, 0.0]) @ wrong[k]
    check = check_loop_closure(
        clouds, truth, wrong, [(0, 11)], trunc_m=0.06, radius_m=0.5, max_angle_deg=35.0
    )
    assert not check.kept
    assert check.residual_optimised_m > check.residual_odometry_m
    assert "undone" in check.reason and "0-11" in check.reason


def test_a_closure_that_brings_keyframes_onto_the_surfaces_is_kept():
    truth = _pan(12)
    clouds = _room_clouds(truth)
    drifted = truth.copy()
    for k in range(12):  # odometry drifting by 5 mm a keyframe
        drifted[k] = make_pose(np.eye(3), [0.005 * k, 0.0, 0.0]) @ drifted[k]
    check = check_loop_closure(
        clouds, drifted, truth, [(0, 11)], trunc_m=0.06, radius_m=0.5, max_angle_deg=35.0
    )
    assert check.kept and check.reason == ""
    assert check.residual_optimised_m < check.residual_odometry_m
    assert check.pairs >= 12


@pytest.fixture(scope="module")
def shelf_bin():
    from conftest import require_dataset

    from labkit.sequences import open_sequence

    return open_sequence(require_dataset("shelf_bin"))


def test_loop_closure_never_raises_the_ate_on_the_shelf_bin(shelf_bin):
    rec = R.reconstruct(shelf_bin, R.ReconstructionParams(), progress=False)
    gt, valid = shelf_bin.ground_truth, shelf_bin.gt_valid
    final = trajectory_errors(rec.poses, gt, valid=valid)["ate_rmse_m"]
    odo = trajectory_errors(rec.odometry.poses, gt, valid=valid)["ate_rmse_m"]
    assert final <= odo + 1e-6, (final, odo)
    s = rec.summary()
    assert s["loop_edges"] > 0 and "loop_closure_kept" in s
    # measured: 8 edges accepted, the closure raised the keyframes' residual (8.01 mm): undone
    if not s["loop_closure_kept"]:
        np.testing.assert_array_equal(rec.poses, rec.odometry.poses)


def test_a_wrong_loop_edge_forced_into_the_graph_does_not_raise_the_ate(shelf_bin, monkeypatch):
    real = R.detect_loop_closures

    def with_a_wrong_edge(keyframes, params=None, **kw):
        edges = real(keyframes, params, **kw)
        i, j = 0, len(keyframes) - 1
        T = np.linalg.inv(keyframes[i].T_world_cam) @ keyframes[j].T_world_cam
        wrong = make_pose(rot_z(np.radians(4.0)), [0.03, -0.02, 0.0]) @ T
        info = 1e5 * np.eye(6)
        edges.append(R.LoopEdge(i, j, wrong, info, 1.0, 0.001, True))
        return edges

    monkeypatch.setattr(R, "detect_loop_closures", with_a_wrong_edge)
    p = dataclasses.replace(R.ReconstructionParams(), loop_min_gap=1)
    rec = R.reconstruct(shelf_bin, p, progress=False)
    gt, valid = shelf_bin.ground_truth, shelf_bin.gt_valid
    final = trajectory_errors(rec.poses, gt, valid=valid)["ate_rmse_m"]
    odo = trajectory_errors(rec.odometry.poses, gt, valid=valid)["ate_rmse_m"]
    assert final <= odo + 1e-4, (final, odo)
