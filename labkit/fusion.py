"""Fusion of RGB-D frames into one world-frame point cloud (and Open3D's TSDF volume)."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np

from labkit.camera import Frame
from labkit.errors import ConfigError

__all__ = ["fuse_point_clouds", "merge_clouds", "tsdf_fuse", "cloud_distance"]


def fuse_point_clouds(
    frames: Iterable[Frame],
    *,
    voxel_size: float | None = 0.01,
    stride: int = 1,
    depth_max: float | None = None,
):
    """Back-project every frame with its ``T_world_cam`` and merge the clouds.

    Parameters
    ----------
    frames : iterable of Frame
    voxel_size : float, metres, or None
        Voxel down-sampling of the merged cloud (None keeps every point).
    stride : int
        Pixel stride of the back-projection.
    depth_max : float, metres, optional
        Truncate depth beyond this (the room scan truncates at 6 m).

    Returns
    -------
    open3d.geometry.PointCloud in the world frame (coloured when the frames have colour).
    """
    import open3d as o3d

    merged = o3d.geometry.PointCloud()
    n = 0
    for frame in frames:
        merged += frame.to_pointcloud(stride=stride, depth_max=depth_max)
        n += 1
    if n == 0:
        raise ConfigError("fuse_point_clouds: no frames given")
    if voxel_size:
        merged = merged.voxel_down_sample(voxel_size)
    return merged


def merge_clouds(clouds: Iterable[Any], voxel_m: float | None = None):
    """Concatenate Open3D point clouds (points, colours, normals) into a new one, voxel
    down-sampled to ``voxel_m`` metres when given."""
    import open3d as o3d

    merged = o3d.geometry.PointCloud()
    for c in clouds:
        merged += c
    return merged.voxel_down_sample(voxel_m) if voxel_m else merged


def tsdf_fuse(
    frames: Iterable[Frame],
    *,
    voxel_size: float = 0.01,
    sdf_trunc: float | None = None,
    depth_max: float = 6.0,
):
    """Integrate frames into Open3D's scalable TSDF volume; returns the volume.

    ``sdf_trunc`` defaults to 4 voxels. Extract with ``volume.extract_triangle_mesh()`` or
    ``volume.extract_point_cloud()``. Distortion in the intrinsics is ignored (TSDF uses a
    pinhole), so undistort first.
    """
    import open3d as o3d

    from labkit.camera import invert

    volume = o3d.pipelines.integration.ScalableTSDFVolume(
        voxel_length=voxel_size,
        sdf_trunc=sdf_trunc or 4 * voxel_size,
        color_type=o3d.pipelines.integration.TSDFVolumeColorType.RGB8,
    )
    for f in frames:
        rgb = f.rgb if f.rgb is not None else np.full(f.depth.shape + (3,), 128, np.uint8)
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray(rgb)),
            o3d.geometry.Image(np.ascontiguousarray(f.depth)),
            depth_scale=1.0,
            depth_trunc=depth_max,
            convert_rgb_to_intensity=False,
        )
        volume.integrate(rgbd, f.intrinsics.to_open3d(), invert(f.T_world_cam))
    return volume


def cloud_distance(source, target) -> np.ndarray:
    """Distance (metres) from each point of ``source`` to its nearest point in ``target``."""
    return np.asarray(source.compute_point_cloud_distance(target))


def pose_consistency(frames: list[Frame], reference: int = 0, *, stride: int = 2) -> np.ndarray:
    """Mean nearest-neighbour distance (metres) from each frame's world cloud to the reference
    frame's: a few millimetres when the poses and their convention are right."""
    ref = frames[reference].to_pointcloud(stride=stride)
    return np.array(
        [float(cloud_distance(f.to_pointcloud(stride=stride), ref).mean()) for f in frames]
    )


def frame_cloud(
    frame: Frame,
    *,
    stride: int = 1,
    depth_max: float | None = None,
    normals_radius: float | None = 0.1,
    normals_max_nn: int = 30,
):
    """World-frame cloud of one frame with normals oriented towards the camera.

    Normals use Open3D's hybrid KD-tree search (``normals_radius`` metres, at most
    ``normals_max_nn`` neighbours; the study's 0.1 m / 30), estimated in the camera frame
    and oriented towards the optical centre before the world transform, so that each
    normal points to where it was seen from. ``normals_radius=None`` skips normals.
    """
    import open3d as o3d

    pcd = frame.to_pointcloud(world=False, stride=stride, depth_max=depth_max)
    if normals_radius and len(pcd.points) >= 3:
        pcd.estimate_normals(
            o3d.geometry.KDTreeSearchParamHybrid(radius=normals_radius, max_nn=normals_max_nn)
        )
        pcd.orient_normals_towards_camera_location(np.zeros(3))
    return pcd.transform(frame.T_world_cam)


def crop_box(pcd, center, size):
    """Keep the points inside an axis-aligned box (``center`` and ``size`` in metres)."""
    import open3d as o3d

    c = np.asarray(center, dtype=np.float64)
    half = 0.5 * np.asarray(size, dtype=np.float64)
    if np.any(half <= 0):
        raise ConfigError(f"crop_box size {size!r}: every side must be positive")
    box = o3d.geometry.AxisAlignedBoundingBox(c - half, c + half)
    return pcd.crop(box)


def remove_outliers(pcd, nb_neighbors: int = 100, std_ratio: float = 2.0):
    """Statistical outlier removal (the study's 100 neighbours, 2.0 sigma).

    Returns the filtered cloud; clouds with fewer points than ``nb_neighbors`` come back
    unchanged (the statistic is undefined there).
    """
    if len(pcd.points) <= nb_neighbors:
        return pcd
    filtered, _ = pcd.remove_statistical_outlier(nb_neighbors=nb_neighbors, std_ratio=std_ratio)
    return filtered
