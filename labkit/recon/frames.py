"""A frame prepared for tracking: the scene's scale, its sparse cloud, depth consistency."""

from __future__ import annotations

import dataclasses
import logging
import math
from typing import Any

import numpy as np

from labkit.camera import Frame, Intrinsics, backproject
from labkit.errors import ConfigError
from labkit.poses import invert

log = logging.getLogger(__name__)

# --------------------------------------------------------------------------------------------
# Frames
# --------------------------------------------------------------------------------------------


def scene_depth(frame: Frame, depth_max_m: float | None = None) -> float:
    """Median valid depth (metres) of a frame: the scale the derived settings follow."""
    d = frame.depth[frame.depth > 0]
    if depth_max_m is not None:
        d = d[d <= depth_max_m]
    if d.size == 0:
        raise ConfigError(
            f"frame {frame.meta.get('name', '')!r} has no valid depth"
            + (f" within {depth_max_m} m (raise depth_max_m)" if depth_max_m else "")
        )
    return float(np.median(d))


def _camera_points(frame: Frame, depth_min_m: float, depth_max_m: float, stride: int = 1):
    """Camera-frame points (float64) and colours (float64 in [0, 1] or None) of valid pixels."""
    # the bounds at the depth map's own (float32) precision: a pixel exactly at depth_min_m
    # stays out
    pts, cols, _ = backproject(
        frame.depth, frame.intrinsics, frame.rgb, stride=stride,
        depth_min_m=np.float32(depth_min_m), depth_max_m=np.float32(depth_max_m),
    )
    return pts, None if cols is None else cols.astype(np.float64) / 255.0


def choose_voxel(frame: Frame, points: int = 6000, *, depth_max_m: float = 4.0) -> float:
    """The voxel (metres) at which ``frame``'s cloud holds about ``points`` points.

    A fixed point budget keeps ICP's cost and its conditioning the same from a table-top
    scan (millimetre voxels) to a room (centimetres). Found by bisection on a log scale.
    """
    import open3d as o3d

    pts, _ = _camera_points(frame, 0.0, depth_max_m)
    if len(pts) < 3 * points:
        raise ConfigError(
            f"frame {frame.meta.get('name', '')!r} has {len(pts)} valid depth pixels within "
            f"{depth_max_m} m: fewer than 3 x icp_points={points}; lower icp_points"
        )
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    lo, hi = math.log(1e-4), math.log(1.0)
    for _ in range(18):
        mid = 0.5 * (lo + hi)
        n = len(pcd.voxel_down_sample(math.exp(mid)).points)
        if n > points:
            lo = mid
        else:
            hi = mid
    return float(math.exp(0.5 * (lo + hi)))


@dataclasses.dataclass
class PreparedFrame:
    """A frame ready for registration: camera-frame cloud with normals (and colours)."""

    index: int
    cloud: Any  # open3d.geometry.PointCloud, camera frame
    timestamp: float = 0.0


def prepare_frame(
    frame: Frame,
    voxel_m: float,
    *,
    index: int = 0,
    depth_min_m: float = 0.1,
    depth_max_m: float = 4.0,
    normals_radius_voxels: float = 3.0,
    normals_max_nn: int = 30,
    use_color: bool = False,
) -> PreparedFrame:
    """Down-sample a frame's cloud to ``voxel_m`` and estimate its normals, once.

    Pixels are subsampled first with the largest stride (at most 4) whose sample spacing at
    the scene's depth stays under a third of the voxel (spacing grows as one over the square
    root of the share of valid pixels), so the voxel grid still sees every cell.
    """
    import open3d as o3d

    f = frame.intrinsics.fx
    near = max(depth_min_m, 1e-3)
    valid = max(float(np.mean(frame.depth > 0)), 1e-3)
    # sample spacing (pixels) grows as 1/sqrt(valid share) on sparse depth
    spacing = voxel_m * f * math.sqrt(valid) / (3.0 * max(scene_depth(frame), near))
    stride = max(1, min(4, int(spacing)))
    pts, cols = _camera_points(frame, depth_min_m, depth_max_m, stride)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    if use_color and cols is not None:
        pcd.colors = o3d.utility.Vector3dVector(cols)
    pcd = pcd.voxel_down_sample(voxel_m)
    if len(pcd.points) >= 3:
        pcd.estimate_normals(
            o3d.geometry.KDTreeSearchParamHybrid(normals_radius_voxels * voxel_m, normals_max_nn)
        )
        pcd.orient_normals_towards_camera_location(np.zeros(3))
    return PreparedFrame(index, pcd, float(frame.timestamp))


def depth_consistency(
    source_cam,
    target,
    T_target_source: np.ndarray,
    intrinsics: Intrinsics,
    voxel_m: float,
    *,
    cell_px: int = 8,
) -> float:
    """Share of image cells where two registered clouds agree in depth.

    Both clouds are projected into the source camera (``source_cam`` is in its frame,
    ``target`` in the target frame, ``T_target_source`` the source camera's pose there) on
    a grid of ``cell_px`` pixel cells, keeping the nearest depth per cell. Among cells both
    clouds reach, the share whose depths differ by less than ``max(3 voxels, 3 %)`` of the
    depth. A right registration scores 0.8-1.0 on real and rendered frames; a wrong one that
    ICP's fitness accepts (the floor matched, the walls not) scores far lower.

    Returns NaN when the clouds share no cell.
    """
    W = intrinsics.width // cell_px + 1
    H = intrinsics.height // cell_px + 1
    T = invert(T_target_source)

    def zbuffer(pts: np.ndarray) -> np.ndarray:
        z = pts[:, 2]
        front = z > 1e-3
        pts, z = pts[front], z[front]
        u = (intrinsics.fx * pts[:, 0] / z + intrinsics.cx) / cell_px
        v = (intrinsics.fy * pts[:, 1] / z + intrinsics.cy) / cell_px
        inside = (u >= 0) & (u < W - 1) & (v >= 0) & (v < H - 1)
        idx = v[inside].astype(np.int64) * W + u[inside].astype(np.int64)
        buf = np.full(W * H, np.inf)
        np.minimum.at(buf, idx, z[inside])
        return buf

    tgt = np.asarray(target.points) @ T[:3, :3].T + T[:3, 3]
    z_t = zbuffer(tgt)
    z_s = zbuffer(np.asarray(source_cam.points))
    both = np.isfinite(z_t) & np.isfinite(z_s)
    if not both.any():
        return float("nan")
    tol = np.maximum(3.0 * voxel_m, 0.03 * z_s[both])
    return float(np.mean(np.abs(z_s[both] - z_t[both]) < tol))
