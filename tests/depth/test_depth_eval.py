"""depth-eval (labkit.depth.evaluation): the NYU-style metrics, the alignments, the priors, the
paired win fraction, the tables, a QUICK run on the shared real frames and the refusals."""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pandas as pd
import pytest

from labkit.camera import Frame, Intrinsics
from labkit.depth import evaluation as ev
from labkit.depth import metrics as mt
from labkit.errors import ConfigError, DatasetNotFoundError, LabkitWarning
from labkit.runner.experiment import run_experiment
from labkit.sequences import write_sequence
from tests.conftest import require_dataset

# --------------------------------------------------------------------------------------------
# metrics, by hand
# --------------------------------------------------------------------------------------------


def test_metrics_match_hand_computed_values_on_the_valid_range():
    gt = np.array([[1.0, 2.0], [4.0, 20.0]], np.float32)  # 20 m is outside 0.1-10 m
    pred = np.array([[1.25, 1.0], [4.0, 5.0]], np.float32)
    valid = mt.valid_depth_mask(gt, 0.1, 10.0)
    assert valid.tolist() == [[True, True], [True, False]]
    m = mt.depth_metrics(pred, gt, valid)
    assert m["n"] == 3
    assert m["abs_rel"] == pytest.approx((0.25 + 0.5 + 0.0) / 3)
    assert m["sq_rel"] == pytest.approx((0.0625 / 1 + 1.0 / 2 + 0.0) / 3)
    assert m["rmse"] == pytest.approx(math.sqrt((0.0625 + 1.0 + 0.0) / 3))
    assert m["rmse_log"] == pytest.approx(math.sqrt((math.log(1.25) ** 2 + math.log(0.5) ** 2) / 3))
    # ratios 1.25, 2, 1: 1.25 is not < 1.25; 2 is above 1.25^3 = 1.95
    assert (m["delta1"], m["delta2"], m["delta3"]) == pytest.approx((1 / 3, 2 / 3, 2 / 3))


def test_valid_depth_mask_drops_zero_nan_and_out_of_range():
    gt = np.array([0.0, np.nan, 0.05, 0.1, 5.0, 10.0, 10.5], np.float32)
    assert mt.valid_depth_mask(gt, 0.1, 10.0).tolist() == [0, 0, 0, 1, 1, 1, 0]
    with pytest.raises(ConfigError, match="min_depth_m < max_depth_m"):
        mt.valid_depth_mask(gt, 5.0, 1.0)


def test_paired_win_fraction_counts_strict_wins_over_complete_pairs():
    frac, wins, n = mt.paired_win_fraction([0.1, 0.3, np.nan, 0.2], [0.2, 0.2, 0.1, 0.2])
    assert (frac, wins, n) == (pytest.approx(1 / 3), 1, 3)  # the tie is no win
    frac, wins, n = mt.paired_win_fraction([np.nan], [0.1])
    assert math.isnan(frac) and (wins, n) == (0, 0)
    with pytest.raises(ConfigError, match="2 errors but 1"):
        mt.paired_win_fraction([0.1, 0.2], [0.1])


# --------------------------------------------------------------------------------------------
# alignments and priors
# --------------------------------------------------------------------------------------------


@pytest.fixture
def x(rng):
    return rng.uniform(0.2, 1.0, (48, 64)).astype(np.float64)


def _align(method, dep, disp, gt, wall=None):
    valid = mt.valid_depth_mask(gt, 0.1, 10.0)
    return ev.align_prediction(method, dep, disp, gt, valid, 0.1, 10.0, wall)


def test_lsq_depth_recovers_scale_and_shift_exactly(x):
    gt = (1.5 * x + 0.5).astype(np.float32)
    out = _align("lsq_depth", x, None, gt)
    np.testing.assert_allclose(out, gt, rtol=1e-5)


def test_lsq_disparity_recovers_scale_and_shift_on_inverse_depth_exactly(x):
    gt = (1.0 / (0.8 * x + 0.2)).astype(np.float32)  # 1 / gt is affine in the disparity x
    out = _align("lsq_disparity", None, x, gt)
    np.testing.assert_allclose(out, gt, rtol=1e-5)
    # an unfitted pixel (no reference) whose disparity maps past the range is clamped to it
    x2, gt2 = x.copy(), gt.copy()
    x2[0, 0], x2[0, 1], gt2[0, :2] = -5.0, 50.0, 0.0
    out = _align("lsq_disparity", None, x2, gt2)
    assert (out[0, 0], out[0, 1]) == (pytest.approx(10.0), pytest.approx(0.1))


def test_median_scaling_recovers_a_scale_exactly(x):
    gt = (3.0 * x).astype(np.float32)
    np.testing.assert_allclose(_align("median", x, None, gt), gt, rtol=1e-5)


def test_wall_alignment_is_the_study_correction_and_needs_wall_pixels(x):
    gt = (2.0 * x + 0.3).astype(np.float32)
    wall = gt > np.percentile(gt, 90)
    np.testing.assert_allclose(_align("wall", x, None, gt, (2.0, wall)), gt, rtol=1e-5)
    assert _align("wall", x, None, gt, None) is None
    assert _align("wall", x, None, gt, (2.0, np.zeros_like(wall))) is None
    with pytest.raises(ConfigError, match="choose from"):
        _align("nope", x, x, gt)


def test_ramp_prior_grows_linearly_from_the_bottom_row_to_the_top_row():
    r = ev.ramp_prior((5, 7), top_over_bottom=3.0)
    assert r.shape == (5, 7) and r.dtype == np.float32
    assert np.all(r == r[:, :1])  # constant along each row
    np.testing.assert_allclose(r[:, 0], [3.0, 2.5, 2.0, 1.5, 1.0])  # top row first
    np.testing.assert_allclose(np.diff(r[:, 0], 2), 0.0, atol=1e-6)
    with pytest.raises(ConfigError, match="ramp_top_over_bottom"):
        ev.ramp_prior((5, 7), 0.0)


def test_priors_align_like_models_a_ramp_scene_is_fitted_exactly(x):
    gt = (0.5 + 0.7 * ev.ramp_prior(x.shape, 2.0)).astype(np.float32)
    ramp = ev.ramp_prior(x.shape, 2.0)
    np.testing.assert_allclose(_align("lsq_depth", ramp, None, gt), gt, rtol=1e-5)
    const = ev.constant_prior(x.shape)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no rank warning from a constant's fit
        best = _align("lsq_depth", const, const, gt)
        inv = _align("lsq_disparity", const, const, gt)
    np.testing.assert_allclose(best, gt.mean(), rtol=1e-5)  # the best constant: the mean
    np.testing.assert_allclose(inv, 1.0 / np.mean(1.0 / gt), rtol=1e-5)


def test_depth_and_disparity_orientations_flip_linearly():
    p = np.array([[0.0, 1.0], [2.0, 4.0]], np.float32)
    np.testing.assert_allclose(ev.disparity_like(p, "relative_depth"), [[1, 0.75], [0.5, 0]])
    np.testing.assert_allclose(ev.depth_like(p, "relative_depth"), p)
    np.testing.assert_allclose(ev.disparity_like(p, "relative_disparity"), p)
    np.testing.assert_allclose(ev.depth_like(p, "relative_disparity"), [[1, 0.75], [0.5, 0]])


# --------------------------------------------------------------------------------------------
# tables
# --------------------------------------------------------------------------------------------


def _per_image():
    rows = []
    values = {  # (dataset, image): (model abs_rel, ramp abs_rel, constant abs_rel)
        ("a", "1"): (0.1, 0.2, 0.3),
        ("a", "2"): (0.3, 0.2, 0.3),
        ("b", "1"): (0.1, 0.4, 0.05),
    }
    for (d, i), vals in values.items():
        for model, v in zip(("ensemble", "ramp", "constant"), vals, strict=True):
            rows.append(
                {
                    "dataset": d,
                    "image": i,
                    "model": model,
                    "alignment": "lsq_depth",
                    "metric": "abs_rel",
                    "value": v,
                }
            )
    return pd.DataFrame(rows)


def test_win_table_per_dataset_and_pooled():
    wins = ev.win_table(_per_image(), rendered={"b": True})
    w = wins.set_index(["dataset", "prior"])
    assert w.loc[("a", "ramp"), "value"] == pytest.approx(0.5)
    assert w.loc[("b", "ramp"), "value"] == pytest.approx(1.0)
    assert w.loc[("all", "ramp"), ["wins", "n_images"]].tolist() == [2, 3]
    assert w.loc[("all", "constant"), "value"] == pytest.approx(1 / 3)
    assert w.loc[("sensor", "ramp"), "n_images"] == 2  # b is rendered


def test_summary_means_over_images_and_datasets():
    s = ev.summarise(
        _per_image(),
        rendered={"b": True},
        kinds={
            "ensemble": "relative_depth",
            "ramp": "relative_depth",
            "constant": "relative_depth",
        },
    )
    s = s[s["model"] == "ensemble"].set_index("dataset")
    assert s.loc["a", "value"] == pytest.approx(0.2) and s.loc["a", "n_images"] == 2
    assert s.loc["all", "value"] == pytest.approx(0.5 / 3)
    assert s.loc["sensor", "value"] == pytest.approx(0.2)
    assert s.loc["datasets_mean", "value"] == pytest.approx((0.2 + 0.1) / 2)
    assert bool(s.loc["a", "native"])  # relative depth is aligned in depth


# --------------------------------------------------------------------------------------------
# sources and refusals
# --------------------------------------------------------------------------------------------


def test_a_bad_source_path_is_named_with_the_fix(tmp_path):
    cfg = ev.load_config(quick=True, sources=[str(tmp_path / "no_such_scan")])
    with pytest.raises(ConfigError, match=r"no_such_scan.*nor an existing file.*Fix"):
        ev.resolve_sources(cfg)
    with pytest.raises(ConfigError, match="no_such_scan"):
        run_experiment(
            "depth-eval",
            tmp_path / "run",
            quick=True,
            overrides={"sources": [str(tmp_path / "no_such_scan")]},
        )


def test_unknown_source_options_and_models_are_refused(tmp_path):
    (tmp_path / "scan").mkdir()
    cfg = ev.load_config(
        quick=True, sources=[str(tmp_path / "scan")], source_options={"scan": {"strde": 2}}
    )
    with pytest.raises(ConfigError, match="strde"):
        ev.resolve_sources(cfg)


def _synthetic_sequence(folder, n=3):
    intr = Intrinsics(64, 48, 60.0, 60.0, 31.5, 23.5)
    rows = np.arange(48, dtype=np.float32)[:, None]
    frames = []
    for k in range(n):
        depth = np.where(rows < 24, 2.0, 0.8 + 1.2 * (47 - rows) / 23).astype(np.float32)
        depth = np.repeat(depth, 64, axis=1)
        rgb = np.zeros((48, 64, 3), np.uint8)
        rgb[..., 0] = (40 + 200 * depth / 2.0).astype(np.uint8)
        rgb[:, :, 1] = (30 * k) % 256
        frames.append(Frame(rgb, depth, intr, timestamp=k / 30))
    return write_sequence(folder, frames, "frames")


def test_a_path_source_with_a_wall_distance_gets_the_wall_alignment(tmp_path):
    seq = _synthetic_sequence(tmp_path / "wallscan")
    cfg = ev.load_config(
        quick=False,
        sources=[str(seq)],
        models=["ensemble"],
        grid_images=0,
        min_valid_px=100,
        source_options={"wallscan": {"wall_distance_m": 2.0}},
    )
    res = ev.run(cfg, tmp_path / "out")
    got = res.per_image
    assert set(got["dataset"]) == {"wallscan"} and got["image"].nunique() == 3
    assert set(got["alignment"]) == {"lsq_disparity", "lsq_depth", "median", "wall"}
    assert set(got["model"]) == {"ensemble", "constant", "ramp"}
    # the ramp is this scene's floor, the constant the wall: the study correction of a ramp
    ramp = got[
        (got["model"] == "ramp") & (got["alignment"] == "wall") & (got["metric"] == "abs_rel")
    ]
    assert len(ramp) == 3 and ramp["value"].max() < 0.2
    assert (tmp_path / "out" / "abs_rel_by_dataset.png").is_file()


# --------------------------------------------------------------------------------------------
# QUICK on the shared real frames
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    require_dataset("tum_rgbd")
    out = tmp_path_factory.mktemp("depth_eval") / "run"
    metrics = run_experiment("depth-eval", out, quick=True)
    return out, metrics


def test_quick_run_on_shared_real_frames_writes_tidy_tables(quick_run):
    out, metrics = quick_run
    per = pd.read_csv(out / "per_image.csv")
    assert list(per.columns[:6]) == ["dataset", "image", "model", "alignment", "metric", "value"]
    cfg = ev.load_config(quick=True)
    assert set(per["dataset"]) == set(cfg["sources"])  # every shared dataset with depth
    assert per.groupby("dataset")["image"].nunique().max() == 1  # QUICK: one image each
    assert set(per["model"]) == {*cfg["models"], *ev.PRIORS}
    assert set(per["metric"]) >= set(mt.DEPTH_METRIC_KEYS)
    summary = pd.read_csv(out / "summary.csv")
    assert {"all", "sensor", "datasets_mean"} <= set(summary["dataset"])
    wins = pd.read_csv(out / "wins.csv")
    assert wins["value"].between(0, 1).all()
    assert {
        "abs_rel_ensemble_lsq_disparity",
        "abs_rel_ramp_lsq_disparity",
        "win_ensemble_vs_ramp_lsq_disparity",
    } <= set(metrics)
    assert metrics["n_images"] == len(cfg["sources"])
    assert json.loads((out / "metrics.json").read_text())["experiment"] == "depth-eval"
    for png in ("abs_rel_by_dataset.png", "image_grid.png"):
        assert (out / png).stat().st_size > 10_000


def test_quick_run_reports_the_issue_17_targets_honestly(quick_run):
    out, metrics = quick_run
    targets = pd.read_csv(out / "targets.csv", index_col="target")
    assert len(targets) == 2 and set(targets["status"]) <= {"met", "missed"}
    row = targets.loc["win_ensemble_vs_ramp_lsq_disparity >= 0.7"]
    assert row["value"] == pytest.approx(metrics["win_ensemble_vs_ramp_lsq_disparity"])
    gain = metrics["abs_rel_gain_ensemble_vs_ramp_lsq_disparity"]
    assert gain == pytest.approx(
        metrics["abs_rel_ramp_lsq_disparity"] - metrics["abs_rel_ensemble_lsq_disparity"]
    )


def test_a_source_without_a_usable_image_is_listed_as_skipped_with_why(tmp_path):
    good = _synthetic_sequence(tmp_path / "wallscan")
    bad = _synthetic_sequence(tmp_path / "emptyscan")
    for png in bad.glob("frame-*.depth.png"):  # every depth pixel invalid
        import cv2

        raw = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
        cv2.imwrite(str(png), np.zeros_like(raw))
    cfg = ev.load_config(
        quick=False, sources=[str(good), str(bad)], models=["ensemble"], grid_images=0,
        min_valid_px=100,
    )
    with pytest.warns(LabkitWarning, match="emptyscan.*no image with at least"):
        res = ev.run(cfg, tmp_path / "out")
    assert res.metrics["n_sources"] == 1 and res.metrics["sources"] == "wallscan"
    assert res.metrics["sources_skipped"].startswith("emptyscan (no image")
    cfg = ev.load_config(
        quick=False, sources=[str(bad)], models=["ensemble"], grid_images=0, min_valid_px=100
    )
    with pytest.warns(LabkitWarning), pytest.raises(DatasetNotFoundError, match="no source left"):
        ev.run(cfg, tmp_path / "out2")


# --------------------------------------------------------------------------------------------
# a model is not scored on what it learnt from
# --------------------------------------------------------------------------------------------


def test_a_fine_tuned_model_is_refused_on_its_own_recording_and_scored_elsewhere(tmp_path):
    pytest.importorskip("torch")
    from labkit.depth.finetune import finetune

    trained_on = _synthetic_sequence(tmp_path / "kitchen", n=24)
    elsewhere = _synthetic_sequence(tmp_path / "office", n=2)
    card = finetune(trained_on, tmp_path / "ft", member="dilated_cnn_128x96", steps=2,
                    verbose=False)
    assert card["training_sources"] == [str(trained_on.resolve())]
    base = dict(models=["ensemble", str(tmp_path / "ft")], alignments=["lsq_disparity"],
                grid_images=0, min_valid_px=100)
    with pytest.raises(ConfigError, match=r"dilated_cnn_128x96@ft was trained on .*kitchen.*"
                                          r"source 'kitchen'.*allow_training_sources=true"):
        ev.run(ev.load_config(quick=True, sources=[str(trained_on)], **base), tmp_path / "o1")
    assert not (tmp_path / "o1").exists()  # refused before anything was written
    # a folder inside the training recording is the same recording
    with pytest.raises(ConfigError, match="was trained on"):
        ev.run(ev.load_config(quick=True, sources=[str(trained_on / ".")], **base),
               tmp_path / "o2")
    res = ev.run(ev.load_config(quick=True, sources=[str(elsewhere)], **base), tmp_path / "o3")
    assert set(res.per_image["model"]) == {"ensemble", "dilated_cnn_128x96@ft", "constant", "ramp"}
    assert res.metrics["training_sources_evaluated"] == ""
    told = ev.run(ev.load_config(quick=True, sources=[str(trained_on)],
                                 allow_training_sources=True, **base), tmp_path / "o4")
    assert told.metrics["training_sources_evaluated"] == "dilated_cnn_128x96@ft:kitchen"
    assert any("trained on" in n for n in told.notes)


def test_a_model_folder_with_several_weights_files_is_refused(tmp_path):
    folder = tmp_path / "two"
    folder.mkdir()
    (folder / "a.pt").write_bytes(b"")
    (folder / "b.pt").write_bytes(b"")
    with pytest.raises(ConfigError, match=r"holds 2 weights files.*name the \.pt file"):
        ev.run(ev.load_config(quick=True, models=[str(folder)]), tmp_path / "out")
