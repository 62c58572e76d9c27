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
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from labkit.depth import align as al
from labkit.depth import metrics as mt
from labkit.errors import ConfigError

__all__ = [
    "StudyResult",
    "load_config",
    "camera_poses",
    "render_environment",
    "run_study",
    "run_experiment",
    "time_models",
    "tum_evaluation",
    "far_wall_mask",
    "oracle_prediction",
    "ORACLES",
    "heldout_sequences",
    "summary",
    "published_table",
    "figure_paths",
]


@dataclasses.dataclass
class StudyResult:
    """Everything the notebook shows: tables (pandas), flat metrics, figure paths."""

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


def load_config(quick: bool = False, seed: int = 0, **overrides) -> dict[str, Any]:
    """``experiments/depth_study.toml`` (``[quick]`` applied when ``quick``)."""
    from labkit.experiment import load_config as _load

    return _load("depth-study", overrides, quick=quick, seed=seed)


def camera_poses(T_start: np.ndarray, n_frames: int, dt_s: float, speed_mps: float) -> list:
    """Poses ``T_world_cam`` moving along the camera's optical axis (+z) at ``speed_mps``."""
    out = []
    for k in range(n_frames):
        T = np.array(T_start, dtype=np.float64)
        T[:3, 3] += T[:3, 2] * speed_mps * dt_s * k
        out.append(T)
    return out


def _sensor(config: dict[str, Any]):
    from labkit.camera import realsense_preset
    from labkit.sim import DepthSensorConfig, d415_rgb

    model = str(config["sensor_model"])
    w, h = int(config["width"]), int(config["height"])
    intr = realsense_preset(model, "depth", 640, 480)
    if (w, h) != (640, 480):
        intr = intr.scaled(w, h)
    return DepthSensorConfig(intrinsics=intr, model=model), d415_rgb()


def render_environment(scene, config: dict[str, Any], seed: int, T_start=None) -> list:
    """The frames of one environment: list of :class:`labkit.sim.RenderResult`, from
    ``T_start`` (default ``scene.meta["T_world_cam_start"]``)."""
    from labkit.sim import render_frame

    dcfg, ccfg = _sensor(config)
    poses = camera_poses(
        scene.meta["T_world_cam_start"] if T_start is None else T_start,
        int(config["n_frames"]),
        float(config["frame_dt_s"]),
        float(config["speed_mps"]),
    )
    rng = np.random.default_rng([int(seed), int(scene.meta.get("environment", 0)), 4])
    return [render_frame(scene, T, rng, depth_config=dcfg, color_config=ccfg) for T in poses]


def far_wall_mask(frame, scene, tol_m: float = 0.05) -> np.ndarray:
    """Pixels whose true surface lies within ``tol_m`` of the far-wall plane.

    The plane is ``scene.planes["far_wall"]``, so what is mounted flush on the wall (env 1's
    wood panelling, 2 cm proud) counts as wall: the distance "known from localisation" is
    the wall's, and the panel is where the wall is seen once the camera is close.

    Parameters
    ----------
    frame : RenderResult (``gt_depth``, ``intrinsics``, ``T_world_cam``)
    scene : Scene with ``planes["far_wall"]`` (else the ``far_wall_id`` object is used)

    Returns
    -------
    (H, W) bool
    """
    from labkit.camera import pixel_rays

    if "far_wall" not in scene.planes:
        return frame.object_id == scene.meta["far_wall_id"]
    n, off = scene.planes["far_wall"]
    xy = pixel_rays(frame.intrinsics)
    z = frame.gt_depth.astype(np.float64)
    pts = np.concatenate([xy * z[..., None], z[..., None]], axis=-1)
    T = frame.T_world_cam
    world = pts @ T[:3, :3].T + T[:3, 3]
    return (z > 0) & (np.abs(world @ np.asarray(n) + off) < tol_m)


def _ensemble(config: dict[str, Any], normalisation: str | None = None):
    from labkit.depth.ensemble import Ensemble
    from labkit.depth.models import load_builtin

    names = list(config["members"])
    weights = [float(w) for w in config["weights"]]
    if len(names) != len(weights):
        raise ConfigError(
            f"depth_study: {len(names)} members but {len(weights)} weights; give one weight each"
        )
    model_dir = config.get("model_dir") or None
    members = [load_builtin(n, model_dir, threads=int(config["threads"])) for n in names]
    return Ensemble(
        members,
        weights,
        normalisation or str(config["normalisation"]),
        float(config["common_max_m"]),
    )


def time_models(ensemble, rgb: np.ndarray, runs: int = 20) -> Any:
    """Per-member and total inference time on ``rgb`` (ms, mean +- std over ``runs``).

    Returns a pandas DataFrame (``model``, ``mean_ms``, ``std_ms``, ``device``); one warm-up
    call per member is not counted.
    """
    import pandas as pd

    import labkit.depth.models as _models  # noqa: F401 - torch is imported by the members

    totals = np.zeros(runs)
    rows = []
    per = {m.name: np.zeros(runs) for m in ensemble.members}
    for m in ensemble.members:
        m.predict(rgb)
    for i in range(runs):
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

    from labkit import datasets

    rows = []
    if not datasets.available("tum_rgbd"):
        return pd.DataFrame(rows)
    for item in frames:
        seq, _, idx = item.partition(":")
        f = datasets.tum_frame(seq, int(idx or 1))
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
    from labkit.camera import backproject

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
    from labkit.depth.ensemble import combine

    if kind not in ORACLES:
        raise ConfigError(f"oracle kind {kind!r}; choose one of {ORACLES}")
    g = np.asarray(gt_depth, dtype=np.float32)
    valid = g > 0
    far = float(g[valid].max()) if valid.any() else 10.0
    g = np.where(valid, g, far).astype(np.float32)
    if kind == "depth":
        return combine([g], ["relative_depth"], [1.0], normalisation, common_max_m, 0)
    return combine([1.0 / g], ["relative_disparity"], [1.0], normalisation, common_max_m, 0)


def weights_tag(weights: Sequence[float]) -> str:
    """Key of a member weighting in columns and metrics: ``[5, 1, 1]`` -> ``"5_1_1"``."""
    return "_".join(f"{float(w):g}" for w in weights).replace(".", "p")


def _weights_label(tag: str) -> str:
    """The reading of a :func:`weights_tag`: ``"5_1_1"`` -> ``"5:1:1"``."""
    return tag.replace("_", ":").replace("p", ".")


def _check_weight_sets(weight_sets, n_members: int, where: str) -> list[list[float]]:
    out = []
    for ws in weight_sets:
        w = [float(x) for x in ws]
        if len(w) != n_members or min(w) < 0 or sum(w) <= 0:
            raise ConfigError(
                f"{where}: weight set {list(ws)}; give {n_members} non-negative weights (one per "
                "member, not all zero)"
            )
        out.append(w)
    return out


def _study_correct(preds, reals, walls, n_sf: int, scale_estimator: str = "polyfit"):
    """The study's correction of a sequence: its alignments and the corrected maps."""
    als = al.align_study(preds, reals, walls, n_sf, scale_estimator=scale_estimator)
    return als, [a.apply(p) for a, p in zip(als, preds, strict=True)]


def _pooled_stats(refs, corrected, step_px: int, masks=None) -> dict[str, Any]:
    """:func:`labkit.depth.metrics.error_stats` of the grid errors of all frames pooled
    (``masks``: one per frame, or None)."""
    masks = [None] * len(refs) if masks is None else masks
    e = [
        mt.grid_errors(r, c, step_px, mask=m)["err_pct"]
        for r, c, m in zip(refs, corrected, masks, strict=True)
    ]
    return mt.error_stats(np.concatenate(e))


def _region_row(env: int, region: str, s: dict[str, Any]) -> dict[str, Any]:
    return {
        "env": env,
        "region": region,
        "avg_abs_err_pct": s["abs_mean_pct"],
        "abs_err_std_pct": s["abs_std_pct"],
        "mean_err_pct": s["mean_pct"],
        "n_points": s["n"],
    }


def _comparison_row(kind: str, name: str, per_env, foreground=None) -> dict[str, Any]:
    """One row of the comparison table: the error per environment, its mean, and the mean of
    the foreground-object errors (NaN where not measured)."""
    return {
        "kind": kind,
        "name": name,
        **{f"env{i + 1}": x for i, x in enumerate(per_env)},
        "mean": float(np.mean(per_env)),
        "foreground_mean": float(np.mean(foreground)) if foreground else float("nan"),
    }


def heldout_sequences(
    ensemble,
    config: dict[str, Any],
    n_scenes: int = 20,
    seed: int = 7000,
    min_wall_m: float = 0.6,
    min_fg_points: int = 10,
    normalisations: Sequence[str] = (),
    temporal_k: Sequence[int] = (),
    weight_sets: Sequence[Sequence[float]] = (),
) -> Any:
    """The study's protocol on held-out random scenes: is the five-environment result typical?

    Each of ``n_scenes`` :func:`labkit.sim.random_vignette` scenes (split ``"test"``, seeds
    ``seed + i``; disjoint from the training scenes and from the study environments) is
    filmed as a study environment is: level and square to the far wall from the scene's start
    position, moving forward at ``speed_mps``,
    ``n_frames`` frames ``frame_dt_s`` apart (fewer where the far wall would come nearer than
    ``min_wall_m``, but at least ``n_scale_frames``), with the config's sensor and size. The
    ensemble's merged prediction gets the study's correction; errors are pooled on the
    ``grid_step_px`` grid against the noisy reference, over all pixels and over foreground
    objects. Scenes where the far wall is hidden in some frame (no shift possible) are
    skipped and the next seed taken (``df.attrs["skipped_scenes"]``). Used to pick members
    without looking at the study environments, and to check the study's comparison of
    ``normalisations`` (each merged from the same member outputs, with the study's
    correction), of the member weightings ``weight_sets`` (the same, merged with other
    weights) and of the averaging windows ``temporal_k`` (the causal running mean of the
    merged maps, :func:`labkit.depth.align.temporal_average`, before the correction) on
    scenes that are not the five.

    Returns
    -------
    pandas.DataFrame, one row per scene: ``scene``, ``wall_m``, ``n_frames``,
    ``avg_abs_err_pct``, ``foreground_abs_err_pct`` (NaN with under ``min_fg_points``
    foreground grid points), the same with the reduced-major-axis scale
    (``avg_abs_err_rma_pct``, ``foreground_abs_err_rma_pct``), per normalisation ``n``
    ``norm_n_abs_err_pct`` and ``norm_n_foreground_abs_err_pct``, per weighting ``w``
    ``weights_w_*`` (``w`` from :func:`weights_tag`), per window ``k``
    ``temporal_kk_abs_err_pct`` and ``temporal_kk_foreground_abs_err_pct``, the same with the
    reduced-major-axis scale (``rma_temporal_kk_*``: both departures from the study's
    correction at once), the motion-compensated mean of the corrected maps
    (``mc_temporal_kk_*``, :func:`labkit.depth.align.motion_compensated_average` with the
    known camera poses), and ``fg_fraction``;
    ``df.attrs`` holds the means ``avg_abs_err_pct_mean`` and ``foreground_abs_err_pct_mean``
    (over scenes with foreground), the medians ``*_median``, the same for ``*_rma_*`` and
    ``norm_n_*``, ``weights_w_*``, ``temporal_kk_*``, ``rma_temporal_kk_*`` and
    ``mc_temporal_kk_*``, the fraction of scenes in which normalisation ``n``, weighting ``w``
    or window ``k`` beats the ensemble's own single-frame result with the study's polyfit
    scale (``norm_n_better_frac``, ``norm_n_foreground_better_frac``, ``weights_w_*``,
    ``temporal_kk_*``, ``rma_temporal_kk_*``,
    ``mc_temporal_kk_*``; paired, per scene), the number of scenes with foreground
    (``foreground_scenes``) and ``skipped_scenes``.
    """
    import pandas as pd

    from labkit.sim import REGIONS, look_at, random_vignette

    if n_scenes < 1:
        raise ConfigError(f"heldout_sequences: n_scenes={n_scenes}; need at least 1")
    from labkit.depth.ensemble import NORMALISATIONS

    for n in normalisations:
        if n not in NORMALISATIONS:
            raise ConfigError(
                f"heldout_sequences: normalisation {n!r}; choose among {NORMALISATIONS}"
            )
    for k in temporal_k:
        if int(k) < 1:
            raise ConfigError(f"heldout_sequences: temporal window k={k}; must be >= 1 frame")
    weight_sets = _check_weight_sets(weight_sets, len(ensemble.members), "heldout_sequences")
    n_sf = int(config["n_scale_frames"])
    step_m = float(config["speed_mps"]) * float(config["frame_dt_s"])
    fg_idx = REGIONS.index("foreground")
    grid = int(config["grid_step_px"])
    rows, skipped = [], []
    for i in range(5 * int(n_scenes)):
        if len(rows) == int(n_scenes):
            break
        scene = random_vignette(int(seed) + i, "test")
        # the study's camera: level and square to the far wall, here from the scene's start
        # position (its height)
        c = np.asarray(scene.meta["T_world_cam_start"], dtype=np.float64)[:3, 3]
        T_start = look_at(c, c + np.array([0.0, 1.0, 0.0]))
        wall = float(scene.meta["far_wall_distance_m"])
        fit = int((wall - min_wall_m) / step_m) + 1 if wall > min_wall_m else 0
        n = max(n_sf, min(int(config["n_frames"]), fit))
        frames = render_environment(scene, {**config, "n_frames": n}, int(seed) + i, T_start)
        reals = [f.depth for f in frames]
        walls = [far_wall_mask(f, scene, float(config["wall_plane_tol_m"])) for f in frames]
        if min(int(((r > 0) & w).sum()) for r, w in zip(reals, walls, strict=True)) < 20:
            skipped.append(int(seed) + i)  # the wall is hidden in a frame: no shift, as in
            continue  # the study, which needs the wall in view
        member_preds = [ensemble.predict_members(f.rgb) for f in frames]
        preds = [ensemble.merge(p) for p in member_preds]
        fg = [scene.region_map(f.object_id) == fg_idx for f in frames]
        row = {"scene": int(seed) + i, "wall_m": wall, "n_frames": n}

        def score(corr, key_all, key_fg, row=row, reals=reals, fg=fg):
            s_all = _pooled_stats(reals, corr, grid)
            s_fg = _pooled_stats(reals, corr, grid, fg)
            row[key_all] = s_all["abs_mean_pct"]
            row[key_fg] = s_fg["abs_mean_pct"] if s_fg["n"] >= min_fg_points else float("nan")

        def errors(preds, est, key_all, key_fg, reals=reals, walls=walls):
            score(_study_correct(preds, reals, walls, n_sf, scale_estimator=est)[1], key_all,
                  key_fg)

        corrected = _study_correct(preds, reals, walls, n_sf)[1]
        score(corrected, "avg_abs_err_pct", "foreground_abs_err_pct")
        errors(preds, "rma", "avg_abs_err_rma_pct", "foreground_abs_err_rma_pct")
        for norm in normalisations:
            merged = [ensemble.merge(p, norm) for p in member_preds]
            errors(merged, "polyfit", f"norm_{norm}_abs_err_pct",
                   f"norm_{norm}_foreground_abs_err_pct")
        for w in weight_sets:
            merged = [ensemble.merge(p, weights=w) for p in member_preds]
            tag = weights_tag(w)
            errors(merged, "polyfit", f"weights_{tag}_abs_err_pct",
                   f"weights_{tag}_foreground_abs_err_pct")
        poses = [f.T_world_cam for f in frames]
        for k in temporal_k:
            avg = al.temporal_average(preds, int(k))
            for est, tag in (("polyfit", ""), ("rma", "rma_")):
                errors(avg, est, f"{tag}temporal_k{int(k)}_abs_err_pct",
                       f"{tag}temporal_k{int(k)}_foreground_abs_err_pct")
            mc = al.motion_compensated_average(corrected, poses, frames[0].intrinsics, int(k))
            score(mc, f"mc_temporal_k{int(k)}_abs_err_pct",
                  f"mc_temporal_k{int(k)}_foreground_abs_err_pct")
        row["fg_fraction"] = float(np.mean([m.mean() for m in fg]))
        rows.append(row)
    df = pd.DataFrame(rows)
    df.attrs["skipped_scenes"] = skipped
    columns = [(f"avg_abs_err{t}_pct", f"foreground_abs_err{t}_pct") for t in ("", "_rma")]
    variants = [f"norm_{n}" for n in normalisations] + [
        f"weights_{weights_tag(w)}" for w in weight_sets
    ] + [f"{tag}temporal_k{int(k)}" for tag in ("", "rma_", "mc_") for k in temporal_k]
    columns += [(f"{v}_abs_err_pct", f"{v}_foreground_abs_err_pct") for v in variants]
    for key_all, key_fg in columns:
        allv = df[key_all]
        fgv = df[key_fg].dropna()
        df.attrs[f"{key_all}_mean"] = float(allv.mean())
        df.attrs[f"{key_fg}_mean"] = float(fgv.mean()) if len(fgv) else float("nan")
        # the per-scene errors are heavy-tailed (a scene whose scale fails scores 100-300 %)
        df.attrs[f"{key_all}_median"] = float(allv.median())
        df.attrs[f"{key_fg}_median"] = float(fgv.median()) if len(fgv) else float("nan")
    df.attrs["foreground_scenes"] = int(df["foreground_abs_err_pct"].notna().sum())
    for v in variants:
        # paired per scene against the ensemble's own single-frame result (ties: not better)
        better = df[f"{v}_abs_err_pct"] < df["avg_abs_err_pct"]
        df.attrs[f"{v}_better_frac"] = float(better.mean())
        both = df[[f"{v}_foreground_abs_err_pct", "foreground_abs_err_pct"]].dropna()
        df.attrs[f"{v}_foreground_better_frac"] = (
            float((both.iloc[:, 0] < both.iloc[:, 1]).mean()) if len(both) else float("nan")
        )
    return df


def run_study(config: dict[str, Any], out_dir: Path | str) -> StudyResult:
    """Run the whole study; see the module docstring for what is written."""
    import pandas as pd
    import torch

    from labkit.depth import plots as dp
    from labkit.sim import REGIONS, depth_environments

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(int(config["threads"]))
    seed = int(config.get("seed", 0))
    ens = _ensemble(config)
    step = int(config["grid_step_px"])
    n_sf = int(config["n_scale_frames"])
    envs = depth_environments(
        int(config["scene_seed"]) + seed,
        float(config["wall_distance_m"]),
        float(config["camera_height_m"]),
    )
    fig_frame = min(int(config["figure_frame"]), int(config["n_frames"]) - 1)
    metrics: dict[str, Any] = {}
    table_rows, region_rows = [], []
    figures: list[Path] = []
    panel_rows, scatter_samples, fit_frames = [], [], []
    norm_errs = {n: [] for n in config["normalisations"]}
    weight_sets = _check_weight_sets(
        config.get("weight_sets", []), len(ens.members), "depth_study weight_sets"
    )
    weight_errs = {weights_tag(w): [] for w in weight_sets}
    weight_fg = {t: [] for t in weight_errs}
    method_errs = {m: [] for m in config["align_methods"]}
    temporal_errs = {int(k): [] for k in config["temporal_k"]}
    # the same comparisons on the foreground objects (environments that have them in view)
    norm_fg = {n: [] for n in norm_errs}
    method_fg = {m: [] for m in method_errs}
    temporal_fg = {k: [] for k in temporal_errs}
    # the same windows with the reduced-major-axis scale ("rma_": both departures at once), and
    # the corrected maps averaged with motion compensation ("mc_": the known camera motion);
    # per variant (errors, foreground errors) by window
    window_errs = {v: ({k: [] for k in temporal_errs}, {k: [] for k in temporal_errs})
                   for v in ("rma_", "mc_")}
    fg_errs, gt_errs = [], []
    # the method's floor: the study's correction applied to a perfect relative prediction
    oracle_errs = {k: {"all": [], "foreground": []} for k in ORACLES}
    t_render = t_pred = 0.0
    for scene in envs:
        env = int(scene.meta["environment"])
        t0 = time.perf_counter()
        frames = render_environment(scene, config, seed)
        t_render += time.perf_counter() - t0
        t0 = time.perf_counter()
        member_preds = [ens.predict_members(f.rgb) for f in frames]
        t_pred += time.perf_counter() - t0
        reals = [f.depth for f in frames]
        tol = float(config["wall_plane_tol_m"])
        walls = [far_wall_mask(f, scene, tol) for f in frames]
        region_idx = [scene.region_map(f.object_id) for f in frames]

        def study_correction(preds, reals=reals, walls=walls):
            return _study_correct(preds, reals, walls, n_sf)

        def pooled(corr, masks=None, refs=reals, grid=step):
            return _pooled_stats(refs, corr, grid, masks)

        merged = {n: [ens.merge(p, n) for p in member_preds] for n in config["normalisations"]}
        main = merged.get(str(config["normalisation"])) or [ens.merge(p) for p in member_preds]
        als, corrected = study_correction(main)
        st = pooled(corrected)
        shifts = np.array([a.shift for a in als])
        # the same corrected maps against the exact ground truth
        st_gt = pooled(corrected, refs=[f.gt_depth for f in frames])
        gt_errs.append(st_gt["abs_mean_pct"])
        dense = [mt.depth_metrics(c, r) for c, r in zip(corrected, reals, strict=True)]
        table_rows.append(
            {
                "env": env,
                "scale": als[0].scale,
                "scale_cm_per_unit": 100.0 * als[0].scale,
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
        )
        metrics[f"avg_abs_err_pct_env{env}"] = st["abs_mean_pct"]
        metrics[f"abs_err_std_pct_env{env}"] = st["abs_std_pct"]
        metrics[f"min_err_pct_env{env}"] = st["min_pct"]
        metrics[f"max_err_pct_env{env}"] = st["max_pct"]
        metrics[f"scale_env{env}"] = als[0].scale
        metrics[f"shift_cm_env{env}"] = 100.0 * shifts.mean()
        metrics[f"avg_abs_err_vs_gt_pct_env{env}"] = st_gt["abs_mean_pct"]
        # regions (wall, floor, foreground) on the same grid
        for reg in ("wall", "floor", "foreground"):
            ridx = REGIONS.index(reg)
            s = pooled(corrected, [ri == ridx for ri in region_idx])
            region_rows.append(_region_row(env, reg, s))
            metrics[f"{reg}_abs_err_pct_env{env}"] = s["abs_mean_pct"] if s["n"] else -1.0
            if reg == "foreground" and s["n"]:
                fg_errs.append(s["abs_mean_pct"])
        trap = scene.meta.get("trap_object")
        if trap:
            tid = scene.object(trap).object_id
            s = pooled(corrected, [f.object_id == tid for f in frames], grid=max(step // 5, 2))
            metrics[f"trap_{trap}_abs_err_pct_env{env}"] = s["abs_mean_pct"] if s["n"] else -1.0
            region_rows.append(_region_row(env, f"trap: {trap}", s))
        fg_idx = REGIONS.index("foreground")
        fg_masks = [ri == fg_idx for ri in region_idx]

        def add(errs, fgs, key, corr, fg_masks=fg_masks):
            errs[key].append(pooled(corr)["abs_mean_pct"])
            s = pooled(corr, fg_masks)
            if s["n"]:
                fgs[key].append(s["abs_mean_pct"])

        # normalisations, each with the study's correction
        for n, preds in merged.items():
            add(norm_errs, norm_fg, n, study_correction(preds)[1])
        # member weightings, each with the study's correction
        for w in weight_sets:
            preds = [ens.merge(p, weights=w) for p in member_preds]
            add(weight_errs, weight_fg, weights_tag(w), study_correction(preds)[1])
        # oracles: exact depth as a perfect relative-depth or relative-disparity member
        for kind, od in oracle_errs.items():
            preds = [
                oracle_prediction(f.gt_depth, kind, ens.normalisation, ens.common_max_m)
                for f in frames
            ]
            og = study_correction(preds)[1]
            od["all"].append(pooled(og)["abs_mean_pct"])
            s = pooled(og, fg_masks)
            if s["n"]:
                od["foreground"].append(s["abs_mean_pct"])
        # alignment methods on the main merged prediction
        disp = [ens.merge_disparity(p) for p in member_preds]
        cap = float(config["max_depth_m"])
        for meth in config["align_methods"]:
            if meth == "study":
                corr = corrected
            elif meth == "study_rma":
                corr = _study_correct(main, reals, walls, n_sf, scale_estimator="rma")[1]
            elif meth == "lsq_depth":
                corr = [al.align_lsq_depth(p, r).apply(p) for p, r in zip(main, reals, strict=True)]
            elif meth == "lsq_disparity":
                corr = [
                    al.align_lsq_disparity(p, r, max_depth_m=cap).apply(p)
                    for p, r in zip(disp, reals, strict=True)
                ]
            elif meth == "median":
                corr = [al.align_median(p, r).apply(p) for p, r in zip(main, reals, strict=True)]
            else:
                raise ConfigError(
                    f"align_methods: unknown {meth!r}; choose from {al.ALIGN_METHODS}"
                )
            add(method_errs, method_fg, meth, corr)
        # temporal averaging of the merged prediction, then the study's correction
        poses = [f.T_world_cam for f in frames]
        for k in temporal_errs:
            avg = al.temporal_average(main, k)
            add(temporal_errs, temporal_fg, k, study_correction(avg)[1])
            variants = {
                "rma_": _study_correct(avg, reals, walls, n_sf, scale_estimator="rma")[1],
                "mc_": al.motion_compensated_average(corrected, poses, frames[0].intrinsics, k),
            }
            for v, corr in variants.items():
                add(*window_errs[v], k, corr)

        # ---- figures of this environment
        f0 = frames[fig_frame]
        panel_rows.append(
            {
                "title": f"env {env}",
                "rgb": f0.rgb,
                "reference": f0.depth,
                "merged": main[fig_frame],
                "corrected": corrected[fig_frame],
            }
        )
        scatter_samples.append({"title": f"env {env}", "merged": main[fig_frame], "real": f0.depth})
        if env == 1:
            fit_frames = [
                {"title": f"env 1 frame {i}", "merged": main[i], "real": reals[i]}
                for i in range(min(len(frames), 6))
            ]
        p = out_dir / f"error_grid_env{env}.png"
        grid0 = mt.grid_errors(f0.depth, corrected[fig_frame], step)
        dp.error_grid(f0.rgb, grid0, p, title=f"env {env}, frame {fig_frame}:")
        figures.append(p)
        if env in [int(e) for e in config["point_cloud_envs"]]:
            p = out_dir / f"point_clouds_env{env}.png"
            dp.overlay_point_clouds(
                _cloud(f0.depth, f0.intrinsics),
                _cloud(corrected[fig_frame], f0.intrinsics),
                p,
                title=f"env {env}: reference (blue) vs corrected (red)",
            )
            figures.append(p)
        import matplotlib.pyplot as plt

        plt.close("all")

    # ---- tables
    table = pd.DataFrame(table_rows)
    metrics["avg_abs_err_pct_mean"] = float(table["avg_abs_err_pct"].mean())
    metrics["avg_abs_err_vs_gt_pct_mean"] = float(np.mean(gt_errs))
    metrics["foreground_abs_err_pct_mean"] = float(np.mean(fg_errs)) if fg_errs else -1.0
    regions = pd.DataFrame(region_rows)
    for reg in ("wall", "floor"):
        sub = regions[(regions.region == reg) & (regions.n_points > 0)]
        metrics[f"{reg}_abs_err_pct_mean"] = float(sub.avg_abs_err_pct.mean()) if len(sub) else -1.0
    def fg_mean(v):
        return float(np.mean(v)) if v else -1.0

    a_rows = []
    for meth, v in method_errs.items():
        metrics[f"align_{meth}_abs_err_pct_mean"] = float(np.mean(v))
        metrics[f"align_{meth}_foreground_abs_err_pct_mean"] = fg_mean(method_fg[meth])
        a_rows.append(_comparison_row("alignment", meth, v, method_fg[meth]))
    for n, v in norm_errs.items():
        metrics[f"norm_{n}_abs_err_pct_mean"] = float(np.mean(v))
        metrics[f"norm_{n}_foreground_abs_err_pct_mean"] = fg_mean(norm_fg[n])
        a_rows.append(_comparison_row("normalisation (study correction)", n, v, norm_fg[n]))
    for t, v in weight_errs.items():
        metrics[f"weights_{t}_abs_err_pct_mean"] = float(np.mean(v))
        metrics[f"weights_{t}_foreground_abs_err_pct_mean"] = fg_mean(weight_fg[t])
        a_rows.append(
            _comparison_row("member weights (study correction)", _weights_label(t), v,
                            weight_fg[t])
        )
    for kind, od in oracle_errs.items():
        metrics[f"oracle_{kind}_abs_err_pct_mean"] = float(np.mean(od["all"]))
        metrics[f"oracle_{kind}_foreground_abs_err_pct_mean"] = (
            float(np.mean(od["foreground"])) if od["foreground"] else -1.0
        )
        a_rows.append(
            _comparison_row(
                "oracle: exact relative prediction, study correction", f"oracle_{kind}",
                od["all"], od["foreground"],
            )
        )
    alignment = pd.DataFrame(a_rows)
    best = min(method_errs, key=lambda m: np.mean(method_errs[m]))
    metrics["align_best_method"] = best
    metrics["norm_best"] = min(norm_errs, key=lambda n: np.mean(norm_errs[n]))
    t_rows = []
    base = float(np.mean(temporal_errs[min(temporal_errs)]))
    for k, v in temporal_errs.items():
        metrics[f"temporal_k{k}_abs_err_pct_mean"] = float(np.mean(v))
        metrics[f"temporal_k{k}_foreground_abs_err_pct_mean"] = fg_mean(temporal_fg[k])
        t_row = {
            "k_frames": k,
            **{f"env{i + 1}": x for i, x in enumerate(v)},
            "mean": float(np.mean(v)),
            "gain_pct_points": base - float(np.mean(v)),
            "foreground_mean": fg_mean(temporal_fg[k]),
        }
        for tag, (errs, fgs) in window_errs.items():
            t_row[f"{tag}mean"] = float(np.mean(errs[k]))
            t_row[f"{tag}foreground_mean"] = fg_mean(fgs[k])
            key = f"{tag}temporal_k{k}_"
            metrics[f"{key}abs_err_pct_mean"] = t_row[f"{tag}mean"]
            metrics[f"{key}foreground_abs_err_pct_mean"] = t_row[f"{tag}foreground_mean"]
        t_rows.append(t_row)
    temporal = pd.DataFrame(t_rows)
    best_k = min(temporal_errs, key=lambda k: np.mean(temporal_errs[k]))
    metrics["temporal_best_k"] = int(best_k)
    metrics["temporal_gain_pct_points"] = base - float(np.mean(temporal_errs[best_k]))

    # ---- timing at 640x480 on this CPU
    import cv2

    rgb640 = cv2.resize(panel_rows[0]["rgb"], (640, 480), interpolation=cv2.INTER_LINEAR)
    timing = time_models(ens, rgb640, int(config["timing_runs"]))
    for _, r in timing.iterrows():
        key = "ensemble" if r["model"].startswith("ensemble") else r["model"]
        metrics[f"time_infer_{key}_ms"] = float(r["mean_ms"])
        metrics[f"time_infer_{key}_std_ms"] = float(r["std_ms"])
    metrics["time_infer_budget_ratio"] = metrics["time_infer_ensemble_ms"] / 100.0
    metrics["gpu_available"] = bool(torch.cuda.is_available())
    metrics["timing_device"] = (
        f"cpu ({int(config['threads'])} threads); no GPU on this machine"
        if not torch.cuda.is_available()
        else "cpu; GPU present but not timed"
    )

    # ---- the same protocol on held-out random scenes (is the five-environment result typical?)
    heldout = None
    if int(config.get("heldout_scenes", 0)) > 0:
        heldout = heldout_sequences(
            ens,
            config,
            int(config["heldout_scenes"]),
            int(config["heldout_seed"]),
            normalisations=list(config["normalisations"]),
            weight_sets=weight_sets,
            temporal_k=[int(k) for k in config["temporal_k"] if int(k) > 1],
        )
        for k, v in heldout.attrs.items():
            if k != "skipped_scenes":
                metrics[f"heldout_{k}"] = v
        metrics["heldout_n_scenes"] = len(heldout)
        heldout.to_csv(out_dir / "heldout_scenes.csv", index=False)

    # ---- real TUM frames
    tum = tum_evaluation(ens, list(config["tum_frames"]))
    if len(tum):
        metrics["tum_abs_rel"] = float(tum["abs_rel_lsq_disparity"].mean())
        metrics["tum_delta1"] = float(tum["delta1_lsq_disparity"].mean())
        metrics["tum_abs_rel_lsq_depth"] = float(tum["abs_rel_lsq_depth"].mean())
        metrics["tum_delta1_lsq_depth"] = float(tum["delta1_lsq_depth"].mean())
        metrics["tum_align_method"] = "lsq_disparity"
        metrics["tum_n_frames"] = len(tum)
        tum.to_csv(out_dir / "tum.csv", index=False)

    # ---- files
    table.to_csv(out_dir / "table_3_1.csv", index=False)
    alignment.to_csv(out_dir / "alignment.csv", index=False)
    temporal.to_csv(out_dir / "temporal.csv", index=False)
    regions.to_csv(out_dir / "regions.csv", index=False)
    timing.to_csv(out_dir / "timing.csv", index=False)
    for name, fig_fn, arg in (
        ("rgb_reference_prediction.png", dp.panels, panel_rows),
        ("scatter_fit.png", dp.scatter_fit, scatter_samples),
        ("depth_curve.png", dp.depth_curve, scatter_samples),
        ("fit_lines_env1.png", dp.fit_lines, fit_frames),
        ("timing.png", dp.timing_bars, timing),
    ):
        fig_fn(arg, out_dir / name)
        figures.append(out_dir / name)
    import matplotlib.pyplot as plt

    plt.close("all")
    metrics.update(
        n_envs=len(envs),
        n_frames=int(config["n_frames"]),
        width=int(config["width"]),
        height=int(config["height"]),
        normalisation=str(config["normalisation"]),
        weights=":".join(f"{w:g}" for w in config["weights"]),
        time_render_s=t_render,
        time_predict_s=t_pred,
    )
    return StudyResult(
        table, alignment, temporal, regions, timing, tum, metrics, figures, out_dir, heldout
    )


def run_experiment(config: dict[str, Any], out_dir: Path) -> dict[str, Any]:
    """Registry entry point (``depth-study``): run the study, return the flat metrics."""
    return run_study(config, out_dir).metrics


def _heldout_comparison(m, prefix: str, title: str, label, key=None, exclude=None) -> str:
    """One summary sentence on the held-out variants ``heldout_<prefix><v>_*`` of ``m``
    (medians and paired wins against the single-frame result); "" when there are none."""
    head, tail = f"heldout_{prefix}", "_better_frac"
    variants = [
        k.removeprefix(head).removesuffix(tail)
        for k in m
        if k.startswith(head) and k.endswith(tail) and "_foreground_" not in k
    ]
    variants = [v for v in variants if v != exclude]
    if key is not None:
        variants.sort(key=key)
    if not variants:
        return ""
    n_sc, n_fg = int(m["heldout_n_scenes"]), int(m["heldout_foreground_scenes"])
    return f" {title}: " + ", ".join(
        f"{label(v)} {m[f'{head}{v}_abs_err_pct_median']:.1f} % "
        f"({round(n_sc * m[f'{head}{v}_better_frac'])} of {n_sc}), foreground "
        f"{m[f'{head}{v}_foreground_abs_err_pct_median']:.1f} % "
        f"({round(n_fg * m[f'{head}{v}_foreground_better_frac'])} of {n_fg})"
        for v in variants
    ) + "."


def summary(res: StudyResult) -> str:
    """A paragraph stating the measured numbers (for the notebook)."""
    m = res.metrics
    envs = ", ".join(f"env {i} {m[f'avg_abs_err_pct_env{i}']:.1f} %" for i in range(1, 6))
    meths = {
        k.removeprefix("align_").removesuffix("_abs_err_pct_mean"): v
        for k, v in m.items()
        if k.startswith("align_") and k.endswith("_abs_err_pct_mean") and "_foreground_" not in k
    }
    order = sorted(meths, key=meths.get)
    ks = sorted(
        int(k.removeprefix("temporal_k").removesuffix("_abs_err_pct_mean"))
        for k in m
        if k.startswith("temporal_k") and k.endswith("_abs_err_pct_mean")
        and "_foreground_" not in k
    )

    def fg(key):
        v = m.get(key, -1.0)
        return f" (foreground {v:.1f} %)" if v >= 0 else ""

    def windows(tag, title):
        keys = [f"{tag}temporal_k{k}_" for k in ks]
        if not all(f"{p}abs_err_pct_mean" in m for p in keys):
            return ""
        return f"; {title}: " + ", ".join(
            f"k={k}: {m[f'{p}abs_err_pct_mean']:.2f} %{fg(f'{p}foreground_abs_err_pct_mean')}"
            for k, p in zip(ks, keys, strict=True)
        )

    temporal = ", ".join(f"k={k}: {m[f'temporal_k{k}_abs_err_pct_mean']:.2f} %" for k in ks)
    text = (
        f"Study correction (merged-depth, {m['weights']}): mean absolute error {envs}; "
        f"mean {m['avg_abs_err_pct_mean']:.1f} % against the simulated D415 "
        f"({m['avg_abs_err_vs_gt_pct_mean']:.1f} % against exact ground truth); foreground "
        f"{m['foreground_abs_err_pct_mean']:.1f} %, wall {m['wall_abs_err_pct_mean']:.1f} %, floor "
        f"{m['floor_abs_err_pct_mean']:.1f} %. Alignment methods, best first: "
        + ", ".join(f"{k} {meths[k]:.2f} %{fg(f'align_{k}_foreground_abs_err_pct_mean')}"
                    for k in order)
        + f". Temporal averaging before the correction: {temporal} (best k={m['temporal_best_k']},"
        f" gain {m['temporal_gain_pct_points']:.2f} percentage points)"
        + windows("rma_", "the same with the reduced-major-axis scale")
        + windows("mc_", "the corrected maps averaged with motion compensation")
        + f". Ensemble inference "
        f"{m['time_infer_ensemble_ms']:.1f} ms per 640x480 frame on the CPU "
        f"({m['time_infer_budget_ratio']:.2f} x the 100 ms budget; {m['timing_device']})."
    )
    wsets = [
        k.removeprefix("weights_").removesuffix("_abs_err_pct_mean")
        for k in m
        if k.startswith("weights_") and k.endswith("_abs_err_pct_mean") and "_foreground_" not in k
    ]
    if wsets:
        text += " Member weights, each with the study's correction: " + ", ".join(
            f"{_weights_label(t)} {m[f'weights_{t}_abs_err_pct_mean']:.2f} %"
            f"{fg(f'weights_{t}_foreground_abs_err_pct_mean')}"
            for t in wsets
        ) + "."
    own_w = weights_tag(str(m["weights"]).split(":"))
    if "heldout_n_scenes" in m:
        text += (
            f" The same protocol on {m['heldout_n_scenes']} held-out random scenes: median "
            f"{m['heldout_avg_abs_err_pct_median']:.1f} % (mean "
            f"{m['heldout_avg_abs_err_pct_mean']:.1f} %), foreground median "
            f"{m['heldout_foreground_abs_err_pct_median']:.1f} % (mean "
            f"{m['heldout_foreground_abs_err_pct_mean']:.1f} %)."
        )
        own = str(m.get("normalisation", "merged_depth"))
        text += _heldout_comparison(
            m, "norm_", f"Normalisations there (median; scenes better than {own})", str,
            exclude=own,
        )
        text += _heldout_comparison(
            m, "weights_", f"Member weights there (median; scenes better than {m['weights']})",
            _weights_label, exclude=own_w,
        )
        text += _heldout_comparison(
            m, "temporal_k", "Temporal averaging there (median; scenes better than one frame)",
            lambda k: f"k={k}:", key=int,
        )
        text += _heldout_comparison(
            m, "rma_temporal_k",
            "Reduced-major-axis scale and temporal averaging there (median; scenes better than "
            "one frame with the study's polyfit scale)",
            lambda k: f"k={k}:", key=int,
        )
        text += _heldout_comparison(
            m, "mc_temporal_k",
            "Motion-compensated averaging of the corrected maps there (median; scenes better "
            "than one frame)",
            lambda k: f"k={k}:", key=int,
        )
    if "tum_abs_rel" in m:
        text += (
            f" Real TUM frames ({m['tum_n_frames']}), least squares in disparity: abs_rel "
            f"{m['tum_abs_rel']:.3f}, delta1 {m['tum_delta1']:.3f}."
        )
    return text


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
