"""Experiment 1's procedure: the figure on the turntable."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from labkit.camera import Frame
from labkit.recon import fusion
from labkit.scans.capture import _check_replayed, _replay_queue
from labkit.scans.clouds import figure_frame_cloud
from labkit.scans.panorama import acquire_panorama, place_frames
from labkit.scans.params import (
    FigureScanParams,
)
from labkit.scans.results import ScanResult, Timer, _params, _result, _sim_time
from labkit.scans.surface import mesh_cloud

if TYPE_CHECKING:
    from labkit.devices.base import Camera, PanServo, Rig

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

    Parameters mirror Study A (:class:`labkit.scans.params.FigureScanParams`, values in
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
