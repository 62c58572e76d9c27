"""The depth study's protocol, shared by its environments and its held-out sequences: the
camera path, the sensor, the far-wall mask, the weight sets, the correction and the pooled
statistics."""


from __future__ import annotations

from typing import Any

import numpy as np

from labkit.camera import pixel_rays, realsense_preset
from labkit.depth import align as al
from labkit.depth import metrics as mt
from labkit.devices.sim import default_renderer
from labkit.errors import ConfigError
from labkit.progress import progress
from labkit.sim import (
    DepthSensorConfig,
    d415_rgb,
)


def camera_poses(T_start: np.ndarray, n_frames: int, dt_s: float, speed_mps: float) -> list:
    """Poses ``T_world_cam`` moving along the camera's optical axis (+z) at ``speed_mps``."""
    out = []
    for k in range(n_frames):
        T = np.array(T_start, dtype=np.float64)
        T[:3, 3] += T[:3, 2] * speed_mps * dt_s * k
        out.append(T)
    return out


def _sensor(config: dict[str, Any]):
    model = str(config["sensor_model"])
    w, h = int(config["width"]), int(config["height"])
    intr = realsense_preset(model, "depth", 640, 480)
    if (w, h) != (640, 480):
        intr = intr.scaled(w, h)
    return DepthSensorConfig(intrinsics=intr, model=model), d415_rgb()


def render_environment(scene, config: dict[str, Any], seed: int, T_start=None) -> list:
    """The frames of one environment: list of :class:`labkit.sim.RenderResult`, from
    ``T_start`` (default ``scene.meta["T_world_cam_start"]``)."""
    dcfg, ccfg = _sensor(config)
    poses = camera_poses(
        scene.meta["T_world_cam_start"] if T_start is None else T_start,
        int(config["n_frames"]),
        float(config["frame_dt_s"]),
        float(config["speed_mps"]),
    )
    rng = np.random.default_rng([int(seed), int(scene.meta.get("environment", 0)), 4])
    render = default_renderer()  # render_frame, through the render cache when it is on
    return [render(scene, T, rng, depth_config=dcfg, color_config=ccfg)
            for T in progress(poses, desc="render", unit="frame")]


def far_wall_mask(frame, scene, tol_m: float = 0.05) -> np.ndarray:
    """Pixels whose true surface lies within ``tol_m`` of the far-wall plane.

    The plane is ``scene.planes["far_wall"]``, so what is mounted flush on the wall (env 1's
    wood panelling, 2 cm proud) counts as wall: the distance "known from localisation" is
    the wall's, and the panel is where the wall is seen once the camera is close.

    Parameters
    ----------
    frame : RenderResult (``gt_depth``, ``intrinsics``, ``T_world_cam``)
    scene : Scene with ``planes["far_wall"]`` (else the ``far_wall_id`` object is used)

    Returns
    -------
    (H, W) bool
    """
    if "far_wall" not in scene.planes:
        return frame.object_id == scene.meta["far_wall_id"]
    n, off = scene.planes["far_wall"]
    xy = pixel_rays(frame.intrinsics)
    z = frame.gt_depth.astype(np.float64)
    pts = np.concatenate([xy * z[..., None], z[..., None]], axis=-1)
    T = frame.T_world_cam
    world = pts @ T[:3, :3].T + T[:3, 3]
    return (z > 0) & (np.abs(world @ np.asarray(n) + off) < tol_m)


def _check_weight_sets(weight_sets, n_members: int, where: str) -> list[list[float]]:
    out = []
    for ws in weight_sets:
        w = [float(x) for x in ws]
        if len(w) != n_members or min(w) < 0 or sum(w) <= 0:
            raise ConfigError(
                f"{where}: weight set {list(ws)}; give {n_members} non-negative weights (one per "
                "member, not all zero)"
            )
        out.append(w)
    return out


def _study_correct(preds, reals, walls, n_sf: int, scale_estimator: str = "polyfit"):
    """The study's correction of a sequence: its alignments and the corrected maps."""
    als = al.align_study(preds, reals, walls, n_sf, scale_estimator=scale_estimator)
    return als, [a.apply(p) for a, p in zip(als, preds, strict=True)]


def _pooled_stats(refs, corrected, step_px: int, masks=None) -> dict[str, Any]:
    """:func:`labkit.depth.metrics.error_stats` of the grid errors of all frames pooled
    (``masks``: one per frame, or None)."""
    masks = [None] * len(refs) if masks is None else masks
    e = [
        mt.grid_errors(r, c, step_px, mask=m)["err_pct"]
        for r, c, m in zip(refs, corrected, masks, strict=True)
    ]
    return mt.error_stats(np.concatenate(e))


def _picklable(obj: Any) -> bool:
    """Whether ``obj`` can be sent to a worker process."""
    import pickle

    try:
        pickle.dumps(obj)
    except (TypeError, AttributeError, pickle.PicklingError):
        return False
    return True
