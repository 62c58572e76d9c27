import math

import numpy as np
import pytest

from labkit import camera as C
from labkit import poses as ps
from labkit.errors import ConfigError


def test_opencv_round_trip_and_matrix():
    K = np.array([[600.0, 0, 320.5], [0, 601.0, 240.25], [0, 0, 1]])
    dist = [0.1, -0.05, 0.001, 0.002, 0.01]
    intr = C.Intrinsics.from_opencv(K, dist, 640, 480)
    mtx, d = intr.to_opencv()
    np.testing.assert_array_equal(mtx, K)
    np.testing.assert_array_equal(d.ravel(), dist)
    assert intr.has_distortion


def test_bad_intrinsics_raise_named_errors():
    with pytest.raises(ConfigError, match="fy"):
        C.Intrinsics(640, 480, 500, -500, 320, 240)
    with pytest.raises(ConfigError, match="width"):
        C.Intrinsics(0, 480, 500, 500, 320, 240)
    with pytest.raises(ConfigError, match="dist"):
        C.Intrinsics(640, 480, 500, 500, 320, 240, dist=(0.1, 0.2, 0.3))


def test_scaling_keeps_rays():
    intr = C.realsense_preset("D435i", "color", 640, 480)
    half = intr.scaled(320, 240)
    # the ray through a pixel's centre must be the same after resampling
    x, y = (100.0 - intr.cx) / intr.fx, (200.0 - intr.cy) / intr.fy
    u2, v2 = (100.0 + 0.5) / 2 - 0.5, (200.0 + 0.5) / 2 - 0.5
    assert math.isclose((u2 - half.cx) / half.fx, x, rel_tol=1e-12)
    assert math.isclose((v2 - half.cy) / half.fy, y, rel_tol=1e-12)
    assert math.isclose(half.hfov_deg, intr.hfov_deg, rel_tol=1e-3)


def test_presets_cover_models_and_resolutions():
    for model in ("D415", "D435", "D435i"):
        for stream in ("color", "depth"):
            for w in (640, 848):
                intr = C.realsense_preset(model, stream, w, 480)
                assert intr.size == (w, 480)
    d435 = C.realsense_preset("D435", "depth", 848, 480)
    assert 80 < d435.hfov_deg < 95  # datasheet 87 deg
    with pytest.raises(ConfigError, match="known"):
        C.realsense_preset("D455")


def test_backproject_project_round_trip(rng):
    intr = C.Intrinsics(64, 48, 50.0, 52.0, 31.2, 24.7)
    depth = rng.uniform(0.5, 3.0, (48, 64)).astype(np.float32)
    depth[5, 7] = 0.0
    pts, _, pix = C.backproject(depth, intr)
    assert len(pts) == 64 * 48 - 1
    uv, z = C.project(pts, intr)
    np.testing.assert_allclose(uv, pix, atol=1e-9)
    np.testing.assert_allclose(z, depth[pix[:, 1], pix[:, 0]], atol=1e-6)


def test_backproject_with_distortion_inverts_projection(rng):
    intr = C.Intrinsics(80, 60, 70.0, 70.0, 40.0, 30.0, dist=(0.12, -0.08, 0.001, -0.002, 0.0))
    depth = np.full((60, 80), 2.0, np.float32)
    pts, _, pix = C.backproject(depth, intr)
    uv, _ = C.project(pts, intr)
    np.testing.assert_allclose(uv, pix, atol=1e-4)


def test_pointcloud_colours_and_world_transform():
    intr = C.Intrinsics(4, 3, 2.0, 2.0, 1.5, 1.0)
    depth = np.ones((3, 4), np.float32)
    rgb = np.zeros((3, 4, 3), np.uint8)
    rgb[..., 0] = 255
    T = ps.make_pose(ps.rot_z(math.pi / 2), [1.0, 2.0, 3.0])
    frame = C.Frame(rgb, depth, intr, T)
    pcd = frame.to_pointcloud()
    assert len(pcd.points) == 12
    np.testing.assert_allclose(np.asarray(pcd.colors)[:, 0], 1.0)
    cam_pts, _ = frame.points(world=False)
    np.testing.assert_allclose(np.asarray(pcd.points), ps.apply(T, cam_pts))


def test_frame_validation():
    intr = C.Intrinsics(4, 3, 2.0, 2.0, 1.5, 1.0)
    with pytest.raises(ConfigError, match="NaN"):
        C.Frame(None, np.full((3, 4), np.nan), intr)
    with pytest.raises(ConfigError, match="scaled"):
        C.Frame(None, np.ones((6, 8)), intr)
    with pytest.raises(ConfigError, match="rotation"):
        C.Frame(None, np.ones((3, 4)), intr, np.diag([1.0, 1.0, -1.0, 1.0]))


def test_pose_helpers():
    T = ps.make_pose(ps.rotation([1, 1, 0], 0.7), [0.3, -0.2, 1.0])
    np.testing.assert_allclose(ps.compose(T, ps.invert(T)), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(ps.rot_z(math.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    # yaw of a camera looking along +y in a z-up world
    R = np.column_stack([[1, 0, 0], [0, 0, -1], [0, 1, 0]])  # x right, y down(-z), z fwd(+y)
    assert math.isclose(ps.yaw_of(ps.make_pose(R)), math.pi / 2, abs_tol=1e-12)
    Ry = ps.make_pose(ps.rot_z(0.4) @ R)
    assert math.isclose(ps.yaw_of(Ry), math.pi / 2 + 0.4, abs_tol=1e-12)


def test_left_handed_conversion_is_proper():
    K = np.array([[481.2, 0, 319.5], [0, -480.0, 239.5], [0, 0, 1]])
    T = ps.make_pose(ps.rotation([0.2, 1, 0.1], 0.5), [0.1, 0.2, -2.0])
    intr, poses = C.left_handed_to_opencv(K, [T], 640, 480)
    assert intr.fy == 480.0
    assert np.linalg.det(poses[0][:3, :3]) == pytest.approx(1.0)
    # the same pixel lands on the y-mirrored world point
    z = 2.0
    p_lh = np.array([(100 - 319.5) / 481.2 * z, (50 - 239.5) / -480.0 * z, z])
    p_rh = np.array([(100 - 319.5) / 481.2 * z, (50 - 239.5) / 480.0 * z, z])
    w_lh = ps.apply(T, p_lh[None])[0]
    w_rh = ps.apply(poses[0], p_rh[None])[0]
    np.testing.assert_allclose(w_rh, w_lh * [1, -1, 1], atol=1e-12)


# ---- pose orthonormalisation ---------------------------------------------------------------


def _tilted(deviation: float) -> np.ndarray:
    """A rigid pose whose rotation block is scaled so that max |R R^T - I| ~ deviation."""
    T = ps.make_pose(ps.rotation((1, 2, 3), 0.7), [0.1, -0.2, 1.5])
    T[:3, :3] *= math.sqrt(1.0 + deviation)
    return T


def test_orthonormalize_pose_exact_pose_unchanged():
    import warnings

    T = ps.make_pose(ps.rot_z(0.3), [1, 2, 3])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = ps.orthonormalize_pose(T)
    assert out.dtype == np.float64 and out is not T
    np.testing.assert_array_equal(out, T)


def test_orthonormalize_pose_projects_small_deviation_with_warning():
    from labkit.errors import LabkitWarning

    T = _tilted(1e-4)
    with pytest.warns(LabkitWarning, match=r"cam\.txt.*1e-04|cam\.txt.*0\.0001") as rec:
        out = ps.orthonormalize_pose(T, name="cam.txt")
    assert len(rec) == 1
    assert ps.rotation_deviation(out) < 1e-12
    assert np.linalg.det(out[:3, :3]) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_array_equal(out[:3, 3], T[:3, 3])
    # the nearest rotation of s * R is R
    np.testing.assert_allclose(out[:3, :3], ps.rotation((1, 2, 3), 0.7), atol=1e-12)
    C.Frame(None, np.ones((2, 2), np.float32), C.Intrinsics(2, 2, 1, 1, 0.5, 0.5), out)


def test_orthonormalize_pose_refuses_large_deviation_and_reflections():
    with pytest.raises(ConfigError, match=r"cam\.txt.*0\.1"):
        ps.orthonormalize_pose(_tilted(0.1), name="cam.txt")
    mirror = np.diag([1.0, -1.0, 1.0, 1.0])
    with pytest.raises(ConfigError, match="reflection"):
        ps.orthonormalize_pose(mirror)
    bad_row = ps.make_pose(t=[0, 0, 1])
    bad_row[3, 0] = 0.5
    with pytest.raises(ConfigError, match="last row"):
        ps.orthonormalize_pose(bad_row)


def test_orthonormalize_poses_warns_once_for_the_whole_array():
    from labkit.errors import LabkitWarning

    Ts = np.stack([_tilted(0.0) if i % 3 else _tilted(2e-4) for i in range(30)])
    Ts[1:3] = ps.make_pose(ps.rot_x(0.2))  # exact
    with pytest.warns(LabkitWarning) as rec:
        out = ps.orthonormalize_poses(Ts, name="traj.log")
    assert len(rec) == 1
    msg = str(rec[0].message)
    assert "traj.log" in msg and "10 of 30" in msg and "0.0002" in msg
    assert np.all(ps.rotation_deviation(out) < 1e-12)
    np.testing.assert_array_equal(out[1], Ts[1])
    Ts[7] = _tilted(0.05)
    with pytest.raises(ConfigError, match=r"traj\.log \(f7\).*0\.05"):
        ps.orthonormalize_poses(Ts, name="traj.log", labels=[f"f{i}" for i in range(30)])


def test_frame_pose_check_states_deviation_and_fix():
    intr = C.Intrinsics(2, 2, 1, 1, 0.5, 0.5)
    with pytest.raises(ConfigError, match=r"0\.0001.*orthonormalize_pose") as info:
        C.Frame(None, np.ones((2, 2), np.float32), intr, _tilted(1e-4))
    assert "Frame.T_world_cam" in str(info.value)
    C.Frame(None, np.ones((2, 2), np.float32), intr, _tilted(1e-7))  # within 1e-5: accepted
