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

The three share one skeleton of stages, each a plain function a notebook cell can call:

1. :func:`acquire_panorama` (:func:`acquire_stop` on a rover): capture a pan
   (:func:`capture_pan`), per-view clouds, the pan head's own yaw refinement
   (:func:`refine_views`) -> a :class:`Panorama`;
2. :func:`register_panoramas` (mobile scan only, pure: no device): gated ICP of each panorama
   against those before it and the pose graph over the stops -> :class:`PanoramaRegistration`;
3. :func:`place_frames`: every frame and cloud at its final pose;
4. :func:`fuse` and :func:`scan_mesh`: the fused cloud and the mesh.

Parameters come from one frozen dataclass per procedure (:mod:`labkit.scan_params`), built
from the experiment's TOML, which is their one source of defaults; keywords override single
values with ``--set``'s type checks. The room and mobile scans mesh by the study's screened
Poisson of the fused cloud (``mesh_method="poisson"``) or by a TSDF volume of the frames at
their final poses (``"tsdf"``, :func:`tsdf_volume`); :func:`remesh` meshes a finished scan the
other way without scanning again. The same calls drive the simulator
(:class:`labkit.devices.sim.SimRig`), a playback camera with emulated serial devices, or the
real rig: the procedures only use the :mod:`labkit.devices.base` protocols.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

import numpy as np

from labkit import fusion, parallel, registration
from labkit.camera import Frame, invert
from labkit.errors import ConfigError
from labkit.meshing import poisson_mesh
from labkit.progress import progress
from labkit.scan_params import (
    FigureScanParams,
    MobileScanParams,
    PanCloudParams,
    RoomScanParams,
    ScanParams,
)
from labkit.sim.truth import observable_samples, room_truth_samples

if TYPE_CHECKING:
    from labkit.devices.base import Camera, PanServo, Rig, Rover

__all__ = [
    "ScanResult",
    "Timer",
    "Panorama",
    "PanoramaRegistration",
    "capture_pan",
    "acquire_panorama",
    "acquire_stop",
    "figure_frame_cloud",
    "pan_clouds",
    "register_sequential",
    "refine_views",
    "register_panoramas",
    "place_frames",
    "fuse",
    "figure_scan",
    "mesh_cloud",
    "MESH_METHODS",
    "check_mesh_options",
    "tsdf_volume",
    "fuse_and_mesh",
    "view_clouds",
    "scan_mesh",
    "remesh",
    "room_scan",
    "odometric_uncertainty_m",
    "icp_levels",
    "stop_pose_graph",
    "mobile_scan",
    "observable_samples",
    "room_truth_samples",
    "FigureScanParams",
    "RoomScanParams",
    "MobileScanParams",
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
    poses : (N, 4, 4) final ``T_world_cam`` per frame (after any refinement)
    believed_poses : (N, 4, 4) poses from the commanded angles / odometry
    true_poses : (N, 4, 4) or None, ground truth (simulator only)
    icp : list of :class:`labkit.registration.IcpResult` (empty without ICP)
    log : human-readable notes (rejected refinements, ...)
    timer : per-stage processing times
    time_acquisition_sim_s : simulated servo, settling and drive time (None on real hardware)
    extra : procedure-specific results (stop poses, uncertainties, ...)
    mesh_method : what made ``mesh``: "poisson" or "tsdf" (None without a mesh)
    params : the procedure's parameters (:mod:`labkit.scan_params`)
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
    params: ScanParams | None = None


def _result(
    *,
    frames: list[Frame],
    truths: list[Any],
    poses,
    clouds: list[Any],
    fused,
    mesh,
    icp: list[registration.IcpResult],
    notes: list[str],
    timer: Timer,
    sim_time: float | None,
    params: ScanParams,
    extra: dict[str, Any] | None = None,
    mesh_method: str = "poisson",
) -> ScanResult:
    """Assemble a ScanResult; true poses only when every frame has ground truth."""
    believed = np.array([f.T_world_cam for f in frames])
    true = None
    if truths and all(g is not None for g in truths):
        true = np.array([g.T_world_cam for g in truths])
    return ScanResult(
        frames=frames,
        clouds=clouds,
        cloud=fused,
        mesh=mesh,
        poses=np.asarray(poses),
        believed_poses=believed,
        true_poses=true,
        icp=icp,
        log=notes,
        timer=timer,
        time_acquisition_sim_s=sim_time,
        extra=extra or {},
        mesh_method=mesh_method if mesh is not None else None,
        params=params,
    )


def _params(cls: type[ScanParams], params: ScanParams | None, overrides: dict[str, Any]):
    """``params`` (the TOML's defaults when None) with ``overrides`` applied (checked)."""
    if params is None:
        params = cls.defaults()
    elif not isinstance(params, cls):
        raise ConfigError(f"params: expected {cls.__name__}, got {type(params).__name__}")
    return params.replace(**overrides) if overrides else params


def _sim_time(*devices: Any) -> float | None:
    """Simulated time of the devices that keep one (max: they share one clock), else None."""
    times = [d.sim_time_s for d in devices if d is not None and hasattr(d, "sim_time_s")]
    return float(max(times)) if times else None


def _settle(servo: Any, settle_s: float) -> None:
    """Wait for the pan head to settle: real time on hardware; a simulated servo counts its
    settling time itself (``sim_time_s``)."""
    if settle_s > 0 and not hasattr(servo, "sim_time_s"):
        time.sleep(settle_s)


@dataclasses.dataclass(frozen=True)
class PoseTruth:
    """What a scan keeps of a simulated frame's ground truth: its true camera pose (the
    renderer's arrays, several MB a frame, are not kept)."""

    T_world_cam: np.ndarray


def _ground_truth(camera: Any) -> PoseTruth | None:
    if not hasattr(camera, "ground_truth"):
        return None
    return PoseTruth(np.array(camera.ground_truth().T_world_cam, dtype=np.float64))


# --------------------------------------------------------------------------------------------
# Capture
# --------------------------------------------------------------------------------------------


def capture_pan(
    camera: Camera,
    servo: PanServo,
    rig: Rig,
    *,
    stops: int,
    step_deg: float,
    settle_s: float,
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
    for k in progress(range(stops), desc="views", unit="view"):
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
# Per-view clouds
# --------------------------------------------------------------------------------------------


def figure_frame_cloud(
    frame: Frame,
    *,
    crop_center: Sequence[float],
    crop_size: Sequence[float],
    normals_radius_m: float,
    normals_max_nn: int,
    sor_neighbors: int,
    sor_std_ratio: float,
    stride: int = 1,
):
    """One view of the figure scan: cloud with camera-oriented normals, world transform,
    crop to the object's box, statistical outlier removal (the study's per-frame steps)."""
    pcd = fusion.frame_cloud(
        frame, stride=stride, normals_radius_m=normals_radius_m, normals_max_nn=normals_max_nn
    )
    pcd = fusion.crop_box(pcd, crop_center, crop_size)
    return fusion.remove_outliers(pcd, sor_neighbors, sor_std_ratio)


def pan_clouds(
    frames: list[Frame],
    *,
    voxel_m: float,
    depth_max_m: float,
    stride: int,
    sor_neighbors: int,
    sor_std_ratio: float,
) -> list[Any]:
    """Per-frame world clouds of a room-scale pan, without normals (estimated once after
    merging): back-projection up to ``depth_max_m``, voxel down-sampling, outlier removal."""
    out = []
    for f in frames:
        pcd = f.to_pointcloud(stride=stride, depth_max_m=depth_max_m)
        if voxel_m:
            pcd = pcd.voxel_down_sample(voxel_m)
        out.append(fusion.remove_outliers(pcd, sor_neighbors, sor_std_ratio))
    return out


def view_clouds(frames: list[Frame], p: RoomScanParams | MobileScanParams) -> list[Any]:
    """The per-view clouds of a room or mobile scan's pan: labkit's registration clouds at
    ``registration_voxel_m`` (:func:`labkit.fusion.registration_cloud`: one pass over the
    image, normals from the pixel grid, no outlier removal) when the mesh is a TSDF
    (``mesh_method="tsdf"``: the surface comes from the frames, the clouds only register
    them), else the study's full clouds (:func:`pan_clouds`)."""
    if p.mesh_method == "tsdf":  # numpy per frame: on both cores (parallel.thread_map)
        return parallel.thread_map(
            lambda f: fusion.registration_cloud(
                f, voxel_m=p.registration_voxel_m, depth_max_m=p.depth_max_m
            ),
            frames,
        )
    return pan_clouds(frames, **_pan_cloud_kw(p))


def _sector_voxels(p: RoomScanParams | MobileScanParams) -> dict[str, Any]:
    """The sector ICP's resolution: the study's clouds are both down-sampled to
    ``icp_voxel_m``; labkit's registration clouds are the target as they are (with their
    normals) and only the source is down-sampled to ``icp_voxel_m``."""
    if p.mesh_method == "tsdf":
        return {"voxel_m": None, "source_voxel_m": p.icp_voxel_m}
    return {"voxel_m": p.icp_voxel_m}


def _pan_cloud_kw(p: PanCloudParams) -> dict[str, Any]:
    """:func:`pan_clouds`' keywords from a scan's parameters."""
    return dict(
        voxel_m=p.voxel_m,
        depth_max_m=p.depth_max_m,
        stride=p.stride,
        sor_neighbors=p.sor_neighbors,
        sor_std_ratio=p.sor_std_ratio,
    )


# --------------------------------------------------------------------------------------------
# View refinement: the pan head's own error
# --------------------------------------------------------------------------------------------


def _icp_pair(
    source, target, voxel_m: float | None, source_voxel_m: float | None = None, **refine_kw
) -> registration.IcpResult:
    """Gated :func:`labkit.registration.refine` of ``source`` to ``target`` from the
    identity, both voxel down-sampled to ``voxel_m`` when given (normals on the target, where
    it has none), or only the source to ``source_voxel_m``."""
    if voxel_m:
        target = target.voxel_down_sample(voxel_m)
        source = source.voxel_down_sample(voxel_m)
    elif source_voxel_m:
        source = fusion.downsample(source, source_voxel_m)
        refine_kw.setdefault("information", False)  # labkit's path: no pose graph of views
    if not target.has_normals() and len(target.points):
        target.estimate_normals()
    return registration.refine(source, target, np.eye(4), **refine_kw)


def _spread_loop_yaw(
    corrections: list[np.ndarray], loop: registration.IcpResult, pivot
) -> list[np.ndarray]:
    """Spread the yaw of an accepted loop-closure refinement linearly over a chain of views
    (view k gets ``k / (N - 1)`` of it, a rotation about the pan axis through ``pivot``)."""
    R = loop.transformation[:3, :3]
    delta = math.atan2(R[1, 0], R[0, 0])
    n = len(corrections) - 1
    return [corrections[0]] + [
        registration.yaw_about(pivot, delta * k / n) @ corrections[k] for k in range(1, n + 1)
    ]


def register_sequential(
    clouds: list[Any],
    *,
    threshold_m: float,
    max_iterations: int,
    min_fitness: float,
    max_correction_m: float | None = None,
    max_correction_deg: float | None = None,
    method: str = "point_to_plane",
    against: str = "accumulated",
    voxel_m: float | None = None,
    source_voxel_m: float | None = None,
    yaw_pivot: Sequence[float] | None = None,
    close_loop: bool = False,
) -> tuple[list[np.ndarray], list[registration.IcpResult]]:
    """Refine each cloud against its predecessors (gated ICP), in order.

    Cloud 0 stays put; cloud k is registered to the union of the already refined clouds
    0..k-1 (``against="accumulated"``) or to cloud k-1 only (``"previous"``, the study's
    sector-to-sector ICP), starting from the correction of cloud k - 1 (the last fix carries
    over: a pan head's error accumulates, so one more step from a fixed view is a better
    guess than the commanded angle alone); a rejected refinement keeps that carried
    correction. With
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
    gate = dict(
        source_voxel_m=source_voxel_m,
        threshold_m=threshold_m,
        max_iterations=max_iterations,
        method=method,
        min_fitness=min_fitness,
        max_correction_deg=max_correction_deg,
        yaw_pivot=yaw_pivot,
    )
    corrections = [np.eye(4)]
    results = []
    refined = [clouds[0]]
    for k in range(1, len(clouds)):
        target = fusion.merge_clouds(refined) if against == "accumulated" else refined[-1]
        # view k starts where the last fix carries it: the correction of view k - 1 (the
        # pan head's error is accumulated, so its one step to view k is the better guess)
        carried = corrections[-1]
        source = copy.deepcopy(clouds[k]).transform(carried)
        res = _icp_pair(
            source, target, voxel_m, max_correction_m=max_correction_m, label=f"view {k}", **gate
        )
        results.append(res)
        corrections.append(res.transformation @ carried if res.accepted else carried)
        refined.append(copy.deepcopy(clouds[k]).transform(corrections[-1]))
    if close_loop and yaw_pivot is not None and len(clouds) > 2:
        loop = _icp_pair(refined[-1], refined[0], voxel_m, label="loop closure", **gate)
        results.append(loop)
        if loop.accepted:
            corrections = _spread_loop_yaw(corrections, loop, yaw_pivot)
    return corrections, results


def refine_views(
    clouds: list[Any], *, label: str, **icp_kw: Any
) -> tuple[list[Any], list[np.ndarray], list[registration.IcpResult], list[str]]:
    """:func:`register_sequential` of a pan's per-view clouds, applied to them (in place).

    Returns
    -------
    clouds (transformed), corrections (4, 4) per view, the ICP results and a note per
    rejected refinement ("<label> k: ICP rejected (...)")
    """
    corrections, results = register_sequential(clouds, **icp_kw)
    notes = [
        f"{label} {k}: ICP rejected ({r.reason})"
        for k, r in enumerate(results, 1)
        if not r.accepted
    ]
    clouds = [c.transform(T) for c, T in zip(clouds, corrections, strict=True)]
    return clouds, corrections, results, notes


# --------------------------------------------------------------------------------------------
# Panoramas: one pan's frames and clouds
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass
class Panorama:
    """One pan of the camera at a fixed base: the first stage of every scan.

    Attributes
    ----------
    stop : index of the base position (0 for the figure and room scans)
    frames : the pan's frames, stamped with the believed ``T_world_cam``
    truths : ground truth per frame (None entries on real hardware)
    T_world_base : (4, 4) believed base pose (odometry on a rover; the fixed base otherwise)
    T_true_base : (4, 4) true base pose, or None (only a simulated rover knows it)
    clouds : per-view world clouds at the believed poses, after the view refinement
    view_corrections : (4, 4) world-frame correction per view (identity when not refined)
    view_icp : ICP results of the view refinement (empty when off)
    cloud : the views merged (voxel down-sampled on a rover; None otherwise)
    notes : rejected view refinements
    """

    stop: int
    frames: list[Frame]
    truths: list[Any]
    T_world_base: np.ndarray
    T_true_base: np.ndarray | None
    clouds: list[Any]
    view_corrections: list[np.ndarray]
    view_icp: list[registration.IcpResult]
    cloud: Any = None
    notes: list[str] = dataclasses.field(default_factory=list)


def acquire_panorama(
    camera: Camera,
    servo: PanServo,
    rig: Rig,
    *,
    stops: int,
    step_deg: float,
    settle_s: float,
    view_cloud: Callable[[list[Frame]], list[Any]],
    refine: dict[str, Any] | None,
    timer: Timer,
    T_world_base: np.ndarray | None = None,
    stop: int = 0,
    capture: dict[str, Any] | None = None,
    refine_stage: str = "icp",
    refine_label: str = "view",
) -> Panorama:
    """Capture a pan (:func:`capture_pan`; ``capture``: its ``writer``, ``replay``,
    ``view_offset``, ``meta`` keywords), make each view's cloud (``view_cloud``, timed as
    "clouds") and refine the views (:func:`refine_views` with the ``refine`` keywords, timed as
    ``refine_stage``; None: off)."""
    frames, truths = capture_pan(
        camera,
        servo,
        rig,
        stops=stops,
        step_deg=step_deg,
        settle_s=settle_s,
        T_world_base=T_world_base,
        **(capture or {}),
    )
    base = np.eye(4) if T_world_base is None else np.asarray(T_world_base, dtype=np.float64)
    with timer.stage("clouds"):
        clouds = view_cloud(frames)
    corrections, results, notes = [np.eye(4)] * len(clouds), [], []
    if refine is not None and len(clouds) > 1:
        with timer.stage(refine_stage):
            clouds, corrections, results, notes = refine_views(clouds, label=refine_label, **refine)
    return Panorama(stop, frames, truths, base, None, clouds, corrections, results, notes=notes)


# --------------------------------------------------------------------------------------------
# Fusion and meshing
# --------------------------------------------------------------------------------------------


def fuse(clouds, voxel_m: float, normals_radius_m: float, normals_max_nn: int, viewpoints):
    """Merge clouds, down-sample, estimate normals once, orient them towards the nearest of
    the scan positions ``viewpoints`` ((V, 3), metres; the room is seen from inside)."""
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


def check_mesh_options(mesh_method: str, tsdf_voxel_m: float, tsdf_trunc_voxels: float) -> str:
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


def scan_mesh(
    params: RoomScanParams | MobileScanParams, fused, frames, poses, method: str | None = None
):
    """A room or mobile scan's mesh by ``method`` (default ``params.mesh_method``): screened
    Poisson of the fused cloud, or the TSDF of the frames at ``poses``."""
    method = method or params.mesh_method
    if method == "tsdf":
        return tsdf_volume(frames, poses, params).mesh()
    return poisson_mesh(
        fused,
        depth=params.poisson_depth,
        density_quantile=params.density_quantile,
        smooth_iterations=params.smooth_iterations,
    )


def fuse_and_mesh(
    p: RoomScanParams | MobileScanParams, timer: Timer, clouds, frames, poses, viewpoints
):
    """The surface of a room or mobile scan from its placed clouds and frames.

    ``mesh_method="poisson"`` (the study's path): the clouds merged, down-sampled to
    ``voxel_m`` and given normals towards the nearest of ``viewpoints`` (:func:`fuse`, timed
    as "fusion"), then screened Poisson (timed as "mesh"). ``"tsdf"`` (labkit's): every frame
    integrated at its final pose into one TSDF volume (timed as "fusion"), its zero level set
    extracted once (timed as "mesh"); the fused cloud is the mesh's vertices.

    Returns
    -------
    fused cloud, mesh (None when ``p.mesh`` is off)
    """
    if p.mesh_method == "tsdf":
        with timer.stage("fusion"):
            volume = tsdf_volume(frames, poses, p)
        with timer.stage("mesh"):
            mesh = volume.mesh()
        fused = fusion.mesh_vertex_cloud(mesh)
        return fused, (mesh if p.mesh else None)
    with timer.stage("fusion"):
        fused = fuse(clouds, p.voxel_m, p.normals_radius_m, p.normals_max_nn, viewpoints)
    if not p.mesh:
        return fused, None
    with timer.stage("mesh"):
        return fused, scan_mesh(p, fused, frames, poses)


def tsdf_volume(frames: Sequence[Frame], poses: np.ndarray, p: RoomScanParams | MobileScanParams):
    """Every frame integrated at its final pose (``poses``) into a
    :class:`labkit.fusion.TsdfVolume` of the scan's ``tsdf_voxel_m`` / ``tsdf_trunc_voxels``
    / ``depth_max_m``."""
    poses = np.asarray(poses, dtype=np.float64)
    if poses.shape != (len(frames), 4, 4):
        raise ConfigError(f"tsdf_volume: poses {poses.shape} for {len(frames)} frames")
    volume = fusion.TsdfVolume(
        p.tsdf_voxel_m,
        trunc_voxels=p.tsdf_trunc_voxels,
        depth_max_m=p.depth_max_m,
        color=p.tsdf_color,
    )
    placed = zip(frames, poses, strict=True)
    for frame, T in progress(placed, total=len(frames), desc="fusion", unit="frame"):
        volume.integrate(frame, T)
    if volume.frames_skipped:
        log.warning(
            "TSDF: %d of %d frames had no valid depth within depth_max_m=%g and were skipped",
            volume.frames_skipped,
            len(frames),
            p.depth_max_m,
        )
    return volume


def remesh(result: ScanResult, mesh_method: str, **overrides: Any) -> ScanResult:
    """The same room or mobile scan meshed by ``mesh_method``, without scanning again.

    The registration is the scan's own: every frame stays at its final pose
    (``result.poses``). Poisson meshes the study's fused cloud: ``result.cloud`` when the scan
    made one (``mesh_method="poisson"``), else the study's per-view clouds of the frames at
    their final poses, fused (:func:`pan_clouds`, :func:`fuse`; timed as "fusion", and the
    copy's ``cloud`` is that fused cloud); the TSDF integrates ``result.frames`` at
    ``result.poses``. Meshing settings are the scan's own parameters (``result.params``) with
    ``overrides`` (e.g. ``tsdf_voxel_m=0.01``). Returns a copy of ``result`` with the new
    mesh, ``mesh_method`` and "mesh" time; everything else is shared.
    """
    if not isinstance(result.params, RoomScanParams | MobileScanParams):
        raise ConfigError("remesh: only a room or mobile scan (a ScanResult with its params)")
    params = result.params.replace(mesh_method=mesh_method, **overrides)
    check_mesh_options(params.mesh_method, params.tsdf_voxel_m, params.tsdf_trunc_voxels)
    timer = Timer()
    timer.times = {k: v for k, v in result.timer.times.items() if k != "mesh"}
    fused = result.cloud
    if mesh_method == "poisson" and result.params.mesh_method != "poisson":
        placed = [
            dataclasses.replace(f, T_world_cam=T)
            for f, T in zip(result.frames, result.poses, strict=True)
        ]
        timer.times.pop("fusion", None)
        with timer.stage("fusion"):
            clouds = pan_clouds(placed, **_pan_cloud_kw(params))
            fused = fuse(
                clouds,
                params.voxel_m,
                params.normals_radius_m,
                params.normals_max_nn,
                result.poses[:, :3, 3],
            )
    with timer.stage("mesh"):
        mesh = scan_mesh(params, fused, result.frames, result.poses)
    return dataclasses.replace(
        result, cloud=fused, mesh=mesh, mesh_method=mesh_method, timer=timer, params=params
    )


# --------------------------------------------------------------------------------------------
# Figure scan
# --------------------------------------------------------------------------------------------


def figure_scan(
    camera: Camera,
    servo: PanServo,
    rig: Rig,
    params: FigureScanParams | None = None,
    *,
    writer: Any = None,
    replay: Sequence[Frame] | None = None,
    **overrides: Any,
) -> ScanResult:
    """The figure (object) scan: ``stops`` views at ``360 / stops`` deg around the object.

    Parameters mirror Study A (:class:`labkit.scan_params.FigureScanParams`, values in
    ``experiments/figure_scan.toml``; keywords override single ones): the rig geometry
    (radius 0.375 m, eccentricity 35 mm, height 0.165 m, digital angle = 360 - servo angle)
    lives in ``rig`` (:class:`labkit.rig.TurntableRig`); settling; normals by hybrid search;
    crop box; statistical outlier removal; optional ICP of each view against the views before
    it (gated by ``icp_min_fitness`` and the largest plausible correction); Poisson with
    density trimming and Laplacian smoothing. ``writer`` keeps every new frame in a capture
    session; ``replay`` holds the frames a resumed scan already took (:func:`capture_pan`).
    """
    p = _params(FigureScanParams, params, overrides)
    timer = Timer()
    queue = _replay_queue(replay)
    refine = dict(
        threshold_m=p.icp_threshold_m,
        max_iterations=p.icp_max_iterations,
        min_fitness=p.icp_min_fitness,
        max_correction_m=p.icp_max_correction_m,
        max_correction_deg=p.icp_max_correction_deg,
    )
    pano = acquire_panorama(
        camera,
        servo,
        rig,
        stops=p.stops,
        step_deg=360.0 / p.stops,
        settle_s=p.settle_s,
        view_cloud=lambda frames: [
            figure_frame_cloud(
                f,
                crop_center=p.crop_center,
                crop_size=p.crop_size,
                normals_radius_m=p.normals_radius_m,
                normals_max_nn=p.normals_max_nn,
                sor_neighbors=p.sor_neighbors,
                sor_std_ratio=p.sor_std_ratio,
                stride=p.stride,
            )
            for f in frames
        ],
        refine=refine if p.icp else None,
        timer=timer,
        capture=dict(writer=writer, replay=queue),
    )
    _check_replayed(queue, len(pano.frames))
    with timer.stage("fusion"):
        fused = fusion.merge_clouds(pano.clouds)
    mesh_out = None
    if p.mesh and len(fused.points) >= 100:
        with timer.stage("mesh"):
            mesh_out = mesh_cloud(
                fused,
                voxel_m=p.mesh_voxel_m,
                sor_neighbors=p.sor_neighbors,
                sor_std_ratio=p.sor_std_ratio,
                depth=p.poisson_depth,
                density_quantile=p.density_quantile,
                smooth_iterations=p.smooth_iterations,
            )
    poses = place_frames([pano], [pano.T_world_base])[0]
    return _result(
        frames=pano.frames,
        truths=pano.truths,
        poses=poses,
        clouds=pano.clouds,
        fused=fused,
        mesh=mesh_out,
        icp=pano.view_icp,
        notes=pano.notes,
        timer=timer,
        sim_time=_sim_time(servo, camera),
        params=p,
    )


# --------------------------------------------------------------------------------------------
# Room scan
# --------------------------------------------------------------------------------------------


def _pan_stops(step_deg: float) -> int:
    """Views of a full 360 deg pan at ``step_deg`` (which must divide 360)."""
    if not 0 < step_deg <= 180:
        raise ConfigError(f"step_deg={step_deg}: must be in (0, 180]")
    stops = int(round(360.0 / step_deg))
    if abs(stops * step_deg - 360.0) > 1e-6:
        raise ConfigError(f"step_deg={step_deg} does not divide 360 deg")
    return stops


def room_scan(
    camera: Camera,
    servo: PanServo,
    rig: Rig,
    params: RoomScanParams | None = None,
    *,
    T_world_base: np.ndarray | None = None,
    writer: Any = None,
    replay: Sequence[Frame] | None = None,
    **overrides: Any,
) -> ScanResult:
    """The room scan: a full 360 deg pan at ``step_deg`` (10, 20 or 30 deg), pure yaw placement.

    Parameters: :class:`labkit.scan_params.RoomScanParams` (values in
    ``experiments/room_scan.toml``; keywords override single ones). Depth is truncated at
    ``depth_max_m``; each view is voxel down-sampled and cleaned by statistical outlier
    removal retuned for sparse wall-scale data (the report gives both 2 and 50 neighbours
    with 1.5 sigma: 50 is the default); normals are estimated once after merging, oriented
    towards the pan axis. Optional sector-to-sector ICP: point-to-plane, threshold
    ``2 x icp_voxel_m``, ``icp_iterations``, each sector against the one before
    (``icp_against="previous"``, the study's; ``"accumulated"`` registers each sector to all
    sectors before it), restricted to a yaw about the pan axis (the only way a pan head can
    be wrong) and gated; with ``icp_close_loop`` the last sector is also registered to the
    first and the residual yaw spread over the chain. The mesh: the study's screened Poisson
    of the fused cloud (``mesh_method="poisson"``) or a TSDF volume of the frames at their
    final poses (``"tsdf"``). ``writer`` keeps every new frame in a capture session;
    ``replay`` holds the frames a resumed scan already took (:func:`capture_pan`).
    """
    p = _params(RoomScanParams, params, overrides)
    check_mesh_options(p.mesh_method, p.tsdf_voxel_m, p.tsdf_trunc_voxels)
    stops = _pan_stops(p.step_deg)
    timer = Timer()
    queue = _replay_queue(replay)
    # the pan axis passes through the base origin (the rig's radius offset turns about it)
    base = np.eye(4) if T_world_base is None else np.asarray(T_world_base)
    refine = dict(
        threshold_m=2 * p.icp_voxel_m,
        max_iterations=p.icp_iterations,
        min_fitness=p.icp_min_fitness,
        max_correction_m=p.icp_max_correction_m,
        max_correction_deg=p.icp_max_correction_deg,
        against=p.icp_against,
        **_sector_voxels(p),
        yaw_pivot=base[:3, 3],
        close_loop=p.icp_close_loop,
    )
    pano = acquire_panorama(
        camera,
        servo,
        rig,
        stops=stops,
        step_deg=p.step_deg,
        settle_s=p.settle_s,
        view_cloud=lambda frames: view_clouds(frames, p),
        refine=refine if p.icp else None,
        timer=timer,
        T_world_base=T_world_base,
        capture=dict(writer=writer, replay=queue),
        refine_label="sector",
    )
    _check_replayed(queue, len(pano.frames))
    centre = np.asarray(pano.frames[0].T_world_cam)[:3, 3]
    poses = place_frames([pano], [pano.T_world_base])[0]
    fused, mesh = fuse_and_mesh(p, timer, pano.clouds, pano.frames, poses, [centre])
    return _result(
        frames=pano.frames,
        truths=pano.truths,
        poses=poses,
        clouds=pano.clouds,
        fused=fused,
        mesh=mesh,
        icp=pano.view_icp,
        notes=pano.notes,
        timer=timer,
        sim_time=_sim_time(servo, camera),
        params=p,
        mesh_method=p.mesh_method,
    )


# --------------------------------------------------------------------------------------------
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
        against=__import__("os").environ.get("AG","previous"),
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
    :func:`labkit.registration.refine_multiscale`): both clouds down-sampled again at each
    level, target normals estimated at each, the source thinned to at most
    :data:`STUDY_ICP_SOURCE_POINTS` points per level (without it the 1.25 cm level of a
    panorama, 0.65 M source points, was 85 % of the path's ICP time). labkit's (``"tsdf"``):
    the clouds come at ``registration_voxel_m`` with their normals; the source is
    down-sampled once to ``icp_voxel_m`` and the same thresholds are run on these two
    clouds, coarse to fine, each level stopping when converged
    (:func:`labkit.registration.refine_schedule`), none finer than the target's point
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


def place_frames(
    panoramas: Sequence[Panorama], final_base: Sequence[np.ndarray]
) -> tuple[np.ndarray, list[Any]]:
    """Every frame and panorama cloud at its final pose.

    A frame's pose is its view correction applied to the believed pose, carried from its
    panorama's believed base pose to the final one (``final_base``, one per panorama; the
    panorama's own ``T_world_base`` object where the base did not move, as in the figure and
    room scans, which leaves poses and clouds as they are).

    Returns
    -------
    poses : (N, 4, 4) final ``T_world_cam`` of every frame, in capture order
    clouds : per panorama, its merged cloud moved to the final base pose (None where a
        panorama has no merged cloud)
    """
    import open3d as o3d

    poses, clouds = [], []
    for pano, T_final in zip(panoramas, final_base, strict=True):
        views = zip(pano.view_corrections, pano.frames, strict=True)
        if T_final is pano.T_world_base:  # not moved (a fixed base): the view corrections only
            poses += [T_corr @ f.T_world_cam for T_corr, f in views]
            clouds.append(pano.cloud)
            continue
        T_inv = invert(pano.T_world_base)
        poses += [T_final @ (T_inv @ T_corr @ f.T_world_cam) for T_corr, f in views]
        to_final = T_final @ T_inv
        clouds.append(
            None if pano.cloud is None else o3d.geometry.PointCloud(pano.cloud).transform(to_final)
        )
    return np.array(poses), clouds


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

    Parameters: :class:`labkit.scan_params.MobileScanParams` (values in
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
