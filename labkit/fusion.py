"""Fusion of RGB-D frames into one world-frame point cloud (and Open3D's TSDF volume)."""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable
from typing import Any

import numpy as np

from labkit.camera import Frame, invert
from labkit.errors import ConfigError

__all__ = [
    "fuse_point_clouds",
    "merge_clouds",
    "TsdfVolume",
    "tsdf_fuse",
    "cloud_distance",
]

log = logging.getLogger(__name__)


def fuse_point_clouds(
    frames: Iterable[Frame],
    *,
    voxel_m: float | None = 0.01,
    stride: int = 1,
    depth_max_m: float | None = None,
):
    """Back-project every frame with its ``T_world_cam`` and merge the clouds.

    Parameters
    ----------
    frames : iterable of Frame
    voxel_m : float, metres, or None
        Voxel down-sampling of the merged cloud (None keeps every point).
    stride : int
        Pixel stride of the back-projection.
    depth_max_m : float, metres, optional
        Truncate depth beyond this (the room scan truncates at 6 m).

    Returns
    -------
    open3d.geometry.PointCloud in the world frame (coloured when the frames have colour).
    """
    import open3d as o3d

    merged = o3d.geometry.PointCloud()
    n = 0
    for frame in frames:
        merged += frame.to_pointcloud(stride=stride, depth_max_m=depth_max_m)
        n += 1
    if n == 0:
        raise ConfigError("fuse_point_clouds: no frames given")
    if voxel_m:
        merged = merged.voxel_down_sample(voxel_m)
    return merged


def merge_clouds(clouds: Iterable[Any], voxel_m: float | None = None):
    """Concatenate Open3D point clouds (points, colours, normals) into a new one, voxel
    down-sampled to ``voxel_m`` metres when given."""
    import open3d as o3d

    merged = o3d.geometry.PointCloud()
    for c in clouds:
        merged += c
    return merged.voxel_down_sample(voxel_m) if voxel_m else merged


def _tensor_device(device: str | None):
    """Open3D device: ``None`` / ``"auto"`` picks ``CUDA:0`` when this Open3D build has CUDA
    and a GPU is visible, else ``CPU:0``."""
    import open3d as o3d

    if device in (None, "auto"):
        return o3d.core.Device("CUDA:0" if o3d.core.cuda.is_available() else "CPU:0")
    if str(device).upper().startswith("CUDA") and not o3d.core.cuda.is_available():
        raise ConfigError(
            f"device={device!r}: this Open3D build sees no CUDA GPU; use device='cpu' (or "
            "'auto') or install a CUDA build of Open3D on a machine with a GPU"
        )
    return o3d.core.Device(str(device).upper().replace("CPU", "CPU:0").replace(":0:0", ":0"))


class TsdfVolume:
    """A truncated signed distance volume (Open3D's tensor ``VoxelBlockGrid``) that frames
    are integrated into one at a time, so that nothing but the volume is kept.

    Parameters
    ----------
    voxel_m : float, metres
        Voxel edge length.
    trunc_voxels : float
        Truncation distance of the signed distance, in voxels (Open3D's
        ``trunc_voxel_multiplier``; Open3D defaults to 8, 4 keeps thin structures and single views
        sharper: its skirts at occlusion edges are half as long).
    depth_max_m : float, metres
        Depth beyond this is not integrated.
    block_resolution : int
        Voxels per block edge (16: blocks of 16^3 voxels).
    block_count : int
        Initial capacity of the block hash map; it grows when exceeded. Each block holds
        ``block_resolution^3`` voxels allocated up front (1000 blocks of 16^3 voxels with
        colour: 82 MB), so a large initial count costs memory and seconds for nothing.
    device : "auto", "cpu" or "cuda:0"
        Where the volume lives; "auto" takes the GPU when Open3D has CUDA and one is visible.
    color : bool
        Integrate colour (frames without colour give grey).

    Notes
    -----
    The integration is a pinhole projection: lens distortion in the intrinsics is ignored
    (a warning is logged once), so undistort such frames first.
    """

    def __init__(
        self,
        voxel_m: float = 0.01,
        *,
        trunc_voxels: float = 4.0,
        depth_max_m: float = 6.0,
        block_resolution: int = 16,
        block_count: int = 1000,
        device: str | None = "auto",
        color: bool = True,
    ):
        import open3d as o3d

        if not (voxel_m > 0 and math.isfinite(voxel_m)):
            raise ConfigError(f"TSDF voxel_m={voxel_m!r}: must be a positive length in metres")
        if not trunc_voxels >= 1:
            raise ConfigError(f"TSDF trunc_voxels={trunc_voxels!r}: must be >= 1 voxel")
        if not depth_max_m > 0:
            raise ConfigError(f"TSDF depth_max_m={depth_max_m!r}: must be positive (metres)")
        self.voxel_m = float(voxel_m)
        self.trunc_voxels = float(trunc_voxels)
        self.depth_max_m = float(depth_max_m)
        self.device = _tensor_device(device)
        self.color = bool(color)
        names, dtypes, channels = ["tsdf", "weight"], [o3d.core.float32] * 2, [1, 1]
        if self.color:
            names.append("color")
            dtypes.append(o3d.core.float32)
            channels.append(3)
        self._grid = o3d.t.geometry.VoxelBlockGrid(
            attr_names=names,
            attr_dtypes=dtypes,
            attr_channels=channels,
            voxel_size=self.voxel_m,
            block_resolution=int(block_resolution),
            block_count=int(block_count),
            device=self.device,
        )
        self.frames_integrated = 0
        self._warned_distortion = False

    def integrate(self, frame: Frame, T_world_cam: np.ndarray | None = None) -> None:
        """Integrate one frame at ``T_world_cam`` (default: the frame's own pose)."""
        import open3d as o3d

        o3c = o3d.core
        intr = frame.intrinsics
        if intr.has_distortion and not self._warned_distortion:
            log.warning("TSDF integration ignores lens distortion: undistort the frames first")
            self._warned_distortion = True
        T = frame.T_world_cam if T_world_cam is None else np.asarray(T_world_cam, np.float64)
        K = o3c.Tensor(intr.K, o3c.float64)
        ext = o3c.Tensor(invert(T), o3c.float64)
        on_cpu = self.device.get_type() == o3c.Device.DeviceType.CPU

        def image(a: np.ndarray):
            img = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(a)))
            return img if on_cpu else img.to(self.device)

        depth = image(frame.depth.astype(np.float32, copy=False))
        blocks = self._grid.compute_unique_block_coordinates(
            depth, K, ext, 1.0, self.depth_max_m, self.trunc_voxels
        )
        if self.color:
            if frame.rgb is None:
                col = np.full(frame.depth.shape + (3,), 0.5, np.float32)
            else:
                col = np.multiply(frame.rgb, np.float32(1 / 255.0), dtype=np.float32)
            self._grid.integrate(
                blocks, depth, image(col), K, K, ext, 1.0, self.depth_max_m, self.trunc_voxels
            )
        else:
            self._grid.integrate(blocks, depth, K, ext, 1.0, self.depth_max_m, self.trunc_voxels)
        self.frames_integrated += 1

    def _check(self) -> None:
        if self.frames_integrated == 0:
            raise ConfigError("TsdfVolume: no frame integrated yet; call integrate(frame) first")

    def mesh(self, *, min_observations: int = 1):
        """The zero level set as a legacy ``open3d.geometry.TriangleMesh`` (metres, world
        frame, vertex colours and normals), from voxels seen in at least
        ``min_observations`` frames. Raises when it is empty (nothing observed)."""
        self._check()
        if min_observations < 1:
            raise ConfigError(f"min_observations={min_observations!r}: must be >= 1")
        # Open3D keeps voxels whose weight exceeds the threshold strictly
        grid_mesh = self._grid.extract_triangle_mesh(weight_threshold=min_observations - 0.5)
        mesh = grid_mesh.to_legacy()
        if len(mesh.vertices) == 0:
            raise ConfigError(
                f"TSDF mesh is empty after {self.frames_integrated} frames (min_observations="
                f"{min_observations}): check the poses, depth_max_m={self.depth_max_m} and "
                "that depth is in metres"
            )
        mesh.compute_vertex_normals()
        return mesh

    def point_cloud(self, *, min_observations: int = 1):
        """Surface points (the mesh's vertices, with colours and normals) as a legacy
        ``open3d.geometry.PointCloud``; Open3D 0.20's own point extraction of a
        ``VoxelBlockGrid`` returns no points on CPU, so the mesh is the source."""
        import open3d as o3d

        mesh = self.mesh(min_observations=min_observations)
        pcd = o3d.geometry.PointCloud(mesh.vertices)
        pcd.colors = mesh.vertex_colors
        pcd.normals = mesh.vertex_normals
        return pcd

    @property
    def n_blocks(self) -> int:
        """Allocated voxel blocks (memory grows with these)."""
        return int(self._grid.hashmap().size())


def tsdf_fuse(
    frames: Iterable[Frame],
    *,
    voxel_m: float = 0.01,
    trunc_voxels: float = 4.0,
    depth_max_m: float = 6.0,
    device: str | None = "auto",
) -> TsdfVolume:
    """Integrate frames (each at its ``T_world_cam``) into a :class:`TsdfVolume`.

    Extract with ``volume.mesh()`` or ``volume.point_cloud()``.
    """
    volume = TsdfVolume(
        voxel_m, trunc_voxels=trunc_voxels, depth_max_m=depth_max_m, device=device
    )
    for f in frames:
        volume.integrate(f)
    volume._check()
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
    depth_max_m: float | None = None,
    normals_radius_m: float | None = 0.1,
    normals_max_nn: int = 30,
):
    """World-frame cloud of one frame with normals oriented towards the camera.

    Normals use Open3D's hybrid KD-tree search (``normals_radius_m`` metres, at most
    ``normals_max_nn`` neighbours; the study's 0.1 m / 30), estimated in the camera frame
    and oriented towards the optical centre before the world transform, so that each
    normal points to where it was seen from. ``normals_radius_m=None`` skips normals.
    """
    import open3d as o3d

    pcd = frame.to_pointcloud(world=False, stride=stride, depth_max_m=depth_max_m)
    if normals_radius_m and len(pcd.points) >= 3:
        pcd.estimate_normals(
            o3d.geometry.KDTreeSearchParamHybrid(radius=normals_radius_m, max_nn=normals_max_nn)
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
