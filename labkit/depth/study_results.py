"""The depth study's results as data: one long-form table and everything derived from it.

:func:`labkit.depth.study.evaluate` measures; this module only reads its table. A row per
measured number (:data:`labkit.results.COLUMNS`)::

    scene | variant_kind | variant | region | metric | value

``scene``
    ``env1`` ... ``env5`` (the study environments), ``mean`` (the mean over the
    environments that have the row), ``heldout:<seed>`` (one held-out random scene),
    ``heldout:mean`` / ``heldout:median`` (over the held-out scenes), ``heldout`` (paired
    fractions and counts over them), ``tum:<frame>`` / ``tum:mean`` / ``tum`` (real TUM
    frames), ``""`` (timing, not tied to a scene)
``variant_kind`` / ``variant``
    ``study`` / ``study`` (the study's correction: Table 3.1 and the regions),
    ``alignment`` / a method of ``align_methods``, ``normalisation`` / a normalisation,
    ``weights`` / a :func:`weights_tag`, ``oracle`` / ``depth`` or ``disparity``,
    ``temporal`` / ``temporal_rma`` / ``temporal_mc`` with the window ``k`` (the study's
    averaging of the merged maps, the same with the reduced-major-axis scale, the corrected
    maps averaged with motion compensation; ``best``: the best window), ``timing`` / a
    member, ``ensemble``, ``render`` or ``predict``
``region``
    ``all`` (every grid point), ``foreground``, ``wall``, ``floor``, ``trap: <object>``;
    ``""`` where it does not apply
``metric``
    ``avg_abs_err_pct`` (mean absolute error, %, against the simulated D415), the other
    columns of Table 3.1 (``scale``, ``shift_cm``, ``min_err_pct``, ``n_points``, ...),
    ``gain_pct_points``, ``k_frames``, ``better_frac`` (fraction of held-out scenes in
    which the variant beats the study's single-frame result), ``mean_ms`` / ``std_ms`` /
    ``time_s`` / ``budget_ratio`` (timing), ``abs_rel`` / ``delta1`` (TUM)

A number that could not be measured (a region out of view, a foreground with too few grid
points) has no row. ``metrics.json`` is :func:`flat_metrics` (:func:`metrics_key` names a
row by today's key names), the CSV tables are pivots of the table (:func:`table_3_1`,
:func:`regions`, :func:`alignment`, :func:`temporal`, :func:`timing`, :func:`heldout`,
:func:`tum`), and :func:`summary` / :func:`findings` state its numbers in words.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from labkit import results

#: this experiment's name (``labkit run depth-study``, ``experiments/depth_study.toml``)
EXPERIMENT = "depth-study"

__all__ = [
    "KIND_PREFIX",
    "COMPARISONS",
    "weights_tag",
    "weights_label",
    "column",
    "metrics_key",
    "flat_metrics",
    "with_means",
    "labels",
    "table_3_1",
    "regions",
    "alignment",
    "temporal",
    "timing",
    "heldout",
    "heldout_summary",
    "tum",
    "summary",
    "findings",
]

#: the comparison kinds and the prefix of their keys in ``metrics.json``
KIND_PREFIX = {
    "alignment": "align_",
    "normalisation": "norm_",
    "weights": "weights_",
    "oracle": "oracle_",
    "temporal": "temporal_k",
    "temporal_rma": "rma_temporal_k",
    "temporal_mc": "mc_temporal_k",
}
#: the kinds of ``alignment.csv`` and their label there, in its order
COMPARISONS = {
    "alignment": "alignment",
    "normalisation": "normalisation (study correction)",
    "weights": "member weights (study correction)",
    "oracle": "oracle: exact relative prediction, study correction",
}
#: the windows' kinds and their column prefix in ``temporal.csv``
WINDOWS = {"temporal": "", "temporal_rma": "rma_", "temporal_mc": "mc_"}
#: Table 3.1's columns after ``env`` (metrics of the ``study`` rows, region ``all``)
TABLE_METRICS = (
    "scale",
    "scale_cm_per_unit",
    "shift_cm",
    "shift_std_cm",
    "min_err_pct",
    "max_err_pct",
    "avg_abs_err_pct",
    "abs_err_std_pct",
    "mean_err_pct",
    "avg_abs_err_vs_gt_pct",
    "abs_rel",
    "delta1",
    "n_points",
)
#: the per-environment keys of ``metrics.json`` (``<metric>_env<i>``)
ENV_KEYS = (
    "avg_abs_err_pct",
    "abs_err_std_pct",
    "min_err_pct",
    "max_err_pct",
    "scale",
    "shift_cm",
    "avg_abs_err_vs_gt_pct",
)
#: the regions' columns (``regions.csv``)
REGION_METRICS = ("avg_abs_err_pct", "abs_err_std_pct", "mean_err_pct", "n_points")
REGIONS = ("wall", "floor", "foreground")
#: metrics averaged over the environments (scene ``mean``)
MEAN_METRICS = ("avg_abs_err_pct", "avg_abs_err_vs_gt_pct")
#: keys of ``metrics.json`` that are counts (written as integers)
INT_KEYS = ("heldout_n_scenes", "heldout_foreground_scenes", "temporal_best_k", "tum_n_frames")
#: held-out statistics: scene -> key suffix
HELDOUT_STATS = {"heldout:mean": "mean", "heldout:median": "median"}
ERR = "avg_abs_err_pct"


def weights_tag(weights: Sequence[float]) -> str:
    """Key of a member weighting in columns and metrics: ``[5, 1, 1]`` -> ``"5_1_1"``."""
    return "_".join(f"{float(w):g}" for w in weights).replace(".", "p")


def weights_label(tag: str) -> str:
    """The reading of a :func:`weights_tag`: ``"5_1_1"`` -> ``"5:1:1"``."""
    return tag.replace("_", ":").replace("p", ".")


def column(kind: str, variant: str, region: str, heldout: bool = False) -> str:
    """The column (``heldout_scenes.csv``) or key stem (``metrics.json``) of a comparison's
    mean absolute error: ``("normalisation", "median_mad", "foreground")`` ->
    ``"norm_median_mad_foreground_abs_err_pct"``; the study's own correction is
    ``avg_abs_err_pct`` / ``foreground_abs_err_pct``, and on the held-out scenes the
    reduced-major-axis alignment is ``avg_abs_err_rma_pct`` / ``foreground_abs_err_rma_pct``."""
    fg = region == "foreground"
    if kind == "study":
        return "foreground_abs_err_pct" if fg else "avg_abs_err_pct"
    if heldout and kind == "alignment" and variant == "study_rma":
        return "foreground_abs_err_rma_pct" if fg else "avg_abs_err_rma_pct"
    return f"{KIND_PREFIX[kind]}{variant}_{'foreground_' if fg else ''}abs_err_pct"


def _env_key(env: str, kind: str, region: str, metric: str) -> str | None:
    if kind != "study":
        return None
    if region == "all" and metric in ENV_KEYS:
        return f"{metric}_env{env}"
    if metric != ERR:
        return None
    if region in REGIONS:
        return f"{region}_abs_err_pct_env{env}"
    if region.startswith("trap: "):
        return f"trap_{region.removeprefix('trap: ')}_abs_err_pct_env{env}"
    return None


def _mean_key(kind: str, variant: str, region: str, metric: str) -> str | None:
    if kind == "study":
        if region == "all" and metric in MEAN_METRICS:
            return f"{metric}_mean"
        return f"{region}_abs_err_pct_mean" if metric == ERR and region in REGIONS else None
    if kind == "temporal" and variant == "best":
        return {"k_frames": "temporal_best_k", "gain_pct_points": "temporal_gain_pct_points"}.get(
            metric
        )
    if metric == ERR and kind in KIND_PREFIX:
        return column(kind, variant, region) + "_mean"
    return None


def _other_key(scene: str, kind: str, variant: str, region: str, metric: str) -> str | None:
    if scene in HELDOUT_STATS and metric == ERR:
        return f"heldout_{column(kind, variant, region, True)}_{HELDOUT_STATS[scene]}"
    if scene == "heldout":
        if metric == "better_frac":
            stem = column(kind, variant, region, True).removesuffix("_abs_err_pct")
            return f"heldout_{stem}_better_frac"
        return f"heldout_{metric}"
    if scene == "tum:mean" and kind == "alignment":
        return f"tum_{metric}" + ("" if variant == "lsq_disparity" else f"_{variant}")
    if scene == "tum":
        return f"tum_{metric}"
    if scene == "" and kind == "timing":
        return {
            "mean_ms": f"time_infer_{variant}_ms",
            "std_ms": f"time_infer_{variant}_std_ms",
            "budget_ratio": "time_infer_budget_ratio",
            "time_s": f"time_{variant}_s",
        }.get(metric)
    return None


def metrics_key(row: Mapping[str, Any]) -> str | None:
    """The ``metrics.json`` key of a row of the table (None: the row is in the CSV tables
    and ``results.csv`` only), e.g. ``env3 / study / study / wall / avg_abs_err_pct`` ->
    ``wall_abs_err_pct_env3``, ``mean / alignment / lsq_depth / foreground /
    avg_abs_err_pct`` -> ``align_lsq_depth_foreground_abs_err_pct_mean``."""
    scene, kind, variant, region, metric = (str(row[c]) for c in results.COLUMNS)
    if scene.startswith("env"):
        return _env_key(scene.removeprefix("env"), kind, region, metric)
    if scene == "mean":
        return _mean_key(kind, variant, region, metric)
    return _other_key(scene, kind, variant, region, metric)


def flat_metrics(table, label_values: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """``metrics.json``: the table flattened by :func:`metrics_key` (counts as integers),
    then the run's labels (best method, configuration, device: strings and booleans)."""
    flat: dict[str, Any] = results.flatten(table, metrics_key)
    for k in INT_KEYS:
        if k in flat:
            flat[k] = int(flat[k])
    return {**flat, **dict(label_values or {})}


def _rows(table, **where) -> Any:
    mask = np.ones(len(table), dtype=bool)
    for c, v in where.items():
        if callable(v):
            mask &= np.asarray([bool(v(x)) for x in table[c]], dtype=bool)
        else:
            mask &= (table[c] == v).to_numpy()
    return table[mask]


def _is_env(scene: str) -> bool:
    return str(scene).startswith("env")


def with_means(table):
    """The table with the means over the environments (scene ``mean``) of every
    :data:`MEAN_METRICS` row group, the temporal windows' gains over the smallest window
    (``gain_pct_points``) and the best window (variant ``best``: ``k_frames``,
    ``gain_pct_points``)."""
    import pandas as pd

    per_env = _rows(table, scene=_is_env, metric=lambda m: m in MEAN_METRICS)
    means = []
    for (kind, variant, region, metric), g in per_env.groupby(
        ["variant_kind", "variant", "region", "metric"], sort=False
    ):
        value = float(np.mean(g["value"].to_numpy()))
        means.append(_row("mean", kind, variant, region, metric, value))
    window = {
        r["variant"]: r["value"]
        for r in means
        if r["variant_kind"] == "temporal" and r["region"] == "all" and r["metric"] == ERR
    }
    if window:
        base = window[min(window, key=int)]
        means += [_row("mean", "temporal", k, "all", "gain_pct_points", base - v)
                  for k, v in window.items()]
        best = min(window, key=window.get)
        means += [
            _row("mean", "temporal", "best", "all", "k_frames", int(best)),
            _row("mean", "temporal", "best", "all", "gain_pct_points", base - window[best]),
        ]
    return pd.concat([table, results.tidy(means)], ignore_index=True)


def _row(scene, kind, variant, region, metric, value) -> dict[str, Any]:
    return {"scene": scene, "variant_kind": kind, "variant": str(variant), "region": region,
            "metric": metric, "value": value}


def _best(table, kind: str) -> str | None:
    sub = _rows(table, scene="mean", variant_kind=kind, region="all", metric=ERR)
    if not len(sub):
        return None
    return str(sub["variant"].to_numpy()[int(np.argmin(sub["value"].to_numpy()))])


def labels(table, config: Mapping[str, Any], gpu: bool) -> dict[str, Any]:
    """The run's labels for ``metrics.json`` (strings, booleans and the configuration's
    sizes): the best alignment and normalisation (lowest mean error over the environments),
    the configuration and the timing device."""
    out: dict[str, Any] = {}
    for key, kind in (("align_best_method", "alignment"), ("norm_best", "normalisation")):
        best = _best(table, kind)
        if best is not None:
            out[key] = best
    out["gpu_available"] = bool(gpu)
    out["timing_device"] = (
        f"cpu ({int(config['threads'])} threads); no GPU on this machine"
        if not gpu
        else "cpu; GPU present but not timed"
    )
    if len(_rows(table, scene=lambda s: str(s).startswith("tum:"))):
        out["tum_align_method"] = "lsq_disparity"
    out.update(
        n_envs=len({s for s in table["scene"] if _is_env(s)}),
        n_frames=int(config["n_frames"]),
        width=int(config["width"]),
        height=int(config["height"]),
        normalisation=str(config["normalisation"]),
        weights=":".join(f"{w:g}" for w in config["weights"]),
    )
    return out


# --------------------------------------------------------------------------------------------
# Pivots: the CSV tables of the study, each read from the long table
# --------------------------------------------------------------------------------------------


def _pivot(sub, index: Callable[[dict], tuple], name: Callable[[dict], str | None]) -> dict:
    """Ordered ``{index: {column: value}}`` of the rows of ``sub`` (first appearance)."""
    out: dict[tuple, dict[str, float]] = {}
    for r in sub.to_dict("records"):
        col = name(r)
        if col is not None:
            out.setdefault(index(r), {})[col] = r["value"]
    return out


def _frame(records: Iterable[dict], columns: Sequence[str] | None = None, ints=()) -> Any:
    import pandas as pd

    df = pd.DataFrame(list(records), columns=list(columns) if columns else None)
    for c in ints:
        if c in df.columns and df[c].notna().all():
            df[c] = df[c].astype(int)
    return df


def _env_no(scene: str) -> int:
    return int(str(scene).removeprefix("env"))


def table_3_1(table):
    """Table 3.1's analogue: a row per environment, :data:`TABLE_METRICS` columns."""
    sub = _rows(table, scene=_is_env, variant_kind="study", region="all")
    wide = _pivot(sub, lambda r: (r["scene"],), lambda r: r["metric"])
    return _frame(
        ({"env": _env_no(s), **v} for (s,), v in wide.items()),
        ["env", *TABLE_METRICS],
        ints=("n_points",),
    )


def regions(table):
    """Errors by region (wall, floor, foreground, a trap object): a row per environment and
    region; a region out of view has ``n_points`` 0 and no errors."""
    sub = _rows(table, scene=_is_env, variant_kind="study", region=lambda g: g != "all")
    wide = _pivot(sub, lambda r: (r["scene"], r["region"]), lambda r: r["metric"])
    return _frame(
        ({"env": _env_no(s), "region": g, **v} for (s, g), v in wide.items()),
        ["env", "region", *REGION_METRICS],
        ints=("n_points",),
    )


def _env_columns(table) -> list[str]:
    return list(dict.fromkeys(s for s in table["scene"] if _is_env(s)))


def _comparison_name(kind: str, variant: str) -> str:
    if kind == "weights":
        return weights_label(variant)
    return f"oracle_{variant}" if kind == "oracle" else variant


def alignment(table):
    """The comparisons (alignment methods, normalisations, member weights, oracles): the mean
    absolute error per environment, its mean and the mean over the foreground objects."""
    sub = _rows(table, variant_kind=lambda k: k in COMPARISONS, metric=ERR)
    envs = _env_columns(table)

    def name(r):
        if r["scene"] == "mean":
            return "mean" if r["region"] == "all" else "foreground_mean"
        return r["scene"] if r["region"] == "all" else None

    wide = _pivot(sub, lambda r: (r["variant_kind"], r["variant"]), name)
    order = sorted(wide, key=lambda kv: list(COMPARISONS).index(kv[0]))
    return _frame(
        (
            {"kind": COMPARISONS[k], "name": _comparison_name(k, v), **wide[(k, v)]}
            for k, v in order
        ),
        ["kind", "name", *envs, "mean", "foreground_mean"],
    )


def temporal(table):
    """The averaging windows: per ``k_frames`` the error per environment, its mean, the gain
    over the smallest window, the foreground mean, and the same means for the
    reduced-major-axis scale (``rma_*``) and the motion-compensated average (``mc_*``)."""
    sub = _rows(table, variant_kind=lambda k: k in WINDOWS, variant=lambda v: v != "best")
    envs = _env_columns(table)

    def name(r):
        tag = WINDOWS[r["variant_kind"]]
        if r["metric"] == "gain_pct_points":
            return "gain_pct_points" if not tag else None
        if r["scene"] == "mean":
            return f"{tag}mean" if r["region"] == "all" else f"{tag}foreground_mean"
        return r["scene"] if not tag and r["region"] == "all" else None

    wide = _pivot(sub, lambda r: (int(r["variant"]),), name)
    cols = ["k_frames", *envs, "mean", "gain_pct_points", "foreground_mean"]
    cols += [f"{t}{c}" for t in ("rma_", "mc_") for c in ("mean", "foreground_mean")]
    return _frame(({"k_frames": k, **v} for (k,), v in wide.items()), cols)


def timing(table):
    """Inference time per member and of the whole ensemble (ms, mean and std)."""
    sub = _rows(table, variant_kind="timing", metric=lambda m: m in ("mean_ms", "std_ms"))
    wide = _pivot(sub, lambda r: (r["variant"],), lambda r: r["metric"])
    return _frame(
        (
            {"model": "ensemble (all three)" if m == "ensemble" else m, **v, "device": "cpu"}
            for (m,), v in wide.items()
        ),
        ["model", "mean_ms", "std_ms", "device"],
    )


def _heldout_scene(scene: str) -> bool:
    return str(scene).startswith("heldout:") and str(scene) not in HELDOUT_STATS


def heldout(table):
    """The held-out scenes, one row each (``heldout_scenes.csv``), or None when there are
    none; ``attrs`` holds their statistics (means, medians, paired fractions, counts) by
    their key in ``metrics.json`` without the ``heldout_`` prefix."""
    sub = _rows(table, scene=_heldout_scene)
    if not len(sub):
        return None

    def name(r):
        if r["metric"] == ERR:
            return column(r["variant_kind"], r["variant"], r["region"], True)
        return r["metric"]

    wide = _pivot(sub, lambda r: (int(str(r["scene"]).removeprefix("heldout:")),), name)
    df = _frame(({"scene": s, **v} for (s,), v in wide.items()), ints=("scene", "n_frames"))
    stats = _rows(table, scene=lambda s: s in HELDOUT_STATS or s == "heldout")
    df.attrs = {
        k.removeprefix("heldout_"): v
        for k, v in flat_metrics(stats).items()
        if k != "heldout_n_scenes"
    }
    return df


def heldout_summary(table):
    """The comparisons on the held-out scenes: per variant the median and mean error over the
    scenes and the fraction of scenes in which it beats the study's single-frame result, over
    all points and over the foreground objects (empty without held-out scenes)."""
    sub = _rows(table, scene=lambda s: s in HELDOUT_STATS or s == "heldout",
                metric=lambda m: m in (ERR, "better_frac"))

    def name(r):
        stat = HELDOUT_STATS.get(r["scene"], "better_frac")
        return f"{'foreground_' if r['region'] == 'foreground' else ''}{stat}"

    wide = _pivot(sub, lambda r: (r["variant_kind"], r["variant"]), name)
    cols = ["kind", "variant"] + [f"{p}{s}" for p in ("", "foreground_")
                                  for s in ("median", "mean", "better_frac")]
    return _frame(({"kind": k, "variant": v, **d} for (k, v), d in wide.items()), cols)


def tum(table):
    """The real TUM frames: abs_rel and delta1 per frame and alignment (empty without the
    TUM data)."""
    sub = _rows(table, scene=lambda s: str(s).startswith("tum:") and s != "tum:mean")

    def name(r):
        return f"{r['metric']}_{r['variant']}" if r["variant_kind"] == "alignment" else r["metric"]

    wide = _pivot(sub, lambda r: (str(r["scene"]).removeprefix("tum:"),), name)
    return _frame(({"frame": f, **v} for (f,), v in wide.items()), ints=("n",))


# --------------------------------------------------------------------------------------------
# In words: summary (one paragraph) and findings (Markdown)
# --------------------------------------------------------------------------------------------


def _value(table, default=math.nan, **where) -> float:
    sub = _rows(table, **where)
    return float(sub["value"].iloc[0]) if len(sub) else default


def _mean(table, kind="study", variant="study", region="all", metric=ERR) -> float:
    return _value(table, scene="mean", variant_kind=kind, variant=variant, region=region,
                  metric=metric)


def _fg(v: float, digits: int = 1) -> str:
    return f" (foreground {v:.{digits}f} %)" if np.isfinite(v) else ""


def _pct(v: float, digits: int = 1) -> str:
    return f"{v:.{digits}f} %" if np.isfinite(v) else "not measured"


def _windows(temp, tag: str, title: str) -> str:
    if temp is None or not len(temp) or temp[f"{tag}mean"].isna().any():
        return ""
    return f"; {title}: " + ", ".join(
        f"k={int(r['k_frames'])}: {r[f'{tag}mean']:.2f} %{_fg(r[f'{tag}foreground_mean'])}"
        for _, r in temp.iterrows()
    )


def _heldout_sentence(hs, kind: str, title: str, label, n_sc: int, n_fg: int, exclude=None):
    """One sentence on the held-out variants of ``kind`` (medians and paired wins against the
    single-frame result); "" when there are none."""
    rows = hs[(hs["kind"] == kind) & hs["better_frac"].notna() & (hs["variant"] != exclude)]
    if not len(rows):
        return ""
    if kind.startswith("temporal"):
        rows = rows.iloc[np.argsort([int(v) for v in rows["variant"]], kind="stable")]
    return f" {title}: " + ", ".join(
        f"{label(r['variant'])} {r['median']:.1f} % ({round(n_sc * r['better_frac'])} of "
        f"{n_sc}), foreground {r['foreground_median']:.1f} % "
        f"({round(n_fg * r['foreground_better_frac'])} of {n_fg})"
        for _, r in rows.iterrows()
    ) + "."


def _heldout_paragraph(t, labels_: Mapping[str, Any]) -> str:
    n_sc = _value(t, scene="heldout", metric="n_scenes")
    if not np.isfinite(n_sc):
        return ""
    n_sc, n_fg = int(n_sc), int(_value(t, 0, scene="heldout", metric="foreground_scenes"))
    hs = heldout_summary(t)
    own = hs[(hs["kind"] == "study")].iloc[0]
    text = (
        f" The same protocol on {n_sc} held-out random scenes: median {own['median']:.1f} % "
        f"(mean {own['mean']:.1f} %), foreground median {own['foreground_median']:.1f} % "
        f"(mean {own['foreground_mean']:.1f} %)."
    )
    norm, weights = str(labels_.get("normalisation", "")), str(labels_.get("weights", ""))
    k_label = lambda k: f"k={k}:"  # noqa: E731
    for kind, title, label, exclude in (
        ("normalisation", f"Normalisations there (median; scenes better than {norm})", str,
         norm),
        ("weights", f"Member weights there (median; scenes better than {weights})",
         weights_label, weights_tag(weights.split(":")) if weights else None),
        ("temporal", "Temporal averaging there (median; scenes better than one frame)",
         k_label, None),
        ("temporal_rma", "Reduced-major-axis scale and temporal averaging there (median; "
         "scenes better than one frame with the study's polyfit scale)", k_label, None),
        ("temporal_mc", "Motion-compensated averaging of the corrected maps there (median; "
         "scenes better than one frame)", k_label, None),
    ):
        text += _heldout_sentence(hs, kind, title, label, n_sc, n_fg, exclude)
    return text


def summary(res) -> str:
    """A paragraph stating the measured numbers of a :class:`~labkit.depth.study.StudyResult`
    (read from its long table ``res.results``; the labels from ``res.metrics``)."""
    t, lab = res.results, res.metrics
    tab, comp, temp = table_3_1(t), alignment(t), temporal(t)
    envs = ", ".join(f"env {int(r['env'])} {r[ERR]:.1f} %" for _, r in tab.iterrows())
    meths = comp[comp["kind"] == COMPARISONS["alignment"]].sort_values("mean", kind="stable")
    windows = ", ".join(f"k={int(r['k_frames'])}: {r['mean']:.2f} %" for _, r in temp.iterrows())
    ens_ms = _value(t, variant_kind="timing", variant="ensemble", metric="mean_ms")
    text = (
        f"Study correction (merged-depth, {lab.get('weights', '')}): mean absolute error {envs}; "
        f"mean {_pct(_mean(t))} against the simulated D415 "
        f"({_pct(_mean(t, metric='avg_abs_err_vs_gt_pct'))} against exact ground truth); "
        f"foreground {_pct(_mean(t, region='foreground'))}, wall "
        f"{_pct(_mean(t, region='wall'))}, floor {_pct(_mean(t, region='floor'))}. "
        "Alignment methods, best first: "
        + ", ".join(f"{r['name']} {r['mean']:.2f} %{_fg(r['foreground_mean'])}"
                    for _, r in meths.iterrows())
        + f". Temporal averaging before the correction: {windows} (best "
        f"k={int(_mean(t, 'temporal', 'best', metric='k_frames'))}, gain "
        f"{_mean(t, 'temporal', 'best', metric='gain_pct_points'):.2f} percentage points)"
        + _windows(temp, "rma_", "the same with the reduced-major-axis scale")
        + _windows(temp, "mc_", "the corrected maps averaged with motion compensation")
        + f". Ensemble inference {ens_ms:.1f} ms per 640x480 frame on the CPU "
        f"({_value(t, variant_kind='timing', metric='budget_ratio'):.2f} x the 100 ms budget; "
        f"{lab.get('timing_device', '')})."
    )
    w = comp[comp["kind"] == COMPARISONS["weights"]]
    if len(w):
        text += " Member weights, each with the study's correction: " + ", ".join(
            f"{r['name']} {r['mean']:.2f} %{_fg(r['foreground_mean'])}" for _, r in w.iterrows()
        ) + "."
    text += _heldout_paragraph(t, lab)
    n_tum = _value(t, scene="tum", metric="n_frames")
    if np.isfinite(n_tum):
        text += (
            f" Real TUM frames ({int(n_tum)}), least squares in disparity: abs_rel "
            f"{_metric(t, 'tum:mean', 'lsq_disparity', 'abs_rel'):.3f}, delta1 "
            f"{_metric(t, 'tum:mean', 'lsq_disparity', 'delta1'):.3f}."
        )
    return text


def _metric(t, scene: str, variant: str, metric: str) -> float:
    return _value(t, scene=scene, variant=variant, metric=metric)


def _per_environment(t):
    """Findings' first table: the study's errors per environment and their mean."""
    import pandas as pd

    tab = table_3_1(t).set_index("env")
    reg = regions(t)
    out = pd.DataFrame(index=tab.index)
    out.index.name = "env"
    out["vs D415 %"] = tab[ERR]
    out["vs exact depth %"] = tab["avg_abs_err_vs_gt_pct"]
    for g in REGIONS:
        sub = reg[reg["region"] == g].set_index("env")[ERR]
        out[f"{g} %"] = sub.reindex(out.index)
    out["min err %"] = tab["min_err_pct"]
    out["max err %"] = tab["max_err_pct"]
    out["scale cm/unit"] = tab["scale_cm_per_unit"]
    out["shift cm"] = tab["shift_cm"]
    mean = {"vs D415 %": _mean(t), "vs exact depth %": _mean(t, metric="avg_abs_err_vs_gt_pct")}
    mean.update({f"{g} %": _mean(t, region=g) for g in REGIONS})
    out.loc["mean"] = pd.Series(mean)
    return out


def _targets_part(metrics: Mapping[str, Any], targets) -> str:
    if targets is None:
        targets = results.load_targets(EXPERIMENT)
    if not targets:
        return ""
    checked = results.check_targets(metrics, targets)
    return "### Targets\n\n" + results.targets_markdown(checked) + "\n"


def _comparison_part(t) -> str:
    comp = alignment(t).set_index("name")
    study = _mean(t, "alignment", "study")
    lines = ["### Alignments, normalisations, member weights and oracles (mean |error| %)", ""]
    meths = comp[comp["kind"] == COMPARISONS["alignment"]]
    if len(meths):
        best = meths["mean"].idxmin()
        fg = meths["foreground_mean"]
        fg_best = fg.idxmin() if fg.notna().any() else None
        lines.append(
            f"Best alignment over the environments: **{best}** {meths.loc[best, 'mean']:.2f} % "
            f"against the study's correction {study:.2f} %"
            + (f"; on the foreground objects **{fg_best}** "
               f"{meths.loc[fg_best, 'foreground_mean']:.2f} %" if fg_best else "")
            + "."
        )
    oracles = comp[comp["kind"] == COMPARISONS["oracle"]]
    if len(oracles):
        lines.append(
            "The method's own floor (exact relative prediction, the study's correction): "
            + ", ".join(f"{n} {r['mean']:.2f} %{_fg(r['foreground_mean'], 2)}"
                        for n, r in oracles.iterrows())
            + "."
        )
    lines += ["", results.markdown_table(comp), ""]
    return "\n".join(lines)


def _temporal_part(t) -> str:
    temp = temporal(t).set_index("k_frames")
    if not len(temp):
        return ""
    best = int(_mean(t, "temporal", "best", metric="k_frames"))
    gain = _mean(t, "temporal", "best", metric="gain_pct_points")
    return (
        "### Temporal averaging (mean |error| %)\n\n"
        f"Best window k={best}: {temp.loc[best, 'mean']:.2f} %, a gain of {gain:.2f} "
        "percentage points over the smallest window.\n\n"
        + results.markdown_table(temp) + "\n"
    )


def _heldout_part(t) -> str:
    n_sc = _value(t, scene="heldout", metric="n_scenes")
    if not np.isfinite(n_sc):
        return ""
    hs = heldout_summary(t)
    own = hs[hs["kind"] == "study"].iloc[0]
    hs = hs.set_index(hs["kind"] + " " + hs["variant"]).drop(columns=["kind", "variant"])
    hs.index.name = "variant"
    return (
        f"### The same protocol on {int(n_sc)} held-out random scenes\n\n"
        f"Study correction: median {own['median']:.2f} % (mean {own['mean']:.2f} %), "
        f"foreground median {own['foreground_median']:.2f} % (mean "
        f"{own['foreground_mean']:.2f} %); `better_frac`: the fraction of scenes in which the "
        "variant beats the study's single-frame result (paired).\n\n"
        + results.markdown_table(hs) + "\n"
    )


def _timing_part(t) -> str:
    tim = timing(t)
    if not len(tim):
        return ""
    ratio = _value(t, variant_kind="timing", metric="budget_ratio")
    return (
        "### Inference time per 640x480 frame (ms, this machine)\n\n"
        f"The ensemble takes {ratio:.2f} x the 100 ms budget (at least 10 Hz).\n\n"
        + results.markdown_table(tim.set_index("model").drop(columns=["device"])) + "\n"
    )


def findings(res, targets=None) -> str:
    """The study's findings as Markdown, every number read from ``res`` (its long table
    ``res.results``; the targets checked against ``res.metrics``): the errors per
    environment and their mean, the targets met or missed (``targets``: default the
    ``[targets]`` of ``experiments/depth_study.toml``), the regions, the comparisons of
    alignments, normalisations, member weights and oracles, the averaging windows, the
    held-out scenes and the timing."""
    t, lab = res.results, res.metrics
    parts = [
        f"**Study correction** (merged-depth, weights {lab.get('weights', '')}, "
        f"{lab.get('n_frames', '')} frames per environment at {lab.get('width', '')}x"
        f"{lab.get('height', '')}): mean absolute error **{_pct(_mean(t), 2)}** against the "
        f"simulated D415 over the {lab.get('n_envs', '')} environments "
        f"({_pct(_mean(t, metric='avg_abs_err_vs_gt_pct'), 2)} against the exact depth); "
        f"foreground objects **{_pct(_mean(t, region='foreground'), 2)}**, wall "
        f"{_pct(_mean(t, region='wall'), 2)}, floor {_pct(_mean(t, region='floor'), 2)}.\n",
        "### Per environment (mean |error| %, the study's correction)\n\n"
        + results.markdown_table(_per_environment(t)) + "\n",
        _targets_part(lab, targets),
        "### By region (mean |error| %)\n\n"
        + results.markdown_table(regions(t).set_index(["env"]).drop(columns=["n_points"]))
        + "\n",
        _comparison_part(t),
        _temporal_part(t),
        _heldout_part(t),
        _timing_part(t),
    ]
    if len(tum(t)):
        parts.append("### Real TUM frames\n\n" + results.markdown_table(tum(t).set_index("frame")))
    return "\n".join(p for p in parts if p)
