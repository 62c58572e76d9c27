"""Playback: a recording's sensors read frame by frame, paired by timestamp."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

from labkit.errors import DataFormatError, DeviceError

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
