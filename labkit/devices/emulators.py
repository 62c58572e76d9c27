"""Firmware emulators: the ESP32 pan servo and the Arduino rover, over a pseudo-terminal.

Each emulator opens a pty pair (``pty.openpty()``), answers the labkit line protocol
(``docs/hardware.md``) on the master side in a thread, and exposes the slave's path as
:attr:`FirmwareEmulator.port`, which the real drivers open like ``/dev/ttyUSB0``::

    with ServoEmulator() as emu, SerialPanServo(emu.port, speed_deg_per_s=600) as servo:
        servo.rotate(30)
    emu.received   # ['ping', 'forward', 'stop', ..., 'stop']

Fault switches (constructor or :meth:`FirmwareEmulator.set_fault`), applied from the
``after``-th command on (0: from the first command):

- ``"silent"``: never answers (a hung firmware);
- ``"garbage"``: answers junk bytes ending in a newline (wrong baud rate, wrong device);
- ``"err"``: answers ``err <reason>``;
- ``"hangup"``: accepts a move with ``ok`` and closes the line ``hangup_after_s`` later
  (mid-move: cable pulled, board browned out); any other command closes it at once;
- ``"slow"``: answers after ``delay_s`` (longer or shorter than the driver's timeout).

Every command line received is appended to :attr:`FirmwareEmulator.received`, whatever the
fault, so tests can check that the safe-state command arrived. POSIX only (``pty``).
"""

from __future__ import annotations

import math
import os
import select
import threading
import time

from labkit.errors import ConfigError

__all__ = ["FAULTS", "FirmwareEmulator", "ServoEmulator", "RoverEmulator"]

FAULTS = ("silent", "garbage", "err", "hangup", "slow")
GARBAGE = b"\x8f\xfe~\x00?? 7e3a\xc3(\n"


class FirmwareEmulator:
    """Base class: a pty, a reader thread, fault switches. Subclasses implement :meth:`handle`.

    Parameters
    ----------
    fault : one of :data:`FAULTS` or None
    after : int
        Commands answered normally before the fault applies.
    delay_s : float, seconds
        Reply delay of the ``"slow"`` fault.
    hangup_after_s : float, seconds
        How long after accepting a move the ``"hangup"`` fault closes the line.
    err_reason : str
        Text of the ``"err"`` fault's reply.
    """

    name = "firmware"
    motion_commands: tuple[str, ...] = ()

    def __init__(
        self,
        *,
        fault: str | None = None,
        after: int = 0,
        delay_s: float = 0.5,
        hangup_after_s: float = 0.05,
        err_reason: str = "emulated fault",
    ):
        import pty
        import tty

        self.received: list[str] = []
        self.replies: list[str] = []
        self.hung_up = False
        self._lock = threading.Lock()
        self._arrived = threading.Condition(self._lock)  # notified at each received line
        self._stop = threading.Event()
        self.hangup_after_s = float(hangup_after_s)
        self.err_reason = err_reason
        self.set_fault(fault, after=after, delay_s=delay_s)
        self._master, self._slave = pty.openpty()
        tty.setraw(self._slave)
        tty.setraw(self._master)
        self.port = os.ttyname(self._slave)
        self._thread = threading.Thread(target=self._run, name=f"{self.name}-emulator",
                                        daemon=True)
        self._thread.start()

    # ---- control -------------------------------------------------------------------------

    def set_fault(self, fault: str | None, *, after: int = 0, delay_s: float | None = None) -> None:
        """Switch a fault on (``None``: off) for the commands after the next ``after`` ones."""
        if fault is not None and fault not in FAULTS:
            raise ConfigError(f"emulator fault {fault!r}: choose one of {FAULTS} or None")
        if after < 0:
            raise ConfigError(f"after={after}: must be >= 0")
        with self._lock:
            self.fault = fault
            self._fault_from = len(getattr(self, "received", [])) + int(after)
            if delay_s is not None:
                self.delay_s = float(delay_s)

    def wait_for_command(self, command: str, *, start: int = 0, timeout_s: float = 10.0) -> bool:
        """Wait until ``command`` is among the lines received from index ``start`` on.

        Parameters
        ----------
        command : str
            The whole command line, e.g. ``"stop"``.
        start : int
            Ignore the lines received before this index.
        timeout_s : float, seconds
            Longest wait; a slow machine only makes the wait longer.

        Returns
        -------
        bool
            True as soon as the line arrived, False when ``timeout_s`` passed without it.
        """
        with self._arrived:
            return self._arrived.wait_for(
                lambda: command in self.received[start:], timeout=float(timeout_s)
            )

    def __enter__(self):
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def stop(self) -> None:
        """Stop the thread and close both ends of the pty (idempotent)."""
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)
        self._close_master()
        if self._slave is not None:
            try:
                os.close(self._slave)
            except OSError:
                pass
            self._slave = None

    def __del__(self) -> None:  # pragma: no cover - garbage collector
        try:
            self.stop()
        except Exception:  # noqa: BLE001
            pass

    # ---- firmware behaviour (subclasses) -------------------------------------------------

    def handle(self, command: str) -> str:
        """The reply line of a healthy firmware to ``command`` (without the newline)."""
        raise NotImplementedError

    # ---- internals -----------------------------------------------------------------------

    def _close_master(self) -> None:
        with self._lock:
            fd, self._master = self._master, None
        if fd is not None:
            try:
                os.close(fd)
            except OSError:
                pass

    def _send(self, data: bytes) -> None:
        fd = self._master
        if fd is None:
            return
        try:
            os.write(fd, data)
        except OSError:
            pass

    def _run(self) -> None:
        buf = bytearray()
        while not self._stop.is_set():
            fd = self._master
            if fd is None:
                return
            try:
                ready, _, _ = select.select([fd], [], [], 0.02)
            except (OSError, ValueError):
                return
            if not ready:
                continue
            try:
                chunk = os.read(fd, 4096)
            except OSError:
                # nobody holds the slave open right now (the driver closed the port): the
                # emulator keeps its own slave fd, so this only happens at shutdown
                if self._stop.wait(0.02):
                    return
                continue
            buf.extend(chunk)
            while b"\n" in buf and not self._stop.is_set():
                raw, _, rest = bytes(buf).partition(b"\n")
                buf[:] = rest
                line = raw.decode("ascii", "replace").strip()
                if line:
                    self._dispatch(line)
                if self._master is None:
                    return

    def _dispatch(self, line: str) -> None:
        with self._lock:
            index = len(self.received)
            self.received.append(line)
            self._arrived.notify_all()
            fault = self.fault if index >= self._fault_from else None
        if fault == "silent":
            return
        if fault == "garbage":
            self._send(GARBAGE)
            return
        if fault == "err":
            self._reply(f"err {self.err_reason}")
            return
        if fault == "slow":
            if self._stop.wait(self.delay_s):
                return
            self._reply(self.handle(line))
            return
        if fault == "hangup":
            if line.split()[0] in self.motion_commands or self._is_motion(line):
                self._reply(self.handle(line))
                self._stop.wait(self.hangup_after_s)
            self.hung_up = True
            self._close_master()
            return
        self._reply(self.handle(line))

    def _is_motion(self, line: str) -> bool:
        return False

    def _reply(self, text: str) -> None:
        self.replies.append(text)
        self._send((text + "\n").encode("ascii"))


def _number(text: str) -> float | None:
    try:
        v = float(text)
    except ValueError:
        return None
    return v if math.isfinite(v) else None


class ServoEmulator(FirmwareEmulator):
    """The ESP32 pan-servo firmware (``firmware/esp32_servo``).

    Commands: ``<pin> <angle>`` (positional servo, integer 0-180), ``forward``, ``backward``,
    ``stop`` (continuous-rotation servo), ``ping`` (``ok labkit-servo 1``).

    Attributes
    ----------
    position_deg : float
        Last positional angle commanded.
    motion : int
        +1 turning forward, -1 backward, 0 stopped (continuous servo).
    turned_deg : float
        Angle the continuous servo turned at ``speed_deg_per_s`` (what a real one would do).
    """

    name = "esp32-servo"
    motion_commands = ("forward", "backward")

    def __init__(self, *, pin: int = 13, speed_deg_per_s: float = 600.0, **kwargs):
        self.pin = int(pin)
        self.speed_deg_per_s = float(speed_deg_per_s)
        self.position_deg = 90.0
        self.motion = 0
        self.turned_deg = 0.0
        self._since = time.monotonic()
        super().__init__(**kwargs)

    def _is_motion(self, line: str) -> bool:
        parts = line.split()
        return len(parts) == 2 and parts[0].isdigit()

    def _integrate(self) -> None:
        now = time.monotonic()
        self.turned_deg += self.motion * self.speed_deg_per_s * (now - self._since)
        self._since = now

    def handle(self, command: str) -> str:
        parts = command.split()
        head = parts[0]
        if head == "ping" and len(parts) == 1:
            return "ok labkit-servo 1"
        if head in ("forward", "backward", "stop") and len(parts) == 1:
            self._integrate()
            self.motion = {"forward": 1, "backward": -1, "stop": 0}[head]
            return "ok"
        if head.isdigit() and len(parts) == 2:
            if int(head) != self.pin:
                return f"err unknown pin {head} (servo on pin {self.pin})"
            if not parts[1].isdigit() or not 0 <= int(parts[1]) <= 180:
                return f"err bad angle {parts[1]} (integer 0-180)"
            self.position_deg = float(parts[1])
            return "ok"
        return f"err unknown command {command}"


class RoverEmulator(FirmwareEmulator):
    """The Arduino rover firmware (``firmware/arduino_rover``).

    Commands: ``forward <cm>``, ``backward <cm>``, ``turnLeft <deg>``, ``turnRight <deg>``,
    ``stop``, ``odom`` (``ok <x_cm> <y_cm> <yaw_deg>`` from the emulated encoders),
    ``ping`` (``ok labkit-rover 1``). Distances 0-500 cm, angles 0-360 deg.

    Attributes
    ----------
    x_cm, y_cm, yaw_deg : float
        Pose the emulated wheels reached (applied when a move is accepted), odometry frame
        (x forward at the start, y left, yaw counter-clockwise).
    """

    name = "arduino-rover"
    motion_commands = ("forward", "backward", "turnLeft", "turnRight")

    def __init__(self, **kwargs):
        self.x_cm = 0.0
        self.y_cm = 0.0
        self.yaw_deg = 0.0
        super().__init__(**kwargs)

    def handle(self, command: str) -> str:
        parts = command.split()
        head = parts[0]
        if head == "ping" and len(parts) == 1:
            return "ok labkit-rover 1"
        if head == "stop" and len(parts) == 1:
            return "ok"
        if head == "odom" and len(parts) == 1:
            return f"ok {self.x_cm:.1f} {self.y_cm:.1f} {self.yaw_deg:.1f}"
        if head in self.motion_commands:
            if len(parts) != 2:
                return f"err {head} needs one number"
            v = _number(parts[1])
            limit = 500.0 if head in ("forward", "backward") else 360.0
            if v is None or not 0 <= v <= limit:
                return f"err bad value {parts[1]} (0-{limit:g})"
            if head in ("forward", "backward"):
                d = v if head == "forward" else -v
                yaw = math.radians(self.yaw_deg)
                self.x_cm += d * math.cos(yaw)
                self.y_cm += d * math.sin(yaw)
            else:
                self.yaw_deg += v if head == "turnLeft" else -v
            return "ok"
        return f"err unknown command {command}"
