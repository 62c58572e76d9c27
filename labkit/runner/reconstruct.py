"""``python -m labkit reconstruct SOURCE``: a real RGB-D sequence in, a run folder out.

The folder gets ``trajectory.txt`` (TUM format, the final poses), ``trajectory_odometry.txt``
(before loop closure), ``mesh.ply`` (TSDF), ``cloud.ply`` (the keyframes' ICP clouds at their
final poses), ``trajectory.png``, ``run.json`` (config, versions, status, outputs with SHA-256; see
:class:`labkit.runner.experiment.RunFolder`) and ``metrics.json``: ``frames``, ``keyframes``,
``loop_edges``, ``time_per_frame_s``, ``mesh_vertices`` and, where the sequence has ground
truth, ``ate_rmse_m``, ``ate_max_m``, ``rpe_trans_m``, ``rpe_rot_deg`` (TUM benchmark
definitions, SE(3) Umeyama alignment, no scale) and the same for the odometry alone
(``odometry_ate_rmse_m`` ...).

Settings: ``experiments/reconstruct.toml``, the one home of their defaults: how the sequence
is read (``stride``, ``max_frames``), every field of :class:`labkit.recon.ReconstructionParams`
and a ``[quick]`` table, loaded by :func:`labkit.config.load_config` as every experiment's TOML
is (``--set`` checked against the type of the TOML's value).
"""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from labkit import io
from labkit.config import load_config
from labkit.errors import ConfigError
from labkit.metrics import trajectory_errors
from labkit.plots import plot_trajectory
from labkit.recon.params import COMMAND, SEQUENCE_KEYS, ReconstructionParams
from labkit.recon.pipeline import Reconstruction, reconstruct
from labkit.runner.experiment import RunFolder, write_metrics
from labkit.sequences import open_sequence

__all__ = ["SEQUENCE_KEYS", "load_settings", "peak_rss_mb", "write_outputs", "run"]

#: the files a reconstruct run writes (besides run.json and metrics.json)
OUTPUTS = (
    "trajectory.txt", "trajectory_odometry.txt", "mesh.ply", "cloud.ply", "trajectory.png"
)


def peak_rss_mb() -> float:
    """The process's peak resident memory so far, MB (``getrusage``: the whole process,
    so a caller's earlier peak counts too)."""
    import resource
    import sys

    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024.0 * 1024.0) if sys.platform == "darwin" else peak / 1024.0


def load_settings(
    overrides: dict[str, Any] | None = None, *, quick: bool = False, config_dir: Path | None = None
) -> tuple[dict[str, Any], ReconstructionParams]:
    """Sequence settings and reconstruction parameters from ``reconstruct.toml`` through
    :func:`labkit.config.load_config`, as every experiment loads its TOML: its ``[quick]``
    table when ``quick``, then ``overrides`` (unknown keys and wrong types are refused,
    naming the key, the known keys and the TOML spelling)."""
    config = load_config(COMMAND, overrides, quick=quick, config_dir=config_dir)
    for key in ("seed", "quick"):
        config.pop(key, None)
    seq = {k: config.pop(k) for k in SEQUENCE_KEYS}
    if seq["stride"] < 1 or seq["max_frames"] < 0:
        raise ConfigError(
            f"stride={seq['stride']}, max_frames={seq['max_frames']}: stride >= 1, "
            "max_frames >= 0 (0: every frame)"
        )
    return seq, ReconstructionParams.from_config(config)


def _keyframe_cloud(rec: Reconstruction):
    import copy

    import open3d as o3d

    cloud = o3d.geometry.PointCloud()
    for kf in rec.odometry.keyframes:
        cloud += copy.deepcopy(kf.cloud).transform(rec.poses[kf.index])
    return cloud.voxel_down_sample(rec.odometry.voxel_m)


def write_outputs(rec: Reconstruction, sequence, out_dir: Path) -> dict[str, Any]:
    """Write the run folder's files; returns the metrics (also written as metrics.json)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    ts = np.asarray(sequence.timestamps, dtype=np.float64)
    io.write_tum_trajectory(out_dir / "trajectory.txt", ts, rec.poses)
    io.write_tum_trajectory(out_dir / "trajectory_odometry.txt", ts, rec.odometry.poses)
    mesh = rec.mesh()
    io.write_mesh(out_dir / "mesh.ply", mesh)
    io.write_point_cloud(out_dir / "cloud.ply", _keyframe_cloud(rec))
    metrics: dict[str, Any] = dict(rec.summary())
    metrics["mesh_vertices"] = len(mesh.vertices)
    metrics["mesh_triangles"] = len(mesh.triangles)
    gt = getattr(sequence, "ground_truth", None)
    valid = getattr(sequence, "gt_valid", None)
    metrics["ground_truth_frames"] = int(np.count_nonzero(valid)) if gt is not None else 0
    if gt is None or np.count_nonzero(valid) < 3:
        gt = None
    else:  # frames without ground truth (NaN rows) are left out through ``valid``
        final = trajectory_errors(rec.poses, gt, valid=valid)
        odo = trajectory_errors(rec.odometry.poses, gt, valid=valid)
        metrics.update(final)
        kept = ("ate", "rpe_trans", "rpe_rot")
        metrics.update({f"odometry_{k}": v for k, v in odo.items() if k.startswith(kept)})
    title = f"{Path(str(sequence.path)).name}: {len(rec.poses)} frames"
    if "ate_rmse_m" in metrics:
        title += f", ATE {1000 * metrics['ate_rmse_m']:.1f} mm"
    import matplotlib.pyplot as plt

    fig = plot_trajectory(
        rec.poses, gt, valid=valid, path=out_dir / "trajectory.png", title=title
    )
    plt.close(fig)
    write_metrics(out_dir, metrics)
    return metrics


def run(
    source: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    format: str = "auto",
    depth_scale: float | None = None,
    intrinsics: str | os.PathLike | None = None,
    quick: bool = False,
    overrides: dict[str, Any] | None = None,
    progress: bool | None = None,
    overwrite: bool = False,
    live: bool = False,
) -> dict[str, Any]:
    """Open ``source`` with :func:`labkit.sequences.open_sequence`, reconstruct it and write
    the run folder ``out_dir`` (owned by the run: ``run.json``, see
    :class:`labkit.runner.experiment.RunFolder`; a folder holding a previous run is refused unless
    ``overwrite``); returns the metrics. ``live``: a :class:`labkit.recon.live.LiveView`
    while it fuses, rewriting ``live.png`` in the folder (and a widget in Jupyter)."""
    t0 = time.perf_counter()
    seq_cfg, params = load_settings(overrides, quick=quick)
    out = Path(out_dir)
    config = {
        "source": str(source),
        "format": format,
        "depth_scale": depth_scale,
        "intrinsics": None if intrinsics is None else str(intrinsics),
        "quick": bool(quick),
        "live": bool(live),
        **seq_cfg,
        **dataclasses.asdict(params),
    }
    names = (*OUTPUTS, *(("live.png",) if live else ()))
    with RunFolder(out, COMMAND, config, overrides, None, overwrite=overwrite, outputs=names):
        seq = open_sequence(
            source,
            format=format,
            depth_scale=depth_scale,
            intrinsics=intrinsics,
            stride=seq_cfg["stride"],
            max_frames=seq_cfg["max_frames"] or None,
        )
        view = None
        if live:
            from labkit.recon.live import LiveView

            view = LiveView(out / "live.png")
        rec = reconstruct(seq, params, progress=progress, live=view)
        metrics = write_outputs(rec, seq, out)
        if view is not None:
            metrics.update(view.summary())
            metrics["time_live_s"] = rec.timings["live"]
        metrics.update(
            {
                "source": str(source),
                "sequence_format": seq.format,
                "quick": bool(quick),
                "color_registered": bool(seq.color_registered),
                "time_run_s": time.perf_counter() - t0,
                "peak_rss_mb": peak_rss_mb(),
            }
        )
        write_metrics(out, metrics)
    return metrics
