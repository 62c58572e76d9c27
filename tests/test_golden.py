"""The golden-value check itself: a moved, a new and a lost metric each fail. The QUICK scans
are checked against ``tests/golden/<experiment>.json`` in ``tests/test_scans.py``, beside the
other tests of the shared QUICK runs (one worker computes them)."""

from __future__ import annotations

import pytest

from tests import golden_values


def test_a_moved_metric_a_new_one_and_a_lost_one_each_fail(tmp_path, monkeypatch):
    monkeypatch.setattr(golden_values, "GOLDEN", tmp_path)
    monkeypatch.setattr(golden_values, "REFRESH", True)
    base = {"accuracy_mm": 10.0, "completeness_pct": 50.0, "views": 12, "mesh_method": "tsdf",
            "time_processing_s": 1.23}
    golden_values.check("toy", base)
    monkeypatch.setattr(golden_values, "REFRESH", False)
    golden_values.check("toy", {**base, "accuracy_mm": 10.09, "time_processing_s": 9.0})
    with pytest.raises(AssertionError, match=r"accuracy_mm.*golden 10\.0"):
        golden_values.check("toy", {**base, "accuracy_mm": 10.2})  # 1 % of 10 mm: 0.1
    with pytest.raises(AssertionError, match="views"):
        golden_values.check("toy", {**base, "views": 13})  # a count: exact
    with pytest.raises(AssertionError, match="mesh_method"):
        golden_values.check("toy", {**base, "mesh_method": "poisson"})
    with pytest.raises(AssertionError, match=r"not in toy\.json: \['fscore'\]"):
        golden_values.check("toy", {**base, "fscore": 0.5})
    lost = dict(base)
    del lost["views"]
    with pytest.raises(AssertionError, match=r"gone: \['views'\]"):
        golden_values.check("toy", lost)
