"""Conversions between librealsense and labkit types."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from labkit.camera import Intrinsics
from labkit.devices.realsense._common import _rs
from labkit.errors import ConfigError, DataFormatError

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
