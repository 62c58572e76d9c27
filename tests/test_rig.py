import math

import numpy as np
import pytest

from labkit.errors import ConfigError
from labkit.poses import apply, invert, yaw_of
from labkit.rig import (
    PanRig,
    RoverPanRig,
    TurntableRig,
    base_pose,
    camera_rotation,
    digital_angle_deg,
    look_at,
    report_tilt_deg,
)

ANGLES = np.arange(0.0, 720.0, 37.5)


def assert_proper(T):
    R = T[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_array_equal(T[3], [0, 0, 0, 1])
    # zero roll: the camera's x axis is horizontal, its y axis points downward-ish
    assert abs(R[2, 0]) < 1e-12
    assert R[2, 1] <= 1e-12


def wrap_deg(a):
    return (a + 180.0) % 360.0 - 180.0


def distance_to_line(p, o, d):
    """Distance of point p to the line o + s d."""
    d = d / np.linalg.norm(d)
    v = p - o
    return np.linalg.norm(v - (v @ d) * d)


@pytest.mark.parametrize("yaw,tilt", [(0.0, 0.0), (1.0, 0.3), (-2.5, -0.4), (3.0, 1.2)])
def test_camera_rotation_axes(yaw, tilt):
    R = camera_rotation(yaw, tilt)
    T = np.eye(4)
    T[:3, :3] = R
    assert_proper(T)
    assert yaw_of(T) == pytest.approx(math.atan2(math.sin(yaw), math.cos(yaw)))
    assert math.asin(-R[2, 2]) == pytest.approx(tilt)  # optical axis below horizontal


def test_look_at_points_the_optical_axis():
    T = look_at([1.0, 2.0, 1.5], [-0.5, 0.3, 0.2])
    p_cam = apply(invert(T), np.array([[-0.5, 0.3, 0.2]]))[0]
    assert p_cam[0] == pytest.approx(0, abs=1e-12) and p_cam[1] == pytest.approx(0, abs=1e-12)
    assert p_cam[2] > 0
    with pytest.raises(ConfigError):
        look_at([0, 0, 1], [0, 0, 0])


def test_digital_angle_convention():
    assert digital_angle_deg(0) == 360.0
    assert digital_angle_deg(60) == 300.0
    assert report_tilt_deg() == pytest.approx(22.5)


def test_turntable_optical_axis_hits_object_centre():
    rig = TurntableRig()
    centre = np.array([0.0, 0.0, rig.target_height_m])
    for a in ANGLES:
        T = rig.T_world_cam(a)
        assert_proper(T)
        assert distance_to_line(centre, T[:3, 3], T[:3, 2]) < 1e-12
        # in front of the camera, on the principal point
        p = apply(invert(T), centre[None])[0]
        assert p[2] > 0 and abs(p[0]) < 1e-12 and abs(p[1]) < 1e-12
    assert 9.0 < rig.effective_tilt_deg < 10.5


def test_turntable_radius_eccentricity_height():
    rig = TurntableRig(radius_m=0.375, eccentricity_m=0.035, height_m=0.165)
    for a in ANGLES:
        T = rig.T_world_cam(a)
        p = T[:3, 3]
        phi = math.radians(360.0 - a)
        e_r = np.array([math.cos(phi), math.sin(phi), 0.0])
        e_t = np.array([-math.sin(phi), math.cos(phi), 0.0])
        assert p @ e_r == pytest.approx(0.375, abs=1e-12)  # radius to the optical centre
        assert p @ e_t == pytest.approx(0.035, abs=1e-12)  # lateral eccentricity
        assert p[2] == pytest.approx(0.165, abs=1e-12)
        assert math.hypot(p[0], p[1]) == pytest.approx(math.hypot(0.375, 0.035), abs=1e-12)
    no_ecc = TurntableRig(eccentricity_m=0.0)
    assert math.hypot(*no_ecc.T_world_cam(123.0)[:2, 3]) == pytest.approx(0.375, abs=1e-12)


def test_turntable_360_minus_servo_angle():
    rig = TurntableRig(eccentricity_m=0.0)
    for a in (0.0, 60.0, 120.0, 300.0):
        p = rig.T_world_cam(a)[:3, 3]
        az = math.degrees(math.atan2(p[1], p[0]))
        assert wrap_deg(az - (360.0 - a)) == pytest.approx(0.0, abs=1e-9)
    # a positive servo step moves the camera clockwise seen from above
    p0, p1 = rig.T_world_cam(0)[:3, 3], rig.T_world_cam(60)[:3, 3]
    assert np.cross(p0, p1)[2] < 0
    np.testing.assert_allclose(rig.T_world_cam(0), rig.T_world_cam(360), atol=1e-12)


def test_turntable_fixed_tilt_reading():
    rig = TurntableRig(tilt_deg=report_tilt_deg(112.5))
    T = rig.T_world_cam(0)
    assert math.degrees(math.asin(-T[2, 2])) == pytest.approx(22.5)
    # still looks at the rotation axis, lower down
    aim = rig.aim_point
    assert aim[2] < rig.height_m
    assert distance_to_line(aim, T[:3, 3], T[:3, 2]) < 1e-12
    with pytest.raises(ConfigError, match="tilt_deg"):
        TurntableRig(tilt_deg=112.5)
    with pytest.raises(ConfigError, match="radius_m"):
        TurntableRig(radius_m=-1)


def test_pan_rig_yaw_equals_command():
    rig = PanRig()
    for a in ANGLES:
        T = rig.T_world_cam(a)
        assert_proper(T)
        assert wrap_deg(math.degrees(yaw_of(T)) - a) == pytest.approx(0.0, abs=1e-9)
        np.testing.assert_allclose(T[:3, 3], [0, 0, 1.3], atol=1e-12)
        assert T[2, 2] == pytest.approx(0.0, abs=1e-12)  # horizontal optical axis
    # pure yaw: successive poses differ by a rotation about the vertical through the axis
    dT = rig.T_world_cam(30.0) @ invert(rig.T_world_cam(0.0))
    np.testing.assert_allclose(dT[2, :3], [0, 0, 1], atol=1e-12)
    assert math.degrees(math.atan2(dT[1, 0], dT[0, 0])) == pytest.approx(30.0)


def test_pan_rig_radius_base_and_tilt():
    rig = PanRig(height_m=1.2, radius_m=0.1, tilt_deg=25.0)
    base = base_pose(2.0, -1.0, 90.0)
    T = rig.T_world_cam(45.0, base)
    assert_proper(T)
    assert math.degrees(yaw_of(T)) == pytest.approx(135.0)
    assert math.degrees(math.asin(-T[2, 2])) == pytest.approx(25.0)
    off = T[:3, 3] - np.array([2.0, -1.0, 1.2])
    assert np.linalg.norm(off) == pytest.approx(0.1)
    assert math.degrees(math.atan2(off[1], off[0])) == pytest.approx(135.0)


def test_rover_pan_rig_bracket_offset():
    rig = RoverPanRig(bracket_offset_m=0.035, height_m=0.3)
    for x, y, yaw in ((0, 0, 0), (1.5, -0.4, 37.0), (-2, 3, -120.0)):
        base = base_pose(x, y, yaw)
        for a in (0.0, 30.0, 90.0, 200.0, 330.0):
            T = rig.T_world_cam(a, base)
            assert_proper(T)
            assert wrap_deg(math.degrees(yaw_of(T)) - yaw - a) == pytest.approx(0.0, abs=1e-9)
            off = T[:3, 3] - np.array([x, y, 0.3])
            assert off[2] == pytest.approx(0, abs=1e-12)
            assert np.linalg.norm(off) == pytest.approx(0.035, abs=1e-12)
            # lateral: along the camera's right axis, perpendicular to the optical axis
            np.testing.assert_allclose(off, 0.035 * T[:3, 0], atol=1e-12)
    # the camera circles the pan axis as it pans
    p = np.array([rig.T_world_cam(a, np.eye(4))[:2, 3] for a in range(0, 360, 30)])
    np.testing.assert_allclose(np.linalg.norm(p, axis=1), 0.035, atol=1e-12)
    assert rig.camera_pose(30.0, np.eye(4)) == pytest.approx(rig.T_world_cam(30.0, np.eye(4)))


RIGS = [TurntableRig(), PanRig(radius_m=0.1, tilt_deg=5.0, yaw_offset_deg=3.0), RoverPanRig()]


@pytest.mark.parametrize("rig", RIGS, ids=lambda r: type(r).__name__)
def test_every_rig_takes_the_angle_first_and_the_base_second(rig):
    """``T_world_cam(angle_deg, T_world_base=None)`` and ``camera_pose`` in the same order
    for every rig: the base pose composes on the left of the rig's own pose."""
    base = base_pose(1.0, -0.5, 33.0)
    for a in (0.0, 17.5, 200.0):
        T0 = rig.T_world_cam(a)
        np.testing.assert_allclose(rig.T_world_cam(a, base), base @ T0, atol=1e-12)
        np.testing.assert_allclose(rig.T_world_cam(a, T_world_base=base), base @ T0, atol=1e-12)
        np.testing.assert_allclose(rig.camera_pose(a, base), rig.T_world_cam(a, base), atol=1e-12)
        np.testing.assert_allclose(rig.camera_pose(a), T0, atol=1e-12)


def test_the_old_rover_rig_argument_order_fails_clearly():
    with pytest.raises(ConfigError, match="pan angle comes first"):
        RoverPanRig().T_world_cam(np.eye(4), 30.0)


def test_rig_look_at_is_the_one_look_at():
    import labkit.poses
    import labkit.sim

    assert look_at is labkit.poses.look_at is labkit.sim.look_at
    T = look_at([0.0, 0.0, 1.0], [2.0, 1.0, 0.5])
    assert T[2, 0] == pytest.approx(0.0, abs=1e-15)  # zero roll: the x axis is horizontal
