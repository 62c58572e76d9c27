"""The study's pan servo: an ESP32 driving a hobby servo, text commands over USB serial.

Commands (``docs/hardware.md``; firmware in ``firmware/esp32_servo``), one per line, each
answered ``ok`` or ``err <reason>``:

- ``<pin> <angle>``: a positional servo on GPIO ``pin`` to ``angle`` (integer degrees 0-180);
- ``forward`` / ``backward`` / ``stop``: a continuous-rotation servo turns one way, the other
  way, or stops (neutral pulse). The host times the turn: an angle becomes a dwell of
  ``angle / speed_deg_per_s`` seconds between ``forward`` and ``stop`` (the study's
  "timed-pulse rotation"). The firmware stops on its own after ``MAX_RUN_MS`` without a
  ``stop``, in case the host dies mid-turn;
- ``ping``: ``ok labkit-servo <version>`` (handshake at open).

Safe state: ``stop`` for a continuous servo, ``<pin> <neutral_deg>`` for a positional one;
sent after any error during a command and by :meth:`SerialPanServo.close`.
"""

from __future__ import annotations

from labkit.devices.serial_link import SerialDriver, SerialLink
from labkit.errors import ConfigError

__all__ = ["SerialPanServo"]

MODES = ("continuous", "positional")


class SerialPanServo(SerialDriver):
    """A pan head on the ESP32 servo firmware (implements :class:`labkit.devices.PanServo`).

    Parameters
    ----------
    port : str
        Serial port (``/dev/ttyUSB0``) or pyserial URL; an emulator's ``.port``.
    mode : {"continuous", "positional"}
        ``"continuous"`` (the study's rig): relative turns timed by ``speed_deg_per_s``.
        ``"positional"``: absolute angles ``<pin> <angle>``, limited to 0-180 deg.
    speed_deg_per_s : float, deg/s
        Continuous: the measured turning speed of the head (calibrate it: time a full turn).
        Positional: the servo's slew rate, used to wait until a move ends.
    pin : int
        GPIO of the servo signal on the ESP32 (``<pin> <angle>`` commands).
    neutral_deg : int
        Positional angle of the safe state (the study returns the servo to 90 on close).
    start_deg : float
        Positional mode: the servo angle that ``angle_deg == 0`` corresponds to.
    settle_s : float, seconds
        Extra wait after each move (the study waits 1 s before capturing).
    timeout_s : float, seconds
        Reply timeout of every command.
    boot_s : float, seconds
        Wait after opening the port (a board that resets on open needs ~2 s).
    handshake : bool
        Send ``ping`` at open and check the firmware answers ``ok labkit-servo ...``.
    max_move_s : float, seconds
        Longest dwell of one :meth:`rotate`; longer turns raise :class:`ConfigError`.
    """

    def __init__(
        self,
        port: str,
        *,
        mode: str = "continuous",
        speed_deg_per_s: float = 60.0,
        pin: int = 13,
        neutral_deg: int = 90,
        start_deg: float = 0.0,
        settle_s: float = 0.0,
        baudrate: int = 115200,
        timeout_s: float = 1.0,
        boot_s: float = 0.0,
        handshake: bool = True,
        max_move_s: float = 30.0,
    ):
        if mode not in MODES:
            raise ConfigError(f"mode={mode!r}: choose one of {MODES}")
        if not speed_deg_per_s > 0:
            raise ConfigError(f"speed_deg_per_s={speed_deg_per_s!r}: must be > 0 (measure it)")
        if not 0 <= neutral_deg <= 180 or not 0 <= start_deg <= 180:
            raise ConfigError("neutral_deg and start_deg are servo angles: 0-180")
        if settle_s < 0 or max_move_s <= 0:
            raise ConfigError("settle_s must be >= 0 and max_move_s > 0 (seconds)")
        self.mode = mode
        self.speed_deg_per_s = float(speed_deg_per_s)
        self.pin = int(pin)
        self.neutral_deg = int(neutral_deg)
        self.start_deg = float(start_deg)
        self.settle_s = float(settle_s)
        self.max_move_s = float(max_move_s)
        self.safe_commands = (
            ("stop",) if mode == "continuous" else (f"{self.pin} {self.neutral_deg}",)
        )
        self._angle_deg = 0.0
        self.angle_known = True
        link = SerialLink(port, baudrate=baudrate, timeout_s=timeout_s, boot_s=boot_s,
                          name="pan servo (ESP32)")
        super().__init__(link)
        if handshake:
            self._handshake("labkit-servo", "firmware/esp32_servo")

    @property
    def angle_deg(self) -> float:
        """Sum of the rotations commanded and confirmed so far, degrees."""
        return self._angle_deg

    def rotate(self, angle_deg: float) -> None:
        """Turn by ``angle_deg`` (positive: ``forward``) and wait until the move ends.

        On any error the safe state is sent and :attr:`angle_known` becomes False (the head
        stopped somewhere in the move).
        """
        a = float(angle_deg)
        if a != a or abs(a) == float("inf"):
            raise ConfigError(f"rotate({angle_deg!r}): angle must be finite")
        if a == 0:
            return
        dwell = abs(a) / self.speed_deg_per_s
        if dwell > self.max_move_s:
            raise ConfigError(
                f"rotate({a:g}) takes {dwell:.1f} s at {self.speed_deg_per_s:g} deg/s, more "
                f"than max_move_s={self.max_move_s:g}: split the turn or raise max_move_s"
            )
        if self.mode == "positional":
            target = self.start_deg + self._angle_deg + a
            servo = round(target)
            if not 0 <= servo <= 180:
                raise ConfigError(
                    f"rotate({a:g}): the positional servo would go to {target:g} deg, outside "
                    "0-180. Fix: use mode='continuous' for a full pan, or change start_deg"
                )
            cmd = f"{self.pin} {servo}"
            with self._guard():
                self.angle_known = False
                self.link.command(cmd)
                self.link.watch(dwell + self.settle_s, during=cmd)
                self._angle_deg = servo - self.start_deg
                self.angle_known = True
            return
        cmd = "forward" if a > 0 else "backward"
        with self._guard():
            self.angle_known = False
            self.link.command(cmd)
            self.link.watch(dwell, during=cmd)
            self.link.command("stop")
            self._angle_deg += a
            self.angle_known = True
            if self.settle_s:
                self.link.watch(self.settle_s, during="stop")

    def stop(self) -> None:
        """Send ``stop`` (a continuous servo stops; harmless for a positional one)."""
        with self._guard():
            self.link.command("stop")

    def __repr__(self) -> str:
        return (f"SerialPanServo({self.port!r}, mode={self.mode!r}, "
                f"angle_deg={self._angle_deg:g})")
