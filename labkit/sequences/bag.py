"""RealSense recordings (.bag / .db3)."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from labkit.camera import Frame, Intrinsics
from labkit.devices.realsense import RealSenseCamera
from labkit.errors import ConfigError, DataFormatError
from labkit.sequences._base import Sequence, _intrinsics_file, _Item, _Layout, log

# --------------------------------------------------------------------------------------------
# RealSense recordings
# --------------------------------------------------------------------------------------------


#: Replays of a recording tried before a frame counts as lost, and the pause between them.
BAG_ATTEMPTS = 8
BAG_RETRY_PAUSE_S = 0.2


class _BagSequence(Sequence):
    """A RealSense recording: counted at open, replayed to iterate or index.

    Frames are identified by their depth frame number, not by their position in a replay:
    the playback (``labkit.devices.realsense``) loses a colour frame at start-up on some
    plays (one in six to eight of the sample D435 bag's, sometimes several in a row), and
    with it the frame it pairs.
    Iteration and indexing therefore replay again, up to ``BAG_ATTEMPTS`` times, when a
    frame they need did not come. A frame that the counting pass itself lost is not counted.
    """

    def __init__(
        self,
        path: Path,
        intrinsics: Intrinsics | None,
        registered: bool | None,
        stride: int,
        max_frames: int | None,
        detected: str,
    ):
        self._bag = path
        self._user_intrinsics = intrinsics
        self._wanted: dict[str, int] = {}
        for attempt in range(BAG_ATTEMPTS):
            if attempt:
                time.sleep(BAG_RETRY_PAUSE_S)
            found = [(self._name(f), f.timestamp, f) for f in self._play()]
            if found:
                break
        else:
            raise DataFormatError(f"{path}: the recording delivered no frames")
        kept = found[::stride][:max_frames]
        self._wanted = {name: i for i, (name, _, _) in enumerate(kept)}
        first = kept[0][2]
        has_rgb = first.rgb is not None
        if registered and not has_rgb:
            raise ConfigError(
                f"color_registered=True but {path} has no colour stream. Fix: leave it None"
            )
        reason = (
            "depth aligned to colour by librealsense"
            if has_rgb and registered is not False
            else ("color_registered=False given" if has_rgb else "no colour stream")
        )
        items = [_Item(name, path, None, t) for name, t, _ in kept]
        super().__init__(
            _Layout("bag", path, items, None, None),
            intrinsics=intrinsics or first.intrinsics,
            depth_scale=None,
            color_registered=has_rgb and registered is not False,
            color_registration=reason,
            check_plausible=False,
            detected=detected,
        )

    @staticmethod
    def _name(f: Frame) -> str:
        return f"frame {f.meta.get('frame_number', '?')}"

    def _play(self) -> Iterator[Frame]:
        with RealSenseCamera.from_file(self._bag) as cam:
            yield from cam.frames()

    def _replay(self, start: int) -> Iterator[tuple[int, Frame]]:
        """``(index, frame)`` for indices ``start, start + 1, ...`` in order, replaying again
        where the playback lost the next one; stops at the end of the sequence."""
        expected = start
        for attempt in range(BAG_ATTEMPTS):
            if attempt:
                time.sleep(BAG_RETRY_PAUSE_S)
            with contextlib.closing(self._play()) as frames:
                for f in frames:
                    i = self._wanted.get(self._name(f))
                    if i is None or i < expected:
                        continue
                    if i > expected:
                        break  # this replay lost frame `expected`: play again
                    yield i, f
                    expected += 1
                    if expected == len(self):
                        return
        raise DataFormatError(
            f"{self._bag}: {BAG_ATTEMPTS} replays did not deliver {self.names[expected]} "
            f"(frame {expected} of {len(self)}). Fix: check the file (rs-convert, "
            "realsense-viewer)"
        )

    def _finish_frame(self, i: int, f: Frame) -> Frame:
        intr = self._user_intrinsics or f.intrinsics
        if f.depth.shape != (intr.height, intr.width):
            raise ConfigError(
                f"{self._bag}: depth is {f.depth.shape[1]}x{f.depth.shape[0]} but intrinsics= "
                f"is {intr.width}x{intr.height}. Fix: Intrinsics.scaled() or other intrinsics"
            )
        meta = dict(f.meta)
        meta.update(
            sequence_format="bag",
            index=i,
            name=self.names[i],
            depth_file=str(self._bag),
            color_file=None,
            gt_valid=False,
        )
        rgb = f.rgb if self.color_registered else None
        return Frame(rgb, f.depth, intr, np.eye(4), f.timestamp, meta)

    def __iter__(self) -> Iterator[Frame]:
        with contextlib.closing(self._replay(0)) as frames:
            for i, f in frames:
                yield self._finish_frame(i, f)

    def _load(self, i: int) -> Frame:
        # replays from the start: O(i) decoding (iterate instead for whole recordings)
        with contextlib.closing(self._replay(i)) as frames:
            for k, f in frames:
                return self._finish_frame(k, f)
        raise DataFormatError(f"{self._bag}: frame {i} not delivered on replay")

    def _depth_and_color(self, i: int) -> tuple[np.ndarray, np.ndarray | None]:
        f = self._load(i)
        return f.depth, f.rgb


def _open_bag(p: Path, intrinsics, color_registered, stride, max_frames, detected) -> Sequence:
    if not p.is_file() or p.suffix.lower() not in (".bag", ".db3"):
        raise ConfigError(f"{p}: format 'bag' reads a .bag or .db3 file")
    intr = None
    if intrinsics is not None:
        if isinstance(intrinsics, Intrinsics):
            intr = intrinsics
        else:
            with RealSenseCamera.from_file(p) as cam:
                size = cam.intrinsics.size
            intr = _intrinsics_file(Path(intrinsics), *size)
    seq = _BagSequence(p, intr, color_registered, stride, max_frames, detected)
    log.info("opened %s", seq.describe())
    return seq
