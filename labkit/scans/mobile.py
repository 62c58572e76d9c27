"""Experiment 3's procedure: hop and spin, panoramas placed by odometry and refined."""

from __future__ import annotations

import dataclasses
import functools
import math
from collections import deque
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from labkit.camera import Frame
from labkit.errors import ConfigError
from labkit.poses import invert
from labkit.progress import progress
from labkit.recon import fusion, registration
from labkit.scans.capture import _check_replayed, _replay_queue
from labkit.scans.clouds import _sector_voxels, view_clouds
from labkit.scans.panorama import Panorama, acquire_panorama, place_frames
from labkit.scans.params import (
    MobileScanParams,
)
from labkit.scans.results import ScanResult, Timer, _params, _result, _settle, _sim_time
from labkit.scans.surface import check_mesh_options, fuse_and_mesh

if TYPE_CHECKING:
    from labkit.devices.base import Camera, PanServo, Rig, Rover

# Mobile scan
# --------------------------------------------------------------------------------------------


def odometric_uncertainty_m(
    distance_m: float,
    *,
    drift_per_m: float,
    heading_sigma_deg: float,
    lever_arm_m: float,
    include_heading: bool = True,
) -> float:
    """1-sigma odometric uncertainty (metres) accumulated over ``distance_m`` of driving.

    Translation: ``drift_per_m * distance`` (the study's 3.5 cm per 2 m wheel drift). Heading:
    the IMU-assisted correction leaves up to 1.5 deg, a uniform error of sigma 0.87 deg,
    which displaces a wall ``lever_arm_m`` away by ``lever_arm_m * sigma``. The two add in
    quadrature; ``include_heading=False`` is the translation-only reading of the report.
    """
    t = drift_per_m * distance_m
    h = lever_arm_m * math.radians(heading_sigma_deg) if include_heading and distance_m > 0 else 0.0
    return float(math.hypot(t, h))


def _uncertainty(p: MobileScanParams, distance_m: float) -> float:
    """:func:`odometric_uncertainty_m` with the scan's uncertainty model."""
    return odometric_uncertainty_m(
        distance_m,
        drift_per_m=p.uncertainty_drift_per_m,
        heading_sigma_deg=p.uncertainty_heading_sigma_deg,
        lever_arm_m=p.uncertainty_lever_arm_m,
        include_heading=p.uncertainty_heading,
    )


def icp_levels(
    voxel_m: float, threshold_m: float, iterations: int, fine_levels: int, fine_iterations: int
):
    """Coarse-to-fine ICP levels ``(voxel_m, threshold_m, iterations)``: the given one, then
    ``fine_levels`` at half the voxel and 0.4 x the threshold each, ``fine_iterations`` each
    (5 cm / 0.1 m -> 2.5 cm / 4 cm -> 1.25 cm / 1.6 cm)."""
    levels = [(voxel_m, threshold_m, iterations)]
    for _ in range(fine_levels):
        v, t, _ = levels[-1]
        levels.append((v / 2, t * 0.4, fine_iterations))
    return levels


def acquire_stop(
    camera: Camera,
    servo: PanServo,
    rover: Rover,
    rig: Rig,
    stop: int,
    p: MobileScanParams,
    *,
    timer: Timer,
    queue: deque,
    view_offset: int,
    writer: Any = None,
) -> Panorama:
    """Stop ``stop`` of the mobile scan: drive ``hop_m`` (not before stop 0), read the
    odometry, pan (frames from ``queue`` first), unwind the cable, make the views' clouds,
    refine them by the yaw-only sector ICP about the pan axis (the pan head's own error:
    threshold 2 x ``icp_voxel_m``; each frame's ``meta["sector_correction"]`` is set) and
    merge them at ``voxel_m`` into the panorama's cloud."""
    if stop > 0:
        rover.forward(p.hop_m)
    T_odo = np.asarray(rover.odometry(), dtype=np.float64)
    T_true = np.asarray(rover.true_pose()) if hasattr(rover, "true_pose") else None
    mount = np.r_[getattr(rig, "mount_x_m", 0.0), getattr(rig, "mount_y_m", 0.0), 0.0, 1.0]
    refine = dict(
        threshold_m=2 * p.icp_voxel_m,
        max_iterations=p.sector_icp_iterations,
        min_fitness=p.sector_icp_min_fitness,
        max_correction_deg=p.sector_icp_max_correction_deg,
        against="previous",  # each sector against the one before it (the study's sector-to-sector)
        **_sector_voxels(p),
        yaw_pivot=(T_odo @ mount)[:3],
        close_loop=p.pan_stops * p.pan_step_deg >= 360.0 - 1e-6,
    )
    pano = acquire_panorama(
        camera,
        servo,
        rig,
        stops=p.pan_stops,
        step_deg=p.pan_step_deg,
        settle_s=p.settle_s,
        view_cloud=lambda frames: view_clouds(frames, p),
        refine=refine if p.sector_icp else None,
        timer=timer,
        T_world_base=T_odo,
        stop=stop,
        capture=dict(
            writer=writer,
            replay=queue,
            view_offset=view_offset,
            meta={"rover_stop": stop, "T_world_base": T_odo.tolist()},
        ),
        refine_stage="sector_icp",
        refine_label=f"stop {stop} sector",
    )
    servo.rotate(-p.pan_step_deg * (p.pan_stops - 1))  # unwind the cable
    _settle(servo, p.settle_s)
    pano.T_true_base = T_true
    if pano.view_icp:
        for T, f in zip(pano.view_corrections, pano.frames, strict=True):
            f.meta["sector_correction"] = T.tolist()
    with timer.stage("clouds"):
        if p.mesh_method == "tsdf":
            pano.cloud = fusion.downsample(fusion.merge_clouds(pano.clouds), p.registration_voxel_m)
        else:
            pano.cloud = fusion.merge_clouds(pano.clouds, p.voxel_m)
    return pano


@dataclasses.dataclass
class PanoramaRegistration:
    """What :func:`register_panoramas` decided.

    Attributes
    ----------
    corrections : (4, 4) world-frame correction per panorama from its gated ICP (identity
        where ICP was not invoked or was rejected)
    final_base : (4, 4) final ``T_world_base`` per panorama (after the pose graph, if any)
    icp : the ICP results of the invoked stops, in order
    invoked : per stop, whether its uncertainty exceeded the gate (stop 0 never)
    uncertainty_m : per stop, the odometric uncertainty accumulated from the start
    notes : rejected refinements and pose-graph edges
    """

    corrections: list[np.ndarray]
    final_base: list[np.ndarray]
    icp: list[registration.IcpResult]
    invoked: list[bool]
    uncertainty_m: list[float]
    notes: list[str]


def _yaw_gate(p: MobileScanParams) -> tuple[float, float]:
    """The panorama ICP's gate: the largest plausible yaw correction (3 sigma of the rover's
    heading and the pan servo's accumulated angle, which the sector ICP cannot see, plus
    ``icp_max_correction_margin_deg``) and the lever arm of the pan sigma (metres)."""
    yaw_sigma_deg = math.hypot(p.uncertainty_heading_sigma_deg, p.uncertainty_pan_sigma_deg)
    max_deg = 3 * yaw_sigma_deg + p.icp_max_correction_margin_deg
    pan_lever = p.uncertainty_lever_arm_m * math.radians(p.uncertainty_pan_sigma_deg)
    return max_deg, pan_lever


def register_panoramas(panoramas: Sequence[Panorama], p: MobileScanParams) -> PanoramaRegistration:
    """Place the panoramas of a mobile scan: no device, only their clouds and odometry.

    Each stop starts from the odometry carried by the last fix (the correction of the stop
    before it: odometry between stops is relative). A stop whose odometric uncertainty since
    the last accepted fix (:func:`odometric_uncertainty_m`) exceeds ``icp_gate_m`` is
    registered by coarse-to-fine point-to-plane ICP (:func:`icp_levels`) to the union of the
    stops before it, from there, gated by ``icp_min_fitness`` and a correction of at most
    3 sigma (:func:`_yaw_gate`); a rejected or skipped stop keeps the carried placement. With
    ``pose_graph``, more than two stops and an accepted ICP, a pose graph over the stops
    (:func:`stop_pose_graph`) gives the final base poses.
    """
    import open3d as o3d

    n = len(panoramas)
    odo = [pano.T_world_base for pano in panoramas]
    distance, uncertainty = 0.0, []
    for s in range(n):
        distance += p.hop_m if s > 0 else 0.0
        uncertainty.append(_uncertainty(p, distance))
    align = panorama_aligner(p)
    max_deg, pan_lever = _yaw_gate(p)
    corrections = [np.eye(4) for _ in range(n)]
    results: list[registration.IcpResult] = []
    invoked, notes = [False] * n, []
    since = 0.0
    for s in range(1, n):
        since += p.hop_m
        # odometry is relative: stop s starts where the last fix carries it (the previous
        # stop's world correction), so its uncertainty is the drift since that fix only
        corrections[s] = corrections[s - 1]
        sigma = _uncertainty(p, since)
        if sigma <= p.icp_gate_m:
            continue
        invoked[s] = True
        target = o3d.geometry.PointCloud()
        for j in range(s):
            target += o3d.geometry.PointCloud(panoramas[j].cloud).transform(corrections[j])
        res = align(
            panoramas[s].cloud,
            target,
            corrections[s],
            max_correction_m=3 * math.hypot(sigma, pan_lever),
            max_correction_deg=max_deg,
            label=f"stop {s}",
        )
        results.append(res)
        if res.accepted:
            corrections[s] = res.transformation
            since = 0.0
        else:
            notes.append(f"stop {s}: ICP rejected ({res.reason}); odometry kept")
    final = [corrections[s] @ odo[s] for s in range(n)]
    if p.pose_graph and n > 2 and any(r.accepted for r in results):
        final = stop_pose_graph(
            odo,
            [pano.cloud for pano in panoramas],
            corrections,
            uncertainty,
            align,
            max_correspondence_m=p.icp_threshold_m,
            max_correction_m=p.pose_graph_max_correction_m,
            max_correction_deg=max_deg,
            notes=notes,
        )
    return PanoramaRegistration(corrections, final, results, invoked, uncertainty, notes)


#: the most source points of one level of the study path's panorama ICP: point-to-plane
#: precision improves as the square root of them (on a noisy room corner, 10 k points of a
#: 1.25 cm level came within 0.6 mm and 0.03 deg of 49 k points' pose)
STUDY_ICP_SOURCE_POINTS = 50_000


def panorama_aligner(p: MobileScanParams) -> Callable[..., registration.IcpResult]:
    """The gated ICP that places one panorama's cloud on another's:
    ``align(source, target, init, *, max_correction_m, max_correction_deg, label)``.

    The study's path (``mesh_method="poisson"``): coarse-to-fine ICP (:func:`icp_levels`,
    :func:`labkit.recon.registration.refine_multiscale`): both clouds down-sampled again at each
    level, target normals estimated at each, the source thinned to at most
    :data:`STUDY_ICP_SOURCE_POINTS` points per level (without it the 1.25 cm level of a
    panorama, 0.65 M source points, was 85 % of the path's ICP time). labkit's (``"tsdf"``):
    the clouds come at ``registration_voxel_m`` with their normals; the source is
    down-sampled once to ``icp_voxel_m`` and the same thresholds are run on these two
    clouds, coarse to fine, each level stopping when converged
    (:func:`labkit.recon.registration.refine_schedule`), none finer than the target's point
    spacing; the fitness gate is the coarsest level's, as on the study's path.
    """
    levels = icp_levels(
        p.icp_voxel_m, p.icp_threshold_m, p.icp_iterations, p.icp_fine_levels, p.icp_fine_iterations
    )
    if p.mesh_method != "tsdf":
        return functools.partial(
            registration.refine_multiscale,
            levels=levels,
            min_fitness=p.icp_min_fitness,
            max_source_points=STUDY_ICP_SOURCE_POINTS,
        )
    schedule = [(max(thr, p.registration_voxel_m), iters) for _, thr, iters in levels]

    def align(source, target, init, **gate: Any) -> registration.IcpResult:
        return registration.refine_schedule(
            fusion.downsample(source, p.icp_voxel_m),
            fusion.downsample(target, p.registration_voxel_m),
            init,
            schedule=schedule,
            min_fitness=p.icp_min_fitness,
            fitness_level=0,
            information=True,
            **gate,
        )

    return align


def stop_pose_graph(
    odo_base: Sequence[np.ndarray],
    clouds: Sequence[Any],
    corrections: Sequence[np.ndarray],
    uncertainty: Sequence[float],
    align: Callable[..., registration.IcpResult],
    *,
    max_correspondence_m: float,
    max_correction_m: float,
    max_correction_deg: float,
    notes: list[str],
) -> list[np.ndarray]:
    """Pose graph over the stops: odometry edges between neighbours (information from the
    uncertainty of each hop and 1 deg of rotation), ICP edges (``align``:
    :func:`panorama_aligner`) between every pair of stops, the gate rejecting pairs that do
    not overlap (rejected ones noted in ``notes``); returns optimised ``T_world_base`` per
    stop. ``n (n - 1) / 2`` registrations: on a 10-stop mission they are most of the
    processing (11.4 of 15.1 s, measured 2026-12-19)."""
    import open3d as o3d

    n = len(odo_base)
    init = [corrections[s] @ odo_base[s] for s in range(n)]
    edges = []
    for s in range(1, n):
        T_rel = invert(odo_base[s - 1]) @ odo_base[s]
        sigma = max(uncertainty[s], 1e-3)
        info = np.diag([1 / math.radians(1.0) ** 2] * 3 + [1 / sigma**2] * 3)
        edges.append((s - 1, s, T_rel, info, False))
    for i in range(n):
        for j in range(i + 1, n):
            # panorama j in the frame of panorama i: points of j (world, odometry placement)
            # mapped by the current estimate
            src = o3d.geometry.PointCloud(clouds[j]).transform(init[j] @ invert(odo_base[j]))
            tgt = o3d.geometry.PointCloud(clouds[i]).transform(init[i] @ invert(odo_base[i]))
            res = align(
                src,
                tgt,
                np.eye(4),
                max_correction_m=max_correction_m,
                max_correction_deg=max_correction_deg,
                label=f"edge {i}-{j}",
            )
            if not res.accepted:
                notes.append(f"pose graph edge {i}-{j} rejected ({res.reason})")
                continue
            # T_world_base_j' = res.T @ init_j  ->  T_i_j = init_i^-1 @ res.T @ init_j
            T_ij = invert(init[i]) @ res.transformation @ init[j]
            edges.append((i, j, T_ij, res.information, True))
    return registration.pose_graph(init, edges, max_correspondence_m=max_correspondence_m)


def mobile_scan(
    camera: Camera,
    servo: PanServo,
    rover: Rover,
    rig: Rig,
    params: MobileScanParams | None = None,
    *,
    writer: Any = None,
    replay: Sequence[Frame] | None = None,
    **overrides: Any,
) -> ScanResult:
    """Hop and spin: ``stops`` panoramas ``hop_m`` apart, placed by odometry and refined by
    gated ICP, then a pose graph over the stops; the rover returns to the start.

    Parameters: :class:`labkit.scans.params.MobileScanParams` (values in
    ``experiments/mobile_scan.toml``; keywords override single ones). The stages:
    :func:`acquire_stop` per stop (devices), :func:`register_panoramas` (pure),
    :func:`place_frames`, :func:`fuse` and the mesh (:func:`scan_mesh`). The rover drives
    back after the last panorama, before the processing. ``writer`` / ``replay``: as
    :func:`capture_pan`.

    Returns
    -------
    ScanResult whose ``clouds`` are the panoramas at their final poses and whose ``extra``
    holds ``stop_of_frame``, ``odometry_base``, ``final_base``, ``true_base`` (or None),
    ``uncertainty_m``, ``icp_invoked`` and ``panoramas`` (the merged clouds, odometry
    placement)
    """
    p = _params(MobileScanParams, params, overrides)
    check_mesh_options(p.mesh_method, p.tsdf_voxel_m, p.tsdf_trunc_voxels)
    if p.stops < 1:
        raise ConfigError(f"stops={p.stops}: must be >= 1")
    timer = Timer()
    queue = _replay_queue(replay)
    panoramas: list[Panorama] = []
    for s in progress(range(p.stops), desc="stops", unit="stop"):
        offset = sum(len(pano.frames) for pano in panoramas)
        panoramas.append(
            acquire_stop(
                camera,
                servo,
                rover,
                rig,
                s,
                p,
                timer=timer,
                queue=queue,
                view_offset=offset,
                writer=writer,
            )
        )
    _check_replayed(queue, sum(len(pano.frames) for pano in panoramas))
    if p.return_to_start and p.stops > 1:
        rover.backward(p.hop_m * (p.stops - 1))
    with timer.stage("icp"):
        reg = register_panoramas(panoramas, p)
    poses, clouds = place_frames(panoramas, reg.final_base)
    frames = [f for pano in panoramas for f in pano.frames]
    fused, mesh = fuse_and_mesh(p, timer, clouds, frames, poses, poses[:, :3, 3])
    true_base = [pano.T_true_base for pano in panoramas]
    extra = {
        "stop_of_frame": np.array([pano.stop for pano in panoramas for _ in pano.frames]),
        "odometry_base": np.array([pano.T_world_base for pano in panoramas]),
        "final_base": np.array(reg.final_base),
        "true_base": None if any(t is None for t in true_base) else np.array(true_base),
        "uncertainty_m": np.array(reg.uncertainty_m),
        "icp_invoked": np.array(reg.invoked),
        "panoramas": [pano.cloud for pano in panoramas],
    }
    return _result(
        frames=frames,
        truths=[t for pano in panoramas for t in pano.truths],
        poses=poses,
        clouds=clouds,
        fused=fused,
        mesh=mesh,
        icp=reg.icp,
        notes=[n for pano in panoramas for n in pano.notes] + reg.notes,
        timer=timer,
        sim_time=_sim_time(servo, rover, camera),
        params=p,
        extra=extra,
        mesh_method=p.mesh_method,
    )
