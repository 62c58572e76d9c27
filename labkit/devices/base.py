"""Device protocols shared by every backend (simulated, RealSense, serial).

The scan procedures (``labkit.scans``) are written against these protocols only, so the same
call drives the simulator, a playback recording, or the real rig: a :class:`Camera` (a
:class:`GroundTruthSource` where the backend knows the truth, as the simulator does), a
:class:`PanServo`, a :class:`Rover` and the rig geometry (:class:`Rig`, the classes of
:mod:`labkit.rig`). All are ``runtime_checkable``: ``isinstance(dev, Rover)`` checks that the
methods exist (not their signatures).

Units: angles in degrees at this boundary (servo and rover commands are degrees, as the
firmware speaks them), distances in metres, times in seconds.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from labkit.camera import Frame, Intrinsics


@runtime_checkable
class Camera(Protocol):
    """An RGB-D camera. ``capture()`` returns one depth-aligned-to-colour :class:`Frame`.

    The frame's ``T_world_cam`` is what the rig believes (identity for a bare camera; the
    rig sets it); a simulator keeps the true pose separately (``ground_truth()``).
    """

    intrinsics: Intrinsics

    def capture(self) -> Frame: ...

    def close(self) -> None: ...


@runtime_checkable
class PanServo(Protocol):
    """A pan head. ``rotate`` turns by a relative angle; ``angle_deg`` is the commanded sum."""

    @property
    def angle_deg(self) -> float: ...

    def rotate(self, angle_deg: float) -> None: ...

    def close(self) -> None:
        """Return to the safe state (stop / neutral) and release the device."""
        ...


@runtime_checkable
class Rover(Protocol):
    """A ground robot. ``odometry()`` is the 4x4 ``T_world_base`` the rover believes."""

    def forward(self, distance_m: float) -> None:
        """Drive ``distance_m`` metres straight ahead along the heading (negative: back)."""
        ...

    def backward(self, distance_m: float) -> None:
        """Drive ``distance_m`` metres straight back: the same as ``forward(-distance_m)``
        (the odometry moves by ``-distance_m`` along the heading)."""
        ...

    def turn(self, angle_deg: float) -> None:
        """Turn on the spot; positive is counter-clockwise seen from above (left)."""
        ...

    def odometry(self) -> np.ndarray: ...

    def close(self) -> None:
        """Stop the motors and release the device."""
        ...


@runtime_checkable
class GroundTruthSource(Camera, Protocol):
    """A :class:`Camera` that also knows the truth of its last frame (the simulator,
    :class:`labkit.devices.sim.SimCamera`).

    ``ground_truth()`` describes the last captured frame: an object with at least
    ``T_world_cam`` (the true (4, 4) camera pose; the scans compare the believed poses with
    it), as :class:`labkit.devices.sim.GroundTruth`. The scan procedures record it for every
    frame where ``isinstance(camera, GroundTruthSource)``.
    """

    def ground_truth(self) -> Any: ...


@runtime_checkable
class Rig(Protocol):
    """Rig geometry: commanded (or true) angles and base poses in, camera poses out; the
    classes of :mod:`labkit.rig` (``TurntableRig``, ``PanRig``, ``RoverPanRig``).

    Both methods take the angle first (degrees: the servo's accumulated angle) and the base
    pose second (``T_world_base``, (4, 4); None: identity), and return the (4, 4)
    ``T_world_cam``. The scans stamp each frame with
    ``rig.camera_pose(servo.angle_deg, T_world_base)``.
    """

    def camera_pose(
        self, servo_angle_deg: float, T_world_base: np.ndarray | None = None, /
    ) -> np.ndarray: ...

    def T_world_cam(
        self, servo_angle_deg: float, T_world_base: np.ndarray | None = None, /
    ) -> np.ndarray: ...
