"""Actuator error models of the digital twin: the pan servo and the wheeled rover.

Each model keeps two states side by side: what the controller *commanded / believes* (the
commanded servo angle, the encoder odometry) and what *truly* happened (the true servo angle,
the true rover pose), plus the simulated time the motions took. The simulated devices
(:mod:`labkit.devices.sim`) wrap these models behind the device protocols, and the simulated
camera renders from the true state while stamping frames with the believed one.

Randomness comes only from the ``np.random.Generator`` each model owns (built from the
``seed`` argument), so a model is deterministic for a given seed.

Units: SI inside (metres, radians, seconds); degrees at the command boundary and in the
parameters named ``*_deg``.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from labkit.errors import ConfigError
from labkit.poses import make_pose, rot_z

__all__ = ["SimServoModel", "SimRoverModel", "make_rng"]


SeedLike = int | np.random.Generator | np.random.SeedSequence | None


def make_rng(
    seed: SeedLike, *, default: int | None = None, name: str = "seed"
) -> np.random.Generator:
    """The one coercer of seeds to ``np.random.Generator`` in labkit (the simulated sensor,
    actuators and devices all use it).

    - a ``np.random.Generator`` is returned as it is (the caller's stream, shared);
    - a ``np.random.SeedSequence`` or a non-negative int (Python or numpy) seeds a new
      ``np.random.default_rng``;
    - ``None`` means the caller's default seed: ``default`` where the caller names one (the
      actuator models and simulated devices: 0), else a :class:`ConfigError` (the sensor:
      every frame's noise must come from a stream the caller threads through; labkit never
      seeds from the clock or the global random state);
    - anything else (a negative int, a float, a bool, a string) raises :class:`ConfigError`.

    ``name`` is the argument's name in error messages.
    """
    if isinstance(seed, np.random.Generator):
        return seed
    if seed is None:
        if default is None:
            raise ConfigError(
                f"{name}=None: pass an explicit np.random.Generator or an int seed (labkit "
                "never uses the global random state)"
            )
        seed = default
    if isinstance(seed, np.random.SeedSequence):
        return np.random.default_rng(seed)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"{name}={seed!r}: pass a non-negative int or a np.random.Generator")
    return np.random.default_rng(int(seed))


def _param(name: str, value: float, *, positive: bool = False) -> float:
    v = float(value)
    if not math.isfinite(v) or v < 0 or (positive and v == 0):
        need = "> 0" if positive else ">= 0"
        raise ConfigError(f"{name}={value!r}: must be a finite number {need}")
    return v


def _wrap_rad(a: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


# --------------------------------------------------------------------------------------------
# Servo
# --------------------------------------------------------------------------------------------


class SimServoModel:
    """Pan servo with the error behaviour of Study A's pan head.

    Two modes:

    ``"timed"`` (the study's continuous-rotation servo): a relative move of ``delta`` degrees
    is a pulse of duration ``|delta| / speed_deg_per_s`` (quantised to
    ``pulse_resolution_s``). The servo truly turns at ``speed_deg_per_s * (1 + k)``, where
    ``k ~ N(0, speed_error_std)`` is drawn once per servo (a systematic speed error, e.g. load
    and supply voltage), plus a random error ``N(0, angle_noise_std_deg)`` per move (start and
    stop transients, serial latency), and loses ``backlash_deg`` of motion on the first move
    after a change of direction (gear play). Nothing measures the true angle, so the errors
    *accumulate*: after ``N`` equal moves the error has a random part growing like
    ``sqrt(N) * angle_noise_std_deg`` and a systematic part ``N * |delta| * k``.

    ``"positional"`` (a standard hobby servo with internal feedback): each command sets an
    absolute target (commanded sum of the relative moves); the true angle is the target plus
    ``N(0, positional_noise_std_deg)`` per move, offset by ``+-backlash_deg / 2`` according
    to the direction of approach (dead band). Errors do *not* accumulate.

    Every move also costs ``settle_s`` of simulated time (Study A waits 1 s after each move).

    Study A gives no servo error figures; the defaults are assumed values for an uncalibrated
    hobby continuous-rotation servo: about 0.6 deg RMS after one 30 deg move and about
    3.9 deg RMS after a full 12 x 30 deg revolution (mostly the systematic speed error).

    Parameters
    ----------
    mode : {"timed", "positional"}, default "timed"
    speed_deg_per_s : float, degrees/second, default 60.0
        Nominal turning speed the pulse durations are computed from (and the positional
        servo's slew rate for the time budget).
    speed_error_std : float, relative, default 0.01
        Standard deviation of the per-servo true-speed factor ``k`` (timed mode).
    angle_noise_std_deg : float, degrees, default 0.5
        Random error per timed move.
    backlash_deg : float, degrees, default 1.0
        Gear play lost on a change of direction (timed), or dead-band width (positional).
    positional_noise_std_deg : float, degrees, default 0.3
        Random error of each absolute positioning (positional mode).
    settle_s : float, seconds, default 1.0
        Settling wait after each move, counted as simulated time.
    pulse_resolution_s : float, seconds, default 0.001
        Timer resolution of the pulse duration (0: exact).
    seed : int, Generator or None, default None (= 0)
        Source of every random draw of this servo.
    """

    MODES = ("timed", "positional")

    def __init__(
        self,
        mode: Literal["timed", "positional"] = "timed",
        *,
        speed_deg_per_s: float = 60.0,
        speed_error_std: float = 0.01,
        angle_noise_std_deg: float = 0.5,
        backlash_deg: float = 1.0,
        positional_noise_std_deg: float = 0.3,
        settle_s: float = 1.0,
        pulse_resolution_s: float = 0.001,
        seed: int | np.random.Generator | None = None,
    ) -> None:
        if mode not in self.MODES:
            raise ConfigError(f"SimServoModel mode={mode!r}: choose one of {self.MODES}")
        self.mode = mode
        self.speed_deg_per_s = _param("speed_deg_per_s", speed_deg_per_s, positive=True)
        self.speed_error_std = _param("speed_error_std", speed_error_std)
        if self.speed_error_std >= 0.3:
            raise ConfigError(
                f"speed_error_std={speed_error_std}: a relative speed error this large can "
                "reverse the servo; use a value below 0.3"
            )
        self.angle_noise_std_deg = _param("angle_noise_std_deg", angle_noise_std_deg)
        self.backlash_deg = _param("backlash_deg", backlash_deg)
        self.positional_noise_std_deg = _param("positional_noise_std_deg", positional_noise_std_deg)
        self.settle_s = _param("settle_s", settle_s)
        self.pulse_resolution_s = _param("pulse_resolution_s", pulse_resolution_s)
        self.reseed(seed)

    def reseed(self, seed: int | np.random.Generator | None) -> None:
        """Reset the state (angles 0, time 0) and redraw the servo's speed factor from ``seed``."""
        self.rng = make_rng(seed, default=0)
        #: true speed / nominal speed, drawn once per servo
        self.speed_factor = 1.0 + self.speed_error_std * float(self.rng.standard_normal())
        self.commanded_deg = 0.0
        self.true_deg = 0.0
        self.time_s = 0.0
        self.n_moves = 0
        self._last_dir = 0  # sign of the last non-zero move, 0 before the first

    @property
    def error_deg(self) -> float:
        """True minus commanded angle, degrees."""
        return self.true_deg - self.commanded_deg

    def move(self, delta_deg: float) -> float:
        """Command a relative move.

        Parameters
        ----------
        delta_deg : float, degrees (positive counter-clockwise seen from above)

        Returns
        -------
        float, degrees
            The true angle change.
        """
        delta = float(delta_deg)
        if not math.isfinite(delta):
            raise ConfigError(f"servo move delta_deg={delta_deg!r}: must be finite")
        self.n_moves += 1
        if delta == 0.0:
            self.time_s += self.settle_s
            return 0.0
        direction = 1 if delta > 0 else -1
        reversed_dir = self._last_dir not in (0, direction)
        self._last_dir = direction
        self.commanded_deg += delta
        before = self.true_deg
        if self.mode == "timed":
            duration = abs(delta) / self.speed_deg_per_s
            if self.pulse_resolution_s > 0:
                duration = round(duration / self.pulse_resolution_s) * self.pulse_resolution_s
            travel = self.speed_deg_per_s * self.speed_factor * duration
            travel += self.angle_noise_std_deg * float(self.rng.standard_normal())
            if reversed_dir:
                travel -= self.backlash_deg
            # a short pulse cannot move the head backwards
            self.true_deg += direction * max(travel, 0.0)
            self.time_s += duration + self.settle_s
        else:
            offset = direction * 0.5 * self.backlash_deg
            noise = self.positional_noise_std_deg * float(self.rng.standard_normal())
            self.true_deg = self.commanded_deg - offset + noise
            self.time_s += abs(delta) / self.speed_deg_per_s + self.settle_s
        return self.true_deg - before

    def __repr__(self) -> str:
        return (
            f"SimServoModel(mode={self.mode!r}, commanded_deg={self.commanded_deg:.3f}, "
            f"true_deg={self.true_deg:.3f}, time_s={self.time_s:.2f})"
        )


# --------------------------------------------------------------------------------------------
# Rover
# --------------------------------------------------------------------------------------------


class SimRoverModel:
    """Differential-drive rover with wheel encoders, an IMU and Study A's hop-and-spin control.

    Driving ``d`` metres: the controller runs both wheels until their encoders count
    ``round(d / m_per_pulse)`` pulses (``m_per_pulse = 2 pi wheel_radius_m /
    encoder_pulses_per_rev``). The encoders see wheel rotation, not ground motion, so the true
    hop differs from the counted one by

    - a systematic scale ``s ~ N(0, wheel_scale_error_std)`` drawn once per rover (tyre radius
      tolerance and compression),
    - a random slip ``N(0, distance_error_std)`` relative to the hop length, per hop,
    - a lateral drift ``N(0, lateral_drift_std) * |d|`` across the direction of travel, per hop,
    - a heading change ``N(0, heading_drift_std_deg)`` during the hop (uneven traction).

    Turning ``theta`` on the spot: each wheel counts the arc ``track_width_m / 2 * theta``;
    the true turn is ``theta * (1 + N(0, turn_error_std))`` (wheel scrub).

    After each motion, when ``yaw_correction`` is on, the rover holds its target heading with
    an IMU-assisted proportional controller: it reads the IMU yaw, turns on the spot by
    ``yaw_gain`` times the heading error, and repeats until the measured error is below
    ``yaw_tolerance_deg - yaw_margin_deg`` (the margin covers the IMU's own error so that the
    *true* residual stays within ``yaw_tolerance_deg``; Study A waits until it is below
    1.5 deg).

    The IMU yaw is the true yaw plus a gyro bias drift (rate ``N(0, imu_bias_std_deg_per_s)``
    per rover, integrated over the simulated time) plus white noise
    ``N(0, imu_noise_std_deg)`` per reading.

    Odometry (what the rover believes, as ``T_world_base``): position from the encoder counts
    (mean of both wheels) integrated along the mid-hop heading; heading from the IMU
    (``odometry_heading="imu"``, IMU-assisted odometry) or from the differential encoder
    counts (``"encoders"``). The defaults are calibrated so that over 2 m traverses (five
    0.4 m hops) the mean odometry position error is about 3.5 cm, within Study A's
    3-4 cm per 2 m.

    Parameters
    ----------
    hop_m : float, metres, default 0.4
        Study A's stride between stops (used by :meth:`hop`).
    wheel_radius_m : float, metres, default 0.0325
        Nominal wheel radius the encoder distances are computed with.
    track_width_m : float, metres, default 0.15
        Distance between the wheels' contact points.
    encoder_pulses_per_rev : int, default 1024
        Encoder pulses per wheel revolution (Study A's encoders).
    wheel_scale_error_std : float, relative, default 0.01
        Per-rover systematic scale between encoder and ground distance.
    distance_error_std : float, relative, default 0.02
        Per-hop random slip along the direction of travel.
    lateral_drift_std : float, metres per metre driven, default 0.032
        Per-hop random sideways drift.
    heading_drift_std_deg : float, degrees, default 1.5
        Per-hop random heading change while driving.
    turn_error_std : float, relative, default 0.03
        Random error of a turn on the spot.
    imu_noise_std_deg : float, degrees, default 0.05
        White noise of one IMU yaw reading.
    imu_bias_std_deg_per_s : float, degrees/second, default 0.002
        Standard deviation of the per-rover gyro bias (integrated into the IMU yaw).
    yaw_correction : bool, default True
        Run the proportional yaw correction after each motion.
    yaw_tolerance_deg : float, degrees, default 1.5
        Residual heading error the correction guarantees (Study A's 1.5 deg).
    yaw_margin_deg : float, degrees, default 0.3
        Safety margin for the IMU error: the controller stops below
        ``yaw_tolerance_deg - yaw_margin_deg`` of measured error.
    yaw_gain : float, default 0.8
        Proportional gain of the correction (fraction of the measured error turned per step).
    yaw_max_iterations : int, default 20
        Give up correcting after this many turns.
    odometry_heading : {"imu", "encoders"}, default "imu"
    speed_m_per_s : float, metres/second, default 0.15
        Driving speed (simulated time of a hop).
    turn_speed_deg_per_s : float, degrees/second, default 45.0
        Turning speed on the spot.
    settle_s : float, seconds, default 0.5
        Pause after each motion (and each correction turn), counted as simulated time.
    seed : int, Generator or None, default None (= 0)
    """

    def __init__(
        self,
        *,
        hop_m: float = 0.4,
        wheel_radius_m: float = 0.0325,
        track_width_m: float = 0.15,
        encoder_pulses_per_rev: int = 1024,
        wheel_scale_error_std: float = 0.01,
        distance_error_std: float = 0.02,
        lateral_drift_std: float = 0.032,
        heading_drift_std_deg: float = 1.5,
        turn_error_std: float = 0.03,
        imu_noise_std_deg: float = 0.05,
        imu_bias_std_deg_per_s: float = 0.002,
        yaw_correction: bool = True,
        yaw_tolerance_deg: float = 1.5,
        yaw_margin_deg: float = 0.3,
        yaw_gain: float = 0.8,
        yaw_max_iterations: int = 20,
        odometry_heading: Literal["imu", "encoders"] = "imu",
        speed_m_per_s: float = 0.15,
        turn_speed_deg_per_s: float = 45.0,
        settle_s: float = 0.5,
        seed: int | np.random.Generator | None = None,
    ) -> None:
        self.hop_m = _param("hop_m", hop_m, positive=True)
        self.wheel_radius_m = _param("wheel_radius_m", wheel_radius_m, positive=True)
        self.track_width_m = _param("track_width_m", track_width_m, positive=True)
        if int(encoder_pulses_per_rev) != encoder_pulses_per_rev or encoder_pulses_per_rev < 1:
            raise ConfigError(
                f"encoder_pulses_per_rev={encoder_pulses_per_rev!r}: must be a positive integer"
            )
        self.encoder_pulses_per_rev = int(encoder_pulses_per_rev)
        self.wheel_scale_error_std = _param("wheel_scale_error_std", wheel_scale_error_std)
        self.distance_error_std = _param("distance_error_std", distance_error_std)
        self.lateral_drift_std = _param("lateral_drift_std", lateral_drift_std)
        self.heading_drift_std_deg = _param("heading_drift_std_deg", heading_drift_std_deg)
        self.turn_error_std = _param("turn_error_std", turn_error_std)
        self.imu_noise_std_deg = _param("imu_noise_std_deg", imu_noise_std_deg)
        self.imu_bias_std_deg_per_s = _param("imu_bias_std_deg_per_s", imu_bias_std_deg_per_s)
        self.yaw_correction = bool(yaw_correction)
        self.yaw_tolerance_deg = _param("yaw_tolerance_deg", yaw_tolerance_deg, positive=True)
        self.yaw_margin_deg = _param("yaw_margin_deg", yaw_margin_deg)
        if self.yaw_margin_deg >= self.yaw_tolerance_deg:
            raise ConfigError(
                f"yaw_margin_deg={yaw_margin_deg} must be below yaw_tolerance_deg="
                f"{yaw_tolerance_deg}: the controller stops at tolerance - margin"
            )
        self.yaw_gain = _param("yaw_gain", yaw_gain, positive=True)
        if self.yaw_gain > 1.5:
            raise ConfigError(f"yaw_gain={yaw_gain}: above 1.5 the correction oscillates; use <= 1")
        if int(yaw_max_iterations) != yaw_max_iterations or yaw_max_iterations < 1:
            raise ConfigError(f"yaw_max_iterations={yaw_max_iterations!r}: positive integer")
        self.yaw_max_iterations = int(yaw_max_iterations)
        if odometry_heading not in ("imu", "encoders"):
            raise ConfigError(
                f"odometry_heading={odometry_heading!r}: choose 'imu' or 'encoders'"
            )
        self.odometry_heading = odometry_heading
        self.speed_m_per_s = _param("speed_m_per_s", speed_m_per_s, positive=True)
        self.turn_speed_deg_per_s = _param(
            "turn_speed_deg_per_s", turn_speed_deg_per_s, positive=True
        )
        self.settle_s = _param("settle_s", settle_s)
        self.reset(seed)

    # ---- state -----------------------------------------------------------------------------

    def reset(
        self,
        seed: int | np.random.Generator | None = None,
        *,
        x_m: float = 0.0,
        y_m: float = 0.0,
        yaw_deg: float = 0.0,
    ) -> None:
        """Place the rover at ``(x, y, yaw)`` (true = believed), time 0, and redraw its errors."""
        self.rng = make_rng(seed, default=0)
        #: ground distance / encoder distance - 1, drawn once per rover
        self.wheel_scale = self.wheel_scale_error_std * float(self.rng.standard_normal())
        #: gyro bias, radians per second, drawn once per rover
        self.imu_bias_rad_per_s = math.radians(
            self.imu_bias_std_deg_per_s * float(self.rng.standard_normal())
        )
        self._true = np.array([x_m, y_m, math.radians(yaw_deg)], dtype=np.float64)
        self._odom = self._true.copy()
        self.target_yaw_rad = float(self._true[2])
        self.encoder_counts = np.zeros(2, dtype=np.int64)  # left, right
        self.time_s = 0.0
        self.distance_m = 0.0  # commanded path length driven
        #: true heading minus target heading after the last motion (and correction), degrees
        self.last_residual_yaw_deg = 0.0

    @property
    def m_per_pulse(self) -> float:
        """Ground distance of one encoder pulse at the nominal wheel radius, metres."""
        return 2.0 * math.pi * self.wheel_radius_m / self.encoder_pulses_per_rev

    @staticmethod
    def _pose(state: np.ndarray) -> np.ndarray:
        return make_pose(rot_z(float(state[2])), (float(state[0]), float(state[1]), 0.0))

    @property
    def T_world_base_true(self) -> np.ndarray:
        """(4, 4) true rover pose."""
        return self._pose(self._true)

    @property
    def T_world_base_odom(self) -> np.ndarray:
        """(4, 4) pose the odometry believes."""
        return self._pose(self._odom)

    @property
    def true_state(self) -> tuple[float, float, float]:
        """True ``(x_m, y_m, yaw_rad)``."""
        return tuple(float(v) for v in self._true)  # type: ignore[return-value]

    @property
    def odom_state(self) -> tuple[float, float, float]:
        """Odometry ``(x_m, y_m, yaw_rad)``."""
        return tuple(float(v) for v in self._odom)  # type: ignore[return-value]

    @property
    def position_error_m(self) -> float:
        """Distance between the odometry and the true position, metres."""
        return float(math.hypot(*(self._odom[:2] - self._true[:2])))

    @property
    def heading_error_deg(self) -> float:
        """True heading minus target heading (wrapped), degrees."""
        return math.degrees(_wrap_rad(float(self._true[2]) - self.target_yaw_rad))

    def imu_yaw_rad(self) -> float:
        """One IMU yaw reading, radians (same zero as the odometry's start heading)."""
        noise = math.radians(self.imu_noise_std_deg) * float(self.rng.standard_normal())
        drift = self.imu_bias_rad_per_s * self.time_s
        return float(self._true[2]) + drift + noise

    # ---- motions ---------------------------------------------------------------------------

    def _counts(self, distance_m: float) -> int:
        return int(round(distance_m / self.m_per_pulse))

    def drive(self, distance_m: float) -> None:
        """Drive straight ``distance_m`` metres (negative: backwards), then correct the yaw.

        Parameters
        ----------
        distance_m : float, metres
        """
        d_cmd = float(distance_m)
        if not math.isfinite(d_cmd):
            raise ConfigError(f"drive distance_m={distance_m!r}: must be finite")
        n = self._counts(d_cmd)
        self.encoder_counts += n
        d_enc = n * self.m_per_pulse
        self.distance_m += abs(d_enc)
        rng = self.rng
        # truth: arc with heading change dpsi, plus slip along and drift across
        d_true = d_enc * (1.0 + self.wheel_scale + self.distance_error_std * rng.standard_normal())
        lateral = abs(d_enc) * self.lateral_drift_std * rng.standard_normal()
        dpsi = math.radians(self.heading_drift_std_deg) * rng.standard_normal()
        yaw0 = float(self._true[2])
        mid = yaw0 + 0.5 * dpsi
        self._true[0] += d_true * math.cos(mid) - lateral * math.sin(mid)
        self._true[1] += d_true * math.sin(mid) + lateral * math.cos(mid)
        self._true[2] = yaw0 + dpsi
        imu_before = self._odom[2]
        self.time_s += abs(d_enc) / self.speed_m_per_s + self.settle_s
        if self.odometry_heading == "imu":
            imu_after = self.imu_yaw_rad()
            mid_odom = imu_before + 0.5 * _wrap_rad(imu_after - imu_before)
            self._odom[0] += d_enc * math.cos(mid_odom)
            self._odom[1] += d_enc * math.sin(mid_odom)
            self._odom[2] = imu_before + _wrap_rad(imu_after - imu_before)
        else:  # equal counts on both wheels: the encoders see no heading change
            self._odom[0] += d_enc * math.cos(imu_before)
            self._odom[1] += d_enc * math.sin(imu_before)
        if self.yaw_correction:
            self._correct_yaw()
        self.last_residual_yaw_deg = self.heading_error_deg

    def hop(self) -> None:
        """Drive one stride of ``hop_m`` metres (Study A's 0.4 m hop)."""
        self.drive(self.hop_m)

    def _turn_open_loop(self, angle_rad: float) -> None:
        arc = 0.5 * self.track_width_m * angle_rad
        n = self._counts(arc)
        self.encoder_counts += np.array([-n, n])
        enc_angle = 2.0 * n * self.m_per_pulse / self.track_width_m
        true_angle = enc_angle * (1.0 + self.turn_error_std * self.rng.standard_normal())
        self._true[2] += true_angle
        self.time_s += abs(math.degrees(enc_angle)) / self.turn_speed_deg_per_s + self.settle_s
        if self.odometry_heading == "imu":
            self._odom[2] = self._odom[2] + _wrap_rad(self.imu_yaw_rad() - self._odom[2])
        else:
            self._odom[2] += enc_angle

    def turn(self, angle_deg: float) -> None:
        """Turn on the spot by ``angle_deg`` (positive counter-clockwise), then correct the yaw.

        Parameters
        ----------
        angle_deg : float, degrees
        """
        a = float(angle_deg)
        if not math.isfinite(a):
            raise ConfigError(f"turn angle_deg={angle_deg!r}: must be finite")
        self.target_yaw_rad += math.radians(a)
        self._turn_open_loop(math.radians(a))
        if self.yaw_correction:
            self._correct_yaw()
        self.last_residual_yaw_deg = self.heading_error_deg

    def _correct_yaw(self) -> None:
        """IMU-assisted proportional yaw correction towards ``target_yaw_rad``."""
        stop = math.radians(self.yaw_tolerance_deg - self.yaw_margin_deg)
        for _ in range(self.yaw_max_iterations):
            err = _wrap_rad(self.target_yaw_rad - self.imu_yaw_rad())
            if abs(err) < stop:
                break
            step = self.yaw_gain * err
            if abs(0.5 * self.track_width_m * step) < self.m_per_pulse:  # below one pulse
                step = math.copysign(2.0 * self.m_per_pulse / self.track_width_m, err)
            self._turn_open_loop(step)

    def __repr__(self) -> str:
        x, y, yaw = self._true
        return (
            f"SimRoverModel(true=({x:.3f} m, {y:.3f} m, {math.degrees(yaw):.2f} deg), "
            f"odometry error={self.position_error_m * 100:.1f} cm, time_s={self.time_s:.1f})"
        )
