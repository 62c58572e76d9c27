"""Error statistics against a hand computation on a small grid."""

from __future__ import annotations

import numpy as np
import pytest

from labkit.depth import metrics


def test_grid_points_every_step_from_the_offset():
    rows, cols = metrics.grid_points((120, 160), step_px=50, offset_px=25)
    assert sorted(set(rows.tolist())) == [25, 75]
    assert sorted(set(cols.tolist())) == [25, 75, 125]
    assert len(rows) == 6


def test_grid_errors_and_stats_match_hand_computation():
    real = np.zeros((120, 160), np.float32)
    corrected = np.ones((120, 160), np.float32)
    # grid points (rows 25, 75) x (cols 25, 75, 125)
    real[25, 25], corrected[25, 25] = 2.0, 2.2  # (2 - 2.2) / 2 = -10 %
    real[25, 75], corrected[25, 75] = 1.0, 0.9  # +10 %
    real[25, 125], corrected[25, 125] = 4.0, 5.0  # -25 %
    real[75, 25], corrected[75, 25] = 0.0, 3.0  # invalid reference: excluded
    real[75, 75], corrected[75, 75] = 2.5, 2.0  # +20 %
    real[75, 125], corrected[75, 125] = 1.0, 1.0  # 0 %
    real[30, 30] = 9.0  # off the grid: ignored
    g = metrics.grid_errors(real, corrected, step_px=50, offset_px=25)
    np.testing.assert_allclose(g["err_pct"], [-10.0, 10.0, -25.0, 20.0, 0.0], atol=1e-5)
    s = metrics.error_stats(g["err_pct"])
    assert s["n"] == 5
    assert s["min_pct"] == pytest.approx(-25.0, abs=1e-5)
    assert s["max_pct"] == pytest.approx(20.0, abs=1e-5)
    assert s["mean_pct"] == pytest.approx(-1.0, abs=1e-5)
    assert s["abs_mean_pct"] == pytest.approx(13.0, abs=1e-5)
    # population std of |e| = (10, 10, 25, 20, 0): mean 13, variance (9+9+144+49+169)/5 = 76
    assert s["abs_std_pct"] == pytest.approx(np.sqrt(76.0), abs=1e-5)
    # region split: only the masked grid points
    fg = np.zeros(real.shape, bool)
    fg[:50, 100:] = True
    r = metrics.region_errors(real, corrected, {"fg": fg}, step_px=50, offset_px=25)
    np.testing.assert_allclose(r["fg"], [-25.0], atol=1e-5)


def test_depth_metrics_hand_computation():
    gt = np.array([[1.0, 2.0], [4.0, 0.0]], np.float32)  # one invalid pixel
    pred = np.array([[1.0, 3.0], [2.0, 7.0]], np.float32)
    m = metrics.depth_metrics(pred, gt)
    assert m["n"] == 3
    assert m["abs_rel"] == pytest.approx((0 + 0.5 + 0.5) / 3)
    assert m["sq_rel"] == pytest.approx((0 + 1 / 2 + 4 / 4) / 3)
    assert m["rmse"] == pytest.approx(np.sqrt((0 + 1 + 4) / 3))
    assert m["rmse_log"] == pytest.approx(np.sqrt((0 + np.log(1.5) ** 2 + np.log(2) ** 2) / 3))
    # ratios 1, 1.5, 2: < 1.25 -> 1/3; < 1.5625 -> 2/3; < 1.953 -> 2/3
    assert (m["delta1"], m["delta2"], m["delta3"]) == pytest.approx((1 / 3, 2 / 3, 2 / 3))


def test_empty_stats_are_nan():
    s = metrics.error_stats(np.array([]))
    assert s["n"] == 0 and np.isnan(s["abs_mean_pct"])
