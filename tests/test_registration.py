import numpy as np
import open3d as o3d
import pytest

from labkit import poses as ps
from labkit.metrics import mesh_distances
from labkit.recon import meshing, registration


def _room_corner(rng, n=30_000):
    """Three orthogonal planes (floor and two walls): ICP is well constrained."""
    k = n // 3
    floor = np.c_[rng.uniform(0, 2, k), rng.uniform(0, 2, k), np.zeros(k)]
    wall1 = np.c_[np.zeros(k), rng.uniform(0, 2, k), rng.uniform(0, 2, k)]
    wall2 = np.c_[rng.uniform(0, 2, k), np.zeros(k), rng.uniform(0, 2, k)]
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.r_[floor, wall1, wall2]))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.1, max_nn=30))
    return pcd


def test_gated_icp_recovers_a_small_offset(rng):
    target = _room_corner(rng)
    true = ps.make_pose(ps.rot_z(np.radians(1.0)), [0.02, -0.015, 0.01])
    source = o3d.geometry.PointCloud(target).transform(np.linalg.inv(true))
    res = registration.refine(
        source, target, np.eye(4), threshold_m=0.1, max_iterations=50, max_correction_m=0.05
    )
    assert res.accepted, res.reason
    dt, dr = registration.correction_size(true, res.transformation)
    assert dt < 1e-3 and dr < 0.05
    assert res.fitness > 0.95 and res.inlier_rmse < 1e-3


def test_refinement_larger_than_the_uncertainty_is_rejected(rng):
    target = _room_corner(rng)
    true = ps.make_pose(None, [0.04, 0.0, 0.0])
    source = o3d.geometry.PointCloud(target).transform(np.linalg.inv(true))
    res = registration.refine(source, target, np.eye(4), threshold_m=0.1, max_correction_m=0.02)
    assert not res.accepted
    assert "translation jump" in res.reason
    np.testing.assert_array_equal(res.transformation, np.eye(4))  # the initial pose is kept


def test_low_fitness_is_rejected(rng):
    target = _room_corner(rng)
    source = o3d.geometry.PointCloud(target).translate([5.0, 5.0, 5.0])
    res = registration.refine(source, target, np.eye(4), threshold_m=0.05, min_fitness=0.3)
    assert not res.accepted and "fitness" in res.reason


def test_pose_graph_spreads_a_loop_closure_error():
    # three nodes on a line; odometry says 1 m steps, a loop edge says node 2 is at 1.9 m
    info = np.eye(6) * 100
    odo = [ps.make_pose(None, [i * 1.0, 0, 0]) for i in range(3)]
    step = ps.make_pose(None, [1.0, 0, 0])
    edges = [
        (0, 1, step, info, False),
        (1, 2, step, info, False),
        (0, 2, ps.make_pose(None, [1.9, 0, 0]), info * 10, True),
    ]
    out = registration.pose_graph(odo, edges)
    np.testing.assert_allclose(out[0], np.eye(4), atol=1e-9)
    x2 = out[2][0, 3]
    assert 1.9 <= x2 < 1.95  # pulled towards the stronger loop measurement
    assert 0.9 < out[1][0, 3] < 1.0


def test_poisson_mesh_of_a_sphere(rng):
    v = rng.normal(size=(20_000, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(0.1 * v))
    pcd.normals = o3d.utility.Vector3dVector(v)
    mesh = meshing.poisson_mesh(pcd, depth=7, smooth_iterations=2, crop_to_cloud=False)
    r = np.linalg.norm(np.asarray(mesh.vertices), axis=1)
    assert np.abs(r - 0.1).mean() < 0.001
    gt = o3d.geometry.TriangleMesh.create_sphere(0.1, resolution=100)
    d = mesh_distances(meshing.mesh_points(mesh, 20_000), gt)
    assert d.mean() < 0.001
    with pytest.raises(Exception, match="normals"):
        meshing.poisson_mesh(o3d.geometry.PointCloud(pcd.points))


def test_multiscale_icp_refines_beyond_the_coarse_level(rng):
    clean = _room_corner(rng, 60_000)
    noisy = np.asarray(clean.points) + rng.normal(0, 0.005, (len(clean.points), 3))
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(noisy))
    true = ps.make_pose(ps.rot_z(np.radians(1.5)), [0.03, -0.02, 0.01])
    src_pts = np.asarray(clean.points) + rng.normal(0, 0.005, (len(clean.points), 3))
    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src_pts)).transform(
        np.linalg.inv(true)
    )
    levels = [(0.05, 0.1, 50), (0.025, 0.04, 30), (0.0125, 0.016, 30)]
    res = registration.refine_multiscale(
        source, target, np.eye(4), levels=levels, max_correction_m=0.1
    )
    assert res.accepted, res.reason
    dt, dr = registration.correction_size(true, res.transformation)
    assert dt < 0.002 and dr < 0.1
    bad = registration.refine_multiscale(
        source, target, np.eye(4), levels=levels, max_correction_m=0.01
    )
    assert not bad.accepted and "translation jump" in bad.reason
    np.testing.assert_array_equal(bad.transformation, np.eye(4))
    # each level's source thinned to 10 k points (the study path's panorama ICP): still
    # within a millimetre and 0.05 deg of the truth, and finer than the coarse level alone
    coarse = registration.refine_multiscale(source, target, np.eye(4), levels=levels[:1])
    thin = registration.refine_multiscale(
        source, target, np.eye(4), levels=levels, max_source_points=10_000
    )
    assert thin.accepted, thin.reason
    dt1, dr1 = registration.correction_size(true, thin.transformation)
    dt0, dr0 = registration.correction_size(true, coarse.transformation)
    assert dt1 < 0.001 and dr1 < 0.05
    assert dt1 < dt0 and dr1 < dr0
