"""Rig geometry: commanded servo angles and rover poses in, camera poses out.

Three rigs, one per stage of Study A (see ``REFERENCE.md``):

- :class:`TurntableRig` (figure scan): the camera orbits a small object standing at the world
  origin on a fixed circle, looking down at it with a fixed tilt.
- :class:`PanRig` (room scan): the camera sits on a vertical pan axis at eye level and turns
  about it (pure yaw), optionally with a planar offset from the axis.
- :class:`RoverPanRig` (mobile scan): the pan head rides on a ground rover; the camera pose is
  the rover's ``T_world_base`` composed with the pan head and its lateral bracket offset.

Conventions: world frame z up with the floor (or the object's base plane) at z = 0; camera axes
OpenCV (x right, y down, z forward); poses are 4x4 camera-to-world ``T_world_cam``; angles in
degrees only at this boundary (``*_deg``), radians inside. Every camera these rigs produce has
zero roll: its x axis is horizontal. A *yaw* is the heading of the optical axis projected on
the floor, from +x towards +y (counter-clockwise seen from above), as
:func:`labkit.poses.yaw_of` measures it; a *tilt* is the angle of the optical axis below the
horizontal (positive looks down).

Every rig has the same two pose methods, angle first and base pose second:
``T_world_cam(angle_deg, T_world_base=None)`` and ``camera_pose(angle_deg, T_world_base=None)``
(the :class:`labkit.devices.Rig` protocol the scan procedures use).

The same rig object turns a *commanded* angle / odometry pose into the pose the rig believes,
and a *true* angle / pose into the true camera pose; the simulator (:mod:`labkit.devices.sim`)
calls it both ways.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from labkit.errors import ConfigError
from labkit.poses import compose, look_at, make_pose, rot_z  # look_at: re-exported

__all__ = [
    "REPORT_TURNTABLE_EULER_DEG",
    "digital_angle_deg",
    "report_tilt_deg",
    "camera_rotation",
    "look_at",
    "base_pose",
    "TurntableRig",
    "PanRig",
    "RoverPanRig",
]

#: The turntable tilt as Study A's report writes it ("112.5 deg in its Euler convention").
REPORT_TURNTABLE_EULER_DEG = 112.5


def digital_angle_deg(servo_angle_deg: float) -> float:
    """Study A's turntable convention: the digital (world) angle is ``360 - servo angle``.

    The servo turns clockwise seen from above for a positive command, so the camera's azimuth
    about the object, measured counter-clockwise from +x, is ``360 - servo_angle_deg``. The
    result is not wrapped (poses are periodic in it); ``digital_angle_deg(0) == 360``.

    Parameters
    ----------
    servo_angle_deg : float, degrees
        Accumulated servo angle.

    Returns
    -------
    float, degrees
    """
    return 360.0 - float(servo_angle_deg)


def report_tilt_deg(euler_deg: float = REPORT_TURNTABLE_EULER_DEG) -> float:
    """Downward tilt (degrees below horizontal) for the report's Euler tilt angle.

    Reading chosen here: the report's Euler angle is a rotation about the camera's x axis of a
    camera that starts looking straight up (OpenCV z along world +z), so 90 deg looks
    horizontally and anything beyond looks down: ``112.5 deg -> 22.5 deg`` below horizontal.

    Parameters
    ----------
    euler_deg : float, degrees
        The report's angle (default 112.5).

    Returns
    -------
    float, degrees below horizontal
    """
    return float(euler_deg) - 90.0


def camera_rotation(yaw_rad: float, tilt_rad: float = 0.0) -> np.ndarray:
    """3x3 camera-to-world rotation of a zero-roll camera (OpenCV axes, world z up).

    Parameters
    ----------
    yaw_rad : float, radians
        Heading of the optical axis from world +x towards +y.
    tilt_rad : float, radians
        Angle of the optical axis below the horizontal (positive looks down).

    Returns
    -------
    (3, 3) float64
        Columns are the camera's x (right), y (down) and z (forward) axes in the world.
    """
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    ct, st = math.cos(tilt_rad), math.sin(tilt_rad)
    z = np.array([ct * cy, ct * sy, -st])  # forward
    x = np.array([sy, -cy, 0.0])  # right: forward x up, normalised (horizontal)
    y = np.cross(z, x)  # down
    return np.stack([x, y, z], axis=1)


def base_pose(x_m: float = 0.0, y_m: float = 0.0, yaw_deg: float = 0.0) -> np.ndarray:
    """Planar rover pose ``T_world_base`` (floor z = 0) from ``(x, y, yaw)``.

    Parameters
    ----------
    x_m, y_m : float, metres
    yaw_deg : float, degrees, counter-clockwise seen from above (base +x is forward)

    Returns
    -------
    (4, 4) float64
    """
    return make_pose(rot_z(math.radians(yaw_deg)), (x_m, y_m, 0.0))


def _finite(name: str, value: float, *, positive: bool = False, nonneg: bool = False) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise ConfigError(f"{name}={value!r}: must be a finite number")
    if positive and v <= 0:
        raise ConfigError(f"{name}={value!r}: must be > 0")
    if nonneg and v < 0:
        raise ConfigError(f"{name}={value!r}: must be >= 0")
    return v


def _base(T_world_base: np.ndarray | None) -> np.ndarray:
    if T_world_base is None:
        return np.eye(4)
    T = np.asarray(T_world_base, dtype=np.float64)
    if T.shape != (4, 4):
        raise ConfigError(f"T_world_base has shape {T.shape}: expected a (4, 4) pose")
    return T


# --------------------------------------------------------------------------------------------
# Turntable (figure scan)
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class TurntableRig:
    """Stage 1 geometry: the camera orbits an object standing at the world origin.

    The rotation axis is the world z axis through the object. At azimuth ``phi`` (the digital
    angle, counter-clockwise from +x) the optical centre sits at
    ``radius_m * e_r + eccentricity_m * e_t + height_m * e_z`` with ``e_r = (cos phi, sin phi,
    0)`` the radial and ``e_t = (-sin phi, cos phi, 0)`` the tangential unit vector: the
    radius is the radial distance from the axis to the optical centre, the eccentricity a
    lateral (tangential) offset of the mount. The camera looks at the rotation axis: its
    optical axis passes through the axis point ``(0, 0, height_m - d tan(tilt))`` with
    ``d = hypot(radius_m, eccentricity_m)``.

    Parameters
    ----------
    radius_m : float, metres, default 0.375
        Radial distance from the rotation axis to the optical centre (Study A).
    eccentricity_m : float, metres, default 0.035
        Lateral offset of the mount along ``e_t`` (Study A's 35 mm); negative for the other
        side.
    height_m : float, metres, default 0.165
        Height of the optical centre above the object's base plane (Study A).
    target_height_m : float, metres, default 0.1
        Height of the object centre the camera aims at when ``tilt_deg`` is None.
    tilt_deg : float or None, degrees below horizontal, default None
        Fixed downward tilt of the optical axis. None aims the optical axis at
        ``(0, 0, target_height_m)`` (about 9.8 deg for the defaults). The report's "112.5 deg
        in its Euler convention" is read here as ``90 + 22.5``, i.e. 22.5 deg below the
        horizontal (:func:`report_tilt_deg`); pass ``tilt_deg=report_tilt_deg()`` to use it
        literally (it then aims near the object's base, about 1 cm high).
    phase_deg : float, degrees, default 0.0
        Azimuth of the camera at digital angle 0 (where servo angle 0 puts it).
    """

    radius_m: float = 0.375
    eccentricity_m: float = 0.035
    height_m: float = 0.165
    target_height_m: float = 0.1
    tilt_deg: float | None = None
    phase_deg: float = 0.0

    def __post_init__(self) -> None:
        _finite("TurntableRig.radius_m", self.radius_m, positive=True)
        _finite("TurntableRig.eccentricity_m", self.eccentricity_m)
        _finite("TurntableRig.height_m", self.height_m)
        _finite("TurntableRig.target_height_m", self.target_height_m)
        _finite("TurntableRig.phase_deg", self.phase_deg)
        if self.tilt_deg is not None:
            t = _finite("TurntableRig.tilt_deg", self.tilt_deg)
            if not -90.0 < t < 90.0:
                raise ConfigError(
                    f"TurntableRig.tilt_deg={t}: must lie in (-90, 90) degrees below horizontal; "
                    "for the report's Euler angle 112.5 pass report_tilt_deg(112.5) = 22.5"
                )

    @property
    def axis_distance_m(self) -> float:
        """Horizontal distance from the rotation axis to the optical centre, metres."""
        return math.hypot(self.radius_m, self.eccentricity_m)

    @property
    def effective_tilt_deg(self) -> float:
        """The tilt in use (given, or the one aiming at the object centre), degrees."""
        if self.tilt_deg is not None:
            return float(self.tilt_deg)
        drop = self.height_m - self.target_height_m
        return math.degrees(math.atan2(drop, self.axis_distance_m))

    @property
    def aim_point(self) -> np.ndarray:
        """(3,) point on the rotation axis the optical axis passes through, metres."""
        z = self.height_m - self.axis_distance_m * math.tan(math.radians(self.effective_tilt_deg))
        return np.array([0.0, 0.0, z])

    def azimuth_deg(self, servo_angle_deg: float) -> float:
        """Camera azimuth about the object for a servo angle (digital angle + phase), degrees."""
        return digital_angle_deg(servo_angle_deg) + self.phase_deg

    def T_base_cam(self, servo_angle_deg: float) -> np.ndarray:
        """Camera pose in the turntable's frame (the world: the object at the origin) for an
        (accumulated) servo angle; the azimuth is ``360 - servo_angle_deg + phase_deg``."""
        phi = math.radians(self.azimuth_deg(_finite("servo_angle_deg", servo_angle_deg)))
        e_r = np.array([math.cos(phi), math.sin(phi), 0.0])
        e_t = np.array([-math.sin(phi), math.cos(phi), 0.0])
        p = self.radius_m * e_r + self.eccentricity_m * e_t + np.array([0.0, 0.0, self.height_m])
        yaw = math.atan2(-p[1], -p[0])  # horizontally towards the axis
        R = camera_rotation(yaw, math.radians(self.effective_tilt_deg))
        return make_pose(R, p)

    def T_world_cam(
        self, servo_angle_deg: float, T_world_base: np.ndarray | None = None
    ) -> np.ndarray:
        """Camera pose for an (accumulated) servo angle.

        Same argument order as every rig's ``T_world_cam``: angle first, base pose second.

        Parameters
        ----------
        servo_angle_deg : float, degrees
            Servo angle; the azimuth is ``360 - servo_angle_deg + phase_deg``.
        T_world_base : (4, 4) float, optional
            Pose of the turntable's frame in the world (None: identity, the object at the
            world origin).

        Returns
        -------
        (4, 4) float64 ``T_world_cam``
        """
        T = self.T_base_cam(servo_angle_deg)
        return T if T_world_base is None else compose(_base(T_world_base), T)

    def camera_pose(
        self, pan_angle_deg: float = 0.0, T_world_base: np.ndarray | None = None
    ) -> np.ndarray:
        """Uniform rig interface (:class:`labkit.devices.Rig`): the servo angle is the pan
        angle; ``T_world_base`` places the turntable (None: identity)."""
        return compose(_base(T_world_base), self.T_base_cam(pan_angle_deg))


# --------------------------------------------------------------------------------------------
# Pan head (room scan)
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class PanRig:
    """Stage 2 geometry: the camera pans about a vertical axis at eye level.

    In the base frame (z up, floor at z = 0) the pan axis is the z axis. At pan angle ``a``
    the camera's optical axis has yaw ``a + yaw_offset_deg`` and the optical centre sits
    ``radius_m`` from the axis along that heading (in front of the axis), at ``height_m``.
    The pose is a pure yaw about the vertical axis (plus a fixed tilt when ``tilt_deg`` is
    non-zero), composed after ``T_world_base``.

    Parameters
    ----------
    height_m : float, metres, default 1.3
        Height of the optical centre above the floor (eye level).
    radius_m : float, metres, default 0.0
        Planar offset of the optical centre from the pan axis (Study A's radius parameter;
        0 for a room).
    tilt_deg : float, degrees below horizontal, default 0.0
        Fixed pitch of the camera (the pitch tiers of the future work: -25, 0, +25).
    yaw_offset_deg : float, degrees, default 0.0
        Heading of the optical axis at pan angle 0 in the base frame.
    """

    height_m: float = 1.3
    radius_m: float = 0.0
    tilt_deg: float = 0.0
    yaw_offset_deg: float = 0.0

    def __post_init__(self) -> None:
        _finite("PanRig.height_m", self.height_m)
        _finite("PanRig.radius_m", self.radius_m, nonneg=True)
        _finite("PanRig.yaw_offset_deg", self.yaw_offset_deg)
        if not -90.0 < _finite("PanRig.tilt_deg", self.tilt_deg) < 90.0:
            raise ConfigError(f"PanRig.tilt_deg={self.tilt_deg}: must lie in (-90, 90) degrees")

    def T_base_cam(self, pan_angle_deg: float) -> np.ndarray:
        """Camera pose in the base frame for a pan angle (degrees)."""
        yaw = math.radians(_finite("pan_angle_deg", pan_angle_deg) + self.yaw_offset_deg)
        p = (self.radius_m * math.cos(yaw), self.radius_m * math.sin(yaw), self.height_m)
        return make_pose(camera_rotation(yaw, math.radians(self.tilt_deg)), p)

    def T_world_cam(
        self, pan_angle_deg: float, T_world_base: np.ndarray | None = None
    ) -> np.ndarray:
        """Camera pose for a pan angle.

        Parameters
        ----------
        pan_angle_deg : float, degrees
            Accumulated pan angle (counter-clockwise seen from above).
        T_world_base : (4, 4) float, optional
            Pose of the pan base (identity: the pan axis is the world z axis).

        Returns
        -------
        (4, 4) float64 ``T_world_cam``
        """
        return compose(_base(T_world_base), self.T_base_cam(pan_angle_deg))

    def camera_pose(
        self, pan_angle_deg: float = 0.0, T_world_base: np.ndarray | None = None
    ) -> np.ndarray:
        """Uniform rig interface (:class:`labkit.devices.Rig`; same as :meth:`T_world_cam`)."""
        return self.T_world_cam(pan_angle_deg, T_world_base)


# --------------------------------------------------------------------------------------------
# Rover + pan head (mobile scan)
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class RoverPanRig:
    """Stage 3 geometry: a pan head on a ground rover.

    Base frame: the rover's ``T_world_base`` (x forward, y left, z up, origin on the floor
    below the rover's centre). The pan axis is vertical through ``(mount_x_m, mount_y_m)`` in
    the base frame. The camera hangs on a bracket that turns with the pan head: at pan angle
    ``a`` the optical axis has heading ``a`` relative to the rover's forward axis, and the
    optical centre is displaced ``bracket_offset_m`` from the pan axis along the camera's
    horizontal right axis (Study A's 35 mm lateral bracket offset), at ``height_m``.

    Parameters
    ----------
    bracket_offset_m : float, metres, default 0.035
        Lateral offset of the optical centre from the pan axis, along the camera's +x
        (right); negative for a bracket on the left.
    height_m : float, metres, default 0.30
        Height of the optical centre above the floor. The report gives no number; 0.30 m is
        an assumed small-rover mast.
    mount_x_m, mount_y_m : float, metres, default 0.0
        Position of the pan axis in the rover's base frame.
    tilt_deg : float, degrees below horizontal, default 0.0
        Fixed camera pitch.
    """

    bracket_offset_m: float = 0.035
    height_m: float = 0.30
    mount_x_m: float = 0.0
    mount_y_m: float = 0.0
    tilt_deg: float = 0.0

    def __post_init__(self) -> None:
        for name in ("bracket_offset_m", "height_m", "mount_x_m", "mount_y_m"):
            _finite(f"RoverPanRig.{name}", getattr(self, name))
        if not -90.0 < _finite("RoverPanRig.tilt_deg", self.tilt_deg) < 90.0:
            raise ConfigError(f"RoverPanRig.tilt_deg={self.tilt_deg}: must lie in (-90, 90)")

    def T_base_cam(self, pan_angle_deg: float) -> np.ndarray:
        """Camera pose in the rover's base frame for a pan angle (degrees)."""
        yaw = math.radians(_finite("pan_angle_deg", pan_angle_deg))
        R = camera_rotation(yaw, math.radians(self.tilt_deg))
        right = R[:, 0]  # horizontal (zero roll)
        mount = np.array([self.mount_x_m, self.mount_y_m, self.height_m])
        p = mount + self.bracket_offset_m * right
        return make_pose(R, p)

    def T_world_cam(
        self, pan_angle_deg: float = 0.0, T_world_base: np.ndarray | None = None
    ) -> np.ndarray:
        """Camera pose for a pan angle and a rover pose.

        Same argument order as every rig's ``T_world_cam``: angle first, base pose second
        (before issue #16 this class took ``(T_world_base, pan_angle_deg)``; a pose passed
        first raises :class:`ConfigError` naming the new order).

        Parameters
        ----------
        pan_angle_deg : float, degrees
            Accumulated pan angle, counter-clockwise seen from above.
        T_world_base : (4, 4) float, optional
            Rover pose (odometry for the believed pose, the true pose for ground truth);
            None: identity.

        Returns
        -------
        (4, 4) float64 ``T_world_cam``
        """
        if np.ndim(pan_angle_deg) != 0:
            raise ConfigError(
                "RoverPanRig.T_world_cam(pan_angle_deg, T_world_base): the pan angle comes "
                f"first (got an array of shape {np.shape(pan_angle_deg)}), as in every rig"
            )
        return compose(_base(T_world_base), self.T_base_cam(pan_angle_deg))

    def camera_pose(
        self, pan_angle_deg: float = 0.0, T_world_base: np.ndarray | None = None
    ) -> np.ndarray:
        """Uniform rig interface (:class:`labkit.devices.Rig`; same as :meth:`T_world_cam`)."""
        return self.T_world_cam(pan_angle_deg, T_world_base)
