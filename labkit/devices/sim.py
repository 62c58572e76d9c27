"""Simulated device backends: the digital twin behind the device protocols.

- :class:`SimPanServo` (:class:`~labkit.devices.base.PanServo`) wraps a
  :class:`~labkit.sim.actuators.SimServoModel`: ``angle_deg`` is the commanded angle the rig
  believes, ``true_angle_deg`` where the head truly points.
- :class:`SimRover` (:class:`~labkit.devices.base.Rover`) wraps a
  :class:`~labkit.sim.actuators.SimRoverModel`: ``odometry()`` is the believed
  ``T_world_base``, ``true_pose()`` the true one.
- :class:`SimCamera` (:class:`~labkit.devices.base.Camera`) renders a scene from the *true*
  camera pose (true servo angle, true rover pose, through the true rig geometry) and stamps
  the returned :class:`~labkit.camera.Frame` with the pose the rig *believes* (commanded
  servo angle, rover odometry, through the assumed rig geometry). :meth:`SimCamera.ground_truth`
  gives the true pose and the exact depth, normals and ids of the last frame.
- :class:`SimRig` bundles scene, camera, servo, rover and rig geometry for the three scans.

Simulated time: every device counts the time its motions take (``sim_time_s``); frames are
stamped with the sum of the servo's and the rover's time plus ``1 / fps`` per frame, as the
scan runs them one after another.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Callable
from typing import Any

import numpy as np

from labkit.camera import Frame, Intrinsics, realsense_preset
from labkit.errors import ConfigError, DeviceError
from labkit.rig import PanRig, RoverPanRig, TurntableRig
from labkit.sim.actuators import SeedLike, SimRoverModel, SimServoModel, make_rng
from labkit.sim.sensor import render_frame

__all__ = [
    "SimPanServo",
    "SimRover",
    "SimCamera",
    "GroundTruth",
    "SimRig",
    "default_renderer",
    "RENDER_CACHE_OFF",
]

RigGeometry = TurntableRig | PanRig | RoverPanRig  # the labkit.devices.Rig the sim accepts
Renderer = Callable[..., Any]


def _child_seeds(seed: SeedLike, n: int) -> list[np.random.Generator]:
    """``n`` independent generators derived from one seed (or spawned from a generator)."""
    if isinstance(seed, np.random.Generator):
        return list(seed.spawn(n))
    if isinstance(seed, np.random.SeedSequence):
        return [np.random.default_rng(s) for s in seed.spawn(n)]
    make_rng(seed, default=0)  # validates (None: seed 0)
    ss = np.random.SeedSequence(0 if seed is None else int(seed))
    return [np.random.default_rng(s) for s in ss.spawn(n)]


class _Closable:
    _closed: bool = False
    _kind = "device"

    @property
    def closed(self) -> bool:
        return self._closed

    def _check_open(self) -> None:
        if self._closed:
            raise DeviceError(f"{type(self).__name__} is closed: open a new {self._kind}")

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --------------------------------------------------------------------------------------------
# Servo
# --------------------------------------------------------------------------------------------


class SimPanServo(_Closable):
    """Simulated pan servo (:class:`labkit.devices.PanServo`).

    Parameters
    ----------
    model : SimServoModel, optional
        The error model (default: ``SimServoModel()``, the timed continuous-rotation servo
        with its default errors).
    seed : int or Generator, optional
        Reseeds ``model`` (resetting its state). Without it a given model keeps its own
        generator; a default model uses seed 0.
    """

    _kind = "servo"

    def __init__(self, model: SimServoModel | None = None, seed: SeedLike = None) -> None:
        if model is not None and not isinstance(model, SimServoModel):
            raise ConfigError(f"SimPanServo model={model!r}: expected a SimServoModel")
        self.model = model if model is not None else SimServoModel(seed=seed)
        if model is not None and seed is not None:
            self.model.reseed(seed)
        self.state = "neutral"

    @property
    def angle_deg(self) -> float:
        """Commanded (believed) accumulated angle, degrees."""
        return self.model.commanded_deg

    @property
    def true_angle_deg(self) -> float:
        """True accumulated angle, degrees."""
        return self.model.true_deg

    @property
    def error_deg(self) -> float:
        """True minus commanded angle, degrees."""
        return self.model.error_deg

    @property
    def sim_time_s(self) -> float:
        """Simulated time of all moves so far (pulses and settling), seconds."""
        return self.model.time_s

    def rotate(self, angle_deg: float) -> None:
        """Turn by ``angle_deg`` (relative, positive counter-clockwise), then settle."""
        self._check_open()
        self.state = "moving"
        try:
            self.model.move(angle_deg)
        finally:
            self.state = "neutral"

    def close(self) -> None:
        """Stop (neutral pulse) and release; idempotent. Later commands raise DeviceError."""
        self.state = "neutral"
        self._closed = True

    def __repr__(self) -> str:
        return (
            f"SimPanServo(angle_deg={self.angle_deg:.3f}, true_angle_deg="
            f"{self.true_angle_deg:.3f}, closed={self._closed})"
        )


# --------------------------------------------------------------------------------------------
# Rover
# --------------------------------------------------------------------------------------------


class SimRover(_Closable):
    """Simulated rover (:class:`labkit.devices.Rover`).

    Parameters
    ----------
    model : SimRoverModel, optional
        The error model (default: ``SimRoverModel()``, calibrated to 3-4 cm odometry error per
        2 m).
    seed : int or Generator, optional
        Resets ``model`` with this seed; a default model uses seed 0.
    start : (x_m, y_m, yaw_deg), optional
        Start pose (true = believed), metres and degrees; default the origin facing +x.
    """

    _kind = "rover"

    def __init__(
        self,
        model: SimRoverModel | None = None,
        seed: SeedLike = None,
        start: tuple[float, float, float] | None = None,
    ) -> None:
        if model is not None and not isinstance(model, SimRoverModel):
            raise ConfigError(f"SimRover model={model!r}: expected a SimRoverModel")
        self.model = model if model is not None else SimRoverModel(seed=seed)
        if start is not None:
            if len(start) != 3:
                raise ConfigError(f"SimRover start={start!r}: expected (x_m, y_m, yaw_deg)")
            x, y, yaw = (float(v) for v in start)
            self.model.reset(self.model.rng if seed is None else seed, x_m=x, y_m=y, yaw_deg=yaw)
        elif model is not None and seed is not None:
            self.model.reset(seed)
        self.state = "stopped"

    def forward(self, distance_m: float) -> None:
        """Drive ``distance_m`` metres forward (encoder-timed), then hold the heading."""
        self._check_open()
        self.model.drive(distance_m)

    def backward(self, distance_m: float) -> None:
        """Drive ``distance_m`` metres backward."""
        self._check_open()
        self.model.drive(-float(distance_m))

    def turn(self, angle_deg: float) -> None:
        """Turn on the spot; positive is counter-clockwise seen from above (left)."""
        self._check_open()
        self.model.turn(angle_deg)

    def odometry(self) -> np.ndarray:
        """(4, 4) ``T_world_base`` the rover believes (encoders + IMU)."""
        return self.model.T_world_base_odom

    def true_pose(self) -> np.ndarray:
        """(4, 4) true ``T_world_base`` (simulator only)."""
        return self.model.T_world_base_true

    def imu_yaw_deg(self) -> float:
        """One IMU yaw reading, degrees."""
        return math.degrees(self.model.imu_yaw_rad())

    @property
    def sim_time_s(self) -> float:
        """Simulated time of all motions so far, seconds."""
        return self.model.time_s

    def close(self) -> None:
        """Stop the motors and release; idempotent. Later commands raise DeviceError."""
        self.state = "stopped"
        self._closed = True

    def __repr__(self) -> str:
        return f"SimRover({self.model!r}, closed={self._closed})"


# --------------------------------------------------------------------------------------------
# Camera
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass
class GroundTruth:
    """Exact ground truth of one simulated frame.

    Attributes
    ----------
    T_world_cam : (4, 4) float64
        True camera pose.
    T_world_cam_believed : (4, 4) float64
        The pose the frame was stamped with.
    depth : (H, W) float32, metres, 0 = no surface
        Exact z-depth (no sensor noise, no dropouts).
    normals : (H, W, 3) float32 or None
        World-frame surface normals.
    object_id, material_id : (H, W) int or None
        Per-pixel ids (-1 = nothing hit).
    servo_angle_deg, true_servo_angle_deg : float or None, degrees
    T_world_base_true, T_world_base_odom : (4, 4) float64 or None
        Rover poses when a rover is attached.
    render : object
        The renderer's full result.
    """

    T_world_cam: np.ndarray
    T_world_cam_believed: np.ndarray
    depth: np.ndarray | None = None
    normals: np.ndarray | None = None
    object_id: np.ndarray | None = None
    material_id: np.ndarray | None = None
    servo_angle_deg: float | None = None
    true_servo_angle_deg: float | None = None
    T_world_base_true: np.ndarray | None = None
    T_world_base_odom: np.ndarray | None = None
    render: Any = None

    @property
    def pose_error(self) -> tuple[float, float]:
        """``(translation m, rotation rad)`` between believed and true camera pose."""
        dT = np.linalg.inv(self.T_world_cam) @ self.T_world_cam_believed
        dt = float(np.linalg.norm(dT[:3, 3]))
        c = (np.trace(dT[:3, :3]) - 1.0) / 2.0
        return dt, float(math.acos(min(1.0, max(-1.0, c))))


RENDER_CACHE_OFF = ("", "0", "off", "false", "no")
"""Values of ``LABKIT_RENDER_CACHE`` (any case) that leave the render cache off."""


def default_renderer() -> Renderer:
    """``labkit.sim.sensor.render_frame`` (the D4xx sensor model), cached on disk when the
    environment variable ``LABKIT_RENDER_CACHE`` names a folder.

    With ``LABKIT_RENDER_CACHE=/path/to/folder`` every :class:`SimCamera` without its own
    ``renderer=`` renders through :func:`labkit.sim.render_cache.shared_cache` of that folder
    (one :class:`~labkit.sim.render_cache.RenderCache` per folder in a process): a frame
    rendered before with the same scene, pose, generator state and configuration is read
    back (bit-identical, and the camera's generator moves on exactly as after a render).
    ``LABKIT_RENDER_CACHE_MAX_GB`` bounds the folder (default 4 GB, least recently used
    entries go first). Unset, empty, ``0`` or ``off`` (``false``, ``no``): no cache, the
    default everywhere except ``labkit reproduce``, which turns it on (see
    :mod:`labkit.runner.reproduce`).
    """
    folder = os.environ.get("LABKIT_RENDER_CACHE", "").strip()
    if folder.lower() in RENDER_CACHE_OFF:
        return render_frame
    from labkit.sim.render_cache import shared_cache

    return shared_cache(folder)


class SimCamera(_Closable):
    """Simulated RGB-D camera on a rig (:class:`labkit.devices.Camera`).

    ``capture()`` renders ``scene`` from the true camera pose and returns a
    :class:`~labkit.camera.Frame` stamped with the believed pose:

    - believed ``T_world_cam = rig.camera_pose(servo.angle_deg, rover.odometry())``;
    - true ``T_world_cam = true_rig.camera_pose(servo.true_angle_deg, rover.true_pose())``;

    without a rig the camera sits at the fixed pose ``T_world_cam`` (believed = true).

    Parameters
    ----------
    scene : object
        What the renderer renders (a :class:`labkit.sim.scene.Scene` for the default one).
    rig : TurntableRig, PanRig or RoverPanRig, optional
        The geometry the scan assumes.
    servo : SimPanServo, optional
        Pan/turntable servo; without one the pan angle is 0.
    rover : SimRover, optional
        Rover carrying the rig; without one the base is the identity.
    true_rig : rig, optional
        The true geometry when it differs from the assumed one (e.g. a radius that is a few
        millimetres off, Study A's "inaccurate distance compensation"); default ``rig``.
    T_world_cam : (4, 4) float, optional
        Fixed pose when ``rig`` is None (default identity).
    T_world_base : (4, 4) float, optional
        Fixed pose of the rig's base when there is no rover (e.g. a pan head on a tripod
        away from the origin); default identity.
    depth_config, color_config : optional
        Sensor configurations passed to the renderer (``DepthSensorConfig``,
        ``ColorCameraConfig`` of :mod:`labkit.sim.sensor`); None: the renderer's defaults.
    aligned : bool, default True
        Colour aligned onto the depth pixel grid (as ``rs.align`` gives); with False the
        colour image has its own grid and is left out of the frame (``rgb=None``).
    renderer : callable, optional
        ``renderer(scene, T_world_cam, rng, depth_config=..., color_config=..., aligned=...)``
        returning an object with ``rgb``, ``depth``, ``gt_depth``, ``normals``, ``object_id``,
        ``material_id``, ``intrinsics``; default :func:`default_renderer` (``render_frame``,
        cached on disk when ``LABKIT_RENDER_CACHE`` is set).
    intrinsics : Intrinsics, optional
        Intrinsics advertised before the first frame (default: ``depth_config.intrinsics``
        when it has any, else the D435i 640x480 depth preset, the renderer's default grid);
        the renderer's intrinsics replace them after each capture.
    fps : float, frames/second, default 30.0
        Frame period counted into the simulated time stamp.
    seed : int or Generator, default 0
        Sensor-noise randomness.
    """

    _kind = "camera"

    def __init__(
        self,
        scene: Any,
        rig: RigGeometry | None = None,
        servo: SimPanServo | None = None,
        rover: SimRover | None = None,
        *,
        true_rig: RigGeometry | None = None,
        T_world_cam: np.ndarray | None = None,
        T_world_base: np.ndarray | None = None,
        depth_config: Any = None,
        color_config: Any = None,
        aligned: bool = True,
        renderer: Renderer | None = None,
        intrinsics: Intrinsics | None = None,
        fps: float = 30.0,
        seed: SeedLike = 0,
    ) -> None:
        if scene is None:
            raise ConfigError("SimCamera scene=None: pass a labkit.sim.scene.Scene to render")
        for name, value in (("rig", rig), ("true_rig", true_rig)):
            if value is not None and not isinstance(value, (TurntableRig, PanRig, RoverPanRig)):
                raise ConfigError(
                    f"SimCamera {name}={value!r}: expected a TurntableRig, PanRig or RoverPanRig"
                )
        if isinstance(rig, RoverPanRig) and rover is None:
            raise ConfigError("SimCamera rig=RoverPanRig needs rover=SimRover(...)")
        if isinstance(rig, TurntableRig) and rover is not None:
            raise ConfigError("SimCamera: a TurntableRig does not ride on a rover; drop rover=")
        if servo is not None and not isinstance(servo, SimPanServo):
            raise ConfigError(f"SimCamera servo={servo!r}: expected a SimPanServo")
        if rover is not None and not isinstance(rover, SimRover):
            raise ConfigError(f"SimCamera rover={rover!r}: expected a SimRover")
        if rig is None and (servo is not None or rover is not None):
            raise ConfigError("SimCamera: servo/rover given without rig=; pass the rig geometry")
        if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
            raise ConfigError(f"SimCamera fps={fps!r}: must be a positive number")
        self.scene = scene
        self.rig = rig
        self.true_rig = true_rig if true_rig is not None else rig
        self.servo = servo
        self.rover = rover
        self.fixed_T_world_cam = np.eye(4) if T_world_cam is None else np.array(T_world_cam, float)
        if self.fixed_T_world_cam.shape != (4, 4):
            raise ConfigError(f"SimCamera T_world_cam has shape {self.fixed_T_world_cam.shape}")
        self.fixed_T_world_base = None if T_world_base is None else np.array(T_world_base, float)
        if self.fixed_T_world_base is not None:
            if self.fixed_T_world_base.shape != (4, 4):
                raise ConfigError(
                    f"SimCamera T_world_base has shape {self.fixed_T_world_base.shape}"
                )
            if rover is not None or isinstance(rig, TurntableRig):
                raise ConfigError(
                    "SimCamera T_world_base= is for a fixed pan base; a rover sets its own pose "
                    "and a turntable's object sits at the origin"
                )
        self.depth_config = depth_config
        self.color_config = color_config
        self.aligned = bool(aligned)
        self._renderer = renderer
        self.fps = float(fps)
        self.rng = make_rng(seed, default=0)
        self.n_frames = 0
        self.last_ground_truth: GroundTruth | None = None
        self._intrinsics = intrinsics if intrinsics is not None else self._config_intrinsics()

    # ---- protocol ------------------------------------------------------------------------

    @property
    def intrinsics(self) -> Intrinsics:
        """Intrinsics of the frames' pixel grid."""
        return self._intrinsics

    def _config_intrinsics(self) -> Intrinsics:
        # the renderer's frames live on the depth pixel grid (colour is aligned onto it)
        intr = getattr(self.depth_config, "intrinsics", None)
        if isinstance(intr, Intrinsics):
            return intr
        return realsense_preset("D435i", "depth", 640, 480)

    @property
    def renderer(self) -> Renderer:
        if self._renderer is None:
            self._renderer = default_renderer()
        return self._renderer

    # ---- poses ---------------------------------------------------------------------------

    def _pan(self, true: bool) -> float:
        if self.servo is None:
            return 0.0
        return self.servo.true_angle_deg if true else self.servo.angle_deg

    def _base(self, true: bool) -> np.ndarray | None:
        if self.rover is None:
            return self.fixed_T_world_base
        return self.rover.true_pose() if true else self.rover.odometry()

    def believed_T_world_cam(self) -> np.ndarray:
        """(4, 4) pose the rig believes now (commanded angle, odometry, assumed geometry)."""
        if self.rig is None:
            return self.fixed_T_world_cam.copy()
        return self.rig.camera_pose(self._pan(False), self._base(False))

    def true_T_world_cam(self) -> np.ndarray:
        """(4, 4) true pose now (true angle, true rover pose, true geometry)."""
        if self.true_rig is None:
            return self.fixed_T_world_cam.copy()
        return self.true_rig.camera_pose(self._pan(True), self._base(True))

    @property
    def sim_time_s(self) -> float:
        """Simulated time: servo + rover motion time plus one frame period per frame."""
        t = self.n_frames / self.fps
        if self.servo is not None:
            t += self.servo.sim_time_s
        if self.rover is not None:
            t += self.rover.sim_time_s
        return t

    # ---- capture -------------------------------------------------------------------------

    def capture(self) -> Frame:
        """Render one frame from the true pose; stamp it with the believed pose."""
        self._check_open()
        T_true = self.true_T_world_cam()
        T_bel = self.believed_T_world_cam()
        kwargs: dict[str, Any] = {"color_config": self.color_config, "aligned": self.aligned}
        if self.depth_config is not None:
            kwargs["depth_config"] = self.depth_config
        out = self.renderer(self.scene, T_true, self.rng, **kwargs)
        intr = getattr(out, "intrinsics", None) or self._intrinsics
        self._intrinsics = intr
        self.n_frames += 1
        meta: dict[str, Any] = {"source": "sim", "frame_index": self.n_frames - 1}
        # what a resumed scan needs to continue exactly from here (:meth:`replay_capture`)
        meta["sim_state"] = {"rng": self.rng.bit_generator.state, "n_frames": self.n_frames}
        if self.servo is not None:
            meta["servo_angle_deg"] = float(self.servo.angle_deg)
        if self.rover is not None:
            odo = self.rover.odometry()
            meta["odometry_xy_yaw"] = [
                float(odo[0, 3]),
                float(odo[1, 3]),
                math.degrees(math.atan2(odo[1, 0], odo[0, 0])),
            ]
        depth = np.asarray(out.depth, dtype=np.float32)
        rgb = getattr(out, "rgb", None)
        if rgb is not None and np.shape(rgb)[:2] != depth.shape:
            rgb = None  # unaligned colour has its own grid: it stays in ground_truth().render
        frame = Frame(
            rgb=rgb,
            depth=depth,
            intrinsics=intr,
            T_world_cam=T_bel,
            timestamp=self.sim_time_s,
            meta=meta,
        )
        self.last_ground_truth = GroundTruth(
            T_world_cam=T_true,
            T_world_cam_believed=T_bel,
            depth=getattr(out, "gt_depth", None),
            normals=getattr(out, "normals", None),
            object_id=getattr(out, "object_id", None),
            material_id=getattr(out, "material_id", None),
            servo_angle_deg=None if self.servo is None else self.servo.angle_deg,
            true_servo_angle_deg=None if self.servo is None else self.servo.true_angle_deg,
            T_world_base_true=None if self.rover is None else self.rover.true_pose(),
            T_world_base_odom=None if self.rover is None else self.rover.odometry(),
            render=out,
        )
        return frame

    def replay_capture(self, frame: Frame) -> Frame:
        """Take ``frame``, captured earlier by a camera like this one and read back from a
        capture session, instead of rendering it again (a resumed scan).

        The camera's state moves on as if it had just captured ``frame``: the noise
        generator and the frame count are restored from ``frame.meta["sim_state"]`` (which
        :meth:`capture` records), so the captures after it are identical to those of an
        uninterrupted run. The depth is re-quantised to the sensor's own ``depth_units_m``
        representation (a 16-bit PNG read back differs from it by up to one float32 ulp).
        :meth:`ground_truth` then gives the true pose of the current rig state (no rendered
        ground-truth images).

        Parameters
        ----------
        frame : Frame
            A frame of a capture session this camera's :meth:`capture` wrote.

        Returns
        -------
        Frame
            ``frame`` with its depth in the sensor's representation.

        Raises
        ------
        ConfigError
            The frame holds no ``sim_state`` (it was not captured by a SimCamera), or the
            sensor does not quantise depth (the saved PNG cannot reproduce it).
        """
        self._check_open()
        state = frame.meta.get("sim_state") if isinstance(frame.meta, dict) else None
        if not isinstance(state, dict) or "rng" not in state or "n_frames" not in state:
            raise ConfigError(
                f"frame {frame.meta.get('view', '?')}: its meta has no sim_state, so it was "
                "not captured by a SimCamera; resume a simulated scan only from frames the "
                "simulated camera took (or capture the scan again without --resume)"
            )
        units = float(getattr(self.depth_config, "depth_units_m", 0.001))
        if not units > 0:
            raise ConfigError(
                "SimCamera depth_config.depth_units_m=0: unquantised depth cannot be read "
                "back exactly from a capture session; resume needs depth_units_m > 0"
            )
        self.rng.bit_generator.state = state["rng"]
        self.n_frames = int(state["n_frames"])
        u = np.float32(units)
        depth = np.asarray(frame.depth, dtype=np.float32)
        depth = (np.rint(depth / u) * u).astype(np.float32)
        T_true, T_bel = self.true_T_world_cam(), self.believed_T_world_cam()
        self.last_ground_truth = GroundTruth(
            T_world_cam=T_true,
            T_world_cam_believed=T_bel,
            servo_angle_deg=None if self.servo is None else self.servo.angle_deg,
            true_servo_angle_deg=None if self.servo is None else self.servo.true_angle_deg,
            T_world_base_true=None if self.rover is None else self.rover.true_pose(),
            T_world_base_odom=None if self.rover is None else self.rover.odometry(),
        )
        return dataclasses.replace(frame, depth=depth)

    def ground_truth(self) -> GroundTruth:
        """Ground truth of the last captured frame."""
        if self.last_ground_truth is None:
            raise DeviceError("SimCamera.ground_truth(): capture() a frame first")
        return self.last_ground_truth

    def close(self) -> None:
        """Release the camera; idempotent. Later captures raise DeviceError."""
        self._closed = True

    def __repr__(self) -> str:
        rig = type(self.rig).__name__ if self.rig is not None else "fixed"
        return f"SimCamera(rig={rig}, frames={self.n_frames}, closed={self._closed})"


# --------------------------------------------------------------------------------------------
# Bundles
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass
class SimRig:
    """A simulated rig: scene, camera, servo, optional rover and the rig geometry.

    Build one with :meth:`turntable`, :meth:`pan` or :meth:`mobile`. Seeds: one ``seed``
    spawns independent streams for the servo, the rover and the camera's sensor noise.
    """

    scene: Any
    rig: RigGeometry
    camera: SimCamera
    servo: SimPanServo
    rover: SimRover | None = None
    #: the experiment set-up it was built from (:func:`labkit.scans.experiments.scan_setup`),
    #: stamped on its scans so that a study can tell a scan of the same set-up; None if unknown
    setup: dict[str, Any] | None = None

    @classmethod
    def _build(
        cls,
        scene: Any,
        rig: RigGeometry,
        seed: SeedLike,
        servo_model: SimServoModel | None,
        rover_model: SimRoverModel | None,
        with_rover: bool,
        camera_kwargs: dict[str, Any],
        start: tuple[float, float, float] | None = None,
    ) -> SimRig:
        s_servo, s_rover, s_cam = _child_seeds(seed, 3)
        servo = SimPanServo(servo_model, seed=s_servo)
        rover = None
        if with_rover:
            rover = SimRover(rover_model, seed=s_rover, start=start)
        camera = SimCamera(scene, rig, servo, rover, seed=s_cam, **camera_kwargs)
        return cls(scene=scene, rig=rig, camera=camera, servo=servo, rover=rover)

    @classmethod
    def turntable(
        cls,
        scene: Any,
        seed: SeedLike = 0,
        *,
        rig: TurntableRig | None = None,
        servo_model: SimServoModel | None = None,
        **camera_kwargs: Any,
    ) -> SimRig:
        """Figure scan: :class:`TurntableRig` (defaults of Study A) + timed servo."""
        return cls._build(
            scene, rig or TurntableRig(), seed, servo_model, None, False, camera_kwargs
        )

    @classmethod
    def pan(
        cls,
        scene: Any,
        seed: SeedLike = 0,
        *,
        rig: PanRig | None = None,
        servo_model: SimServoModel | None = None,
        **camera_kwargs: Any,
    ) -> SimRig:
        """Room scan: :class:`PanRig` at eye level + timed servo, no rover.

        Pass ``T_world_base=`` (a camera keyword) to stand the pan head away from the origin.
        """
        return cls._build(scene, rig or PanRig(), seed, servo_model, None, False, camera_kwargs)

    @classmethod
    def mobile(
        cls,
        scene: Any,
        seed: SeedLike = 0,
        *,
        rig: RoverPanRig | None = None,
        servo_model: SimServoModel | None = None,
        rover_model: SimRoverModel | None = None,
        start: tuple[float, float, float] | None = None,
        **camera_kwargs: Any,
    ) -> SimRig:
        """Mobile scan: :class:`RoverPanRig` on a :class:`SimRover` + timed servo.

        ``start = (x_m, y_m, yaw_deg)`` places the rover (default: origin facing +x).
        """
        return cls._build(
            scene,
            rig or RoverPanRig(),
            seed,
            servo_model,
            rover_model,
            True,
            camera_kwargs,
            start,
        )

    def true_T_world_cam(self) -> np.ndarray:
        """(4, 4) true camera pose now."""
        return self.camera.true_T_world_cam()

    def believed_T_world_cam(self) -> np.ndarray:
        """(4, 4) camera pose the rig believes now."""
        return self.camera.believed_T_world_cam()

    @property
    def sim_time_s(self) -> float:
        return self.camera.sim_time_s

    def close(self) -> None:
        """Close camera, servo and rover (idempotent)."""
        self.camera.close()
        self.servo.close()
        if self.rover is not None:
            self.rover.close()

    def __enter__(self) -> SimRig:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
