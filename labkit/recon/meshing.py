"""Meshing: screened Poisson with density trimming and smoothing; STL in millimetres."""

from __future__ import annotations

import numpy as np

from labkit.errors import ConfigError

__all__ = ["poisson_mesh", "mesh_points"]


def poisson_mesh(
    pcd,
    *,
    depth: int = 8,
    density_quantile: float = 0.02,
    smooth_iterations: int = 5,
    scale: float = 1.1,
    crop_to_cloud: bool = True,
):
    """Screened Poisson surface reconstruction (Open3D) of an oriented point cloud.

    Parameters
    ----------
    pcd : open3d.geometry.PointCloud with normals
    depth : octree depth (the study's 8)
    density_quantile : vertices whose Poisson density is below this quantile are removed
        (they are extrapolated surface far from any sample)
    smooth_iterations : iterations of simple Laplacian smoothing (0 = none)
    scale : Poisson's bounding-box scale
    crop_to_cloud : also crop the mesh to the cloud's bounding box

    Returns
    -------
    open3d.geometry.TriangleMesh (metres) with vertex normals
    """
    import open3d as o3d

    if not pcd.has_normals():
        raise ConfigError("poisson_mesh needs an oriented point cloud: estimate normals first")
    if len(pcd.points) < 100:
        raise ConfigError(f"poisson_mesh got {len(pcd.points)} points: too few for a surface")
    if not 0 <= density_quantile < 1:
        raise ConfigError(f"density_quantile={density_quantile}: must be in [0, 1)")
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        mesh, densities = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
            pcd, depth=depth, scale=scale, linear_fit=False, n_threads=1
        )
    dens = np.asarray(densities)
    if density_quantile > 0 and len(dens):
        mesh.remove_vertices_by_mask(dens < np.quantile(dens, density_quantile))
    if crop_to_cloud:
        bbox = pcd.get_axis_aligned_bounding_box()
        mesh = mesh.crop(bbox)
    if smooth_iterations > 0:
        mesh = mesh.filter_smooth_simple(number_of_iterations=smooth_iterations)
    mesh.remove_degenerate_triangles()
    mesh.remove_unreferenced_vertices()
    mesh.compute_vertex_normals()
    return mesh


def mesh_points(mesh, n: int = 200_000, seed: int = 0) -> np.ndarray:
    """Points sampled uniformly (by area) on a mesh, ``(n, 3)`` metres; for metrics."""
    import open3d as o3d

    if len(mesh.triangles) == 0:
        return np.zeros((0, 3))
    o3d.utility.random.seed(int(seed))
    return np.asarray(mesh.sample_points_uniformly(number_of_points=n).points)
