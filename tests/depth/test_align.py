"""Each alignment method recovers a known scale and shift exactly on synthetic data."""

from __future__ import annotations

import numpy as np
import pytest

from labkit.depth import align
from labkit.errors import ConfigError


@pytest.fixture
def merged(rng):
    return rng.uniform(0.5, 8.0, (24, 32)).astype(np.float64)


def test_fit_line_recovers_slope_and_intercept_ignoring_invalid(merged):
    real = 0.37 * merged + 0.81
    real[:3] = 0.0  # invalid reference
    real[5, 5] = np.nan
    s, t = align.fit_line(merged, real)
    assert s == pytest.approx(0.37, abs=1e-9)
    assert t == pytest.approx(0.81, abs=1e-9)


def test_study_correction_recovers_scale_and_per_frame_shift(rng):
    scale = 0.21
    shifts = [0.47, 0.52, 0.60, 0.41, 0.55, 0.66, 0.58]
    preds, reals, walls = [], [], []
    for shift in shifts:
        p = rng.uniform(1.0, 9.0, (20, 30))
        r = scale * p + shift
        r[rng.uniform(size=r.shape) < 0.1] = 0.0  # holes, like the D415
        w = np.zeros(r.shape, bool)
        w[:6] = True  # "far wall" rows
        preds.append(p)
        reals.append(r)
        walls.append(w)
    als = align.align_study(preds, reals, walls, n_scale_frames=5)
    for a, shift, p, r in zip(als, shifts, preds, reals, strict=True):
        assert a.scale == pytest.approx(scale, abs=1e-9)
        assert a.shift == pytest.approx(shift, abs=1e-9)
        good = r > 0
        np.testing.assert_allclose(a.apply(p)[good], r[good], atol=1e-5)


def test_study_scale_averages_the_first_frames_only(rng):
    p = rng.uniform(1, 5, (10, 10))
    preds = [p] * 7
    reals = [2.0 * p + 1] * 5 + [100.0 * p] * 2  # later frames must not count
    assert align.study_scale(preds, reals, n_scale_frames=5) == pytest.approx(2.0)
    reals = [1.0 * p, 3.0 * p] + [5.0 * p] * 5
    assert align.study_scale(preds, reals, n_scale_frames=2) == pytest.approx(2.0)


def test_rma_scale_undoes_the_regression_dilution_of_polyfit(rng):
    """Noise in the prediction shrinks the polyfit slope by r^2 and the reduced-major-axis
    slope by r only (both exact on noise-free data)."""
    true = rng.uniform(0.5, 2.5, 200_000)  # metres
    signal = (true - 0.3) / 0.2  # a perfect prediction: real = 0.2 x signal + 0.3
    pred = signal + rng.normal(0.0, signal.std(), signal.size)  # corr 1 / sqrt(2)
    real = true.reshape(400, 500)
    pred = pred.reshape(400, 500)
    polyfit = align.study_scale([pred], [real], 1)
    rma = align.study_scale([pred], [real], 1, estimator="rma")
    assert polyfit == pytest.approx(0.2 * 0.5, rel=0.02)  # shrunk by r^2 = 1/2
    assert rma == pytest.approx(0.2 / np.sqrt(2.0), rel=0.02)  # shrunk by r only
    clean = signal.reshape(400, 500)
    assert align.rma_slope(clean, real) == pytest.approx(0.2, rel=1e-9)
    assert align.rma_slope(-clean, real) == pytest.approx(-0.2, rel=1e-9)
    with pytest.raises(ConfigError, match="estimator"):
        align.study_scale([pred], [real], 1, estimator="median")
    with pytest.raises(ConfigError, match="constant"):
        align.rma_slope(np.ones_like(real), real)


def test_lsq_depth_recovers_scale_and_shift(merged):
    real = (1.7 * merged - 0.4).astype(np.float32)
    a = align.align_lsq_depth(merged, real)
    assert (a.scale, a.shift) == (pytest.approx(1.7, abs=1e-6), pytest.approx(-0.4, abs=1e-5))
    np.testing.assert_allclose(a.apply(merged), real, rtol=1e-5)


def test_lsq_disparity_recovers_scale_and_shift(rng):
    disp = rng.uniform(0.1, 1.0, (24, 32))
    real = 1.0 / (0.8 * disp + 0.15)
    a = align.align_lsq_disparity(disp, real)
    assert a.space == "disparity"
    assert a.scale == pytest.approx(0.8, abs=1e-9)
    assert a.shift == pytest.approx(0.15, abs=1e-9)
    np.testing.assert_allclose(a.apply(disp), real, rtol=1e-5)


def test_median_scaling_recovers_scale(merged):
    real = 3.25 * merged
    a = align.align_median(merged, real)
    assert a.scale == pytest.approx(3.25, abs=1e-9) and a.shift == 0.0
    np.testing.assert_allclose(a.apply(merged), real, rtol=1e-6)


def test_temporal_average_is_a_causal_running_mean():
    preds = [np.full((2, 2), float(i)) for i in range(5)]
    out = align.temporal_average(preds, 3)
    assert [float(o[0, 0]) for o in out] == [0.0, 0.5, 1.0, 2.0, 3.0]
    assert align.temporal_average(preds, 1)[4][0, 0] == 4.0
    # a static scene: averaging k identical predictions changes nothing, the fit stays exact
    p = np.linspace(1, 5, 12).reshape(3, 4)
    avg = align.temporal_average([p] * 4, 4)[-1]
    a = align.align_lsq_depth(avg, 2 * p + 1)
    assert (a.scale, a.shift) == (pytest.approx(2.0), pytest.approx(1.0))


def test_errors_name_the_problem(merged):
    with pytest.raises(ConfigError, match="valid pixels"):
        align.fit_line(merged, np.zeros_like(merged))
    with pytest.raises(ConfigError, match="far-wall"):
        align.wall_shift(merged, merged, np.zeros(merged.shape, bool), 1.0)
    with pytest.raises(ConfigError, match="k=0"):
        align.temporal_average([merged], 0)


def _plane_sequence(poses, intr, tilt=0.3, z0=2.0):
    """Exact z-depth of the world plane ``z = z0 + tilt * x`` seen from each camera pose
    (camera axes aligned with the world's, translated only)."""
    uu, vv = np.meshgrid(np.arange(intr.width), np.arange(intr.height))
    rx = (uu - intr.cx) / intr.fx
    out = []
    for T in poses:
        tx, tz = T[0, 3], T[2, 3]
        # world point of a ray: (tx + rx z, ., tz + z) on the plane: tz + z = z0 + tilt (tx + rx z)
        out.append(((z0 + tilt * tx - tz) / (1.0 - tilt * rx)).astype(np.float32))
    return out


def test_motion_compensated_average_keeps_exact_depth_of_a_moving_camera():
    from labkit.camera import realsense_preset
    from labkit.depth.study import camera_poses

    intr = realsense_preset("D415", "depth", 640, 480).scaled(160, 120)
    poses = camera_poses(np.eye(4), 6, 1 / 3, 0.15)  # 5 cm forward per frame, as the study
    exact = _plane_sequence(poses, intr)
    mc = align.motion_compensated_average(exact, poses, intr, 5)
    plain = align.temporal_average(exact, 5)
    for i in range(6):
        assert np.abs(mc[i] - exact[i]).max() < 1e-3, i  # cv2's 1/32-pixel interpolation
    # without compensation the 5-frame mean lags 10 cm behind the approaching camera
    assert np.abs(plain[5] - exact[5]).mean() == pytest.approx(0.10, abs=0.01)
    # and independent noise averages out over the window
    rng = np.random.default_rng(3)
    noisy = [d + rng.normal(0, 0.05, d.shape).astype(np.float32) for d in exact]
    mc = align.motion_compensated_average(noisy, poses, intr, 5)
    rms_in = np.sqrt(np.mean((noisy[5] - exact[5]) ** 2))
    rms_out = np.sqrt(np.mean((mc[5] - exact[5]) ** 2))
    assert rms_out < 0.6 * rms_in, (rms_in, rms_out)


def test_motion_compensated_average_uses_only_frames_that_see_a_pixel():
    from labkit.camera import realsense_preset

    intr = realsense_preset("D415", "depth", 640, 480).scaled(160, 120)
    poses = [np.eye(4), np.eye(4)]
    poses[1][0, 3] = 0.5  # half a metre to the right: the right edge was not in view before
    exact = _plane_sequence(poses, intr, tilt=0.0)
    biased = [exact[0] + 0.1, exact[1]]
    out = align.motion_compensated_average(biased, poses, intr, 2)[1]
    seen = np.isclose(out, exact[1] + 0.05, atol=2e-3)
    alone = np.isclose(out, exact[1], atol=1e-6)
    assert (seen | alone).all()
    # a point at 2 m, 0.5 m to the right, moves fx * 0.25 px: the right columns are new
    shift_px = intr.fx * 0.5 / 2.0
    new_cols = np.nonzero(alone.all(axis=0))[0]
    assert new_cols.min() == pytest.approx(intr.width - 1 - shift_px, abs=2)
    assert seen[:, : int(intr.width - shift_px) - 2].all()
    # an unknown depth in the earlier frame is skipped, not averaged in as 0
    holes = [biased[0].copy(), biased[1]]
    holes[0][:, :40] = 0.0
    out = align.motion_compensated_average(holes, poses, intr, 2)[1]
    assert (out >= exact[1] - 1e-6).all()


def test_motion_compensated_average_errors_name_the_problem():
    from labkit.camera import realsense_preset

    intr = realsense_preset("D415", "depth", 640, 480).scaled(160, 120)
    d = np.full((120, 160), 2.0, np.float32)
    with pytest.raises(ConfigError, match="2 depth maps but 1 poses"):
        align.motion_compensated_average([d, d], [np.eye(4)], intr, 2)
    with pytest.raises(ConfigError, match="Intrinsics.scaled"):
        align.motion_compensated_average([d[:60]], [np.eye(4)], intr, 2)
    with pytest.raises(ConfigError, match="k=0"):
        align.motion_compensated_average([d], [np.eye(4)], intr, 0)
