"""Frame-to-model odometry: sparse ICP against the last keyframes, dense tracking on the TSDF
raycast (:mod:`labkit.recon.dense`), or hybrid RGB-D odometry; keyframes and recovery."""

from __future__ import annotations

import copy
import dataclasses
import logging
import time
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from labkit.camera import Frame, Intrinsics
from labkit.errors import ConfigError
from labkit.poses import invert, nearest_rigid
from labkit.progress import progress
from labkit.recon.frames import (
    PreparedFrame,
    choose_voxel,
    depth_consistency,
    prepare_frame,
    scene_depth,
)
from labkit.recon.fusion import TsdfVolume
from labkit.recon.params import ReconstructionParams
from labkit.recon.registration import IcpResult, correction_size, refine_schedule

log = logging.getLogger(__name__)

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
    volume : the dense tracker's model (a labkit.recon.fusion.TsdfVolume), None otherwise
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

            self.volume = _volume(
                params, tsdf_voxel(params, voxel, depth, intrinsics.fx), color=use_color
            )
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
                use_color=use_color and params.dense_photometric,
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


def _volume(params: ReconstructionParams, tsdf_voxel_m: float, color: bool = True):
    """The sequence's TSDF; ``color`` False where the frames have none (no colour, or
    colour not registered to depth): grey colours would cost 40 % more to integrate (42
    against 24 ms a 640x480 frame at 8 mm voxels) for nothing."""
    return TsdfVolume(
        tsdf_voxel_m,
        trunc_voxels=params.tsdf_trunc_voxels,
        depth_max_m=params.depth_max_m,
        device=params.device,
        color=color,
    )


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
    on_scale: Callable[[float, float, bool], None] | None = None,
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
    on_scale : called once as ``on_scale(voxel_m, scene_depth_m, color)`` when the first
        frame has set the scale (``color``: whether the frames carry colour registered to
        depth, which a sequence gives only where it is).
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
                on_scale(voxel, depth, frame.rgb is not None)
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
