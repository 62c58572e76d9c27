"""Device protocols shared by every backend (simulated, RealSense, serial).

The scan procedures (``labkit.scans``) are written against these protocols only, so the same
call drives the simulator, a playback recording, or the real rig.

Units: angles in degrees at this boundary (servo and rover commands are degrees, as the
firmware speaks them), distances in metres, times in seconds.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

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

    def forward(self, distance_m: float) -> None: ...

    def turn(self, angle_deg: float) -> None:
        """Turn on the spot; positive is counter-clockwise seen from above (left)."""
        ...

    def odometry(self) -> np.ndarray: ...

    def close(self) -> None:
        """Stop the motors and release the device."""
        ...
