"""The parameters of the three scan procedures: one frozen dataclass each, built from the
experiment's TOML, which is the one source of their defaults.

``experiments/figure_scan.toml`` (``room_scan.toml``, ``mobile_scan.toml``) holds every value;
:meth:`ScanParams.defaults` reads it, :meth:`ScanParams.from_config` takes a loaded config
(:func:`labkit.config.load_config`) and refuses a key that nothing reads (a mistyped key
must not fall back to a default silently), and :meth:`ScanParams.replace` changes named
values with the type checks of ``--set``. The dataclasses carry no default values of their
own, so no value can disagree with the TOML.

A config holds more than the procedure's parameters: the rig geometry, the sensor, the scene
and the metrics (:attr:`ScanParams.OTHER_KEYS`); those are read by
:mod:`labkit.scans.experiments`.
"""

from __future__ import annotations

import dataclasses
import difflib
from typing import Any, ClassVar

from labkit.config import check_type, load_config
from labkit.errors import ConfigError

__all__ = [
    "ScanParams",
    "PanCloudParams",
    "MeshParams",
    "FigureScanParams",
    "RoomScanParams",
    "MobileScanParams",
]

#: keys every loaded config has (added by load_config)
_RUN_KEYS = frozenset({"seed", "quick"})


def _freeze(value: Any) -> Any:
    """TOML lists as tuples (a frozen dataclass should hold immutable values)."""
    if isinstance(value, list):
        return tuple(_freeze(v) for v in value)
    return value


class ScanParams:
    """Shared behaviour of the parameter dataclasses (see the module docstring)."""

    #: the experiment whose TOML holds the defaults
    EXPERIMENT: ClassVar[str] = ""
    #: config keys that are not the procedure's (rig, sensor, scene, metrics)
    OTHER_KEYS: ClassVar[frozenset[str]] = frozenset()

    @classmethod
    def names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def from_config(cls, config: dict[str, Any]):
        """The procedure's parameters from a loaded config.

        Raises
        ------
        ConfigError
            A config key that is neither a parameter nor one of :attr:`OTHER_KEYS` (naming
            the closest known key), or a parameter the config lacks.
        """
        names = cls.names()
        known = set(names) | cls.OTHER_KEYS | _RUN_KEYS
        unknown = sorted(set(config) - known)
        if unknown:
            hints = []
            for key in unknown:
                close = difflib.get_close_matches(key, sorted(known), n=1)
                hints.append(f"{key!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
            raise ConfigError(
                f"{cls.EXPERIMENT} config: unknown key(s) {', '.join(hints)}: nothing reads "
                f"them, so they would be ignored. Fix the spelling in "
                f"experiments/{cls.EXPERIMENT.replace('-', '_')}.toml or the --set"
            )
        missing = [n for n in names if n not in config]
        if missing:
            raise ConfigError(
                f"{cls.EXPERIMENT} config lacks {missing}: every parameter of the procedure "
                f"has its value in experiments/{cls.EXPERIMENT.replace('-', '_')}.toml"
            )
        return cls(**{n: _freeze(config[n]) for n in names})

    @classmethod
    def defaults(cls, quick: bool = False):
        """The parameters of the experiment's TOML (with its ``[quick]`` values when
        ``quick``)."""
        return cls.from_config(load_config(cls.EXPERIMENT, quick=quick))

    def replace(self, **changes: Any):
        """A copy with ``changes`` (keyword = parameter name), each type-checked against
        the current value as ``--set`` is (an int is fine for a float)."""
        names = self.names()
        bad = [k for k in changes if k not in names]
        if bad:
            close = {k: difflib.get_close_matches(k, names, n=1) for k in bad}
            hint = "; ".join(
                f"{k!r}" + (f" (did you mean {c[0]!r}?)" if c else "") for k, c in close.items()
            )
            raise ConfigError(
                f"{type(self).__name__}: no parameter {hint}; parameters: {list(names)}"
            )
        checked = {
            k: _freeze(check_type(k, v, getattr(self, k), where=type(self).__name__))
            for k, v in changes.items()
        }
        return dataclasses.replace(self, **checked)

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class FigureScanParams(ScanParams):
    """:func:`labkit.scans.figure_scan`: ``stops`` views at ``360 / stops`` deg.

    Attributes (units in the names; values in ``experiments/figure_scan.toml``)
    ----------
    stops, settle_s : views and settling time after each move
    crop_center, crop_size : the object's box (metres, world frame)
    normals_radius_m, normals_max_nn : per-view normals (hybrid KD-tree search)
    sor_neighbors, sor_std_ratio : statistical outlier removal per view and before meshing
    stride : pixel stride of the back-projection
    icp, icp_* : optional gated ICP of each view against the views before it
    mesh, mesh_voxel_m, poisson_depth, density_quantile, smooth_iterations : Poisson meshing
    """

    stops: int
    settle_s: float
    crop_center: tuple[float, ...]
    crop_size: tuple[float, ...]
    normals_radius_m: float
    normals_max_nn: int
    sor_neighbors: int
    sor_std_ratio: float
    stride: int
    icp: bool
    icp_threshold_m: float
    icp_max_iterations: int
    icp_min_fitness: float
    icp_max_correction_m: float
    icp_max_correction_deg: float
    mesh: bool
    mesh_voxel_m: float
    poisson_depth: int
    density_quantile: float
    smooth_iterations: int

    EXPERIMENT: ClassVar[str] = "figure-scan"
    OTHER_KEYS: ClassVar[frozenset[str]] = frozenset(
        {
            "object",
            "scene_seed",
            "radius_m",
            "eccentricity_m",
            "height_m",
            "tilt_deg",
            "radius_error_m",
            "eccentricity_error_m",
            "width",
            "height",
            "tau_mm",
            "gt_samples",
            "voxel_gap_m",
        }
    )


@dataclasses.dataclass(frozen=True)
class PanCloudParams:
    """Per-view clouds of a room-scale pan and the normals of their fusion (the room and
    mobile scans): depth cut ``depth_max_m``; the study's clouds (``mesh_method="poisson"``):
    pixel ``stride``, voxel ``voxel_m``, outlier removal ``sor_neighbors`` /
    ``sor_std_ratio``, normals of the fused cloud ``normals_radius_m`` / ``normals_max_nn``;
    labkit's registration clouds (``"tsdf"``): voxel ``registration_voxel_m``."""

    depth_max_m: float
    registration_voxel_m: float
    stride: int
    voxel_m: float
    sor_neighbors: int
    sor_std_ratio: float
    normals_radius_m: float
    normals_max_nn: int


@dataclasses.dataclass(frozen=True)
class MeshParams:
    """The mesh of a room or mobile scan: ``mesh`` on/off, ``mesh_method`` ("poisson": the
    study's screened Poisson of the fused cloud, octree ``poisson_depth``, density trimming
    ``density_quantile``, ``smooth_iterations``; "tsdf": a TSDF volume of ``tsdf_voxel_m``
    voxels truncated at ``tsdf_trunc_voxels`` voxels, with the frames' colour when
    ``tsdf_color``)."""

    mesh: bool
    mesh_method: str
    poisson_depth: int
    density_quantile: float
    smooth_iterations: int
    tsdf_voxel_m: float
    tsdf_trunc_voxels: float
    tsdf_color: bool


@dataclasses.dataclass(frozen=True)
class RoomScanParams(ScanParams, PanCloudParams, MeshParams):
    """:func:`labkit.scans.room_scan`: a full pan at ``step_deg``, pure yaw placement.

    Attributes (values in ``experiments/room_scan.toml``)
    ----------
    step_deg, settle_s : pan step (divides 360) and settling time
    depth_max_m, stride, voxel_m, sor_neighbors, sor_std_ratio : per-view clouds
    normals_radius_m, normals_max_nn : normals of the fused cloud
    icp, icp_voxel_m, icp_iterations, icp_min_fitness, icp_max_correction_m,
    icp_max_correction_deg, icp_against, icp_close_loop : the yaw-only sector ICP
    mesh, mesh_method, poisson_depth, density_quantile, smooth_iterations, tsdf_voxel_m,
    tsdf_trunc_voxels, tsdf_color : the mesh
    """

    step_deg: float
    settle_s: float
    icp: bool
    icp_voxel_m: float
    icp_iterations: int
    icp_min_fitness: float
    icp_max_correction_m: float
    icp_max_correction_deg: float
    icp_against: str
    icp_close_loop: bool

    EXPERIMENT: ClassVar[str] = "room-scan"
    OTHER_KEYS: ClassVar[frozenset[str]] = frozenset(
        {"scene_seed", "camera_height_m", "radius_m", "width", "height", "tau_mm", "gt_samples"}
    )


@dataclasses.dataclass(frozen=True)
class MobileScanParams(ScanParams, PanCloudParams, MeshParams):
    """:func:`labkit.scans.mobile_scan`: hop and spin.

    Attributes (values in ``experiments/mobile_scan.toml``)
    ----------
    stops, hop_m : panoramas and the encoder hop between them
    pan_stops, pan_step_deg, settle_s : each panorama's pan
    depth_max_m, stride, voxel_m, sor_neighbors, sor_std_ratio : per-view clouds
    normals_radius_m, normals_max_nn : normals of the fused cloud
    icp_gate_m : ICP of a panorama only when the odometric uncertainty exceeds it
    icp_threshold_m, icp_iterations, icp_voxel_m : the study's ICP level
    icp_min_fitness : gate of the panorama ICP and of the pose graph's edges
    icp_fine_levels, icp_fine_iterations : finer levels after it (half the voxel, 0.4 x the
        threshold each)
    icp_max_correction_margin_deg : added to 3 sigma of the yaw uncertainty in the gate
    sector_icp, sector_icp_iterations, sector_icp_min_fitness, sector_icp_max_correction_deg :
        the yaw-only ICP between the views of one panorama
    uncertainty_* : the odometric uncertainty model (:func:`labkit.scans.odometric_uncertainty_m`)
    pose_graph, pose_graph_max_correction_m : the pose graph over the stops
    return_to_start : drive back to the first stop after the last panorama
    mesh, mesh_method, poisson_depth, density_quantile, smooth_iterations, tsdf_voxel_m,
    tsdf_trunc_voxels, tsdf_color : the mesh
    """

    stops: int
    hop_m: float
    pan_stops: int
    pan_step_deg: float
    settle_s: float
    icp_gate_m: float
    icp_threshold_m: float
    icp_iterations: int
    icp_voxel_m: float
    icp_min_fitness: float
    icp_fine_levels: int
    icp_fine_iterations: int
    icp_max_correction_margin_deg: float
    sector_icp: bool
    sector_icp_iterations: int
    sector_icp_min_fitness: float
    sector_icp_max_correction_deg: float
    uncertainty_drift_per_m: float
    uncertainty_heading_sigma_deg: float
    uncertainty_pan_sigma_deg: float
    uncertainty_lever_arm_m: float
    uncertainty_heading: bool
    pose_graph: bool
    pose_graph_max_correction_m: float
    return_to_start: bool

    EXPERIMENT: ClassVar[str] = "mobile-scan"
    OTHER_KEYS: ClassVar[frozenset[str]] = frozenset(
        {
            "scene",
            "scene_seed",
            "start",
            "drift_stops",
            "drift_start",
            "bracket_offset_m",
            "camera_height_m",
            "width",
            "height",
            "tau_mm",
            "gt_samples",
        }
    )
