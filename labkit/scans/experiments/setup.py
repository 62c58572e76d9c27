"""Set-up: the simulated rigs of a scan config, the scenes, the tables' labels."""

from __future__ import annotations

from typing import Any

from labkit import results
from labkit.camera import realsense_preset
from labkit.devices.sim import SimRig
from labkit.errors import ConfigError
from labkit.rig import PanRig, RoverPanRig, TurntableRig
from labkit.scans.params import FigureScanParams, MobileScanParams, RoomScanParams
from labkit.sim import scenes
from labkit.sim.sensor import DepthSensorConfig

#: the scans' parameters classes (whose keys are the procedures', not the set-up's)
_PARAMS = (FigureScanParams, RoomScanParams, MobileScanParams)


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


#: config keys that only the measuring reads (not the scan)
_METRIC_KEYS = frozenset({"tau_mm", "gt_samples", "voxel_gap_m", "drift_stops", "drift_start"})


def scan_setup(config: dict[str, Any]) -> dict[str, Any]:
    """What determines a simulated scan besides its procedure's parameters: the seed, the
    scene, the rig and the sensor (the config's other keys, the metrics' own aside)."""
    keys = set(config) - _METRIC_KEYS - set().union(*(cls.names() for cls in _PARAMS))
    return {k: config[k] for k in sorted(keys - {"quick"})}


def _scene_name(config: dict[str, Any], kind: str | None = None) -> str:
    return (
        f"{kind or config.get('object', config.get('scene', 'room'))}:{config.get('scene_seed', 0)}"
    )


#: a run's (or a study variant's) metrics as long-form rows
metrics_table = results.metrics_rows
