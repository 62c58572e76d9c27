"""View refinement: the pan head's own error, yaw-only ICP and its loop closure."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from labkit.errors import ConfigError
from labkit.recon import fusion, registration

if TYPE_CHECKING:
    pass

# View refinement: the pan head's own error
# --------------------------------------------------------------------------------------------


def _icp_pair(
    source, target, voxel_m: float | None, source_voxel_m: float | None = None, **refine_kw
) -> registration.IcpResult:
    """Gated :func:`labkit.recon.registration.refine` of ``source`` to ``target`` from the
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
