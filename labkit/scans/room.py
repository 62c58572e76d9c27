"""Experiment 2's procedure: the 360 deg pan on the spot."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from labkit.camera import Frame
from labkit.errors import ConfigError
from labkit.scans.capture import _check_replayed, _replay_queue
from labkit.scans.clouds import _sector_voxels, view_clouds
from labkit.scans.panorama import acquire_panorama, place_frames
from labkit.scans.params import (
    RoomScanParams,
)
from labkit.scans.results import ScanResult, Timer, _params, _result, _sim_time
from labkit.scans.surface import check_mesh_options, fuse_and_mesh

if TYPE_CHECKING:
    from labkit.devices.base import Camera, PanServo, Rig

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

    Parameters: :class:`labkit.scans.params.RoomScanParams` (values in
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
