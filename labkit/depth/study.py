"""Experiment 4: the five-environment monocular depth error study (Study B), simulated.

``python -m labkit run depth-study [--quick]`` or :func:`run_study` from a notebook.

Per environment (:func:`labkit.sim.depth_environments`), ``n_frames`` = 20 RGB-D frames
``frame_dt_s`` = 1/3 s apart while the camera moves forward at ``speed_mps`` = 0.15 m/s,
rendered with the simulated D415 (noise, holes, left band): that noisy depth is the
*reference*, as the study's D415 was; the exact ground truth is reported beside it. The
three-member ensemble (5 : 1 : 1, merged-depth normalisation) predicts pseudo-depth, the
study's correction maps it to metres (scale: mean polyfit slope of the first 5 frames; shift
per frame from the known far-wall distance), and errors ``(real - corrected) / real`` are
sampled every ``grid_step_px`` = 50 px.

Outputs in ``out_dir``: ``table_3_1.csv`` (the study's Table 3.1 analogue), ``alignment.csv``
(methods and normalisations compared: the mean error per environment and over the
foreground objects), ``temporal.csv`` (the same per averaging window, with the study's polyfit
scale and, ``rma_*``, the reduced-major-axis one; ``mc_*``: the corrected maps averaged with
motion compensation instead), ``regions.csv``,
``timing.csv``, ``tum.csv`` (when the TUM frames are in a data root), ``heldout_scenes.csv``
(the same protocol on ``heldout_scenes`` random held-out scenes, :func:`heldout_sequences`),
the figures (PNG) and the metrics returned to ``metrics.json``.

Results as data: :func:`evaluate` measures everything into one long-form table, a row per
(scene, variant kind, variant, region, metric) with its ``value``
(:mod:`labkit.depth.study_results` describes the rows), written as ``results.csv``. Every
CSV above is a pivot of it, ``metrics.json`` its flattening with the key names of
:func:`labkit.depth.study_results.metrics_key`, and :func:`summary` / :func:`findings`
state its numbers in words. A number that could not be measured (a region out of view, no
TUM data, no held-out scenes) is absent, never a placeholder.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from pathlib import Path
from typing import Any

import numpy as np

from labkit import datasets, results, sequences
from labkit.atomic import atomic_path
from labkit.camera import backproject
from labkit.config import load_config as load_experiment_config
from labkit.depth import align as al
from labkit.depth import metrics as mt
from labkit.depth import plots as dp
from labkit.depth import study_results as sr
from labkit.depth.ensemble import combine
from labkit.depth.heldout import heldout_sequences
from labkit.depth.protocol import (
    _check_weight_sets,
    _picklable,
    _pooled_stats,
    _study_correct,
    camera_poses,
    far_wall_mask,
    render_environment,
)
from labkit.depth.sources import load_ensemble
from labkit.depth.study_results import column, findings, summary, weights_tag
from labkit.errors import ConfigError
from labkit.parallel import map_jobs
from labkit.progress import progress
from labkit.sim import (
    REGIONS,
    depth_environments,
)

__all__ = [
    "StudyResult",
    "load_config",
    "camera_poses",
    "render_environment",
    "evaluate",
    "tabulate",
    "write_tables",
    "run_study",
    "run_experiment",
    "time_models",
    "tum_evaluation",
    "far_wall_mask",
    "oracle_prediction",
    "ORACLES",
    "heldout_sequences",
    "summary",
    "findings",
    "weights_tag",
    "published_table",
    "figure_paths",
]


@dataclasses.dataclass
class StudyResult:
    """Everything the notebook shows: tables (pandas), flat metrics, figure paths; all of
    them pivots or a flattening of the long table ``results``."""

    table: Any  # Table 3.1 analogue
    alignment: Any
    temporal: Any
    regions: Any
    timing: Any
    tum: Any
    metrics: dict[str, Any]
    figures: list[Path]
    out_dir: Path
    heldout: Any = None  # the protocol on held-out random scenes (heldout_sequences)
    #: the long-form results table every other attribute is read from
    #: (:mod:`labkit.depth.study_results`)
    results: Any = None


def load_config(quick: bool = False, seed: int = 0, **overrides) -> dict[str, Any]:
    """``experiments/depth_study.toml`` (``[quick]`` applied when ``quick``)."""
    return load_experiment_config(sr.EXPERIMENT, overrides, quick=quick, seed=seed)


def _ensemble(config: dict[str, Any], normalisation: str | None = None):
    """The study's ensemble: ``members`` are model specs (built-in names by default; any
    source :func:`labkit.depth.sources.load_model` reads), weighted by ``weights``."""
    names = list(config["members"])
    weights = [float(w) for w in config["weights"]]
    if len(names) != len(weights):
        raise ConfigError(
            f"depth_study: {len(names)} members but {len(weights)} weights; give one weight each"
        )
    return load_ensemble(
        names,
        weights,
        normalisation=normalisation or str(config["normalisation"]),
        common_max_m=float(config["common_max_m"]),
        threads=int(config["threads"]),
        model_dir=config.get("model_dir") or None,
    )


def time_models(ensemble, rgb: np.ndarray, runs: int = 20) -> Any:
    """Per-member and total inference time on ``rgb`` (ms, mean +- std over ``runs``).

    Returns a pandas DataFrame (``model``, ``mean_ms``, ``std_ms``, ``device``); one warm-up
    call per member is not counted.
    """
    import pandas as pd

    totals = np.zeros(runs)
    rows = []
    per = {m.name: np.zeros(runs) for m in ensemble.members}
    for m in ensemble.members:
        m.predict(rgb)
    for i in progress(range(runs), desc="timing", unit="run"):
        t0 = time.perf_counter()
        preds = ensemble.predict_members(rgb)
        ensemble.merge(preds)
        totals[i] = 1e3 * (time.perf_counter() - t0)
        for name, ms in ensemble.last_times_ms.items():
            per[name][i] = ms
    for name, v in per.items():
        rows.append({"model": name, "mean_ms": v.mean(), "std_ms": v.std(), "device": "cpu"})
    rows.append(
        {
            "model": "ensemble (all three)",
            "mean_ms": totals.mean(),
            "std_ms": totals.std(),
            "device": "cpu",
        }
    )
    return pd.DataFrame(rows)


def tum_evaluation(ensemble, frames: list[str]) -> Any:
    """abs_rel and delta1 of the ensemble on real TUM RGB-D frames after alignment.

    Two alignments per frame: least squares in disparity space on the ensemble's
    disparity-oriented merge (MiDaS's protocol) and least squares in depth space on the
    merged-depth output. Returns a DataFrame, empty when the TUM frames are in no data root
    (nothing is downloaded).
    """
    import pandas as pd

    rows = []
    if not datasets.available("tum_rgbd"):
        return pd.DataFrame(rows)
    for item in progress(frames, desc="TUM frames", unit="frame"):
        seq, _, idx = item.partition(":")
        f = sequences.tum_frame(seq, int(idx or 1))
        preds = ensemble.predict_members(f.rgb)
        disp = ensemble.merge_disparity(preds)
        merged = ensemble.merge(preds)
        valid = f.depth > 0
        a_disp = al.align_lsq_disparity(disp, f.depth, valid, max_depth_m=10.0).apply(disp)
        a_dep = al.align_lsq_depth(merged, f.depth, valid).apply(merged)
        m1 = mt.depth_metrics(a_disp, f.depth)
        m2 = mt.depth_metrics(a_dep, f.depth)
        rows.append(
            {
                "frame": item,
                "abs_rel_lsq_disparity": m1["abs_rel"],
                "delta1_lsq_disparity": m1["delta1"],
                "abs_rel_lsq_depth": m2["abs_rel"],
                "delta1_lsq_depth": m2["delta1"],
                "n": m1["n"],
            }
        )
    return pd.DataFrame(rows)


def _cloud(depth: np.ndarray, intr, stride: int = 4) -> np.ndarray:
    d = np.where(np.isfinite(depth) & (depth > 0), depth, 0).astype(np.float32)
    pts = backproject(d, intr, stride=stride)[0]
    return pts[np.isfinite(pts).all(1)]


#: the oracles of :func:`oracle_prediction`
ORACLES = ("depth", "disparity")


def oracle_prediction(
    gt_depth: np.ndarray, kind: str, normalisation: str = "merged_depth", common_max_m: float = 10.0
) -> np.ndarray:
    """A perfect member's merged output: the exact depth (``kind="depth"``) or its inverse
    (``"disparity"``) put through the ensemble normalisation ``normalisation`` as its only
    member (no surface: the farthest depth of the frame).

    With ``"disparity"`` and the merged-depth normalisation the result is the linearly
    flipped inverse depth, which is not affine in depth: the study's linear correction then
    errs even on a perfect prediction. The two oracles measure the floor of the method.
    """
    if kind not in ORACLES:
        raise ConfigError(f"oracle kind {kind!r}; choose one of {ORACLES}")
    g = np.asarray(gt_depth, dtype=np.float32)
    valid = g > 0
    far = float(g[valid].max()) if valid.any() else 10.0
    g = np.where(valid, g, far).astype(np.float32)
    if kind == "depth":
        return combine([g], ["relative_depth"], [1.0], normalisation, common_max_m, 0)
    return combine([1.0 / g], ["relative_disparity"], [1.0], normalisation, common_max_m, 0)


@dataclasses.dataclass
class _Env:
    """One study environment, filmed, predicted and corrected: what every stage reads."""

    env: int
    scene: Any
    frames: list
    member_preds: list
    merged: dict  # normalisation -> merged maps
    main: list  # the merged maps of the study's normalisation
    als: list  # the study's alignment per frame
    corrected: list
    walls: list
    region_idx: list
    step: int
    n_sf: int

    @property
    def name(self) -> str:
        return f"env{self.env}"

    @functools.cached_property
    def reals(self) -> list:
        return [f.depth for f in self.frames]

    @functools.cached_property
    def fg_masks(self) -> list:
        return [ri == REGIONS.index("foreground") for ri in self.region_idx]

    def pooled(self, corr, masks=None, refs=None, grid=None) -> dict[str, Any]:
        return _pooled_stats(self.reals if refs is None else refs, corr, grid or self.step, masks)

    def correct(self, preds, scale_estimator: str = "polyfit") -> list:
        return _study_correct(preds, self.reals, self.walls, self.n_sf, scale_estimator)[1]


def _observe(scene, ens, config: dict[str, Any], seed: int, clock: dict[str, float]) -> _Env:
    """Render one environment, predict it (``clock``: seconds spent rendering and predicting,
    added up) and apply the study's correction to its main merged prediction."""
    t0 = time.perf_counter()
    frames = render_environment(scene, config, seed)
    clock["render"] += time.perf_counter() - t0
    t0 = time.perf_counter()
    member_preds = [ens.predict_members(f.rgb)
                    for f in progress(frames, desc="predict", unit="frame")]
    clock["predict"] += time.perf_counter() - t0
    tol = float(config["wall_plane_tol_m"])
    walls = [far_wall_mask(f, scene, tol) for f in frames]
    merged = {n: [ens.merge(p, n) for p in member_preds] for n in config["normalisations"]}
    main = merged.get(str(config["normalisation"])) or [ens.merge(p) for p in member_preds]
    n_sf = int(config["n_scale_frames"])
    als, corrected = _study_correct(main, [f.depth for f in frames], walls, n_sf)
    return _Env(
        int(scene.meta["environment"]), scene, frames, member_preds, merged, main, als,
        corrected, walls, [scene.region_map(f.object_id) for f in frames],
        int(config["grid_step_px"]), n_sf,
    )


def _row(scene: str, kind: str, variant, region: str, metric: str, value) -> dict[str, Any]:
    return {"scene": scene, "variant_kind": kind, "variant": str(variant), "region": region,
            "metric": metric, "value": value}


def _stats_rows(scene: str, region: str, s: dict[str, Any]) -> list[dict[str, Any]]:
    """The study's errors in ``region`` (NaN, so absent, where it has no grid point)."""
    return [
        _row(scene, "study", "study", region, m, s[k])
        for m, k in (("avg_abs_err_pct", "abs_mean_pct"), ("abs_err_std_pct", "abs_std_pct"),
                     ("mean_err_pct", "mean_pct"), ("n_points", "n"))
    ]


def _environment(scene, ens, config: dict[str, Any], seed: int, weight_sets):
    """One study environment observed (:func:`_observe`) and measured (Table 3.1, regions,
    comparisons): ``(env, rows, clock)``, a job of :func:`evaluate` on the process pool."""
    clock = {"render": 0.0, "predict": 0.0}
    e = _observe(scene, ens, config, seed, clock)
    return e, _study_rows(e) + _comparison_rows(e, ens, config, weight_sets), clock


def _study_rows(e: _Env) -> list[dict[str, Any]]:
    """Table 3.1 (the study's correction against the reference, region ``all``) and the
    regions (wall, floor, foreground and the environment's trap object)."""
    st = e.pooled(e.corrected)
    st_gt = e.pooled(e.corrected, refs=[f.gt_depth for f in e.frames])
    shifts = np.array([a.shift for a in e.als])
    dense = [mt.depth_metrics(c, r) for c, r in zip(e.corrected, e.reals, strict=True)]
    values = {
        "scale": e.als[0].scale,
        "scale_cm_per_unit": 100.0 * e.als[0].scale,
        "shift_cm": 100.0 * shifts.mean(),
        "shift_std_cm": 100.0 * shifts.std(),
        "min_err_pct": st["min_pct"],
        "max_err_pct": st["max_pct"],
        "avg_abs_err_pct": st["abs_mean_pct"],
        "abs_err_std_pct": st["abs_std_pct"],
        "mean_err_pct": st["mean_pct"],
        "avg_abs_err_vs_gt_pct": st_gt["abs_mean_pct"],
        "abs_rel": float(np.mean([d["abs_rel"] for d in dense])),
        "delta1": float(np.mean([d["delta1"] for d in dense])),
        "n_points": st["n"],
    }
    rows = [_row(e.name, "study", "study", "all", m, v) for m, v in values.items()]
    for reg in ("wall", "floor", "foreground"):
        ridx = REGIONS.index(reg)
        rows += _stats_rows(e.name, reg, e.pooled(e.corrected, [ri == ridx for ri in e.region_idx]))
    trap = e.scene.meta.get("trap_object")
    if trap:
        tid = e.scene.object(trap).object_id
        masks = [f.object_id == tid for f in e.frames]
        rows += _stats_rows(
            e.name, f"trap: {trap}", e.pooled(e.corrected, masks, grid=max(e.step // 5, 2))
        )
    return rows


def _variant_rows(e: _Env, kind: str, variant, corr) -> list[dict[str, Any]]:
    """One compared variant's mean absolute error over all grid points and over the
    foreground objects (absent where none is in view)."""
    fg = e.pooled(corr, e.fg_masks)
    return [
        _row(e.name, kind, variant, "all", "avg_abs_err_pct", e.pooled(corr)["abs_mean_pct"]),
        _row(e.name, kind, variant, "foreground", "avg_abs_err_pct",
             fg["abs_mean_pct"] if fg["n"] else None),
    ]


def _aligned(e: _Env, ens, meth: str, cap: float) -> list:
    """The main merged prediction aligned to the reference by method ``meth``."""
    main, reals = e.main, e.reals
    if meth == "study":
        return e.corrected
    if meth == "study_rma":
        return e.correct(main, "rma")
    if meth == "lsq_depth":
        return [al.align_lsq_depth(p, r).apply(p) for p, r in zip(main, reals, strict=True)]
    if meth == "lsq_disparity":
        disp = [ens.merge_disparity(p) for p in e.member_preds]
        return [
            al.align_lsq_disparity(p, r, max_depth_m=cap).apply(p)
            for p, r in zip(disp, reals, strict=True)
        ]
    if meth == "median":
        return [al.align_median(p, r).apply(p) for p, r in zip(main, reals, strict=True)]
    raise ConfigError(f"align_methods: unknown {meth!r}; choose from {al.ALIGN_METHODS}")


def _comparison_rows(e: _Env, ens, config: dict[str, Any], weight_sets) -> list[dict[str, Any]]:
    """The comparisons on one environment: normalisations and member weightings (each with
    the study's correction), the oracles, the alignment methods and the averaging windows."""
    rows = []
    for n, preds in e.merged.items():
        rows += _variant_rows(e, "normalisation", n, e.correct(preds))
    for w in weight_sets:
        preds = [ens.merge(p, weights=w) for p in e.member_preds]
        rows += _variant_rows(e, "weights", weights_tag(w), e.correct(preds))
    for kind in ORACLES:  # exact depth as a perfect relative-depth or -disparity member
        preds = [
            oracle_prediction(f.gt_depth, kind, ens.normalisation, ens.common_max_m)
            for f in e.frames
        ]
        rows += _variant_rows(e, "oracle", kind, e.correct(preds))
    cap = float(config["max_depth_m"])
    for meth in config["align_methods"]:
        rows += _variant_rows(e, "alignment", meth, _aligned(e, ens, meth, cap))
    poses = [f.T_world_cam for f in e.frames]
    for k in [int(k) for k in config["temporal_k"]]:
        avg = al.temporal_average(e.main, k)
        rows += _variant_rows(e, "temporal", k, e.correct(avg))
        rows += _variant_rows(e, "temporal_rma", k, e.correct(avg, "rma"))
        mc = al.motion_compensated_average(e.corrected, poses, e.frames[0].intrinsics, k)
        rows += _variant_rows(e, "temporal_mc", k, mc)
    return rows


@dataclasses.dataclass
class _Figures:
    """What the study's figures need, gathered environment by environment."""

    out_dir: Path
    panels: list = dataclasses.field(default_factory=list)
    scatter: list = dataclasses.field(default_factory=list)
    fit_frames: list = dataclasses.field(default_factory=list)
    paths: list = dataclasses.field(default_factory=list)


def _env_figures(e: _Env, config: dict[str, Any], figs: _Figures) -> None:
    """One environment's figures (error grid, point clouds) and its samples for the
    study-wide ones."""
    import matplotlib.pyplot as plt

    i = min(int(config["figure_frame"]), int(config["n_frames"]) - 1)
    f0 = e.frames[i]
    figs.panels.append({"title": f"env {e.env}", "rgb": f0.rgb, "reference": f0.depth,
                        "merged": e.main[i], "corrected": e.corrected[i]})
    figs.scatter.append({"title": f"env {e.env}", "merged": e.main[i], "real": f0.depth})
    if e.env == 1:
        figs.fit_frames = [
            {"title": f"env 1 frame {j}", "merged": e.main[j], "real": e.reals[j]}
            for j in range(min(len(e.frames), 6))
        ]
    p = figs.out_dir / f"error_grid_env{e.env}.png"
    grid0 = mt.grid_errors(f0.depth, e.corrected[i], e.step)
    dp.error_grid(f0.rgb, grid0, p, title=f"env {e.env}, frame {i}:")
    figs.paths.append(p)
    if e.env in [int(x) for x in config["point_cloud_envs"]]:
        p = figs.out_dir / f"point_clouds_env{e.env}.png"
        dp.overlay_point_clouds(
            _cloud(f0.depth, f0.intrinsics),
            _cloud(e.corrected[i], f0.intrinsics),
            p,
            title=f"env {e.env}: reference (blue) vs corrected (red)",
        )
        figs.paths.append(p)
    plt.close("all")


def _study_figures(figs: _Figures, timing_table) -> None:
    """The study-wide figures: panels, the linearity plots and the timing bars."""
    import matplotlib.pyplot as plt

    for name, fig_fn, arg in (
        ("rgb_reference_prediction.png", dp.panels, figs.panels),
        ("scatter_fit.png", dp.scatter_fit, figs.scatter),
        ("depth_curve.png", dp.depth_curve, figs.scatter),
        ("fit_lines_env1.png", dp.fit_lines, figs.fit_frames),
        ("timing.png", dp.timing_bars, timing_table),
    ):
        fig_fn(arg, figs.out_dir / name)
        figs.paths.append(figs.out_dir / name)
    plt.close("all")


def _timing_rows(ens, rgb, config: dict[str, Any], clock: dict[str, float]) -> list[dict]:
    """Inference time at 640x480 on this CPU (per member and the ensemble), the budget
    ratio, and the seconds spent rendering and predicting the environments."""
    import cv2

    rgb640 = cv2.resize(rgb, (640, 480), interpolation=cv2.INTER_LINEAR)
    timed = time_models(ens, rgb640, int(config["timing_runs"]))
    rows = []
    for _, r in timed.iterrows():
        v = "ensemble" if r["model"].startswith("ensemble") else r["model"]
        rows += [_row("", "timing", v, "", "mean_ms", float(r["mean_ms"])),
                 _row("", "timing", v, "", "std_ms", float(r["std_ms"]))]
        if v == "ensemble":
            rows.append(_row("", "timing", v, "", "budget_ratio", float(r["mean_ms"]) / 100.0))
    rows += [_row("", "timing", k, "", "time_s", v) for k, v in clock.items()]
    return rows


def _heldout_variants(config: dict[str, Any], weight_sets) -> list[tuple[str, str]]:
    """(kind, variant) of the held-out scenes' columns, in their order."""
    out = [("study", "study"), ("alignment", "study_rma")]
    out += [("normalisation", n) for n in config["normalisations"]]
    out += [("weights", weights_tag(w)) for w in weight_sets]
    for k in [int(k) for k in config["temporal_k"] if int(k) > 1]:
        out += [("temporal", str(k)), ("temporal_rma", str(k)), ("temporal_mc", str(k))]
    return out


def _heldout_rows(ens, config: dict[str, Any], weight_sets) -> list[dict[str, Any]]:
    """The same protocol on ``heldout_scenes`` held-out random scenes
    (:func:`heldout_sequences`): per scene, its statistics (mean, median, paired fraction
    better than the study's single-frame result) and the counts; none when 0 are asked."""
    if int(config.get("heldout_scenes", 0)) <= 0:
        return []
    df = heldout_sequences(
        ens,
        config,
        int(config["heldout_scenes"]),
        int(config["heldout_seed"]),
        normalisations=list(config["normalisations"]),
        weight_sets=weight_sets,
        temporal_k=[int(k) for k in config["temporal_k"] if int(k) > 1],
    )
    scenes = [f"heldout:{int(s)}" for s in df["scene"]]
    rows = [_row(s, "", "", "", c, v) for c in ("wall_m", "n_frames") for s, v
            in zip(scenes, df[c], strict=True)]
    a = df.attrs
    stats = []
    for kind, v in _heldout_variants(config, weight_sets):
        for region in ("all", "foreground"):
            col = column(kind, v, region, heldout=True)
            rows += [_row(s, kind, v, region, "avg_abs_err_pct", x)
                     for s, x in zip(scenes, df[col], strict=True)]
            stats += [_row(f"heldout:{st}", kind, v, region, "avg_abs_err_pct", a[f"{col}_{st}"])
                      for st in ("mean", "median")]
            better = col.removesuffix("_abs_err_pct") + "_better_frac"
            if better in a:
                stats.append(_row("heldout", kind, v, region, "better_frac", a[better]))
    rows += [_row(s, "", "", "", "fg_fraction", v) for s, v in
             zip(scenes, df["fg_fraction"], strict=True)]
    stats += [_row("heldout", "", "", "", "n_scenes", len(df)),
              _row("heldout", "", "", "", "foreground_scenes", a["foreground_scenes"])]
    return rows + stats


def _tum_rows(ens, config: dict[str, Any]) -> list[dict[str, Any]]:
    """abs_rel and delta1 on the real TUM frames per frame and their means; none without
    the TUM data."""
    tum = tum_evaluation(ens, list(config["tum_frames"]))
    rows, means = [], []
    for meth in ("lsq_disparity", "lsq_depth"):
        for m in ("abs_rel", "delta1"):
            col = f"{m}_{meth}"
            if col not in tum:
                continue
            rows += [_row(f"tum:{f}", "alignment", meth, "all", m, v)
                     for f, v in zip(tum["frame"], tum[col], strict=True)]
            means.append(_row("tum:mean", "alignment", meth, "all", m,
                              float(np.mean(tum[col].to_numpy()))))
    if len(tum):
        rows += [_row(f"tum:{f}", "", "", "", "n", v)
                 for f, v in zip(tum["frame"], tum["n"], strict=True)]
        means.append(_row("tum", "", "", "", "n_frames", len(tum)))
    return rows + means


def evaluate(config: dict[str, Any], out_dir: Path | str) -> tuple[Any, dict[str, Any], list]:
    """Measure the study: the long-form results table (a row per scene, variant kind,
    variant, region and metric; see :mod:`labkit.depth.study_results`), the run's labels
    for ``metrics.json`` and the figures (written into ``out_dir``).

    Stages: render and predict each environment and apply the study's correction
    (:func:`_observe`); Table 3.1 and the regions (:func:`_study_rows`); the comparisons
    of normalisations, member weights, oracles, alignments and averaging windows
    (:func:`_comparison_rows`); the means over the environments
    (:func:`labkit.depth.study_results.with_means`); timing; the held-out scenes; the
    real TUM frames; the figures.
    """
    import pandas as pd
    import torch

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(int(config["threads"]))
    seed = int(config.get("seed", 0))
    ens = _ensemble(config)
    weight_sets = _check_weight_sets(
        config.get("weight_sets", []), len(ens.members), "depth_study weight_sets"
    )
    envs = depth_environments(
        int(config["scene_seed"]) + seed,
        float(config["wall_distance_m"]),
        float(config["camera_height_m"]),
    )
    clock = {"render": 0.0, "predict": 0.0}
    figs = _Figures(out_dir)
    rows = []
    # the environments on every core (each is filmed from its own seed: the serial numbers),
    # their figures here, in order
    jobs = [(scene, ens, config, seed, weight_sets) for scene in envs]
    workers = None if _picklable(ens) else 1
    done = map_jobs(_environment, jobs, workers, desc="environments", unit="env")
    for e, env_rows, env_clock in done:
        rows += env_rows
        clock = {k: clock[k] + env_clock[k] for k in clock}
        _env_figures(e, config, figs)
    table = sr.with_means(results.tidy(rows))
    rows = _timing_rows(ens, figs.panels[0]["rgb"], config, clock)
    rows += _heldout_rows(ens, config, weight_sets) + _tum_rows(ens, config)
    table = pd.concat([table, results.tidy(rows)], ignore_index=True)
    _study_figures(figs, sr.timing(table))
    return table, sr.labels(table, config, bool(torch.cuda.is_available())), figs.paths


def tabulate(table, labels: dict[str, Any], out_dir: Path, figures: list) -> StudyResult:
    """The :class:`StudyResult` of a results table: its pivots and ``metrics.json``'s flat
    dict (:func:`labkit.depth.study_results.flat_metrics`)."""
    return StudyResult(
        table=sr.table_3_1(table),
        alignment=sr.alignment(table),
        temporal=sr.temporal(table),
        regions=sr.regions(table),
        timing=sr.timing(table),
        tum=sr.tum(table),
        metrics=sr.flat_metrics(table, labels),
        figures=list(figures),
        out_dir=Path(out_dir),
        heldout=sr.heldout(table),
        results=table,
    )


def write_tables(res: StudyResult) -> list[Path]:
    """The study's CSV tables in ``res.out_dir``: ``results.csv`` (the long table), Table
    3.1, the comparisons, the windows, the regions, the timing, and where measured the
    held-out scenes and the TUM frames."""
    out = res.out_dir
    paths = results.write_table(res.results, out, "results")
    for name, df in (
        ("table_3_1", res.table),
        ("alignment", res.alignment),
        ("temporal", res.temporal),
        ("regions", res.regions),
        ("timing", res.timing),
        ("heldout_scenes", res.heldout),
        ("tum", res.tum),
    ):
        if df is not None and len(df):
            with atomic_path(out / f"{name}.csv") as tmp:
                df.to_csv(tmp, index=False)
            paths.append(out / f"{name}.csv")
    return paths


def run_study(config: dict[str, Any], out_dir: Path | str) -> StudyResult:
    """Run the whole study (:func:`evaluate`, :func:`tabulate`, :func:`write_tables`); see
    the module docstring for what is written."""
    table, labels, figures = evaluate(config, out_dir)
    res = tabulate(table, labels, Path(out_dir), figures)
    write_tables(res)
    return res


def run_experiment(config: dict[str, Any], out_dir: Path) -> dict[str, Any]:
    """Registry entry point (``depth-study``): run the study, return the flat metrics."""
    return run_study(config, out_dir).metrics


def published_table() -> Any:
    """Study B's Table 3.1 as published (row 5's min/max are swapped in the report)."""
    import pandas as pd

    rows = [
        (1, 17.73, 47.25, -80.18, 11.78, 11.78, 16.91),
        (2, 19.68, 74.35, -67.53, 38.10, 7.39, 12.52),
        (3, 32.61, 56.42, -53.93, 8.17, 10.50, 11.81),
        (4, 25.34, 58.97, -49.55, 9.17, 5.96, 8.12),
        (5, 26.16, 64.79, -46.21, 42.46, 10.86, 9.58),
    ]
    cols = [
        "env",
        "scale",
        "shift_cm",
        "min_err_pct",
        "max_err_pct",
        "avg_abs_err_pct",
        "abs_err_std_pct",
    ]
    return pd.DataFrame(rows, columns=cols)


def figure_paths(res: StudyResult) -> dict[str, Path]:
    """The study's figures by file stem."""
    return {p.stem: p for p in res.figures}
