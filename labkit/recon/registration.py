"""Pose refinement: gated ICP and a pose graph over scan stops (Open3D pipelines).

A refinement is only applied when it is plausible: an ICP result with a fitness below
``min_fitness`` or a correction larger than the odometric uncertainty allows is rejected and
logged (``IcpResult.accepted`` is False, ``reason`` says why), and the initial pose is kept.
"""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np

from labkit.determinism import single_threaded
from labkit.errors import ConfigError
from labkit.poses import rotation

__all__ = [
    "IcpResult",
    "icp",
    "refine",
    "refine_multiscale",
    "refine_schedule",
    "project_to_yaw",
    "yaw_about",
    "pose_graph",
    "correction_size",
]

log = logging.getLogger(__name__)


@dataclasses.dataclass
class IcpResult:
    """Outcome of one ICP refinement.

    Attributes
    ----------
    transformation : (4, 4) the pose to use (the refined one when accepted, else the initial)
    refined : (4, 4) what ICP returned, whether applied or not
    fitness : share of source points with a correspondence within the threshold
    inlier_rmse : metres, RMS distance of those correspondences
    accepted : whether the refinement was applied
    reason : why it was rejected ("" when accepted)
    correction_m, correction_deg : size of the refinement relative to the initial pose
    """

    transformation: np.ndarray
    refined: np.ndarray
    fitness: float
    inlier_rmse: float
    accepted: bool
    reason: str = ""
    correction_m: float = 0.0
    correction_deg: float = 0.0
    information: np.ndarray | None = None


def correction_size(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation angle (deg) of ``T_b`` relative to ``T_a``."""
    D = np.linalg.inv(T_a) @ T_b
    angle = math.degrees(math.acos(np.clip((np.trace(D[:3, :3]) - 1) / 2, -1.0, 1.0)))
    return float(np.linalg.norm(D[:3, 3])), angle


def _gate(
    fitness: float,
    dt: float,
    dr: float,
    *,
    min_fitness: float,
    max_correction_m: float | None,
    max_correction_deg: float | None,
    rmse: float | None = None,
    max_rmse_m: float | None = None,
) -> str:
    """Why a refinement is refused ("" when it passes): fitness, RMSE, then the jumps."""
    if fitness < min_fitness:
        return f"fitness {fitness:.3f} < {min_fitness}"
    if max_rmse_m is not None and rmse is not None and rmse > max_rmse_m:
        return f"inlier RMSE {1000 * rmse:.1f} mm > {1000 * max_rmse_m:.1f} mm"
    if max_correction_m is not None and dt > max_correction_m:
        return f"translation jump {1000 * dt:.1f} mm > allowed {1000 * max_correction_m:.1f} mm"
    if max_correction_deg is not None and dr > max_correction_deg:
        return f"rotation jump {dr:.2f} deg > allowed {max_correction_deg:.2f} deg"
    return ""


@single_threaded  # order-dependent TBB reductions: same seed, same numbers
def icp(
    source,
    target,
    init: np.ndarray,
    threshold_m: float,
    *,
    max_iterations: int = 50,
    method: str = "point_to_plane",
):
    """Raw Open3D ICP; ``method`` is ``point_to_plane`` (target needs normals) or
    ``point_to_point``. Returns Open3D's registration result."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    if threshold_m <= 0:
        raise ConfigError(f"threshold_m={threshold_m}: must be positive (metres)")
    if method == "point_to_plane":
        if not target.has_normals():
            raise ConfigError("point_to_plane ICP needs target normals: estimate them first")
        estimation = reg.TransformationEstimationPointToPlane()
    elif method == "point_to_point":
        estimation = reg.TransformationEstimationPointToPoint()
    else:
        raise ConfigError(f"ICP method {method!r}: use 'point_to_plane' or 'point_to_point'")
    return reg.registration_icp(
        source,
        target,
        threshold_m,
        np.asarray(init, dtype=np.float64),
        estimation,
        reg.ICPConvergenceCriteria(max_iteration=max_iterations),
    )


def project_to_yaw(T: np.ndarray, pivot, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """The rotation about the vertical axis through ``pivot`` closest to ``T``'s rotation.

    A pan head can only be wrong in its yaw: a refinement of a pan view is projected onto that
    single degree of freedom (the yaw angle of ``T``'s rotation about ``up``; the only
    translation is the one the rotation about the pivot implies).
    """
    up_v = np.asarray(up, dtype=np.float64)
    up_v = up_v / np.linalg.norm(up_v)
    R = np.asarray(T)[:3, :3]
    e1 = np.cross(up_v, [1.0, 0, 0] if abs(up_v[0]) < 0.9 else [0, 1.0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up_v, e1)
    v = R @ e1
    yaw = math.atan2(v @ e2, v @ e1)
    return yaw_about(pivot, yaw, up_v)


def yaw_about(pivot, angle_rad: float, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """(4, 4) rotation by ``angle_rad`` about the axis ``up`` through ``pivot`` (a pan head's
    turn about its pan axis): ``x -> R (x - pivot) + pivot``."""
    R = rotation(up, angle_rad)
    c = np.asarray(pivot, dtype=np.float64)
    out = np.eye(4)
    out[:3, :3] = R
    out[:3, 3] = c - R @ c
    return out


@single_threaded  # order-dependent TBB reductions: same seed, same numbers
def refine(
    source,
    target,
    init: np.ndarray,
    *,
    threshold_m: float,
    max_iterations: int = 50,
    method: str = "point_to_plane",
    min_fitness: float = 0.3,
    max_correction_m: float | None = None,
    max_correction_deg: float | None = None,
    yaw_pivot=None,
    information: bool = True,
    label: str = "",
) -> IcpResult:
    """Gated ICP: refine ``init`` (the pose of ``source`` in ``target``'s frame) and accept
    the result only when ``fitness >= min_fitness`` and the correction stays within
    ``max_correction_m`` / ``max_correction_deg`` (the odometric uncertainty). The 6x6
    information matrix of the final pose (for pose graphs) is computed unless
    ``information=False`` (then None)."""
    import open3d as o3d

    init = np.asarray(init, dtype=np.float64)
    if len(source.points) == 0 or len(target.points) == 0:
        return IcpResult(init, init, 0.0, float("inf"), False, "empty cloud")
    res = icp(source, target, init, threshold_m, max_iterations=max_iterations, method=method)
    T = np.asarray(res.transformation)
    if yaw_pivot is not None:
        T = project_to_yaw(T @ np.linalg.inv(init), yaw_pivot) @ init
    dt, dr = correction_size(init, T)
    reason = _gate(
        res.fitness,
        dt,
        dr,
        min_fitness=min_fitness,
        max_correction_m=max_correction_m,
        max_correction_deg=max_correction_deg,
    )
    accepted = not reason
    if not accepted:
        log.warning("ICP refinement %s rejected: %s", label, reason)
    info = None
    if information:
        info = o3d.pipelines.registration.get_information_matrix_from_point_clouds(
            source, target, threshold_m, T if accepted else init
        )
    return IcpResult(
        T if accepted else init,
        T,
        float(res.fitness),
        float(res.inlier_rmse),
        accepted,
        reason,
        dt,
        dr,
        None if info is None else np.asarray(info),
    )


@single_threaded  # order-dependent TBB reductions: same seed, same numbers
def pose_graph(
    poses: list[np.ndarray],
    edges: list[tuple[int, int, np.ndarray, np.ndarray, bool]],
    *,
    max_correspondence_m: float = 0.1,
    reference: int = 0,
) -> list[np.ndarray]:
    """Globally optimise node poses (``T_world_node``) from relative measurements.

    Parameters
    ----------
    poses : initial ``T_world_node`` of each node (odometry)
    edges : ``(i, j, T_i_j, information (6x6), uncertain)``: node j expressed in node i's
        frame (Open3D's convention: the edge's transformation maps j's points into i), with
        its information matrix; ``uncertain=True`` for loop closures / ICP edges that the
        optimiser may prune, False for odometry.
    reference : the node held fixed.

    Returns
    -------
    list of optimised ``T_world_node``.
    """
    import open3d as o3d

    reg = o3d.pipelines.registration
    graph = reg.PoseGraph()
    for T in poses:
        graph.nodes.append(reg.PoseGraphNode(np.asarray(T, dtype=np.float64)))
    for i, j, T_ij, info, uncertain in edges:
        # Open3D's edge (source=j, target=i) holds the transform from j to i
        graph.edges.append(
            reg.PoseGraphEdge(
                j,
                i,
                np.asarray(T_ij, dtype=np.float64),
                np.asarray(info, dtype=np.float64),
                uncertain,
            )
        )
    option = reg.GlobalOptimizationOption(
        max_correspondence_distance=max_correspondence_m,
        edge_prune_threshold=0.25,
        reference_node=reference,
    )
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        reg.global_optimization(
            graph,
            reg.GlobalOptimizationLevenbergMarquardt(),
            reg.GlobalOptimizationConvergenceCriteria(),
            option,
        )
    return [np.asarray(n.pose) for n in graph.nodes]


@single_threaded  # order-dependent TBB reductions: same seed, same numbers
def refine_multiscale(
    source,
    target,
    init: np.ndarray,
    *,
    levels: list[tuple[float, float, int]],
    min_fitness: float = 0.3,
    max_correction_m: float | None = None,
    max_correction_deg: float | None = None,
    yaw_pivot=None,
    label: str = "",
    max_source_points: int | None = None,
) -> IcpResult:
    """Coarse-to-fine gated ICP: ``levels`` of ``(voxel_m, threshold_m, iterations)``.

    Each level down-samples both clouds to ``voxel_m`` (normals re-estimated on the target at
    2 voxels), starts from the previous level's pose and runs point-to-plane ICP. With
    ``max_source_points`` a level's source keeps every k-th of its down-sampled points, at
    most that many (deterministic; the points stay on the surface, where a coarser voxel's
    centroids cut corners): point-to-plane ICP's precision comes from the target's points and
    normals and improves only as the square root of the source points, its cost grows with
    them (a 1.25 cm level of a room panorama has about 0.65 M). The gates
    (``min_fitness`` at the first level, the correction bounds on the final pose against
    ``init``) work as in :func:`refine`; the fitness and RMSE reported are the finest level's.
    """
    import open3d as o3d

    if not levels:
        raise ConfigError("refine_multiscale needs at least one (voxel_m, threshold_m, iters)")
    init = np.asarray(init, dtype=np.float64)
    current = init
    results = []
    for i, (voxel, thr, iters) in enumerate(levels):
        src = source.voxel_down_sample(voxel)
        if max_source_points and len(src.points) > max_source_points:
            src = src.uniform_down_sample(math.ceil(len(src.points) / max_source_points))
        tgt = target.voxel_down_sample(voxel)
        tgt.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(2 * voxel, 30))
        res = refine(
            src,
            tgt,
            current,
            threshold_m=thr,
            max_iterations=iters,
            min_fitness=min_fitness if i == 0 else 0.0,
            yaw_pivot=yaw_pivot,
            label=f"{label} level {i}",
        )
        results.append(res)
        if not res.accepted:
            break
        current = res.transformation
    last = results[-1]
    dt, dr = correction_size(init, current)
    reason = "" if results[0].accepted else results[0].reason
    if not reason:
        reason = _gate(
            1.0,
            dt,
            dr,
            min_fitness=0.0,
            max_correction_m=max_correction_m,
            max_correction_deg=max_correction_deg,
        )
    accepted = not reason
    if not accepted:
        log.warning("ICP refinement %s rejected: %s", label, reason)
    return IcpResult(
        current if accepted else init,
        current,
        last.fitness,
        last.inlier_rmse,
        accepted,
        reason,
        dt,
        dr,
        last.information,
    )


@single_threaded  # order-dependent TBB reductions: same seed, same numbers
def refine_schedule(
    source,
    target,
    init: np.ndarray,
    *,
    schedule,
    min_fitness: float = 0.3,
    max_correction_m: float | None = None,
    max_correction_deg: float | None = None,
    max_rmse_m: float | None = None,
    information: bool = False,
    fitness_level: int = -1,
    label: str = "",
) -> IcpResult:
    """Gated point-to-plane ICP at one resolution with shrinking correspondence distances.

    Unlike :func:`refine_multiscale` nothing is down-sampled or re-estimated here: the clouds
    come prepared (down-sampled once, target normals estimated once), and ``schedule`` is a
    list of ``(threshold_m, iterations)`` run coarse to fine, each level starting from the
    previous one's pose and stopping early when Open3D's convergence criteria are met.

    The gates apply to the finest level: ``fitness >= min_fitness`` (at the level
    ``fitness_level`` instead when given, e.g. 0: the coarsest threshold's, where the
    fitness says whether the clouds overlap rather than how fine the sampling is),
    ``inlier_rmse <= max_rmse_m`` and the correction against ``init`` within
    ``max_correction_m`` / ``max_correction_deg``. A rejected refinement is logged and
    ``init`` kept. With ``information=True`` the 6x6 information matrix of the final pose
    is computed (at the finest threshold), for pose-graph edges.
    """
    import open3d as o3d

    reg = o3d.pipelines.registration
    init = np.asarray(init, dtype=np.float64)
    if not schedule:
        raise ConfigError("refine_schedule needs at least one (threshold_m, iterations) level")
    if len(source.points) < 3 or len(target.points) < 3:
        return IcpResult(init, init, 0.0, float("inf"), False, "empty cloud")
    if not target.has_normals():
        raise ConfigError("refine_schedule: the target cloud needs normals (estimate them once)")
    current, res, fitness = init, None, []
    for thr, iters in schedule:
        if thr <= 0 or iters < 1:
            raise ConfigError(f"schedule level ({thr}, {iters}): threshold > 0, iterations >= 1")
        res = reg.registration_icp(
            source,
            target,
            float(thr),
            current,
            reg.TransformationEstimationPointToPlane(),
            reg.ICPConvergenceCriteria(1e-6, 1e-6, int(iters)),
        )
        current = np.array(res.transformation, dtype=np.float64)  # a copy, not a view
        fitness.append(float(res.fitness))
    dt, dr = correction_size(init, current)
    reason = _gate(
        fitness[fitness_level],
        dt,
        dr,
        min_fitness=min_fitness,
        max_correction_m=max_correction_m,
        max_correction_deg=max_correction_deg,
        rmse=res.inlier_rmse,
        max_rmse_m=max_rmse_m,
    )
    accepted = not reason
    if not accepted:
        log.info("ICP refinement %s rejected: %s", label, reason)
    info = None
    if information:
        info = np.asarray(
            reg.get_information_matrix_from_point_clouds(
                source, target, float(schedule[-1][0]), current if accepted else init
            )
        )
    return IcpResult(
        current if accepted else init,
        current,
        float(res.fitness),
        float(res.inlier_rmse),
        accepted,
        reason,
        dt,
        dr,
        info,
    )
