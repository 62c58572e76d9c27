"""The notebooks' studies as long-form tables: variants, the pan step, static against mobile,
the drift, both paths."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from labkit import scans
from labkit.errors import ConfigError
from labkit.parallel import map_jobs
from labkit.scans.experiments.measure import _figure_truth, figure_metrics
from labkit.scans.experiments.records import (
    ROOM_SCAN,
    ScanKind,
    figure_scan_sim,
    scan_kind,
    scan_sim,
)
from labkit.scans.experiments.setup import (
    _room_scene,
    _scene,
    _scene_name,
    metrics_table,
    scan_setup,
)
from labkit.sim.truth import (
    room_truth_samples,
)

# --------------------------------------------------------------------------------------------
# The notebooks' studies
# --------------------------------------------------------------------------------------------


def wide(table, keys: Sequence[str] | None = None):
    """The long table of a study as the familiar wide one: a row per variant (in the order
    they were run), a column per metric (``keys``: these, in this order; missing -> NaN);
    integer-valued columns as integers."""
    import pandas as pd

    order = list(dict.fromkeys(table["variant"]))
    out = table.pivot_table(index="variant", columns="metric", values="value", aggfunc="first")
    out = out.reindex(index=order, columns=list(keys) if keys is not None else None)
    for c in out.columns:
        col = out[c]
        if col.notna().all() and len(col) and (col == col.round()).all() and c in _INT_METRICS:
            out[c] = col.astype(int)
    out.index.name = None
    out.columns.name = None
    return pd.DataFrame(out)


#: metrics that are counts
_INT_METRICS = frozenset(
    {"points", "fragments", "icp_accepted", "icp_rejected", "mesh_triangles", "stops"}
)


def _reusable(result: scans.ScanResult | None, params, config: dict[str, Any]) -> bool:
    """Whether ``result`` is a simulated scan of ``config``'s set-up (:func:`scan_setup`) with
    exactly ``params`` except its meshing, so that a study that only measures the cloud can
    take it instead of scanning again (the same seed gives the same frames)."""
    if result is None or result.params is None or type(result.params) is not type(params):
        return False
    same_setup = result.extra.get("setup") == scan_setup(config)
    return same_setup and result.params.replace(mesh=params.mesh) == params


#: the figure scan variants' columns
FIGURE_VARIANT_KEYS = (
    "accuracy_mm",
    "completeness_pct",
    "fscore",
    "fragments",
    "points",
    "pose_err_believed_mm",
    "icp_accepted",
    "icp_rejected",
    "time_processing_s",
)


def _figure_variant(name: str, cfg: dict[str, Any]):
    """One figure-scan variant, scanned and measured against its own rig's truth (a job of
    :func:`figure_variants`; runs in a worker process)."""
    scene = _scene(cfg)
    result, sim, _ = figure_scan_sim(cfg, scene)
    truth = _figure_truth(sim, cfg)
    m = {k: v for k, v in figure_metrics(result, truth, cfg).items() if k in FIGURE_VARIANT_KEYS}
    return metrics_table(m, _scene_name(cfg), "figure_variant", name)


def figure_variants(
    config: dict[str, Any],
    variants: dict[str, dict[str, Any]],
    *,
    workers: int | None = None,
    long: bool = False,
):
    """Run the figure scan once per variant (config overrides) and measure each against the
    truth of its own rig; the variants run on ``workers`` processes
    (:func:`labkit.parallel.map_jobs`: the numbers of a serial run).

    Returns
    -------
    the long table (``long=True``; variant_kind "figure_variant") or its :func:`wide` form
    (a row per variant, :data:`FIGURE_VARIANT_KEYS` columns)
    """
    import pandas as pd

    jobs = [(name, {**config, **over}) for name, over in variants.items()]
    done = map_jobs(_figure_variant, jobs, workers, desc="variants", unit="scan")
    table = pd.concat(done, ignore_index=True)
    return table if long else wide(table, FIGURE_VARIANT_KEYS)


#: the pan step study's columns
ROOM_STEP_KEYS = (
    "completeness_pct",
    "missing_volume_pct",
    "voxel_gap_pct",
    "accuracy_mm",
    "fscore",
    "points",
    "time_acquisition_sim_s",
)


def _room_variant(kind: ScanKind, cfg: dict[str, Any], truth, columns, table: str, label: str):
    """One variant of a room-scene study (the scan ``kind``), scanned and measured against
    ``truth`` (a job of :func:`_room_study`; runs in a worker process unless a scan is
    reused)."""
    scene = _room_scene(cfg)
    result, _, _ = scan_sim(kind, cfg, scene)
    return _measure_room_variant(result, kind, cfg, scene, truth, columns, table, label)


def _measure_room_variant(result, kind: ScanKind, cfg, scene, truth, columns, table, label):
    m = kind.room_metrics(result, scene, cfg, truth)
    m = {k: v for k, v in m.items() if k in columns}
    return metrics_table(m, kind.label(cfg), table, label)


def _room_study(
    config: dict[str, Any],
    variants: Sequence[tuple[str, dict[str, Any]]],
    *,
    scan: ScanKind,
    reuse: Sequence[scans.ScanResult],
    columns: Sequence[str],
    kind: str,
    workers: int | None = None,
):
    """One room-scene study: the ``scan`` (the room or the mobile scan) once per
    ``(label, config)`` variant, measured against the room's truth (built once); a scan in
    ``reuse`` with a variant's set-up and parameters is measured instead of scanning again,
    the others run on ``workers`` processes (:func:`labkit.parallel.map_jobs`). Returns the
    long table (variant_kind ``kind``, variant the label)."""
    import pandas as pd

    if scan.room_metrics is None:
        raise ConfigError(f"a room-scene study needs a scan of a room, not the {scan.experiment}")
    scene = _room_scene(config)
    truth = room_truth_samples(scene, config["gt_samples"], config["seed"])[0]
    tables: dict[int, Any] = {}
    jobs, slots = [], []
    for i, (label, cfg) in enumerate(variants):
        params = scan.params.from_config(cfg)
        result = next((r for r in reuse if _reusable(r, params, cfg)), None)
        job = (scan, cfg, truth, tuple(columns), kind, label)
        if result is None:
            jobs.append(job)
            slots.append(i)
        else:
            tables[i] = _measure_room_variant(result, scan, cfg, scene, *job[2:])
    done = map_jobs(_room_variant, jobs, workers, desc="variants", unit="scan")
    for i, table in zip(slots, done, strict=True):
        tables[i] = table
    return pd.concat([tables[i] for i in range(len(variants))], ignore_index=True)


def room_step_study(
    config: dict[str, Any],
    steps: Sequence[float] = (10, 20, 30),
    *,
    reuse: Sequence[scans.ScanResult] = (),
    workers: int | None = None,
    long: bool = False,
):
    """Completeness and voxel gap of the room scan against the pan step.

    A scan in ``reuse`` with the parameters of one of the steps (meshing aside, which the
    study does not measure) is measured instead of scanning again: the same seed gives the
    same frames, so the numbers are those of a new scan.

    Returns
    -------
    the long table (``long=True``; variant_kind "pan_step") or its :func:`wide` form
    """
    variants = [
        (
            f"{step:g} deg ({int(round(360 / step))} views)",
            {**config, "step_deg": step, "mesh": False},
        )
        for step in steps
    ]
    table = _room_study(
        config,
        variants,
        scan=ROOM_SCAN,
        reuse=reuse,
        workers=workers,
        columns=ROOM_STEP_KEYS,
        kind="pan_step",
    )
    return table if long else wide(table, ROOM_STEP_KEYS)


#: the static against mobile study's columns: both readings of the study's "missing-data
#: volume at 5 cm voxels" (labkit's surface gap against all the room's ground truth, and the
#: study's reading without ground truth, :func:`coverage_metrics`), the gap on the surface a
#: rover could see at all, and the points counted both ways (merged, and raw as the study did)
STATIC_MOBILE_KEYS = (
    "missing_volume_pct",
    "voxel_gap_pct",
    "voxel_gap_reachable_pct",
    "points_raw",
    "points",
    "completeness_pct",
    "accuracy_mm",
    "seam_mm",
    "drift_odometry_mm_per_2m",
    "drift_registered_mm_per_2m",
)


def _stops_label(stops: int) -> str:
    return "static (1 stop)" if stops == 1 else f"mobile ({stops} stops)"




def static_vs_mobile_values(values, mobile_stops: int = 2) -> dict[str, float]:
    """The study's comparison as metrics for the targets (``static_vs_mobile.*``) from one
    seed's ``{(variant label, metric): value}``: the static pan's missing volume and voxel
    gap, the static over the mobile (``mobile_stops``) missing volume (the study: 28 % / 11 %
    = 2.5), the static minus the mobile voxel gap, and the mobile over the static point count,
    raw (the study: 5.4 M / 2.1 M = 2.6) and merged. Absent inputs leave their keys out."""
    static, mobile = _stops_label(1), _stops_label(mobile_stops)
    out = {}

    def get(label, key):
        v = values.get((label, key))
        return None if v is None or not np.isfinite(v) else float(v)

    pairs = {k: (get(static, k), get(mobile, k)) for k in
             ("missing_volume_pct", "voxel_gap_pct", "points", "points_raw")}
    s_mv, m_mv = pairs["missing_volume_pct"]
    if s_mv is not None:
        out["static_vs_mobile.static_missing_volume_pct"] = s_mv
    if s_mv is not None and m_mv:
        out["static_vs_mobile.missing_volume_static_over_mobile"] = s_mv / m_mv
    s_gap, m_gap = pairs["voxel_gap_pct"]
    if s_gap is not None:
        out["static_vs_mobile.static_voxel_gap_pct"] = s_gap
    if s_gap is not None and m_gap is not None:
        out["static_vs_mobile.voxel_gap_static_minus_mobile_pct"] = s_gap - m_gap
    for key, name in (("points_raw", "points_raw"), ("points", "points")):
        s_n, m_n = pairs[key]
        if s_n and m_n is not None:
            out[f"static_vs_mobile.{name}_mobile_over_static"] = m_n / s_n
    return out


def static_vs_mobile_metrics(table, mobile_stops: int = 2) -> dict[str, float]:
    """:func:`static_vs_mobile_values` of :func:`static_vs_mobile`'s wide table."""
    values = {(label, key): table.loc[label, key] for label in table.index
              for key in table.columns}
    return static_vs_mobile_values(values, mobile_stops)


#: the drift study's columns
DRIFT_KEYS = (
    "drift_odometry_mm_per_2m",
    "drift_registered_mm_per_2m",
    "drift_odometry_end_mm_per_2m",
    "drift_registered_end_mm_per_2m",
    "seam_mm",
    "accuracy_mm",
    "wall_rms_cloud_mm",
    "icp_invoked_fraction",
)

#: the drift study's variants: config overrides by label
DRIFT_VARIANTS = {
    "odometry only": {"sector_icp": False, "icp_gate_m": 1e9},
    "registered": {},
}




def variant_metrics(table, variant: str, prefix: str, keys: Sequence[str]) -> dict[str, float]:
    """``{prefix.key: value}`` of one row of a study's wide table (for the targets of a
    study, e.g. ``stops24_icp.accuracy_mm``); empty when the study did not run ``variant``
    (QUICK mode)."""
    if variant not in table.index:
        return {}
    return {f"{prefix}.{k}": float(table.loc[variant, k]) for k in keys}


#: the two processing paths of a room or mobile scan (``mesh_method``), the study's first;
#: the column labels of :func:`path_table`
PATH_LABELS = {"poisson": "the study's path (Poisson)", "tsdf": "labkit (TSDF)"}


def both_paths(
    result: scans.ScanResult, experiment: str | ScanKind, config: dict[str, Any], scene=None
) -> dict[str, scans.ScanResult]:
    """One simulated room or mobile scan processed by both paths (:data:`PATH_LABELS`):
    labkit's (``mesh_method="tsdf"``: registration clouds, TSDF) and the study's
    (``"poisson"``: full clouds, outlier removal, fused normals, screened Poisson). The path
    that made ``result`` keeps it; the other replays ``result.frames`` on a fresh simulated
    rig of ``config`` (the scene ``scene`` when given) with ``result``'s own parameters but
    the other ``mesh_method``, so both process the same frames and nothing is rendered
    again."""
    kind = scan_kind(experiment)
    if kind.room_metrics is None or result.params is None:
        raise ConfigError(f"both_paths: a room or mobile scan, not {experiment!r}")
    out = {}
    for method in PATH_LABELS:
        if method == result.params.mesh_method:
            out[method] = result
            continue
        params = result.params.replace(mesh_method=method)
        out[method] = scan_sim(kind, config, scene, params=params, replay=result.frames)[0]
    return out


#: the rows of :func:`path_table`
PATH_ROWS = (
    "accuracy_mm",
    "completeness_pct",
    "voxel_gap_pct",
    "mesh_accuracy_mm",
    "mesh_accuracy_median_mm",
    "mesh_completeness_pct",
    "mesh_fscore",
    "mesh_triangles",
    "wall_rms_mm",
    "wall_rms_fit_mm",
    "seam_mm",
    "drift_registered_mm_per_2m",
    "pose_err_final_mm",
    "time_processing_clouds_s",
    "time_processing_sector_icp_s",
    "time_processing_icp_s",
    "time_processing_fusion_s",
    "time_processing_mesh_s",
    "time_processing_s",
)


def path_table(
    results: dict[str, scans.ScanResult],
    experiment: str | ScanKind,
    scene,
    config: dict[str, Any],
    truth=None,
):
    """The metrics of each path of :func:`both_paths` side by side (columns
    :data:`PATH_LABELS`, rows :data:`PATH_ROWS` that either path has), each measured as
    :func:`room_metrics` (:func:`mobile_metrics` for the mobile scan) measures a scan."""
    import pandas as pd

    if truth is None:
        truth = room_truth_samples(scene, config["gt_samples"], config["seed"])[0]
    measure = scan_kind(experiment).room_metrics
    if measure is None:
        raise ConfigError(f"path_table: a room or mobile scan, not {experiment!r}")
    cols = {
        PATH_LABELS[method]: measure(res, scene, config, truth) for method, res in results.items()
    }
    rows = [k for k in PATH_ROWS if any(k in c for c in cols.values())]
    return pd.DataFrame(
        {label: {k: c.get(k, float("nan")) for k in rows} for label, c in cols.items()}
    )
