"""The check that a loop closure makes the model more consistent, or is undone.

A pose graph with verified, prunable loop edges can still lower the consistency of the
trajectory: an edge that passed its gates may be slightly wrong, and the optimiser spreads
its error over every keyframe between its ends. The model itself is the judge: over the
keyframes the accepted loop edges span, every pair of keyframes that see the same part of
the scene (camera centres within ``radius_m``, optical axes within ``max_angle_deg``) is
compared by the truncated residual of one's cloud against the other's, at the odometry's
poses and at the optimised ones. The closure is kept only when the optimised poses do not
raise that residual (:func:`check_loop_closure`).

No ground truth is used: the check is the same on a user's recording as on a benchmark.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Sequence

import numpy as np

__all__ = ["LoopCheck", "overlapping_pairs", "pair_residual", "check_loop_closure"]

log = logging.getLogger(__name__)


@dataclasses.dataclass
class LoopCheck:
    """What :func:`check_loop_closure` found.

    Attributes
    ----------
    kept : whether the optimised poses are used
    residual_odometry_m, residual_optimised_m : RMS truncated residual over the pairs,
        metres (NaN when no pair overlaps)
    pairs : keyframe pairs compared
    span : (first, last) keyframe positions the accepted loop edges touch
    reason : why the closure was undone ("" when kept)
    """

    kept: bool
    residual_odometry_m: float
    residual_optimised_m: float
    pairs: int
    span: tuple[int, int]
    reason: str = ""


def overlapping_pairs(
    poses: Sequence[np.ndarray], *, radius_m: float, max_angle_deg: float
) -> list[tuple[int, int]]:
    """Index pairs ``a < b`` of camera poses (T_world_cam) that see the same part of the
    scene: centres within ``radius_m`` and optical axes within ``max_angle_deg``."""
    P = np.asarray(poses)
    c, z = P[:, :3, 3], P[:, :3, 2]
    cos_max = math.cos(math.radians(max_angle_deg))
    pairs = []
    for b in range(1, len(P)):
        d = np.linalg.norm(c[:b] - c[b], axis=1)
        ok = np.flatnonzero((d < radius_m) & (z[:b] @ z[b] > cos_max))
        pairs.extend((int(a), b) for a in ok)
    return pairs


def pair_residual(source, target, T_world_source, T_world_target, trunc_m: float) -> float:
    """Mean squared nearest-neighbour distance of ``source``'s points to ``target``'s, both
    clouds in their camera frames and placed by their poses, each distance truncated at
    ``trunc_m`` (so points outside the overlap weigh the same whatever the poses)."""
    import copy

    src = copy.deepcopy(source).transform(np.linalg.inv(T_world_target) @ T_world_source)
    d = np.asarray(src.compute_point_cloud_distance(target))
    if d.size == 0:
        return float("nan")
    return float(np.mean(np.minimum(d, trunc_m) ** 2))


def _span_residual(clouds, poses, pairs, trunc_m: float) -> float:
    values = [pair_residual(clouds[b], clouds[a], poses[b], poses[a], trunc_m) for a, b in pairs]
    values = [v for v in values if math.isfinite(v)]
    return math.sqrt(float(np.mean(values))) if values else float("nan")


def check_loop_closure(
    clouds: Sequence,
    odometry_poses: Sequence[np.ndarray],
    optimised_poses: Sequence[np.ndarray],
    loop_pairs: Sequence[tuple[int, int]],
    *,
    trunc_m: float,
    radius_m: float,
    max_angle_deg: float,
    tolerance: float = 0.0,
) -> LoopCheck:
    """Keep a loop closure only if it does not raise the model's residual.

    Parameters
    ----------
    clouds : the keyframes' camera-frame clouds (Open3D point clouds)
    odometry_poses, optimised_poses : (K, 4, 4) keyframe poses before and after the pose graph
    loop_pairs : (i, j) keyframe positions of the accepted loop edges
    trunc_m : residual truncation (a few ICP voxels)
    radius_m, max_angle_deg : which keyframe pairs overlap (:func:`overlapping_pairs`, on the
        optimised poses, so that the pairs a closure brings together are compared)
    tolerance : relative rise of the residual still accepted (0: none)
    """
    if not loop_pairs:
        return LoopCheck(True, float("nan"), float("nan"), 0, (0, 0))
    lo = min(min(p) for p in loop_pairs)
    hi = max(max(p) for p in loop_pairs)
    idx = list(range(lo, hi + 1))
    pairs = overlapping_pairs(
        [optimised_poses[k] for k in idx], radius_m=radius_m, max_angle_deg=max_angle_deg
    )
    pairs = [(idx[a], idx[b]) for a, b in pairs]
    r_odo = _span_residual(clouds, odometry_poses, pairs, trunc_m)
    r_opt = _span_residual(clouds, optimised_poses, pairs, trunc_m)
    kept = not (r_opt > r_odo * (1.0 + tolerance))
    reason = ""
    if not kept:
        reason = (
            f"the loop closure raised the keyframes' residual from {1000 * r_odo:.3f} to "
            f"{1000 * r_opt:.3f} mm over keyframes {lo}-{hi} ({len(pairs)} overlapping pairs): "
            "undone, the odometry's trajectory kept"
        )
        log.warning(reason)
    return LoopCheck(kept, r_odo, r_opt, len(pairs), (lo, hi), reason)
