"""Experiments 1-3 on the simulated rig: set-up from a config, metrics against ground truth,
figures, and the studies of what Study A only guessed.

``python -m labkit run figure-scan | room-scan | mobile-scan`` calls the ``run_*`` functions
here with the values of ``experiments/<name>.toml``; the notebooks call the same building
blocks stage by stage.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from labkit import io, metrics, plots, results, scans
from labkit.atomic import atomic_write_text
from labkit.camera import Frame, realsense_preset
from labkit.devices import open_camera, open_rover, open_servo
from labkit.devices.sim import SimRig
from labkit.errors import ConfigError
from labkit.meshing import mesh_points
from labkit.parallel import map_jobs
from labkit.rig import PanRig, RoverPanRig, TurntableRig
from labkit.scan_params import FigureScanParams, MobileScanParams, RoomScanParams
from labkit.sim import scenes
from labkit.sim.sensor import DepthSensorConfig
from labkit.sim.truth import (
    figure_truth,
    plain_wall,
    reachable_mask,
    reachable_positions,
    room_truth_samples,
)

__all__ = [
    "depth_config",
    "HardwareRig",
    "open_devices",
    "run_scan",
    "ScanKind",
    "SCANS",
    "FIGURE_SCAN",
    "ROOM_SCAN",
    "MOBILE_SCAN",
    "scan_kind",
    "scan_sim",
    "figure_scan_sim",
    "room_scan_sim",
    "mobile_scan_sim",
    "figure_geometry",
    "room_geometry",
    "mobile_geometry",
    "scan_setup",
    "scan_kwargs",
    "make_figure_rig",
    "make_room_rig",
    "make_mobile_rig",
    "figure_truth",
    "figure_metrics",
    "room_metrics",
    "mobile_metrics",
    "room_mesh_metrics",
    "both_paths",
    "path_table",
    "fragments",
    "plot_views",
    "render_clouds",
    "FRAMES_DIR",
    "scan_frames",
    "finish_run",
    "metrics_table",
    "wide",
    "figure_variants",
    "room_step_study",
    "static_vs_mobile_metrics",
    "static_vs_mobile_values",
    "coverage_metrics",
    "variant_metrics",
]


# --------------------------------------------------------------------------------------------
# Set-up
# --------------------------------------------------------------------------------------------


def depth_config(width: int = 640, height: int = 480, model: str = "D435i", **kw: Any):
    """D4xx depth sensor config at any resolution (presets at 640/848 x 480, scaled below)."""
    try:
        intr = realsense_preset(model, "depth", width, height)
    except ConfigError:
        intr = realsense_preset(model, "depth", 640, 480).scaled(width, height)
    return DepthSensorConfig(width=width, height=height, intrinsics=intr, model=model, **kw)


def _scene(config: dict[str, Any]):
    kind = config.get("object", config.get("scene", "figurine"))
    seed = int(config.get("scene_seed", 0))
    if kind == "figurine":
        return scenes.figurine(seed)
    if kind == "bunny":
        return scenes.bunny()
    if kind == "room":
        return scenes.room(seed)
    if kind == "office":
        return scenes.office_room(seed)
    raise ConfigError(f"object/scene {kind!r}: use 'figurine', 'bunny', 'room' or 'office'")


def figure_geometry(config: dict[str, Any]) -> TurntableRig:
    """The turntable geometry a figure-scan config assumes (the code's model of the rig)."""
    return TurntableRig(
        radius_m=config["radius_m"],
        eccentricity_m=config["eccentricity_m"],
        height_m=config["height_m"],
        tilt_deg=config["tilt_deg"],
    )


def room_geometry(config: dict[str, Any]) -> PanRig:
    """The pan head of a room-scan config."""
    return PanRig(height_m=config["camera_height_m"], radius_m=config["radius_m"])


def mobile_geometry(config: dict[str, Any]) -> RoverPanRig:
    """The rover's pan bracket of a mobile-scan config."""
    return RoverPanRig(
        bracket_offset_m=config["bracket_offset_m"], height_m=config["camera_height_m"]
    )


def _room_scene(config: dict[str, Any]):
    return _scene({**config, "scene": config.get("scene", "room")})


def make_figure_rig(config: dict[str, Any], scene=None):
    """The simulated turntable rig of a figure-scan config (assumed and true geometry)."""
    rig = figure_geometry(config)
    true_rig = TurntableRig(
        radius_m=config["radius_m"] + config["radius_error_m"],
        eccentricity_m=config["eccentricity_m"] + config["eccentricity_error_m"],
        height_m=config["height_m"],
        tilt_deg=config["tilt_deg"],
    )
    scene = scene if scene is not None else _scene(config)
    sim = SimRig.turntable(
        scene,
        seed=config["seed"],
        rig=rig,
        true_rig=true_rig,
        depth_config=depth_config(config["width"], config["height"]),
    )
    sim.setup = scan_setup(config)
    return sim


def make_room_rig(config: dict[str, Any], scene=None):
    """The simulated pan rig of a room-scan config, in its scene (default: the room)."""
    scene = scene if scene is not None else _room_scene(config)
    rig = room_geometry(config)
    sim = SimRig.pan(
        scene,
        seed=config["seed"],
        rig=rig,
        depth_config=depth_config(config["width"], config["height"]),
    )
    sim.setup = scan_setup(config)
    return sim


def make_mobile_rig(config: dict[str, Any], scene=None):
    """The simulated rover of a mobile-scan config, in its scene (default: the room)."""
    scene = scene if scene is not None else _room_scene(config)
    rig = mobile_geometry(config)
    start = tuple(config["start"])
    sim = SimRig.mobile(
        scene,
        seed=config["seed"],
        rig=rig,
        start=start,
        depth_config=depth_config(config["width"], config["height"]),
    )
    sim.setup = scan_setup(config)
    return sim


@dataclasses.dataclass
class HardwareRig:
    """Real (or played-back) devices plus the rig geometry; the same attributes as SimRig.

    ``scene`` is None: there is no ground truth, so the notebooks and experiments omit the
    metrics that need it.
    """

    camera: Any
    servo: Any
    rig: Any
    rover: Any = None
    scene: Any = None

    def close(self) -> None:
        for dev in (self.camera, self.servo, self.rover):
            if dev is not None:
                dev.close()

    def __enter__(self) -> HardwareRig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_devices(
    device: str,
    experiment: str,
    config: dict[str, Any],
    *,
    camera_serial: str | None = None,
    bag: str | None = None,
    servo_port: str | None = None,
    rover_port: str | None = None,
):
    """The devices of a scan notebook, by one parameter.

    Parameters
    ----------
    device : {"sim", "realsense", "bag"}
        ``sim``: the digital twin (with ground truth); ``realsense``: a live camera (by
        ``camera_serial`` or the only one) with the serial servo/rover on ``servo_port`` /
        ``rover_port``; ``bag``: a recording (``bag``) played through the same camera class,
        with the serial devices on their ports (or emulators' pseudo-terminals).
    experiment : a scan of :data:`SCANS` ("figure", "room", "mobile"), by key, by experiment
        name or as its :class:`ScanKind`
    """
    kind = scan_kind(experiment)
    if device == "sim":
        return kind.make_sim(config)
    if device not in ("realsense", "bag"):
        raise ConfigError(f"device={device!r}: use 'sim', 'realsense' or 'bag'")
    if servo_port is None:
        raise ConfigError("device='realsense'/'bag' needs servo_port= (python -m labkit devices)")
    if kind.rover and rover_port is None:
        raise ConfigError(f"the {kind.experiment} needs rover_port= (python -m labkit devices)")
    if device == "bag":
        if bag is None:
            raise ConfigError("device='bag' needs bag=<path of a .bag/.db3 recording>")
        camera = open_camera("bag", path=bag)
    else:
        camera = open_camera(
            "realsense", serial=camera_serial, width=config["width"], height=config["height"]
        )
    servo = open_servo("serial", port=servo_port)
    rover = open_rover("serial", port=rover_port) if kind.rover else None
    return HardwareRig(camera=camera, servo=servo, rig=kind.geometry(config), rover=rover)


# --------------------------------------------------------------------------------------------
# Ground truth and metrics
# --------------------------------------------------------------------------------------------


def fragments(cloud, eps_m: float = 0.004, min_points: int = 30) -> int:
    """Number of connected pieces of a cloud (DBSCAN, ``eps_m``) with >= ``min_points``."""
    import open3d as o3d

    if len(cloud.points) == 0:
        return 0
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        labels = np.asarray(cloud.cluster_dbscan(eps=eps_m, min_points=10))
    labels = labels[labels >= 0]
    if len(labels) == 0:
        return 0
    return int(np.sum(np.bincount(labels) >= min_points))


def _times(result: scans.ScanResult) -> dict[str, float]:
    out = {f"time_processing_{k}_s": float(v) for k, v in result.timer.times.items()}
    out["time_processing_s"] = result.timer.total
    if result.time_acquisition_sim_s is not None:
        out["time_acquisition_sim_s"] = float(result.time_acquisition_sim_s)
    return out


def _pose_errors(result: scans.ScanResult) -> dict[str, float]:
    if result.true_poses is None:
        return {}
    e_bel = np.linalg.norm(result.believed_poses[:, :3, 3] - result.true_poses[:, :3, 3], axis=1)
    e_fin = np.linalg.norm(result.poses[:, :3, 3] - result.true_poses[:, :3, 3], axis=1)
    return {
        "pose_err_believed_mm": 1000 * float(e_bel.mean()),
        "pose_err_final_mm": 1000 * float(e_fin.mean()),
    }


def _figure_truth(sim, config: dict[str, Any]):
    """:func:`labkit.sim.truth.figure_truth` of a figure rig's scene and true turntable, with
    the config's sample count, seed and crop box."""
    return figure_truth(
        sim.scene,
        sim.camera.true_rig,
        n=config["gt_samples"],
        seed=config["seed"],
        crop_center=config["crop_center"],
        crop_size=config["crop_size"],
    )


def figure_metrics(result: scans.ScanResult, truth, config: dict[str, Any]) -> dict[str, Any]:
    """Accuracy/completeness/F-score of the cloud and mesh against the observable truth."""
    samples, mesh, all_samples = truth
    tau = config["tau_mm"] / 1000
    m = metrics.reconstruction_metrics(result.cloud, samples, tau, gt_mesh=mesh)
    full = metrics.reconstruction_metrics(result.cloud, all_samples, tau, gt_mesh=mesh)
    m["completeness_full_surface_pct"] = full["completeness_pct"]
    m["voxel_gap_pct"] = metrics.voxel_gap_pct(result.cloud, samples, config["voxel_gap_m"])
    m["voxel_gap_m"] = config["voxel_gap_m"]
    m["fragments"] = fragments(result.cloud, 2 * config["tau_mm"] / 1000)
    if result.mesh is not None and len(result.mesh.triangles):
        mp = mesh_points(result.mesh, 100_000, config["seed"])
        mm = metrics.reconstruction_metrics(mp, samples, tau, gt_mesh=mesh)
        m.update(
            {
                "mesh_accuracy_mm": mm["accuracy_mm"],
                "mesh_completeness_pct": mm["completeness_pct"],
                "mesh_fscore": mm["fscore"],
                "mesh_triangles": int(len(result.mesh.triangles)),
            }
        )
    m["icp_accepted"] = int(sum(r.accepted for r in result.icp))
    m["icp_rejected"] = int(sum(not r.accepted for r in result.icp))
    return m | _pose_errors(result) | _times(result)


def _wall_rms(points, scene, key: str) -> dict[str, float]:
    """RMS of ``points`` on each plain wall of the scene to its true plane
    (``wall_rms_<key><wall>_mm``) and the means over the walls to the true and to a fitted
    plane (``wall_rms_<key>mm``, ``wall_rms_<key>fit_mm``); NaN without plain walls."""
    m, rms, rms_fit = {}, [], []
    for w in scene.meta.get("plain_walls", []):
        n, off, bounds = plain_wall(scene, w)
        r = metrics.wall_rms(points, n, off, band_m=0.1, bounds=bounds)
        m[f"wall_rms_{key}{w}_mm"] = r["wall_rms_mm"]
        rms.append(r["wall_rms_mm"])
        rms_fit.append(r["wall_rms_fit_mm"])
    m[f"wall_rms_{key}mm"] = float(np.nanmean(rms)) if rms else float("nan")
    m[f"wall_rms_{key}fit_mm"] = float(np.nanmean(rms_fit)) if rms else float("nan")
    return m


def room_mesh_metrics(
    result: scans.ScanResult, scene, config: dict[str, Any], truth, gt_mesh=None
) -> dict[str, Any]:
    """What :func:`room_metrics` measures on a scan's mesh, from 400 000 points sampled on it
    (seed ``config["seed"]``): accuracy, completeness and F-score against the ``truth``
    samples at ``tau_mm`` (``mesh_*`` keys, with ``mesh_method`` and ``mesh_triangles``) and
    the plain walls' RMS to the true and to a fitted plane (``wall_rms_*``). Empty without
    a mesh; NaN values are left out."""
    if result.mesh is None or len(result.mesh.triangles) == 0:
        return {}
    gt_mesh = gt_mesh if gt_mesh is not None else scene.mesh()
    pts = mesh_points(result.mesh, 400_000, config["seed"])
    mm = metrics.reconstruction_metrics(pts, truth, config["tau_mm"] / 1000, gt_mesh=gt_mesh)
    m = {
        "mesh_method": result.mesh_method,
        "mesh_accuracy_mm": mm["accuracy_mm"],
        "mesh_accuracy_median_mm": mm["accuracy_median_mm"],
        "mesh_completeness_pct": mm["completeness_pct"],
        "mesh_fscore": mm["fscore"],
        "mesh_triangles": int(len(result.mesh.triangles)),
    } | _wall_rms(pts, scene, "")
    return {k: v for k, v in m.items() if not (isinstance(v, float) and np.isnan(v))}


#: the study's voxel size for the missing-data volume (REFERENCE: "at 5 cm voxels")
MISSING_VOXEL_M = 0.05


def _reachable_truth(scene, config: dict[str, Any], vfov_deg: float):
    """The room's ground-truth samples (``gt_samples``, ``seed``) a level camera of
    ``vfov_deg`` at the rig's height (``camera_height_m``) could see from anywhere a rover
    can stand (:func:`labkit.sim.truth.reachable_mask`, the twin sensor's range, minimum
    depth and grazing limit); cached per scene and set-up in this process."""
    key = (scene.name, int(config["gt_samples"]), int(config["seed"]),
           float(config["camera_height_m"]), round(float(vfov_deg), 3),
           float(config["depth_max_m"]))
    if key not in _REACHABLE:
        pts, nrm, _ = room_truth_samples(scene, config["gt_samples"], config["seed"])
        sensor = DepthSensorConfig()
        where = reachable_positions(scene, config["camera_height_m"])
        keep = reachable_mask(scene, pts, nrm, where, vfov_deg=vfov_deg,
                              depth_max_m=config["depth_max_m"], min_depth_m=sensor.min_z,
                              grazing_deg=sensor.grazing_angle_deg)
        _REACHABLE.clear()  # one set-up at a time: a study measures one scene
        _REACHABLE[key] = pts[keep]
    return _REACHABLE[key]


_REACHABLE: dict[tuple, np.ndarray] = {}


def coverage_metrics(result: scans.ScanResult, config: dict[str, Any], scene=None):
    """The study's missing-data measures of a room or mobile scan: ``missing_volume_pct``
    (:func:`labkit.metrics.missing_volume_pct` at 5 cm, no ground truth: the room's box from
    the scan's own cloud, the frames at their final poses), ``points_raw`` (every frame's
    valid depths within ``depth_max_m``, :func:`labkit.metrics.raw_points`) and, with a
    ``scene``, ``voxel_gap_reachable_pct`` (the 5 cm voxel gap on the surface a level camera
    at the rig's height could see from somewhere in the room, :func:`_reachable_truth`)."""
    depths = [f.depth for f in result.frames]
    intr = result.frames[0].intrinsics
    m = {
        "missing_volume_pct": metrics.missing_volume_pct(
            depths, result.poses, intr, voxel_m=MISSING_VOXEL_M,
            depth_max_m=config["depth_max_m"], points=result.cloud,
        ),
        "points_raw": metrics.raw_points(depths, config["depth_max_m"]),
    }
    if scene is not None:
        reach = _reachable_truth(scene, config, intr.vfov_deg)
        m["voxel_gap_reachable_pct"] = metrics.voxel_gap_pct(result.cloud, reach, MISSING_VOXEL_M)
    return m


def room_metrics(
    result: scans.ScanResult, scene, config: dict[str, Any], truth=None
) -> dict[str, Any]:
    """Room/mobile metrics: accuracy, completeness, F-score at 10 mm and 5 cm voxel gap of the
    cloud; accuracy, completeness and F-score of the mesh (``mesh_*``, with ``mesh_method``,
    :func:`room_mesh_metrics`); wall RMS on the mesh and the cloud (to the true and to a
    fitted plane)."""
    samples = (
        truth
        if truth is not None
        else room_truth_samples(scene, config["gt_samples"], config["seed"])[0]
    )
    tau = config["tau_mm"] / 1000
    gt_mesh = scene.mesh()
    m = metrics.reconstruction_metrics(result.cloud, samples, tau, gt_mesh=gt_mesh)
    m["voxel_gap_pct"] = metrics.voxel_gap_pct(result.cloud, samples, MISSING_VOXEL_M)
    m |= coverage_metrics(result, config, scene)
    m |= _wall_rms(result.cloud, scene, "cloud_")
    m |= room_mesh_metrics(result, scene, config, samples, gt_mesh)
    m["icp_accepted"] = int(sum(r.accepted for r in result.icp))
    m["icp_rejected"] = int(sum(not r.accepted for r in result.icp))
    return (
        {k: v for k, v in m.items() if not (isinstance(v, float) and np.isnan(v))}
        | _pose_errors(result)
        | _times(result)
    )


def mobile_metrics(
    result: scans.ScanResult, scene, config: dict[str, Any], truth=None
) -> dict[str, Any]:
    """Room metrics plus seams between stops, drift and how often ICP was invoked."""
    m = room_metrics(result, scene, config, truth)
    ex = result.extra
    stops = len(ex["final_base"])
    m["stops"] = stops
    m["icp_invoked_fraction"] = float(np.mean(ex["icp_invoked"][1:])) if stops > 1 else 0.0
    if ex["true_base"] is not None and stops > 1:
        true_xy = ex["true_base"][:, :2, 3]
        origin = true_xy[0]
        odo = ex["odometry_base"][:, :2, 3]
        fin = ex["final_base"][:, :2, 3]
        # a common origin: every estimate starts at the true start
        m["drift_odometry_mm_per_2m"] = metrics.drift_per_2m_mm(odo - odo[0] + origin, true_xy)
        m["drift_registered_mm_per_2m"] = metrics.drift_per_2m_mm(fin - fin[0] + origin, true_xy)
        m["drift_odometry_end_mm_per_2m"] = metrics.drift_per_2m_mm(
            odo - odo[0] + origin, true_xy, at_end=True
        )
        m["drift_registered_end_mm_per_2m"] = metrics.drift_per_2m_mm(
            fin - fin[0] + origin, true_xy, at_end=True
        )
    seams = []
    panos = result.clouds
    for w in scene.meta.get("plain_walls", []):
        n, off, bounds = plain_wall(scene, w)
        lo, hi = bounds
        for j in range(1, stops):
            a = metrics.as_points(panos[0])
            b = metrics.as_points(panos[j])
            a = a[np.all((a >= lo) & (a <= hi), axis=1)]
            b = b[np.all((b >= lo) & (b <= hi), axis=1)]
            g = metrics.seam_gap_mm(a, b, n, off, band_m=0.1)
            if np.isfinite(g):
                seams.append(g)
    if seams:
        m["seam_mm"] = float(np.median(seams))
    return m


# --------------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------------


def plot_views(frames: Sequence[Frame], path=None, max_views: int = 6, title: str = ""):
    """Colour and depth of up to ``max_views`` frames, evenly picked, in two rows."""
    import matplotlib.pyplot as plt

    idx = np.unique(np.linspace(0, len(frames) - 1, min(max_views, len(frames))).astype(int))
    fig, axes = plt.subplots(2, len(idx), figsize=(2.6 * len(idx), 4.4), squeeze=False)
    for j, i in enumerate(idx):
        f = frames[i]
        if f.rgb is not None:
            axes[0, j].imshow(f.rgb)
        axes[1, j].imshow(plots.depth_colormap(f.depth))
        angle = f.meta.get("servo_angle_deg")
        label = f"#{i}" + (f", {angle:.0f} deg" if angle is not None else "")
        axes[0, j].set_title(label, fontsize=9)
        axes[1, j].set_title(f"{100 * (f.depth > 0).mean():.0f} % valid", fontsize=9)
        for ax in axes[:, j]:
            ax.set_axis_off()
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return plots.save(fig, path)


def render_clouds(
    clouds: Sequence[Any], path, *, view: str = "iso", title: str = "", point_size: float = 2.0
):
    """Render several clouds in one picture, one colour each (tab20), off screen."""
    import matplotlib

    pts, cols = [], []
    cmap = matplotlib.colormaps["tab20"]
    for k, c in enumerate(clouds):
        p = metrics.as_points(c)
        pts.append(p)
        cols.append(np.tile(np.asarray(cmap(k % 20)[:3]), (len(p), 1)))
    return plots.render_point_cloud(
        np.concatenate(pts),
        path,
        colors=np.concatenate(cols),
        view=view,
        title=title,
        point_size=point_size,
    )


def render_mesh(mesh, path, *, view: str = "iso", title: str = "") -> Path:
    """Render a scan's triangle mesh off screen (:func:`labkit.plots.render_mesh`, z up:
    ``view`` "iso" or "top")."""
    return plots.render_mesh(mesh, path, view=view, title=title or None)


def _write_outputs(result: scans.ScanResult, out_dir: Path, name: str, view: str) -> None:
    import matplotlib.pyplot as plt

    fig = plot_views(result.frames, out_dir / f"{name}_views.png")
    plt.close(fig)
    render_clouds(
        result.clouds,
        out_dir / f"{name}_clouds_per_view.png",
        view=view,
        title="one colour per view",
    )
    plots.render_point_cloud(
        result.cloud, out_dir / f"{name}_fused.png", view=view, title="fused cloud"
    )
    io.write_point_cloud(out_dir / f"{name}_cloud.ply", result.cloud)
    if result.mesh is not None and len(result.mesh.triangles):
        title = "TSDF mesh" if result.mesh_method == "tsdf" else "Poisson mesh"
        render_mesh(result.mesh, out_dir / f"{name}_mesh.png", view=view, title=title)
        io.write_mesh(out_dir / f"{name}.stl", result.mesh)
        io.write_mesh(out_dir / f"{name}_mesh.ply", result.mesh)


# --------------------------------------------------------------------------------------------
# The scan experiments: one record each
# --------------------------------------------------------------------------------------------


def _measure_figure(result: scans.ScanResult, sim, config: dict[str, Any]) -> dict[str, Any]:
    truth = _figure_truth(sim, config)
    return {"object": config["object"], **figure_metrics(result, truth, config)}


def _measure_room(result: scans.ScanResult, sim, config: dict[str, Any]) -> dict[str, Any]:
    return {"step_deg": config["step_deg"], **room_metrics(result, sim.scene, config)}


def _measure_mobile(result: scans.ScanResult, sim, config: dict[str, Any]) -> dict[str, Any]:
    return mobile_metrics(result, sim.scene, config)


@dataclasses.dataclass(frozen=True)
class ScanKind:
    """One scan experiment, all that the runner, the notebooks and the studies look up.

    Attributes
    ----------
    key : the procedure's short name ("figure", "room", "mobile"): ``scans.<key>_scan``, the
        output files' stem
    params : the parameters dataclass (:mod:`labkit.scan_params`); its ``EXPERIMENT`` is the
        experiment's name (``labkit run NAME``, ``experiments/<name>.toml``)
    geometry : config -> the rig geometry the code assumes (simulated and real alike)
    make_sim : (config, scene=None) -> the simulated rig
    procedure : the scan itself, ``procedure(camera, servo, [rover,] rig, params=...)``
    measure : (result, sim, config) -> the metrics of a scan on the simulated rig
    room_metrics : for scans of a room, ``(result, scene, config, truth)`` -> metrics (the
        studies measure variants with it); None for the figure scan
    view : the viewpoint of its figures ("iso", "top")
    rover : whether the procedure drives a rover
    """

    key: str
    params: type
    geometry: Callable[[dict[str, Any]], Any]
    make_sim: Callable[..., Any]
    procedure: Callable[..., scans.ScanResult]
    measure: Callable[..., dict[str, Any]]
    room_metrics: Callable[..., dict[str, Any]] | None
    view: str
    rover: bool = False

    @property
    def experiment(self) -> str:
        """The experiment's name: ``labkit run NAME`` and ``experiments/<name>.toml``."""
        return self.params.EXPERIMENT

    def label(self, config: dict[str, Any]) -> str:
        """The scene of a run, as its tables name it (``room:0``, ``figurine:0``)."""
        if self.room_metrics is None:
            return _scene_name(config)
        return _scene_name(config, config.get("scene", "room"))

    def scene(self, config: dict[str, Any]):
        """The scene a config scans (the figure scan's object, else the room)."""
        return _scene(config) if self.room_metrics is None else _room_scene(config)

    def scan(self, rig: Any, config: dict[str, Any], **overrides: Any) -> scans.ScanResult:
        """The procedure on ``rig``'s devices with ``config``'s parameters (``overrides``
        change single ones, type-checked)."""
        kw = {"params": self.params.from_config(config), **overrides}
        devices = (rig.camera, rig.servo, rig.rover) if self.rover else (rig.camera, rig.servo)
        return self.procedure(*devices, rig.rig, **kw)

    def run(
        self,
        config: dict[str, Any],
        out_dir: Path,
        *,
        save_frames: bool = False,
        resume: bool = False,
        figures: bool = True,
    ) -> dict[str, Any]:
        """The experiment on the simulated rig, measured against ground truth:
        ``save_frames`` keeps the raw frames in ``out_dir/frames``, ``resume`` continues a
        killed run from them (:func:`scan_frames`), ``figures=False`` writes the numbers only
        (no figures, clouds or meshes)."""
        with scan_frames(
            out_dir, self.experiment, config, save_frames=save_frames, resume=resume
        ) as capture:
            result, sim, _ = scan_sim(self, config, **capture)
        return finish_run(self, result, sim, config, out_dir, figures=figures)


FIGURE_SCAN = ScanKind(
    "figure", FigureScanParams, figure_geometry, make_figure_rig, scans.figure_scan,
    _measure_figure, None, "iso",
)
ROOM_SCAN = ScanKind(
    "room", RoomScanParams, room_geometry, make_room_rig, scans.room_scan, _measure_room,
    room_metrics, "top",
)
MOBILE_SCAN = ScanKind(
    "mobile", MobileScanParams, mobile_geometry, make_mobile_rig, scans.mobile_scan,
    _measure_mobile, mobile_metrics, "top", rover=True,
)

#: the scan experiments by key (Experiments 1-3)
SCANS: dict[str, ScanKind] = {k.key: k for k in (FIGURE_SCAN, ROOM_SCAN, MOBILE_SCAN)}

#: the parameters dataclass of each scan procedure
SCAN_PARAMS = {key: kind.params for key, kind in SCANS.items()}


def scan_kind(name: str | ScanKind) -> ScanKind:
    """The :class:`ScanKind` of ``name``: its key ("room"), its experiment's name
    ("room-scan") or the record itself."""
    if isinstance(name, ScanKind):
        return name
    for kind in SCANS.values():
        if name in (kind.key, kind.experiment):
            return kind
    keys = ", ".join(repr(k) for k in SCANS)
    raise ConfigError(f"scan {name!r}: use one of {keys} (or the experiment's name)")


def scan_kwargs(config: dict[str, Any], experiment: str | ScanKind) -> dict[str, Any]:
    """``{"params": ...}``: the keyword of ``scans.<experiment>_scan`` for a loaded config,
    its parameters dataclass (:mod:`labkit.scan_params`), which refuses a config key that
    nothing reads. Extra keywords after it override single parameters."""
    return {"params": scan_kind(experiment).params.from_config(config)}


#: where a scan run keeps its raw frames, inside the run folder
FRAMES_DIR = "frames"


@contextlib.contextmanager
def scan_frames(
    out_dir: Path, experiment: str, config: dict[str, Any], *, save_frames: bool, resume: bool
):
    """The capture session of a scan run: ``out_dir/frames`` (:class:`labkit.io.CaptureWriter`).

    Parameters
    ----------
    out_dir : the run folder
    experiment, config : recorded in the session's meta (experiment, seed, quick)
    save_frames : keep every frame the scan captures in the session
    resume : continue the session a killed run left: its complete frames are read back
        (:func:`labkit.io.read_capture`, checksums verified) for the scan to replay, and the
        scan's new frames are appended after them

    Yields
    ------
    dict with ``writer`` (a CaptureWriter or None) and ``replay`` (the saved frames, a list)
    for the ``scans.*_scan`` procedures

    Raises
    ------
    ConfigError
        ``resume`` without a capture session in ``out_dir/frames``.
    """
    folder = Path(out_dir) / FRAMES_DIR
    if not (save_frames or resume):
        yield {"writer": None, "replay": []}
        return
    if resume and not io.is_capture(folder):
        raise ConfigError(
            f"--resume: {folder} holds no capture session, so there is nothing to resume from "
            "(the run kept no frames: it ran with --no-save-frames or died before its first "
            "frame). Fix: run again with --overwrite"
        )
    meta = (
        None
        if resume
        else {"experiment": experiment, "seed": config.get("seed"), "quick": config.get("quick")}
    )
    with io.CaptureWriter(folder, meta=meta, resume=resume) as writer:
        replay = list(io.read_capture(folder)) if resume else []
        yield {"writer": writer, "replay": replay}


def scan_sim(experiment: str | ScanKind, config: dict[str, Any], scene=None, **capture: Any):
    """Run the scan ``experiment`` (:func:`scan_kind`) of a config on its simulated rig
    (:func:`run_scan`); returns result, rig, scene. ``capture``: ``writer`` / ``replay``
    of the procedure."""
    kind = scan_kind(experiment)
    sim = kind.make_sim(config, scene)
    with sim:
        result = run_scan(sim, kind, config, **capture)
    return result, sim, sim.scene


def figure_scan_sim(config: dict[str, Any], scene=None, **capture: Any):
    """:func:`scan_sim` of the figure scan."""
    return scan_sim(FIGURE_SCAN, config, scene, **capture)


def room_scan_sim(config: dict[str, Any], scene=None, **capture: Any):
    """:func:`scan_sim` of the room scan."""
    return scan_sim(ROOM_SCAN, config, scene, **capture)


def mobile_scan_sim(config: dict[str, Any], scene=None, **capture: Any):
    """:func:`scan_sim` of the mobile scan."""
    return scan_sim(MOBILE_SCAN, config, scene, **capture)


def finish_run(
    experiment: str | ScanKind,
    result: scans.ScanResult,
    sim,
    config: dict[str, Any],
    out_dir: Path,
    *,
    figures: bool = True,
):
    """The measuring half of a scan experiment (:func:`scan_kind`) on a finished scan of the
    simulated rig ``sim``: metrics against the truth, figures, clouds and meshes,
    ``scan_log.json`` and ``results.csv`` in ``out_dir``.

    Returns
    -------
    the metrics (what ``metrics.json`` holds, before the runner's own keys)
    """
    kind = scan_kind(experiment)
    out_dir = Path(out_dir)
    m = kind.measure(result, sim, config)
    if figures:  # False: the numbers only (a sweep's cell)
        _write_outputs(result, out_dir, kind.key, kind.view)
    atomic_write_text(out_dir / "scan_log.json", json.dumps(result.log, indent=1))
    measured = {k: v for k, v in m.items() if k not in ("step_deg",)}
    results.write_table(metrics_table(measured, kind.label(config)), out_dir)
    return m


# --------------------------------------------------------------------------------------------
# The notebooks' studies
# --------------------------------------------------------------------------------------------


#: a run's (or a study variant's) metrics as long-form rows
metrics_table = results.metrics_rows


def wide(table, keys: Sequence[str] | None = None):
    """The long table of a study as the familiar wide one: a row per variant (in the order
    they were run), a column per metric (``keys``: these, in this order; missing -> NaN);
    integer-valued columns as integers."""
    import pandas as pd

    order = list(dict.fromkeys(table["variant"]))
    out = table.pivot_table(index="variant", columns="metric", values="value", aggfunc="first")
    out = out.reindex(index=order, columns=list(keys) if keys is not None else None)
    for c in out.columns:
        col = out[c]
        if col.notna().all() and len(col) and (col == col.round()).all() and c in _INT_METRICS:
            out[c] = col.astype(int)
    out.index.name = None
    out.columns.name = None
    return pd.DataFrame(out)


#: metrics that are counts
_INT_METRICS = frozenset(
    {"points", "fragments", "icp_accepted", "icp_rejected", "mesh_triangles", "stops"}
)


def _scene_name(config: dict[str, Any], kind: str | None = None) -> str:
    return (
        f"{kind or config.get('object', config.get('scene', 'room'))}:{config.get('scene_seed', 0)}"
    )


#: config keys that only the measuring reads (not the scan)
_METRIC_KEYS = frozenset({"tau_mm", "gt_samples", "voxel_gap_m", "drift_stops", "drift_start"})


def scan_setup(config: dict[str, Any]) -> dict[str, Any]:
    """What determines a simulated scan besides its procedure's parameters: the seed, the
    scene, the rig and the sensor (the config's other keys, the metrics' own aside)."""
    keys = set(config) - _METRIC_KEYS - set().union(*(cls.names() for cls in SCAN_PARAMS.values()))
    return {k: config[k] for k in sorted(keys - {"quick"})}


def _stamp(result: scans.ScanResult, rig: Any) -> scans.ScanResult:
    """Record on a scan the set-up of the simulated rig it ran on (``result.extra["setup"]``;
    nothing on real hardware, whose scans no study can stand in for)."""
    setup = getattr(rig, "setup", None)
    if setup is not None:
        result.extra["setup"] = setup
    return result


def run_scan(rig: Any, experiment: str | ScanKind, config: dict[str, Any], **overrides: Any):
    """The scan procedure of ``experiment`` (:func:`scan_kind`) on ``rig``'s devices
    (:func:`open_devices`) with ``config``'s parameters (``overrides`` change single ones,
    type-checked): :meth:`ScanKind.scan`. A scan of the simulated rig carries the rig's
    set-up, so that the notebooks' studies can measure it again instead of scanning again."""
    return _stamp(scan_kind(experiment).scan(rig, config, **overrides), rig)


def _reusable(result: scans.ScanResult | None, params, config: dict[str, Any]) -> bool:
    """Whether ``result`` is a simulated scan of ``config``'s set-up (:func:`scan_setup`) with
    exactly ``params`` except its meshing, so that a study that only measures the cloud can
    take it instead of scanning again (the same seed gives the same frames)."""
    if result is None or result.params is None or type(result.params) is not type(params):
        return False
    same_setup = result.extra.get("setup") == scan_setup(config)
    return same_setup and result.params.replace(mesh=params.mesh) == params


#: the figure scan variants' columns
FIGURE_VARIANT_KEYS = (
    "accuracy_mm",
    "completeness_pct",
    "fscore",
    "fragments",
    "points",
    "pose_err_believed_mm",
    "icp_accepted",
    "icp_rejected",
    "time_processing_s",
)


def _figure_variant(name: str, cfg: dict[str, Any]):
    """One figure-scan variant, scanned and measured against its own rig's truth (a job of
    :func:`figure_variants`; runs in a worker process)."""
    scene = _scene(cfg)
    result, sim, _ = figure_scan_sim(cfg, scene)
    truth = _figure_truth(sim, cfg)
    m = {k: v for k, v in figure_metrics(result, truth, cfg).items() if k in FIGURE_VARIANT_KEYS}
    return metrics_table(m, _scene_name(cfg), "figure_variant", name)


def figure_variants(
    config: dict[str, Any],
    variants: dict[str, dict[str, Any]],
    *,
    workers: int | None = None,
    long: bool = False,
):
    """Run the figure scan once per variant (config overrides) and measure each against the
    truth of its own rig; the variants run on ``workers`` processes
    (:func:`labkit.parallel.map_jobs`: the numbers of a serial run).

    Returns
    -------
    the long table (``long=True``; variant_kind "figure_variant") or its :func:`wide` form
    (a row per variant, :data:`FIGURE_VARIANT_KEYS` columns)
    """
    import pandas as pd

    jobs = [(name, {**config, **over}) for name, over in variants.items()]
    done = map_jobs(_figure_variant, jobs, workers, desc="variants", unit="scan")
    table = pd.concat(done, ignore_index=True)
    return table if long else wide(table, FIGURE_VARIANT_KEYS)


#: the pan step study's columns
ROOM_STEP_KEYS = (
    "completeness_pct",
    "missing_volume_pct",
    "voxel_gap_pct",
    "accuracy_mm",
    "fscore",
    "points",
    "time_acquisition_sim_s",
)


def _room_variant(kind: ScanKind, cfg: dict[str, Any], truth, columns, table: str, label: str):
    """One variant of a room-scene study (the scan ``kind``), scanned and measured against
    ``truth`` (a job of :func:`_room_study`; runs in a worker process unless a scan is
    reused)."""
    scene = _room_scene(cfg)
    result, _, _ = scan_sim(kind, cfg, scene)
    return _measure_room_variant(result, kind, cfg, scene, truth, columns, table, label)


def _measure_room_variant(result, kind: ScanKind, cfg, scene, truth, columns, table, label):
    m = kind.room_metrics(result, scene, cfg, truth)
    m = {k: v for k, v in m.items() if k in columns}
    return metrics_table(m, kind.label(cfg), table, label)


def _room_study(
    config: dict[str, Any],
    variants: Sequence[tuple[str, dict[str, Any]]],
    *,
    scan: ScanKind,
    reuse: Sequence[scans.ScanResult],
    columns: Sequence[str],
    kind: str,
    workers: int | None = None,
):
    """One room-scene study: the ``scan`` (the room or the mobile scan) once per
    ``(label, config)`` variant, measured against the room's truth (built once); a scan in
    ``reuse`` with a variant's set-up and parameters is measured instead of scanning again,
    the others run on ``workers`` processes (:func:`labkit.parallel.map_jobs`). Returns the
    long table (variant_kind ``kind``, variant the label)."""
    import pandas as pd

    if scan.room_metrics is None:
        raise ConfigError(f"a room-scene study needs a scan of a room, not the {scan.experiment}")
    scene = _room_scene(config)
    truth = room_truth_samples(scene, config["gt_samples"], config["seed"])[0]
    tables: dict[int, Any] = {}
    jobs, slots = [], []
    for i, (label, cfg) in enumerate(variants):
        params = scan.params.from_config(cfg)
        result = next((r for r in reuse if _reusable(r, params, cfg)), None)
        job = (scan, cfg, truth, tuple(columns), kind, label)
        if result is None:
            jobs.append(job)
            slots.append(i)
        else:
            tables[i] = _measure_room_variant(result, scan, cfg, scene, *job[2:])
    done = map_jobs(_room_variant, jobs, workers, desc="variants", unit="scan")
    for i, table in zip(slots, done, strict=True):
        tables[i] = table
    return pd.concat([tables[i] for i in range(len(variants))], ignore_index=True)


def room_step_study(
    config: dict[str, Any],
    steps: Sequence[float] = (10, 20, 30),
    *,
    reuse: Sequence[scans.ScanResult] = (),
    workers: int | None = None,
    long: bool = False,
):
    """Completeness and voxel gap of the room scan against the pan step.

    A scan in ``reuse`` with the parameters of one of the steps (meshing aside, which the
    study does not measure) is measured instead of scanning again: the same seed gives the
    same frames, so the numbers are those of a new scan.

    Returns
    -------
    the long table (``long=True``; variant_kind "pan_step") or its :func:`wide` form
    """
    variants = [
        (
            f"{step:g} deg ({int(round(360 / step))} views)",
            {**config, "step_deg": step, "mesh": False},
        )
        for step in steps
    ]
    table = _room_study(
        config,
        variants,
        scan=ROOM_SCAN,
        reuse=reuse,
        workers=workers,
        columns=ROOM_STEP_KEYS,
        kind="pan_step",
    )
    return table if long else wide(table, ROOM_STEP_KEYS)


#: the static against mobile study's columns: both readings of the study's "missing-data
#: volume at 5 cm voxels" (labkit's surface gap against all the room's ground truth, and the
#: study's reading without ground truth, :func:`coverage_metrics`), the gap on the surface a
#: rover could see at all, and the points counted both ways (merged, and raw as the study did)
STATIC_MOBILE_KEYS = (
    "missing_volume_pct",
    "voxel_gap_pct",
    "voxel_gap_reachable_pct",
    "points_raw",
    "points",
    "completeness_pct",
    "accuracy_mm",
    "seam_mm",
    "drift_odometry_mm_per_2m",
    "drift_registered_mm_per_2m",
)


def _stops_label(stops: int) -> str:
    return "static (1 stop)" if stops == 1 else f"mobile ({stops} stops)"




def static_vs_mobile_values(values, mobile_stops: int = 2) -> dict[str, float]:
    """The study's comparison as metrics for the targets (``static_vs_mobile.*``) from one
    seed's ``{(variant label, metric): value}``: the static pan's missing volume and voxel
    gap, the static over the mobile (``mobile_stops``) missing volume (the study: 28 % / 11 %
    = 2.5), the static minus the mobile voxel gap, and the mobile over the static point count,
    raw (the study: 5.4 M / 2.1 M = 2.6) and merged. Absent inputs leave their keys out."""
    static, mobile = _stops_label(1), _stops_label(mobile_stops)
    out = {}

    def get(label, key):
        v = values.get((label, key))
        return None if v is None or not np.isfinite(v) else float(v)

    pairs = {k: (get(static, k), get(mobile, k)) for k in
             ("missing_volume_pct", "voxel_gap_pct", "points", "points_raw")}
    s_mv, m_mv = pairs["missing_volume_pct"]
    if s_mv is not None:
        out["static_vs_mobile.static_missing_volume_pct"] = s_mv
    if s_mv is not None and m_mv:
        out["static_vs_mobile.missing_volume_static_over_mobile"] = s_mv / m_mv
    s_gap, m_gap = pairs["voxel_gap_pct"]
    if s_gap is not None:
        out["static_vs_mobile.static_voxel_gap_pct"] = s_gap
    if s_gap is not None and m_gap is not None:
        out["static_vs_mobile.voxel_gap_static_minus_mobile_pct"] = s_gap - m_gap
    for key, name in (("points_raw", "points_raw"), ("points", "points")):
        s_n, m_n = pairs[key]
        if s_n and m_n is not None:
            out[f"static_vs_mobile.{name}_mobile_over_static"] = m_n / s_n
    return out


def static_vs_mobile_metrics(table, mobile_stops: int = 2) -> dict[str, float]:
    """:func:`static_vs_mobile_values` of :func:`static_vs_mobile`'s wide table."""
    values = {(label, key): table.loc[label, key] for label in table.index
              for key in table.columns}
    return static_vs_mobile_values(values, mobile_stops)


#: the drift study's columns
DRIFT_KEYS = (
    "drift_odometry_mm_per_2m",
    "drift_registered_mm_per_2m",
    "drift_odometry_end_mm_per_2m",
    "drift_registered_end_mm_per_2m",
    "seam_mm",
    "accuracy_mm",
    "wall_rms_cloud_mm",
    "icp_invoked_fraction",
)

#: the drift study's variants: config overrides by label
DRIFT_VARIANTS = {
    "odometry only": {"sector_icp": False, "icp_gate_m": 1e9},
    "registered": {},
}




def variant_metrics(table, variant: str, prefix: str, keys: Sequence[str]) -> dict[str, float]:
    """``{prefix.key: value}`` of one row of a study's wide table (for the targets of a
    study, e.g. ``stops24_icp.accuracy_mm``); empty when the study did not run ``variant``
    (QUICK mode)."""
    if variant not in table.index:
        return {}
    return {f"{prefix}.{k}": float(table.loc[variant, k]) for k in keys}


#: the two processing paths of a room or mobile scan (``mesh_method``), the study's first;
#: the column labels of :func:`path_table`
PATH_LABELS = {"poisson": "the study's path (Poisson)", "tsdf": "labkit (TSDF)"}


def both_paths(
    result: scans.ScanResult, experiment: str | ScanKind, config: dict[str, Any], scene=None
) -> dict[str, scans.ScanResult]:
    """One simulated room or mobile scan processed by both paths (:data:`PATH_LABELS`):
    labkit's (``mesh_method="tsdf"``: registration clouds, TSDF) and the study's
    (``"poisson"``: full clouds, outlier removal, fused normals, screened Poisson). The path
    that made ``result`` keeps it; the other replays ``result.frames`` on a fresh simulated
    rig of ``config`` (the scene ``scene`` when given) with ``result``'s own parameters but
    the other ``mesh_method``, so both process the same frames and nothing is rendered
    again."""
    kind = scan_kind(experiment)
    if kind.room_metrics is None or result.params is None:
        raise ConfigError(f"both_paths: a room or mobile scan, not {experiment!r}")
    out = {}
    for method in PATH_LABELS:
        if method == result.params.mesh_method:
            out[method] = result
            continue
        params = result.params.replace(mesh_method=method)
        out[method] = scan_sim(kind, config, scene, params=params, replay=result.frames)[0]
    return out


#: the rows of :func:`path_table`
PATH_ROWS = (
    "accuracy_mm",
    "completeness_pct",
    "voxel_gap_pct",
    "mesh_accuracy_mm",
    "mesh_accuracy_median_mm",
    "mesh_completeness_pct",
    "mesh_fscore",
    "mesh_triangles",
    "wall_rms_mm",
    "wall_rms_fit_mm",
    "seam_mm",
    "drift_registered_mm_per_2m",
    "pose_err_final_mm",
    "time_processing_clouds_s",
    "time_processing_sector_icp_s",
    "time_processing_icp_s",
    "time_processing_fusion_s",
    "time_processing_mesh_s",
    "time_processing_s",
)


def path_table(
    results: dict[str, scans.ScanResult],
    experiment: str | ScanKind,
    scene,
    config: dict[str, Any],
    truth=None,
):
    """The metrics of each path of :func:`both_paths` side by side (columns
    :data:`PATH_LABELS`, rows :data:`PATH_ROWS` that either path has), each measured as
    :func:`room_metrics` (:func:`mobile_metrics` for the mobile scan) measures a scan."""
    import pandas as pd

    if truth is None:
        truth = room_truth_samples(scene, config["gt_samples"], config["seed"])[0]
    measure = scan_kind(experiment).room_metrics
    if measure is None:
        raise ConfigError(f"path_table: a room or mobile scan, not {experiment!r}")
    cols = {
        PATH_LABELS[method]: measure(res, scene, config, truth) for method, res in results.items()
    }
    rows = [k for k in PATH_ROWS if any(k in c for c in cols.values())]
    return pd.DataFrame(
        {label: {k: c.get(k, float("nan")) for k in rows} for label, c in cols.items()}
    )
