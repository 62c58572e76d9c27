import math
from types import SimpleNamespace

import numpy as np
import pytest

import labkit.devices as devices
from labkit.camera import Frame, Intrinsics
from labkit.devices.sim import GroundTruth, SimCamera, SimPanServo, SimRig, SimRover
from labkit.errors import ConfigError, DeviceError
from labkit.poses import apply, invert, yaw_of
from labkit.rig import PanRig, RoverPanRig, TurntableRig
from labkit.sim.actuators import SimRoverModel, SimServoModel

INTR = Intrinsics(32, 24, 30.0, 30.0, 15.5, 11.5)
SPHERE_C = np.array([0.0, 0.0, 0.1])
SPHERE_R = 0.06


class FakeRenderer:
    """Analytic scene: a sphere (object 1) at SPHERE_C above the floor z = 0 (object 0)."""

    def __init__(self):
        self.calls = []

    def __call__(self, scene, T_world_cam, rng, depth_config=None, color_config=None,
                 aligned=True):
        self.calls.append(np.array(T_world_cam))
        u, v = np.meshgrid(np.arange(INTR.width), np.arange(INTR.height))
        d_cam = np.stack(
            [(u - INTR.cx) / INTR.fx, (v - INTR.cy) / INTR.fy, np.ones(u.shape)], axis=-1
        )
        R, o = T_world_cam[:3, :3], T_world_cam[:3, 3]
        d = d_cam @ R.T  # world directions with unit z in the camera
        t = np.full(u.shape, np.inf)
        oid = np.full(u.shape, -1)
        n = np.zeros(u.shape + (3,))
        with np.errstate(divide="ignore", invalid="ignore"):
            t_floor = -o[2] / d[..., 2]
        hit = np.isfinite(t_floor) & (t_floor > 0)
        t[hit], oid[hit] = t_floor[hit], 0
        n[hit] = (0, 0, 1)
        oc = o - SPHERE_C
        a = np.sum(d * d, -1)
        b = 2 * d @ oc
        c = oc @ oc - SPHERE_R**2
        disc = b * b - 4 * a * c
        with np.errstate(invalid="ignore"):
            ts = (-b - np.sqrt(disc)) / (2 * a)
        hs = (disc > 0) & (ts > 0) & (ts < t)
        t[hs], oid[hs] = ts[hs], 1
        p = o + t[..., None] * d
        n[hs] = (p[hs] - SPHERE_C) / SPHERE_R
        gt = np.where(np.isfinite(t), t, 0.0).astype(np.float32)  # z-depth: d has unit z
        depth = np.where(gt > 0, gt + 0.001 * rng.standard_normal(gt.shape), 0).astype(np.float32)
        rgb = np.zeros(gt.shape + (3,), np.uint8)
        rgb[oid == 1] = (200, 50, 50)
        return SimpleNamespace(
            rgb=rgb, depth=depth, gt_depth=gt, normals=n.astype(np.float32), object_id=oid,
            material_id=oid, intrinsics=INTR,
        )


@pytest.fixture
def fake():
    return FakeRenderer()


def turntable_camera(fake, seed=0, **servo_kw):
    rig = TurntableRig()
    servo = SimPanServo(SimServoModel(**servo_kw), seed=seed)
    return SimCamera("analytic", rig, servo, renderer=fake, intrinsics=INTR, seed=seed)


def test_protocols_are_satisfied(fake):
    cam = turntable_camera(fake)
    assert isinstance(cam, devices.Camera)
    assert isinstance(cam.servo, devices.PanServo)
    assert isinstance(SimRover(), devices.Rover)
    assert cam.intrinsics == INTR


def test_capture_pose_is_believed_and_ground_truth_is_true(fake):
    cam = turntable_camera(fake, seed=4)
    for _ in range(4):
        cam.servo.rotate(60.0)
    frame = cam.capture()
    gt = cam.ground_truth()
    assert isinstance(frame, Frame) and isinstance(gt, GroundTruth)
    rig = cam.rig
    np.testing.assert_allclose(frame.T_world_cam, rig.T_world_cam(cam.servo.angle_deg))
    np.testing.assert_allclose(gt.T_world_cam, rig.T_world_cam(cam.servo.true_angle_deg))
    np.testing.assert_allclose(fake.calls[-1], gt.T_world_cam)  # rendered from the truth
    assert cam.servo.angle_deg == 240.0
    err = cam.servo.true_angle_deg - cam.servo.angle_deg
    assert abs(err) > 1e-3
    # the two poses differ by a rotation of -err about the turntable axis (360 - angle)
    dyaw = math.degrees(yaw_of(gt.T_world_cam) - yaw_of(frame.T_world_cam))
    assert (dyaw + err + 180) % 360 - 180 == pytest.approx(0.0, abs=1e-9)
    t_err, _ = gt.pose_error
    assert t_err == pytest.approx(2 * rig.axis_distance_m * math.sin(math.radians(abs(err) / 2)))
    # exact ground truth comes with the frame: the sphere is in view, on the principal point
    assert frame.depth.shape == (24, 32) and frame.rgb.shape == (24, 32, 3)
    assert gt.object_id[12, 16] == 1
    p = apply(invert(gt.T_world_cam), SPHERE_C[None])[0]
    assert gt.depth[12, 16] == pytest.approx(p[2] - SPHERE_R, abs=0.02)
    assert frame.meta["servo_angle_deg"] == 240.0
    assert gt.true_servo_angle_deg == cam.servo.true_angle_deg
    assert frame.timestamp == pytest.approx(cam.servo.sim_time_s + 1 / 30)


def test_ground_truth_needs_a_frame_and_close_is_safe(fake):
    cam = turntable_camera(fake)
    with pytest.raises(DeviceError, match="capture"):
        cam.ground_truth()
    cam.capture()
    cam.close()
    cam.close()  # idempotent
    assert cam.closed
    with pytest.raises(DeviceError):
        cam.capture()
    servo = cam.servo
    servo.rotate(30)
    servo.close()
    servo.close()
    assert servo.state == "neutral" and servo.closed
    with pytest.raises(DeviceError):
        servo.rotate(30)
    rover = SimRover()
    rover.forward(0.4)
    rover.close()
    rover.close()
    assert rover.state == "stopped"
    for call in (lambda: rover.forward(0.4), lambda: rover.turn(10), lambda: rover.backward(1)):
        with pytest.raises(DeviceError):
            call()
    assert rover.odometry().shape == (4, 4)  # state stays readable


def test_open_by_name(fake):
    cam = devices.open_camera("sim", scene="analytic", renderer=fake, intrinsics=INTR)
    assert isinstance(cam, SimCamera)
    assert cam.capture().T_world_cam.shape == (4, 4)
    servo = devices.open_servo("sim", seed=3)
    servo.rotate(90)
    assert servo.angle_deg == 90 and servo.true_angle_deg != 90
    rover = devices.open_rover("sim", seed=3)
    rover.forward(0.4)
    assert not np.allclose(rover.odometry(), rover.true_pose())
    with pytest.raises(ConfigError, match="scene"):
        devices.open_camera("sim", scene=None)


def test_seeds_fix_everything(fake):
    def run(seed):
        sr = SimRig.mobile("analytic", seed=seed, renderer=fake, intrinsics=INTR)
        poses = []
        for _ in range(2):
            sr.rover.forward(0.4)
            for _ in range(3):
                sr.servo.rotate(30)
                f = sr.camera.capture()
                poses.append((f.T_world_cam, sr.true_T_world_cam(), f.depth))
        return poses

    a, b, c = run(1), run(1), run(2)
    for pa, pb in zip(a, b, strict=True):
        for x, y in zip(pa, pb, strict=True):
            np.testing.assert_array_equal(x, y)
    assert not np.allclose(a[-1][1], c[-1][1])
    assert not np.array_equal(a[0][2], c[0][2])


def test_mobile_rig_uses_odometry_and_true_pose(fake):
    sr = SimRig.mobile("analytic", seed=5, renderer=fake, intrinsics=INTR)
    assert isinstance(sr.rig, RoverPanRig)
    for _ in range(5):
        sr.rover.forward(0.4)
    sr.servo.rotate(30)
    f = sr.camera.capture()
    gt = sr.camera.ground_truth()
    np.testing.assert_allclose(f.T_world_cam, sr.rig.T_world_cam(30.0, sr.rover.odometry()))
    np.testing.assert_allclose(
        gt.T_world_cam, sr.rig.T_world_cam(sr.servo.true_angle_deg, sr.rover.true_pose())
    )
    t_err, r_err = gt.pose_error
    assert 0.001 < t_err < 0.2 and r_err > 0
    assert f.meta["odometry_xy_yaw"][0] == pytest.approx(2.0, abs=1e-3)
    assert sr.sim_time_s == pytest.approx(sr.servo.sim_time_s + sr.rover.sim_time_s + 1 / 30)
    sr.close()
    sr.close()
    assert sr.camera.closed and sr.servo.closed and sr.rover.closed


def test_pan_and_turntable_bundles(fake):
    sr = SimRig.pan("analytic", seed=0, renderer=fake, intrinsics=INTR)
    assert isinstance(sr.rig, PanRig) and sr.rover is None
    sr.servo.rotate(90)
    assert math.degrees(yaw_of(sr.believed_T_world_cam())) == pytest.approx(90.0)
    assert math.degrees(yaw_of(sr.true_T_world_cam())) == pytest.approx(
        sr.servo.true_angle_deg
    )
    st = SimRig.turntable("analytic", seed=0, renderer=fake, intrinsics=INTR)
    assert isinstance(st.rig, TurntableRig)
    np.testing.assert_allclose(st.true_T_world_cam(), TurntableRig().T_world_cam(0.0))


def test_true_rig_can_differ_from_assumed(fake):
    assumed = TurntableRig(radius_m=0.375)
    true = TurntableRig(radius_m=0.385)
    servo = SimPanServo(SimServoModel(angle_noise_std_deg=0, speed_error_std=0, backlash_deg=0))
    cam = SimCamera("x", assumed, servo, true_rig=true, renderer=fake, intrinsics=INTR)
    cam.capture()
    t_err, r_err = cam.ground_truth().pose_error
    assert t_err == pytest.approx(0.01, abs=1e-4)


def test_bad_wiring_raises_config_errors(fake):
    with pytest.raises(ConfigError, match="rover"):
        SimCamera("x", RoverPanRig(), SimPanServo(), renderer=fake)
    with pytest.raises(ConfigError, match="rig"):
        SimCamera("x", None, SimPanServo(), renderer=fake)
    with pytest.raises(ConfigError, match="SimServoModel"):
        SimPanServo(model="fast")
    with pytest.raises(ConfigError, match="SimRoverModel"):
        SimRover(model=3)


def test_rover_device_model_and_start():
    model = SimRoverModel(distance_error_std=0.0)
    rover = SimRover(model, seed=9, start=(1.0, 2.0, 90.0))
    np.testing.assert_allclose(rover.true_pose()[:3, 3], [1, 2, 0])
    np.testing.assert_allclose(rover.odometry(), rover.true_pose())
    rover.forward(0.4)
    rover.backward(0.4)
    rover.turn(-90)
    assert rover.odometry()[:2, 3] == pytest.approx([1.0, 2.0], abs=0.01)
    assert math.degrees(yaw_of(rover.true_pose())) == pytest.approx(0.0, abs=1.5)
    assert rover.sim_time_s > 0
    assert math.isfinite(rover.imu_yaw_deg())


def test_real_renderer_turntable_scene():
    sensor = pytest.importorskip("labkit.sim.sensor")
    scenes = pytest.importorskip("labkit.sim.scenes")
    from labkit.camera import realsense_preset

    intr = realsense_preset("D435i", "depth", 640, 480).scaled(80, 60)
    cfg = sensor.DepthSensorConfig(width=80, height=60, intrinsics=intr)
    sr = SimRig.turntable(scenes.figurine(seed=0), seed=0, depth_config=cfg)
    assert sr.camera.intrinsics == intr
    sr.servo.rotate(60.0)
    frame = sr.camera.capture()
    gt = sr.camera.ground_truth()
    assert frame.depth.shape == (60, 80) and frame.rgb.shape == (60, 80, 3)
    assert np.count_nonzero(frame.depth) > 0.3 * frame.depth.size
    # the object is in the middle of the image, about the rig's distance away
    fig_ids = set(sr.scene.ids(region="foreground"))
    assert int(gt.object_id[30, 40]) in fig_ids
    assert 0.2 < gt.depth[30, 40] < 0.4
    np.testing.assert_allclose(frame.T_world_cam, sr.rig.T_world_cam(60.0))
    assert not np.allclose(gt.T_world_cam, frame.T_world_cam)


def test_fixed_pan_base_and_mobile_start(fake):
    from labkit.rig import base_pose

    base = base_pose(1.0, -0.5, 90.0)
    sr = SimRig.pan("x", seed=0, renderer=fake, intrinsics=INTR, T_world_base=base)
    np.testing.assert_allclose(sr.believed_T_world_cam()[:3, 3], [1.0, -0.5, 1.3])
    assert math.degrees(yaw_of(sr.believed_T_world_cam())) == pytest.approx(90.0)
    with pytest.raises(ConfigError, match="T_world_base"):
        SimRig.turntable("x", renderer=fake, T_world_base=base)
    sm = SimRig.mobile("x", seed=0, renderer=fake, intrinsics=INTR, start=(-1.0, 0.5, 180.0))
    np.testing.assert_allclose(sm.rover.odometry(), base_pose(-1.0, 0.5, 180.0), atol=1e-12)
    sm.rover.forward(0.4)
    assert sm.rover.odometry()[0, 3] == pytest.approx(-1.4, abs=1e-3)
