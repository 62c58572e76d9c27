"""The targets machinery as the experiments and notebooks use it: every shipped TOML's
``[targets]``, a real QUICK run's ``targets.csv``, and :func:`labkit.results.check_targets`."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from labkit import results
from labkit.config import load_config
from labkit.errors import ConfigError
from labkit.runner.experiment import EXPERIMENTS

STATUSES = {"met", "missed", "absent"}


def _is_study_metric(metric: str) -> bool:
    """A dotted name (``long_traverse.drift_registered_mm_per_2m``) is a metric of a notebook's
    study, not of ``python -m labkit run``."""
    return "." in metric


# --------------------------------------------------------------------------------------------
# The shipped TOMLs
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(EXPERIMENTS))
def test_shipped_targets_parse(name: str):
    targets = results.load_targets(name)
    for t in targets:
        assert isinstance(t, results.Target)
        assert t.op in results.OPS
        assert math.isfinite(t.limit), t.label
        assert t.what and t.source, f"{name}: target {t.metric} needs `what` and `source`"
    # the targets are not config values: a run's config never sees them
    assert "targets" not in load_config(name, quick=True)


def test_scans_ship_their_targets():
    """The studies' targets are in the TOMLs (not in notebook code)."""
    metrics = {name: {t.metric for t in results.load_targets(name)} for name in EXPERIMENTS}
    assert "rms_px" in metrics["calibration"]
    assert "wall_rms_mm" in metrics["room-scan"]
    assert {"wall_rms_mm", "drift_registered_mm_per_2m"} <= metrics["mobile-scan"]
    assert "stops24_icp.accuracy_mm" in metrics["figure-scan"]


# --------------------------------------------------------------------------------------------
# check_targets
# --------------------------------------------------------------------------------------------


def _targets(**specs) -> list[results.Target]:
    return results.parse_targets(specs)


def test_check_targets_met_missed_absent():
    targets = _targets(
        a_mm={"le": 9.7, "what": "a"},
        b_mm={"lt": 9.7},
        c_pct={"ge": 90},
        d_pct={"gt": 0},
        e_mm={"le": 1.0},
        f_mm={"le": 1.0},
        g_mm={"le": 1.0},
        h_mm={"le": 1.0},
        i_mm={"le": 1.0},
    )
    metrics = {
        "a_mm": 9.7,  # on the bound: le is met
        "b_mm": 9.7,  # on the bound: lt is missed
        "c_pct": np.float64(95.0),  # numpy floats are numbers
        "d_pct": -0.5,
        "e_mm": float("nan"),  # could not be measured
        "f_mm": True,  # a flag is not a measurement
        "g_mm": "0.5",  # nor is a string
        "h_mm": None,
        # i_mm: not in the metrics at all
    }
    table = results.check_targets(metrics, targets)
    assert list(table.index) == [t.label for t in targets]
    assert list(table.columns) == ["what", "value", "limit", "status", "source"]
    status = table["status"].to_dict()
    assert status == {
        "a_mm <= 9.7": "met",
        "b_mm < 9.7": "missed",
        "c_pct >= 90": "met",
        "d_pct > 0": "missed",
        "e_mm <= 1": "absent",
        "f_mm <= 1": "absent",
        "g_mm <= 1": "absent",
        "h_mm <= 1": "absent",
        "i_mm <= 1": "absent",
    }
    absent = table[table["status"] == "absent"]
    assert absent["value"].isna().all()
    assert table.loc["a_mm <= 9.7", "what"] == "a"
    assert table.loc["c_pct >= 90", "value"] == pytest.approx(95.0)


def test_check_targets_study_metrics_come_from_the_notebook():
    """A notebook passes ``{**metrics, **derived}``: dotted names are found there."""
    targets = _targets(**{"wall_rms_mm": {"le": 9.7}, "long_traverse.drift_mm": {"le": 10}})
    alone = results.check_targets({"wall_rms_mm": 5.0}, targets)
    assert list(alone["status"]) == ["met", "absent"]
    both = results.check_targets({"wall_rms_mm": 5.0, "long_traverse.drift_mm": 12.0}, targets)
    assert list(both["status"]) == ["met", "missed"]


def test_check_targets_without_targets_is_empty():
    table = results.check_targets({"a": 1.0}, [])
    assert table.empty
    assert list(table.columns) == ["what", "value", "limit", "status", "source"]


# --------------------------------------------------------------------------------------------
# Malformed [targets]
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "spec",
    [
        {"le": 9.7, "ge": 1.0},  # two ops
        {"what": "no bound"},  # no op
        {"le": "9.7"},  # a string limit
        {"le": True},  # a bool limit
        {"le": 9.7, "unit": "mm"},  # an unknown key
        9.7,  # not a table
    ],
    ids=["two-ops", "no-op", "string-limit", "bool-limit", "unknown-key", "not-a-table"],
)
def test_malformed_target_names_the_metric(spec):
    with pytest.raises(ConfigError, match="wall_rms_mm"):
        results.parse_targets({"wall_rms_mm": spec})


def test_malformed_target_in_a_toml_names_file_and_metric(tmp_path):
    (tmp_path / "broken.toml").write_text(
        'stops = 2\n\n[targets]\nwall_rms_mm = { le = 9.7, ge = 1.0, what = "two ops" }\n'
    )
    with pytest.raises(ConfigError, match=r"broken\.toml.*wall_rms_mm"):
        results.load_targets("broken", config_dir=tmp_path)


def test_unquoted_dotted_key_is_refused(tmp_path):
    """``long_traverse.drift = {...}`` without quotes is a nested TOML table, not a metric
    name: refused, naming it, rather than silently never checked."""
    text = "[targets]\nlong_traverse.drift_mm = { le = 10.0 }\n"
    assert "long_traverse" in tomllib.loads(text)["targets"]
    (tmp_path / "dotted.toml").write_text(text)
    with pytest.raises(ConfigError, match="long_traverse"):
        results.load_targets("dotted", config_dir=tmp_path)
    quoted = '[targets]\n"long_traverse.drift_mm" = { le = 10.0 }\n'
    (tmp_path / "quoted.toml").write_text(quoted)
    assert [t.metric for t in results.load_targets("quoted", config_dir=tmp_path)] == [
        "long_traverse.drift_mm"
    ]


def test_toml_without_targets_has_none(tmp_path):
    (tmp_path / "plain.toml").write_text("stops = 2\n")
    assert results.load_targets("plain", config_dir=tmp_path) == []


# --------------------------------------------------------------------------------------------
# targets_markdown
# --------------------------------------------------------------------------------------------


def test_targets_markdown_one_row_per_target():
    targets = _targets(a_mm={"le": 1.0, "what": "a | b"}, b_pct={"ge": 90}, c_mm={"lt": 2})
    table = results.check_targets({"a_mm": 0.5, "b_pct": 80.0}, targets)
    text = results.targets_markdown(table)
    assert text.startswith("**Targets: 1 met, 1 missed, 1 absent.**")
    rows = [line for line in text.splitlines() if line.startswith("| ")]
    assert len(rows) == 1 + len(targets)  # header + one row per target
    for t, row in zip(targets, rows[1:], strict=True):
        assert row.startswith(f"| {t.label} |")
    assert "a \\| b" in rows[1]  # a pipe in `what` does not break the table
