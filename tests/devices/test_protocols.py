"""Every simulated, serial and emulated device satisfies its protocol (labkit.devices.base),
and the protocols' shared meanings hold: ``backward(d)`` drives back by ``d`` along the
heading, every rig takes the angle first and the base pose second."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest

from labkit.devices import Camera, GroundTruthSource, PanServo, Rig, Rover
from labkit.devices.sim import SimCamera, SimPanServo, SimRig, SimRover
from labkit.rig import PanRig, RoverPanRig, TurntableRig, base_pose
from labkit.sim.scene import Scene

posix_only = pytest.mark.skipif(sys.platform == "win32", reason="the emulators need POSIX ptys")
ROVER = dict(speed_m_per_s=2.0, turn_speed_deg_per_s=900.0, timeout_s=0.5)


def test_sim_devices_satisfy_their_protocols():
    scene = Scene()
    rig = SimRig.mobile(scene, seed=0)
    assert isinstance(rig.servo, PanServo) and isinstance(SimPanServo(), PanServo)
    assert isinstance(rig.rover, Rover) and isinstance(SimRover(), Rover)
    assert isinstance(rig.camera, Camera) and isinstance(rig.camera, GroundTruthSource)
    assert isinstance(SimCamera(scene), GroundTruthSource)
    assert isinstance(rig.rig, Rig)
    for geometry in (TurntableRig(), PanRig(), RoverPanRig()):
        assert isinstance(geometry, Rig)
    # the protocols are not satisfied by anything
    assert not isinstance(SimPanServo(), Rover) and not isinstance(SimRover(), PanServo)
    assert not isinstance(rig.rover, Rig) and not isinstance(rig.rig, Camera)


def test_a_camera_without_ground_truth_is_no_ground_truth_source():
    class Bare:
        intrinsics = None

        def capture(self):
            raise NotImplementedError

        def close(self):
            pass

    assert isinstance(Bare(), Camera) and not isinstance(Bare(), GroundTruthSource)


@posix_only
@pytest.mark.timeout(20)
def test_serial_devices_on_the_emulators_satisfy_their_protocols():
    from labkit.devices.emulators import RoverEmulator, ServoEmulator
    from labkit.devices.serial_rover import SerialRover
    from labkit.devices.serial_servo import SerialPanServo

    with ServoEmulator(speed_deg_per_s=900.0) as s_emu, RoverEmulator() as r_emu:
        with SerialPanServo(s_emu.port, speed_deg_per_s=900.0, timeout_s=0.5) as servo:
            assert isinstance(servo, PanServo) and not isinstance(servo, Rover)
        with SerialRover(r_emu.port, **ROVER) as rover:
            assert isinstance(rover, Rover) and not isinstance(rover, PanServo)


def test_sim_rover_backward_drives_back_along_the_heading():
    a, b = SimRover(seed=1, start=(1.0, 2.0, 30.0)), SimRover(seed=1, start=(1.0, 2.0, 30.0))
    T0 = a.odometry()
    a.backward(0.5)
    b.forward(-0.5)
    np.testing.assert_array_equal(a.odometry(), b.odometry())  # backward(d) = forward(-d)
    np.testing.assert_array_equal(a.true_pose(), b.true_pose())
    heading = T0[:3, 0]
    moved = a.odometry()[:3, 3] - T0[:3, 3]
    assert moved @ heading == pytest.approx(-0.5, abs=0.02)  # odometry error of a 0.5 m hop
    assert abs(moved @ np.array([-heading[1], heading[0], 0.0])) < 0.02


@posix_only
@pytest.mark.timeout(20)
def test_serial_rover_backward_drives_back_along_the_heading():
    from labkit.devices.emulators import RoverEmulator
    from labkit.devices.serial_rover import SerialRover

    with RoverEmulator() as emu, SerialRover(emu.port, **ROVER) as rover:
        rover.turn(30)
        T0 = rover.odometry()
        rover.backward(0.25)
        T1 = rover.odometry()
        assert emu.received[-2:] == ["backward 25", "stop"]
        yaw = math.radians(30)
        np.testing.assert_allclose(T1[:3, 3] - T0[:3, 3],
                                   [-0.25 * math.cos(yaw), -0.25 * math.sin(yaw), 0], atol=1e-9)
        np.testing.assert_allclose(T1[:3, :3], T0[:3, :3], atol=1e-12)
        # the emulated encoders moved back too
        assert (emu.x_cm, emu.y_cm) == pytest.approx((-25 * math.cos(yaw), -25 * math.sin(yaw)))


@pytest.mark.parametrize("rig", [TurntableRig(), PanRig(radius_m=0.1), RoverPanRig()],
                         ids=lambda r: type(r).__name__)
def test_rigs_agree_on_the_argument_order(rig):
    base = base_pose(0.5, -1.0, 45.0)
    T = rig.T_world_cam(30.0, base)
    np.testing.assert_allclose(T, base @ rig.T_world_cam(30.0), atol=1e-12)
    np.testing.assert_allclose(rig.camera_pose(30.0, base), T, atol=1e-12)
