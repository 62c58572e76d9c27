"""Writing frames as a tum, frames or redwood folder."""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from labkit import io
from labkit.atomic import atomic_write_text
from labkit.camera import Frame, Intrinsics
from labkit.errors import ConfigError, LabkitWarning
from labkit.progress import progress
from labkit.sequences._base import DEFAULT_DEPTH_SCALES, NOMINAL_FPS, PathLike, log
from labkit.sequences.detection import _evidence

# --------------------------------------------------------------------------------------------
# writing
# --------------------------------------------------------------------------------------------

_WRITE_FORMATS = ("tum", "frames", "redwood")


def _write_stamps(frames: list[Frame]) -> np.ndarray:
    ts = np.array([f.timestamp for f in frames], dtype=np.float64)
    if len(ts) > 1 and np.all(ts == ts[0]):
        warnings.warn(
            f"write_sequence: all {len(ts)} frames have timestamp {ts[0]:g}; writing "
            f"i / {NOMINAL_FPS:g} s instead",
            LabkitWarning,
            stacklevel=3,
        )
        return np.arange(len(ts)) / NOMINAL_FPS
    if not np.all(np.diff(ts) > 0):
        raise ConfigError(
            "write_sequence(format='tum'): frame timestamps must increase strictly (TUM pairs "
            "colour and depth by time). Fix: set Frame.timestamp, e.g. i / 30"
        )
    return ts


def _check_frames(frames: list[Frame], fmt: str) -> tuple[Intrinsics, bool]:
    if not frames:
        raise ConfigError("write_sequence: no frames given")
    intr = frames[0].intrinsics
    with_rgb = frames[0].rgb is not None
    for i, f in enumerate(frames):
        if f.intrinsics != intr:
            raise ConfigError(
                f"write_sequence: frame {i} has other intrinsics than frame 0; the {fmt} "
                "layout holds one camera. Fix: write each camera's frames to its own folder"
            )
        if (f.rgb is not None) != with_rgb:
            raise ConfigError(
                f"write_sequence: frame {i} {'lacks' if with_rgb else 'has'} rgb, frame 0 "
                f"{'has' if with_rgb else 'lacks'} it: give colour on all frames or none"
            )
    if intr.has_distortion and fmt != "tum":
        raise ConfigError(
            f"write_sequence(format={fmt!r}): the layout stores no distortion but the "
            f"intrinsics have dist={list(intr.dist)}. Fix: undistort the frames, or write "
            "format='tum' (which keeps a calibration.npz)"
        )
    return intr, with_rgb


def _write_tum(folder: Path, frames: list[Frame], intr: Intrinsics, rgb: bool, scale: float):
    ts = _write_stamps(frames)
    head = "written by labkit.sequences.write_sequence\n# timestamp filename"
    depth_lines = [f"# depth maps {head}"]
    rgb_lines = [f"# color images {head}"]
    pairs = progress(zip(frames, ts, strict=True), total=len(frames), desc="write", unit="frame")
    for i, (f, t) in enumerate(pairs):
        io.write_depth_png(folder / "depth" / f"{i:06d}.png", f.depth, scale)
        depth_lines.append(f"{float(t)!r} depth/{i:06d}.png")
        if rgb:
            io.write_color(folder / "rgb" / f"{i:06d}.png", f.rgb)
            rgb_lines.append(f"{float(t)!r} rgb/{i:06d}.png")
    atomic_write_text(folder / "depth.txt", "\n".join(depth_lines) + "\n")
    if rgb:
        atomic_write_text(folder / "rgb.txt", "\n".join(rgb_lines) + "\n")
    poses = np.stack([f.T_world_cam for f in frames])
    io.write_tum_trajectory(folder / "groundtruth.txt", ts, poses)
    io.save_calibration(folder / "calibration.npz", intr)


def _write_frames(folder: Path, frames: list[Frame], intr: Intrinsics, rgb: bool, scale: float):
    for i, f in enumerate(progress(frames, desc="write", unit="frame")):
        stem = folder / f"frame-{i:06d}"
        io.write_depth_png(f"{stem}.depth.png", f.depth, scale)
        if rgb:
            io.write_color(f"{stem}.color.png", f.rgb)
        rows = (" ".join(repr(float(v)) for v in row) for row in f.T_world_cam)
        atomic_write_text(f"{stem}.pose.txt", "\n".join(rows) + "\n")
    io.write_k_matrix(folder / "intrinsics.K.txt", intr)


def _write_redwood(folder: Path, frames: list[Frame], intr: Intrinsics, rgb: bool, scale: float):
    match = []
    for i, f in enumerate(progress(frames, desc="write", unit="frame")):
        io.write_depth_png(folder / "depth" / f"{i:05d}.png", f.depth, scale)
        if rgb:
            io.write_color(folder / "color" / f"{i:05d}.png", f.rgb)
            match.append(f"depth/{i:05d}.png color/{i:05d}.png")
    if rgb:
        atomic_write_text(folder / "rgbd.match", "\n".join(match) + "\n")
    io.write_redwood_log(folder / "trajectory.log", np.stack([f.T_world_cam for f in frames]))
    io.write_open3d_intrinsics(folder / "camera_intrinsic.json", intr)


def write_sequence(
    folder: PathLike,
    frames: Iterable[Frame],
    format: str = "tum",
    *,
    depth_scale: float | None = None,
) -> Path:
    """Write frames as a sequence that :func:`open_sequence` reads back.

    Each frame's ``T_world_cam`` is written as its ground-truth pose, and its timestamp where
    the layout has one (``tum``; if all frames share one timestamp, ``i / 30`` s is written
    with a warning).

    Parameters
    ----------
    folder : path
        Created if needed; it must not already hold a sequence.
    frames : iterable of Frame
        One camera (equal intrinsics), colour on all frames or on none.
    format : {"tum", "frames", "redwood"}
        ``tum``: ``rgb/``, ``depth/``, ``rgb.txt``, ``depth.txt``, ``groundtruth.txt`` and a
        ``calibration.npz`` with the intrinsics (5000 per metre). ``frames``:
        ``frame-XXXXXX.{color,depth}.png``, ``.pose.txt``, ``intrinsics.K.txt`` (millimetres).
        ``redwood``: ``color/``, ``depth/``, ``rgbd.match``, ``trajectory.log``,
        ``camera_intrinsic.json`` (1000 per metre). Colour is written as PNG (lossless).
    depth_scale : float, units per metre, optional
        Another scale than the layout's; then pass the same ``depth_scale`` to
        :func:`open_sequence`, since these layouts do not record it.

    Returns
    -------
    Path of the folder.

    Notes
    -----
    Depth round-trips to half a unit (0.1 mm at 5000 per metre), poses to about 1e-15 and
    intrinsics exactly (``frames`` and ``redwood`` cannot hold distortion and refuse it).
    """
    if format not in _WRITE_FORMATS:
        raise ConfigError(f"write_sequence format={format!r}: choose one of {_WRITE_FORMATS}")
    scale = float(depth_scale) if depth_scale is not None else DEFAULT_DEPTH_SCALES[format]
    if not (scale > 0 and math.isfinite(scale)):
        raise ConfigError(f"depth_scale={depth_scale!r}: must be a positive number (units/m)")
    out = Path(folder)
    if out.exists() and (not out.is_dir() or _evidence(out)):
        raise ConfigError(
            f"{out} already holds a sequence or is a file; choose an empty or new folder"
        )
    out.mkdir(parents=True, exist_ok=True)
    frames = list(frames)
    intr, rgb = _check_frames(frames, format)
    writer = {"tum": _write_tum, "frames": _write_frames, "redwood": _write_redwood}[format]
    writer(out, frames, intr, rgb, scale)
    log.info("wrote %d frames to %s (%s, %g units/m)", len(frames), out, format, scale)
    return out
