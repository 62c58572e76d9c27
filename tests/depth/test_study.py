"""The study runs end to end in QUICK mode and writes the promised keys and files."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("torch")

from labkit.depth import align as al  # noqa: E402
from labkit.depth.study import camera_poses, oracle_prediction  # noqa: E402
from labkit.errors import ConfigError  # noqa: E402
from labkit.runner.experiment import run_experiment  # noqa: E402


def test_camera_moves_forward_at_the_study_speed():
    T0 = np.eye(4)
    T0[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]  # optical axis (z) along world +y
    poses = camera_poses(T0, 20, 1 / 3, 0.15)
    assert np.allclose(poses[-1][:3, 3], [0, 0.15 * 19 / 3, 0])
    assert np.allclose(poses[1][:3, 3] - poses[0][:3, 3], [0, 0.05, 0])


def test_oracles_bound_the_study_correction():
    """A perfect relative-depth member is corrected exactly; a perfect disparity member,
    flipped linearly as merged-depth does, is not (the method's own floor)."""
    h, w = 48, 64
    depth = np.full((h, w), 3.0, np.float32)  # far wall
    depth[30:, 10:30] = 1.0  # a box in front of it
    depth[35:, 40:60] = 1.8
    wall = depth == 3.0
    errs = {}
    for kind in ("depth", "disparity"):
        pred = oracle_prediction(depth, kind)
        a = al.align_study([pred], [depth], [wall], 1)[0]
        errs[kind] = np.abs(a.apply(pred) - depth) / depth
    assert errs["depth"].max() < 1e-5
    assert errs["disparity"].max() > 0.1  # the flip bends the line: objects land too far
    with pytest.raises(ConfigError, match="oracle kind"):
        oracle_prediction(depth, "normals")


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """One QUICK run of the study for the whole module: its folder, metrics.json, and the
    StudyResult rebuilt from its results.csv (so every check reads the table on disk)."""
    import torch

    from labkit import results
    from labkit.depth import study

    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("depth_study") / "run"
    metrics = run_experiment("depth-study", out, quick=True, seed=0)
    on_disk = json.loads((out / "metrics.json").read_text())
    table = results.read_table(out / "results.csv")
    labels = {k: v for k, v in on_disk.items() if isinstance(v, str | bool)}
    labels.update({k: on_disk[k] for k in ("n_envs", "n_frames", "width", "height")})
    res = study.tabulate(table, labels, out, [])
    return out, metrics, on_disk, res


def test_quick_study_metrics_match_their_golden_values(quick_run):
    from tests import golden_values

    metrics = quick_run[1]
    golden_values.check("depth-study", {k: v for k, v in metrics.items()
                                        if not k.startswith("tum_")})
    # the members on the real TUM frames: only where the data root has them
    from tests.conftest import require_dataset

    require_dataset("tum_rgbd")
    golden_values.check("depth-study-tum", {k: v for k, v in metrics.items()
                                            if k.startswith("tum_")})


def test_study_quick(quick_run):
    out, metrics, on_disk, res = quick_run
    assert on_disk == pytest.approx(metrics) or set(on_disk) == set(metrics)
    keys = (
        [f"avg_abs_err_pct_env{i}" for i in range(1, 6)]
        + [
            "avg_abs_err_pct_mean",
            "foreground_abs_err_pct_mean",
            "align_study_abs_err_pct_mean",
            "align_study_rma_abs_err_pct_mean",
            "align_lsq_depth_abs_err_pct_mean",
            "align_lsq_disparity_abs_err_pct_mean",
            "align_median_abs_err_pct_mean",
            "temporal_k1_abs_err_pct_mean",
            "temporal_k3_abs_err_pct_mean",
            "time_infer_ensemble_ms",
            "oracle_depth_abs_err_pct_mean",
            "oracle_disparity_abs_err_pct_mean",
            "oracle_disparity_foreground_abs_err_pct_mean",
        ]
        + [
            f"time_infer_{n}_ms"
            for n in ("unet_s_256x192", "resnet_lite_160x120", "dilated_cnn_128x96")
        ]
    )
    missing = [k for k in keys if k not in on_disk]
    assert not missing, missing
    for k in keys:
        assert np.isfinite(on_disk[k]), k
    # the notebook's summary, read from the results table, names every alignment method
    from labkit.depth.study import summary

    text = summary(res)
    for meth in ("study", "study_rma", "lsq_depth", "lsq_disparity", "median"):
        value = on_disk[f"align_{meth}_abs_err_pct_mean"]
        assert f"{meth} {value:.2f} %" in text, (meth, text)
        fg = on_disk[f"align_{meth}_foreground_abs_err_pct_mean"]
        assert 0 < fg < 500 and f"(foreground {fg:.1f} %)" in text, (meth, fg)
    # the comparison's foreground column is the study's own foreground error for its row
    assert on_disk["align_study_foreground_abs_err_pct_mean"] == pytest.approx(
        on_disk["foreground_abs_err_pct_mean"]
    )
    assert on_disk["temporal_k1_foreground_abs_err_pct_mean"] == pytest.approx(
        on_disk["foreground_abs_err_pct_mean"]
    )
    assert on_disk["norm_merged_depth_foreground_abs_err_pct_mean"] == pytest.approx(
        on_disk["foreground_abs_err_pct_mean"]
    )
    # the reduced-major-axis scale on a 1-frame window is the study_rma alignment; on 3 frames
    # it is another correction, and the summary states it
    for suffix in ("abs_err_pct_mean", "foreground_abs_err_pct_mean"):
        assert on_disk[f"rma_temporal_k1_{suffix}"] == pytest.approx(
            on_disk[f"align_study_rma_{suffix}"]
        )
    rma3 = on_disk["rma_temporal_k3_abs_err_pct_mean"]
    assert rma3 != pytest.approx(on_disk["temporal_k3_abs_err_pct_mean"])
    assert "reduced-major-axis scale: k=1: " in text and f"k=3: {rma3:.2f} %" in text
    # member weightings: the study's own reproduces its result, another one does not
    for suffix in ("abs_err_pct_mean", "foreground_abs_err_pct_mean"):
        assert on_disk[f"weights_5_1_1_{suffix}"] == pytest.approx(on_disk[f"align_study_{suffix}"])
    w115 = on_disk["weights_1_1_5_abs_err_pct_mean"]
    assert w115 != pytest.approx(on_disk["avg_abs_err_pct_mean"])
    assert f"1:1:5 {w115:.2f} %" in text
    # motion-compensated averaging of the corrected maps: one frame is the study's result
    for suffix in ("abs_err_pct_mean", "foreground_abs_err_pct_mean"):
        assert on_disk[f"mc_temporal_k1_{suffix}"] == pytest.approx(
            on_disk[f"align_study_{suffix}"]
        )
    mc3 = on_disk["mc_temporal_k3_abs_err_pct_mean"]
    assert mc3 != pytest.approx(on_disk["temporal_k3_abs_err_pct_mean"])
    assert "motion compensation: k=1: " in text and f"k=3: {mc3:.2f} %" in text
    # exact depth through the study's correction is nearly perfect (reference noise only)
    assert on_disk["oracle_depth_abs_err_pct_mean"] < 5.0
    assert on_disk["oracle_depth_abs_err_pct_mean"] < on_disk["oracle_disparity_abs_err_pct_mean"]
    import pandas as pd

    from labkit import datasets

    if datasets.available("tum_rgbd"):
        assert 0 < on_disk["tum_abs_rel"] < 1 and 0 <= on_disk["tum_delta1"] <= 1
    else:
        assert "tum_abs_rel" not in on_disk
    assert on_disk["heldout_n_scenes"] == 2  # QUICK: the protocol on 2 held-out scenes
    assert np.isfinite(on_disk["heldout_avg_abs_err_pct_median"])
    held = pd.read_csv(out / "heldout_scenes.csv")
    assert len(held) == 2 and held.scene.min() >= 7000
    # the study's normalisation comparison, repeated on the held-out scenes
    for n in ("median_mad", "lsq_to_anchor"):
        med = on_disk[f"heldout_norm_{n}_abs_err_pct_median"]
        assert med == pytest.approx(held[f"norm_{n}_abs_err_pct"].median())
        assert f"{n} {med:.1f} %" in text, (n, text)
    k3 = on_disk["heldout_temporal_k3_abs_err_pct_median"]  # QUICK's windows: 1 and 3
    assert k3 == pytest.approx(held["temporal_k3_abs_err_pct"].median())
    assert f"k=3: {k3:.1f} %" in text and "heldout_temporal_k1_better_frac" not in on_disk
    rk3 = on_disk["heldout_rma_temporal_k3_abs_err_pct_median"]
    assert rk3 == pytest.approx(held["rma_temporal_k3_abs_err_pct"].median())
    assert "Reduced-major-axis scale and temporal averaging there" in text
    temporal = pd.read_csv(out / "temporal.csv").set_index("k_frames")
    assert temporal.loc[3, "rma_mean"] == pytest.approx(rma3)
    assert temporal.loc[3, "mc_mean"] == pytest.approx(mc3)
    mk3 = on_disk["heldout_mc_temporal_k3_abs_err_pct_median"]
    assert mk3 == pytest.approx(held["mc_temporal_k3_abs_err_pct"].median())
    assert "Motion-compensated averaging of the corrected maps there" in text
    hw = on_disk["heldout_weights_1_1_5_abs_err_pct_median"]
    assert hw == pytest.approx(held["weights_1_1_5_abs_err_pct"].median())
    assert "Member weights there (median; scenes better than 5:1:1): 1:1:1 " in text
    np.testing.assert_allclose(held.weights_5_1_1_abs_err_pct, held.avg_abs_err_pct)
    assert temporal.loc[1, "rma_foreground_mean"] == pytest.approx(
        on_disk["align_study_rma_foreground_abs_err_pct_mean"]
    )
    for name in ("table_3_1.csv", "alignment.csv", "temporal.csv", "timing.csv"):
        assert (out / name).is_file(), name
    comp = pd.read_csv(out / "alignment.csv").set_index("name")
    assert comp.loc["study_rma", "foreground_mean"] == pytest.approx(
        on_disk["align_study_rma_foreground_abs_err_pct_mean"]
    )
    assert comp.loc["1:1:5", "mean"] == pytest.approx(w115)
    pngs = sorted(p.name for p in out.glob("*.png"))
    for name in (
        "rgb_reference_prediction.png",
        "scatter_fit.png",
        "depth_curve.png",
        "fit_lines_env1.png",
        "error_grid_env1.png",
        "point_clouds_env1.png",
        "timing.png",
    ):
        assert name in pngs, name
    import pandas as pd

    table = pd.read_csv(out / "table_3_1.csv")
    assert list(table["env"]) == [1, 2, 3, 4, 5]
    for col in (
        "scale",
        "shift_cm",
        "min_err_pct",
        "max_err_pct",
        "avg_abs_err_pct",
        "abs_err_std_pct",
    ):
        assert col in table.columns


def test_heldout_sequences_follow_the_study_protocol():
    """The study's protocol on held-out random scenes: frames limited by the wall distance,
    hidden-wall scenes skipped, the same numbers twice."""
    import torch

    from labkit.depth.study import _ensemble, heldout_sequences, load_config
    from labkit.sim import random_vignette

    torch.set_num_threads(1)
    cfg = load_config(True, 0, width=96, height=72, grid_step_px=8, n_frames=8)
    ens = _ensemble(cfg)
    df = heldout_sequences(ens, cfg, n_scenes=3, seed=7000,
                           normalisations=("merged_depth", "median_mad"), temporal_k=(1, 3),
                           weight_sets=([5, 1, 1], [1, 1, 5]))
    assert len(df) == 3 and list(df.scene) == sorted(df.scene)
    for _, r in df.iterrows():
        wall = random_vignette(int(r.scene), "test").meta["far_wall_distance_m"]
        assert r.wall_m == wall
        assert r.n_frames == max(5, min(8, int((wall - 0.6) / 0.05) + 1))
        assert 0 <= r.avg_abs_err_pct < 1000 and 0 <= r.fg_fraction <= 1
    assert set(df.attrs["skipped_scenes"]).isdisjoint(df.scene)
    assert df.attrs["avg_abs_err_pct_mean"] == pytest.approx(df.avg_abs_err_pct.mean())
    # the reduced-major-axis scale beside the study's: a different, finite correction
    assert df.attrs["avg_abs_err_rma_pct_median"] == pytest.approx(
        df.avg_abs_err_rma_pct.median()
    )
    assert np.isfinite(df.avg_abs_err_rma_pct).all()
    assert not np.allclose(df.avg_abs_err_rma_pct, df.avg_abs_err_pct)
    # the normalisation comparison: the ensemble's own one reproduces the main columns, another
    # one gives other errors, and the paired counts are per scene
    np.testing.assert_array_equal(df.norm_merged_depth_abs_err_pct, df.avg_abs_err_pct)
    np.testing.assert_array_equal(
        df.norm_merged_depth_foreground_abs_err_pct, df.foreground_abs_err_pct
    )
    assert df.attrs["norm_merged_depth_better_frac"] == 0.0  # ties are not wins
    assert not np.allclose(df.norm_median_mad_abs_err_pct, df.avg_abs_err_pct)
    wins = sum(a < b for a, b in zip(df.norm_median_mad_abs_err_pct, df.avg_abs_err_pct,
                                     strict=True))
    assert df.attrs["norm_median_mad_better_frac"] == pytest.approx(wins / 3)
    assert df.attrs["foreground_scenes"] == df.foreground_abs_err_pct.notna().sum()
    # temporal averaging: a 1-frame window is the single-frame result, 3 frames are not
    np.testing.assert_allclose(df.temporal_k1_abs_err_pct, df.avg_abs_err_pct, rtol=1e-6)
    assert not np.allclose(df.temporal_k3_abs_err_pct, df.avg_abs_err_pct)
    wins3 = sum(a < b for a, b in zip(df.temporal_k3_abs_err_pct, df.avg_abs_err_pct,
                                      strict=True))
    assert df.attrs["temporal_k3_better_frac"] == pytest.approx(wins3 / 3)
    # both departures at once: a 1-frame window with the RMA scale is the RMA column, and the
    # paired count is against the study's single-frame polyfit result
    np.testing.assert_allclose(df.rma_temporal_k1_abs_err_pct, df.avg_abs_err_rma_pct, rtol=1e-6)
    assert not np.allclose(df.rma_temporal_k3_abs_err_pct, df.temporal_k3_abs_err_pct)
    wins_r = sum(a < b for a, b in zip(df.rma_temporal_k3_abs_err_pct, df.avg_abs_err_pct,
                                       strict=True))
    assert df.attrs["rma_temporal_k3_better_frac"] == pytest.approx(wins_r / 3)
    # member weightings: the ensemble's own reproduces the main column, another one does not
    np.testing.assert_array_equal(df.weights_5_1_1_abs_err_pct, df.avg_abs_err_pct)
    assert not np.allclose(df.weights_1_1_5_abs_err_pct, df.avg_abs_err_pct)
    assert df.attrs["weights_5_1_1_better_frac"] == 0.0
    # motion-compensated averaging of the corrected maps: one frame is the study's result
    np.testing.assert_allclose(df.mc_temporal_k1_abs_err_pct, df.avg_abs_err_pct, rtol=1e-6)
    assert not np.allclose(df.mc_temporal_k3_abs_err_pct, df.avg_abs_err_pct)
    assert 0 <= df.attrs["mc_temporal_k3_better_frac"] <= 1
    assert df.attrs["norm_median_mad_abs_err_pct_median"] == pytest.approx(
        df.norm_median_mad_abs_err_pct.median()
    )
    again = heldout_sequences(ens, cfg, n_scenes=3, seed=7000)
    assert "norm_median_mad_abs_err_pct" not in again.columns  # none asked for
    assert again.equals(df[list(again.columns)])  # the same numbers twice
    with pytest.raises(ConfigError, match="n_scenes=0"):
        heldout_sequences(ens, cfg, n_scenes=0)
    with pytest.raises(ConfigError, match="'minmax'"):
        heldout_sequences(ens, cfg, n_scenes=1, normalisations=["minmax"])
    with pytest.raises(ConfigError, match="k=0"):
        heldout_sequences(ens, cfg, n_scenes=1, temporal_k=[0])
    with pytest.raises(ConfigError, match=r"weight set \[1, 1\]; give 3 non-negative"):
        heldout_sequences(ens, cfg, n_scenes=1, weight_sets=[[1, 1]])


# ---- results as data: the long table, its flattening and what is read from it


RUN_KEYS = ("experiment", "quick", "seed", "time_total_s")  # added by run_experiment


def test_long_table_has_no_sentinels_and_no_nan(quick_run):
    from labkit import results

    out, _, on_disk, res = quick_run
    table = res.results
    assert list(table.columns[:6]) == [*results.COLUMNS, "value"]
    assert table["value"].notna().all() and np.isfinite(table["value"]).all()
    assert not (table["value"] == -1.0).any()
    assert not any(v == -1.0 for v in on_disk.values() if not isinstance(v, bool | str))
    keys = table[list(results.COLUMNS)]
    assert not keys.duplicated().any()  # one number per (scene, kind, variant, region, metric)


def test_metrics_json_is_the_flattened_table(quick_run):
    from labkit import results
    from labkit.depth import study_results as sr

    out, _, on_disk, res = quick_run
    flat = results.flatten(res.results, sr.metrics_key)
    numbers = {k: v for k, v in on_disk.items() if not isinstance(v, bool | str)}
    labels = set(on_disk) - set(flat)
    assert labels <= set(RUN_KEYS) | {"n_envs", "n_frames", "width", "height"} | {
        k for k, v in on_disk.items() if isinstance(v, bool | str)
    }, labels
    assert flat == {k: pytest.approx(v, rel=0, abs=0) for k, v in numbers.items() if k in flat}
    # the same keys by name as before the table: per environment, means, held-out statistics
    for k in ("avg_abs_err_pct_env3", "wall_abs_err_pct_env4", "trap_bottle_abs_err_pct_env1",
              "align_lsq_depth_foreground_abs_err_pct_mean", "temporal_best_k",
              "heldout_avg_abs_err_rma_pct_median", "heldout_norm_median_mad_better_frac",
              "heldout_mc_temporal_k3_foreground_better_frac", "time_infer_budget_ratio"):
        assert k in flat, k
    assert isinstance(on_disk["heldout_n_scenes"], int) and on_disk["temporal_best_k"] == 3


def test_csv_tables_are_pivots_of_the_table(quick_run):
    import io

    from labkit.depth import study_results as sr

    out, _, _, res = quick_run
    for name, fn in (("table_3_1", sr.table_3_1), ("alignment", sr.alignment),
                     ("temporal", sr.temporal), ("regions", sr.regions),
                     ("heldout_scenes", sr.heldout)):
        buf = io.StringIO()
        fn(res.results).to_csv(buf, index=False)
        assert buf.getvalue() == (out / f"{name}.csv").read_text(), name
    assert res.heldout.attrs["norm_median_mad_abs_err_pct_median"] == pytest.approx(
        res.heldout["norm_median_mad_abs_err_pct"].median()
    )


def test_findings_state_the_numbers_of_the_table(quick_run):
    from labkit.depth.study import findings

    out, _, on_disk, res = quick_run
    text = findings(res)
    mean = on_disk["avg_abs_err_pct_mean"]
    assert f"**{mean:.2f} %**" in text
    for i in range(1, 6):
        assert f"| {i} | {on_disk[f'avg_abs_err_pct_env{i}']:.2f} |" in text, i
    assert f"**{on_disk['foreground_abs_err_pct_mean']:.2f} %**" in text
    assert f"median {on_disk['heldout_avg_abs_err_pct_median']:.2f} %" in text
    assert f"{on_disk['align_lsq_disparity_abs_err_pct_mean']:.2f}" in text
    # the targets of experiments/depth_study.toml, met or missed, and their table on disk
    assert "**Targets: " in text and "avg_abs_err_pct_mean <= 12" in text
    status = "met" if mean <= 12 else "missed"
    assert "| avg_abs_err_pct_mean <= 12 | mean \\|error\\| of the study correction" in text
    import pandas as pd

    targets = pd.read_csv(out / "targets.csv", index_col=0)
    assert targets.loc["avg_abs_err_pct_mean <= 12", "status"] == status


def test_a_missing_measurement_is_absent_not_minus_one(quick_run):
    from labkit import datasets
    from labkit.depth import study
    from labkit.depth import study_results as sr

    out, _, on_disk, res = quick_run
    # env 2's floor is out of view in QUICK: no error rows, a count of 0, no key
    floor2 = res.regions[(res.regions.env == 2) & (res.regions.region == "floor")].iloc[0]
    assert floor2.n_points == 0 and np.isnan(floor2.avg_abs_err_pct)
    assert "floor_abs_err_pct_env2" not in on_disk and "floor_abs_err_pct_env1" in on_disk
    if not datasets.available("tum_rgbd"):
        assert "tum_abs_rel" not in on_disk and not len(res.tum)
    # no held-out scenes (heldout_scenes = 0): no rows, no keys, no table, a shorter summary
    assert study._heldout_rows(None, {"heldout_scenes": 0}, []) == []
    table = res.results[~res.results.scene.str.startswith("heldout")]
    flat = sr.flat_metrics(table)
    assert not [k for k in flat if k.startswith("heldout_")] and sr.heldout(table) is None
    import dataclasses

    short = dataclasses.replace(res, results=table)
    assert "held-out" not in study.summary(short) and "held-out" not in study.findings(short)
    # a variant without foreground in view leaves its foreground row out
    e = [{"scene": "env1", "variant_kind": "oracle", "variant": "depth", "region": r,
          "metric": "avg_abs_err_pct", "value": v} for r, v in (("all", 1.0), ("foreground", None))]
    from labkit import results

    t = sr.with_means(results.tidy(e))
    assert set(sr.flat_metrics(t)) == {"oracle_depth_abs_err_pct_mean"}
    assert np.isnan(sr.alignment(t).loc[0, "foreground_mean"])
