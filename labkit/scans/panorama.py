"""Panoramas: one pan's frames and clouds."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from labkit.camera import Frame
from labkit.poses import invert
from labkit.recon import registration
from labkit.scans.capture import capture_pan
from labkit.scans.refine import refine_views
from labkit.scans.results import Timer

if TYPE_CHECKING:
    from labkit.devices.base import Camera, PanServo, Rig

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
