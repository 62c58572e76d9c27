"""Intel RealSense cameras (D435i of the study): live, playback of recordings, recording.

One class, :class:`RealSenseCamera`, serves a live camera and a recording through the same
``rs.pipeline`` and the same alignment path, so a recording tests the real code path::

    with RealSenseCamera() as cam:                       # the only camera connected
        frame = cam.capture()                            # depth aligned to colour

    with RealSenseCamera.from_file("session.db3") as cam:
        for frame in cam.frames():                       # frame by frame, then StopIteration
            ...

    record_frames("synthetic.db3", frames, fps=30)       # any Frame sequence -> a recording

Depth comes out as ``float32`` metres (0 = invalid) on the colour pixel grid, with the
colour stream's intrinsics (or those of a ``calibration.npz``). Depth units are read from
every frame (``depth_frame.get_units()``), never assumed.

librealsense 2.59 quirks this module handles (see ``docs/hardware.md``):

- it *writes* recordings only as ROS2 ``.db3`` (``rs.recorder`` refuses a ``.bag`` path),
  but plays both ROS1 ``.bag`` and ``.db3``;
- ``rs.align`` is not the identity even when depth and colour share intrinsics and an
  identity extrinsic (it reprojects pixel footprints and shifts about 4 % of the pixels), so
  alignment is skipped when the depth stream is already on the colour grid;
- playback runs in real time unless ``playback.set_real_time(False)``; in non-real-time
  mode it waits for the consumer, so no frame is dropped, and the end of the file shows as
  ``playback_status.stopped`` after the last frameset has been taken.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from labkit.camera import Frame, Intrinsics
from labkit.errors import ConfigError, DataFormatError, DeviceError

__all__ = [
    "RealSenseCamera",
    "EndOfStream",
    "record_frames",
    "SUPPORTED_SIZES",
    "SUPPORTED_FPS",
    "RECORD_SUFFIX",
]

#: Colour/depth sizes labkit configures on a live D4xx (both streams the same size).
SUPPORTED_SIZES = ((640, 480), (848, 480))
#: Frame rates labkit configures on a live D4xx.
SUPPORTED_FPS = (6, 15, 30)
#: The only recording format librealsense 2.59 writes (rosbag2 / sqlite3).
RECORD_SUFFIX = ".db3"
#: Formats a recording may be played from.
PLAYBACK_SUFFIXES = (".bag", ".db3")


class EndOfStream(DeviceError, EOFError):
    """A recording has no more frames."""


def _rs():
    try:
        import pyrealsense2 as rs
    except ModuleNotFoundError as exc:
        raise ConfigError(
            "the RealSense backend needs pyrealsense2: pip install pyrealsense2"
        ) from exc
    return rs


# --------------------------------------------------------------------------------------------
# conversions between librealsense and labkit types
# --------------------------------------------------------------------------------------------


def intrinsics_from_rs(ri: Any) -> Intrinsics:
    """labkit :class:`Intrinsics` from ``rs.intrinsics`` (Brown-Conrady coefficients)."""
    coeffs = [float(c) for c in ri.coeffs][:5]
    coeffs += [0.0] * (5 - len(coeffs))
    return Intrinsics(ri.width, ri.height, ri.fx, ri.fy, ri.ppx, ri.ppy, tuple(coeffs))


def intrinsics_to_rs(intr: Intrinsics) -> Any:
    """``rs.intrinsics`` of a labkit :class:`Intrinsics` (model ``none`` when undistorted)."""
    rs = _rs()
    if len(intr.dist) > 5:
        raise ConfigError(
            f"intrinsics with {len(intr.dist)} distortion coefficients: a RealSense stream "
            "holds 5 (k1 k2 p1 p2 k3); undistort the frames first"
        )
    ri = rs.intrinsics()
    ri.width, ri.height = intr.width, intr.height
    ri.fx, ri.fy, ri.ppx, ri.ppy = intr.fx, intr.fy, intr.cx, intr.cy
    ri.model = rs.distortion.brown_conrady if intr.has_distortion else rs.distortion.none
    ri.coeffs = list(intr.dist) + [0.0] * (5 - len(intr.dist))
    return ri


def _same_grid(ra: Any, rb: Any, ext: Any | None) -> bool:
    """Whether two video streams share one pixel grid: equal intrinsics, identity extrinsic."""
    same = (
        ra.width == rb.width
        and ra.height == rb.height
        and all(
            math.isclose(getattr(ra, k), getattr(rb, k), rel_tol=0, abs_tol=1e-6)
            for k in ("fx", "fy", "ppx", "ppy")
        )
        and np.allclose(list(ra.coeffs), list(rb.coeffs), atol=1e-9)
    )
    if not same or ext is None:
        return False
    R = np.asarray(ext.rotation, dtype=float).reshape(3, 3)
    t = np.asarray(ext.translation, dtype=float)
    return bool(np.allclose(R, np.eye(3), atol=1e-9) and np.allclose(t, 0.0, atol=1e-9))


def _color_array(vf: Any, rs: Any, source: str) -> np.ndarray:
    fmt = vf.get_profile().format()
    data = np.asanyarray(vf.get_data())
    if fmt == rs.format.rgb8:
        return data.copy()
    if fmt == rs.format.bgr8:
        return np.ascontiguousarray(data[..., ::-1])
    if fmt == rs.format.rgba8:
        return np.ascontiguousarray(data[..., :3])
    if fmt == rs.format.bgra8:
        return np.ascontiguousarray(data[..., 2::-1])
    raise DataFormatError(
        f"{source}: colour stream in format {fmt}; labkit reads rgb8/bgr8/rgba8/bgra8. "
        "Fix: record the colour stream as rgb8"
    )


# --------------------------------------------------------------------------------------------
# the camera
# --------------------------------------------------------------------------------------------


class RealSenseCamera:
    """A RealSense D4xx, live or from a recording (implements :class:`labkit.devices.Camera`).

    Parameters
    ----------
    serial : str, optional
        Serial number of the camera; required when several are connected.
    width, height : int
        640x480 or 848x480 (both streams).
    fps : int
        6, 15 or 30.
    calibration : path, optional
        A ``calibration.npz`` (``mtx``, ``dist``) whose intrinsics replace the colour
        stream's (scaled to the stream size when calibrated at another size).
    warmup_frames : int
        Framesets dropped after start so that auto-exposure settles (live only).
    enable_imu : bool
        Also stream the D435i's accelerometer and gyro (a second pipeline); each frame's
        ``meta`` then holds the latest ``imu_accel_mps2`` and ``imu_gyro_radps``.
    record_to : path, optional
        Record the session (raw streams, unaligned) to this ``.db3`` file as it runs; play
        it back later with :meth:`from_file`.
    timeout_s : float, seconds
        Longest wait for one frameset.

    Attributes
    ----------
    intrinsics : Intrinsics
        Of the colour grid, which the aligned depth shares.
    depth_units : float, metres
        The depth sensor's unit (``get_depth_scale()``); each frame's own unit is applied.
    device_info : dict
        ``name``, ``serial``, ``firmware`` (or the file for a recording).
    """

    def __init__(
        self,
        serial: str | None = None,
        *,
        width: int = 640,
        height: int = 480,
        fps: int = 30,
        calibration: str | os.PathLike | None = None,
        warmup_frames: int = 5,
        enable_imu: bool = False,
        record_to: str | os.PathLike | None = None,
        timeout_s: float = 5.0,
    ):
        self._init_state(timeout_s)
        if (int(width), int(height)) not in SUPPORTED_SIZES:
            raise ConfigError(
                f"RealSenseCamera size {width}x{height}: choose one of "
                f"{', '.join(f'{w}x{h}' for w, h in SUPPORTED_SIZES)}"
            )
        if int(fps) not in SUPPORTED_FPS:
            raise ConfigError(f"RealSenseCamera fps={fps}: choose one of {SUPPORTED_FPS}")
        if warmup_frames < 0:
            raise ConfigError(f"warmup_frames={warmup_frames}: must be >= 0")
        rs = self._rs
        serial = self._choose_device(serial)
        self.source = f"RealSense {serial}"
        cfg = rs.config()
        cfg.enable_device(serial)
        cfg.enable_stream(rs.stream.depth, int(width), int(height), rs.format.z16, int(fps))
        cfg.enable_stream(rs.stream.color, int(width), int(height), rs.format.rgb8, int(fps))
        if record_to is not None:
            rec = Path(record_to)
            if rec.suffix != RECORD_SUFFIX:
                raise ConfigError(
                    f"record_to={str(rec)!r}: librealsense {rs.__version__} records only "
                    f"'{RECORD_SUFFIX}' (rosbag2) files; name it {rec.with_suffix('.db3').name}"
                )
            rec.parent.mkdir(parents=True, exist_ok=True)
            cfg.enable_record_to_file(str(rec))
            self.recording_path = rec
        self._start(cfg, calibration)
        try:
            if enable_imu:
                self._start_imu(serial)
            for _ in range(int(warmup_frames)):
                self._wait_frameset()
        except BaseException:
            self.close()
            raise

    @classmethod
    def from_file(
        cls,
        path: str | os.PathLike,
        *,
        calibration: str | os.PathLike | None = None,
        timeout_s: float = 2.0,
    ) -> RealSenseCamera:
        """Play a recording (``.bag`` ROS1 or ``.db3`` ROS2) frame by frame, not in real time.

        :meth:`capture` raises :class:`EndOfStream` after the last frame; :meth:`frames`
        stops there.
        """
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"{p}: no such recording")
        if p.suffix.lower() not in PLAYBACK_SUFFIXES:
            raise ConfigError(
                f"{p}: a RealSense recording is a .bag (ROS1) or .db3 (ROS2) file"
            )
        self = cls.__new__(cls)
        self._init_state(timeout_s)
        rs = self._rs
        self.source = str(p)
        cfg = rs.config()
        try:
            cfg.enable_device_from_file(str(p), repeat_playback=False)
        except RuntimeError as exc:
            raise DataFormatError(f"{p}: librealsense cannot open it ({exc})") from exc
        self._start(cfg, calibration)
        return self

    # ---- set-up --------------------------------------------------------------------------

    def _init_state(self, timeout_s: float) -> None:
        if not timeout_s > 0:
            raise ConfigError(f"timeout_s={timeout_s!r}: must be > 0 seconds")
        self._rs = _rs()
        self._pipe = None
        self._imu_pipe = None
        self._playback = None
        self._align = None
        self._closed = False
        self._last_depth_number: int | None = None
        self._imu_lock = threading.Lock()
        self._imu: dict[str, Any] = {}
        self.timeout_s = float(timeout_s)
        self.recording_path: Path | None = None
        self.device_info: dict[str, str] = {}
        self.frames_delivered = 0

    def _choose_device(self, serial: str | None) -> str:
        rs = self._rs
        devices = list(rs.context().query_devices())
        serials = [d.get_info(rs.camera_info.serial_number) for d in devices]
        if not devices:
            raise DeviceError(
                "no RealSense camera connected. Fix: plug the camera into a USB 3 port, check "
                "`python -m labkit devices` (or rs-enumerate-devices); or play a recording "
                "with RealSenseCamera.from_file(path)"
            )
        if serial is None:
            if len(devices) > 1:
                raise DeviceError(
                    f"{len(devices)} RealSense cameras connected ({', '.join(serials)}): pass "
                    "serial=... to choose one"
                )
            return serials[0]
        if str(serial) not in serials:
            raise DeviceError(
                f"no RealSense camera with serial {serial!r}; connected: {', '.join(serials)}. "
                "Fix: pass one of those serials"
            )
        return str(serial)

    def _start(self, cfg: Any, calibration: str | os.PathLike | None) -> None:
        rs = self._rs
        pipe = rs.pipeline()
        try:
            profile = pipe.start(cfg)
        except RuntimeError as exc:
            raise DeviceError(
                f"{self.source}: the pipeline did not start ({exc}). Fix: use a USB 3 port "
                "and cable, a supported size/fps, and make sure no other program (RealSense "
                "Viewer) holds the camera"
            ) from exc
        self._pipe = pipe
        try:
            self._configure(profile, calibration)
        except BaseException:
            self.close()
            raise

    def _configure(self, profile: Any, calibration: str | os.PathLike | None) -> None:
        rs = self._rs
        dev = profile.get_device()
        if dev.is_playback():
            self._playback = dev.as_playback()
            self._playback.set_real_time(False)
        self.device_info = {
            "name": _info(dev, rs.camera_info.name),
            "serial": _info(dev, rs.camera_info.serial_number),
            "firmware": _info(dev, rs.camera_info.firmware_version),
        }
        if self._playback is not None:
            self.device_info["file"] = self.source
        depth_sp = color_sp = None
        for sp in profile.get_streams():
            if sp.stream_type() == rs.stream.depth and depth_sp is None:
                depth_sp = sp.as_video_stream_profile()
            elif sp.stream_type() == rs.stream.color and color_sp is None:
                color_sp = sp.as_video_stream_profile()
        if depth_sp is None:
            raise DataFormatError(f"{self.source}: no depth stream in it")
        self._has_color = color_sp is not None
        try:
            self.depth_units = float(dev.first_depth_sensor().get_depth_scale())
        except RuntimeError:
            self.depth_units = float("nan")  # each frame's get_units() is used anyway
        di = depth_sp.get_intrinsics()
        if color_sp is not None:
            ci = color_sp.get_intrinsics()
            try:
                ext = depth_sp.get_extrinsics_to(color_sp)
            except RuntimeError:
                ext = None
            if not _same_grid(di, ci, ext):
                self._align = rs.align(rs.stream.color)
            stream_intr = intrinsics_from_rs(ci)
        else:
            stream_intr = intrinsics_from_rs(di)
        self.stream_intrinsics = stream_intr
        self.aligned = self._align is not None
        if calibration is not None:
            from labkit.io import load_calibration

            self.intrinsics = load_calibration(calibration, stream_intr.width, stream_intr.height)
        else:
            self.intrinsics = stream_intr

    def _start_imu(self, serial: str) -> None:
        rs = self._rs
        dev = next(d for d in rs.context().query_devices()
                   if d.get_info(rs.camera_info.serial_number) == serial)
        if not any(s.is_motion_sensor() for s in dev.query_sensors()):
            raise ConfigError(
                f"enable_imu=True but {self.device_info.get('name', 'this camera')} ({serial}) "
                "has no IMU (the D435i and D455 have one): pass enable_imu=False"
            )
        cfg = rs.config()
        cfg.enable_device(serial)
        cfg.enable_stream(rs.stream.accel)
        cfg.enable_stream(rs.stream.gyro)
        pipe = rs.pipeline()

        def on_motion(f):
            m = f.as_motion_frame() if f.is_motion_frame() else None
            if m is None:
                return
            d = m.get_motion_data()
            key = ("imu_accel_mps2" if m.get_profile().stream_type() == rs.stream.accel
                   else "imu_gyro_radps")
            with self._imu_lock:
                self._imu[key] = [float(d.x), float(d.y), float(d.z)]
                self._imu[key.replace("_mps2", "").replace("_radps", "") + "_timestamp_s"] = (
                    m.get_timestamp() / 1000.0
                )

        try:
            pipe.start(cfg, on_motion)
        except RuntimeError as exc:
            raise DeviceError(
                f"{self.source}: the IMU pipeline did not start ({exc}). Fix: update the "
                "firmware, or pass enable_imu=False"
            ) from exc
        self._imu_pipe = pipe

    # ---- frames --------------------------------------------------------------------------

    @property
    def is_playback(self) -> bool:
        return self._playback is not None

    def imu(self) -> dict[str, Any]:
        """The latest IMU readings (empty unless ``enable_imu=True``)."""
        with self._imu_lock:
            return dict(self._imu)

    def _wait_frameset(self) -> Any:
        """The next frameset holding depth (and colour, when recorded), or raise."""
        if self._closed or self._pipe is None:
            raise DeviceError(f"{self.source}: the camera is closed. Fix: open a new one")
        rs = self._rs
        deadline = time.monotonic() + self.timeout_s
        poll_ms = 100
        reader_done = False
        while True:
            ok, fs = self._pipe.try_wait_for_frames(poll_ms)
            if ok:
                if self._complete(fs):
                    return fs
            elif self.is_playback and (
                reader_done or self._playback.current_status() == rs.playback_status.stopped
            ):
                if reader_done:
                    raise EndOfStream(
                        f"{self.source}: end of the recording after {self.frames_delivered} "
                        "frames"
                    )
                reader_done = True  # the reader has finished: take what is still queued
                continue
            if time.monotonic() > deadline:
                raise DeviceError(
                    f"{self.source}: no complete depth+colour frameset within "
                    f"{self.timeout_s:g} s. Fix: check the USB 3 connection "
                    "(`python -m labkit devices` shows the USB type), lower the fps, or raise "
                    "timeout_s"
                )

    def _complete(self, fs: Any) -> bool:
        """Whether a frameset is new and holds depth (and colour, when the stream exists)."""
        depth = fs.get_depth_frame()
        if not depth or (self._has_color and not fs.get_color_frame()):
            return False  # an incomplete set (a stream started late)
        number = depth.get_frame_number()
        if self.is_playback and number == self._last_depth_number:
            return False  # the same depth frame matched again with a later colour frame
        self._last_depth_number = number
        return True

    def capture(self) -> Frame:
        """The next frame: depth aligned to colour, float32 metres (0 = invalid), RGB uint8.

        Raises
        ------
        EndOfStream
            A recording has no more frames.
        DeviceError
            No frames within ``timeout_s``.
        """
        rs = self._rs
        fs = self._wait_frameset()
        if self._align is not None:
            fs = self._align.process(fs)
        depth_f = fs.get_depth_frame()
        raw = np.asanyarray(depth_f.get_data())
        units = float(depth_f.get_units())
        depth = raw.astype(np.float32) * np.float32(units)
        rgb = None
        meta: dict[str, Any] = {
            "source": "realsense-playback" if self.is_playback else "realsense",
            "device": self.device_info.get("serial", ""),
            "frame_number": int(depth_f.get_frame_number()),
            "depth_units_m": units,
            "timestamp_domain": str(depth_f.get_frame_timestamp_domain()),
            "aligned": self.aligned,
        }
        if self.is_playback:
            meta["file"] = self.source
        if self._has_color:
            color_f = fs.get_color_frame()
            rgb = _color_array(color_f, rs, self.source)
            meta["color_frame_number"] = int(color_f.get_frame_number())
            ts = color_f.get_timestamp()
        else:
            ts = depth_f.get_timestamp()
        if depth.shape != (self.intrinsics.height, self.intrinsics.width):
            raise DataFormatError(
                f"{self.source}: depth is {depth.shape[1]}x{depth.shape[0]} but the intrinsics "
                f"are {self.intrinsics.width}x{self.intrinsics.height}"
            )
        meta.update(self.imu())
        self.frames_delivered += 1
        return Frame(rgb=rgb, depth=depth, intrinsics=self.intrinsics,
                     timestamp=float(ts) / 1000.0, meta=meta)

    def frames(self) -> Iterator[Frame]:
        """Yield frames until the recording ends (a live camera: until closed or an error)."""
        while True:
            try:
                yield self.capture()
            except EndOfStream:
                return

    __iter__ = frames

    # ---- shutdown ------------------------------------------------------------------------

    def close(self) -> None:
        """Stop the pipelines (finishing a recording file) and release the camera. Idempotent."""
        if getattr(self, "_closed", True):
            return
        self._closed = True
        for name in ("_imu_pipe", "_pipe"):
            pipe = getattr(self, name, None)
            setattr(self, name, None)
            if pipe is not None:
                try:
                    pipe.stop()
                except RuntimeError:
                    pass  # never started or already stopped
        self._playback = None
        self._align = None

    def __enter__(self) -> RealSenseCamera:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:  # pragma: no cover - garbage collector
        try:
            self.close()
        except Exception:  # noqa: BLE001 - never raise from a finaliser
            pass

    def __repr__(self) -> str:
        state = "closed" if self._closed else "open"
        return f"RealSenseCamera({self.source!r}, {state})"


def _info(dev: Any, key: Any) -> str:
    try:
        return str(dev.get_info(key)) if dev.supports(key) else ""
    except RuntimeError:
        return ""


# --------------------------------------------------------------------------------------------
# recording synthetic sessions
# --------------------------------------------------------------------------------------------


def record_frames(
    path: str | os.PathLike,
    frames: Iterable[Frame],
    *,
    fps: int = 30,
    depth_units: float = 0.001,
    name: str = "labkit synthetic D4xx",
) -> Path:
    """Write frames to a RealSense recording that :meth:`RealSenseCamera.from_file` plays.

    The frames go through a ``pyrealsense2.software_device`` (a Z16 depth and an RGB8 colour
    sensor, the depth-units option set) wrapped in an ``rs.recorder``. Depth and colour share
    the frames' pixel grid and intrinsics, with an identity extrinsic, so playback leaves the
    depth where it is. Frame numbers are 1, 2, ...; timestamps are the frames' own when they
    increase strictly, else ``i / fps``.

    Parameters
    ----------
    path : path ending in ``.db3``
    frames : iterable of Frame
        All with the same intrinsics; ``rgb`` on all or none.
    fps : int
        Nominal rate written in the stream profiles.
    depth_units : float, metres
        Depth quantisation (Z16 counts); depth must fit ``65535 * depth_units``.

    Returns
    -------
    Path of the recording.
    """
    rs = _rs()
    p = Path(path)
    if p.suffix != RECORD_SUFFIX:
        raise ConfigError(
            f"{p}: librealsense {rs.__version__} records only '{RECORD_SUFFIX}' (rosbag2) "
            f"files; name it {p.with_suffix('.db3').name}"
        )
    if not (depth_units > 0 and math.isfinite(depth_units)):
        raise ConfigError(f"depth_units={depth_units!r}: must be a positive number of metres")
    if not (isinstance(fps, int) and fps > 0):
        raise ConfigError(f"fps={fps!r}: must be a positive integer")
    frames = list(frames)
    if not frames:
        raise ConfigError("record_frames: no frames given")
    intr = frames[0].intrinsics
    with_color = frames[0].rgb is not None
    stamps = [float(f.timestamp) for f in frames]
    if not all(b > a for a, b in zip(stamps, stamps[1:], strict=False)):
        stamps = [i / fps for i in range(len(frames))]
    raws = []
    for i, f in enumerate(frames):
        if f.intrinsics != intr:
            raise ConfigError(f"record_frames: frame {i} has other intrinsics than frame 0")
        if (f.rgb is not None) != with_color:
            raise ConfigError(f"record_frames: frame {i} {'lacks' if with_color else 'has'} rgb")
        counts = np.rint(f.depth.astype(np.float64) / depth_units)
        if counts.max(initial=0) > 65535:
            raise ConfigError(
                f"record_frames: frame {i} has depth up to {f.depth.max():.2f} m, more than "
                f"65535 x depth_units={depth_units:g} m: raise depth_units"
            )
        raws.append(np.ascontiguousarray(counts.astype(np.uint16)))
    p.parent.mkdir(parents=True, exist_ok=True)
    if p.exists():
        p.unlink()

    ri = intrinsics_to_rs(intr)
    dev = rs.software_device()
    dev.register_info(rs.camera_info.name, name)
    dev.register_info(rs.camera_info.serial_number, "0000synthetic")
    depth_sensor = dev.add_sensor("Stereo Module")
    depth_sensor.add_read_only_option(rs.option.depth_units, float(depth_units))
    dprof = depth_sensor.add_video_stream(
        _video_stream(rs, rs.stream.depth, 0, intr, fps, 2, rs.format.z16, ri)
    )
    color_sensor = cprof = None
    if with_color:
        color_sensor = dev.add_sensor("RGB Camera")
        cprof = color_sensor.add_video_stream(
            _video_stream(rs, rs.stream.color, 1, intr, fps, 3, rs.format.rgb8, ri)
        )
        ext = rs.extrinsics()
        ext.rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        ext.translation = [0.0, 0.0, 0.0]
        dprof.register_extrinsics_to(cprof, ext)
        cprof.register_extrinsics_to(dprof, ext)
    try:
        recorder = rs.recorder(str(p), dev)
    except RuntimeError as exc:
        raise DeviceError(f"{p}: librealsense cannot record there ({exc})") from exc
    sensors = [(depth_sensor, dprof)] + ([(color_sensor, cprof)] if with_color else [])
    started = []
    try:
        for s, prof in sensors:
            s.open(prof)
            s.start(lambda _f: None)
            started.append(s)
        for i, (f, raw, t) in enumerate(zip(frames, raws, stamps, strict=True)):
            ms = t * 1000.0
            depth_sensor.on_video_frame(
                _video_frame(rs, raw, 2 * intr.width, 2, ms, i + 1, dprof, depth_units)
            )
            if with_color:
                rgb = np.ascontiguousarray(f.rgb)
                color_sensor.on_video_frame(
                    _video_frame(rs, rgb, 3 * intr.width, 3, ms, i + 1, cprof, None)
                )
    finally:
        for s in started:
            try:
                s.stop()
                s.close()
            except RuntimeError:
                pass
        del recorder  # the recorder writes the file out when it is destroyed
        del dev, depth_sensor, color_sensor
        import gc

        gc.collect()
    if not p.is_file() or p.stat().st_size == 0:
        raise DeviceError(f"{p}: librealsense wrote no recording")
    return p


def _video_stream(rs, stype, uid, intr: Intrinsics, fps, bpp, fmt, ri):
    vs = rs.video_stream()
    vs.type = stype
    vs.index = 0
    vs.uid = uid
    vs.width = intr.width
    vs.height = intr.height
    vs.fps = fps
    vs.bpp = bpp
    vs.fmt = fmt
    vs.intrinsics = ri
    return vs


def _video_frame(rs, pixels, stride, bpp, ms, number, prof, depth_units):
    f = rs.software_video_frame()
    f.pixels = pixels
    f.stride = stride
    f.bpp = bpp
    f.timestamp = ms
    f.domain = rs.timestamp_domain.hardware_clock
    f.frame_number = number
    f.profile = prof.as_video_stream_profile()
    if depth_units is not None:
        f.depth_units = float(depth_units)
    return f
