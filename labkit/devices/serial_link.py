"""A line-protocol client over a serial port, shared by the servo and the rover drivers.

The protocol (``docs/hardware.md``):

- the host sends one command per line, ASCII, ended by ``\\n`` (a ``\\r`` before it is ignored);
- the firmware answers every command with exactly one reply line: ``ok`` (optionally followed
  by data, ``ok 123``) or ``err <reason>``;
- lines starting with ``#`` are firmware log lines: never replies, kept in :attr:`SerialLink.log`;
- empty lines are ignored.

Every command has a timeout. A reply that is missing (timeout), garbled (anything else) or
``err`` raises a :class:`SerialProtocolError` (a :class:`labkit.errors.DeviceError`) whose
message names the port, the command, the reply and the fix. A line that closes under the host
(cable pulled, board reset, emulator hang-up) raises :class:`SerialLinkClosed` and marks the
link closed, so that drivers know that no safe-state command can reach the device any more.

The port is opened with ``serial.serial_for_url``, so a pseudo-terminal path (the emulators in
:mod:`labkit.devices.emulators`), ``loop://`` or ``socket://host:port`` work as well as
``/dev/ttyUSB0``.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from labkit.errors import ConfigError, DeviceError

__all__ = [
    "SerialProtocolError",
    "SerialTimeout",
    "SerialGarbled",
    "FirmwareError",
    "SerialLinkClosed",
    "SerialLink",
    "parse_reply",
]

#: Longest reply line accepted; longer input without a newline is garbage.
MAX_LINE_BYTES = 256
_POLL_S = 0.02


class SerialProtocolError(DeviceError):
    """A serial device did not answer a command as the protocol says.

    Attributes
    ----------
    port : str
    command : str or None
        The command line sent (``None`` while only watching the line).
    reply : str or None
        What came back (``None`` when nothing did).
    """

    kind = "protocol"

    def __init__(self, message: str, *, port: str, command: str | None, reply: str | None):
        super().__init__(message)
        self.port = port
        self.command = command
        self.reply = reply


class SerialTimeout(SerialProtocolError):
    """No complete reply line within the command's timeout."""

    kind = "timeout"


class SerialGarbled(SerialProtocolError):
    """A reply line that is neither ``ok [data]`` nor ``err <reason>``."""

    kind = "garbled"


class FirmwareError(SerialProtocolError):
    """The firmware answered ``err <reason>``; :attr:`reason` holds the text."""

    kind = "err"

    @property
    def reason(self) -> str:
        r = self.reply or ""
        return r[3:].strip() if r.startswith("err") else r


class SerialLinkClosed(SerialProtocolError):
    """The serial line closed (device unplugged, reset, hung up) or could not be written."""

    kind = "closed"


def parse_reply(line: str) -> tuple[str, str]:
    """Classify one reply line: ``("ok", data)``, ``("err", reason)``, ``("log", text)``,
    ``("empty", "")`` or ``("garbled", line)``."""
    s = line.strip()
    if not s:
        return "empty", ""
    if s.startswith("#"):
        return "log", s[1:].strip()
    head, _, rest = s.partition(" ")
    if head == "ok":
        return "ok", rest.strip()
    if head == "err":
        return "err", rest.strip() or "(no reason given)"
    return "garbled", s


class SerialLink:
    """One serial connection speaking the labkit line protocol.

    Parameters
    ----------
    port : str
        Device path (``/dev/ttyUSB0``, ``/dev/ttyACM0``, a pty path) or a pyserial URL.
    baudrate : int
        115200 for the labkit sketches.
    timeout_s : float, seconds
        Default reply timeout of every command.
    boot_s : float, seconds
        Wait after opening before the first command; an Arduino Uno resets when its port
        opens and needs about 2 s. Input that arrives meanwhile (a boot banner) is dropped.
    name : str
        What the device is (``"servo (ESP32)"``), used in error messages.
    late_reply_s : float, seconds
        After a timeout, how long a late reply to that command is still expected. The
        firmware answers in order, so the first ``ok``/``err`` within this window belongs to
        the timed-out command, not to the next one (a slow firmware's late ``ok`` never
        confirms the next command). Only the latest timed-out command is tracked, and a
        command whose wait consumed such a late reply does not become one itself, so a
        firmware that lost a command costs one extra timeout, never a cascade.
        Default ``max(2, 5 * timeout_s)``.
    """

    def __init__(
        self,
        port: str,
        *,
        baudrate: int = 115200,
        timeout_s: float = 1.0,
        boot_s: float = 0.0,
        name: str = "serial device",
        late_reply_s: float | None = None,
    ):
        if not (timeout_s > 0):
            raise ConfigError(f"timeout_s={timeout_s!r}: must be > 0 seconds")
        if boot_s < 0:
            raise ConfigError(f"boot_s={boot_s!r}: must be >= 0 seconds")
        self.port = str(port)
        self.name = name
        self.timeout_s = float(timeout_s)
        self.log: list[str] = []
        self.late_reply_s = max(2.0, 5 * self.timeout_s) if late_reply_s is None else late_reply_s
        self._late: tuple[str, float] | None = None  # (timed-out command, expected until)
        self._buf = bytearray()
        self._closed = False
        self._lost = False
        try:
            import serial
        except ModuleNotFoundError as exc:  # pragma: no cover - pyserial is in the stack
            raise ConfigError("the serial drivers need pyserial: pip install pyserial") from exc
        self._serial_exc: tuple[type[BaseException], ...] = (serial.SerialException, OSError)
        try:
            self._ser = serial.serial_for_url(
                self.port, baudrate=baudrate, timeout=_POLL_S, write_timeout=self.timeout_s
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            self._closed = True
            raise DeviceError(
                f"{self.port}: cannot open the {name} ({exc}). Fix: check the port name with "
                "`python -m labkit devices`, that no other program holds it, and that your "
                "user may open it (on Linux: member of the 'dialout' group)"
            ) from exc
        if boot_s:
            time.sleep(boot_s)
        self._drain_input()

    # ---- state ---------------------------------------------------------------------------

    @property
    def is_open(self) -> bool:
        """True while commands can still reach the device (not closed, line not lost)."""
        return not self._closed and not self._lost

    def __enter__(self) -> SerialLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Release the port (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._ser.close()
        except self._serial_exc:
            pass

    def __del__(self) -> None:  # pragma: no cover - depends on the garbage collector
        try:
            self.close()
        except Exception:  # noqa: BLE001 - never raise from a finaliser
            pass

    # ---- commands ------------------------------------------------------------------------

    def command(self, line: str, *, timeout_s: float | None = None) -> str:
        """Send one command line and wait for its reply.

        Returns
        -------
        str
            The data after ``ok`` (empty string for a bare ``ok``).

        Raises
        ------
        SerialTimeout, SerialGarbled, FirmwareError, SerialLinkClosed
        """
        cmd = line.strip()
        if not cmd or "\n" in cmd or "\r" in cmd:
            raise ConfigError(f"serial command {line!r}: must be one non-empty line")
        timeout = self.timeout_s if timeout_s is None else float(timeout_s)
        self._require_open(cmd)
        # a reply that came too late for an earlier command must not answer this one
        self._drain_input()
        self._write(cmd)
        deadline = time.monotonic() + timeout
        consumed_late = False
        while True:
            raw = self._read_line(cmd, deadline)
            if raw is None:
                partial = bytes(self._buf)
                self._buf.clear()
                if partial:
                    raise SerialGarbled(
                        self._msg(cmd, partial.decode("ascii", "replace"),
                                  f"an incomplete reply line within {timeout:g} s",
                                  "check the baud rate (115200) and that the sketch on the board "
                                  "is the labkit firmware"),
                        port=self.port, command=cmd, reply=partial.decode("ascii", "replace"),
                    )
                self._late = None if consumed_late else (cmd, time.monotonic() + self.late_reply_s)
                what = f"no reply within {timeout:g} s"
                if consumed_late:
                    what += " (only the late reply to an earlier timed-out command came)"
                raise SerialTimeout(
                    self._msg(cmd, None, what,
                              "check that the board runs the labkit firmware at the same baud "
                              "rate, is powered, and is on this port; or raise timeout_s"),
                    port=self.port, command=cmd, reply=None,
                )
            kind, text = self._classify(raw)
            if kind in ("ok", "err", "garbled") and self._take_late(raw):
                consumed_late = True
                continue
            if kind == "ok":
                return text
            if kind == "err":
                raise FirmwareError(
                    self._msg(cmd, raw, "the firmware refused the command",
                              "see the reason; send a value the firmware accepts "
                              "(docs/hardware.md lists the commands)"),
                    port=self.port, command=cmd, reply=raw,
                )
            if kind == "garbled":
                raise SerialGarbled(
                    self._msg(cmd, raw, "a reply that is neither 'ok [data]' nor 'err <reason>'",
                              "check the baud rate (115200), the port (another device?) and "
                              "that the board runs the labkit firmware"),
                    port=self.port, command=cmd, reply=raw,
                )
            # log or empty lines: keep waiting for the reply

    def send_nowait(self, line: str) -> None:
        """Write a command line without waiting for its reply (best-effort safe states)."""
        cmd = line.strip()
        self._require_open(cmd)
        self._write(cmd)

    def watch(self, duration_s: float, *, during: str | None = None) -> None:
        """Wait ``duration_s`` while watching the line (a move in progress).

        Firmware log lines are kept; an unsolicited ``err <reason>`` (a stall, an end stop)
        raises :class:`FirmwareError`, a closed line :class:`SerialLinkClosed`, anything else
        :class:`SerialGarbled`. ``during`` names the command in progress for the message.
        """
        self._require_open(during)
        deadline = time.monotonic() + max(0.0, float(duration_s))
        while time.monotonic() < deadline:
            raw = self._read_line(during, deadline)
            if raw is None:
                break
            kind, _ = self._classify(raw)
            if kind in ("ok", "err", "garbled") and self._take_late(raw):
                continue
            if kind == "err":
                raise FirmwareError(
                    self._msg(during, raw, "the firmware reported an error during the move",
                              "see the reason; the driver stopped the device"),
                    port=self.port, command=during, reply=raw,
                )
            if kind in ("ok", "garbled"):
                raise SerialGarbled(
                    self._msg(during, raw, "an unexpected line while no command was pending",
                              "check that only one program talks to this port and that the "
                              "board runs the labkit firmware"),
                    port=self.port, command=during, reply=raw,
                )

    # ---- internals -----------------------------------------------------------------------

    def _msg(self, cmd: str | None, reply: str | None, what: str, fix: str) -> str:
        c = repr(cmd) if cmd is not None else "(none pending)"
        r = repr(reply) if reply is not None else "nothing"
        return f"{self.port} ({self.name}): command {c} got {r}: {what}. Fix: {fix}"

    def _take_late(self, raw: str) -> bool:
        """Attribute a reply line to an earlier timed-out command, if one is still expected."""
        if self._late is None:
            return False
        cmd, until = self._late
        self._late = None
        if until < time.monotonic():
            return False
        self.log.append(f"(late reply to {cmd!r}) {raw}")
        return True

    def _classify(self, raw: str) -> tuple[str, str]:
        kind, text = parse_reply(raw)
        if kind == "log":
            self.log.append(text)
        return kind, text

    def _require_open(self, cmd: str | None) -> None:
        if self._closed or self._lost:
            why = "the line was lost earlier" if self._lost else "the link is closed"
            raise SerialLinkClosed(
                self._msg(cmd, None, why, "reconnect the device and open a new driver"),
                port=self.port, command=cmd, reply=None,
            )

    def _lose(self, cmd: str | None, exc: BaseException, reading: bool) -> SerialLinkClosed:
        self._lost = True
        try:
            self._ser.close()
        except self._serial_exc:
            pass
        act = "reading the reply" if reading else "writing the command"
        return SerialLinkClosed(
            self._msg(cmd, None, f"the serial line closed while {act} ({exc}); no safe-state "
                      "command can reach the device",
                      "check the USB cable and the board's power (a brown-out resets it), then "
                      "reconnect; make sure the motors have stopped"),
            port=self.port, command=cmd, reply=None,
        )

    def _write(self, cmd: str) -> None:
        try:
            self._ser.write((cmd + "\n").encode("ascii"))
            self._ser.flush()
        except UnicodeEncodeError as exc:
            raise ConfigError(f"serial command {cmd!r}: must be ASCII") from exc
        except self._serial_exc as exc:
            raise self._lose(cmd, exc, reading=False) from exc

    def _drain_input(self) -> None:
        """Drop input nobody waits for (a late reply, a boot banner), keeping it in the log."""
        try:
            while True:
                waiting = self._ser.in_waiting
                if not waiting:
                    break
                self._buf.extend(self._ser.read(waiting))
        except self._serial_exc as exc:
            raise self._lose(None, exc, reading=True) from exc
        if self._buf:
            stale = bytes(self._buf).decode("ascii", "replace")
            self._buf.clear()
            for raw in stale.splitlines():
                kind, _ = self._classify(raw)
                if kind in ("ok", "err", "garbled") and not self._take_late(raw):
                    self.log.append(f"(dropped) {raw.strip()}")

    def _read_line(self, cmd: str | None, deadline: float) -> str | None:
        """One line (without the newline) or None at the deadline."""
        while True:
            nl = self._buf.find(b"\n")
            if nl >= 0:
                raw = bytes(self._buf[:nl])
                del self._buf[: nl + 1]
                return raw.decode("ascii", "replace").rstrip("\r")
            if len(self._buf) > MAX_LINE_BYTES:
                junk = bytes(self._buf)
                self._buf.clear()
                return junk.decode("ascii", "replace")
            if time.monotonic() >= deadline:
                return None
            try:
                waiting = self._ser.in_waiting
                chunk = self._ser.read(max(1, min(waiting, 4096)))
            except self._serial_exc as exc:
                raise self._lose(cmd, exc, reading=True) from exc
            if chunk:
                self._buf.extend(chunk)


def best_effort(action: Callable[[], object]) -> BaseException | None:
    """Run ``action``; return the exception it raised (a safe state must never mask the
    original error) or None."""
    try:
        action()
    except Exception as exc:  # noqa: BLE001 - deliberately broad: reported, not raised
        return exc
    return None


class SerialDriver:
    """Base of the serial device drivers: a :class:`SerialLink`, a safe state, clean exits.

    Subclasses run every device command inside ``with self._guard():``. On any exception
    (a protocol error, a KeyboardInterrupt, a bug) the guard sends the safe-state commands
    while the line is still open, then re-raises the original error with a note saying
    whether the safe state was confirmed. :meth:`close` sends the safe state too, then
    releases the port; it is idempotent and also runs from ``__del__`` and ``__exit__``.
    """

    #: commands that bring the device to rest (set by subclasses / the constructor)
    safe_commands: tuple[str, ...] = ("stop",)

    def __init__(self, link: SerialLink, *, safe_timeout_s: float | None = None):
        self.link = link
        self.safe_timeout_s = (
            min(link.timeout_s, 0.5) if safe_timeout_s is None else float(safe_timeout_s)
        )
        self._closed = False

    @property
    def port(self) -> str:
        return self.link.port

    def __enter__(self):
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:  # pragma: no cover - garbage collector
        try:
            self.close()
        except Exception:  # noqa: BLE001 - never raise from a finaliser
            pass

    def safe_state(self) -> list[str]:
        """Send the safe-state commands (best effort); return the problems met (empty: ok)."""
        problems = []
        if not self.link.is_open:
            return [f"{self.port}: the line is closed; the safe state {self.safe_commands} "
                    "could not be sent"]
        for cmd in self.safe_commands:
            err = best_effort(lambda c=cmd: self.link.command(c, timeout_s=self.safe_timeout_s))
            if err is not None:
                problems.append(f"safe-state command {cmd!r} failed: {err}")
            if not self.link.is_open:
                break
        return problems

    class _Guard:
        def __init__(self, driver: SerialDriver):
            self.driver = driver

        def __enter__(self):
            if self.driver._closed:
                raise SerialLinkClosed(
                    f"{self.driver.port}: the driver is closed. Fix: open a new one",
                    port=self.driver.port, command=None, reply=None,
                )
            return self

        def __exit__(self, exc_type, exc, tb) -> bool:
            if exc is None:
                return False
            problems = self.driver.safe_state()
            if isinstance(exc, BaseException) and hasattr(exc, "add_note"):
                if problems:
                    exc.add_note("; ".join(problems))
                else:
                    exc.add_note(f"{self.driver.port}: safe state "
                                 f"{list(self.driver.safe_commands)} sent and confirmed")
            return False

    def _handshake(self, expected: str, firmware: str) -> str:
        """``ping`` the firmware; on any failure release the port and raise."""
        try:
            with self._guard():
                reply = self.link.command("ping")
                if not reply.startswith(expected):
                    raise DeviceError(
                        f"{self.port}: command 'ping' got 'ok {reply}', not 'ok {expected} "
                        f"<version>': another firmware on this port. Fix: flash {firmware}, "
                        "pick the right port, or pass handshake=False"
                    )
        except BaseException:
            self._closed = True
            self.link.close()
            raise
        return reply

    def _guard(self) -> SerialDriver._Guard:
        return SerialDriver._Guard(self)

    def close(self) -> None:
        """Send the safe state (while the line is open), then release the port. Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            if self.link.is_open:
                self.safe_state()
        finally:
            self.link.close()
