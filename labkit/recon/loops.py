"""Loop closure: candidates verified by gated ICP, the pose graph over the keyframes."""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Sequence

import numpy as np

from labkit.camera import Intrinsics
from labkit.determinism import single_threaded
from labkit.poses import invert
from labkit.recon.frames import depth_consistency
from labkit.recon.odometry import Keyframe, OdometryResult
from labkit.recon.params import ReconstructionParams
from labkit.recon.registration import pose_graph, refine_schedule

log = logging.getLogger(__name__)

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
