"""Depth images (16-bit PNG/TIFF, an explicit scale) and colour images."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from labkit.atomic import atomic_path
from labkit.errors import (
    ConfigError,
    DataFormatError,
)
from labkit.io._common import PLAUSIBLE_MEDIAN_M, PathLike, _need_file

# --------------------------------------------------------------------------------------------
# Depth and colour images
# --------------------------------------------------------------------------------------------


def _convention_hint(raw_median: float) -> str:
    hints = []
    for name, scale in (
        ("RealSense/Redwood (1000 per metre)", 1000.0),
        ("TUM/ICL-NUIM (5000 per metre)", 5000.0),
    ):
        m = raw_median / scale
        if PLAUSIBLE_MEDIAN_M[0] <= m <= PLAUSIBLE_MEDIAN_M[1]:
            hints.append(f"{name} gives a median of {m:.2f} m")
    return "; ".join(hints) if hints else "no known convention gives a plausible indoor depth"


def _imread(p: Path) -> np.ndarray | None:
    """``cv2.imread(p, IMREAD_UNCHANGED)``; OpenCV's own exceptions become DataFormatError."""
    import cv2

    try:
        return cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:
        raise DataFormatError(f"{p}: OpenCV cannot decode it ({exc}). Fix: restore it") from exc


def read_depth(
    path: PathLike,
    depth_scale: float | None = None,
    *,
    check_plausible: bool = True,
    plausible_median_m: tuple[float, float] = PLAUSIBLE_MEDIAN_M,
    invalid_values: Sequence[float] = (),
) -> np.ndarray:
    """Read a 16-bit depth image (PNG or TIFF) as metres.

    Parameters
    ----------
    path : path of a single-channel 16-bit image (or a 32-bit integer / float TIFF)
    depth_scale : float, units per metre
        Required: 1000 for RealSense/Redwood/Kinect-mm, 5000 for TUM and ICL-NUIM
        (``labkit.io.DEPTH_SCALES``). There is no default, because guessing silently gives
        a depth five times wrong.
    check_plausible : bool
        Refuse a result whose median valid depth lies outside ``plausible_median_m``
        (indoor scenes), naming the convention the values look like. Pass ``False`` to
        read an unusual scene anyway.
    plausible_median_m : (float, float), metres
    invalid_values : sequence of raw values
        Sentinels that mark "no depth" besides 0, for example ``(65535,)`` in 7-Scenes and
        3DMatch. They become 0 and do not count in the plausibility median.

    Returns
    -------
    depth : (H, W) float32, metres, 0 = invalid
        Never NaN or inf: non-finite and negative raw values (float TIFFs) are invalid (0).
    """

    p = _need_file(path)
    raw = _imread(p)
    if raw is None:
        raise DataFormatError(f"{p}: not an image OpenCV can read")
    if raw.ndim != 2 or raw.dtype not in (np.uint16, np.uint32, np.int32, np.float32, np.float64):
        raise DataFormatError(
            f"{p}: a depth image must be single-channel 16-bit, got {raw.dtype} shape {raw.shape}"
        )
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(raw) & (raw > 0)
    for v in invalid_values:
        valid &= raw != v
    raw_median = float(np.median(raw[valid])) if np.any(valid) else 0.0
    if depth_scale is None:
        raise ConfigError(
            f"{p}: depth_scale is required (units per metre): give --depth-scale 1000 "
            f"(depth_scale=1000 in Python) for RealSense/Redwood or --depth-scale 5000 "
            f"(depth_scale=5000) for TUM/ICL-NUIM. Here: "
            f"{_convention_hint(raw_median)}"
        )
    if not (depth_scale > 0 and np.isfinite(depth_scale)):
        raise ConfigError(
            f"depth_scale={depth_scale!r}: must be a positive number (units per metre)"
        )
    with np.errstate(invalid="ignore", over="ignore"):
        depth = raw.astype(np.float32) / np.float32(depth_scale)
    depth[~(valid & np.isfinite(depth))] = 0.0  # float TIFFs: no inf/NaN/negative leaves here
    if check_plausible and np.any(valid):
        median = raw_median / depth_scale
        lo, hi = plausible_median_m
        if not lo <= median <= hi:
            sentinel = ""
            if raw.dtype == np.uint16 and np.any(raw[valid] == 65535):
                sentinel = (
                    " Some pixels are 65535, which 7-Scenes/3DMatch use for 'no depth': pass "
                    "invalid_values=(65535,)."
                )
            raise DataFormatError(
                f"{p}: with depth_scale={depth_scale:g} the median valid depth is {median:.2f} m, "
                f"implausible indoors ({lo}-{hi} m). {_convention_hint(raw_median)}. "
                "Pass the right depth_scale, or check_plausible=False to override." + sentinel
            )
    return depth


def write_depth_png(path: PathLike, depth_m: np.ndarray, depth_scale: float = 1000.0) -> Path:
    """Write a depth map (metres, 0 = invalid) as a 16-bit PNG with ``depth_scale`` units/m.

    Values are rounded to the nearest unit; a depth that does not fit in 16 bits raises.
    """
    import cv2

    raw = _depth_raw(depth_m, depth_scale)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(p) as tmp:
        if not cv2.imwrite(str(tmp), raw):
            raise DataFormatError(f"{p}: OpenCV could not write a 16-bit PNG there")
    return p


def _depth_raw(depth_m: np.ndarray, depth_scale: float) -> np.ndarray:
    """Depth in metres as uint16 units (checked: 2-D, finite, >= 0, fits 16 bits)."""
    d = np.asarray(depth_m, dtype=np.float64)
    if d.ndim != 2:
        raise ConfigError(f"depth_m has shape {d.shape}: expected (H, W)")
    if not np.all(np.isfinite(d)) or np.any(d < 0):
        raise ConfigError("depth_m must be finite and >= 0 (0 marks invalid)")
    raw = np.rint(d * depth_scale)
    if raw.max(initial=0) > 65535:
        raise ConfigError(
            f"depth up to {d.max():.2f} m does not fit 16 bits at depth_scale={depth_scale:g} "
            f"(max {65535 / depth_scale:.2f} m): use a smaller depth_scale"
        )
    return raw.astype(np.uint16)


def read_color(path: PathLike) -> np.ndarray:
    """Read a colour image as ``(H, W, 3) uint8`` RGB (16-bit images are scaled down)."""
    import cv2

    p = _need_file(path)
    img = _imread(p)
    if img is None:
        raise DataFormatError(f"{p}: not an image OpenCV can read")
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    if img.dtype != np.uint8:
        raise DataFormatError(f"{p}: colour image of type {img.dtype}, expected 8 or 16 bit")
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] in (3, 4))):
        raise DataFormatError(
            f"{p}: a colour image has 1, 3 or 4 channels, got shape {img.shape}"
        )
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    else:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return np.ascontiguousarray(img)


def write_color(path: PathLike, rgb: np.ndarray) -> Path:
    """Write ``(H, W, 3) uint8`` RGB (PNG is lossless; JPEG by extension)."""
    import cv2

    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ConfigError(f"rgb is {rgb.dtype} {rgb.shape}: expected uint8 (H, W, 3)")
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(p) as tmp:
        if not cv2.imwrite(str(tmp), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
            raise DataFormatError(f"{p}: OpenCV could not write an image there")
    return p
