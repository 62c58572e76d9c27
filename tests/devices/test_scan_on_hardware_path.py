"""The real room-scan procedure, unchanged, on the real code paths: a RealSense playback
camera (a simulated session recorded through pyrealsense2's software device) and the serial
servo driver talking to the ESP32 firmware emulator over a pseudo-terminal."""

import numpy as np
import pytest

from labkit import scans
from labkit.devices.emulators import ServoEmulator
from labkit.devices.realsense import RealSenseCamera, record_frames
from labkit.devices.serial_servo import SerialPanServo
from labkit.rig import PanRig
from labkit.scans import experiments as scan_experiments
from labkit.sim import scenes


@pytest.mark.timeout(60, method="thread")
def test_room_scan_runs_on_a_recording_and_an_emulated_servo(tmp_path):
    # six views of the simulated room, 60 deg apart, recorded to a .db3 file
    sim = scan_experiments.make_room_rig(
        {"camera_height_m": 1.3, "radius_m": 0.0, "seed": 0, "width": 320, "height": 240},
        scenes.room(0),
    )
    frames = []
    for k in range(6):
        if k:
            sim.servo.rotate(60.0)
        frames.append(sim.camera.capture())
    path = record_frames(tmp_path / "room.db3", frames, fps=6)
    rig = PanRig(height_m=1.3)
    with (
        ServoEmulator(speed_deg_per_s=3000.0) as emu,
        SerialPanServo(emu.port, speed_deg_per_s=3000.0) as servo,
        RealSenseCamera.from_file(path) as cam,
    ):
        result = scans.room_scan(
            cam, servo, rig, step_deg=60.0, settle_s=0.0, mesh=False, sor_neighbors=20
        )
    assert len(result.frames) == 6
    # the procedure placed the played-back frames with the commanded servo angles
    yaws = np.degrees(np.arctan2(result.poses[:, 1, 2], result.poses[:, 0, 2]))
    steps = (np.diff(yaws) + 180) % 360 - 180
    np.testing.assert_allclose(np.abs(steps), 60.0, atol=1e-6)
    for a, b in zip(frames, result.frames, strict=True):
        np.testing.assert_allclose(a.depth, b.depth, atol=0.0005 + 1e-6)
    assert len(result.cloud.points) > 10_000
    assert emu.received.count("forward") + emu.received.count("backward") == 5
    assert emu.received[-1] == "stop"
    assert result.time_acquisition_sim_s is None  # real devices keep no simulated clock
