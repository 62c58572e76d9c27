"""Ground truth and metrics of a scan on the simulated rig."""

from __future__ import annotations

from typing import Any

import numpy as np

from labkit import metrics, scans
from labkit.recon.meshing import mesh_points
from labkit.sim.sensor import DepthSensorConfig
from labkit.sim.truth import (
    figure_truth,
    plain_wall,
    reachable_mask,
    reachable_positions,
    room_truth_samples,
)

# --------------------------------------------------------------------------------------------
# Ground truth and metrics
# --------------------------------------------------------------------------------------------


def _times(result: scans.ScanResult) -> dict[str, float]:
    out = {f"time_processing_{k}_s": float(v) for k, v in result.timer.times.items()}
    out["time_processing_s"] = result.timer.total
    if result.time_acquisition_sim_s is not None:
        out["time_acquisition_sim_s"] = float(result.time_acquisition_sim_s)
    return out


def _pose_errors(result: scans.ScanResult) -> dict[str, float]:
    if result.true_poses is None:
        return {}
    e_bel = np.linalg.norm(result.believed_poses[:, :3, 3] - result.true_poses[:, :3, 3], axis=1)
    e_fin = np.linalg.norm(result.poses[:, :3, 3] - result.true_poses[:, :3, 3], axis=1)
    return {
        "pose_err_believed_mm": 1000 * float(e_bel.mean()),
        "pose_err_final_mm": 1000 * float(e_fin.mean()),
    }


def _figure_truth(sim, config: dict[str, Any]):
    """:func:`labkit.sim.truth.figure_truth` of a figure rig's scene and true turntable, with
    the config's sample count, seed and crop box."""
    return figure_truth(
        sim.scene,
        sim.camera.true_rig,
        n=config["gt_samples"],
        seed=config["seed"],
        crop_center=config["crop_center"],
        crop_size=config["crop_size"],
    )


def figure_metrics(result: scans.ScanResult, truth, config: dict[str, Any]) -> dict[str, Any]:
    """Accuracy/completeness/F-score of the cloud and mesh against the observable truth."""
    samples, mesh, all_samples = truth
    tau = config["tau_mm"] / 1000
    m = metrics.reconstruction_metrics(result.cloud, samples, tau, gt_mesh=mesh)
    full = metrics.reconstruction_metrics(result.cloud, all_samples, tau, gt_mesh=mesh)
    m["completeness_full_surface_pct"] = full["completeness_pct"]
    m["voxel_gap_pct"] = metrics.voxel_gap_pct(result.cloud, samples, config["voxel_gap_m"])
    m["voxel_gap_m"] = config["voxel_gap_m"]
    m["fragments"] = metrics.fragments(result.cloud, 2 * config["tau_mm"] / 1000)
    if result.mesh is not None and len(result.mesh.triangles):
        mp = mesh_points(result.mesh, 100_000, config["seed"])
        mm = metrics.reconstruction_metrics(mp, samples, tau, gt_mesh=mesh)
        m.update(
            {
                "mesh_accuracy_mm": mm["accuracy_mm"],
                "mesh_completeness_pct": mm["completeness_pct"],
                "mesh_fscore": mm["fscore"],
                "mesh_triangles": int(len(result.mesh.triangles)),
            }
        )
    m["icp_accepted"] = int(sum(r.accepted for r in result.icp))
    m["icp_rejected"] = int(sum(not r.accepted for r in result.icp))
    return m | _pose_errors(result) | _times(result)


def _wall_rms(points, scene, key: str) -> dict[str, float]:
    """RMS of ``points`` on each plain wall of the scene to its true plane
    (``wall_rms_<key><wall>_mm``) and the means over the walls to the true and to a fitted
    plane (``wall_rms_<key>mm``, ``wall_rms_<key>fit_mm``); NaN without plain walls."""
    m, rms, rms_fit = {}, [], []
    for w in scene.meta.get("plain_walls", []):
        n, off, bounds = plain_wall(scene, w)
        r = metrics.wall_rms(points, n, off, band_m=0.1, bounds=bounds)
        m[f"wall_rms_{key}{w}_mm"] = r["wall_rms_mm"]
        rms.append(r["wall_rms_mm"])
        rms_fit.append(r["wall_rms_fit_mm"])
    m[f"wall_rms_{key}mm"] = float(np.nanmean(rms)) if rms else float("nan")
    m[f"wall_rms_{key}fit_mm"] = float(np.nanmean(rms_fit)) if rms else float("nan")
    return m


def room_mesh_metrics(
    result: scans.ScanResult, scene, config: dict[str, Any], truth, gt_mesh=None
) -> dict[str, Any]:
    """What :func:`room_metrics` measures on a scan's mesh, from 400 000 points sampled on it
    (seed ``config["seed"]``): accuracy, completeness and F-score against the ``truth``
    samples at ``tau_mm`` (``mesh_*`` keys, with ``mesh_method`` and ``mesh_triangles``) and
    the plain walls' RMS to the true and to a fitted plane (``wall_rms_*``). Empty without
    a mesh; NaN values are left out."""
    if result.mesh is None or len(result.mesh.triangles) == 0:
        return {}
    gt_mesh = gt_mesh if gt_mesh is not None else scene.mesh()
    pts = mesh_points(result.mesh, 400_000, config["seed"])
    mm = metrics.reconstruction_metrics(pts, truth, config["tau_mm"] / 1000, gt_mesh=gt_mesh)
    m = {
        "mesh_method": result.mesh_method,
        "mesh_accuracy_mm": mm["accuracy_mm"],
        "mesh_accuracy_median_mm": mm["accuracy_median_mm"],
        "mesh_completeness_pct": mm["completeness_pct"],
        "mesh_fscore": mm["fscore"],
        "mesh_triangles": int(len(result.mesh.triangles)),
    } | _wall_rms(pts, scene, "")
    return {k: v for k, v in m.items() if not (isinstance(v, float) and np.isnan(v))}


#: the study's voxel size for the missing-data volume (REFERENCE: "at 5 cm voxels")
MISSING_VOXEL_M = 0.05


def _reachable_truth(scene, config: dict[str, Any], vfov_deg: float):
    """The room's ground-truth samples (``gt_samples``, ``seed``) a level camera of
    ``vfov_deg`` at the rig's height (``camera_height_m``) could see from anywhere a rover
    can stand (:func:`labkit.sim.truth.reachable_mask`, the twin sensor's range, minimum
    depth and grazing limit); cached per scene and set-up in this process."""
    key = (scene.name, int(config["gt_samples"]), int(config["seed"]),
           float(config["camera_height_m"]), round(float(vfov_deg), 3),
           float(config["depth_max_m"]))
    if key not in _REACHABLE:
        pts, nrm, _ = room_truth_samples(scene, config["gt_samples"], config["seed"])
        sensor = DepthSensorConfig()
        where = reachable_positions(scene, config["camera_height_m"])
        keep = reachable_mask(scene, pts, nrm, where, vfov_deg=vfov_deg,
                              depth_max_m=config["depth_max_m"], min_depth_m=sensor.min_z,
                              grazing_deg=sensor.grazing_angle_deg)
        _REACHABLE.clear()  # one set-up at a time: a study measures one scene
        _REACHABLE[key] = pts[keep]
    return _REACHABLE[key]


_REACHABLE: dict[tuple, np.ndarray] = {}


def coverage_metrics(result: scans.ScanResult, config: dict[str, Any], scene=None):
    """The study's missing-data measures of a room or mobile scan: ``missing_volume_pct``
    (:func:`labkit.metrics.missing_volume_pct` at 5 cm, no ground truth: the room's box from
    the scan's own cloud, the frames at their final poses), ``points_raw`` (every frame's
    valid depths within ``depth_max_m``, :func:`labkit.metrics.raw_points`) and, with a
    ``scene``, ``voxel_gap_reachable_pct`` (the 5 cm voxel gap on the surface a level camera
    at the rig's height could see from somewhere in the room, :func:`_reachable_truth`)."""
    depths = [f.depth for f in result.frames]
    intr = result.frames[0].intrinsics
    m = {
        "missing_volume_pct": metrics.missing_volume_pct(
            depths, result.poses, intr, voxel_m=MISSING_VOXEL_M,
            depth_max_m=config["depth_max_m"], points=result.cloud,
        ),
        "points_raw": metrics.raw_points(depths, config["depth_max_m"]),
    }
    if scene is not None:
        reach = _reachable_truth(scene, config, intr.vfov_deg)
        m["voxel_gap_reachable_pct"] = metrics.voxel_gap_pct(result.cloud, reach, MISSING_VOXEL_M)
    return m


def room_metrics(
    result: scans.ScanResult, scene, config: dict[str, Any], truth=None
) -> dict[str, Any]:
    """Room/mobile metrics: accuracy, completeness, F-score at 10 mm and 5 cm voxel gap of the
    cloud; accuracy, completeness and F-score of the mesh (``mesh_*``, with ``mesh_method``,
    :func:`room_mesh_metrics`); wall RMS on the mesh and the cloud (to the true and to a
    fitted plane)."""
    samples = (
        truth
        if truth is not None
        else room_truth_samples(scene, config["gt_samples"], config["seed"])[0]
    )
    tau = config["tau_mm"] / 1000
    gt_mesh = scene.mesh()
    m = metrics.reconstruction_metrics(result.cloud, samples, tau, gt_mesh=gt_mesh)
    m["voxel_gap_pct"] = metrics.voxel_gap_pct(result.cloud, samples, MISSING_VOXEL_M)
    m |= coverage_metrics(result, config, scene)
    m |= _wall_rms(result.cloud, scene, "cloud_")
    m |= room_mesh_metrics(result, scene, config, samples, gt_mesh)
    m["icp_accepted"] = int(sum(r.accepted for r in result.icp))
    m["icp_rejected"] = int(sum(not r.accepted for r in result.icp))
    return (
        {k: v for k, v in m.items() if not (isinstance(v, float) and np.isnan(v))}
        | _pose_errors(result)
        | _times(result)
    )


def mobile_metrics(
    result: scans.ScanResult, scene, config: dict[str, Any], truth=None
) -> dict[str, Any]:
    """Room metrics plus seams between stops, drift and how often ICP was invoked."""
    m = room_metrics(result, scene, config, truth)
    ex = result.extra
    stops = len(ex["final_base"])
    m["stops"] = stops
    m["icp_invoked_fraction"] = float(np.mean(ex["icp_invoked"][1:])) if stops > 1 else 0.0
    if ex["true_base"] is not None and stops > 1:
        true_xy = ex["true_base"][:, :2, 3]
        origin = true_xy[0]
        odo = ex["odometry_base"][:, :2, 3]
        fin = ex["final_base"][:, :2, 3]
        # a common origin: every estimate starts at the true start
        m["drift_odometry_mm_per_2m"] = metrics.drift_per_2m_mm(odo - odo[0] + origin, true_xy)
        m["drift_registered_mm_per_2m"] = metrics.drift_per_2m_mm(fin - fin[0] + origin, true_xy)
        m["drift_odometry_end_mm_per_2m"] = metrics.drift_per_2m_mm(
            odo - odo[0] + origin, true_xy, at_end=True
        )
        m["drift_registered_end_mm_per_2m"] = metrics.drift_per_2m_mm(
            fin - fin[0] + origin, true_xy, at_end=True
        )
    seams = []
    panos = result.clouds
    for w in scene.meta.get("plain_walls", []):
        n, off, bounds = plain_wall(scene, w)
        lo, hi = bounds
        for j in range(1, stops):
            a = metrics.as_points(panos[0])
            b = metrics.as_points(panos[j])
            a = a[np.all((a >= lo) & (a <= hi), axis=1)]
            b = b[np.all((b >= lo) & (b <= hi), axis=1)]
            g = metrics.seam_gap_mm(a, b, n, off, band_m=0.1)
            if np.isfinite(g):
                seams.append(g)
    if seams:
        m["seam_mm"] = float(np.median(seams))
    return m
