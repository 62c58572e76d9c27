"""Camera geometry: pinhole intrinsics with distortion, RGB-D frames, back-projection, poses.

Conventions (see the README): OpenCV camera axes (x right, y down, z forward), SI units,
depth maps ``(H, W) float32`` metres with 0 marking invalid pixels, poses as 4x4
``T_world_cam`` (camera-to-world) matrices.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from labkit.errors import ConfigError
from labkit.poses import _check_pose, apply

__all__ = [
    "Intrinsics",
    "Frame",
    "REALSENSE_PRESETS",
    "realsense_preset",
    "pixel_rays",
    "backproject",
    "to_pointcloud",
    "project",
    "left_handed_to_opencv",
]


# --------------------------------------------------------------------------------------------
# Intrinsics
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics with OpenCV distortion coefficients.

    Parameters
    ----------
    width, height : int, pixels
        Image size the intrinsics belong to.
    fx, fy : float, pixels
        Focal lengths; both must be positive (OpenCV convention: y down). A dataset with a
        negative ``fy`` (ICL-NUIM, POV-Ray) is left-handed: convert it with
        :func:`left_handed_to_opencv`.
    cx, cy : float, pixels
        Principal point (pixel centres at integer coordinates, as OpenCV).
    dist : (K,) float, optional
        OpenCV distortion coefficients ``k1 k2 p1 p2 [k3 [k4 k5 k6 ...]]``; zeros when absent.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            value = getattr(self, name)
            if int(value) != value or value <= 0:
                raise ConfigError(f"Intrinsics.{name}={value!r}: must be a positive integer")
            object.__setattr__(self, name, int(value))
        for name in ("fx", "fy", "cx", "cy"):
            value = float(getattr(self, name))
            if not math.isfinite(value):
                raise ConfigError(f"Intrinsics.{name}={value!r}: must be finite")
            object.__setattr__(self, name, value)
        if self.fx <= 0:
            raise ConfigError(f"Intrinsics.fx={self.fx}: must be positive")
        if self.fy <= 0:
            raise ConfigError(
                f"Intrinsics.fy={self.fy}: a negative fy means a left-handed camera "
                "(y up, as ICL-NUIM/POV-Ray); convert with "
                "labkit.camera.left_handed_to_opencv(intrinsics_matrix, poses) first"
            )
        dist = tuple(float(d) for d in np.asarray(self.dist, dtype=float).ravel())
        if len(dist) not in (4, 5, 8, 12, 14):
            raise ConfigError(
                f"Intrinsics.dist has {len(dist)} coefficients: OpenCV takes 4, 5, 8, 12 or 14"
            )
        object.__setattr__(self, "dist", dist)

    # ---- conversions -------------------------------------------------------------------

    @property
    def K(self) -> np.ndarray:
        """(3, 3) float64 camera matrix."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` in pixels."""
        return (self.width, self.height)

    @property
    def has_distortion(self) -> bool:
        return any(d != 0.0 for d in self.dist)

    @property
    def hfov_deg(self) -> float:
        """Horizontal field of view of the undistorted pinhole, degrees."""
        return math.degrees(2.0 * math.atan(0.5 * self.width / self.fx))

    @property
    def vfov_deg(self) -> float:
        """Vertical field of view of the undistorted pinhole, degrees."""
        return math.degrees(2.0 * math.atan(0.5 * self.height / self.fy))

    @classmethod
    def from_opencv(
        cls, mtx: np.ndarray, dist: Sequence[float] | np.ndarray | None, width: int, height: int
    ) -> Intrinsics:
        """From an OpenCV ``mtx`` (3x3) and ``dist`` pair, as ``cv2.calibrateCamera`` returns."""
        mtx = np.asarray(mtx, dtype=np.float64)
        if mtx.shape != (3, 3):
            raise ConfigError(f"mtx has shape {mtx.shape}: expected (3, 3)")
        if abs(mtx[0, 1]) > 1e-9 or abs(mtx[2, 2] - 1.0) > 1e-9:
            raise ConfigError("mtx must be [[fx,0,cx],[0,fy,cy],[0,0,1]] (no skew)")
        dist_t = (0.0,) * 5 if dist is None else tuple(np.asarray(dist, dtype=float).ravel())
        return cls(width, height, mtx[0, 0], mtx[1, 1], mtx[0, 2], mtx[1, 2], dist_t)

    def to_opencv(self) -> tuple[np.ndarray, np.ndarray]:
        """``(mtx (3,3) float64, dist (1,K) float64)`` for OpenCV functions."""
        return self.K, np.asarray(self.dist, dtype=np.float64).reshape(1, -1)

    @classmethod
    def from_open3d(cls, intr: Any) -> Intrinsics:
        """From an ``open3d.camera.PinholeCameraIntrinsic`` (which has no distortion)."""
        fx, fy = intr.get_focal_length()
        cx, cy = intr.get_principal_point()
        return cls(intr.width, intr.height, fx, fy, cx, cy)

    def to_open3d(self) -> Any:
        """``open3d.camera.PinholeCameraIntrinsic`` (distortion is dropped; undistort first)."""
        import open3d as o3d

        return o3d.camera.PinholeCameraIntrinsic(
            self.width, self.height, self.fx, self.fy, self.cx, self.cy
        )

    def scaled(self, width: int, height: int) -> Intrinsics:
        """The same camera resampled to ``width x height`` (pure scaling, no crop).

        Pixel centres map as ``u' = (u + 0.5) * sx - 0.5``, so the principal point moves
        accordingly; distortion coefficients are dimensionless and unchanged.
        """
        sx, sy = width / self.width, height / self.height
        return dataclasses.replace(
            self,
            width=width,
            height=height,
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=(self.cx + 0.5) * sx - 0.5,
            cy=(self.cy + 0.5) * sy - 0.5,
        )

    def undistorted(self) -> Intrinsics:
        """The same pinhole with zero distortion."""
        return dataclasses.replace(self, dist=(0.0,) * 5)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self) | {"dist": list(self.dist)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Intrinsics:
        return cls(**{**d, "dist": tuple(d.get("dist", (0.0,) * 5))})


# RealSense presets. Colour 640x480 values are those of the D435 in the shared sample
# recording; the D415 values are those of the study's error script; the rest follow from the
# datasheet fields of view (depth 87 x 58 deg for D435/D435i, 65 x 40 deg for D415, colour
# 69 x 42 deg) for the sensor mode librealsense uses at that resolution. Nominal values:
# a live camera's own stream profiles (labkit.devices.realsense) always take precedence.
REALSENSE_PRESETS: dict[tuple[str, str, int, int], Intrinsics] = {}


def _add_preset(
    model: str, stream: str, w: int, h: int, fx: float, fy: float, cx: float, cy: float
):
    REALSENSE_PRESETS[(model, stream, w, h)] = Intrinsics(w, h, fx, fy, cx, cy)


for _m in ("D435", "D435i"):
    _add_preset(_m, "color", 640, 480, 613.204, 613.419, 319.939, 239.183)
    _add_preset(_m, "color", 848, 480, 609.9, 610.1, 423.9, 239.2)
    _add_preset(_m, "depth", 640, 480, 390.431, 390.431, 319.5, 239.5)
    _add_preset(_m, "depth", 848, 480, 424.0, 424.0, 423.5, 239.5)
_add_preset("D415", "color", 640, 480, 582.62, 582.69, 313.04, 238.44)
_add_preset("D415", "color", 848, 480, 611.0, 611.0, 423.5, 239.5)
_add_preset("D415", "depth", 640, 480, 582.62, 582.69, 313.04, 238.44)
_add_preset("D415", "depth", 848, 480, 611.0, 611.0, 423.5, 239.5)


def realsense_preset(
    model: str = "D435i", stream: str = "depth", width: int = 640, height: int = 480
) -> Intrinsics:
    """Nominal intrinsics of a RealSense stream.

    Parameters
    ----------
    model : {"D415", "D435", "D435i"}
    stream : {"color", "depth"}
    width, height : {(640, 480), (848, 480)}
    """
    key = (model, stream, int(width), int(height))
    if key not in REALSENSE_PRESETS:
        known = sorted({f"{m}/{s}/{w}x{h}" for (m, s, w, h) in REALSENSE_PRESETS})
        raise ConfigError(f"no RealSense preset {model}/{stream}/{width}x{height}; known: {known}")
    return REALSENSE_PRESETS[key]


# --------------------------------------------------------------------------------------------
# Frames
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass
class Frame:
    """One RGB-D frame.

    Attributes
    ----------
    rgb : (H, W, 3) uint8 or None
        Colour, registered to the depth map (same pixel grid).
    depth : (H, W) float32, metres, 0 = invalid
    intrinsics : Intrinsics
        Of the (shared) pixel grid.
    T_world_cam : (4, 4) float64
        Camera-to-world pose (what the rig believes; ground truth lives elsewhere).
    timestamp : float, seconds
    meta : dict
        Free-form extras (device serial, servo angle, ...); JSON-serialisable values.
    """

    rgb: np.ndarray | None
    depth: np.ndarray
    intrinsics: Intrinsics
    T_world_cam: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(4))
    timestamp: float = 0.0
    meta: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        depth = np.asarray(self.depth)
        if depth.ndim != 2:
            raise ConfigError(f"Frame.depth has shape {depth.shape}: expected (H, W)")
        if depth.shape != (self.intrinsics.height, self.intrinsics.width):
            raise ConfigError(
                f"Frame.depth is {depth.shape[1]}x{depth.shape[0]} but the intrinsics are "
                f"{self.intrinsics.width}x{self.intrinsics.height}: scale the intrinsics with "
                "Intrinsics.scaled() or resize the depth"
            )
        depth = depth.astype(np.float32, copy=False)
        if not np.all(np.isfinite(depth)):
            raise ConfigError("Frame.depth has NaN/inf: labkit marks invalid depth with 0")
        if np.any(depth < 0):
            raise ConfigError("Frame.depth has negative values: depth is metres >= 0")
        self.depth = depth
        if self.rgb is not None:
            rgb = np.asarray(self.rgb)
            if rgb.shape != depth.shape + (3,) or rgb.dtype != np.uint8:
                raise ConfigError(
                    f"Frame.rgb is {rgb.dtype} {rgb.shape}: expected uint8 {depth.shape + (3,)}"
                )
            self.rgb = rgb
        T = np.asarray(self.T_world_cam, dtype=np.float64)
        _check_pose(T, "Frame.T_world_cam")
        self.T_world_cam = T

    def points(self, *, world: bool = True, stride: int = 1, depth_max_m: float | None = None):
        """Back-projected valid points ``(N, 3)`` and colours ``(N, 3)`` uint8 (or None)."""
        pts, cols, _ = backproject(
            self.depth, self.intrinsics, self.rgb, stride=stride, depth_max_m=depth_max_m
        )
        if world:
            pts = apply(self.T_world_cam, pts)
        return pts, cols

    def to_pointcloud(
        self, *, world: bool = True, stride: int = 1, depth_max_m: float | None = None
    ):
        """Open3D point cloud of the valid pixels, in the world frame by default."""
        return to_pointcloud(
            self.depth,
            self.intrinsics,
            self.rgb,
            self.T_world_cam if world else None,
            stride=stride,
            depth_max_m=depth_max_m,
        )


# --------------------------------------------------------------------------------------------
# Back-projection and projection
# --------------------------------------------------------------------------------------------


def pixel_rays(intrinsics: Intrinsics, stride: int = 1) -> np.ndarray:
    """Normalised image coordinates of every pixel centre.

    Cached per ``(intrinsics, stride)``: undistorting every pixel is done once per camera,
    not once per frame.

    Returns
    -------
    (H', W', 2) float64, read-only
        ``(x/z, y/z)`` of the ray through each pixel (distortion removed when the intrinsics
        have any), for rows and columns ``0, stride, 2*stride, ...``.
    """
    return _pixel_rays(intrinsics, int(stride))


@functools.lru_cache(maxsize=16)
def _pixel_rays(intrinsics: Intrinsics, stride: int) -> np.ndarray:
    rays = _compute_pixel_rays(intrinsics, stride)
    rays.setflags(write=False)
    return rays


def _compute_pixel_rays(intrinsics: Intrinsics, stride: int) -> np.ndarray:
    us = np.arange(0, intrinsics.width, stride, dtype=np.float64)
    vs = np.arange(0, intrinsics.height, stride, dtype=np.float64)
    uu, vv = np.meshgrid(us, vs)
    if intrinsics.has_distortion:
        import cv2

        mtx, dist = intrinsics.to_opencv()
        pix = np.stack([uu.ravel(), vv.ravel()], axis=1).reshape(-1, 1, 2)
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)
        norm = cv2.undistortPoints(pix, mtx, dist, None, np.eye(3), np.eye(3), criteria)
        return norm.reshape(uu.shape + (2,))
    x = (uu - intrinsics.cx) / intrinsics.fx
    y = (vv - intrinsics.cy) / intrinsics.fy
    return np.stack([x, y], axis=-1)


def backproject(
    depth: np.ndarray,
    intrinsics: Intrinsics,
    rgb: np.ndarray | None = None,
    *,
    stride: int = 1,
    depth_min_m: float = 0.0,
    depth_max_m: float | None = None,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Back-project a depth map to camera-frame points.

    Parameters
    ----------
    depth : (H, W) float, metres, 0 = invalid
        Z-depth (distance along the optical axis), as RealSense, TUM and Redwood store it.
    intrinsics : Intrinsics
    rgb : (H, W, 3) uint8, optional
    stride : int
        Use every ``stride``-th row and column.
    depth_min_m, depth_max_m : float, metres
        Keep ``depth_min_m < z <= depth_max_m`` (``depth_max_m=None``: no upper limit).

    Returns
    -------
    points : (N, 3) float64, metres, camera frame
    colors : (N, 3) uint8 or None
    pixels : (N, 2) int64
        ``(u, v)`` column and row of each point.
    """
    depth = np.asarray(depth)
    if depth.shape != (intrinsics.height, intrinsics.width):
        raise ConfigError(
            f"depth is {depth.shape[1]}x{depth.shape[0]}, intrinsics "
            f"{intrinsics.width}x{intrinsics.height}: use Intrinsics.scaled()"
        )
    if stride < 1:
        raise ConfigError(f"stride={stride}: must be >= 1")
    rays = pixel_rays(intrinsics, stride)
    z = depth[::stride, ::stride].astype(np.float64)
    valid = np.isfinite(z) & (z > depth_min_m)
    if depth_max_m is not None:
        valid &= z <= depth_max_m
    vv, uu = np.nonzero(valid)
    zz = z[vv, uu]
    pts = np.empty((zz.size, 3), dtype=np.float64)
    pts[:, 0] = rays[vv, uu, 0] * zz
    pts[:, 1] = rays[vv, uu, 1] * zz
    pts[:, 2] = zz
    cols = None
    if rgb is not None:
        cols = np.asarray(rgb)[::stride, ::stride][vv, uu]
    pixels = np.stack([uu * stride, vv * stride], axis=1).astype(np.int64)
    return pts, cols, pixels


def to_pointcloud(
    depth: np.ndarray,
    intrinsics: Intrinsics,
    rgb: np.ndarray | None = None,
    T_world_cam: np.ndarray | None = None,
    *,
    stride: int = 1,
    depth_max_m: float | None = None,
):
    """Open3D point cloud (colours in [0, 1] when ``rgb`` is given), optionally world frame."""
    import open3d as o3d

    pts, cols, _ = backproject(depth, intrinsics, rgb, stride=stride, depth_max_m=depth_max_m)
    if T_world_cam is not None:
        pts = apply(T_world_cam, pts)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    if cols is not None:
        pcd.colors = o3d.utility.Vector3dVector(cols.astype(np.float64) / 255.0)
    return pcd


def project(points_cam: np.ndarray, intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Project camera-frame points to pixels.

    Parameters
    ----------
    points_cam : (N, 3) float, metres, camera frame

    Returns
    -------
    uv : (N, 2) float64, pixels (NaN for points with z <= 0)
    z : (N,) float64, metres
    """
    p = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
    z = p[:, 2].copy()
    uv = np.full((p.shape[0], 2), np.nan)
    front = z > 0
    if intrinsics.has_distortion:
        import cv2

        mtx, dist = intrinsics.to_opencv()
        if np.any(front):
            img, _ = cv2.projectPoints(p[front], np.zeros(3), np.zeros(3), mtx, dist)
            uv[front] = img.reshape(-1, 2)
    else:
        uv[front, 0] = intrinsics.fx * p[front, 0] / z[front] + intrinsics.cx
        uv[front, 1] = intrinsics.fy * p[front, 1] / z[front] + intrinsics.cy
    return uv, z


def left_handed_to_opencv(
    K: np.ndarray, poses: Sequence[np.ndarray] | np.ndarray, width: int, height: int
) -> tuple[Intrinsics, np.ndarray]:
    """Convert a left-handed camera (negative ``fy``: y up, as ICL-NUIM/POV-Ray) to OpenCV.

    The left-handed world is mirrored in its y axis (``F = diag(1, -1, 1)``), which makes both
    the camera and the world frame right-handed: the camera gets ``|fy|`` (y down) and each
    pose becomes ``F T F``. Point clouds come out identical up to that mirror, and every
    rotation is proper.

    Returns
    -------
    intrinsics : Intrinsics with positive fy
    poses : (N, 4, 4) float64 right-handed camera-to-world poses
    """
    K = np.asarray(K, dtype=np.float64)
    if K[1, 1] >= 0:
        raise ConfigError("left_handed_to_opencv: fy is already positive; nothing to convert")
    F = np.diag([1.0, -1.0, 1.0, 1.0])
    Ts = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    out = np.einsum("ij,njk,kl->nil", F, Ts, F)
    intr = Intrinsics(width, height, K[0, 0], -K[1, 1], K[0, 2], K[1, 2])
    return intr, out
