"""Fusion and meshing: the study's Poisson path and labkit's TSDF path."""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from labkit.camera import Frame
from labkit.errors import ConfigError
from labkit.progress import progress
from labkit.recon import fusion
from labkit.recon.meshing import poisson_mesh
from labkit.scans.clouds import _pan_cloud_kw, pan_clouds
from labkit.scans.params import (
    MobileScanParams,
    RoomScanParams,
)
from labkit.scans.results import ScanResult, Timer

if TYPE_CHECKING:
    pass

log = logging.getLogger(__name__)

# Fusion and meshing
# --------------------------------------------------------------------------------------------


def fuse(clouds, voxel_m: float, normals_radius_m: float, normals_max_nn: int, viewpoints):
    """Merge clouds, down-sample, estimate normals once, orient them towards the nearest of
    the scan positions ``viewpoints`` ((V, 3), metres; the room is seen from inside)."""
    import open3d as o3d
    from scipy.spatial import cKDTree

    fused = fusion.merge_clouds(clouds, voxel_m)
    fused.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(normals_radius_m, normals_max_nn))
    pts = np.asarray(fused.points)
    n = np.asarray(fused.normals)
    vp = np.asarray(viewpoints, dtype=np.float64).reshape(-1, 3)
    _, idx = cKDTree(vp).query(pts)
    flip = np.einsum("ij,ij->i", n, vp[idx] - pts) < 0
    n[flip] *= -1
    fused.normals = o3d.utility.Vector3dVector(n)
    return fused


def mesh_cloud(
    pcd,
    *,
    voxel_m: float,
    sor_neighbors: int,
    sor_std_ratio: float,
    depth: int,
    density_quantile: float,
    smooth_iterations: int,
    normals_radius_m: float = 0.1,
    normals_max_nn: int = 30,
    orient_towards: Sequence[float] | None = None,
):
    """The study's meshing stage: uniform down-sampling, another outlier pass, (re-)oriented
    normals, screened Poisson, trimming of low-density vertices, Laplacian smoothing."""
    import open3d as o3d

    down = pcd.voxel_down_sample(voxel_m) if voxel_m else pcd
    down = fusion.remove_outliers(down, sor_neighbors, sor_std_ratio)
    if not down.has_normals():
        down.estimate_normals(
            o3d.geometry.KDTreeSearchParamHybrid(normals_radius_m, normals_max_nn)
        )
        if orient_towards is not None:
            down.orient_normals_towards_camera_location(np.asarray(orient_towards, float))
    return poisson_mesh(
        down, depth=depth, density_quantile=density_quantile, smooth_iterations=smooth_iterations
    )


#: What a room or mobile scan's mesh can be made by: the study's screened Poisson of the fused
#: cloud, or a truncated signed distance volume of the frames at their final poses.
MESH_METHODS = ("poisson", "tsdf")


def check_mesh_options(mesh_method: str, tsdf_voxel_m: float, tsdf_trunc_voxels: float) -> str:
    """``mesh_method`` when it and the TSDF settings are valid, else a ConfigError naming the
    key and what it may be (before a scan starts, not after its acquisition)."""
    if mesh_method not in MESH_METHODS:
        raise ConfigError(
            f"mesh_method={mesh_method!r}: use 'poisson' (the study's screened Poisson of the "
            "fused cloud) or 'tsdf' (a TSDF volume of the frames at their final poses)"
        )
    if not (isinstance(tsdf_voxel_m, int | float) and 0 < tsdf_voxel_m <= 0.5):
        raise ConfigError(f"tsdf_voxel_m={tsdf_voxel_m!r}: a voxel edge in metres, in (0, 0.5]")
    if not (isinstance(tsdf_trunc_voxels, int | float) and tsdf_trunc_voxels >= 1):
        raise ConfigError(f"tsdf_trunc_voxels={tsdf_trunc_voxels!r}: must be >= 1 voxel")
    return mesh_method


def scan_mesh(
    params: RoomScanParams | MobileScanParams, fused, frames, poses, method: str | None = None
):
    """A room or mobile scan's mesh by ``method`` (default ``params.mesh_method``): screened
    Poisson of the fused cloud, or the TSDF of the frames at ``poses``."""
    method = method or params.mesh_method
    if method == "tsdf":
        return tsdf_volume(frames, poses, params).mesh()
    return poisson_mesh(
        fused,
        depth=params.poisson_depth,
        density_quantile=params.density_quantile,
        smooth_iterations=params.smooth_iterations,
    )


def fuse_and_mesh(
    p: RoomScanParams | MobileScanParams, timer: Timer, clouds, frames, poses, viewpoints
):
    """The surface of a room or mobile scan from its placed clouds and frames.

    ``mesh_method="poisson"`` (the study's path): the clouds merged, down-sampled to
    ``voxel_m`` and given normals towards the nearest of ``viewpoints`` (:func:`fuse`, timed
    as "fusion"), then screened Poisson (timed as "mesh"). ``"tsdf"`` (labkit's): every frame
    integrated at its final pose into one TSDF volume (timed as "fusion"), its zero level set
    extracted once (timed as "mesh"); the fused cloud is the mesh's vertices.

    Returns
    -------
    fused cloud, mesh (None when ``p.mesh`` is off)
    """
    if p.mesh_method == "tsdf":
        with timer.stage("fusion"):
            volume = tsdf_volume(frames, poses, p)
        with timer.stage("mesh"):
            mesh = volume.mesh()
        fused = fusion.mesh_vertex_cloud(mesh)
        return fused, (mesh if p.mesh else None)
    with timer.stage("fusion"):
        fused = fuse(clouds, p.voxel_m, p.normals_radius_m, p.normals_max_nn, viewpoints)
    if not p.mesh:
        return fused, None
    with timer.stage("mesh"):
        return fused, scan_mesh(p, fused, frames, poses)


def tsdf_volume(frames: Sequence[Frame], poses: np.ndarray, p: RoomScanParams | MobileScanParams):
    """Every frame integrated at its final pose (``poses``) into a
    :class:`labkit.recon.fusion.TsdfVolume` of the scan's ``tsdf_voxel_m`` / ``tsdf_trunc_voxels``
    / ``depth_max_m``."""
    poses = np.asarray(poses, dtype=np.float64)
    if poses.shape != (len(frames), 4, 4):
        raise ConfigError(f"tsdf_volume: poses {poses.shape} for {len(frames)} frames")
    volume = fusion.TsdfVolume(
        p.tsdf_voxel_m,
        trunc_voxels=p.tsdf_trunc_voxels,
        depth_max_m=p.depth_max_m,
        color=p.tsdf_color,
    )
    fusion.integrate_frames(
        volume, frames, poses,
        wrap=lambda it: progress(it, total=len(frames), desc="fusion", unit="frame"),
    )
    if volume.frames_skipped:
        log.warning(
            "TSDF: %d of %d frames had no valid depth within depth_max_m=%g and were skipped",
            volume.frames_skipped,
            len(frames),
            p.depth_max_m,
        )
    return volume


def remesh(result: ScanResult, mesh_method: str, **overrides: Any) -> ScanResult:
    """The same room or mobile scan meshed by ``mesh_method``, without scanning again.

    The registration is the scan's own: every frame stays at its final pose
    (``result.poses``). Poisson meshes the study's fused cloud: ``result.cloud`` when the scan
    made one (``mesh_method="poisson"``), else the study's per-view clouds of the frames at
    their final poses, fused (:func:`pan_clouds`, :func:`fuse`; timed as "fusion", and the
    copy's ``cloud`` is that fused cloud); the TSDF integrates ``result.frames`` at
    ``result.poses``. Meshing settings are the scan's own parameters (``result.params``) with
    ``overrides`` (e.g. ``tsdf_voxel_m=0.01``). Returns a copy of ``result`` with the new
    mesh, ``mesh_method`` and "mesh" time; everything else is shared.
    """
    if not isinstance(result.params, RoomScanParams | MobileScanParams):
        raise ConfigError("remesh: only a room or mobile scan (a ScanResult with its params)")
    params = result.params.replace(mesh_method=mesh_method, **overrides)
    check_mesh_options(params.mesh_method, params.tsdf_voxel_m, params.tsdf_trunc_voxels)
    timer = Timer()
    timer.times = {k: v for k, v in result.timer.times.items() if k != "mesh"}
    fused = result.cloud
    if mesh_method == "poisson" and result.params.mesh_method != "poisson":
        placed = [
            dataclasses.replace(f, T_world_cam=T)
            for f, T in zip(result.frames, result.poses, strict=True)
        ]
        timer.times.pop("fusion", None)
        with timer.stage("fusion"):
            clouds = pan_clouds(placed, **_pan_cloud_kw(params))
            fused = fuse(
                clouds,
                params.voxel_m,
                params.normals_radius_m,
                params.normals_max_nn,
                result.poses[:, :3, 3],
            )
    with timer.stage("mesh"):
        mesh = scan_mesh(params, fused, result.frames, result.poses)
    return dataclasses.replace(
        result, cloud=fused, mesh=mesh, mesh_method=mesh_method, timer=timer, params=params
    )


# --------------------------------------------------------------------------------------------
