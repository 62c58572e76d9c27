"""The study's rover: an Arduino Uno with two wheel motors, text commands over USB serial.

Commands (``docs/hardware.md``; firmware in ``firmware/arduino_rover``), one per line, each
answered ``ok`` or ``err <reason>``:

- ``forward <cm>``, ``backward <cm>``: drive straight (0-500 cm, one decimal at most);
- ``turnLeft <deg>``, ``turnRight <deg>``: turn on the spot (0-360 deg);
- ``stop``: motors off at once;
- ``odom`` (optional): ``ok <x_cm> <y_cm> <yaw_deg>`` from the wheel encoders;
- ``ping``: ``ok labkit-rover <version>``.

The firmware answers ``ok`` when it has accepted a move and then performs it on its own
(encoders or its own timer). The host turns the distance into a dwell time with the
configured speeds, waits that long (bounded by ``max_move_s``) while watching the line, and
sends ``stop`` (the study's sequence ``forward 40`` ... ``stop``). Any error, and
:meth:`SerialRover.close`, sends ``stop`` first while the line is open.
"""

from __future__ import annotations

import math

import numpy as np

from labkit.devices.serial_link import SerialDriver, SerialLink
from labkit.errors import ConfigError, DeviceError

__all__ = ["SerialRover"]


def _fmt(v: float) -> str:
    """A non-negative number with at most one decimal, as the firmware parses it."""
    return f"{round(v, 1):g}"


class SerialRover(SerialDriver):
    """The Arduino rover (implements :class:`labkit.devices.Rover`).

    Parameters
    ----------
    port : str
        Serial port (``/dev/ttyACM0`` for an Uno) or an emulator's ``.port``.
    speed_m_per_s : float, m/s
        Measured straight-line speed (time a 1 m run); turns distance into dwell time.
    turn_speed_deg_per_s : float, deg/s
        Measured turning speed on the spot.
    settle_s : float, seconds
        Extra wait after each move before ``stop`` (the wheels coast to rest).
    timeout_s : float, seconds
        Reply timeout of every command.
    boot_s : float, seconds
        Wait after opening the port: an Uno resets when its port opens (use about 2 s).
    handshake : bool
        Send ``ping`` at open and check the firmware answers ``ok labkit-rover ...``.
    firmware_odometry : bool
        :meth:`odometry` asks the firmware (``odom``, encoders) instead of dead reckoning.
    stop_after_move : bool
        Send ``stop`` after every move's dwell (the study's firmware needs it).
    max_move_s : float, seconds
        Longest dwell of one move; longer moves raise :class:`ConfigError`.
    """

    safe_commands = ("stop",)

    def __init__(
        self,
        port: str,
        *,
        speed_m_per_s: float = 0.2,
        turn_speed_deg_per_s: float = 90.0,
        settle_s: float = 0.0,
        baudrate: int = 115200,
        timeout_s: float = 1.0,
        boot_s: float = 0.0,
        handshake: bool = True,
        firmware_odometry: bool = False,
        stop_after_move: bool = True,
        max_move_s: float = 60.0,
    ):
        if not speed_m_per_s > 0 or not turn_speed_deg_per_s > 0:
            raise ConfigError("speed_m_per_s and turn_speed_deg_per_s must be > 0 (measure them)")
        if settle_s < 0 or max_move_s <= 0:
            raise ConfigError("settle_s must be >= 0 and max_move_s > 0 (seconds)")
        self.speed_m_per_s = float(speed_m_per_s)
        self.turn_speed_deg_per_s = float(turn_speed_deg_per_s)
        self.settle_s = float(settle_s)
        self.firmware_odometry = bool(firmware_odometry)
        self.stop_after_move = bool(stop_after_move)
        self.max_move_s = float(max_move_s)
        self._T_world_base = np.eye(4)
        self.pose_known = True
        link = SerialLink(port, baudrate=baudrate, timeout_s=timeout_s, boot_s=boot_s,
                          name="rover (Arduino)")
        super().__init__(link)
        if handshake:
            self._handshake("labkit-rover", "firmware/arduino_rover")

    # ---- moves ---------------------------------------------------------------------------

    def _move(self, cmd: str, dwell: float) -> None:
        if dwell > self.max_move_s:
            raise ConfigError(
                f"{cmd!r} takes {dwell:.1f} s at the configured speed, more than "
                f"max_move_s={self.max_move_s:g}: split the move or raise max_move_s"
            )
        with self._guard():
            self.pose_known = False
            self.link.command(cmd)
            self.link.watch(dwell + self.settle_s, during=cmd)
            if self.stop_after_move:
                self.link.command("stop")
            self.pose_known = True

    def forward(self, distance_m: float) -> None:
        """Drive ``distance_m`` straight ahead (negative: backwards) and wait until done."""
        d = float(distance_m)
        if not math.isfinite(d):
            raise ConfigError(f"forward({distance_m!r}): distance must be finite (metres)")
        cm = round(abs(d) * 100.0, 1)
        if cm == 0:
            return
        self._move(f"{'forward' if d > 0 else 'backward'} {_fmt(cm)}",
                   cm / 100.0 / self.speed_m_per_s)
        step = np.eye(4)
        step[0, 3] = math.copysign(cm / 100.0, d)
        self._T_world_base = self._T_world_base @ step

    def backward(self, distance_m: float) -> None:
        """Drive ``distance_m`` backwards."""
        self.forward(-float(distance_m))

    def turn(self, angle_deg: float) -> None:
        """Turn on the spot; positive is counter-clockwise seen from above (``turnLeft``)."""
        a = float(angle_deg)
        if not math.isfinite(a):
            raise ConfigError(f"turn({angle_deg!r}): angle must be finite (degrees)")
        deg = round(abs(a), 1)
        if deg == 0:
            return
        self._move(f"{'turnLeft' if a > 0 else 'turnRight'} {_fmt(deg)}",
                   deg / self.turn_speed_deg_per_s)
        yaw = math.radians(math.copysign(deg, a))
        step = np.eye(4)
        step[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
        self._T_world_base = self._T_world_base @ step

    def stop(self) -> None:
        """Send ``stop``."""
        with self._guard():
            self.link.command("stop")

    # ---- odometry ------------------------------------------------------------------------

    def odometry(self) -> np.ndarray:
        """4x4 ``T_world_base`` (metres; world = base pose at open, x forward, z up).

        Dead reckoning of the confirmed commands, or the firmware's encoder odometry
        (``odom``) when ``firmware_odometry=True``.
        """
        if not self.firmware_odometry:
            return self._T_world_base.copy()
        with self._guard():
            reply = self.link.command("odom")
        try:
            x_cm, y_cm, yaw_deg = (float(v) for v in reply.split())
        except ValueError as exc:
            raise DeviceError(
                f"{self.port}: command 'odom' got 'ok {reply}', expected 'ok <x_cm> <y_cm> "
                "<yaw_deg>'. Fix: flash firmware/arduino_rover or use firmware_odometry=False"
            ) from exc
        yaw = math.radians(yaw_deg)
        T = np.eye(4)
        T[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
        T[:2, 3] = (x_cm / 100.0, y_cm / 100.0)
        return T

    def __repr__(self) -> str:
        return f"SerialRover({self.port!r})"
