"""labkit.results: long-form tables, their flattening, the files they are written to."""

import math

import numpy as np
import pandas as pd
import pytest

from labkit import results


def _rows():
    study = {"variant_kind": "align", "variant": "study"}
    return [
        {"scene": "env1", **study, "metric": "err", "value": 4.5},
        {"scene": "env2", **study, "metric": "err", "value": 6},
        {"scene": "env2", **study, "metric": "floor", "value": None},
        {"scene": "env3", **study, "metric": "floor", "value": math.nan},
        {"scene": "env1", "metric": "points", "value": np.int64(12), "unit": "count"},
    ]


def test_tidy_drops_unmeasured_values_and_fills_key_columns():
    table = results.tidy(_rows())
    assert list(table.columns) == [*results.COLUMNS, "value", "unit"]
    assert len(table) == 3  # the None and the NaN rows are absent, not faked
    assert table["value"].tolist() == [4.5, 6.0, 12.0]
    assert table.loc[2, "variant_kind"] == "" and table.loc[2, "unit"] == "count"
    assert table.loc[0, "unit"] == ""
    assert not (table["value"] == -1).any()


def test_tidy_refuses_rows_without_a_metric_or_with_text_values():
    with pytest.raises(ValueError, match="'metric' and 'value'"):
        results.tidy([{"scene": "a", "value": 1.0}])
    with pytest.raises(ValueError, match="non-numeric"):
        results.tidy([{"metric": "best", "value": "lsq"}])


def test_flatten_names_every_row_and_refuses_two_rows_on_one_key():
    table = results.tidy(_rows())
    flat = results.flatten(table, lambda r: f"{r['metric']}_{r['scene']}")
    assert flat == {"err_env1": 4.5, "err_env2": 6.0, "points_env1": 12.0}
    assert results.flatten(table, lambda r: None if r["metric"] == "points" else r["scene"]) == {
        "env1": 4.5,
        "env2": 6.0,
    }
    with pytest.raises(ValueError, match="'err'"):
        results.flatten(table, lambda r: r["metric"])


def test_a_table_round_trips_through_csv_with_empty_keys_kept(tmp_path):
    table = results.tidy(_rows())
    paths = results.write_table(table, tmp_path, "results")
    assert paths[0] == tmp_path / "results.csv"
    back = results.read_table(paths[0])
    pd.testing.assert_frame_equal(back[list(table.columns)], table, check_dtype=False)
    assert back.loc[2, "variant"] == ""
    with pytest.raises(FileNotFoundError, match="no results table"):
        results.read_table(tmp_path / "missing.csv")


def test_markdown_table_formats_numbers_and_escapes_pipes():
    df = pd.DataFrame({"a": [1.23456, float("nan")], "b": ["x|y", "z"]}, index=["r1", "r2"])
    md = results.markdown_table(df, digits=2).splitlines()
    assert md[0] == "|  | a | b |"
    assert md[2] == "| r1 | 1.23 | x\\|y |"
    assert md[3] == "| r2 |  | z |"


def test_targets_against_intervals_tell_a_miss_from_noise(tmp_path, capsys):
    import json

    import pandas as pd

    from labkit import cli
    from labkit.errors import ConfigError
    from labkit.results import Target, check_targets_interval
    from labkit.runner.sweep import target_intervals

    summary = pd.DataFrame(
        [
            {"point": "", "metric": "a", "mean": 9.0, "ci_low": 8.5, "ci_high": 9.5, "n": 10},
            {"point": "", "metric": "b", "mean": 10.1, "ci_low": 9.5, "ci_high": 10.6, "n": 10},
            {"point": "", "metric": "c", "mean": 12.0, "ci_low": 11.0, "ci_high": 13.0, "n": 10},
            {"point": "", "metric": "d", "mean": 5.0, "ci_low": float("nan"),
             "ci_high": float("nan"), "n": 1},
        ]
    )
    targets = [Target(m, "le", 9.7) for m in "abcde"] + [Target("c", "ge", 10.0)]
    table = check_targets_interval(summary, targets)
    assert list(table["status"]) == [
        "met", "within noise", "missed", "absent", "absent", "met"
    ]
    assert table.loc["b <= 9.7", "ci_high"] == 10.6 and table.loc["a <= 9.7", "n"] == 10
    # a sweep folder of the mobile scan: its TOML's [targets] against the summary
    sweep = tmp_path / "sw"
    sweep.mkdir()
    (sweep / "sweep.json").write_text(json.dumps({"experiment": "mobile-scan"}))
    summary.assign(metric=["seam_mm", "wall_rms_mm", "x", "y"]).to_csv(sweep / "summary.csv")
    both = target_intervals([sweep])
    row = both[both["target"].str.startswith("wall_rms_mm")].iloc[0]
    assert row["experiment"] == "mobile-scan" and row["mean"] == 10.1
    assert set(both["status"]) <= {"met", "missed", "within noise", "absent"}
    assert cli.main(["intervals", str(sweep), "--out", str(tmp_path / "t.csv")]) == 0
    assert "wall_rms_mm" in capsys.readouterr().out and (tmp_path / "t.csv").is_file()
    with pytest.raises(ConfigError, match="no sweep.json.*labkit sweep"):
        target_intervals([tmp_path / "nothing"])
