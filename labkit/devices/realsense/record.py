"""Recording synthetic sessions (rosbag2 / sqlite3) from labkit frames."""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from labkit.camera import Frame, Intrinsics
from labkit.devices.realsense._common import RECORD_SUFFIX, _rs
from labkit.devices.realsense.convert import intrinsics_to_rs
from labkit.errors import ConfigError, DeviceError

# --------------------------------------------------------------------------------------------
# recording synthetic sessions
# --------------------------------------------------------------------------------------------


def _z16_frames(frames: list[Frame], fps: int, depth_units_m: float):
    """The frames' intrinsics, whether they have colour, their timestamps (their own when
    they increase strictly, else ``i / fps``) and their depth as Z16 counts; frames that
    disagree with the first one, or depth beyond 65535 counts, are refused by number."""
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
    return intr, with_color, stamps, raws


def _software_device(rs, intr, fps: int, name: str, depth_units_m: float, with_color: bool):
    """A ``software_device`` with a Z16 depth sensor (and an RGB8 colour one, identity
    extrinsics between them): the device, the sensors and their stream profiles."""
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
    return dev, depth_sensor, dprof, color_sensor, cprof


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
    intr, with_color, stamps, raws = _z16_frames(frames, fps, depth_units_m)
    p.parent.mkdir(parents=True, exist_ok=True)
    if p.exists():
        p.unlink()

    dev, depth_sensor, dprof, color_sensor, cprof = _software_device(
        rs, intr, fps, name, depth_units_m, with_color
    )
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
