"""The three scan procedures of Study A, written once against the device protocols.

- :func:`figure_scan`: the camera orbits a small object on a servo (fixed-angle fusion,
  crop, statistical outlier removal, optional ICP between neighbouring views, Poisson mesh,
  STL in millimetres);
- :func:`room_scan`: a 360 deg pan on the spot, pure-yaw placement, outlier removal, normals
  once after merging, optional sector-to-sector ICP;
- :func:`mobile_scan`: the rover hops 0.4 m and pans 12 x 30 deg at each stop; odometry places
  each panorama, gated point-to-plane ICP refines it when the accumulated odometric
  uncertainty exceeds 20 mm, and a pose graph over the stops keeps later stops from inheriting
  every earlier error; the rover returns to the start and the pan head unwinds.

Every stage is a plain function (capture, per-frame cloud, registration, fusion, meshing) that a
notebook cell can call and inspect. The room and mobile scans mesh by the study's screened
Poisson of the fused cloud (``mesh_method="poisson"``, the default) or by a TSDF volume of the
frames at their final poses (``"tsdf"``, :func:`tsdf_mesh`); :func:`remesh` meshes a finished
scan the other way without scanning again. The same calls drive the simulator
(:class:`labkit.devices.sim.SimRig`), a playback camera with emulated serial devices, or the
real rig: the procedures only use ``camera.capture()``, ``servo.rotate()``, ``servo.angle_deg``,
``rover.forward()/backward()/turn()/odometry()`` and the rig geometry (:mod:`labkit.rig`).
The ``run_*`` functions are the experiments behind ``python -m labkit run ...``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from labkit import fusion, registration
from labkit.camera import Frame, invert
from labkit.errors import ConfigError

__all__ = [
    "ScanResult",
    "Timer",
    "capture_pan",
    "figure_frame_cloud",
    "register_sequential",
    "figure_scan",
    "mesh_cloud",
    "MESH_METHODS",
    "check_mesh_options",
    "tsdf_mesh",
    "remesh",
    "room_scan",
    "odometric_uncertainty_m",
    "mobile_scan",
    "observable_samples",
    "room_truth_samples",
    "run_figure_scan",
    "run_room_scan",
    "run_mobile_scan",
]

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------------------------
# Results and timing
# --------------------------------------------------------------------------------------------


class Timer:
    """Wall-clock time per processing stage (seconds), accumulated over calls."""

    def __init__(self) -> None:
        self.times: dict[str, float] = {}

    @contextmanager
    def stage(self, name: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.times[name] = self.times.get(name, 0.0) + time.perf_counter() - t0

    @property
    def total(self) -> float:
        return float(sum(self.times.values()))


@dataclasses.dataclass
class ScanResult:
    """Everything a scan produced, stage by stage.

    Attributes
    ----------
    frames : captured frames, stamped with the pose the rig believed
    clouds : per-frame (or per-panorama) processed world-frame clouds, after refinement
    cloud : the fused cloud
    mesh : the mesh (None when meshing was off)
    mesh_method : what made ``mesh``: "poisson" or "tsdf" (None without a mesh)
    poses : (N, 4, 4) final ``T_world_cam`` per frame (after any refinement)
    believed_poses : (N, 4, 4) poses from the commanded angles / odometry
    true_poses : (N, 4, 4) or None, ground truth (simulator only)
    icp : list of :class:`labkit.registration.IcpResult` (empty without ICP)
    log : human-readable notes (rejected refinements, ...)
    timer : per-stage processing times
    time_acquisition_sim_s : simulated servo, settling and drive time (None on real hardware)
    extra : procedure-specific results (stop poses, uncertainties, ...)
    """

    frames: list[Frame]
    clouds: list[Any]
    cloud: Any
    mesh: Any
    poses: np.ndarray
    believed_poses: np.ndarray
    true_poses: np.ndarray | None
    icp: list[registration.IcpResult]
    log: list[str]
    timer: Timer
    time_acquisition_sim_s: float | None
    extra: dict[str, Any] = dataclasses.field(default_factory=dict)
    mesh_method: str | None = None


def _result(
    frames,
    truths,
    poses,
    clouds,
    fused,
    mesh,
    icp_results,
    notes,
    timer,
    sim_time,
    extra=None,
    mesh_method: str = "poisson",
) -> ScanResult:
    """Assemble a ScanResult; true poses only when every frame has ground truth."""
    believed = np.array([f.T_world_cam for f in frames])
    true = None
    if truths and all(g is not None for g in truths):
        true = np.array([g.T_world_cam for g in truths])
    return ScanResult(
        frames,
        clouds,
        fused,
        mesh,
        np.asarray(poses),
        believed,
        true,
        icp_results,
        notes,
        timer,
        sim_time,
        extra or {},
        mesh_method if mesh is not None else None,
    )


def _sim_time(*devices: Any) -> float | None:
    """Simulated time of the devices that keep one (max: they share one clock), else None."""
    times = [d.sim_time_s for d in devices if d is not None and hasattr(d, "sim_time_s")]
    return float(max(times)) if times else None


def _settle(servo: Any, settle_s: float) -> None:
    """Wait for the pan head to settle: real time on hardware; a simulated servo counts its
    settling time itself (``sim_time_s``)."""
    if settle_s > 0 and not hasattr(servo, "sim_time_s"):
        time.sleep(settle_s)


def _ground_truth(camera: Any):
    return camera.ground_truth() if hasattr(camera, "ground_truth") else None


# --------------------------------------------------------------------------------------------
# Capture
# --------------------------------------------------------------------------------------------


def capture_pan(
    camera: Any,
    servo: Any,
    rig: Any,
    *,
    stops: int,
    step_deg: float,
    settle_s: float = 1.0,
    T_world_base: np.ndarray | None = None,
    writer: Any = None,
    on_frame: Callable[[int, Frame], None] | None = None,
    replay: deque | None = None,
    view_offset: int = 0,
    meta: dict[str, Any] | None = None,
) -> tuple[list[Frame], list[Any]]:
    """Capture ``stops`` frames, turning the servo by ``step_deg`` between them.

    Each frame is stamped with the pose the rig believes: ``rig.camera_pose(servo.angle_deg,
    T_world_base)`` from the commanded angle (the camera's own pose is ignored, so a real
    camera, which knows nothing of the rig, works the same), and its meta records the
    commanded ``servo_angle_deg``, the pan ``stop`` ``k``, the scan's ``view`` index
    (``view_offset + k``) and ``meta``. With a ``writer`` (:class:`labkit.io.CaptureWriter`)
    every frame is on disk before the next move, so a fault loses no frame already taken.

    A resumed scan passes the frames it already took as ``replay`` (a deque, consumed from
    the left): the servo still moves, but each of those frames is taken from the queue
    (checked against the view and the commanded angle, and handed to
    ``camera.replay_capture`` where the camera has one, so that a simulated camera's state
    moves on as if it had captured it) instead of being captured and written again.

    Returns
    -------
    frames, ground_truths (None entries where the camera has no ground truth)
    """
    if stops < 1:
        raise ConfigError(f"stops={stops}: must be >= 1")
    frames, truths = [], []
    for k in range(stops):
        if k > 0:
            servo.rotate(step_deg)
            _settle(servo, settle_s)
        view = view_offset + k
        replayed = bool(replay)
        if replayed:
            frame = _replayed_frame(camera, replay.popleft(), view, servo.angle_deg)
        else:
            frame = camera.capture()
        frame.T_world_cam = rig.camera_pose(servo.angle_deg, T_world_base)
        frame.meta = {
            **frame.meta,
            "servo_angle_deg": float(servo.angle_deg),
            "stop": k,
            "view": view,
            **(meta or {}),
        }
        frames.append(frame)
        truths.append(_ground_truth(camera))
        if writer is not None and not replayed:
            writer.add(frame)
        if on_frame is not None:
            on_frame(k, frame)
    return frames, truths


def _replayed_frame(camera: Any, frame: Frame, view: int, angle_deg: float) -> Frame:
    """A frame of a resumed scan's capture session in place of view ``view``: checked to be
    that view at that commanded angle, and passed through ``camera.replay_capture``."""
    got_view = frame.meta.get("view")
    got_angle = frame.meta.get("servo_angle_deg")
    if got_view != view or got_angle is None or abs(float(got_angle) - angle_deg) > 1e-6:
        raise ConfigError(
            f"saved frame {view}: its meta says view {got_view} at {got_angle} deg, but the "
            f"resumed scan is at view {view}, {angle_deg:g} deg: the frames/ capture belongs "
            "to another scan. Fix: resume with the run's own config, or run again without "
            "--resume (--overwrite)"
        )
    if hasattr(camera, "replay_capture"):
        return camera.replay_capture(frame)
    return frame


def _replay_queue(replay: Sequence[Frame] | None) -> deque:
    """The frames a resumed scan takes from its capture session, as a queue."""
    return replay if isinstance(replay, deque) else deque(replay or ())


def _check_replayed(queue: deque, taken: int) -> None:
    """Refuse saved frames that the scan did not reach (a capture of a longer scan)."""
    if queue:
        raise ConfigError(
            f"the capture session holds {len(queue)} frames more than the {taken} this scan "
            "takes: it belongs to another scan. Fix: resume with the run's own config, or run "
            "again without --resume (--overwrite)"
        )


# --------------------------------------------------------------------------------------------
# Figure scan
# --------------------------------------------------------------------------------------------


def figure_frame_cloud(
    frame: Frame,
    *,
    crop_center: Sequence[float] = (0.0, 0.0, 0.1),
    crop_size: Sequence[float] = (0.26, 0.26, 0.2),
    normals_radius_m: float = 0.1,
    normals_max_nn: int = 30,
    sor_neighbors: int = 100,
    sor_std_ratio: float = 2.0,
    stride: int = 1,
):
    """One view of the figure scan: cloud with camera-oriented normals, world transform,
    crop to the object's box, statistical outlier removal (the study's per-frame steps)."""
    pcd = fusion.frame_cloud(
        frame, stride=stride, normals_radius=normals_radius_m, normals_max_nn=normals_max_nn
    )
    pcd = fusion.crop_box(pcd, crop_center, crop_size)
    return fusion.remove_outliers(pcd, sor_neighbors, sor_std_ratio)


def register_sequential(
    clouds: list[Any],
    *,
    threshold_m: float,
    max_iterations: int = 30,
    min_fitness: float = 0.3,
    max_correction_m: float | None = None,
    max_correction_deg: float | None = None,
    method: str = "point_to_plane",
    against: str = "accumulated",
    voxel_m: float | None = None,
    yaw_pivot: Sequence[float] | None = None,
    close_loop: bool = False,
) -> tuple[list[np.ndarray], list[registration.IcpResult]]:
    """Refine each cloud against its predecessors (gated ICP), in order.

    Cloud 0 stays put; cloud k is registered to the union of the already refined clouds
    0..k-1 (``against="accumulated"``) or to cloud k-1 only (``"previous"``, the study's
    sector-to-sector ICP). Rejected refinements leave the cloud where it was. With
    ``yaw_pivot`` each correction is restricted to a yaw about the vertical axis through that
    point (a pan head's only degree of freedom). With ``close_loop`` (a full 360 deg pan, so
    that the last view overlaps the first) and a ``yaw_pivot``, the last refined view is also
    registered to the first, and the yaw left over is spread linearly over the chain (view k
    gets ``k / (N - 1)`` of it), so the chain's drift does not pile up at its end. The loop
    result is appended to ``results`` last.

    Returns
    -------
    corrections : list of (4, 4) world-frame corrections ``T`` (apply as ``T @ T_world_cam``)
    results : the ICP result of clouds 1..N-1
    """
    import copy

    if against not in ("accumulated", "previous"):
        raise ConfigError(f"against={against!r}: use 'accumulated' or 'previous'")
    corrections = [np.eye(4)]
    results = []
    refined = [clouds[0]]
    for k in range(1, len(clouds)):
        if against == "accumulated":
            target = fusion.merge_clouds(refined)
        else:
            target = refined[-1]
        if voxel_m:
            target = target.voxel_down_sample(voxel_m)
        source = clouds[k].voxel_down_sample(voxel_m) if voxel_m else clouds[k]
        if not target.has_normals() and len(target.points):
            target.estimate_normals()
        res = registration.refine(
            source,
            target,
            np.eye(4),
            threshold_m=threshold_m,
            max_iterations=max_iterations,
            method=method,
            min_fitness=min_fitness,
            max_correction_m=max_correction_m,
            max_correction_deg=max_correction_deg,
            yaw_pivot=yaw_pivot,
            label=f"view {k}",
        )
        results.append(res)
        corrections.append(res.transformation)
        refined.append(copy.deepcopy(clouds[k]).transform(res.transformation))
    if close_loop and yaw_pivot is not None and len(clouds) > 2:
        source = refined[-1].voxel_down_sample(voxel_m) if voxel_m else refined[-1]
        target = refined[0].voxel_down_sample(voxel_m) if voxel_m else refined[0]
        if not target.has_normals() and len(target.points):
            target.estimate_normals()
        loop = registration.refine(
            source,
            target,
            np.eye(4),
            threshold_m=threshold_m,
            max_iterations=max_iterations,
            method=method,
            min_fitness=min_fitness,
            max_correction_deg=max_correction_deg,
            yaw_pivot=yaw_pivot,
            label="loop closure",
        )
        results.append(loop)
        if loop.accepted:
            R = loop.transformation[:3, :3]
            delta = math.atan2(R[1, 0], R[0, 0])
            from labkit.camera import rotation

            c = np.asarray(yaw_pivot, dtype=np.float64)
            n = len(clouds) - 1
            for k in range(1, len(clouds)):
                Rk = rotation((0.0, 0.0, 1.0), delta * k / n)
                Tk = np.eye(4)
                Tk[:3, :3] = Rk
                Tk[:3, 3] = c - Rk @ c
                corrections[k] = Tk @ corrections[k]
    return corrections, results


def _refine_views(clouds, enabled: bool, timer: Timer, what: str, **icp_kw):
    """Optional :func:`register_sequential` of per-view clouds, timed as the "icp" stage.

    Returns the (transformed) clouds, the corrections, the ICP results and a note per
    rejected refinement ("<what> k: ICP rejected (...)").
    """
    corrections = [np.eye(4)] * len(clouds)
    if not enabled or len(clouds) < 2:
        return clouds, corrections, [], []
    with timer.stage("icp"):
        corrections, results = register_sequential(clouds, **icp_kw)
    notes = [
        f"{what} {k}: ICP rejected ({r.reason})" for k, r in enumerate(results, 1) if not r.accepted
    ]
    clouds = [c.transform(T) for c, T in zip(clouds, corrections, strict=True)]
    return clouds, corrections, results, notes


def mesh_cloud(
    pcd,
    *,
    voxel_m: float,
    sor_neighbors: int,
    sor_std_ratio: float,
    depth: int,
    density_quantile: float,
    smooth_iterations: int,
    normals_radius_m: float = 0.1,
    normals_max_nn: int = 30,
    orient_towards: Sequence[float] | None = None,
):
    """The study's meshing stage: uniform down-sampling, another outlier pass, (re-)oriented
    normals, screened Poisson, trimming of low-density vertices, Laplacian smoothing."""
    import open3d as o3d

    from labkit.meshing import poisson_mesh

    down = pcd.voxel_down_sample(voxel_m) if voxel_m else pcd
    down = fusion.remove_outliers(down, sor_neighbors, sor_std_ratio)
    if not down.has_normals():
        down.estimate_normals(
            o3d.geometry.KDTreeSearchParamHybrid(normals_radius_m, normals_max_nn)
        )
        if orient_towards is not None:
            down.orient_normals_towards_camera_location(np.asarray(orient_towards, float))
    return poisson_mesh(
        down, depth=depth, density_quantile=density_quantile, smooth_iterations=smooth_iterations
    )


#: What a room or mobile scan's mesh can be made by: the study's screened Poisson of the fused
#: cloud, or a truncated signed distance volume of the frames at their final poses.
MESH_METHODS = ("poisson", "tsdf")


def check_mesh_options(
    mesh_method: str, tsdf_voxel_m: float = 0.02, tsdf_trunc_voxels: float = 4.0
) -> str:
    """``mesh_method`` when it and the TSDF settings are valid, else a ConfigError naming the
    key and what it may be (before a scan starts, not after its acquisition)."""
    if mesh_method not in MESH_METHODS:
        raise ConfigError(
            f"mesh_method={mesh_method!r}: use 'poisson' (the study's screened Poisson of the "
            "fused cloud) or 'tsdf' (a TSDF volume of the frames at their final poses)"
        )
    if not (isinstance(tsdf_voxel_m, int | float) and 0 < tsdf_voxel_m <= 0.5):
        raise ConfigError(f"tsdf_voxel_m={tsdf_voxel_m!r}: a voxel edge in metres, in (0, 0.5]")
    if not (isinstance(tsdf_trunc_voxels, int | float) and tsdf_trunc_voxels >= 1):
        raise ConfigError(f"tsdf_trunc_voxels={tsdf_trunc_voxels!r}: must be >= 1 voxel")
    return mesh_method


def tsdf_mesh(
    frames: Sequence[Frame],
    poses: np.ndarray,
    *,
    voxel_m: float = 0.02,
    trunc_voxels: float = 4.0,
    depth_max_m: float = 6.0,
    min_observations: int = 1,
    device: str | None = "auto",
):
    """Integrate every frame at its final world pose into a :class:`labkit.fusion.TsdfVolume`
    (depth beyond ``depth_max_m`` left out) and extract the mesh once.

    Parameters
    ----------
    frames : the captured frames (their own ``T_world_cam`` is ignored)
    poses : (N, 4, 4) float, ``T_world_cam`` per frame after every refinement
    voxel_m : float, metres; trunc_voxels : truncation distance in voxels

    Returns
    -------
    open3d.geometry.TriangleMesh (metres, world frame) with vertex colours and normals
    """
    poses = np.asarray(poses, dtype=np.float64)
    if poses.shape != (len(frames), 4, 4):
        raise ConfigError(f"tsdf_mesh: poses {poses.shape} for {len(frames)} frames")
    volume = fusion.TsdfVolume(
        voxel_m, trunc_voxels=trunc_voxels, depth_max_m=depth_max_m, device=device
    )
    for frame, T in zip(frames, poses, strict=True):
        volume.integrate(frame, T)
    return volume.mesh(min_observations=min_observations)


def _scan_mesh(enabled: bool, method: str, timer: Timer, fused, frames, poses, poisson, tsdf):
    """A scan's mesh, timed as its "mesh" stage (None when ``enabled`` is false): Poisson of
    the fused cloud (``poisson``: :func:`labkit.meshing.poisson_mesh` keywords) or the TSDF of
    the frames at ``poses`` (``tsdf``: :func:`tsdf_mesh` keywords)."""
    if not enabled:
        return None
    from labkit.meshing import poisson_mesh

    with timer.stage("mesh"):
        if method == "tsdf":
            return tsdf_mesh(frames, poses, **tsdf)
        return poisson_mesh(fused, **poisson)


def remesh(
    result: ScanResult,
    mesh_method: str,
    *,
    poisson_depth: int = 9,
    density_quantile: float = 0.02,
    smooth_iterations: int = 3,
    tsdf_voxel_m: float = 0.02,
    tsdf_trunc_voxels: float = 4.0,
    depth_max_m: float = 6.0,
) -> ScanResult:
    """The same room or mobile scan meshed by ``mesh_method``, without scanning again.

    Poisson meshes the fused cloud (``result.cloud``, as the scan does); the TSDF integrates
    ``result.frames`` at ``result.poses`` (the final poses). Returns a copy of ``result``
    with the new mesh, ``mesh_method`` and "mesh" time; everything else is shared.
    """
    check_mesh_options(mesh_method, tsdf_voxel_m, tsdf_trunc_voxels)
    timer = Timer()
    timer.times = {k: v for k, v in result.timer.times.items() if k != "mesh"}
    mesh = _scan_mesh(
        True,
        mesh_method,
        timer,
        result.cloud,
        result.frames,
        result.poses,
        poisson=dict(
            depth=poisson_depth,
            density_quantile=density_quantile,
            smooth_iterations=smooth_iterations,
        ),
        tsdf=dict(voxel_m=tsdf_voxel_m, trunc_voxels=tsdf_trunc_voxels, depth_max_m=depth_max_m),
    )
    return dataclasses.replace(result, mesh=mesh, mesh_method=mesh_method, timer=timer)


def figure_scan(
    camera: Any,
    servo: Any,
    rig: Any,
    *,
    stops: int = 6,
    settle_s: float = 1.0,
    crop_center: Sequence[float] = (0.0, 0.0, 0.1),
    crop_size: Sequence[float] = (0.26, 0.26, 0.2),
    normals_radius_m: float = 0.1,
    normals_max_nn: int = 30,
    sor_neighbors: int = 100,
    sor_std_ratio: float = 2.0,
    stride: int = 1,
    icp: bool = False,
    icp_threshold_m: float = 0.005,
    icp_max_iterations: int = 30,
    icp_min_fitness: float = 0.3,
    icp_max_correction_m: float = 0.02,
    icp_max_correction_deg: float = 5.0,
    mesh: bool = True,
    mesh_voxel_m: float = 0.002,
    poisson_depth: int = 8,
    density_quantile: float = 0.02,
    smooth_iterations: int = 5,
    writer: Any = None,
    replay: Sequence[Frame] | None = None,
) -> ScanResult:
    """The figure (object) scan: ``stops`` views at ``360 / stops`` deg around the object.

    Parameters mirror Study A: the rig geometry (radius 0.375 m, eccentricity 35 mm, height
    0.165 m, digital angle = 360 - servo angle) lives in ``rig``
    (:class:`labkit.rig.TurntableRig`); 1 s settling; normals by hybrid search (0.1 m, 30);
    crop box 0.26 x 0.26 x 0.2 m; statistical outlier removal (100 neighbours, 2.0 sigma);
    optional ICP of each view against the views before it (gated by ``icp_min_fitness`` and
    the largest plausible correction); Poisson (octree ``poisson_depth``) with density
    trimming and ``smooth_iterations`` of Laplacian smoothing. ``writer`` keeps every new
    frame in a capture session; ``replay`` holds the frames a resumed scan already took
    (:func:`capture_pan`).
    """
    timer = Timer()
    queue = _replay_queue(replay)
    frames, truths = capture_pan(
        camera,
        servo,
        rig,
        stops=stops,
        step_deg=360.0 / stops,
        settle_s=settle_s,
        writer=writer,
        replay=queue,
    )
    _check_replayed(queue, len(frames))
    with timer.stage("clouds"):
        clouds = [
            figure_frame_cloud(
                f,
                crop_center=crop_center,
                crop_size=crop_size,
                normals_radius_m=normals_radius_m,
                normals_max_nn=normals_max_nn,
                sor_neighbors=sor_neighbors,
                sor_std_ratio=sor_std_ratio,
                stride=stride,
            )
            for f in frames
        ]
    clouds, corrections, icp_results, notes = _refine_views(
        clouds,
        icp,
        timer,
        "view",
        threshold_m=icp_threshold_m,
        max_iterations=icp_max_iterations,
        min_fitness=icp_min_fitness,
        max_correction_m=icp_max_correction_m,
        max_correction_deg=icp_max_correction_deg,
    )
    with timer.stage("fusion"):
        fused = fusion.merge_clouds(clouds)
    mesh_out = None
    if mesh and len(fused.points) >= 100:
        with timer.stage("mesh"):
            mesh_out = mesh_cloud(
                fused,
                voxel_m=mesh_voxel_m,
                sor_neighbors=sor_neighbors,
                sor_std_ratio=sor_std_ratio,
                depth=poisson_depth,
                density_quantile=density_quantile,
                smooth_iterations=smooth_iterations,
            )
    poses = np.array([T @ f.T_world_cam for T, f in zip(corrections, frames, strict=True)])
    return _result(
        frames,
        truths,
        poses,
        clouds,
        fused,
        mesh_out,
        icp_results,
        notes,
        timer,
        _sim_time(servo, camera),
    )


# --------------------------------------------------------------------------------------------
# Room scan
# --------------------------------------------------------------------------------------------


def _pan_clouds(
    frames: list[Frame],
    *,
    voxel_m: float,
    depth_max_m: float,
    stride: int,
    sor_neighbors: int,
    sor_std_ratio: float,
) -> list[Any]:
    """Per-frame world clouds without normals (the room scan estimates them after merging)."""
    out = []
    for f in frames:
        pcd = f.to_pointcloud(stride=stride, depth_max=depth_max_m)
        if voxel_m:
            pcd = pcd.voxel_down_sample(voxel_m)
        out.append(fusion.remove_outliers(pcd, sor_neighbors, sor_std_ratio))
    return out


def room_scan(
    camera: Any,
    servo: Any,
    rig: Any,
    *,
    step_deg: float = 20.0,
    settle_s: float = 1.0,
    depth_max_m: float = 6.0,
    stride: int = 1,
    voxel_m: float = 0.01,
    sor_neighbors: int = 50,
    sor_std_ratio: float = 1.5,
    normals_radius_m: float = 0.1,
    normals_max_nn: int = 30,
    icp: bool = False,
    icp_voxel_m: float = 0.05,
    icp_iterations: int = 20,
    icp_min_fitness: float = 0.3,
    icp_max_correction_m: float = 0.05,
    icp_max_correction_deg: float = 5.0,
    icp_against: str = "previous",
    icp_close_loop: bool = True,
    mesh: bool = True,
    mesh_method: str = "poisson",
    poisson_depth: int = 9,
    density_quantile: float = 0.02,
    smooth_iterations: int = 3,
    tsdf_voxel_m: float = 0.02,
    tsdf_trunc_voxels: float = 4.0,
    T_world_base: np.ndarray | None = None,
    writer: Any = None,
    replay: Sequence[Frame] | None = None,
) -> ScanResult:
    """The room scan: a full 360 deg pan at ``step_deg`` (10, 20 or 30 deg), pure yaw placement.

    Depth is truncated at ``depth_max_m`` (6 m); each view is voxel down-sampled and cleaned
    by statistical outlier removal retuned for sparse wall-scale data (the report gives both 2
    and 50 neighbours with 1.5 sigma: 50 is the default); normals are estimated once after
    merging, oriented towards the pan axis. Optional sector-to-sector ICP: point-to-plane,
    threshold ``2 x icp_voxel_m`` (0.1 m), ``icp_iterations`` (20), each sector against the one
    before (``icp_against="previous"``, the study's; ``"accumulated"`` registers each sector
    to all sectors before it), restricted to a yaw about the pan axis (the only way a pan head
    can be wrong) and gated; with ``icp_close_loop`` the last sector is also registered to the
    first and the residual yaw spread over the chain. The mesh: the study's screened Poisson of
    the fused cloud (``mesh_method="poisson"``) or a TSDF volume (``tsdf_voxel_m``,
    ``tsdf_trunc_voxels``) of the frames at their final poses (``"tsdf"``). ``writer`` keeps
    every new frame in a capture session; ``replay`` holds the frames a resumed scan already
    took (:func:`capture_pan`).
    """
    check_mesh_options(mesh_method, tsdf_voxel_m, tsdf_trunc_voxels)
    if not 0 < step_deg <= 180:
        raise ConfigError(f"step_deg={step_deg}: must be in (0, 180]")
    stops = int(round(360.0 / step_deg))
    if abs(stops * step_deg - 360.0) > 1e-6:
        raise ConfigError(f"step_deg={step_deg} does not divide 360 deg")
    timer = Timer()
    queue = _replay_queue(replay)
    frames, truths = capture_pan(
        camera,
        servo,
        rig,
        stops=stops,
        step_deg=step_deg,
        settle_s=settle_s,
        T_world_base=T_world_base,
        writer=writer,
        replay=queue,
    )
    _check_replayed(queue, len(frames))
    # the pan axis passes through the base origin (the rig's radius offset turns about it)
    base = np.eye(4) if T_world_base is None else np.asarray(T_world_base)
    pan_axis = base[:3, 3]
    with timer.stage("clouds"):
        clouds = _pan_clouds(
            frames,
            voxel_m=voxel_m,
            depth_max_m=depth_max_m,
            stride=stride,
            sor_neighbors=sor_neighbors,
            sor_std_ratio=sor_std_ratio,
        )
    clouds, corrections, icp_results, notes = _refine_views(
        clouds,
        icp,
        timer,
        "sector",
        threshold_m=2 * icp_voxel_m,
        max_iterations=icp_iterations,
        min_fitness=icp_min_fitness,
        max_correction_m=icp_max_correction_m,
        max_correction_deg=icp_max_correction_deg,
        against=icp_against,
        voxel_m=icp_voxel_m,
        yaw_pivot=pan_axis,
        close_loop=icp_close_loop,
    )
    centre = np.asarray(frames[0].T_world_cam)[:3, 3]
    with timer.stage("fusion"):
        fused = _merge_with_normals(clouds, voxel_m, normals_radius_m, normals_max_nn, [centre])
    poses = np.array([T @ f.T_world_cam for T, f in zip(corrections, frames, strict=True)])
    mesh_out = _scan_mesh(
        mesh,
        mesh_method,
        timer,
        fused,
        frames,
        poses,
        dict(
            depth=poisson_depth,
            density_quantile=density_quantile,
            smooth_iterations=smooth_iterations,
        ),
        dict(voxel_m=tsdf_voxel_m, trunc_voxels=tsdf_trunc_voxels, depth_max_m=depth_max_m),
    )
    return _result(
        frames,
        truths,
        poses,
        clouds,
        fused,
        mesh_out,
        icp_results,
        notes,
        timer,
        _sim_time(servo, camera),
        mesh_method=mesh_method,
    )


def _merge_with_normals(clouds, voxel_m, normals_radius_m, normals_max_nn, viewpoints):
    """Merge clouds, down-sample, estimate normals once, orient them towards the nearest of
    the scan positions (the room is seen from inside)."""
    import open3d as o3d
    from scipy.spatial import cKDTree

    fused = fusion.merge_clouds(clouds, voxel_m)
    fused.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(normals_radius_m, normals_max_nn))
    pts = np.asarray(fused.points)
    n = np.asarray(fused.normals)
    vp = np.asarray(viewpoints, dtype=np.float64).reshape(-1, 3)
    _, idx = cKDTree(vp).query(pts)
    flip = np.einsum("ij,ij->i", n, vp[idx] - pts) < 0
    n[flip] *= -1
    fused.normals = o3d.utility.Vector3dVector(n)
    return fused


# --------------------------------------------------------------------------------------------
# Mobile scan
# --------------------------------------------------------------------------------------------


def odometric_uncertainty_m(
    distance_m: float,
    *,
    drift_per_m: float = 0.0175,
    heading_sigma_deg: float = 0.87,
    lever_arm_m: float = 1.5,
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


def mobile_scan(
    camera: Any,
    servo: Any,
    rover: Any,
    rig: Any,
    *,
    stops: int = 2,
    hop_m: float = 0.40,
    pan_stops: int = 12,
    pan_step_deg: float = 30.0,
    settle_s: float = 1.0,
    depth_max_m: float = 6.0,
    stride: int = 1,
    voxel_m: float = 0.01,
    sor_neighbors: int = 50,
    sor_std_ratio: float = 1.5,
    normals_radius_m: float = 0.1,
    normals_max_nn: int = 30,
    icp_gate_m: float = 0.020,
    icp_threshold_m: float = 0.1,
    icp_iterations: int = 50,
    icp_voxel_m: float = 0.05,
    icp_min_fitness: float = 0.5,
    icp_fine_levels: int = 2,
    sector_icp: bool = True,
    sector_icp_iterations: int = 20,
    sector_icp_max_correction_deg: float = 8.0,
    uncertainty_drift_per_m: float = 0.0175,
    uncertainty_heading_sigma_deg: float = 0.87,
    uncertainty_pan_sigma_deg: float = 2.0,
    uncertainty_lever_arm_m: float = 1.5,
    uncertainty_heading: bool = True,
    pose_graph: bool = True,
    return_to_start: bool = True,
    mesh: bool = True,
    mesh_method: str = "poisson",
    poisson_depth: int = 9,
    density_quantile: float = 0.02,
    smooth_iterations: int = 3,
    tsdf_voxel_m: float = 0.02,
    tsdf_trunc_voxels: float = 4.0,
    writer: Any = None,
    replay: Sequence[Frame] | None = None,
) -> ScanResult:
    """Hop and spin: ``stops`` panoramas ``hop_m`` apart along the rover's heading.

    At each stop the pan head sweeps ``pan_stops`` x ``pan_step_deg`` and unwinds. The
    panorama is placed by the rover's odometry (the rig's 35 mm bracket offset included in
    ``rig``, :class:`labkit.rig.RoverPanRig`). When the odometric uncertainty accumulated
    since the last registered stop exceeds ``icp_gate_m`` (20 mm), the panorama is refined
    (coarse to fine, ``icp_fine_levels`` below the study's level)
    by point-to-plane ICP (``icp_threshold_m`` 0.1 m, ``icp_iterations`` 50) against the map
    so far, gated by fitness and by 3 sigma of that uncertainty. With ``pose_graph`` the stop
    poses are then optimised over odometry edges and every accepted ICP edge, so that a
    later stop registered against stop 0 does not inherit the errors in between. Finally
    the rover drives back to the start. The mesh: the study's Poisson of the fused cloud
    (``mesh_method="poisson"``) or a TSDF volume (``tsdf_voxel_m``, ``tsdf_trunc_voxels``) of
    every frame at its final pose (``"tsdf"``). ``writer`` keeps every new frame in a
    capture session (meta: ``rover_stop`` and its odometry ``T_world_base``); ``replay`` holds
    the frames a resumed scan already took (:func:`capture_pan`).
    """
    import open3d as o3d

    check_mesh_options(mesh_method, tsdf_voxel_m, tsdf_trunc_voxels)
    if stops < 1:
        raise ConfigError(f"stops={stops}: must be >= 1")
    timer = Timer()
    notes: list[str] = []
    frames: list[Frame] = []
    truths: list[Any] = []
    stop_of_frame: list[int] = []
    odo_base: list[np.ndarray] = []
    true_base: list[np.ndarray | None] = []
    panos: list[Any] = []
    pano_frames: list[list[int]] = []
    uncertainty: list[float] = []
    sector_corr: list[np.ndarray] = []
    since_fix = 0.0
    queue = _replay_queue(replay)
    pan = dict(stops=pan_stops, step_deg=pan_step_deg, settle_s=settle_s, writer=writer)
    for s in range(stops):
        since_fix += hop_m if s > 0 else 0.0
        T_odo, T_true, f_s, t_s = _capture_stop(
            camera, servo, rover, rig, s, hop_m, pan, queue, len(frames)
        )
        odo_base.append(T_odo)
        true_base.append(T_true)
        idx = list(range(len(frames), len(frames) + len(f_s)))
        frames += f_s
        truths += t_s
        stop_of_frame += [s] * len(f_s)
        pano_frames.append(idx)
        with timer.stage("clouds"):
            cl = _pan_clouds(
                f_s,
                voxel_m=voxel_m,
                depth_max_m=depth_max_m,
                stride=stride,
                sor_neighbors=sor_neighbors,
                sor_std_ratio=sor_std_ratio,
            )
        if sector_icp and len(cl) > 1:
            # the pan head's own error first: yaw-only sector-to-sector ICP about the pan axis
            with timer.stage("sector_icp"):
                corr, res_s = _sector_refine(
                    cl,
                    f_s,
                    rig,
                    T_odo,
                    icp_voxel_m,
                    sector_icp_iterations,
                    sector_icp_max_correction_deg,
                    close_loop=pan_stops * pan_step_deg >= 360.0 - 1e-6,
                )
                sector_corr += corr
                notes += [
                    f"stop {s} sector {j}: ICP rejected ({r.reason})"
                    for j, r in enumerate(res_s, 1)
                    if not r.accepted
                ]
        else:
            sector_corr += [np.eye(4)] * len(cl)
        with timer.stage("clouds"):
            panos.append(fusion.merge_clouds(cl, voxel_m))
        uncertainty.append(
            odometric_uncertainty_m(
                since_fix,
                drift_per_m=uncertainty_drift_per_m,
                heading_sigma_deg=uncertainty_heading_sigma_deg,
                lever_arm_m=uncertainty_lever_arm_m,
                include_heading=uncertainty_heading,
            )
        )

    # registration of the panoramas (after acquisition: the same decisions, one place): the
    # study's ICP (0.1 m, 50 iterations on 5 cm voxels), then finer levels
    levels = _icp_levels(icp_voxel_m, icp_threshold_m, icp_iterations, icp_fine_levels)
    # gates: 3 sigma of the yaw a panorama can be off (rover heading and the pan servo's own
    # accumulated angle, which the sector ICP cannot see) and of the position it implies
    yaw_sigma_deg = math.hypot(uncertainty_heading_sigma_deg, uncertainty_pan_sigma_deg)
    max_deg = 3 * yaw_sigma_deg + 1.0
    pan_lever = uncertainty_lever_arm_m * math.radians(uncertainty_pan_sigma_deg)
    corrections = [np.eye(4) for _ in range(stops)]
    icp_results: list[registration.IcpResult] = []
    icp_invoked = [False] * stops
    since = 0.0
    with timer.stage("icp"):
        for s in range(1, stops):
            since += hop_m
            sigma = odometric_uncertainty_m(
                since,
                drift_per_m=uncertainty_drift_per_m,
                heading_sigma_deg=uncertainty_heading_sigma_deg,
                lever_arm_m=uncertainty_lever_arm_m,
                include_heading=uncertainty_heading,
            )
            if sigma <= icp_gate_m:
                continue
            icp_invoked[s] = True
            target = o3d.geometry.PointCloud()
            for j in range(s):
                target += o3d.geometry.PointCloud(panos[j]).transform(corrections[j])
            res = registration.refine_multiscale(
                panos[s],
                target,
                np.eye(4),
                levels=levels,
                min_fitness=icp_min_fitness,
                max_correction_m=3 * math.hypot(sigma, pan_lever),
                max_correction_deg=max_deg,
                label=f"stop {s}",
            )
            icp_results.append(res)
            if res.accepted:
                corrections[s] = res.transformation
                since = 0.0
            else:
                notes.append(f"stop {s}: ICP rejected ({res.reason}); odometry kept")
    _check_replayed(queue, len(frames))
    base_final = [corrections[s] @ odo_base[s] for s in range(stops)]
    if pose_graph and stops > 2 and any(r.accepted for r in icp_results):
        with timer.stage("pose_graph"):
            base_final = _stop_pose_graph(
                odo_base,
                panos,
                corrections,
                uncertainty,
                levels,
                icp_min_fitness,
                notes,
                max_deg,
            )
    # re-place every frame with its stop's final base pose
    poses = []
    for k, f in enumerate(frames):
        s = stop_of_frame[k]
        T_base_cam = invert(odo_base[s]) @ sector_corr[k] @ f.T_world_cam
        poses.append(base_final[s] @ T_base_cam)
    poses = np.array(poses)
    clouds = [
        o3d.geometry.PointCloud(p).transform(base_final[s] @ invert(odo_base[s]))
        for s, p in enumerate(panos)
    ]
    with timer.stage("fusion"):
        viewpoints = [T[:3, 3] for T in poses]
        fused = _merge_with_normals(clouds, voxel_m, normals_radius_m, normals_max_nn, viewpoints)
    if return_to_start and stops > 1:
        rover.backward(hop_m * (stops - 1))
    mesh_out = _scan_mesh(
        mesh,
        mesh_method,
        timer,
        fused,
        frames,
        poses,
        dict(
            depth=poisson_depth,
            density_quantile=density_quantile,
            smooth_iterations=smooth_iterations,
        ),
        dict(voxel_m=tsdf_voxel_m, trunc_voxels=tsdf_trunc_voxels, depth_max_m=depth_max_m),
    )
    extra = {
        "stop_of_frame": np.array(stop_of_frame),
        "odometry_base": np.array(odo_base),
        "final_base": np.array(base_final),
        "true_base": None if any(t is None for t in true_base) else np.array(true_base),
        "uncertainty_m": np.array(uncertainty),
        "icp_invoked": np.array(icp_invoked),
        "panoramas": panos,
    }
    return _result(
        frames,
        truths,
        poses,
        clouds,
        fused,
        mesh_out,
        icp_results,
        notes,
        timer,
        _sim_time(servo, rover, camera),
        extra,
        mesh_method,
    )


def _capture_stop(camera, servo, rover, rig, s, hop_m, pan, queue, view_offset):
    """Stop ``s`` of the mobile scan: drive ``hop_m`` (not before stop 0), read the odometry,
    pan (:func:`capture_pan` with ``pan``'s keywords, frames from ``queue`` first) and
    unwind the cable.

    Returns
    -------
    T_odo : (4, 4) odometry base pose; T_true : true base pose or None; frames; ground truths
    """
    if s > 0:
        rover.forward(hop_m)
    T_odo = np.asarray(rover.odometry(), dtype=np.float64)
    T_true = np.asarray(rover.true_pose()) if hasattr(rover, "true_pose") else None
    frames, truths = capture_pan(
        camera,
        servo,
        rig,
        T_world_base=T_odo,
        replay=queue,
        view_offset=view_offset,
        meta={"rover_stop": s, "T_world_base": T_odo.tolist()},
        **pan,
    )
    servo.rotate(-pan["step_deg"] * (pan["stops"] - 1))  # unwind the cable
    _settle(servo, pan["settle_s"])
    return T_odo, T_true, frames, truths


def _sector_refine(
    clouds, frames, rig, T_world_base, voxel_m, iterations, max_correction_deg, close_loop
):
    """Yaw-only sector-to-sector ICP of one panorama about its pan axis (the pan head's own
    error): threshold 2 x ``voxel_m``, fitness 0.3, at most ``max_correction_deg``. The
    clouds are transformed in place and each frame's ``meta["sector_correction"]`` set.

    Returns
    -------
    corrections : list of (4, 4) world-frame corrections; results : the ICP results
    """
    mount = np.r_[getattr(rig, "mount_x_m", 0.0), getattr(rig, "mount_y_m", 0.0), 0.0, 1.0]
    corr, results = register_sequential(
        clouds,
        threshold_m=2 * voxel_m,
        max_iterations=iterations,
        min_fitness=0.3,
        max_correction_deg=max_correction_deg,
        against="previous",
        voxel_m=voxel_m,
        yaw_pivot=(T_world_base @ mount)[:3],
        close_loop=close_loop,
    )
    for j, (T, f) in enumerate(zip(corr, frames, strict=True)):
        f.meta["sector_correction"] = T.tolist()
        clouds[j] = clouds[j].transform(T)
    return corr, results


def _icp_levels(voxel_m: float, threshold_m: float, iterations: int, fine_levels: int):
    """Coarse-to-fine ICP levels: the given one, then ``fine_levels`` at half the voxel and
    0.4 x the threshold each (5 cm / 0.1 m -> 2.5 cm / 4 cm -> 1.25 cm / 1.6 cm)."""
    levels = [(voxel_m, threshold_m, iterations)]
    for _ in range(fine_levels):
        v, t, _ = levels[-1]
        levels.append((v / 2, t * 0.4, 30))
    return levels


def _stop_pose_graph(
    odo_base,
    panos,
    corrections,
    uncertainty,
    levels,
    min_fitness,
    notes,
    max_correction_deg: float = 5.0,
):
    """Pose graph over the stops: odometry edges between neighbours, ICP edges between every
    pair of stops that overlap; returns optimised ``T_world_base`` per stop."""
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
            src = o3d.geometry.PointCloud(panos[j]).transform(init[j] @ invert(odo_base[j]))
            tgt = o3d.geometry.PointCloud(panos[i]).transform(init[i] @ invert(odo_base[i]))
            res = registration.refine_multiscale(
                src,
                tgt,
                np.eye(4),
                levels=levels,
                min_fitness=min_fitness,
                max_correction_m=0.1,
                max_correction_deg=max_correction_deg,
                label=f"edge {i}-{j}",
            )
            if not res.accepted:
                notes.append(f"pose graph edge {i}-{j} rejected ({res.reason})")
                continue
            # T_world_base_j' = res.T @ init_j  ->  T_i_j = init_i^-1 @ res.T @ init_j
            T_ij = invert(init[i]) @ res.transformation @ init[j]
            edges.append((i, j, T_ij, res.information, True))
    return registration.pose_graph(init, edges, max_correspondence_m=levels[0][1])


# --------------------------------------------------------------------------------------------
# Ground truth for the metrics
# --------------------------------------------------------------------------------------------


def observable_samples(
    scene,
    viewpoints: np.ndarray,
    n: int = 200_000,
    seed: int = 0,
    object_ids: Sequence[int] | None = None,
    max_range_m: float = 10.0,
):
    """Ground-truth surface samples that at least one of ``viewpoints`` can see.

    A sample counts when its face points towards a viewpoint and the segment between them is
    not blocked. For the figure scan the viewpoints are a dense orbit of the rig, so that
    completeness measures what the rig could have captured (the inside of a closed cup or
    the face resting on the plinth cannot be seen from anywhere on the circle).
    """
    pts, nrm, ids = scene.sample_surface(n, np.random.default_rng(seed), object_ids)
    vp = np.asarray(viewpoints, dtype=np.float64).reshape(-1, 3)
    seen = np.zeros(len(pts), bool)
    for v in vp:
        todo = ~seen
        d = v - pts[todo]
        dist = np.linalg.norm(d, axis=1)
        facing = (np.einsum("ij,ij->i", nrm[todo], d) > 0) & (dist < max_range_m)
        cand = np.flatnonzero(todo)[facing]
        if len(cand) == 0:
            continue
        blocked = scene.occluded(np.repeat(v[None], len(cand), 0), pts[cand], margin_m=1e-3)
        seen[cand[~blocked]] = True
    return pts[seen], nrm[seen], ids[seen]


def room_truth_samples(scene, n: int = 400_000, seed: int = 0):
    """Interior surface samples of a room scene: inside the room's box, without the faces
    resting on the floor (never visible) and without the corridor beyond the door."""
    sx, sy, h = scene.meta["size_m"]
    pts, nrm, ids = scene.sample_surface(n, np.random.default_rng(seed))
    eps = 0.02
    inside = (
        (np.abs(pts[:, 0]) <= sx / 2 + eps)
        & (np.abs(pts[:, 1]) <= sy / 2 + eps)
        & (pts[:, 2] >= -eps)
        & (pts[:, 2] <= h + eps)
    )
    # faces that only look into the wall's inside (outer faces of walls) or into the floor
    resting = (nrm[:, 2] < -0.9) & (pts[:, 2] < 0.01)
    keep = inside & ~resting
    # wall faces pointing outwards (the outer face of an inner wall box) are not interior
    centre = np.array([0.0, 0.0, h / 2])
    outward = np.einsum("ij,ij->i", nrm, pts - centre) > 0
    on_shell = (
        (np.abs(np.abs(pts[:, 0]) - sx / 2) < eps)
        | (np.abs(np.abs(pts[:, 1]) - sy / 2) < eps)
        | (pts[:, 2] < eps)
        | (pts[:, 2] > h - eps)
    )
    keep &= ~(on_shell & outward)
    return pts[keep], nrm[keep], ids[keep]


# --------------------------------------------------------------------------------------------
# Experiments (python -m labkit run figure-scan | room-scan | mobile-scan)
# --------------------------------------------------------------------------------------------
# They live in labkit.scan_experiments to keep this module about procedures.


def run_figure_scan(config: dict[str, Any], out_dir: Path, **run_options: Any) -> dict[str, Any]:
    from labkit.scan_experiments import run_figure_scan as run

    return run(config, out_dir, **run_options)


def run_room_scan(config: dict[str, Any], out_dir: Path, **run_options: Any) -> dict[str, Any]:
    from labkit.scan_experiments import run_room_scan as run

    return run(config, out_dir, **run_options)


def run_mobile_scan(config: dict[str, Any], out_dir: Path, **run_options: Any) -> dict[str, Any]:
    from labkit.scan_experiments import run_mobile_scan as run

    return run(config, out_dir, **run_options)
