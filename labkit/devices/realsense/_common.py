"""What the RealSense modules share: supported modes, suffixes, the end of a stream."""

from __future__ import annotations

from labkit.errors import ConfigError, DeviceError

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
