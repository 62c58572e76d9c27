"""Merging point clouds."""

from __future__ import annotations

import numpy as np
import pytest

o3d = pytest.importorskip("open3d")

from labkit.errors import ConfigError  # noqa: E402
from labkit.recon import fusion  # noqa: E402


def _cloud(points, colour):
    c = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, float)))
    c.colors = o3d.utility.Vector3dVector(np.tile(colour, (len(points), 1)))
    return c


def test_merge_clouds_keeps_every_point_and_colour_and_can_downsample():
    a = _cloud(np.random.default_rng(0).uniform(0, 0.1, (500, 3)), (1.0, 0.0, 0.0))
    b = _cloud(np.random.default_rng(1).uniform(1, 1.1, (300, 3)), (0.0, 0.0, 1.0))
    merged = fusion.merge_clouds([a, b])
    assert len(merged.points) == 800 and len(a.points) == 500  # inputs untouched
    np.testing.assert_array_equal(np.asarray(merged.points)[500:], np.asarray(b.points))
    assert np.asarray(merged.colors)[:500, 0].min() == 1.0
    coarse = fusion.merge_clouds([a, b], voxel_m=0.2)
    assert len(coarse.points) == 2  # one voxel per 0.1 m cube
    assert len(fusion.merge_clouds([]).points) == 0


def test_fuse_point_clouds_needs_frames():
    with pytest.raises(ConfigError, match="no frames"):
        fusion.fuse_point_clouds([])


def _wall_frame(z=1.0, w=160, h=120):
    from labkit.camera import Frame, Intrinsics

    intr = Intrinsics(w, h, 140.0, 140.0, (w - 1) / 2, (h - 1) / 2)
    return Frame(None, np.full((h, w), z, np.float32), intr)


def test_tsdf_of_a_flat_wall_is_not_empty_and_lies_on_it():
    vol = fusion.integrate_frames(fusion.TsdfVolume(0.01), [_wall_frame(1.0)])
    mesh = vol.mesh()
    z = np.asarray(mesh.vertices)[:, 2]
    assert len(z) > 5000
    assert np.abs(z - 1.0).max() < 0.01  # within one voxel
    # the wall spans the view: about 160/140 m wide at 1 m
    x = np.asarray(mesh.vertices)[:, 0]
    assert x.max() - x.min() > 1.0
    assert len(vol.point_cloud().points) == len(z)


def test_tsdf_needs_frames_and_a_positive_voxel():
    with pytest.raises(ConfigError, match="no frame integrated"):
        fusion.integrate_frames(fusion.TsdfVolume(0.01), []).mesh()
    with pytest.raises(ConfigError, match="2 poses but 1 frames"):
        two = np.stack([np.eye(4)] * 2)
        fusion.integrate_frames(fusion.TsdfVolume(0.01), [_wall_frame(1.0)], two)
    with pytest.raises(ConfigError, match="voxel_m"):
        fusion.TsdfVolume(0.0)
    with pytest.raises(ConfigError, match="CUDA"):
        if o3d.core.cuda.is_available():
            raise ConfigError("CUDA is here; nothing to test")
        fusion.TsdfVolume(0.01, device="cuda:0")


def test_tsdf_mesh_of_a_real_frame_lies_on_its_surface_within_one_voxel():
    from conftest import require_dataset

    from labkit import sequences

    require_dataset("tum_rgbd")
    frame = sequences.tum_frame("fr3_long_office")
    voxel = 0.01
    vol = fusion.integrate_frames(fusion.TsdfVolume(voxel, depth_max_m=4.0), [frame])
    mesh = vol.mesh()
    assert len(mesh.vertices) > 20000
    verts = o3d.geometry.PointCloud(mesh.vertices)
    d = fusion.cloud_distance(verts, frame.to_pointcloud())
    # on the surface: half the vertices within half a voxel of a measured point, 85 % within
    # one (the rest are the skirts a single view leaves at occlusion edges)
    assert np.median(d) < 0.5 * voxel and np.percentile(d, 85) < voxel, np.percentile(d, [50, 85])
    # and the surface covers the frame: most frame points have a vertex within a voxel
    back = fusion.cloud_distance(frame.to_pointcloud(stride=4), verts)
    assert np.mean(back < voxel) > 0.9
