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
- a playback starts reading when its *first* sensor starts, so ``rs.pipeline`` (which starts
  depth, then colour) loses the first colour frames at random, and its syncer emits a depth
  frame with the previous colour frame before the right pair. Recordings are therefore read
  from the playback device itself: paused while every sensor starts, non-real-time, with
  back-pressure, each colour frame paired with the depth frame nearest in time;
- ``rs.align`` is not the identity even when depth and colour share intrinsics and an
  identity extrinsic (it reprojects pixel footprints and moves about 4 % of the pixels), so
  alignment is skipped when the depth stream is already on the colour grid;
- the end of a file shows as ``playback_status.stopped`` once the last frame is delivered.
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
from labkit.io import load_calibration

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
# playback: the recording's sensors read frame by frame, paired by timestamp
# --------------------------------------------------------------------------------------------


class _PlaybackReader:
    """Frames of a recording, in file order, with back-pressure and a clean end.

    librealsense's playback starts reading as soon as the *first* sensor starts, so a
    pipeline (which starts depth, then colour) loses the colour stream's first frames at
    random; its syncer also emits a depth frame with the previous colour frame before the
    right pair. Here the playback is paused while every sensor starts, resumed after, and
    runs in non-real-time mode: the reader thread waits in our callback while
    ``queue_size`` frames are pending, so nothing is dropped and memory stays bounded.
    """

    def __init__(self, rs: Any, path: Path, queue_size: int = 6):
        import queue

        self.rs = rs
        self.path = path
        self._queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self._stopping = threading.Event()
        #: set once the reader thread waits on a full queue (back-pressure holds the playback)
        self.queue_full = threading.Event()
        self._started: list[Any] = []
        self._ctx = rs.context()
        try:
            self.device = self._ctx.load_device(str(path))
        except RuntimeError as exc:
            raise DataFormatError(f"{path}: librealsense cannot open it ({exc})") from exc
        self._loaded = True
        try:
            self.device.set_real_time(False)
            self.device.pause()
            chosen: dict[Any, tuple[Any, Any]] = {}
            for sensor in self.device.query_sensors():
                for sp in sensor.get_stream_profiles():
                    st = sp.stream_type()
                    if st in (rs.stream.depth, rs.stream.color) and st not in chosen:
                        chosen[st] = (sensor, sp.as_video_stream_profile())
            if rs.stream.depth not in chosen:
                raise DataFormatError(f"{path}: the recording holds no depth stream")
            self.depth_profile = chosen[rs.stream.depth][1]
            self.depth_sensor = chosen[rs.stream.depth][0]
            self.color_profile = chosen.get(rs.stream.color, (None, None))[1]
            by_sensor: dict[int, tuple[Any, list[Any]]] = {}
            for sensor, sp in chosen.values():
                by_sensor.setdefault(id(sensor), (sensor, []))[1].append(sp)
            # the depth sensor last: librealsense reads one item of the file when the first
            # sensor starts, even paused, and resume() then skips the frame after the last one
            # it published; a depth frame read then (the first item of a D4xx recording) made
            # resume() skip the colour frame (7 of 40 plays of the sample bag under load). With
            # the depth sensor not yet started, that frame is dropped unpublished and resume()
            # replays the file from its start.
            order = sorted(by_sensor.values(), key=lambda sp: sp[0] == self.depth_sensor)
            for sensor, profiles in order:
                sensor.open(profiles)
                self._started.append(sensor)
                sensor.start(self._on_frame)
            self._seen_running = False
            self._resumed_at = time.monotonic()
            self.device.resume()
        except BaseException:
            self.close()
            raise

    def _on_frame(self, frame: Any) -> None:
        import queue

        # runs on librealsense's reader thread; blocking here pauses the playback
        while not self._stopping.is_set():
            try:
                self._queue.put(frame, timeout=0.05)
                return
            except queue.Full:
                self.queue_full.set()
                continue

    #: how long after resume() a "stopped" status may still mean "not started yet"
    START_GRACE_S = 3.0

    def finished(self) -> bool:
        """Whether the playback has run and stopped at the end of the file.

        Right after ``resume()`` a loaded machine may still report "stopped" before the
        reader thread has started; that is not the end unless a frame was seen, the status
        was seen "playing", or ``START_GRACE_S`` passed.
        """
        status = self.device.current_status()
        if status == self.rs.playback_status.playing:
            self._seen_running = True
            return False
        if status != self.rs.playback_status.stopped:
            return False
        return self._seen_running or (time.monotonic() - self._resumed_at > self.START_GRACE_S)

    def next_frame(self, timeout_s: float) -> Any | None:
        """The next frame in file order; None at the end of the file.

        Raises DeviceError when the playback neither delivers nor ends within ``timeout_s``.
        """
        import queue

        deadline = time.monotonic() + timeout_s
        while True:
            try:
                frame = self._queue.get(timeout=0.05)
                self._seen_running = True
                return frame
            except queue.Empty:
                pass
            if self.finished():
                try:  # the last frame may have been queued just before the status changed
                    return self._queue.get_nowait()
                except queue.Empty:
                    return None
            if time.monotonic() > deadline:
                raise DeviceError(
                    f"{self.path}: the playback delivered no frame within {timeout_s:g} s and "
                    f"is {self.device.current_status()}. Fix: check the file (rs-convert, "
                    "realsense-viewer), or raise timeout_s"
                )

    def close(self) -> None:
        self._stopping.set()
        for sensor in self._started:
            try:
                sensor.stop()
            except RuntimeError:
                pass
            try:
                sensor.close()
            except RuntimeError:
                pass
        self._started = []
        while True:  # release the frames we still hold
            try:
                self._queue.get_nowait()
            except Exception:  # noqa: BLE001 - queue.Empty
                break
        if getattr(self, "_loaded", False):
            self._loaded = False
            try:
                self._ctx.unload_device(str(self.path))
            except RuntimeError:
                pass


class _Pairer:
    """Pair each colour frame of a recording with the depth frame nearest in time.

    Candidates are the depth frames read so far plus the first one read after the colour
    frame (a recording is in arrival order, not strictly timestamp order across sensors).
    Each depth and each colour frame is used once; a depth frame without a colour partner
    (the sample D435 file ends with one) is dropped. Without a colour stream every depth
    frame is delivered.
    """

    def __init__(self, reader: _PlaybackReader, with_color: bool):
        self.reader = reader
        self.with_color = with_color
        self._n = 0
        self._depths: list[tuple[int, Any]] = []
        self._colors: list[tuple[int, Any]] = []
        self._eof = False

    def _pull(self, timeout_s: float) -> None:
        f = self.reader.next_frame(timeout_s)
        if f is None:
            self._eof = True
            return
        self._n += 1
        st = f.get_profile().stream_type()
        if st == self.reader.rs.stream.depth:
            self._depths.append((self._n, f))
            del self._depths[:-8]  # bounded, even if the colour stream stalls
        elif st == self.reader.rs.stream.color:
            self._colors.append((self._n, f))
            del self._colors[:-8]

    def next_pair(self, timeout_s: float) -> tuple[Any, Any | None] | None:
        while True:
            if not self.with_color:
                if self._depths:
                    return self._depths.pop(0)[1], None
            elif self._colors:
                ci, c = self._colors[0]
                if self._eof or any(i > ci for i, _ in self._depths):
                    self._colors.pop(0)
                    if self._depths:
                        ct = c.get_timestamp()
                        k = min(
                            range(len(self._depths)),
                            key=lambda j: abs(self._depths[j][1].get_timestamp() - ct),
                        )
                        d = self._depths[k][1]
                        del self._depths[: k + 1]
                        return d, c
                    continue
            if self._eof:
                return None
            self._pull(timeout_s)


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


# --------------------------------------------------------------------------------------------
# recording synthetic sessions
# --------------------------------------------------------------------------------------------


def record_frames(
    path: str | os.PathLike,
    frames: Iterable[Frame],
    *,
    fps: int = 30,
    depth_units_m: float | None = None,
    name: str = "labkit synthetic D4xx",
    depth_units: float | None = None,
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
    depth_units_m : float, metres, default 0.001
        Depth quantisation (Z16 counts); depth must fit ``65535 * depth_units_m``.
    depth_units : float, metres, optional
        The old name of ``depth_units_m`` (still accepted; not both).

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
    if depth_units is not None and depth_units_m is not None:
        raise ConfigError("record_frames: give depth_units_m (or its old name depth_units), "
                          "not both")
    depth_units_m = next((u for u in (depth_units_m, depth_units) if u is not None), 0.001)
    if not (depth_units_m > 0 and math.isfinite(depth_units_m)):
        raise ConfigError(
            f"depth_units_m={depth_units_m!r}: must be a positive number of metres"
        )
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
        counts = np.rint(f.depth.astype(np.float64) / depth_units_m)
        if counts.max(initial=0) > 65535:
            raise ConfigError(
                f"record_frames: frame {i} has depth up to {f.depth.max():.2f} m, more than "
                f"65535 x depth_units_m={depth_units_m:g} m: raise depth_units_m"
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
    depth_sensor.add_read_only_option(rs.option.depth_units, float(depth_units_m))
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
                _video_frame(rs, raw, 2 * intr.width, 2, ms, i + 1, dprof, depth_units_m)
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


def _video_frame(rs, pixels, stride, bpp, ms, number, prof, depth_units_m):
    f = rs.software_video_frame()
    f.pixels = pixels
    f.stride = stride
    f.bpp = bpp
    f.timestamp = ms
    f.domain = rs.timestamp_domain.hardware_clock
    f.frame_number = number
    f.profile = prof.as_video_stream_profile()
    if depth_units_m is not None:
        f.depth_units = float(depth_units_m)
    return f
