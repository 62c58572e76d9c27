"""The settings of a reconstruction (:class:`ReconstructionParams`).

Their one home of defaults is ``experiments/reconstruct.toml``, read once when this module is
imported: every field's default is the TOML's value (lengths written 0.0 there are derived
from the scene and are ``None`` here; lists become tuples), and a field the TOML lacks, or a
TOML key that is no field, stops the import with the file named. ``labkit reconstruct`` loads
the same file through :func:`labkit.config.load_config` (``[quick]``, ``--set``
type-checked), as every experiment does.
"""

from __future__ import annotations

import dataclasses
import logging
from typing import Any

from labkit.config import config_path, load_config
from labkit.errors import ConfigError

log = logging.getLogger(__name__)

#: the command's name, and the stem of its TOML (``experiments/reconstruct.toml``)
COMMAND = "reconstruct"
#: how the sequence is read: TOML keys of the command that are not reconstruction settings
SEQUENCE_KEYS = ("stride", "max_frames")

ODOMETRY_METHODS = ("dense", "icp", "hybrid", "given")
MOTION_MODELS = ("static", "constant_velocity")
#: settings that are None unless given (then derived from the scene or the camera)
_DERIVED = ("voxel_m", "max_step_m", "tsdf_voxel_m", "keyframe_step_deg", "loop_max_angle_deg")


def as_params_values(config: dict[str, Any]) -> dict[str, Any]:
    """TOML values as the dataclass holds them: a derived length given as 0 (or "auto",
    "none", "") is None, ``icp_schedule`` and ``dense_iterations`` are tuples."""
    values = dict(config)
    for key in _DERIVED:
        if values.get(key) in (0, 0.0, "auto", "none", ""):
            values[key] = None
    if "icp_schedule" in values:
        values["icp_schedule"] = tuple(tuple(level) for level in values["icp_schedule"])
    if "dense_iterations" in values:
        values["dense_iterations"] = tuple(values["dense_iterations"])
    return values


def _toml_defaults() -> dict[str, Any]:
    config = load_config(COMMAND)
    for key in ("seed", "quick", *SEQUENCE_KEYS):
        config.pop(key, None)
    return as_params_values(config)


_DEFAULTS = _toml_defaults()


def _d(name: str) -> Any:
    """The default of field ``name``: its value in ``reconstruct.toml``."""
    if name not in _DEFAULTS:
        raise ConfigError(
            f"{config_path(COMMAND)}: no value for the reconstruction setting {name!r}; every "
            "field of ReconstructionParams needs one there (it is their one home of defaults)"
        )
    return _DEFAULTS[name]


@dataclasses.dataclass(frozen=True)
class ReconstructionParams:
    """Every setting of :func:`reconstruct` (defaults: ``experiments/reconstruct.toml``).

    Lengths that are ``None`` are derived from the scene (see the module docstring).

    Attributes
    ----------
    odometry : {"dense", "icp", "hybrid", "given"}
        "dense" (not the default: as accurate as "icp" or a little better on the shared
        Kinect frames, 1.6-2x slower, lost on the twin at 3 degrees a frame, and on depth
        with a lattice of holes it hands every frame to "icp"; docs/decisions.md): each
        frame registered against the TSDF model raycast from the last pose
        (:mod:`labkit.recon.dense`; geometric, with a photometric term when colour is registered
        and ``dense_photometric`` is set), a frame it loses tried by the sparse ICP path against the
        local map, then against the keyframes nearest the last pose, before it is given up.
        "icp": frame-to-model point-to-plane ICP on a sparse sample against the last
        keyframes (the fallback of "dense"). "hybrid": Open3D's frame-to-frame hybrid RGB-D
        odometry (photometric + geometric; needs colour registered to depth), or "given":
        each frame's own ``T_world_cam`` (a rig's or a dataset's poses) is used as it is, and
        only keyframes, loop closure and the TSDF run.
    motion_model : {"static", "constant_velocity"}
        ICP's initial guess: the last pose, or the last motion repeated; the other one is
        tried when the first fails. "static" is the default because frame-to-model ICP
        from a constant-velocity guess proved unstable on the shelf-bin sequence (an
        error of 1e-16 in the guess grew to 3 cm of drift).
    icp_points : int
        Point budget of a frame's ICP cloud; sets the ICP voxel when ``voxel_m`` is None.
    voxel_m : float or None, metres
        ICP voxel.
    icp_schedule : ((threshold_voxels, iterations), ...)
        Coarse-to-fine correspondence distances in ICP voxels.
    normals_radius_voxels, normals_max_nn : normal estimation (hybrid KD-tree search).
    min_fitness : float
        Tracking gate: share of a frame's points with a model point within the finest
        threshold. Below it the frame holds the last pose and counts as lost.
    min_consistency : float
        Second tracking gate (and loop-edge gate): share of image cells where the model,
        seen from the estimated pose, and the frame agree in depth
        (:func:`depth_consistency`). ICP alone can lock onto the floor of a room with the
        rest of the view wrong and still reach a high fitness; this catches it.
    max_step_m, max_step_deg : gate on the ICP correction of the constant-velocity
        prediction; ``max_step_m`` None: 0.25 x the scene depth.
    local_map_keyframes : int
        Keyframes that make up the model a frame is tracked against.
    keyframe_step : float
        A new keyframe when the camera moved more than this fraction of the scene depth...
    keyframe_step_deg : float or None, degrees
        ...or turned more than this since the last keyframe; None: 15 % of the camera's
        smaller field of view (about 85 % overlap with the last keyframe).
    loop_closure : bool
    loop_radius : float
        Candidate pairs: camera centres closer than this fraction of the scene depth...
    loop_max_angle_deg : float or None, degrees
        ...with optical axes within this angle (None: half the smaller field of view)...
    loop_min_gap : int
        ...and at least this many keyframes apart.
    loop_max_candidates : int
        Candidates tried per keyframe, nearest first.
    loop_min_fitness : float
        Verification gate of a loop edge (finest threshold).
    loop_max_correction : float
        Largest accepted loop correction of the odometry, as a fraction of the scene depth
        (rotation: ``loop_max_correction_deg``).
    loop_max_correction_deg : float
    depth_min_m, depth_max_m : depth used, metres.
    tsdf_voxel_m : float or None, metres
        TSDF voxel; None: half the ICP voxel.
    tsdf_trunc_voxels : float
    tsdf_min_observations : int
        Voxels seen fewer times are left out of the mesh.
    device : "auto", "cpu" or "cuda:0" for the TSDF volume.
    dense_iterations : iterations per pyramid level of dense tracking, coarse to fine
        (Open3D's own defaults, 10, 5, 3: with 6, 3, 1 the twin's 3-degree arc drifted three
        times as far; the shared Kinect frames moved by under 0.1 mm).
    dense_photometric : bool
        Add the photometric term (Open3D's ``Method.Hybrid``) where colour is registered to
        depth. Off by default: on the two registered-colour sequences with ground truth here
        it made tracking worse (Redwood synthetic 1.01 -> 3.23 mm ATE over 5 frames; the
        twin's 1-degree arc 4.98 -> 27.0 mm; docs/decisions.md).
    dense_depth_diff : float
        Largest depth difference of a dense correspondence, as a fraction of the scene depth
        (0.04: 7.6 cm at 1.9 m, Open3D's 7 cm default at Kinect range).
    dense_downsample : int
        Pixel stride of the dense tracking images; 0: 2 for frames wider than 400 pixels.
    dense_voxel_px : float
        With "dense" and no ``tsdf_voxel_m``: the TSDF voxel is this many pixel footprints
        at the scene's median depth (``dense_voxel_px * depth / fx``; 2: a Kinect at 1.9 m
        gets 6.5 mm, a close-range camera at 0.41 m 1.3 mm), never coarser than half the ICP
        voxel. Finer voxels than about two pixels get under one depth sample per frame.
    """

    odometry: str = _d("odometry")
    motion_model: str = _d("motion_model")
    icp_points: int = _d("icp_points")
    voxel_m: float | None = _d("voxel_m")
    icp_schedule: tuple[tuple[float, int], ...] = _d("icp_schedule")
    normals_radius_voxels: float = _d("normals_radius_voxels")
    normals_max_nn: int = _d("normals_max_nn")
    min_fitness: float = _d("min_fitness")
    min_consistency: float = _d("min_consistency")
    max_step_m: float | None = _d("max_step_m")
    max_step_deg: float = _d("max_step_deg")
    local_map_keyframes: int = _d("local_map_keyframes")
    keyframe_step: float = _d("keyframe_step")
    keyframe_step_deg: float | None = _d("keyframe_step_deg")
    loop_closure: bool = _d("loop_closure")
    loop_radius: float = _d("loop_radius")
    loop_max_angle_deg: float | None = _d("loop_max_angle_deg")
    loop_min_gap: int = _d("loop_min_gap")
    loop_max_candidates: int = _d("loop_max_candidates")
    loop_min_fitness: float = _d("loop_min_fitness")
    loop_max_correction: float = _d("loop_max_correction")
    loop_max_correction_deg: float = _d("loop_max_correction_deg")
    depth_min_m: float = _d("depth_min_m")
    depth_max_m: float = _d("depth_max_m")
    tsdf_voxel_m: float | None = _d("tsdf_voxel_m")
    tsdf_trunc_voxels: float = _d("tsdf_trunc_voxels")
    tsdf_min_observations: int = _d("tsdf_min_observations")
    device: str = _d("device")
    dense_iterations: tuple[int, ...] = _d("dense_iterations")
    dense_photometric: bool = _d("dense_photometric")
    dense_depth_diff: float = _d("dense_depth_diff")
    dense_downsample: int = _d("dense_downsample")
    dense_voxel_px: float = _d("dense_voxel_px")

    def __post_init__(self) -> None:
        if self.odometry not in ODOMETRY_METHODS:
            raise ConfigError(f"odometry={self.odometry!r}: choose one of {ODOMETRY_METHODS}")
        if self.motion_model not in MOTION_MODELS:
            raise ConfigError(
                f"motion_model={self.motion_model!r}: choose one of {MOTION_MODELS}"
            )
        positive = (
            "icp_points normals_radius_voxels normals_max_nn max_step_deg local_map_keyframes "
            "keyframe_step loop_radius loop_max_candidates "
            "loop_max_correction loop_max_correction_deg depth_max_m tsdf_trunc_voxels "
            "tsdf_min_observations dense_depth_diff dense_voxel_px"
        ).split()
        for name in positive:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
                raise ConfigError(f"reconstruction {name}={value!r}: must be a positive number")
        for name in _DERIVED:
            value = getattr(self, name)
            if value is not None and not (isinstance(value, (int, float)) and value > 0):
                raise ConfigError(f"reconstruction {name}={value!r}: a positive length or None")
        for name in ("min_fitness", "loop_min_fitness", "min_consistency"):
            if not 0 <= getattr(self, name) <= 1:
                raise ConfigError(f"reconstruction {name}={getattr(self, name)!r}: in [0, 1]")
        if not 0 <= self.depth_min_m < self.depth_max_m:
            raise ConfigError(
                f"depth_min_m={self.depth_min_m}, depth_max_m={self.depth_max_m}: need "
                "0 <= depth_min_m < depth_max_m"
            )
        sched = tuple((float(t), int(i)) for t, i in self.icp_schedule)
        if not sched or any(t <= 0 or i < 1 for t, i in sched):
            raise ConfigError(
                f"icp_schedule={self.icp_schedule!r}: a list of (threshold_voxels > 0, "
                "iterations >= 1), coarse to fine"
            )
        object.__setattr__(self, "icp_schedule", sched)
        iters = tuple(int(n) for n in self.dense_iterations)
        if not iters or any(n < 1 for n in iters):
            raise ConfigError(
                f"dense_iterations={self.dense_iterations!r}: iterations per pyramid level, "
                "coarse to fine, each >= 1 (e.g. [6, 3, 1])"
            )
        object.__setattr__(self, "dense_iterations", iters)
        if not isinstance(self.dense_downsample, int) or self.dense_downsample < 0:
            raise ConfigError(
                f"dense_downsample={self.dense_downsample!r}: a pixel stride >= 1, or 0 (auto)"
            )
        if not isinstance(self.loop_min_gap, int) or self.loop_min_gap < 1:
            raise ConfigError(f"loop_min_gap={self.loop_min_gap!r}: an integer >= 1")

    @classmethod
    def from_config(cls, config: dict[str, Any]) -> ReconstructionParams:
        """From a config dict (TOML values; unknown keys are refused, naming the known)."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(config) - names)
        if unknown:
            raise ConfigError(f"unknown reconstruction settings {unknown}; known: {sorted(names)}")
        values = as_params_values(config)
        return cls(**values)


_FIELDS = sorted(f.name for f in dataclasses.fields(ReconstructionParams))
if sorted(set(_DEFAULTS) - set(_FIELDS)):
    raise ConfigError(
        f"{config_path(COMMAND)}: {sorted(set(_DEFAULTS) - set(_FIELDS))} are no reconstruction "
        f"settings (nor {list(SEQUENCE_KEYS)}); known: {_FIELDS}"
    )
