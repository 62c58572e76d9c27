"""Devices: one protocol per kind (:mod:`labkit.devices.base`: :class:`Camera`,
:class:`GroundTruthSource`, :class:`PanServo`, :class:`Rover`, and :class:`Rig` for the rig
geometry), one module per backend.

Open them by name::

    cam = open_camera("sim", scene=scene)          # the digital twin (labkit.devices.sim)
    cam = open_camera("realsense", serial="...")   # a live RealSense (labkit.devices.realsense)
    cam = open_camera("bag", path="rec.bag")       # playback of a recording
    servo = open_servo("serial", port="/dev/ttyUSB0")
"""

from __future__ import annotations

import importlib
from typing import Any

from labkit.devices.base import Camera, GroundTruthSource, PanServo, Rig, Rover
from labkit.errors import ConfigError

__all__ = [
    "Camera",
    "GroundTruthSource",
    "PanServo",
    "Rover",
    "Rig",
    "open_camera",
    "open_servo",
    "open_rover",
]

# kind -> (module, factory name); modules are imported on first use so that a backend's
# optional dependency (pyrealsense2, pyserial) is only needed by its users.
_CAMERAS = {
    "sim": ("labkit.devices.sim", "SimCamera"),
    "realsense": ("labkit.devices.realsense", "RealSenseCamera"),
    "bag": ("labkit.devices.realsense", "RealSenseCamera.from_file"),
}
_SERVOS = {
    "sim": ("labkit.devices.sim", "SimPanServo"),
    "serial": ("labkit.devices.serial_servo", "SerialPanServo"),
}
_ROVERS = {
    "sim": ("labkit.devices.sim", "SimRover"),
    "serial": ("labkit.devices.serial_rover", "SerialRover"),
}


def _open(table: dict[str, tuple[str, str]], what: str, kind: str, kwargs: dict[str, Any]):
    if kind not in table:
        raise ConfigError(f"unknown {what} kind {kind!r}; choose one of {sorted(table)}")
    module_name, attr = table[kind]
    try:
        obj: Any = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        raise ConfigError(f"{what} kind {kind!r} needs {exc.name!r}: pip install it") from exc
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj(**kwargs)


def open_camera(kind: str = "sim", **kwargs: Any) -> Camera:
    """Open a camera backend by name: ``sim``, ``realsense`` or ``bag``."""
    return _open(_CAMERAS, "camera", kind, kwargs)


def open_servo(kind: str = "sim", **kwargs: Any) -> PanServo:
    """Open a pan servo backend by name: ``sim`` or ``serial``."""
    return _open(_SERVOS, "servo", kind, kwargs)


def open_rover(kind: str = "sim", **kwargs: Any) -> Rover:
    """Open a rover backend by name: ``sim`` or ``serial``."""
    return _open(_ROVERS, "rover", kind, kwargs)
