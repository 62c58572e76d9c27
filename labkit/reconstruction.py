"""Reconstruction of real RGB-D sequences: odometry, keyframes, loop closure, TSDF.

Each stage is a plain function a notebook cell can call:

- :func:`prepare_frame`: a frame's camera-frame cloud, down-sampled once to the ICP voxel,
  normals estimated once (oriented to the camera) and colours kept when registered;
- :func:`run_odometry`: frame-to-model tracking, each frame registered by gated point-to-plane
  ICP (:func:`labkit.registration.refine_schedule`) against a local map made of the last few
  keyframes, from a constant-velocity prediction; new keyframes on motion; optional
  streaming into a TSDF volume (``on_frame``). ``odometry="hybrid"`` uses Open3D's
  frame-to-frame hybrid RGB-D odometry instead (registered colour needed);
- :func:`detect_loop_closures`: keyframe pairs that are close in space but far apart in the
  sequence, verified by gated ICP; rejected edges are logged with their reason;
- :func:`optimize_trajectory`: the pose graph (:func:`labkit.registration.pose_graph`) over the
  keyframes, its correction carried to every frame through its keyframe;
- :func:`integrate`: a :class:`labkit.fusion.TsdfVolume` from frames and poses;
- :func:`reconstruct`: all of it on a sequence (:func:`labkit.sequences.open_sequence`).

Scale-dependent settings (ICP voxel, keyframe spacing, loop radius, TSDF voxel) follow from
the scene itself unless given: the ICP voxel is chosen on the first frame so that a frame
holds about ``icp_points`` points, the others are multiples of the scene's median depth or of
that voxel. Nothing is tuned to one recording.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import math
import time
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import numpy as np

from labkit.camera import Frame, Intrinsics, backproject, invert, nearest_rigid
from labkit.determinism import single_threaded
from labkit.errors import ConfigError
from labkit.fusion import TsdfVolume
from labkit.progress import progress
from labkit.registration import IcpResult, correction_size, pose_graph, refine_schedule

__all__ = [
    "ReconstructionParams",
    "PreparedFrame",
    "Keyframe",
    "OdometryResult",
    "LoopEdge",
    "Reconstruction",
    "scene_depth",
    "choose_voxel",
    "prepare_frame",
    "depth_consistency",
    "LocalMap",
    "run_odometry",
    "detect_loop_closures",
    "optimize_trajectory",
    "integrate",
    "reconstruct",
]

log = logging.getLogger(__name__)

ODOMETRY_METHODS = ("dense", "icp", "hybrid", "given")
MOTION_MODELS = ("static", "constant_velocity")
#: settings that are None unless given (then derived from the scene or the camera)
_DERIVED = ("voxel_m", "max_step_m", "tsdf_voxel_m", "keyframe_step_deg", "loop_max_angle_deg")


@dataclasses.dataclass(frozen=True)
class ReconstructionParams:
    """Every setting of :func:`reconstruct` (one source of defaults).

    Lengths that are ``None`` are derived from the scene (see the module docstring).

    Attributes
    ----------
    odometry : {"dense", "icp", "hybrid", "given"}
        "dense" (not the default: as accurate as "icp" or a little better on the shared
        Kinect frames, 2-3x slower, and on depth with a lattice of holes it hands every
        frame to "icp"; docs/decisions.md): each frame registered against the TSDF model
        raycast from the last pose
        (:mod:`labkit.recon.dense`; photometric + geometric when colour is registered,
        geometric otherwise), a frame it loses tried by the sparse ICP path against the
        local map, then against the keyframes nearest the last pose, before it is given up.
        "icp": frame-to-model point-to-plane ICP on a sparse sample against the last
        keyframes (the fallback of "dense"). "hybrid": Open3D's frame-to-frame hybrid RGB-D
        odometry (photometric + geometric; needs colour registered to depth), or "given":
        each frame's own ``T_world_cam`` (a rig's or a dataset's poses) is used as it is, and
        only keyframes, loop closure and the TSDF run.
    motion_model : {"static", "constant_velocity"}
        ICP's initial guess: the last pose, or the last motion repeated; the other one is
        tried when the first fails. "static" is the default because frame-to-model ICP
        from a constant-velocity guess proved unstable on the shelf-bin sequence (an
        error of 1e-16 in the guess grew to 3 cm of drift).
    icp_points : int
        Point budget of a frame's ICP cloud; sets the ICP voxel when ``voxel_m`` is None.
    voxel_m : float or None, metres
        ICP voxel.
    icp_schedule : ((threshold_voxels, iterations), ...)
        Coarse-to-fine correspondence distances in ICP voxels.
    normals_radius_voxels, normals_max_nn : normal estimation (hybrid KD-tree search).
    min_fitness : float
        Tracking gate: share of a frame's points with a model point within the finest
        threshold. Below it the frame holds the last pose and counts as lost.
    min_consistency : float
        Second tracking gate (and loop-edge gate): share of image cells where the model,
        seen from the estimated pose, and the frame agree in depth
        (:func:`depth_consistency`). ICP alone can lock onto the floor of a room with the
        rest of the view wrong and still reach a high fitness; this catches it.
    max_step_m, max_step_deg : gate on the ICP correction of the constant-velocity
        prediction; ``max_step_m`` None: 0.25 x the scene depth.
    local_map_keyframes : int
        Keyframes that make up the model a frame is tracked against.
    keyframe_step : float
        A new keyframe when the camera moved more than this fraction of the scene depth...
    keyframe_step_deg : float or None, degrees
        ...or turned more than this since the last keyframe; None: 15 % of the camera's
        smaller field of view (about 85 % overlap with the last keyframe).
    loop_closure : bool
    loop_radius : float
        Candidate pairs: camera centres closer than this fraction of the scene depth...
    loop_max_angle_deg : float or None, degrees
        ...with optical axes within this angle (None: half the smaller field of view)...
    loop_min_gap : int
        ...and at least this many keyframes apart.
    loop_max_candidates : int
        Candidates tried per keyframe, nearest first.
    loop_min_fitness : float
        Verification gate of a loop edge (finest threshold).
    loop_max_correction : float
        Largest accepted loop correction of the odometry, as a fraction of the scene depth
        (rotation: ``loop_max_correction_deg``).
    loop_max_correction_deg : float
    depth_min_m, depth_max_m : depth used, metres.
    tsdf_voxel_m : float or None, metres
        TSDF voxel; None: half the ICP voxel.
    tsdf_trunc_voxels : float
    tsdf_min_observations : int
        Voxels seen fewer times are left out of the mesh.
    device : "auto", "cpu" or "cuda:0" for the TSDF volume.
    dense_iterations : iterations per pyramid level of dense tracking, coarse to fine.
    dense_depth_diff : float
        Largest depth difference of a dense correspondence, as a fraction of the scene depth
        (0.04: 7.6 cm at 1.9 m, Open3D's 7 cm default at Kinect range).
    dense_downsample : int
        Pixel stride of the dense tracking images; 0: 2 for frames wider than 400 pixels.
    dense_voxel_px : float
        With "dense" and no ``tsdf_voxel_m``: the TSDF voxel is this many pixel footprints
        at the scene's median depth (``dense_voxel_px * depth / fx``; 2: a Kinect at 1.9 m
        gets 6.5 mm, a close-range camera at 0.41 m 1.3 mm), never coarser than half the ICP
        voxel. Finer voxels than about two pixels get under one depth sample per frame.
    """

    odometry: str = "icp"
    motion_model: str = "static"
    icp_points: int = 6000
    voxel_m: float | None = None
    icp_schedule: tuple[tuple[float, int], ...] = ((4.0, 10), (1.5, 10))
    normals_radius_voxels: float = 3.0
    normals_max_nn: int = 30
    min_fitness: float = 0.3
    min_consistency: float = 0.5
    max_step_m: float | None = None
    max_step_deg: float = 20.0
    local_map_keyframes: int = 4
    keyframe_step: float = 0.05
    keyframe_step_deg: float | None = None
    loop_closure: bool = True
    loop_radius: float = 0.5
    loop_max_angle_deg: float | None = None
    loop_min_gap: int = 5
    loop_max_candidates: int = 3
    loop_min_fitness: float = 0.3
    loop_max_correction: float = 0.1
    loop_max_correction_deg: float = 10.0
    depth_min_m: float = 0.1
    depth_max_m: float = 4.0
    tsdf_voxel_m: float | None = None
    tsdf_trunc_voxels: float = 4.0
    tsdf_min_observations: int = 1
    device: str = "auto"
    dense_iterations: tuple[int, ...] = (6, 3, 1)
    dense_depth_diff: float = 0.04
    dense_downsample: int = 0
    dense_voxel_px: float = 2.0

    def __post_init__(self) -> None:
        if self.odometry not in ODOMETRY_METHODS:
            raise ConfigError(f"odometry={self.odometry!r}: choose one of {ODOMETRY_METHODS}")
        if self.motion_model not in MOTION_MODELS:
            raise ConfigError(
                f"motion_model={self.motion_model!r}: choose one of {MOTION_MODELS}"
            )
        positive = (
            "icp_points normals_radius_voxels normals_max_nn max_step_deg local_map_keyframes "
            "keyframe_step loop_radius loop_max_candidates "
            "loop_max_correction loop_max_correction_deg depth_max_m tsdf_trunc_voxels "
            "tsdf_min_observations dense_depth_diff dense_voxel_px"
        ).split()
        for name in positive:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
                raise ConfigError(f"reconstruction {name}={value!r}: must be a positive number")
        for name in _DERIVED:
            value = getattr(self, name)
            if value is not None and not (isinstance(value, (int, float)) and value > 0):
                raise ConfigError(f"reconstruction {name}={value!r}: a positive length or None")
        for name in ("min_fitness", "loop_min_fitness", "min_consistency"):
            if not 0 <= getattr(self, name) <= 1:
                raise ConfigError(f"reconstruction {name}={getattr(self, name)!r}: in [0, 1]")
        if not 0 <= self.depth_min_m < self.depth_max_m:
            raise ConfigError(
                f"depth_min_m={self.depth_min_m}, depth_max_m={self.depth_max_m}: need "
                "0 <= depth_min_m < depth_max_m"
            )
        sched = tuple((float(t), int(i)) for t, i in self.icp_schedule)
        if not sched or any(t <= 0 or i < 1 for t, i in sched):
            raise ConfigError(
                f"icp_schedule={self.icp_schedule!r}: a list of (threshold_voxels > 0, "
                "iterations >= 1), coarse to fine"
            )
        object.__setattr__(self, "icp_schedule", sched)
        iters = tuple(int(n) for n in self.dense_iterations)
        if not iters or any(n < 1 for n in iters):
            raise ConfigError(
                f"dense_iterations={self.dense_iterations!r}: iterations per pyramid level, "
                "coarse to fine, each >= 1 (e.g. [6, 3, 1])"
            )
        object.__setattr__(self, "dense_iterations", iters)
        if not isinstance(self.dense_downsample, int) or self.dense_downsample < 0:
            raise ConfigError(
                f"dense_downsample={self.dense_downsample!r}: a pixel stride >= 1, or 0 (auto)"
            )
        if not isinstance(self.loop_min_gap, int) or self.loop_min_gap < 1:
            raise ConfigError(f"loop_min_gap={self.loop_min_gap!r}: an integer >= 1")

    @classmethod
    def from_config(cls, config: dict[str, Any]) -> ReconstructionParams:
        """From a config dict (TOML values; unknown keys are refused, naming the known)."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(config) - names)
        if unknown:
            raise ConfigError(f"unknown reconstruction settings {unknown}; known: {sorted(names)}")
        values = dict(config)
        for key in _DERIVED:
            if values.get(key) in (0, 0.0, "auto", "none", ""):
                values[key] = None
        if "icp_schedule" in values:
            values["icp_schedule"] = tuple(tuple(level) for level in values["icp_schedule"])
        if "dense_iterations" in values:
            values["dense_iterations"] = tuple(values["dense_iterations"])
        return cls(**values)


# --------------------------------------------------------------------------------------------
# Frames
# --------------------------------------------------------------------------------------------


def scene_depth(frame: Frame, depth_max_m: float | None = None) -> float:
    """Median valid depth (metres) of a frame: the scale the derived settings follow."""
    d = frame.depth[frame.depth > 0]
    if depth_max_m is not None:
        d = d[d <= depth_max_m]
    if d.size == 0:
        raise ConfigError(
            f"frame {frame.meta.get('name', '')!r} has no valid depth"
            + (f" within {depth_max_m} m (raise depth_max_m)" if depth_max_m else "")
        )
    return float(np.median(d))


def _camera_points(frame: Frame, depth_min_m: float, depth_max_m: float, stride: int = 1):
    """Camera-frame points (float64) and colours (float64 in [0, 1] or None) of valid pixels."""
    # the bounds at the depth map's own (float32) precision: a pixel exactly at depth_min_m
    # stays out
    pts, cols, _ = backproject(
        frame.depth, frame.intrinsics, frame.rgb, stride=stride,
        depth_min_m=np.float32(depth_min_m), depth_max_m=np.float32(depth_max_m),
    )
    return pts, None if cols is None else cols.astype(np.float64) / 255.0


def choose_voxel(frame: Frame, points: int = 6000, *, depth_max_m: float = 4.0) -> float:
    """The voxel (metres) at which ``frame``'s cloud holds about ``points`` points.

    A fixed point budget keeps ICP's cost and its conditioning the same from a table-top
    scan (millimetre voxels) to a room (centimetres). Found by bisection on a log scale.
    """
    import open3d as o3d

    pts, _ = _camera_points(frame, 0.0, depth_max_m)
    if len(pts) < 3 * points:
        raise ConfigError(
            f"frame {frame.meta.get('name', '')!r} has {len(pts)} valid depth pixels within "
            f"{depth_max_m} m: fewer than 3 x icp_points={points}; lower icp_points"
        )
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    lo, hi = math.log(1e-4), math.log(1.0)
    for _ in range(18):
        mid = 0.5 * (lo + hi)
        n = len(pcd.voxel_down_sample(math.exp(mid)).points)
        if n > points:
            lo = mid
        else:
            hi = mid
    return float(math.exp(0.5 * (lo + hi)))


@dataclasses.dataclass
class PreparedFrame:
    """A frame ready for registration: camera-frame cloud with normals (and colours)."""

    index: int
    cloud: Any  # open3d.geometry.PointCloud, camera frame
    timestamp: float = 0.0


def prepare_frame(
    frame: Frame,
    voxel_m: float,
    *,
    index: int = 0,
    depth_min_m: float = 0.1,
    depth_max_m: float = 4.0,
    normals_radius_voxels: float = 3.0,
    normals_max_nn: int = 30,
    use_color: bool = False,
) -> PreparedFrame:
    """Down-sample a frame's cloud to ``voxel_m`` and estimate its normals, once.

    Pixels are subsampled first with the largest stride (at most 4) whose sample spacing at
    the scene's depth stays under a third of the voxel (spacing grows as one over the square
    root of the share of valid pixels), so the voxel grid still sees every cell.
    """
    import open3d as o3d

    f = frame.intrinsics.fx
    near = max(depth_min_m, 1e-3)
    valid = max(float(np.mean(frame.depth > 0)), 1e-3)
    # sample spacing (pixels) grows as 1/sqrt(valid share) on sparse depth
    spacing = voxel_m * f * math.sqrt(valid) / (3.0 * max(scene_depth(frame), near))
    stride = max(1, min(4, int(spacing)))
    pts, cols = _camera_points(frame, depth_min_m, depth_max_m, stride)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    if use_color and cols is not None:
        pcd.colors = o3d.utility.Vector3dVector(cols)
    pcd = pcd.voxel_down_sample(voxel_m)
    if len(pcd.points) >= 3:
        pcd.estimate_normals(
            o3d.geometry.KDTreeSearchParamHybrid(normals_radius_voxels * voxel_m, normals_max_nn)
        )
        pcd.orient_normals_towards_camera_location(np.zeros(3))
    return PreparedFrame(index, pcd, float(frame.timestamp))


def depth_consistency(
    source_cam,
    target,
    T_target_source: np.ndarray,
    intrinsics: Intrinsics,
    voxel_m: float,
    *,
    cell_px: int = 8,
) -> float:
    """Share of image cells where two registered clouds agree in depth.

    Both clouds are projected into the source camera (``source_cam`` is in its frame,
    ``target`` in the target frame, ``T_target_source`` the source camera's pose there) on
    a grid of ``cell_px`` pixel cells, keeping the nearest depth per cell. Among cells both
    clouds reach, the share whose depths differ by less than ``max(3 voxels, 3 %)`` of the
    depth. A right registration scores 0.8-1.0 on real and rendered frames; a wrong one that
    ICP's fitness accepts (the floor matched, the walls not) scores far lower.

    Returns NaN when the clouds share no cell.
    """
    W = intrinsics.width // cell_px + 1
    H = intrinsics.height // cell_px + 1
    T = invert(T_target_source)

    def zbuffer(pts: np.ndarray) -> np.ndarray:
        z = pts[:, 2]
        front = z > 1e-3
        pts, z = pts[front], z[front]
        u = (intrinsics.fx * pts[:, 0] / z + intrinsics.cx) / cell_px
        v = (intrinsics.fy * pts[:, 1] / z + intrinsics.cy) / cell_px
        inside = (u >= 0) & (u < W - 1) & (v >= 0) & (v < H - 1)
        idx = v[inside].astype(np.int64) * W + u[inside].astype(np.int64)
        buf = np.full(W * H, np.inf)
        np.minimum.at(buf, idx, z[inside])
        return buf

    tgt = np.asarray(target.points) @ T[:3, :3].T + T[:3, 3]
    z_t = zbuffer(tgt)
    z_s = zbuffer(np.asarray(source_cam.points))
    both = np.isfinite(z_t) & np.isfinite(z_s)
    if not both.any():
        return float("nan")
    tol = np.maximum(3.0 * voxel_m, 0.03 * z_s[both])
    return float(np.mean(np.abs(z_s[both] - z_t[both]) < tol))


# --------------------------------------------------------------------------------------------
# Odometry
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass
class Keyframe:
    """A keyframe: its frame index, odometry pose and camera-frame cloud."""

    index: int
    T_world_cam: np.ndarray
    cloud: Any


class LocalMap:
    """The model a frame is tracked against: the last ``size`` keyframes' clouds in the
    world frame, merged and down-sampled to the ICP voxel (normals carried along)."""

    def __init__(self, voxel_m: float, size: int = 4):
        self.voxel_m = float(voxel_m)
        self.size = int(size)
        self._parts: list[Any] = []
        self.cloud = None

    def add(self, keyframe: Keyframe) -> None:
        import open3d as o3d

        self._parts.append(copy.deepcopy(keyframe.cloud).transform(keyframe.T_world_cam))
        self._parts = self._parts[-self.size :]
        merged = o3d.geometry.PointCloud()
        for part in self._parts:
            merged += part
        merged = merged.voxel_down_sample(self.voxel_m)
        merged.normalize_normals()
        self.cloud = merged


@dataclasses.dataclass
class OdometryResult:
    """What :func:`run_odometry` returns.

    Attributes
    ----------
    poses : (N, 4, 4) T_world_cam of every frame (frame 0 at the identity, or at ``T0``)
    tracked : (N,) bool, the ICP refinement was accepted (False: the prediction was kept)
    fitness, rmse_m : (N,) of each frame's final ICP level
    keyframes : list of Keyframe
    keyframe_of : (N,) int, index into ``keyframes`` of the keyframe each frame follows
    voxel_m, scene_depth_m : the derived scale
    fov_deg : the camera's smaller field of view (degrees), which angular settings follow
    time_s : seconds in odometry (preparation + registration; with "dense" the model's
        integration too, ``time_tsdf_s`` of it)
    states : per frame "ok", "recovered" (dense lost it, sparse ICP took it), "relocalised"
        (taken against an older keyframe) or "lost"
    frame_times_s : (N,) seconds each frame took to track (and, dense, to fuse)
    volume : the dense tracker's model (a labkit.fusion.TsdfVolume), None otherwise
    """

    poses: np.ndarray
    tracked: np.ndarray
    fitness: np.ndarray
    rmse_m: np.ndarray
    keyframes: list[Keyframe]
    keyframe_of: np.ndarray
    voxel_m: float
    scene_depth_m: float
    time_s: float
    fov_deg: float = 60.0
    intrinsics: Intrinsics | None = None
    states: list[str] = dataclasses.field(default_factory=list)
    frame_times_s: np.ndarray | None = None
    volume: Any = None
    time_tsdf_s: float = 0.0

    @property
    def lost_frames(self) -> int:
        return int((~self.tracked[1:]).sum())

    def count(self, state: str) -> int:
        """Frames whose tracking state was ``state`` ("ok", "recovered", "relocalised",
        "lost")."""
        return sum(s == state for s in self.states)


def _needs_keyframe(T_kf: np.ndarray, T: np.ndarray, step_m: float, step_deg: float) -> bool:
    dt, dr = correction_size(T_kf, T)
    return dt > step_m or dr > step_deg


class _Tracker:
    """The per-frame state of frame-to-model odometry."""

    def __init__(
        self,
        params: ReconstructionParams,
        voxel: float,
        depth: float,
        T0,
        fov_deg: float,
        intrinsics: Intrinsics,
        use_color: bool = False,
    ):
        self.p = params
        self.intrinsics = intrinsics
        self.fov_deg = float(fov_deg)
        self.kf_step_deg = params.keyframe_step_deg or 0.15 * self.fov_deg
        self.voxel = voxel
        self.depth = depth
        self.map = LocalMap(voxel, params.local_map_keyframes)
        self.keyframes: list[Keyframe] = []
        self.poses: list[np.ndarray] = []
        self.stats: list[tuple[bool, float, float]] = []
        self.kf_of: list[int] = []
        self.T0 = np.eye(4) if T0 is None else np.asarray(T0, np.float64)
        self.max_step_m = params.max_step_m or 0.25 * depth
        self._hybrid_prev = None
        self.states: list[str] = []
        self.frame_times: list[float] = []
        self.state = "ok"
        self.time_tsdf = 0.0
        self.volume = None
        self.dense = None
        if params.odometry == "dense":
            from labkit.recon.dense import DenseTracker

            self.volume = _volume(params, tsdf_voxel(params, voxel, depth, intrinsics.fx))
            self.dense = DenseTracker(
                self.volume,
                intrinsics,
                depth_min_m=params.depth_min_m,
                depth_max_m=params.depth_max_m,
                depth_diff_m=params.dense_depth_diff * depth,
                iterations=params.dense_iterations,
                downsample=params.dense_downsample or None,
                min_fitness=params.min_fitness,
                max_step_m=self.max_step_m,
                max_step_deg=params.max_step_deg,
                use_color=use_color,
            )

    def _predict(self, model: str) -> np.ndarray:
        """The initial guess: the last pose ("static"), or the last motion repeated
        ("constant_velocity", when the last two frames were tracked)."""
        if not self.poses:
            return self.T0
        if model == "static" or len(self.poses) == 1 or not (
            self.stats[-1][0] and self.stats[-2][0]
        ):
            return self.poses[-1]
        velocity = invert(self.poses[-2]) @ self.poses[-1]
        return self.poses[-1] @ velocity

    def _refine(self, source, target, init: np.ndarray, label: str) -> IcpResult:
        """Gated point-to-plane ICP of the tracking schedule and step bounds."""
        return refine_schedule(
            source,
            target,
            init,
            schedule=[(m * self.voxel, it) for m, it in self.p.icp_schedule],
            min_fitness=self.p.min_fitness,
            max_correction_m=self.max_step_m,
            max_correction_deg=self.p.max_step_deg,
            label=label,
        )

    def _icp(self, prepared: PreparedFrame, init: np.ndarray) -> IcpResult:
        res = self._refine(prepared.cloud, self.map.cloud, init, f"frame {prepared.index}")
        if res.accepted:
            c = depth_consistency(
                prepared.cloud, self.map.cloud, res.transformation, self.intrinsics, self.voxel
            )
            if not c >= self.p.min_consistency:
                res = dataclasses.replace(
                    res,
                    transformation=init,
                    accepted=False,
                    reason=f"depth consistency {c:.2f} < {self.p.min_consistency}",
                )
        return res

    def _add_keyframe(self, prepared: PreparedFrame, T: np.ndarray) -> None:
        kf = Keyframe(prepared.index, T, prepared.cloud)
        self.keyframes.append(kf)
        self.map.add(kf)

    def _hybrid_step(self, frame: Frame, T_pred: np.ndarray) -> IcpResult:
        import open3d as o3d

        odo = o3d.pipelines.odometry
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray(frame.rgb)),
            o3d.geometry.Image(np.ascontiguousarray(frame.depth)),
            depth_scale=1.0,
            depth_trunc=self.p.depth_max_m,
            convert_rgb_to_intensity=True,
        )
        prev, self._hybrid_prev = self._hybrid_prev, rgbd
        if prev is None:
            return IcpResult(T_pred, T_pred, 1.0, 0.0, True)
        init = invert(self.poses[-1]) @ T_pred
        ok, T_rel, _ = odo.compute_rgbd_odometry(
            rgbd,
            prev,
            frame.intrinsics.to_open3d(),
            init,
            odo.RGBDOdometryJacobianFromHybridTerm(),
            odo.OdometryOption(depth_min=self.p.depth_min_m, depth_max=self.p.depth_max_m),
        )
        T = self.poses[-1] @ np.asarray(T_rel)
        if not ok:
            return IcpResult(T_pred, T, 0.0, float("inf"), False, "hybrid odometry failed")
        return IcpResult(T, T, 1.0, 0.0, True)

    def _dense_step(self, frame: Frame, prepared: _Lazy, T_pred: np.ndarray) -> IcpResult:
        """Dense tracking; a frame it loses goes to the sparse path (local map), then to
        re-localisation against the keyframes nearest the last pose."""
        d = self.dense.track(frame, self.poses[-1], T_pred)
        if d.accepted:
            self.state = "ok"
            return IcpResult(d.T_world_cam, d.T_world_cam, d.fitness, d.rmse_m, True)
        log.info("dense tracking lost frame %d (%s): trying sparse ICP", prepared.index, d.reason)
        res = self._icp(prepared(), T_pred)
        if res.accepted:
            self.state = "recovered"
            return res
        reloc = self._relocalise(prepared(), T_pred)
        if reloc is not None:
            self.state = "relocalised"
            return reloc
        self.state = "lost"
        return dataclasses.replace(res, reason=f"{d.reason}; sparse ICP: {res.reason}")

    def _relocalise(self, prepared: PreparedFrame, T_pred: np.ndarray) -> IcpResult | None:
        """ICP against each of the three keyframes nearest the last pose (not in the local
        map), from the prediction; the first accepted result."""
        recent = {kf.index for kf in self.keyframes[-self.p.local_map_keyframes :]}
        older = [kf for kf in self.keyframes if kf.index not in recent]
        if not older:
            return None
        centre = self.poses[-1][:3, 3]
        older.sort(key=lambda kf: float(np.linalg.norm(kf.T_world_cam[:3, 3] - centre)))
        for kf in older[:3]:
            target = copy.deepcopy(kf.cloud).transform(kf.T_world_cam)
            label = f"frame {prepared.index} against keyframe {kf.index}"
            res = self._refine(prepared.cloud, target, T_pred, label)
            if res.accepted:
                return res
        return None

    def step(self, frame: Frame, prepared: _Lazy) -> np.ndarray:
        """Track one frame; ``prepared()`` gives its sparse cloud (computed on first use:
        dense tracking needs it only for keyframes and for a lost frame)."""
        t_start = time.perf_counter()
        T_pred = self._predict(self.p.motion_model)
        if self.p.odometry == "given" and not self.keyframes:
            T_pred = np.asarray(frame.T_world_cam, dtype=np.float64)
        self.state = "ok"
        if not self.keyframes:
            res = IcpResult(T_pred, T_pred, 1.0, 0.0, True)
        elif self.p.odometry == "dense":
            res = self._dense_step(frame, prepared, T_pred)
        elif self.p.odometry == "hybrid":
            res = self._hybrid_step(frame, T_pred)
        elif self.p.odometry == "given":
            T_given = np.asarray(frame.T_world_cam, dtype=np.float64)
            res = IcpResult(T_given, T_given, 1.0, 0.0, True)
        else:
            res = self._icp(prepared(), T_pred)
            other = "constant_velocity" if self.p.motion_model == "static" else "static"
            T_alt = self._predict(other)
            if not res.accepted and not np.array_equal(T_pred, T_alt):
                # try the other motion model before giving the frame up
                retry = self._icp(prepared(), T_alt)
                if retry.accepted or retry.fitness > res.fitness:
                    res = retry
        if not res.accepted:
            self.state = "lost"
            log.warning("tracking lost at frame %d: %s", prepared.index, res.reason)
        if self.p.odometry == "hybrid" and not self.keyframes:
            self._hybrid_step(frame, T_pred)
        # a lost frame holds the last pose (a guess beyond it would only compound)
        T = res.transformation if res.accepted or not self.poses else self.poses[-1]
        if res.accepted and self.p.odometry != "given":
            T = nearest_rigid(T)  # each pose composes the last: rounding must not grow
        self.poses.append(T)
        self.stats.append((res.accepted, res.fitness, res.inlier_rmse))
        self.states.append(self.state)
        if not self.keyframes or _needs_keyframe(
            self.keyframes[-1].T_world_cam,
            T,
            self.p.keyframe_step * self.depth,
            self.kf_step_deg,
        ):
            self._add_keyframe(prepared(), T)
        self.kf_of.append(len(self.keyframes) - 1)
        if self.volume is not None and res.accepted:
            tc = time.perf_counter()
            self.volume.integrate(frame, T)
            self.time_tsdf += time.perf_counter() - tc
        self.frame_times.append(time.perf_counter() - t_start)
        return T


class _Lazy:
    """A frame's sparse cloud (:func:`prepare_frame`), computed on the first call."""

    def __init__(self, frame: Frame, voxel_m: float, index: int, p: ReconstructionParams):
        self.frame, self.voxel_m, self.index, self.p = frame, voxel_m, index, p
        self._value: PreparedFrame | None = None

    def __call__(self) -> PreparedFrame:
        if self._value is None:
            self._value = prepare_frame(
                self.frame,
                self.voxel_m,
                index=self.index,
                depth_min_m=self.p.depth_min_m,
                depth_max_m=self.p.depth_max_m,
                normals_radius_voxels=self.p.normals_radius_voxels,
                normals_max_nn=self.p.normals_max_nn,
            )
        return self._value


def tsdf_voxel(p: ReconstructionParams, icp_voxel_m: float, depth_m: float, fx: float) -> float:
    """The TSDF voxel: ``tsdf_voxel_m`` when given; with dense odometry
    ``dense_voxel_px`` pixel footprints at the scene depth (at most half the ICP voxel);
    otherwise half the ICP voxel."""
    if p.tsdf_voxel_m:
        return float(p.tsdf_voxel_m)
    half = 0.5 * icp_voxel_m
    if p.odometry == "dense":
        return float(min(half, p.dense_voxel_px * depth_m / fx))
    return half


def _progress(iterable, total: int | None, desc: str, enabled: bool | None):
    return progress(iterable, total=total, desc=desc, unit="frame", enabled=enabled)


def run_odometry(
    frames: Iterable[Frame],
    params: ReconstructionParams | None = None,
    *,
    T0: np.ndarray | None = None,
    on_frame: Callable[[Frame, np.ndarray], None] | None = None,
    on_scale: Callable[[float, float], None] | None = None,
    progress: bool | None = None,
    total: int | None = None,
    live=None,
) -> OdometryResult:
    """Frame-to-model odometry over ``frames`` (see the module docstring).

    Parameters
    ----------
    frames : iterable of Frame (their ``T_world_cam`` is ignored)
    params : ReconstructionParams
    T0 : (4, 4) pose of the first frame (default identity)
    on_frame : called as ``on_frame(frame, T_world_cam)`` after each frame is tracked (for
        streaming into a TSDF volume; not for lost frames); the frame can then be dropped.
    on_scale : called once as ``on_scale(voxel_m, scene_depth_m)`` when the first frame has
        set the scale.
    progress : show a progress bar (default: only on a terminal)
    total : number of frames, for the progress bar (``len(frames)`` when it has one)
    live : a :class:`labkit.recon.live.LiveView` (or anything with its ``update``), fed after
        every frame; its time is left out of ``time_s``
    """
    p = params or ReconstructionParams()
    t0 = time.perf_counter()
    tracker = None
    t_cb = 0.0
    if total is None and hasattr(frames, "__len__"):
        total = len(frames)  # type: ignore[arg-type]
    for i, frame in enumerate(_progress(frames, total, "odometry", progress)):
        if tracker is None:
            if p.odometry == "hybrid" and frame.rgb is None:
                raise ConfigError(
                    "odometry='hybrid' needs colour registered to depth; this sequence has "
                    "none (or it is not registered): use odometry='icp'"
                )
            depth = scene_depth(frame, p.depth_max_m)
            voxel = p.voxel_m or choose_voxel(frame, p.icp_points, depth_max_m=p.depth_max_m)
            fov = min(frame.intrinsics.hfov_deg, frame.intrinsics.vfov_deg)
            tracker = _Tracker(
                p, voxel, depth, T0, fov, frame.intrinsics, use_color=frame.rgb is not None
            )
            log.info("odometry: scene depth %.3f m, ICP voxel %.4f m", depth, voxel)
            if on_scale is not None:
                on_scale(voxel, depth)
        T = tracker.step(frame, _Lazy(frame, tracker.voxel, i, p))
        if on_frame is not None and tracker.stats[-1][0]:
            tc = time.perf_counter()
            on_frame(frame, T)
            t_cb += time.perf_counter() - tc
        if live is not None:
            tc = time.perf_counter()
            live.update(i, frame, tracker)
            t_cb += time.perf_counter() - tc
    if tracker is None:
        raise ConfigError("run_odometry: the sequence has no frames")
    stats = np.array(tracker.stats, dtype=np.float64)
    return OdometryResult(
        poses=np.array(tracker.poses),
        tracked=stats[:, 0].astype(bool),
        fitness=stats[:, 1],
        rmse_m=stats[:, 2],
        keyframes=tracker.keyframes,
        keyframe_of=np.array(tracker.kf_of),
        voxel_m=tracker.voxel,
        scene_depth_m=tracker.depth,
        time_s=time.perf_counter() - t0 - t_cb,
        fov_deg=tracker.fov_deg,
        intrinsics=tracker.intrinsics,
        states=list(tracker.states),
        frame_times_s=np.array(tracker.frame_times),
        volume=tracker.volume,
        time_tsdf_s=tracker.time_tsdf,
    )


# --------------------------------------------------------------------------------------------
# Loop closure and the pose graph
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass
class LoopEdge:
    """A verified (or rejected) constraint between keyframes ``i < j``: ``T_i_j`` is j's
    pose in i's frame."""

    i: int
    j: int
    T_i_j: np.ndarray
    information: np.ndarray | None
    fitness: float
    rmse_m: float
    accepted: bool
    reason: str = ""


def _loop_candidates(
    keyframes: Sequence[Keyframe], p: ReconstructionParams, depth: float, fov_deg: float
):
    centres = np.array([kf.T_world_cam[:3, 3] for kf in keyframes])
    axes = np.array([kf.T_world_cam[:3, 2] for kf in keyframes])
    radius = p.loop_radius * depth
    cos_max = math.cos(math.radians(p.loop_max_angle_deg or 0.5 * fov_deg))
    pairs = []
    for j in range(len(keyframes)):
        i_max = j - p.loop_min_gap
        if i_max < 0:
            continue
        d = np.linalg.norm(centres[: i_max + 1] - centres[j], axis=1)
        ok = (d < radius) & (axes[: i_max + 1] @ axes[j] > cos_max)
        near = np.flatnonzero(ok)
        near = near[np.argsort(d[near])][: p.loop_max_candidates]
        pairs.extend((int(i), j) for i in near)
    return pairs


def detect_loop_closures(
    keyframes: Sequence[Keyframe],
    params: ReconstructionParams | None = None,
    *,
    voxel_m: float,
    scene_depth_m: float,
    fov_deg: float = 60.0,
    intrinsics: Intrinsics | None = None,
) -> list[LoopEdge]:
    """Loop-closure edges between keyframes, each verified by gated ICP from the odometry's
    relative pose (and, given the ``intrinsics``, by :func:`depth_consistency`). Returns
    every tried edge; ``accepted`` says which passed (the others are logged with their
    reason)."""
    p = params or ReconstructionParams()
    edges = []
    schedule = [(m * voxel_m, it) for m, it in ((8.0, 20),) + tuple(p.icp_schedule)]
    for i, j in _loop_candidates(keyframes, p, scene_depth_m, fov_deg):
        a, b = keyframes[i], keyframes[j]
        init = invert(a.T_world_cam) @ b.T_world_cam
        res = refine_schedule(
            b.cloud,
            a.cloud,
            init,
            schedule=schedule,
            min_fitness=p.loop_min_fitness,
            max_rmse_m=voxel_m,
            max_correction_m=p.loop_max_correction * scene_depth_m,
            max_correction_deg=p.loop_max_correction_deg,
            information=True,
            label=f"loop {a.index}-{b.index}",
        )
        if res.accepted and intrinsics is not None:
            c = depth_consistency(b.cloud, a.cloud, res.transformation, intrinsics, voxel_m)
            if not c >= p.min_consistency:
                res = dataclasses.replace(
                    res, accepted=False, reason=f"depth consistency {c:.2f} < {p.min_consistency}"
                )
        if not res.accepted:
            log.info("loop edge %d-%d rejected: %s", a.index, b.index, res.reason)
        edges.append(
            LoopEdge(
                i, j, res.transformation, res.information, res.fitness, res.inlier_rmse,
                res.accepted, res.reason,
            )
        )
    return edges


@single_threaded  # the information matrices are order-dependent reductions
def optimize_trajectory(
    odometry: OdometryResult,
    loop_edges: Sequence[LoopEdge],
    *,
    max_correspondence_m: float | None = None,
) -> np.ndarray:
    """Pose graph over the keyframes (odometry edges between consecutive keyframes, the
    accepted loop edges as prunable ones); every frame then moves with its keyframe.

    Returns
    -------
    (N, 4, 4) optimised T_world_cam of every frame (the odometry's when no loop edge was
    accepted).
    """
    import open3d as o3d

    accepted = [e for e in loop_edges if e.accepted]
    kfs = odometry.keyframes
    if not accepted or len(kfs) < 2:
        return odometry.poses.copy()
    thr = max_correspondence_m or 2.0 * odometry.voxel_m
    reg = o3d.pipelines.registration
    edges = []
    for k in range(len(kfs) - 1):
        a, b = kfs[k], kfs[k + 1]
        T_ab = invert(a.T_world_cam) @ b.T_world_cam
        info = reg.get_information_matrix_from_point_clouds(b.cloud, a.cloud, thr, T_ab)
        edges.append((k, k + 1, T_ab, np.asarray(info), False))
    edges += [(e.i, e.j, e.T_i_j, e.information, True) for e in accepted]
    nodes = pose_graph(
        [kf.T_world_cam for kf in kfs], edges, max_correspondence_m=thr, reference=0
    )
    correction = [n @ invert(kf.T_world_cam) for n, kf in zip(nodes, kfs, strict=True)]
    return np.array(
        [correction[k] @ T for k, T in zip(odometry.keyframe_of, odometry.poses, strict=True)]
    )


# --------------------------------------------------------------------------------------------
# TSDF and the whole pipeline
# --------------------------------------------------------------------------------------------


def _volume(params: ReconstructionParams, tsdf_voxel_m: float):
    return TsdfVolume(
        tsdf_voxel_m,
        trunc_voxels=params.tsdf_trunc_voxels,
        depth_max_m=params.depth_max_m,
        device=params.device,
    )


def integrate(
    frames: Iterable[Frame],
    poses: np.ndarray,
    params: ReconstructionParams | None = None,
    *,
    voxel_m: float,
    use: np.ndarray | None = None,
    progress: bool | None = None,
    tsdf_voxel_m: float | None = None,
):
    """A :class:`labkit.fusion.TsdfVolume` of ``frames`` at ``poses`` (frame for frame);
    ``voxel_m`` is the ICP voxel (the TSDF voxel, unless ``tsdf_voxel_m`` or the params
    give it, is half of it); ``use`` (N,) bool leaves frames out (the lost ones)."""
    p = params or ReconstructionParams()
    vol = _volume(p, tsdf_voxel_m or p.tsdf_voxel_m or 0.5 * voxel_m)
    keep = np.ones(len(poses), bool) if use is None else np.asarray(use, bool)
    seen = 0
    for frame, T in zip(_progress(frames, len(poses), "TSDF", progress), poses, strict=False):
        if keep[seen]:
            vol.integrate(frame, T)
        seen += 1
    if seen != len(poses):
        raise ConfigError(f"integrate: {len(poses)} poses but {seen} frames")
    return vol


@dataclasses.dataclass
class Reconstruction:
    """The result of :func:`reconstruct`.

    Attributes
    ----------
    poses : (N, 4, 4) final T_world_cam per frame
    odometry : OdometryResult (its ``poses`` before loop closure)
    loop_edges : every loop edge tried (``accepted`` says which were used)
    volume : labkit.fusion.TsdfVolume
    timings : seconds per stage (``odometry``, ``loop_closure``, ``tsdf``, ``total``)
    reintegrated : whether the TSDF was rebuilt after the pose graph moved frames
    loop_check : the model-residual check of the closure (``kept`` False: it was undone)
    """

    poses: np.ndarray
    odometry: OdometryResult
    loop_edges: list[LoopEdge]
    volume: Any
    timings: dict[str, float]
    reintegrated: bool
    params: ReconstructionParams
    loop_check: Any = None  # labkit.recon.loopcheck.LoopCheck when loop edges were accepted

    @property
    def accepted_loops(self) -> list[LoopEdge]:
        return [e for e in self.loop_edges if e.accepted]

    def mesh(self):
        return self.volume.mesh(min_observations=self.params.tsdf_min_observations)

    def summary(self) -> dict[str, Any]:
        """Flat numbers: frames, keyframes, loop edges, lost frames, timings, scale."""
        n = len(self.poses)
        total = self.timings["total"]
        return {
            "frames": n,
            "keyframes": len(self.odometry.keyframes),
            "loop_edges": len(self.accepted_loops),
            "loop_edges_rejected": len(self.loop_edges) - len(self.accepted_loops),
            "lost_frames": self.odometry.lost_frames,
            "icp_voxel_m": self.odometry.voxel_m,
            "tsdf_voxel_m": self.volume.voxel_m,
            "scene_depth_m": self.odometry.scene_depth_m,
            "odometry": self.params.odometry,
            "reintegrated": self.reintegrated,
            "time_odometry_s": self.timings["odometry"],
            "time_loop_closure_s": self.timings["loop_closure"],
            "time_tsdf_s": self.timings["tsdf"],
            "time_total_s": total,
            "time_per_frame_s": total / n,
            "frames_per_second": n / total if total > 0 else float("nan"),
            **_tracking_summary(self.odometry),
            **_loop_summary(self.loop_check),
        }


def _check_closure(odo: OdometryResult, edges: Sequence[LoopEdge], poses, p):
    """:func:`labkit.recon.loopcheck.check_loop_closure` on the keyframes."""
    from labkit.recon.loopcheck import check_loop_closure

    kfs = odo.keyframes
    accepted = [(e.i, e.j) for e in edges if e.accepted]
    return check_loop_closure(
        [kf.cloud for kf in kfs],
        [kf.T_world_cam for kf in kfs],
        [poses[kf.index] for kf in kfs],
        accepted,
        trunc_m=p.icp_schedule[-1][0] * odo.voxel_m,  # the finest ICP threshold
        radius_m=p.loop_radius * odo.scene_depth_m,
        max_angle_deg=p.loop_max_angle_deg or 0.5 * odo.fov_deg,
    )


def _loop_summary(check) -> dict[str, Any]:
    if check is None or check.pairs == 0:
        return {}
    return {
        "loop_closure_kept": bool(check.kept),
        "loop_residual_odometry_m": check.residual_odometry_m,
        "loop_residual_optimised_m": check.residual_optimised_m,
        "loop_check_pairs": check.pairs,
    }


def _tracking_summary(odo: OdometryResult) -> dict[str, Any]:
    """Frames per tracking state and the time per frame of the first and last 10 %."""
    out: dict[str, Any] = {
        f"frames_{state}": odo.count(state) for state in ("recovered", "relocalised")
    }
    t = odo.frame_times_s
    if t is not None and len(t) >= 10:
        k = max(1, len(t) // 10)
        out["time_per_frame_first10_s"] = float(np.mean(t[1 : k + 1]))  # frame 0 sets up
        out["time_per_frame_last10_s"] = float(np.mean(t[-k:]))
    return out


def reconstruct(
    sequence: Sequence[Frame],
    params: ReconstructionParams | None = None,
    *,
    progress: bool | None = None,
    live=None,
) -> Reconstruction:
    """Odometry with streaming TSDF, loop closure and pose graph on a sequence of frames.

    The TSDF is integrated while tracking (one pass, frames dropped after use); when the
    pose graph then moves some frame by more than half a TSDF voxel, the volume is rebuilt
    from the optimised poses in a second pass over ``sequence`` (which must then be
    iterable twice, as every :class:`labkit.sequences.Sequence` is).

    ``live`` (a :class:`labkit.recon.live.LiveView`) is fed every frame while it fuses and
    shown the accepted loop edges at the end; its drawing time is in ``timings["live"]``
    (and in ``total``).
    """
    p = params or ReconstructionParams()
    t0 = time.perf_counter()
    state: dict[str, Any] = {}
    live_t0 = 0.0 if live is None else live.time_s
    t_tsdf = [0.0]

    def on_scale(voxel_m: float, depth_m: float) -> None:
        state["volume"] = _volume(p, p.tsdf_voxel_m or 0.5 * voxel_m)

    def on_frame(frame: Frame, T: np.ndarray) -> None:
        tc = time.perf_counter()
        state["volume"].integrate(frame, T)
        t_tsdf[0] += time.perf_counter() - tc

    if p.odometry == "dense":  # the tracker fuses into its own model
        odo = run_odometry(sequence, p, progress=progress, live=live)
        state["volume"] = odo.volume
        t_tsdf[0] = odo.time_tsdf_s
    else:
        odo = run_odometry(
            sequence, p, on_frame=on_frame, on_scale=on_scale, progress=progress, live=live
        )
    t1 = time.perf_counter()
    edges: list[LoopEdge] = []
    poses = odo.poses
    check = None
    if p.loop_closure:
        edges = detect_loop_closures(
            odo.keyframes,
            p,
            voxel_m=odo.voxel_m,
            scene_depth_m=odo.scene_depth_m,
            fov_deg=odo.fov_deg,
            intrinsics=odo.intrinsics,
        )
        poses = optimize_trajectory(odo, edges)
        check = _check_closure(odo, edges, poses, p)
        if not check.kept:
            poses = odo.poses.copy()
    t2 = time.perf_counter()
    if live is not None:
        live.loop_edges = [(e.i, e.j) for e in edges if e.accepted] if (
            check is None or check.kept
        ) else []
        live.close()
    volume = state["volume"]
    moved = max(correction_size(a, b)[0] for a, b in zip(odo.poses, poses, strict=True))
    reintegrated = moved > 0.5 * volume.voxel_m
    if reintegrated:
        volume = integrate(
            sequence, poses, p, voxel_m=odo.voxel_m, use=odo.tracked, progress=progress,
            tsdf_voxel_m=volume.voxel_m,
        )
        t_tsdf[0] += time.perf_counter() - t2
    t3 = time.perf_counter()
    timings = {
        "odometry": odo.time_s,
        "loop_closure": t2 - t1,
        "tsdf": t_tsdf[0],
        "total": t3 - t0,
        "live": 0.0 if live is None else live.time_s - live_t0,
    }
    return Reconstruction(poses, odo, edges, volume, timings, reintegrated, p, check)
