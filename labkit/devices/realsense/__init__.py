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

The package: :mod:`~labkit.devices.realsense.camera` (:class:`RealSenseCamera`),
:mod:`~labkit.devices.realsense.playback`, :mod:`~labkit.devices.realsense.record`
(:func:`record_frames`) and :mod:`~labkit.devices.realsense.convert`.
"""

from labkit.devices.realsense._common import (
    PLAYBACK_SUFFIXES,  # noqa: F401
    RECORD_SUFFIX,
    SUPPORTED_FPS,
    SUPPORTED_SIZES,
    EndOfStream,
)
from labkit.devices.realsense.camera import RealSenseCamera
from labkit.devices.realsense.record import record_frames

__all__ = [
    "RealSenseCamera",
    "EndOfStream",
    "record_frames",
    "SUPPORTED_SIZES",
    "SUPPORTED_FPS",
    "RECORD_SUFFIX",
]
