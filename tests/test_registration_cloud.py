"""labkit's fast scan path: registration clouds at the ICP's scale, voxel averaging, and
canonical (deterministic) TSDF meshes (issue #18).

The frames are analytic: the depth of a plane seen by a pinhole camera, so that every point,
normal and rejection can be checked against the exact geometry.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

o3d = pytest.importorskip("open3d")

from labkit.camera import Frame, Intrinsics  # noqa: E402
from labkit.errors import ConfigError  # noqa: E402
from labkit.poses import make_pose, rot_x, rot_z  # noqa: E402
from labkit.recon import fusion  # noqa: E402

W, H = 320, 240
INTR = Intrinsics(W, H, 195.0, 195.0, (W - 1) / 2, (H - 1) / 2)


def plane_depth(normal, offset, intr=INTR):
    """Z-depth of the plane ``normal . X = offset`` (camera frame) at every pixel (0 where the
    ray misses it or meets it behind the camera)."""
    u, v = np.meshgrid(np.arange(intr.width), np.arange(intr.height))
    rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u, float)], -1)
    denom = rays @ np.asarray(normal, float)
    with np.errstate(divide="ignore"):
        z = offset / denom
    return np.where(np.isfinite(z) & (z > 0), z, 0.0).astype(np.float32)


def tilted_plane(tilt_deg, z0=2.0):
    """A plane through (0, 0, z0) turned ``tilt_deg`` about the camera's x axis: its unit
    normal points away from the camera."""
    n = rot_x(math.radians(tilt_deg)) @ np.array([0.0, 0.0, 1.0])
    return n, float(n @ [0.0, 0.0, z0])


def test_points_lie_on_the_plane_and_normals_face_the_camera_in_the_world_frame():
    n, d = tilted_plane(30.0)
    rng = np.random.default_rng(0)
    depth = plane_depth(n, d)
    noisy = (depth * (1 + rng.normal(0, 0.002, depth.shape))).astype(np.float32)
    T = make_pose(rot_z(0.7), [0.3, -0.2, 1.1])
    pcd = fusion.registration_cloud(
        Frame(None, noisy, INTR, T_world_cam=T), voxel_m=0.025, depth_max_m=6.0
    )
    P, N = np.asarray(pcd.points), np.asarray(pcd.normals)
    assert len(P) > 500
    n_w, d_w = T[:3, :3] @ n, float(T[:3, :3] @ n @ T[:3, 3]) + d
    # on the plane, to the noise: 0.2 % of the depth per pixel, halved by the 2 x 2 blocks
    # (the 0.1 % sigma: mean |residual| 0.08 % of the depth, nothing beyond 5 sigma)
    z = (P - T[:3, 3]) @ T[:3, :3][:, 2]
    rel = np.abs(P @ n_w - d_w) / z
    assert rel.max() < 0.005 and rel.mean() < 0.0011
    np.testing.assert_allclose(np.linalg.norm(N, axis=1), 1.0, atol=1e-9)
    # towards the camera (against the plane's outward normal), within the noise of a normal
    # from blocks two apart (measured: median 1.9 deg, 99th percentile 6.1 deg; 3.0 and 9.7
    # without the Sobel weights)
    angle = np.degrees(np.arccos(np.clip(N @ -n_w, -1, 1)))
    assert np.median(angle) < 2.5 and np.percentile(angle, 99) < 8.0
    assert np.all(np.einsum("ij,ij->i", N, T[:3, 3] - P) > 0)


def test_block_follows_the_voxel_and_the_median_depth():
    frame = Frame(None, np.full((H, W), 2.0, np.float32), INTR)
    # k * z / fx <= voxel: 0.025 m * 195 px / 2 m = 2.4 -> 2 pixels
    assert fusion.registration_block(frame, 0.025, 6.0) == 2
    assert fusion.registration_block(frame, 0.05, 6.0) == 4
    assert fusion.registration_block(frame, 0.001, 6.0) == 1  # never below one pixel
    # depth beyond depth_max_m is not "seen": no valid pixel, one-pixel blocks
    assert fusion.registration_block(frame, 0.05, 1.0) == 1


def test_grazing_surfaces_are_left_out_and_steep_ones_kept():
    for tilt, kept in ((60.0, True), (86.0, False)):
        n, d = tilted_plane(tilt, z0=1.0)
        frame = Frame(None, plane_depth(n, d), INTR)
        pcd = fusion.registration_cloud(frame, voxel_m=0.02, depth_max_m=20.0, block=2)
        P = np.asarray(pcd.points)
        if kept:
            assert len(P) > 1000
        else:
            # only the pixels whose ray meets the plane at less than 80 deg from its normal
            rays = P / np.linalg.norm(P, axis=1, keepdims=True)
            assert len(P) == 0 or (np.abs(rays @ n) >= math.cos(math.radians(80.0)) - 0.02).all()


def test_flying_pixels_at_a_depth_edge_are_left_out():
    # a box front at 1 m before a wall at 3 m; the sensor smears the edge's pixels in between
    depth = np.full((H, W), 3.0, np.float32)
    depth[80:160, 100:220] = 1.0
    rng = np.random.default_rng(1)
    edge = np.zeros_like(depth, bool)
    edge[79:81, 100:220] = edge[159:161, 100:220] = True
    edge[80:160, 99:101] = edge[80:160, 219:221] = True
    depth[edge] = rng.uniform(1.1, 2.9, edge.sum()).astype(np.float32)
    pcd = fusion.registration_cloud(Frame(None, depth, INTR), voxel_m=0.01, block=1)
    z = np.asarray(pcd.points)[:, 2]
    # of the 796 smeared pixels, at most 1 % survive (a neighbour pair that happens to form a
    # steep patch): the grazing test sees the rest as what they are, surfaces along the ray
    assert np.sum((z > 1.05) & (z < 2.95)) <= 0.01 * edge.sum()
    assert np.sum(z < 1.05) > 1000 and np.sum(z > 2.95) > 1000


def test_registration_cloud_refuses_bad_settings():
    frame = Frame(None, np.full((H, W), 2.0, np.float32), INTR)
    with pytest.raises(ConfigError, match="voxel_m"):
        fusion.registration_cloud(frame, voxel_m=0.0)
    with pytest.raises(ConfigError, match="block"):
        fusion.registration_cloud(frame, voxel_m=0.02, block=0)


def test_downsample_averages_on_a_grid_anchored_at_the_origin():
    P = np.array([[0.01, 0.01, 0.01], [0.04, 0.01, 0.01], [0.06, 0.0, 0.0], [-0.01, 0.0, 0.0]])
    N = np.array([[0, 0, 1.0], [0, 1.0, 0], [1.0, 0, 0], [1.0, 0, 0]])
    out = fusion.downsample(P, 0.05, N)
    pts = np.asarray(out.points)
    order = np.argsort(pts[:, 0])
    np.testing.assert_allclose(
        pts[order], [[-0.01, 0, 0], [0.025, 0.01, 0.01], [0.06, 0, 0]], atol=1e-12
    )
    nrm = np.asarray(out.normals)[order]
    np.testing.assert_allclose(nrm[1], [0, 1 / math.sqrt(2), 1 / math.sqrt(2)], atol=1e-12)
    # an Open3D cloud carries its normals; an empty one stays empty
    again = fusion.downsample(out, 1.0)
    assert len(again.points) == 2 and again.has_normals()
    assert len(fusion.downsample(np.zeros((0, 3)), 0.05).points) == 0


def _mesh(V, F):
    return o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(np.asarray(V, float)), o3d.utility.Vector3iVector(F)
    )


def test_canonical_mesh_does_not_depend_on_the_order_and_merges_coincident_vertices():
    rng = np.random.default_rng(2)
    V = rng.uniform(0, 1, (50, 3))
    F = np.array([rng.choice(50, 3, replace=False) for _ in range(80)])
    a = fusion.canonical_mesh(_mesh(V, F))
    perm = rng.permutation(50)
    inv = np.argsort(perm)
    F2 = inv[F][rng.permutation(80)]
    F2 = np.roll(F2, 1, axis=1)  # the same triangles, started at another corner
    b = fusion.canonical_mesh(_mesh(V[perm], F2))
    np.testing.assert_array_equal(np.asarray(a.vertices), np.asarray(b.vertices))
    np.testing.assert_array_equal(np.asarray(a.triangles), np.asarray(b.triangles))
    # orientation kept: the same face normals
    a.compute_triangle_normals()
    m = _mesh(V, F)
    m.compute_triangle_normals()
    assert sorted(map(tuple, np.round(np.asarray(a.triangle_normals), 9))) == sorted(
        map(tuple, np.round(np.asarray(m.triangle_normals), 9))
    )
    # two copies of one vertex (as at a block boundary) become one
    dup = _mesh(np.vstack([V, V[:1]]), np.vstack([F, [[50, 1, 2]]]))
    c = fusion.canonical_mesh(dup)
    assert len(c.vertices) == 50 and len(c.triangles) == 81


def test_canonical_mesh_of_float32_arrays_equals_that_of_float64_vertices():
    """The TSDF's mesh is canonicalised from its float32 tensor arrays with packed integer
    sort keys; the order must be the (x, y, z) order of the float64 path, negative
    coordinates, duplicates and colours included."""
    rng = np.random.default_rng(5)
    V = rng.normal(0, 1, (400, 3)).astype(np.float32)
    V[:399:7, 0] = V[1::7, 0]  # ties in x, broken by y and z
    V[:20, 1] = -V[:20, 1]
    V = np.vstack([V, V[:30]])  # block-boundary copies
    F = np.array([rng.choice(len(V), 3, replace=False) for _ in range(600)])
    C = rng.uniform(0, 1, (len(V), 3)).astype(np.float32)
    a = fusion.canonical_mesh_arrays(V, F, C)
    legacy = _mesh(V.astype(np.float64), F)
    legacy.vertex_colors = o3d.utility.Vector3dVector(C.astype(np.float64))
    b = fusion.canonical_mesh(legacy)
    for key in ("vertices", "triangles", "vertex_colors"):
        np.testing.assert_array_equal(np.asarray(getattr(a, key)), np.asarray(getattr(b, key)))
    Vs = np.asarray(a.vertices)
    assert len(Vs) == 400 and np.all(np.diff(Vs[:, 0]) >= 0)
    order = fusion._vertex_order(V)
    np.testing.assert_array_equal(order, np.lexsort((V[:, 2], V[:, 1], V[:, 0])))


def test_tsdf_meshes_of_the_same_frames_are_identical_arrays():
    n, d = tilted_plane(20.0, z0=1.5)
    frames = [
        Frame(None, plane_depth(n, d), INTR, T_world_cam=make_pose(rot_z(a), [0, 0, 0]))
        for a in (0.0, 0.1, 0.2)
    ]
    meshes = []
    for _ in range(2):
        vol = fusion.integrate_frames(fusion.TsdfVolume(0.02, device="cpu"), frames)
        meshes.append(vol.mesh())
    for attr in ("vertices", "triangles", "vertex_normals"):
        np.testing.assert_array_equal(
            np.asarray(getattr(meshes[0], attr)), np.asarray(getattr(meshes[1], attr))
        )


def test_tsdf_volume_is_sized_for_a_room_from_the_start():
    # 80 m^2 three times over blocks of 8 voxels: 2 cm voxels -> 9375 blocks (the 2-stop
    # mission allocates 4220), capped at 512 MB
    assert fusion.tsdf_block_count(0.02) == 9375
    assert fusion.tsdf_block_count(0.02, 16) == 2344
    assert fusion.tsdf_block_count(0.1) == 1000  # never fewer than 1000
    assert fusion.tsdf_block_count(0.005) == int(512e6 / (20 * 8**3))
    vol = fusion.TsdfVolume(0.02, device="cpu")
    assert vol._grid.hashmap().capacity() >= 9375


def test_a_frame_without_valid_depth_is_skipped_not_fatal():
    n, d = tilted_plane(0.0, z0=1.5)
    good = Frame(None, plane_depth(n, d), INTR)
    blind = Frame(None, np.zeros((H, W), np.float32), INTR)  # a camera against a wall
    far = Frame(None, np.full((H, W), 9.0, np.float32), INTR)  # all beyond depth_max_m
    vol = fusion.TsdfVolume(0.02, depth_max_m=6.0, device="cpu")
    assert vol.integrate(blind) is False and vol.integrate(far) is False
    assert vol.integrate(good) is True
    assert (vol.frames_integrated, vol.frames_skipped) == (1, 2)
    assert len(vol.mesh().triangles) > 100
    empty = fusion.TsdfVolume(0.02, depth_max_m=6.0, device="cpu")
    empty.integrate(blind)
    with pytest.raises(ConfigError, match="none of the 1 frames had valid depth.*depth_max_m"):
        empty.mesh()
    # its registration cloud is empty, not an error
    assert len(fusion.registration_cloud(blind, voxel_m=0.025).points) == 0


def test_tsdf_frames_shared_with_open3d_give_the_same_mesh_from_any_depth_dtype():
    # Open3D reads the frame's own memory (no copy); a float64 depth map is converted to a
    # temporary float32 one, which must stay alive for the call and give the same volume
    n, d = tilted_plane(0.1, z0=1.5)
    depth = plane_depth(n, d)
    rgb = np.full(depth.shape + (3,), 200, np.uint8)
    meshes = []
    for dt in (np.float32, np.float64):
        vol = fusion.TsdfVolume(0.02, depth_max_m=6.0, device="cpu")
        for _ in range(3):
            assert vol.integrate(Frame(rgb, depth.astype(dt), INTR))
        meshes.append(vol.mesh())
    np.testing.assert_array_equal(np.asarray(meshes[0].vertices), np.asarray(meshes[1].vertices))
    colours = np.asarray(meshes[0].vertex_colors)
    np.testing.assert_allclose(colours, 200 / 255, atol=1e-6)  # the reused colour buffer
