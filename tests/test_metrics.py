"""Metric functions on analytic cases with known answers."""

import math

import numpy as np
import open3d as o3d
import pytest

from labkit import metrics as M


def _sphere(n, r, rng):
    v = rng.normal(size=(n, 3))
    return r * v / np.linalg.norm(v, axis=1, keepdims=True)


def _plane(n, rng, size=1.0):
    xy = rng.uniform(-size / 2, size / 2, (n, 2))
    return np.c_[xy, np.zeros(n)]


def test_sphere_with_known_noise(rng):
    r, sigma = 0.1, 0.001
    gt_mesh = o3d.geometry.TriangleMesh.create_sphere(r, resolution=200)
    gt = _sphere(200_000, r, rng)
    dirs = _sphere(50_000, 1.0, rng)
    recon = dirs * (r + rng.normal(0, sigma, (50_000, 1)))
    m = M.reconstruction_metrics(recon, gt, tau_m=0.002, gt_mesh=gt_mesh)
    # radial noise: the mean distance is sigma * sqrt(2 / pi)
    assert m["accuracy_mm"] == pytest.approx(1000 * sigma * math.sqrt(2 / math.pi), rel=0.05)
    # P(|N(0, 1 mm)| < 2 mm) = 95.4 %
    assert m["precision_pct"] == pytest.approx(95.45, abs=0.7)
    # truth samples 1.6 mm apart laterally plus the noise: a few exceed 2 mm
    assert 95 < m["completeness_pct"] < 99.5
    assert m["points"] == 50_000 and m["tau_mm"] == 2.0


def test_shifted_plane_accuracy_equals_the_shift(rng):
    gt = _plane(200_000, rng)
    recon = _plane(20_000, rng, size=0.8) + [0, 0, 0.005]
    square = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(
            [[-0.5, -0.5, 0], [0.5, -0.5, 0], [0.5, 0.5, 0], [-0.5, 0.5, 0]]
        ),
        o3d.utility.Vector3iVector([[0, 1, 2], [0, 2, 3]]),
    )
    m = M.reconstruction_metrics(recon, gt, tau_m=0.01, gt_mesh=square)
    assert m["accuracy_mm"] == pytest.approx(5.0, abs=1e-3)  # exact point-to-surface
    assert m["precision_pct"] == 100.0
    # to the nearest of the 200k samples (2.2 mm apart) the distance is a little larger
    m_samples = M.reconstruction_metrics(recon, gt, tau_m=0.01)
    assert 5.0 < m_samples["accuracy_mm"] < 5.3
    m2 = M.reconstruction_metrics(recon, gt, tau_m=0.002)
    assert m2["fscore"] == 0.0


def test_half_missing_surface_gives_half_completeness(rng):
    gt = _plane(200_000, rng)
    recon = gt[gt[:, 0] < 0][::4]
    m = M.reconstruction_metrics(recon, gt, tau_m=0.01)
    assert m["completeness_pct"] == pytest.approx(50.0, abs=1.5)
    assert m["precision_pct"] == 100.0
    p, r = 1.0, m["completeness_pct"] / 100
    assert m["fscore"] == pytest.approx(2 * p * r / (p + r))
    gap = M.voxel_gap_pct(recon, gt, voxel_m=0.05)
    assert gap == pytest.approx(50.0, abs=3.0)
    assert M.voxel_gap_pct(gt, gt) == 0.0
    assert M.voxel_gap_pct(np.zeros((0, 3)), gt) == 100.0


def test_voxel_gap_counts_the_voxels_row_sets_would(rng):
    """The packed 1-D voxel keys give the share that sets of (i, j, k) rows give, on a cloud
    across the origin, on one that is too wide to pack (rows then) and on equal keys."""

    def by_rows(recon, gt, voxel_m):
        rows = {tuple(r) for r in np.floor(recon / voxel_m).astype(np.int64)}
        keys = {tuple(r) for r in np.floor(gt / voxel_m).astype(np.int64)}
        return 100.0 * (1 - len(keys & rows) / len(keys))

    gt = rng.uniform(-2.0, 2.0, (20_000, 3))
    recon = gt[:9_000] + rng.normal(0, 0.04, (9_000, 3))
    assert M.voxel_gap_pct(recon, gt, 0.05) == pytest.approx(by_rows(recon, gt, 0.05), abs=1e-12)
    wide = np.array([[0.0, 0.0, 0.0], [1e17, 1e17, 1e17], [3.0, 0.0, 0.0]])
    assert M.voxel_gap_pct(wide[:2], wide, 1.0) == pytest.approx(100 / 3)
    keys = rng.integers(-3, 3, 1000)
    assert np.array_equal(M.distinct(keys), np.unique(keys))
    assert len(M.distinct(np.zeros(0, np.int64))) == 0


def test_wall_rms_true_and_fitted_plane(rng):
    # a wall x = 2 with 5 mm noise, tilted by 1 deg: the true-plane RMS sees the tilt
    pts = np.c_[np.full(40_000, 2.0), rng.uniform(-1, 1, 40_000), rng.uniform(0, 2.5, 40_000)]
    pts[:, 0] += rng.normal(0, 0.005, len(pts))
    tilt = math.radians(1.0)
    pts[:, 0] += (pts[:, 2] - 1.25) * math.tan(tilt)
    m = M.wall_rms(pts, [1, 0, 0], 2.0, band_m=0.1)
    assert m["wall_rms_fit_mm"] == pytest.approx(5.0, rel=0.03)
    expected = math.sqrt(25 + (1000 * 2.5 * math.tan(tilt)) ** 2 / 12)
    assert m["wall_rms_mm"] == pytest.approx(expected, rel=0.03)
    assert m["wall_points"] == 40_000


def test_seam_gap_between_two_offset_copies(rng):
    a = np.c_[rng.uniform(-1, 1, 20_000), np.full(20_000, 1.5), rng.uniform(0, 2, 20_000)]
    b = np.c_[rng.uniform(0, 2, 20_000), np.full(20_000, 1.503), rng.uniform(0, 2, 20_000)]
    assert M.seam_gap_mm(a, b, [0, 1, 0], 1.5) == pytest.approx(3.0, abs=0.1)
    far = b + [5, 0, 0]
    assert math.isnan(M.seam_gap_mm(a, far, [0, 1, 0], 1.5))


def test_drift_per_2m():
    true = np.array([[0, 0], [0.4, 0], [0.8, 0]])
    est = true + np.array([[0, 0], [0.004, 0.003], [0.008, 0.006]])
    # 5 mm at 0.4 m and 10 mm at 0.8 m are both 25 mm per 2 m
    assert M.drift_per_2m_mm(est, true) == pytest.approx(25.0)


# --------------------------------------------------------------------------------------------
# The missing-data volume (room_box, observed_volume, missing_volume_pct, raw_points)
# --------------------------------------------------------------------------------------------


def _box_room_points(rng, yaw_deg=0.0, corridor=True):
    """Points on the walls and floor of a 4 x 3 x 2.5 m room (yawed by ``yaw_deg``), with a
    corridor wall seen through a door 1.5 m beyond the y = +1.5 wall."""
    n = 20_000
    pts = [
        np.c_[np.full(n, -2.0), rng.uniform(-1.5, 1.5, n), rng.uniform(0, 2.5, n)],
        np.c_[np.full(n, 2.0), rng.uniform(-1.5, 1.5, n), rng.uniform(0, 2.5, n)],
        np.c_[rng.uniform(-2, 2, n), np.full(n, -1.5), rng.uniform(0, 2.5, n)],
        np.c_[rng.uniform(-2, 2, n), np.full(n, 1.5), rng.uniform(0, 2.5, n)],
        np.c_[rng.uniform(-2, 2, 3 * n), rng.uniform(-1.5, 1.5, 3 * n), np.zeros(3 * n)],
    ]
    if corridor:  # a dense corridor wall seen through a door: 1 m wide, close to the door
        pts.append(np.c_[rng.uniform(0.0, 1.0, n), np.full(n, 3.0), rng.uniform(0, 2.0, n)])
    p = np.concatenate(pts)
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    return p @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T


@pytest.mark.parametrize("yaw_deg", [0.0, 20.0, -35.0])
def test_room_box_finds_the_walls_not_the_corridor(rng, yaw_deg):
    R, lo, hi = M.room_box(_box_room_points(rng, yaw_deg))
    # the box's frame is the room's up to a quarter turn: compare the sorted extents
    size = np.sort((hi - lo)[:2])
    assert size == pytest.approx([3.0, 4.0], abs=0.05)
    yaw = np.degrees(np.arctan2(R[0, 1], R[0, 0]))  # R rotates the scan by -yaw
    assert min(abs((yaw - yaw_deg + 45) % 90 - 45), 90) < 1.5


def test_room_box_refuses_an_empty_scan():
    with pytest.raises(Exception, match="room_box: 0 points"):
        M.room_box(np.zeros((0, 3)))


def _render_box_room(T_world_cam, intr, block=None):
    """Exact depth of a 4 x 3 x 2.5 m box room (and an optional axis-aligned block
    ``(lo, hi)``) seen by a pinhole camera: analytic ray-box intersections."""
    from labkit.camera import pixel_rays

    rays = pixel_rays(intr).reshape(-1, 2)
    d_cam = np.c_[rays, np.ones(len(rays))]
    d = d_cam @ T_world_cam[:3, :3].T
    o = T_world_cam[:3, 3]
    lo, hi = np.array([-2.0, -1.5, 0.0]), np.array([2.0, 1.5, 2.5])
    with np.errstate(divide="ignore", invalid="ignore"):
        t_exit = np.min(np.where(d > 0, (hi - o) / d, (lo - o) / d), axis=1)
        t = t_exit
        if block is not None:
            b0, b1 = (np.asarray(v, float) for v in block)
            ta, tb = (b0 - o) / d, (b1 - o) / d
            t_in = np.max(np.minimum(ta, tb), axis=1)
            t_out = np.min(np.maximum(ta, tb), axis=1)
            hit = (t_in <= t_out) & (t_in > 0)
            t = np.where(hit, np.minimum(t_in, t), t)
    return t.reshape(intr.height, intr.width).astype(np.float32)  # z-depth (d_cam z = 1)


def _pan(intr, centre, views=12, block=None):
    from labkit.poses import look_at

    depths, poses = [], []
    for k in range(views):
        a = 2 * np.pi * k / views
        T = look_at(centre, np.asarray(centre) + [np.cos(a), np.sin(a), 0.0])
        depths.append(_render_box_room(T, intr, block))
        poses.append(T)
    return depths, np.array(poses)


def test_missing_volume_is_the_shadow_behind_a_block_and_a_second_stop_shrinks_it():
    from labkit.camera import Intrinsics

    intr = Intrinsics(width=160, height=120, fx=84.0, fy=84.0, cx=79.5, cy=59.5)
    box = (np.eye(3), np.array([-2.0, -1.5, 0.0]), np.array([2.0, 1.5, 2.5]))
    # an empty room seen from its middle: everything in view is observed
    d, P = _pan(intr, [0.0, 0.0, 1.0])
    assert M.missing_volume_pct(d, P, intr, box=box) < 0.5
    # a 0.4 x 0.4 x 2.5 m pillar 0.8 m away hides a wedge of the room behind it
    pillar = ([0.6, -0.2, 0.0], [1.0, 0.2, 2.5])
    d1, P1 = _pan(intr, [0.0, 0.0, 1.0], block=pillar)
    g = M.observed_volume(d1, P1, intr, box)
    missing = g["in_view"] & ~g["observed"]
    c = g["centres"]
    behind = (c[..., 0] > 1.1) & (np.abs(c[..., 1]) < 0.05) & (np.abs(c[..., 2] - 1.0) < 0.2)
    in_front = (c[..., 0] < 0.5) & (c[..., 0] > 0.2) & (np.abs(c[..., 1]) < 0.05)
    assert missing[behind].all() and not missing[in_front].any()
    one = M.missing_volume_pct(d1, P1, intr, box=box)
    assert 1.0 < one < 20.0
    # a second stop 0.4 m to the side sees round the pillar: less is missing
    d2, P2 = _pan(intr, [0.0, 0.4, 1.0], block=pillar)
    two = M.missing_volume_pct(d1 + d2, np.concatenate([P1, P2]), intr, box=box)
    assert two < 0.7 * one
    # the box from the points themselves gives the same answer as the true box
    pts = np.concatenate([
        (np.c_[(np.indices(dd.shape)[1].ravel() - intr.cx) / intr.fx,
               (np.indices(dd.shape)[0].ravel() - intr.cy) / intr.fy,
               np.ones(dd.size)] * dd.reshape(-1, 1)) @ T[:3, :3].T + T[:3, 3]
        for dd, T in zip(d1, P1, strict=True)
    ])
    assert M.missing_volume_pct(d1, P1, intr, points=pts) == pytest.approx(one, abs=1.5)


def test_missing_volume_counts_dropouts_and_refuses_mismatched_input():
    from labkit.camera import Intrinsics

    intr = Intrinsics(width=80, height=60, fx=42.0, fy=42.0, cx=39.5, cy=29.5)
    box = (np.eye(3), np.array([-2.0, -1.5, 0.0]), np.array([2.0, 1.5, 2.5]))
    d, P = _pan(intr, [0.0, 0.0, 1.0], views=8)
    for k in range(len(d)):  # no depth at all (a sensor that returned nothing)
        d[k][:] = 0
    assert M.missing_volume_pct(d, P, intr, box=box) == pytest.approx(100.0)
    with pytest.raises(Exception, match="8 depth maps but 7 poses"):
        M.observed_volume(d, P[:7], intr, box)
    with pytest.raises(Exception, match="room's box or the scan's points"):
        M.missing_volume_pct(d, P, intr)


def test_raw_points_counts_valid_depths_within_the_truncation():
    d = np.array([[0.0, 1.0, 5.9], [6.0, 6.1, np.nan]], dtype=np.float32)
    assert M.raw_points([d, d], depth_max_m=6.0) == 6


def test_drift_at_the_end_is_the_last_stop_error_per_2m():
    true = np.array([[0.0, 0.0], [0.4, 0.0], [0.8, 0.0], [1.2, 0.0], [1.6, 0.0], [2.0, 0.0]])
    est = true + [0.0, 0.005]  # one 5 mm offset from the first hop on, carried by every stop
    est[0] = true[0]
    assert M.drift_per_2m_mm(est, true, at_end=True) == pytest.approx(5.0)
    # the mean over the stops weighs the first hop's offset by 2 m / 0.4 m
    assert M.drift_per_2m_mm(est, true) == pytest.approx(
        np.mean([5.0 * 2.0 / L for L in (0.4, 0.8, 1.2, 1.6, 2.0)])
    )


def test_fragments_counts_the_separate_pieces_of_a_cloud():
    import open3d as o3d

    rng = np.random.default_rng(0)
    a = rng.uniform(0, 0.05, (400, 3))  # a 5 cm cube of points, ~7 mm apart
    b = a + [0.5, 0, 0]  # a second one, 45 cm away
    speck = rng.uniform(0, 0.002, (12, 3)) + [0, 0.5, 0]  # 12 points: under min_points
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.vstack([a, b, speck])))
    assert M.fragments(cloud, eps_m=0.02) == 2
    assert M.fragments(cloud, eps_m=0.02, min_points=10) == 3
    assert M.fragments(o3d.geometry.PointCloud()) == 0
