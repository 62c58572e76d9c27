"""Held-out sequences of the depth study: scenes no member was trained on, rendered as the
study renders its environments, evaluated by the same protocol."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from labkit.depth import align as al
from labkit.depth.ensemble import NORMALISATIONS
from labkit.depth.protocol import (
    _check_weight_sets,
    _picklable,
    _pooled_stats,
    _study_correct,
    far_wall_mask,
    render_environment,
)
from labkit.depth.study_results import weights_tag
from labkit.errors import ConfigError
from labkit.parallel import map_jobs
from labkit.sim import (
    REGIONS,
    look_at,
    random_vignette,
)


def _heldout_scene(
    ensemble, config: dict[str, Any], scene_seed: int, variants: dict[str, Any]
) -> dict[str, Any] | None:
    """One held-out scene of :func:`heldout_sequences` (a job on the process pool): its row,
    or None when its far wall is hidden in some frame. ``variants``: ``min_wall_m``,
    ``min_fg_points``, ``normalisations``, ``temporal_k``, ``weight_sets``."""
    min_wall_m, min_fg_points = variants["min_wall_m"], variants["min_fg_points"]
    normalisations, temporal_k = variants["normalisations"], variants["temporal_k"]
    weight_sets = variants["weight_sets"]
    n_sf = int(config["n_scale_frames"])
    step_m = float(config["speed_mps"]) * float(config["frame_dt_s"])
    fg_idx = REGIONS.index("foreground")
    grid = int(config["grid_step_px"])
    scene = random_vignette(scene_seed, "test")
    # the study's camera: level and square to the far wall, here from the scene's start
    # position (its height)
    c = np.asarray(scene.meta["T_world_cam_start"], dtype=np.float64)[:3, 3]
    T_start = look_at(c, c + np.array([0.0, 1.0, 0.0]))
    wall = float(scene.meta["far_wall_distance_m"])
    fit = int((wall - min_wall_m) / step_m) + 1 if wall > min_wall_m else 0
    n = max(n_sf, min(int(config["n_frames"]), fit))
    frames = render_environment(scene, {**config, "n_frames": n}, scene_seed, T_start)
    reals = [f.depth for f in frames]
    walls = [far_wall_mask(f, scene, float(config["wall_plane_tol_m"])) for f in frames]
    if min(int(((r > 0) & w).sum()) for r, w in zip(reals, walls, strict=True)) < 20:
        return None
    member_preds = [ensemble.predict_members(f.rgb) for f in frames]
    preds = [ensemble.merge(p) for p in member_preds]
    fg = [scene.region_map(f.object_id) == fg_idx for f in frames]
    row = {"scene": scene_seed, "wall_m": wall, "n_frames": n}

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
    return row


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

    if n_scenes < 1:
        raise ConfigError(f"heldout_sequences: n_scenes={n_scenes}; need at least 1")

    for n in normalisations:
        if n not in NORMALISATIONS:
            raise ConfigError(
                f"heldout_sequences: normalisation {n!r}; choose among {NORMALISATIONS}"
            )
    for k in temporal_k:
        if int(k) < 1:
            raise ConfigError(f"heldout_sequences: temporal window k={k}; must be >= 1 frame")
    weight_sets = _check_weight_sets(weight_sets, len(ensemble.members), "heldout_sequences")
    variants = dict(
        min_wall_m=min_wall_m,
        min_fg_points=min_fg_points,
        normalisations=tuple(normalisations),
        temporal_k=tuple(int(k) for k in temporal_k),
        weight_sets=tuple(tuple(w) for w in weight_sets),
    )
    rows, skipped, tried = [], [], 0
    workers = None if _picklable(ensemble) else 1  # a bare-net member: serially
    # the first n_scenes seeds whose far wall stays in view, in seed order: each batch is the
    # rows still missing, so the scenes are the serial loop's, on every core
    while len(rows) < int(n_scenes) and tried < 5 * int(n_scenes):
        batch = range(tried, min(tried + int(n_scenes) - len(rows), 5 * int(n_scenes)))
        jobs = [(ensemble, config, int(seed) + i, variants) for i in batch]
        done = map_jobs(_heldout_scene, jobs, workers, desc="held-out scenes", unit="scene")
        for i, row in zip(batch, done, strict=True):
            if row is None:
                skipped.append(int(seed) + i)  # the wall is hidden in a frame: no shift, as
            else:  # in the study, which needs the wall in view
                rows.append(row)
        tried = batch.stop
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
