import json

import numpy as np
import open3d as o3d
import pytest

from labkit import camera as C
from labkit import io
from labkit import poses as ps
from labkit.errors import ConfigError, DataFormatError


def test_depth_png_round_trip_millimetre(tmp_path, rng):
    depth = rng.uniform(0.3, 5.0, (30, 40)).astype(np.float32)
    depth[0, :5] = 0
    p = io.write_depth_png(tmp_path / "d.png", depth, 1000)
    back = io.read_depth(p, 1000)
    assert back.dtype == np.float32
    assert np.abs(back - depth).max() <= 0.0005 + 1e-6
    assert np.all(back[0, :5] == 0)


def test_depth_scale_required_and_named(tmp_path):
    p = io.write_depth_png(tmp_path / "tum.png", np.full((4, 4), 2.4), 5000)
    with pytest.raises(ConfigError, match="depth_scale=5000"):
        io.read_depth(p)


def test_implausible_depth_refused_unless_overridden(tmp_path):
    p = io.write_depth_png(tmp_path / "tum.png", np.full((4, 4), 2.4), 5000)
    with pytest.raises(DataFormatError, match="TUM"):
        io.read_depth(p, 1000)
    assert io.read_depth(p, 1000, check_plausible=False)[0, 0] == pytest.approx(12.0)


def test_depth_overflow_is_an_error(tmp_path):
    with pytest.raises(ConfigError, match="16 bits"):
        io.write_depth_png(tmp_path / "x.png", np.full((2, 2), 14.0), 5000)


def test_color_round_trip(tmp_path, rng):
    rgb = rng.integers(0, 256, (20, 30, 3), dtype=np.uint8)
    back = io.read_color(io.write_color(tmp_path / "c.png", rgb))
    np.testing.assert_array_equal(back, rgb)


def test_calibration_round_trip(tmp_path):
    intr = C.Intrinsics(640, 480, 612.5, 611.25, 320.1, 239.9, (0.1, -0.2, 0.001, 0.0, 0.05))
    p = io.save_calibration(tmp_path / "calibration.npz", intr, rms_px=np.float64(0.21))
    assert io.load_calibration(p) == intr
    assert io.load_calibration(p, 320, 240) == intr.scaled(320, 240)
    # the study's own files hold only mtx and dist
    mtx, dist = intr.to_opencv()
    np.savez(tmp_path / "study.npz", mtx=mtx, dist=dist)
    with pytest.raises(ConfigError, match="width"):
        io.load_calibration(tmp_path / "study.npz")
    assert io.load_calibration(tmp_path / "study.npz", 640, 480) == intr
    np.savez(tmp_path / "bad.npz", K=mtx)
    with pytest.raises(DataFormatError, match="bad.npz.*mtx"):
        io.load_calibration(tmp_path / "bad.npz")


def test_stl_written_in_millimetres(tmp_path):
    mesh = o3d.geometry.TriangleMesh.create_box(0.1, 0.2, 0.05)  # metres
    io.write_mesh(tmp_path / "box.stl", mesh)
    back = io.read_mesh(tmp_path / "box.stl")
    extent = back.get_axis_aligned_bounding_box().get_extent()
    np.testing.assert_allclose(extent, [100.0, 200.0, 50.0], rtol=1e-6)
    assert len(np.asarray(mesh.vertices)) == 8  # the caller's mesh is not scaled in place
    assert back.has_vertex_normals() or back.has_triangle_normals()


@pytest.mark.parametrize("ext", [".ply", ".obj"])
def test_mesh_round_trip(tmp_path, ext):
    mesh = o3d.geometry.TriangleMesh.create_sphere(0.1, resolution=8)
    io.write_mesh(tmp_path / f"s{ext}", mesh)
    back = io.read_mesh(tmp_path / f"s{ext}")

    # compare the triangles as coordinate triples (readers may renumber vertices)
    def tris(m):
        t = np.asarray(m.vertices)[np.asarray(m.triangles)].round(6)
        return np.sort(t.reshape(len(t), -1), axis=0)

    np.testing.assert_allclose(tris(back), tris(mesh), atol=1e-6)


def test_point_cloud_round_trip(tmp_path, rng):
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(rng.normal(size=(50, 3))))
    back = io.read_point_cloud(io.write_point_cloud(tmp_path / "p.ply", pcd))
    np.testing.assert_allclose(np.asarray(back.points), np.asarray(pcd.points), atol=1e-12)


def _random_poses(rng, n):
    out = []
    for _ in range(n):
        axis = rng.normal(size=3)
        out.append(ps.make_pose(ps.rotation(axis, rng.uniform(-3, 3)), rng.normal(size=3)))
    return np.array(out)


def test_tum_trajectory_round_trip(tmp_path, rng):
    poses = _random_poses(rng, 6)
    ts = 1305031102.175304 + np.arange(6) / 30
    p = io.write_tum_trajectory(tmp_path / "traj.txt", ts, poses)
    ts2, poses2 = io.read_tum_trajectory(p)
    np.testing.assert_array_equal(ts2, ts)
    assert np.abs(poses2 - poses).max() < 1e-9


def test_tum_trajectory_bad_line(tmp_path):
    (tmp_path / "t.txt").write_text("# c\n1 2 3\n")
    with pytest.raises(DataFormatError, match="t.txt:2.*8 fields"):
        io.read_tum_trajectory(tmp_path / "t.txt")


def test_redwood_log_round_trip(tmp_path, rng):
    poses = _random_poses(rng, 4)
    p = io.write_redwood_log(tmp_path / "t.log", poses)
    meta, poses2 = io.read_redwood_log(p)
    assert meta == [(0, 0, 1), (1, 1, 2), (2, 2, 3), (3, 3, 4)]
    assert np.abs(poses2 - poses).max() < 1e-9


def test_capture_session_keeps_frames_written_before_a_fault(tmp_path, rng):
    intr = C.Intrinsics(8, 6, 5.0, 5.0, 3.5, 2.5)
    frames = [
        C.Frame(
            rng.integers(0, 256, (6, 8, 3), dtype=np.uint8),
            np.round(rng.uniform(0.5, 2, (6, 8)), 3).astype(np.float32),
            intr,
            ps.make_pose(ps.rot_z(0.1 * i), [i, 0, 0]),
            timestamp=i / 30,
            meta={"angle_deg": 30 * i},
        )
        for i in range(3)
    ]
    with pytest.raises(RuntimeError, match="servo"):
        with io.CaptureWriter(tmp_path / "cap") as w:
            for i, f in enumerate(frames):
                if i == 2:
                    raise RuntimeError("servo stopped answering")
                w.add(f)
    back = list(io.read_capture(tmp_path / "cap"))
    assert len(back) == 2
    for f, g in zip(frames, back, strict=False):
        np.testing.assert_array_equal(g.rgb, f.rgb)
        np.testing.assert_allclose(g.depth, f.depth, atol=5e-4)
        np.testing.assert_allclose(g.T_world_cam, f.T_world_cam)
        assert g.meta["angle_deg"] == f.meta["angle_deg"]
    header = (tmp_path / "cap" / "manifest.jsonl").read_text().splitlines()[0]
    assert json.loads(header)["format"] == "labkit-capture/2"
    with pytest.raises(ConfigError, match=r"already holds.*resume=True"):
        io.CaptureWriter(tmp_path / "cap")


def test_read_depth_invalid_values_are_zero_and_out_of_the_median(tmp_path):
    import cv2

    raw = np.full((10, 10), 410, np.uint16)  # 0.41 m in millimetres
    raw[:6] = 65535  # 7-Scenes / 3DMatch "no depth": 60 % of the pixels
    p = tmp_path / "d.png"
    cv2.imwrite(str(p), raw)
    # with the sentinel counted the median is 65.5 m and the frame is refused
    with pytest.raises(DataFormatError, match=r"65\.5\d m.*invalid_values=\(65535,\)"):
        io.read_depth(p, 1000)
    depth = io.read_depth(p, 1000, invalid_values=(65535,))
    assert np.all(depth[:6] == 0)
    np.testing.assert_allclose(depth[6:], 0.41, rtol=1e-6)


def test_read_depth_float_tiff_never_returns_inf_or_nan(tmp_path):
    import cv2

    raw = np.full((8, 8), 1.5, np.float32)
    raw[0, 0], raw[0, 1], raw[0, 2], raw[0, 3] = np.inf, np.nan, -np.inf, -2.0
    p = tmp_path / "d.tiff"
    assert cv2.imwrite(str(p), raw)
    depth = io.read_depth(p, 1.0)
    assert np.all(np.isfinite(depth))
    assert np.all(depth[0, :4] == 0) and np.all(depth[1:] == 1.5)
    C.Frame(None, depth, C.Intrinsics(8, 8, 8, 8, 3.5, 3.5))  # a valid Frame


def test_intrinsics_text_and_json_round_trip_exactly(tmp_path):
    intr = C.Intrinsics(640, 480, 615.1951904296875, 615.19525146484375, 298.44268, 247.519196)
    k = io.write_k_matrix(tmp_path / "intrinsics.K.txt", intr)
    assert io.read_k_matrix(k, 640, 480) == intr
    j = io.write_open3d_intrinsics(tmp_path / "camera.json", intr)
    assert io.read_open3d_intrinsics(j) == intr
    distorted = C.Intrinsics(640, 480, 600, 600, 320, 240, (0.1, 0, 0, 0, 0))
    with pytest.raises(ConfigError, match="distortion"):
        io.write_k_matrix(tmp_path / "k2.txt", distorted)
    with pytest.raises(ConfigError, match="distortion"):
        io.write_open3d_intrinsics(tmp_path / "c2.json", distorted)
    (tmp_path / "bad.txt").write_text("1 0 2\n0 1 x\n0 0 1\n")
    with pytest.raises(DataFormatError, match=r"bad\.txt:2"):
        io.read_k_matrix(tmp_path / "bad.txt", 640, 480)
    (tmp_path / "short.txt").write_text("1 0 2\n0 1 3\n")
    with pytest.raises(DataFormatError, match=r"short\.txt.*3 rows"):
        io.read_k_matrix(tmp_path / "short.txt", 640, 480)


# --------------------------------------------------------------------------------------------
# Readers that fail loudly
# --------------------------------------------------------------------------------------------


def _sphere():
    return o3d.geometry.TriangleMesh.create_sphere(0.1, resolution=8)


def test_truncated_binary_ply_written_by_labkit_is_refused(tmp_path, rng):
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(rng.uniform(-1, 1, (100, 3))))
    p = io.write_point_cloud(tmp_path / "cloud.ply", pcd)
    data = p.read_bytes()
    p.write_bytes(data[: len(data) - 10 * 24])  # the last 10 points (x, y, z doubles) cut off
    with pytest.raises(
        DataFormatError, match=r"cloud\.ply: truncated: header says 100 vertices, file holds "
        r"room for 90"
    ):
        io.read_point_cloud(p)
    m = io.write_mesh(tmp_path / "mesh.ply", _sphere())
    m.write_bytes(m.read_bytes()[:-7])
    with pytest.raises(DataFormatError, match=r"mesh\.ply: truncated: header says \d+ face"):
        io.read_mesh(m)


def test_ascii_ply_with_missing_rows_is_refused(tmp_path):
    p = tmp_path / "a.ply"
    o3d.io.write_triangle_mesh(str(p), _sphere(), write_ascii=True)
    lines = p.read_text().splitlines()
    p.write_text("\n".join(lines[:-3]) + "\n")
    with pytest.raises(DataFormatError, match=r"a\.ply: truncated"):
        io.read_mesh(p)


def test_binary_ply_face_index_past_the_vertices_is_refused(tmp_path):
    p = io.write_mesh(tmp_path / "m.ply", _sphere())
    data = bytearray(p.read_bytes())
    data[-4:] = (10**6).to_bytes(4, "little")  # the last index of the last face
    p.write_bytes(bytes(data))
    with pytest.raises(DataFormatError, match=r"m\.ply: a face refers to vertex 1000000"):
        io.read_mesh(p)


def test_truncated_binary_stl_is_refused(tmp_path):
    p = io.write_mesh(tmp_path / "m.stl", _sphere())
    p.write_bytes(p.read_bytes()[:-50])
    with pytest.raises(DataFormatError, match=r"m\.stl: truncated or damaged binary STL"):
        io.read_mesh(p)


def test_obj_with_fewer_vertices_than_lines_is_refused(tmp_path):
    p = io.write_mesh(tmp_path / "m.obj", _sphere())
    text = p.read_text().replace("\nv ", "\nv nan ", 1)
    p.write_text(text)
    with pytest.raises(DataFormatError, match=r"m\.obj"):
        io.read_mesh(p)


def test_non_finite_vertices_are_refused(tmp_path):
    pts = np.zeros((5, 3))
    pts[2, 1] = np.nan
    p = io.write_point_cloud(tmp_path / "c.ply", o3d.geometry.PointCloud(
        o3d.utility.Vector3dVector(pts)))  # fmt: skip
    with pytest.raises(DataFormatError, match=r"c\.ply: 1 of 5 points have NaN or inf"):
        io.read_point_cloud(p)


def _tum(tmp_path, rows):
    p = tmp_path / "t.txt"
    p.write_text("# timestamp tx ty tz qx qy qz qw\n" + "\n".join(rows) + "\n")
    return p


def test_tum_trajectory_refuses_nan_decreasing_times_and_non_unit_quaternions(tmp_path):
    ok = "1.0 0 0 0 0 0 0 1"
    with pytest.raises(DataFormatError, match=r"t\.txt:3: NaN or inf"):
        io.read_tum_trajectory(_tum(tmp_path, [ok, "2.0 nan 0 0 0 0 0 1"]))
    with pytest.raises(DataFormatError, match=r"t\.txt:3: timestamp 0\.5 is not after"):
        io.read_tum_trajectory(_tum(tmp_path, [ok, "0.5 0 0 0 0 0 0 1"]))
    with pytest.raises(DataFormatError, match=r"t\.txt:3: timestamp 1\.0 is not after"):
        io.read_tum_trajectory(_tum(tmp_path, [ok, ok]))
    with pytest.raises(DataFormatError, match=r"t\.txt:3: quaternion .* norm 2"):
        io.read_tum_trajectory(_tum(tmp_path, [ok, "2.0 0 0 0 0 0 0 2"]))
    with pytest.raises(DataFormatError, match=r"t\.txt:2: quaternion .* norm 0"):
        io.read_tum_trajectory(_tum(tmp_path, ["1.0 0 0 0 0 0 0 0"]))
    ts, T = io.read_tum_trajectory(_tum(tmp_path, [ok, "2.0 1 2 3 0 0 0.7071 0.7071"]))
    assert ts.tolist() == [1.0, 2.0] and np.allclose(T[1, :3, 3], [1, 2, 3])


def _redwood(tmp_path, T):
    p = tmp_path / "t.log"
    rows = ["0 0 1", *(" ".join(repr(float(v)) for v in row) for row in T)]
    p.write_text("\n".join(rows) + "\n")
    return p


def test_redwood_log_refuses_non_rigid_matrices_with_file_and_line(tmp_path):
    from labkit.errors import LabkitWarning

    T = np.eye(4)
    T[:3, 3] = (1, 2, 3)
    bad = T.copy()
    bad[0, 0] = 2.0  # a scale, not a rotation
    with pytest.raises(DataFormatError, match=r"t\.log \(line 1\).*deviates from a rotation"):
        io.read_redwood_log(_redwood(tmp_path, bad))
    bad = T.copy()
    bad[3, 0] = 0.5
    with pytest.raises(DataFormatError, match=r"t\.log:5: the last matrix row .* not 0 0 0 1"):
        io.read_redwood_log(_redwood(tmp_path, bad))
    bad = T.copy()
    bad[1, 3] = np.inf
    with pytest.raises(DataFormatError, match=r"t\.log:3: a matrix row holds 4 finite"):
        io.read_redwood_log(_redwood(tmp_path, bad))
    near = T.copy()
    near[0, 1] = 1e-4  # lost digits: repaired with a warning
    with pytest.warns(LabkitWarning, match="projected 1 of 1 poses"):
        _, poses = io.read_redwood_log(_redwood(tmp_path, near))
    R = poses[0, :3, :3]
    assert np.abs(R @ R.T - np.eye(3)).max() < 1e-12
    assert poses[0, :3, 3].tolist() == [1.0, 2.0, 3.0]


def test_damaged_images_and_text_files_are_data_format_errors(tmp_path):
    p = io.write_depth_png(tmp_path / "d.png", np.ones((8, 8)), 1000)
    p.write_bytes(p.read_bytes()[:40])
    with pytest.raises(DataFormatError, match=r"d\.png"):
        io.read_depth(p, 1000)
    k = tmp_path / "K.txt"
    k.write_bytes(b"500 0 320\n0 500 240\n0 0 \xff\n")
    with pytest.raises(DataFormatError, match=r"K\.txt: not a text file"):
        io.read_k_matrix(k, 640, 480)
    k.write_text("500 0 320\n0 500\n0 0 1\n")
    with pytest.raises(DataFormatError, match=r"K\.txt:2: a camera matrix row holds 3"):
        io.read_k_matrix(k, 640, 480)
    c = tmp_path / "calibration.npz"
    np.savez(c, mtx=np.ones((2, 2)), dist=np.zeros(5), image_size=np.array([64, 48]))
    with pytest.raises(DataFormatError, match=r"calibration\.npz: mtx must be a finite 3x3"):
        io.load_calibration(c)
    j = tmp_path / "cam.json"
    j.write_text("[1, 2, 3]")
    with pytest.raises(DataFormatError, match=r"cam\.json: not an Open3D camera"):
        io.read_open3d_intrinsics(j)
