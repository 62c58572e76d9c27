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
