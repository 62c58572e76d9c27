"""Capture: the frames of a pan or a stop, kept durable as they are taken."""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from labkit.camera import Frame
from labkit.errors import ConfigError
from labkit.progress import progress
from labkit.scans.results import _ground_truth, _settle

if TYPE_CHECKING:
    from labkit.devices.base import Camera, PanServo, Rig

# --------------------------------------------------------------------------------------------
# Capture
# --------------------------------------------------------------------------------------------


def capture_pan(
    camera: Camera,
    servo: PanServo,
    rig: Rig,
    *,
    stops: int,
    step_deg: float,
    settle_s: float,
    T_world_base: np.ndarray | None = None,
    writer: Any = None,
    on_frame: Callable[[int, Frame], None] | None = None,
    replay: deque | None = None,
    view_offset: int = 0,
    meta: dict[str, Any] | None = None,
) -> tuple[list[Frame], list[Any]]:
    """Capture ``stops`` frames, turning the servo by ``step_deg`` between them.

    Each frame is stamped with the pose the rig believes: ``rig.camera_pose(servo.angle_deg,
    T_world_base)`` from the commanded angle (the camera's own pose is ignored, so a real
    camera, which knows nothing of the rig, works the same), and its meta records the
    commanded ``servo_angle_deg``, the pan ``stop`` ``k``, the scan's ``view`` index
    (``view_offset + k``) and ``meta``. With a ``writer`` (:class:`labkit.io.CaptureWriter`)
    every frame is on disk before the next move, so a fault loses no frame already taken.

    A resumed scan passes the frames it already took as ``replay`` (a deque, consumed from
    the left): the servo still moves, but each of those frames is taken from the queue
    (checked against the view and the commanded angle, and handed to
    ``camera.replay_capture`` where the camera has one, so that a simulated camera's state
    moves on as if it had captured it) instead of being captured and written again.

    Returns
    -------
    frames, ground_truths (None entries where the camera has no ground truth)
    """
    if stops < 1:
        raise ConfigError(f"stops={stops}: must be >= 1")
    frames, truths = [], []
    for k in progress(range(stops), desc="views", unit="view"):
        if k > 0:
            servo.rotate(step_deg)
            _settle(servo, settle_s)
        view = view_offset + k
        replayed = bool(replay)
        if replayed:
            frame = _replayed_frame(camera, replay.popleft(), view, servo.angle_deg)
        else:
            frame = camera.capture()
        frame.T_world_cam = rig.camera_pose(servo.angle_deg, T_world_base)
        frame.meta = {
            **frame.meta,
            "servo_angle_deg": float(servo.angle_deg),
            "stop": k,
            "view": view,
            **(meta or {}),
        }
        frames.append(frame)
        truths.append(_ground_truth(camera))
        if writer is not None and not replayed:
            writer.add(frame)
        if on_frame is not None:
            on_frame(k, frame)
    return frames, truths


def _replayed_frame(camera: Any, frame: Frame, view: int, angle_deg: float) -> Frame:
    """A frame of a resumed scan's capture session in place of view ``view``: checked to be
    that view at that commanded angle, and passed through ``camera.replay_capture``."""
    got_view = frame.meta.get("view")
    got_angle = frame.meta.get("servo_angle_deg")
    if got_view != view or got_angle is None or abs(float(got_angle) - angle_deg) > 1e-6:
        raise ConfigError(
            f"saved frame {view}: its meta says view {got_view} at {got_angle} deg, but the "
            f"resumed scan is at view {view}, {angle_deg:g} deg: the frames/ capture belongs "
            "to another scan. Fix: resume with the run's own config, or run again without "
            "--resume (--overwrite)"
        )
    if hasattr(camera, "replay_capture"):
        return camera.replay_capture(frame)
    return frame


def _replay_queue(replay: Sequence[Frame] | None) -> deque:
    """The frames a resumed scan takes from its capture session, as a queue."""
    return replay if isinstance(replay, deque) else deque(replay or ())


def _check_replayed(queue: deque, taken: int) -> None:
    """Refuse saved frames that the scan did not reach (a capture of a longer scan)."""
    if queue:
        raise ConfigError(
            f"the capture session holds {len(queue)} frames more than the {taken} this scan "
            "takes: it belongs to another scan. Fix: resume with the run's own config, or run "
            "again without --resume (--overwrite)"
        )


# --------------------------------------------------------------------------------------------
