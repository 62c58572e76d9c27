import json

import numpy as np
import pandas as pd
import pytest

from labkit import calibration as cal
from labkit import io, results
from labkit.camera import Intrinsics
from labkit.errors import ConfigError
from labkit.runner.experiment import run_experiment


@pytest.fixture(scope="module")
def quick_calibration(tmp_path_factory):
    """One QUICK calibration run (seed 0) for the module: its folder and metrics."""
    out = tmp_path_factory.mktemp("calibration") / "run"
    return out, run_experiment("calibration", out, quick=True, seed=0)


def test_quick_calibration_meets_the_study_targets(quick_calibration):
    tmp_path, m = quick_calibration
    assert m["rms_px"] < 0.3
    assert m["fx_rel_err_pct"] < 0.5 and m["fy_rel_err_pct"] < 0.5
    assert m["cx_rel_err_pct"] < 1.0 and m["cy_rel_err_pct"] < 1.0
    assert m["views_used"] >= 14
    assert m["model_err_px_covered_mean"] < 1.0
    assert m["meets_targets"] is True
    from tests import golden_values

    golden_values.check("calibration", m)
    # calibration.npz reads back with the same numbers the metrics report
    intr = io.load_calibration(tmp_path / "calibration.npz")
    assert intr.fx == pytest.approx(m["fx"]) and intr.has_distortion
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved["rms_px"] == pytest.approx(m["rms_px"])
    for name in ("corners.png", "reprojection_per_view.png", "model_error_map.png"):
        assert (tmp_path / name).stat().st_size > 0


def test_too_few_boards_is_a_clear_error():
    blank = [np.full((120, 160, 3), 128, np.uint8)] * 3
    with pytest.raises(ConfigError, match="found in 0 of 3 images"):
        cal.calibrate_chessboard(blank)


def test_model_difference_is_zero_for_the_same_camera_and_sees_distortion():
    a = Intrinsics(640, 480, 600, 600, 320, 240, (0.1, 0.0, 0, 0, 0))
    assert cal.distortion_difference_px(a, a).max() < 1e-6
    b = a.undistorted()
    d = cal.distortion_difference_px(b, a)
    # pixel (0, 0) sits at distorted radius r_d = 0.667; undistorting r_d = r (1 + k1 r^2)
    # gives r_u, and the pinhole without distortion puts the ray f (r_d - r_u) away
    r_d = (320**2 + 240**2) ** 0.5 / 600
    r_u = r_d
    for _ in range(50):
        r_u = r_d / (1 + 0.1 * r_u**2)
    assert d.max() == pytest.approx(600 * (r_d - r_u), rel=1e-3)


def test_quick_calibration_run_writes_targets_csv(quick_calibration):
    from tests.test_targets import STATUSES, _is_study_metric

    run, metrics = quick_calibration
    targets = results.load_targets("calibration")
    assert targets
    table = pd.read_csv(run / "targets.csv", index_col="target")
    assert list(table.index) == [t.label for t in targets]
    assert set(table["status"]) <= STATUSES
    for t in targets:
        row = table.loc[t.label]
        assert row["limit"] == pytest.approx(t.limit)
        if _is_study_metric(t.metric):
            assert row["status"] == "absent"
            continue
        # every target of the run itself names a metric the run produces
        assert t.metric in metrics, f"calibration.toml targets {t.metric!r}, not a metric"
        assert row["status"] in ("met", "missed"), t.label
        assert row["value"] == pytest.approx(metrics[t.metric])
        assert (row["status"] == "met") == t.test(metrics[t.metric])
