import math

import numpy as np
import pytest

from labkit.errors import ConfigError
from labkit.sim.actuators import SimRoverModel, SimServoModel, make_rng

# --------------------------------------------------------------------------------------------
# Servo
# --------------------------------------------------------------------------------------------


def _errors_after(n_moves, seeds, step_deg=10.0, **kw):
    """(len(seeds), n_moves) accumulated error (true - commanded) after each move."""
    out = np.empty((len(seeds), n_moves))
    for i, s in enumerate(seeds):
        m = SimServoModel(seed=s, **kw)
        for k in range(n_moves):
            m.move(step_deg)
            out[i, k] = m.error_deg
    return out


def test_servo_random_error_grows_like_sqrt_n():
    sigma = 0.5
    err = _errors_after(
        36, range(400), speed_error_std=0.0, backlash_deg=0.0, angle_noise_std_deg=sigma,
        pulse_resolution_s=0.0,
    )
    for n in (1, 4, 16, 36):
        rms = math.sqrt(np.mean(err[:, n - 1] ** 2))
        assert rms == pytest.approx(math.sqrt(n) * sigma, rel=0.12), n
    # it accumulates: later errors are earlier errors plus independent increments
    assert np.corrcoef(err[:, 8], err[:, 35])[0, 1] > 0.3


def test_servo_speed_error_is_systematic_and_linear():
    err = _errors_after(
        20, range(300), step_deg=30.0, speed_error_std=0.02, backlash_deg=0.0,
        angle_noise_std_deg=0.0, pulse_resolution_s=0.0,
    )
    # per servo the error grows exactly linearly with the commanded travel
    np.testing.assert_allclose(err[:, 19], 20 * err[:, 0], rtol=1e-9, atol=1e-9)
    rms_per_move = math.sqrt(np.mean(err[:, 0] ** 2))
    assert rms_per_move == pytest.approx(30.0 * 0.02, rel=0.15)


def test_servo_backlash_on_direction_change():
    m = SimServoModel(
        speed_error_std=0.0, angle_noise_std_deg=0.0, backlash_deg=1.0, pulse_resolution_s=0.0
    )
    errs = []
    for delta in (30, 30, -30, -30, 30, 30):
        m.move(delta)
        errs.append(m.error_deg)
    np.testing.assert_allclose(errs, [0, 0, 1, 1, 0, 0], atol=1e-9)


def test_servo_positional_mode_does_not_accumulate():
    kw = dict(mode="positional", positional_noise_std_deg=0.3, backlash_deg=0.0)
    err = _errors_after(60, range(200), **kw)
    rms = np.sqrt(np.mean(err**2, axis=0))
    assert rms[0] == pytest.approx(0.3, rel=0.2)
    assert rms[-1] == pytest.approx(0.3, rel=0.2)
    timed = _errors_after(60, range(200), angle_noise_std_deg=0.3, speed_error_std=0.0)
    assert np.sqrt(np.mean(timed[:, -1] ** 2)) > 5 * rms[-1]


def test_servo_time_and_state():
    m = SimServoModel(speed_deg_per_s=60.0, settle_s=1.0)
    for _ in range(6):
        m.move(60.0)
    assert m.time_s == pytest.approx(12.0)
    assert m.commanded_deg == 360.0
    assert m.true_deg != m.commanded_deg
    assert m.n_moves == 6


def test_servo_seeding():
    a, b, c = (SimServoModel(seed=s) for s in (7, 7, 8))
    for m in (a, b, c):
        for d in (30, 30, -60, 90):
            m.move(d)
    assert a.true_deg == b.true_deg
    assert a.true_deg != c.true_deg
    a.reseed(8)
    for d in (30, 30, -60, 90):
        a.move(d)
    assert a.true_deg == c.true_deg


def test_servo_bad_parameters():
    with pytest.raises(ConfigError, match="mode"):
        SimServoModel(mode="stepper")
    with pytest.raises(ConfigError, match="speed_deg_per_s"):
        SimServoModel(speed_deg_per_s=0)
    with pytest.raises(ConfigError, match="angle_noise_std_deg"):
        SimServoModel(angle_noise_std_deg=-1)
    with pytest.raises(ConfigError, match="delta_deg"):
        SimServoModel().move(float("nan"))
    with pytest.raises(ConfigError, match="seed"):
        make_rng(-3)


# --------------------------------------------------------------------------------------------
# Rover
# --------------------------------------------------------------------------------------------


def _traverses(n=200, hops=5, seed0=0, **kw):
    errors, residuals = [], []
    for s in range(seed0, seed0 + n):
        m = SimRoverModel(seed=s, **kw)
        for _ in range(hops):
            m.hop()
            residuals.append(m.last_residual_yaw_deg)
        errors.append(m.position_error_m)
    return np.array(errors), np.array(residuals)


def test_rover_odometry_error_per_2m_in_study_band():
    errors, residuals = _traverses()
    assert 0.03 <= errors.mean() <= 0.04  # Study A: 3-4 cm per 2 m
    assert np.max(np.abs(residuals)) <= 1.5  # residual heading after the IMU correction
    errors2, _ = _traverses(seed0=10_000)
    assert 0.03 <= errors2.mean() <= 0.04


def test_rover_heading_correction_matters():
    _, res = _traverses(n=50, yaw_correction=False)
    assert np.max(np.abs(res)) > 1.5
    m = SimRoverModel(seed=3)
    m.turn(90.0)
    assert abs(m.heading_error_deg) <= 1.5
    assert math.degrees(m.true_state[2]) == pytest.approx(90.0, abs=1.5)
    open_loop = [SimRoverModel(seed=s, yaw_correction=False) for s in range(50)]
    for r in open_loop:
        r.turn(90.0)
    assert np.std([r.heading_error_deg for r in open_loop]) > 1.0  # 3 % of 90 deg


def test_rover_encoders_and_geometry():
    m = SimRoverModel(
        seed=1, wheel_radius_m=0.0325, encoder_pulses_per_rev=1024, yaw_correction=False
    )
    assert m.m_per_pulse == pytest.approx(2 * math.pi * 0.0325 / 1024)
    m.drive(0.4)
    n = round(0.4 / m.m_per_pulse)
    np.testing.assert_array_equal(m.encoder_counts, [n, n])
    x, y, _ = m.odom_state
    assert math.hypot(x, y) == pytest.approx(n * m.m_per_pulse, abs=1e-9)
    xt, yt, _ = m.true_state
    assert math.hypot(x - xt, y - yt) > 0
    T = m.T_world_base_odom
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
    assert T[2, 3] == 0.0
    # time: driving at the configured speed plus settling and correction turns
    assert m.time_s >= n * m.m_per_pulse / m.speed_m_per_s


def test_rover_backward_and_encoder_heading():
    m = SimRoverModel(seed=2, odometry_heading="encoders")
    m.drive(-0.8)
    assert m.odom_state[0] == pytest.approx(-0.8, abs=1e-3)
    assert m.true_state[0] < -0.7
    m.turn(-90.0)
    # encoders see the commanded turns (and corrections) but not the slip while driving
    assert math.degrees(m.odom_state[2]) == pytest.approx(-90.0, abs=5.0)
    assert abs(m.heading_error_deg) <= 1.5
    np.testing.assert_allclose(m.encoder_counts.sum(), 2 * round(-0.8 / m.m_per_pulse))


def test_rover_seeding():
    def run(seed):
        m = SimRoverModel(seed=seed)
        for _ in range(3):
            m.hop()
        m.turn(45)
        m.hop()
        return m.T_world_base_true, m.T_world_base_odom

    a, b, c = run(5), run(5), run(6)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.allclose(a[0], c[0])


def test_rover_bad_parameters():
    with pytest.raises(ConfigError, match="yaw_margin_deg"):
        SimRoverModel(yaw_tolerance_deg=1.0, yaw_margin_deg=1.0)
    with pytest.raises(ConfigError, match="encoder_pulses_per_rev"):
        SimRoverModel(encoder_pulses_per_rev=0)
    with pytest.raises(ConfigError, match="odometry_heading"):
        SimRoverModel(odometry_heading="gps")
    with pytest.raises(ConfigError, match="distance_m"):
        SimRoverModel().drive(float("inf"))


def test_make_rng_has_one_meaning_of_none():
    """None is the caller's default seed where it names one, else refused; a generator is
    passed through; ints and seed sequences seed a new one; anything else is refused."""
    g = np.random.default_rng(5)
    assert make_rng(g) is g
    assert make_rng(None, default=0).random() == np.random.default_rng(0).random()
    assert make_rng(None, default=3).random() == make_rng(3).random()
    assert make_rng(np.int64(4)).random() == np.random.default_rng(4).random()
    ss = np.random.SeedSequence(9)
    assert make_rng(ss).random() == np.random.default_rng(np.random.SeedSequence(9)).random()
    with pytest.raises(ConfigError, match="rng=None"):
        make_rng(None, name="rng")
    for bad in (2.5, True, "1", -1):
        with pytest.raises(ConfigError, match="seed="):
            make_rng(bad, default=0)
    # the actuator models: None is seed 0
    a, b = SimRoverModel(seed=None), SimRoverModel(seed=0)
    assert a.wheel_scale == b.wheel_scale and a.imu_bias_rad_per_s == b.imu_bias_rad_per_s
