"""Per-view clouds of a figure or a pan."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from labkit import parallel
from labkit.camera import Frame
from labkit.recon import fusion
from labkit.scans.params import (
    MobileScanParams,
    PanCloudParams,
    RoomScanParams,
)

if TYPE_CHECKING:
    pass

# Per-view clouds
# --------------------------------------------------------------------------------------------


def figure_frame_cloud(
    frame: Frame,
    *,
    crop_center: Sequence[float],
    crop_size: Sequence[float],
    normals_radius_m: float,
    normals_max_nn: int,
    sor_neighbors: int,
    sor_std_ratio: float,
    stride: int = 1,
):
    """One view of the figure scan: cloud with camera-oriented normals, world transform,
    crop to the object's box, statistical outlier removal (the study's per-frame steps)."""
    pcd = fusion.frame_cloud(
        frame, stride=stride, normals_radius_m=normals_radius_m, normals_max_nn=normals_max_nn
    )
    pcd = fusion.crop_box(pcd, crop_center, crop_size)
    return fusion.remove_outliers(pcd, sor_neighbors, sor_std_ratio)


def pan_clouds(
    frames: list[Frame],
    *,
    voxel_m: float,
    depth_max_m: float,
    stride: int,
    sor_neighbors: int,
    sor_std_ratio: float,
) -> list[Any]:
    """Per-frame world clouds of a room-scale pan, without normals (estimated once after
    merging): back-projection up to ``depth_max_m``, voxel down-sampling, outlier removal."""
    out = []
    for f in frames:
        pcd = f.to_pointcloud(stride=stride, depth_max_m=depth_max_m)
        if voxel_m:
            pcd = pcd.voxel_down_sample(voxel_m)
        out.append(fusion.remove_outliers(pcd, sor_neighbors, sor_std_ratio))
    return out


def view_clouds(frames: list[Frame], p: RoomScanParams | MobileScanParams) -> list[Any]:
    """The per-view clouds of a room or mobile scan's pan: labkit's registration clouds at
    ``registration_voxel_m`` (:func:`labkit.recon.fusion.registration_cloud`: one pass over the
    image, normals from the pixel grid, no outlier removal) when the mesh is a TSDF
    (``mesh_method="tsdf"``: the surface comes from the frames, the clouds only register
    them), else the study's full clouds (:func:`pan_clouds`)."""
    if p.mesh_method == "tsdf":  # numpy per frame: on both cores (parallel.thread_map)
        return parallel.thread_map(
            lambda f: fusion.registration_cloud(
                f, voxel_m=p.registration_voxel_m, depth_max_m=p.depth_max_m
            ),
            frames,
        )
    return pan_clouds(frames, **_pan_cloud_kw(p))


def _sector_voxels(p: RoomScanParams | MobileScanParams) -> dict[str, Any]:
    """The sector ICP's resolution: the study's clouds are both down-sampled to
    ``icp_voxel_m``; labkit's registration clouds are the target as they are (with their
    normals) and only the source is down-sampled to ``icp_voxel_m``."""
    if p.mesh_method == "tsdf":
        return {"voxel_m": None, "source_voxel_m": p.icp_voxel_m}
    return {"voxel_m": p.icp_voxel_m}


def _pan_cloud_kw(p: PanCloudParams) -> dict[str, Any]:
    """:func:`pan_clouds`' keywords from a scan's parameters."""
    return dict(
        voxel_m=p.voxel_m,
        depth_max_m=p.depth_max_m,
        stride=p.stride,
        sor_neighbors=p.sor_neighbors,
        sor_std_ratio=p.sor_std_ratio,
    )


# --------------------------------------------------------------------------------------------
