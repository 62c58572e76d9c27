"""The pipeline: odometry, loop closure (kept only where it lowers the keyframes' own
residual), the TSDF and the mesh of a whole sequence."""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from labkit.camera import Frame
from labkit.recon.fusion import integrate_frames
from labkit.recon.loops import LoopEdge, detect_loop_closures, optimize_trajectory
from labkit.recon.odometry import OdometryResult, _progress, _volume, run_odometry
from labkit.recon.params import ReconstructionParams
from labkit.recon.registration import correction_size

log = logging.getLogger(__name__)

# --------------------------------------------------------------------------------------------
# TSDF and the whole pipeline
# --------------------------------------------------------------------------------------------


def integrate(
    frames: Iterable[Frame],
    poses: np.ndarray,
    params: ReconstructionParams | None = None,
    *,
    voxel_m: float,
    use: np.ndarray | None = None,
    progress: bool | None = None,
    tsdf_voxel_m: float | None = None,
    color: bool = True,
):
    """A :class:`labkit.recon.fusion.TsdfVolume` of ``frames`` at ``poses`` (frame for frame);
    ``voxel_m`` is the ICP voxel (the TSDF voxel, unless ``tsdf_voxel_m`` or the params
    give it, is half of it); ``use`` (N,) bool leaves frames out (the lost ones); ``color``
    False fuses depth alone (frames without colour registered to depth)."""
    p = params or ReconstructionParams()
    vol = _volume(p, tsdf_voxel_m or p.tsdf_voxel_m or 0.5 * voxel_m, color)
    keep = None if use is None else np.asarray(use, bool)
    integrate_frames(vol, frames, np.asarray(poses), use=keep,
                     wrap=lambda it: _progress(it, len(poses), "TSDF", progress))
    return vol


@dataclasses.dataclass
class Reconstruction:
    """The result of :func:`reconstruct`.

    Attributes
    ----------
    poses : (N, 4, 4) final T_world_cam per frame
    odometry : OdometryResult (its ``poses`` before loop closure)
    loop_edges : every loop edge tried (``accepted`` says which were used)
    volume : labkit.recon.fusion.TsdfVolume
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

    def on_scale(voxel_m: float, depth_m: float, color: bool) -> None:
        state["volume"] = _volume(p, p.tsdf_voxel_m or 0.5 * voxel_m, color)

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
            tsdf_voxel_m=volume.voxel_m, color=volume.color,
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
