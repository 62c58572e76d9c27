"""The camera: a live D4xx or a recording, behind labkit's camera protocol."""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from labkit.camera import Frame
from labkit.devices.realsense._common import (
    PLAYBACK_SUFFIXES,
    RECORD_SUFFIX,
    SUPPORTED_FPS,
    SUPPORTED_SIZES,
    EndOfStream,
    _rs,
)
from labkit.devices.realsense.convert import _color_array, _same_grid, intrinsics_from_rs
from labkit.devices.realsense.playback import _Pairer, _PlaybackReader
from labkit.errors import ConfigError, DataFormatError, DeviceError
from labkit.io import load_calibration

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
        Longest wait for one frame.

    Attributes
    ----------
    intrinsics : Intrinsics
        Of the colour grid, which the aligned depth shares (the calibration's when given).
    stream_intrinsics : Intrinsics
        The colour stream's own (the depth stream's without colour).
    aligned : bool
        Whether ``rs.align`` runs: False when depth is already on the colour grid (equal
        intrinsics, identity extrinsic), as in recordings made by :func:`record_frames`.
    depth_units_m : float, metres
        The depth sensor's unit (``get_depth_scale()``); each frame's own unit is applied
        (``depth_units`` is the same value under its old name).
    device_info : dict
        ``name``, ``serial``, ``firmware`` (and ``file`` for a recording).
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
        rec = None
        if record_to is not None:
            rec = Path(record_to)
            if rec.suffix != RECORD_SUFFIX:
                raise ConfigError(
                    f"record_to={str(rec)!r}: librealsense {rs.__version__} records only "
                    f"'{RECORD_SUFFIX}' (rosbag2) files; name it {rec.with_suffix('.db3').name}"
                )
        serial = self._choose_device(serial)
        self.source = f"RealSense {serial}"
        cfg = rs.config()
        cfg.enable_device(serial)
        cfg.enable_stream(rs.stream.depth, int(width), int(height), rs.format.z16, int(fps))
        cfg.enable_stream(rs.stream.color, int(width), int(height), rs.format.rgb8, int(fps))
        if rec is not None:
            rec.parent.mkdir(parents=True, exist_ok=True)
            cfg.enable_record_to_file(str(rec))
            self.recording_path = rec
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
            dev = profile.get_device()
            depth_sp = profile.get_stream(rs.stream.depth).as_video_stream_profile()
            color_sp = profile.get_stream(rs.stream.color).as_video_stream_profile()
            self._configure(dev, dev.first_depth_sensor(), depth_sp, color_sp, calibration)
            if enable_imu:
                self._start_imu(serial)
            for _ in range(int(warmup_frames)):
                self._next_pair()
        except BaseException:
            self.close()
            raise

    @classmethod
    def from_file(
        cls,
        path: str | os.PathLike,
        *,
        calibration: str | os.PathLike | None = None,
        timeout_s: float = 10.0,
    ) -> RealSenseCamera:
        """Play a recording (``.bag`` ROS1 or ``.db3`` ROS2) frame by frame, not in real time.

        Every colour frame becomes one :class:`Frame`, with the depth frame nearest in time
        (a depth-only recording: every depth frame). :meth:`capture` raises
        :class:`EndOfStream` after the last one; :meth:`frames` stops there.
        """
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"{p}: no such recording")
        if p.suffix.lower() not in PLAYBACK_SUFFIXES:
            raise ConfigError(f"{p}: a RealSense recording is a .bag (ROS1) or .db3 (ROS2) file")
        self = cls.__new__(cls)
        self._init_state(timeout_s)
        self.source = str(p)
        reader = _PlaybackReader(self._rs, p)
        self._reader = reader
        try:
            self._pairer = _Pairer(reader, reader.color_profile is not None)
            self._configure(
                reader.device,
                reader.depth_sensor,
                reader.depth_profile,
                reader.color_profile,
                calibration,
            )
            self.device_info["file"] = str(p)
        except BaseException:
            self.close()
            raise
        return self

    # ---- set-up --------------------------------------------------------------------------

    def _init_state(self, timeout_s: float) -> None:
        if not timeout_s > 0:
            raise ConfigError(f"timeout_s={timeout_s!r}: must be > 0 seconds")
        self._rs = _rs()
        self._pipe = None
        self._imu_pipe = None
        self._reader: _PlaybackReader | None = None
        self._pairer: _Pairer | None = None
        self._align = None
        self._composer = None
        self._composed = None
        self._closed = False
        self._imu_lock = threading.Lock()
        self._imu: dict[str, Any] = {}
        self.timeout_s = float(timeout_s)
        self.source = "RealSense"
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

    def _configure(
        self,
        dev: Any,
        depth_sensor: Any,
        depth_sp: Any,
        color_sp: Any | None,
        calibration: str | os.PathLike | None,
    ) -> None:
        rs = self._rs
        self.device_info = {
            "name": _info(dev, rs.camera_info.name),
            "serial": _info(dev, rs.camera_info.serial_number),
            "firmware": _info(dev, rs.camera_info.firmware_version),
        }
        self._has_color = color_sp is not None
        try:
            self.depth_units_m = float(depth_sensor.as_depth_sensor().get_depth_scale())
        except RuntimeError:
            self.depth_units_m = float("nan")  # each frame's get_units() is used anyway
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
        if self._align is not None and self._reader is not None:
            # rs.align takes a frameset: compose the playback's pair into one
            self._composer = rs.processing_block(self._compose)
            self._composed = rs.frame_queue(2, keep_frames=True)
            self._composer.start(self._composed)
        if calibration is not None:
            self.intrinsics = load_calibration(calibration, stream_intr.width, stream_intr.height)
        else:
            self.intrinsics = stream_intr

    def _compose(self, frame: Any, source: Any) -> None:
        source.frame_ready(source.allocate_composite_frame(self._pending_pair))

    def _start_imu(self, serial: str) -> None:
        rs = self._rs
        dev = next(
            d
            for d in rs.context().query_devices()
            if d.get_info(rs.camera_info.serial_number) == serial
        )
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
            if not f.is_motion_frame():
                return
            m = f.as_motion_frame()
            d = m.get_motion_data()
            accel = m.get_profile().stream_type() == rs.stream.accel
            key = "imu_accel" if accel else "imu_gyro"
            with self._imu_lock:
                self._imu[key + ("_mps2" if accel else "_radps")] = [
                    float(d.x),
                    float(d.y),
                    float(d.z),
                ]
                self._imu[key + "_timestamp_s"] = m.get_timestamp() / 1000.0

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
    def depth_units(self) -> float:
        """The old name of :attr:`depth_units_m` (metres per depth count)."""
        return self.depth_units_m

    @property
    def is_playback(self) -> bool:
        return self._reader is not None

    def imu(self) -> dict[str, Any]:
        """The latest IMU readings (empty unless ``enable_imu=True``)."""
        with self._imu_lock:
            return dict(self._imu)

    def _next_pair(self) -> tuple[Any, Any | None]:
        """The next (depth frame, colour frame or None), before alignment."""
        if self._closed:
            raise DeviceError(f"{self.source}: the camera is closed. Fix: open a new one")
        if self._pairer is not None:
            pair = self._pairer.next_pair(self.timeout_s)
            if pair is None:
                raise EndOfStream(
                    f"{self.source}: end of the recording after {self.frames_delivered} frames"
                )
            return pair
        deadline = time.monotonic() + self.timeout_s
        while True:
            ok, fs = self._pipe.try_wait_for_frames(100)
            if ok:
                depth, color = fs.get_depth_frame(), fs.get_color_frame()
                if depth and color:
                    if self._align is not None:
                        fs = self._align.process(fs)
                        return fs.get_depth_frame(), fs.get_color_frame()
                    return depth, color
            if time.monotonic() > deadline:
                raise DeviceError(
                    f"{self.source}: no complete depth+colour frameset within "
                    f"{self.timeout_s:g} s. Fix: check the USB 3 connection "
                    "(`python -m labkit devices` shows the USB type), lower the fps, or raise "
                    "timeout_s"
                )

    def _aligned_pair(self) -> tuple[Any, Any | None]:
        depth, color = self._next_pair()
        if self._reader is not None and self._align is not None and color is not None:
            self._pending_pair = [depth, color]
            self._composer.invoke(depth)
            ok, comp = self._composed.try_wait_for_frame(int(self.timeout_s * 1000))
            if not ok:
                raise DeviceError(f"{self.source}: could not compose a frameset to align")
            fs = self._align.process(comp.as_frameset())
            depth, color = fs.get_depth_frame(), fs.get_color_frame()
        return depth, color

    def capture(self) -> Frame:
        """The next frame: depth aligned to colour, float32 metres (0 = invalid), RGB uint8.

        Raises
        ------
        EndOfStream
            A recording has no more frames.
        DeviceError
            No frames within ``timeout_s``, or the camera is closed.
        """
        depth_f, color_f = self._aligned_pair()
        depth_f = depth_f.as_depth_frame()
        color_f = color_f.as_video_frame() if color_f is not None else None
        raw = np.asanyarray(depth_f.get_data())
        units = float(depth_f.get_units())
        depth = raw.astype(np.float32) * np.float32(units)
        meta: dict[str, Any] = {
            "source": "realsense-playback" if self.is_playback else "realsense",
            "device": self.device_info.get("serial", ""),
            "frame_number": int(depth_f.get_frame_number()),
            "depth_timestamp_s": depth_f.get_timestamp() / 1000.0,
            "depth_units_m": units,
            "timestamp_domain": str(depth_f.get_frame_timestamp_domain()),
            "aligned": self.aligned,
        }
        if self.is_playback:
            meta["file"] = self.source
        rgb = None
        ts = depth_f.get_timestamp()
        if color_f is not None:
            rgb = _color_array(color_f, self._rs, self.source)
            meta["color_frame_number"] = int(color_f.get_frame_number())
            ts = color_f.get_timestamp()
        if depth.shape != (self.intrinsics.height, self.intrinsics.width):
            raise DataFormatError(
                f"{self.source}: depth is {depth.shape[1]}x{depth.shape[0]} but the intrinsics "
                f"are {self.intrinsics.width}x{self.intrinsics.height}"
            )
        meta.update(self.imu())
        self.frames_delivered += 1
        return Frame(
            rgb=rgb,
            depth=depth,
            intrinsics=self.intrinsics,
            timestamp=float(ts) / 1000.0,
            meta=meta,
        )

    def frames(self) -> Iterator[Frame]:
        """Yield frames until the recording ends (a live camera: until an error)."""
        while True:
            try:
                frame = self.capture()
            except EndOfStream:
                return
            yield frame

    __iter__ = frames

    # ---- shutdown ------------------------------------------------------------------------

    def close(self) -> None:
        """Stop streaming (finishing a recording file) and release the camera. Idempotent."""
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
        reader, self._reader = self._reader, None
        if reader is not None:
            reader.close()
        self._pairer = None
        self._composer = None
        self._composed = None
        self._pending_pair = None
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
        state = "closed" if getattr(self, "_closed", True) else "open"
        return f"RealSenseCamera({self.source!r}, {state})"


def _info(dev: Any, key: Any) -> str:
    try:
        return str(dev.get_info(key)) if dev.supports(key) else ""
    except RuntimeError:
        return ""
