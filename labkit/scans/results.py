"""A scan's result, its log and its timing."""

from __future__ import annotations

import dataclasses
import time
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

import numpy as np

from labkit.camera import Frame
from labkit.errors import ConfigError
from labkit.recon import registration
from labkit.scans.params import (
    ScanParams,
)

if TYPE_CHECKING:
    pass

# --------------------------------------------------------------------------------------------
# Results and timing
# --------------------------------------------------------------------------------------------


class Timer:
    """Wall-clock time per processing stage (seconds), accumulated over calls."""

    def __init__(self) -> None:
        self.times: dict[str, float] = {}

    @contextmanager
    def stage(self, name: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.times[name] = self.times.get(name, 0.0) + time.perf_counter() - t0

    @property
    def total(self) -> float:
        return float(sum(self.times.values()))


@dataclasses.dataclass
class ScanResult:
    """Everything a scan produced, stage by stage.

    Attributes
    ----------
    frames : captured frames, stamped with the pose the rig believed
    clouds : per-frame (or per-panorama) processed world-frame clouds, after refinement
    cloud : the fused cloud
    mesh : the mesh (None when meshing was off)
    poses : (N, 4, 4) final ``T_world_cam`` per frame (after any refinement)
    believed_poses : (N, 4, 4) poses from the commanded angles / odometry
    true_poses : (N, 4, 4) or None, ground truth (simulator only)
    icp : list of :class:`labkit.recon.registration.IcpResult` (empty without ICP)
    log : human-readable notes (rejected refinements, ...)
    timer : per-stage processing times
    time_acquisition_sim_s : simulated servo, settling and drive time (None on real hardware)
    extra : procedure-specific results (stop poses, uncertainties, ...)
    mesh_method : what made ``mesh``: "poisson" or "tsdf" (None without a mesh)
    params : the procedure's parameters (:mod:`labkit.scans.params`)
    """

    frames: list[Frame]
    clouds: list[Any]
    cloud: Any
    mesh: Any
    poses: np.ndarray
    believed_poses: np.ndarray
    true_poses: np.ndarray | None
    icp: list[registration.IcpResult]
    log: list[str]
    timer: Timer
    time_acquisition_sim_s: float | None
    extra: dict[str, Any] = dataclasses.field(default_factory=dict)
    mesh_method: str | None = None
    params: ScanParams | None = None


def _result(
    *,
    frames: list[Frame],
    truths: list[Any],
    poses,
    clouds: list[Any],
    fused,
    mesh,
    icp: list[registration.IcpResult],
    notes: list[str],
    timer: Timer,
    sim_time: float | None,
    params: ScanParams,
    extra: dict[str, Any] | None = None,
    mesh_method: str = "poisson",
) -> ScanResult:
    """Assemble a ScanResult; true poses only when every frame has ground truth."""
    believed = np.array([f.T_world_cam for f in frames])
    true = None
    if truths and all(g is not None for g in truths):
        true = np.array([g.T_world_cam for g in truths])
    return ScanResult(
        frames=frames,
        clouds=clouds,
        cloud=fused,
        mesh=mesh,
        poses=np.asarray(poses),
        believed_poses=believed,
        true_poses=true,
        icp=icp,
        log=notes,
        timer=timer,
        time_acquisition_sim_s=sim_time,
        extra=extra or {},
        mesh_method=mesh_method if mesh is not None else None,
        params=params,
    )


def _params(cls: type[ScanParams], params: ScanParams | None, overrides: dict[str, Any]):
    """``params`` (the TOML's defaults when None) with ``overrides`` applied (checked)."""
    if params is None:
        params = cls.defaults()
    elif not isinstance(params, cls):
        raise ConfigError(f"params: expected {cls.__name__}, got {type(params).__name__}")
    return params.replace(**overrides) if overrides else params


def _sim_time(*devices: Any) -> float | None:
    """Simulated time of the devices that keep one (max: they share one clock), else None."""
    times = [d.sim_time_s for d in devices if d is not None and hasattr(d, "sim_time_s")]
    return float(max(times)) if times else None


def _settle(servo: Any, settle_s: float) -> None:
    """Wait for the pan head to settle: real time on hardware; a simulated servo counts its
    settling time itself (``sim_time_s``)."""
    if settle_s > 0 and not hasattr(servo, "sim_time_s"):
        time.sleep(settle_s)


@dataclasses.dataclass(frozen=True)
class PoseTruth:
    """What a scan keeps of a simulated frame's ground truth: its true camera pose (the
    renderer's arrays, several MB a frame, are not kept)."""

    T_world_cam: np.ndarray


def _ground_truth(camera: Any) -> PoseTruth | None:
    if not hasattr(camera, "ground_truth"):
        return None
    return PoseTruth(np.array(camera.ground_truth().T_world_cam, dtype=np.float64))
