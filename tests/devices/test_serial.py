"""Serial servo and rover drivers against the firmware emulators (pseudo-terminals).

Each fault (silent, garbage, err, hangup, slow) must raise its documented error, and the
safe-state command must reach the emulator whenever the line is still open. Timeouts are
short and every test has a hard limit, so nothing can hang.
"""

from __future__ import annotations

import sys
import time

import numpy as np
import pytest

from labkit import io
from labkit.devices import PanServo, Rover
from labkit.devices.emulators import RoverEmulator, ServoEmulator
from labkit.devices.serial_link import (
    FirmwareError,
    SerialGarbled,
    SerialLink,
    SerialLinkClosed,
    SerialProtocolError,
    SerialTimeout,
    parse_reply,
)
from labkit.devices.serial_rover import SerialRover
from labkit.devices.serial_servo import SerialPanServo
from labkit.errors import ConfigError, DeviceError

pytestmark = [
    pytest.mark.timeout(20),
    pytest.mark.skipif(sys.platform == "win32", reason="the emulators need POSIX ptys"),
]

TIMEOUT_S = 0.5  # driver reply timeout in these tests
SERVO = dict(speed_deg_per_s=900.0, timeout_s=TIMEOUT_S)  # 90 deg in 0.1 s
ROVER = dict(speed_m_per_s=2.0, turn_speed_deg_per_s=900.0, timeout_s=TIMEOUT_S)

# fault -> (error raised, whether the line is still open for the safe state)
FAULTS = {
    "silent": (SerialTimeout, True),
    "garbage": (SerialGarbled, True),
    "err": (FirmwareError, True),
    "slow": (SerialTimeout, True),  # answers after 1.0 s > timeout 0.5 s
    "hangup": (SerialLinkClosed, False),
}


@pytest.fixture
def servo_emu():
    with ServoEmulator(pin=13, speed_deg_per_s=900.0, delay_s=1.0) as emu:
        yield emu


@pytest.fixture
def rover_emu():
    with RoverEmulator(delay_s=1.0) as emu:
        yield emu


def test_parse_reply():
    assert parse_reply("ok") == ("ok", "")
    assert parse_reply("ok 123\r") == ("ok", "123")
    assert parse_reply("err bad angle") == ("err", "bad angle")
    assert parse_reply("# booted") == ("log", "booted")
    assert parse_reply("okay")[0] == "garbled"
    assert parse_reply("")[0] == "empty"


# ---- servo -----------------------------------------------------------------------------------


def test_servo_continuous_rotation_is_timed_and_closes_to_stop(servo_emu):
    servo = SerialPanServo(servo_emu.port, **SERVO)
    assert isinstance(servo, PanServo)
    t0 = time.monotonic()
    servo.rotate(90)
    assert time.monotonic() - t0 >= 0.1  # the dwell of 90 deg at 900 deg/s
    servo.rotate(-45)
    assert servo.angle_deg == pytest.approx(45.0)
    servo.close()
    servo.close()  # idempotent
    assert servo_emu.received == ["ping", "forward", "stop", "backward", "stop", "stop"]
    with pytest.raises(DeviceError, match="closed"):
        servo.rotate(10)


def test_servo_positional_mode_and_neutral_on_close(servo_emu):
    with SerialPanServo(servo_emu.port, mode="positional", **SERVO) as servo:
        servo.rotate(45.4)
        servo.rotate(30)
        assert servo.angle_deg == 75  # integer servo degrees
        with pytest.raises(ConfigError, match="0-180"):
            servo.rotate(120)
        assert servo_emu.position_deg == 75
    assert servo_emu.received == ["ping", "13 45", "13 75", "13 90"]


def test_servo_rejects_long_turns_before_sending(servo_emu):
    with SerialPanServo(servo_emu.port, speed_deg_per_s=10.0, max_move_s=5.0,
                        timeout_s=TIMEOUT_S) as servo:
        with pytest.raises(ConfigError, match="max_move_s"):
            servo.rotate(360)
        assert servo_emu.received == ["ping"]


@pytest.mark.parametrize("fault", list(FAULTS))
def test_servo_fault_raises_and_sends_safe_state(servo_emu, fault):
    error, line_open = FAULTS[fault]
    servo = SerialPanServo(servo_emu.port, **SERVO)
    servo_emu.set_fault(fault)
    with pytest.raises(error) as info:  # bounded by the driver's timeout and the test's limit
        servo.rotate(90)
    exc = info.value
    assert isinstance(exc, SerialProtocolError) and isinstance(exc, DeviceError)
    assert exc.port == servo_emu.port and exc.command == "forward"
    assert servo_emu.port in str(exc) and "'forward'" in str(exc) and "Fix:" in str(exc)
    assert not servo.angle_known and servo.angle_deg == 0.0
    if line_open:
        # the safe state arrives on the emulator's thread: wait for it, not for a time
        arrived = servo_emu.wait_for_command("stop", start=2, timeout_s=15.0)
        assert arrived, f"no safe-state 'stop' after the fault: {servo_emu.received}"
        assert servo_emu.received[:2] == ["ping", "forward"]
        assert servo.link.is_open
    else:
        assert servo_emu.hung_up and not servo.link.is_open
        assert any("could not be sent" in n for n in exc.__notes__)
    servo.close()  # never raises, even on a dead line


def test_servo_safe_state_on_any_exception(servo_emu, monkeypatch):
    servo = SerialPanServo(servo_emu.port, **SERVO)

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(servo.link, "watch", interrupted)
    with pytest.raises(KeyboardInterrupt):
        servo.rotate(30)
    assert servo_emu.received[-2:] == ["forward", "stop"]
    servo.close()


def test_servo_slow_within_timeout_works(servo_emu):
    servo_emu.set_fault("slow", delay_s=0.1)
    with SerialPanServo(servo_emu.port, **SERVO) as servo:
        servo.rotate(30)
        assert servo.angle_deg == 30


def test_handshake_detects_the_wrong_firmware(rover_emu):
    with pytest.raises(DeviceError, match="labkit-servo"):
        SerialPanServo(rover_emu.port, **SERVO)
    # the port was released: the right driver opens it
    with SerialRover(rover_emu.port, **ROVER) as rover:
        rover.stop()


def test_open_missing_port_names_it():
    with pytest.raises(DeviceError, match="/dev/does-not-exist.*dialout"):
        SerialPanServo("/dev/does-not-exist", **SERVO)


# ---- the link itself -------------------------------------------------------------------------


def test_late_reply_is_not_taken_for_the_next_command(rover_emu):
    link = SerialLink(rover_emu.port, timeout_s=TIMEOUT_S)
    rover_emu.set_fault("slow", delay_s=0.7)
    with pytest.raises(SerialTimeout, match="'ping'"):
        link.command("ping")
    rover_emu.set_fault(None)
    # the late 'ok labkit-rover 1' arrives while 'odom' waits: it must not answer 'odom'
    assert link.command("odom") == "0.0 0.0 0.0"
    assert any("late reply to 'ping'" in line for line in link.log)
    assert link.command("ping") == "labkit-rover 1"
    link.close()


def test_log_lines_are_not_replies(servo_emu):
    link = SerialLink(servo_emu.port, timeout_s=TIMEOUT_S)
    healthy = servo_emu.handle
    servo_emu.handle = lambda cmd: "# moving\nok" if cmd == "forward" else healthy(cmd)
    assert link.command("forward") == ""
    assert link.log == ["moving"]
    link.close()


# ---- rover -----------------------------------------------------------------------------------


def test_rover_moves_dead_reckoning_and_firmware_odometry(rover_emu):
    with SerialRover(rover_emu.port, **ROVER) as rover:
        assert isinstance(rover, Rover)
        rover.forward(0.40)
        rover.turn(90)
        rover.forward(0.2)
        rover.turn(-45)
        rover.backward(0.05)
        T = rover.odometry()
    expected_cmds = ["ping", "forward 40", "stop", "turnLeft 90", "stop", "forward 20", "stop",
                     "turnRight 45", "stop", "backward 5", "stop", "stop"]
    assert rover_emu.received == expected_cmds
    yaw = np.radians(45)
    np.testing.assert_allclose(T[:3, 3], [0.4 - 0.05 * np.cos(yaw), 0.2 - 0.05 * np.sin(yaw), 0],
                               atol=1e-9)
    np.testing.assert_allclose(np.degrees(np.arctan2(T[1, 0], T[0, 0])), 45.0)
    with SerialRover(rover_emu.port, firmware_odometry=True, **ROVER) as rover:
        np.testing.assert_allclose(rover.odometry(), T, atol=2e-3)  # the encoders agree


@pytest.mark.parametrize("fault", list(FAULTS))
def test_rover_fault_raises_and_stops(rover_emu, fault):
    error, line_open = FAULTS[fault]
    rover = SerialRover(rover_emu.port, **ROVER)
    rover_emu.set_fault(fault)
    with pytest.raises(error) as info:
        rover.forward(0.3)
    assert info.value.command == "forward 30" and rover_emu.port in str(info.value)
    assert not rover.pose_known
    np.testing.assert_array_equal(rover.odometry(), np.eye(4))  # the move was not confirmed
    if line_open:
        arrived = rover_emu.wait_for_command("stop", start=2, timeout_s=15.0)
        assert arrived, f"no safe-state 'stop' after the fault: {rover_emu.received}"
    else:
        assert rover_emu.hung_up and not rover.link.is_open
    rover.close()


def test_rover_hangup_mid_move_is_seen_during_the_dwell(rover_emu):
    rover_emu.hangup_after_s = 0.05
    rover_emu.set_fault("hangup")
    with SerialRover(rover_emu.port, handshake=False, **ROVER) as rover:
        with pytest.raises(SerialLinkClosed, match="closed while reading") as info:
            rover.forward(4.0)  # a 2 s dwell: the hang-up ends it early
    # raised by the dwell's watch of the move, not by the 'stop' sent after it
    assert info.value.command == "forward 400", info.value.command
    assert rover_emu.received == ["forward 400"], rover_emu.received


# ---- a scan loop: emulated servo and rover, a recorded camera --------------------------------


def scan(camera, servo, rover, writer, *, stops=4, step_deg=90.0, hop_m=0.1):
    """The study's loop, written against the device protocols only."""
    rover.forward(hop_m)
    for i in range(stops):
        servo.rotate(step_deg)
        frame = camera.capture()
        writer.add(frame, stop=i, pan_deg=servo.angle_deg)


@pytest.fixture(scope="module")
def recorded_session(tmp_path_factory):
    pytest.importorskip("pyrealsense2")
    from labkit.devices.realsense import record_frames
    from tests.devices.test_realsense import synthetic_frames

    frames = synthetic_frames(4)
    return record_frames(tmp_path_factory.mktemp("scan") / "session.db3", frames), frames


@pytest.mark.timeout(30, method="thread")
def test_scan_loop_runs_on_emulators_and_a_recording(recorded_session, tmp_path):
    from labkit.devices import open_camera, open_rover, open_servo

    path, frames = recorded_session
    # opened by name, as a notebook or an experiment config does
    with (ServoEmulator(speed_deg_per_s=900.0) as s_emu, RoverEmulator() as r_emu,
          open_servo("serial", port=s_emu.port, **SERVO) as servo,
          open_rover("serial", port=r_emu.port, **ROVER) as rover,
          open_camera("bag", path=path) as cam,
          io.CaptureWriter(tmp_path / "cap") as writer):
        scan(cam, servo, rover, writer)
    got = list(io.read_capture(tmp_path / "cap"))
    assert [f.meta["pan_deg"] for f in got] == [90.0, 180.0, 270.0, 360.0]
    for a, b in zip(frames, got, strict=True):
        np.testing.assert_array_equal(a.rgb, b.rgb)
        np.testing.assert_allclose(a.depth, b.depth, atol=0.0005 + 1e-6)
    assert s_emu.received.count("forward") == 4 and s_emu.received[-1] == "stop"
    assert r_emu.received[:3] == ["ping", "forward 10", "stop"]


@pytest.mark.timeout(30, method="thread")
@pytest.mark.parametrize("fault", ["err", "hangup"])
def test_fault_mid_scan_keeps_the_frames_written(recorded_session, tmp_path, fault):
    from labkit.devices.realsense import RealSenseCamera

    path, frames = recorded_session
    with ServoEmulator(speed_deg_per_s=900.0) as s_emu, RoverEmulator() as r_emu:
        # ping + 2 good turns (forward, stop each): the 3rd turn fails
        s_emu.set_fault(fault, after=5)
        with pytest.raises(DeviceError):
            with (SerialPanServo(s_emu.port, **SERVO) as servo,
                  SerialRover(r_emu.port, **ROVER) as rover,
                  RealSenseCamera.from_file(path) as cam,
                  io.CaptureWriter(tmp_path / "cap") as writer):
                scan(cam, servo, rover, writer)
        if fault == "err":
            # the safe state after the error, and again when the driver closes
            assert s_emu.received[5:] == ["forward", "stop", "stop"]
        else:
            assert s_emu.hung_up
        assert r_emu.received[-1] == "stop"  # the rover was stopped on the way out
    got = list(io.read_capture(tmp_path / "cap"))
    assert [f.meta["stop"] for f in got] == [0, 1]
    np.testing.assert_array_equal(got[1].rgb, frames[1].rgb)


def test_an_echoing_line_is_garbled_not_ok():
    # pyserial's loop:// echoes what is written, as a port without firmware behind it might
    with SerialLink("loop://", timeout_s=TIMEOUT_S) as link:
        with pytest.raises(SerialGarbled, match="'ping' got 'ping'"):
            link.command("ping")
