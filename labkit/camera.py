"""Camera geometry: pinhole intrinsics with distortion, RGB-D frames, back-projection, poses.

Conventions (see the README): OpenCV camera axes (x right, y down, z forward), SI units,
depth maps ``(H, W) float32`` metres with 0 marking invalid pixels, poses as 4x4
``T_world_cam`` (camera-to-world) matrices.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np

from labkit.errors import ConfigError, LabkitWarning

__all__ = [
    "Intrinsics",
    "Frame",
    "REALSENSE_PRESETS",
    "realsense_preset",
    "pixel_rays",
    "backproject",
    "to_pointcloud",
    "project",
    "make_pose",
    "compose",
    "invert",
    "nearest_rigid",
    "look_at",
    "rotation",
    "rot_x",
    "rot_y",
    "rot_z",
    "yaw_of",
    "apply",
    "left_handed_to_opencv",
    "orthonormalize_pose",
    "orthonormalize_poses",
    "rotation_deviation",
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


# --------------------------------------------------------------------------------------------
# Poses
# --------------------------------------------------------------------------------------------


#: Tolerance of :class:`Frame` on ``max |R R^T - I|`` (strict: repair with orthonormalize_pose).
POSE_TOLERANCE = 1e-5
#: Deviation below which a pose counts as exactly orthonormal (float64 round-off).
_EXACT_DEVIATION = 1e-9
#: Tolerance on the last row ``[0, 0, 0, 1]`` of a pose that orthonormalize_pose accepts.
_LAST_ROW_TOL = 1e-6


def rotation_deviation(T: np.ndarray) -> np.ndarray:
    """Orthonormality error of the rotation block(s): ``max |R R^T - I|``.

    Parameters
    ----------
    T : (4, 4) or (N, 4, 4) or (3, 3) or (N, 3, 3) float

    Returns
    -------
    float64 scalar array, or (N,) float64: dimensionless
    """
    a = np.asarray(T, dtype=np.float64)
    R = a[..., :3, :3]
    RRt = R @ np.swapaxes(R, -1, -2)
    return np.abs(RRt - np.eye(3)).max(axis=(-2, -1))


def _check_pose(T: np.ndarray, name: str) -> None:
    if T.shape != (4, 4):
        raise ConfigError(f"{name} has shape {T.shape}: expected (4, 4)")
    if not np.all(np.isfinite(T)):
        raise ConfigError(f"{name} has NaN/inf entries: a pose must be finite")
    if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-9):
        raise ConfigError(f"{name}: last row must be [0, 0, 0, 1], got {T[3].tolist()}")
    R = T[:3, :3]
    dev = float(rotation_deviation(T))
    det = float(np.linalg.det(R))
    if det <= 0:
        raise ConfigError(
            f"{name}: the rotation block has det {det:.6g}, a reflection, not a rotation. Fix: "
            "check the source's handedness (a left-handed camera with negative fy converts "
            "with labkit.camera.left_handed_to_opencv)"
        )
    if dev > POSE_TOLERANCE:
        raise ConfigError(
            f"{name}: the rotation block is not orthonormal: max |R R^T - I| = {dev:.3g} "
            f"(tolerance {POSE_TOLERANCE:g}). Fix: project it with "
            "labkit.camera.orthonormalize_pose(T)"
        )


def _pose_problems(Ts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per pose of ``(N, 4, 4)``: finite and last-row ok, det of R, rotation deviation."""
    finite = np.all(np.isfinite(Ts), axis=(1, 2))
    safe = np.where(finite[:, None, None], Ts, np.eye(4))
    row_ok = finite & np.all(np.abs(safe[:, 3] - [0, 0, 0, 1]) <= _LAST_ROW_TOL, axis=1)
    det = np.linalg.det(safe[:, :3, :3])
    return row_ok, det, rotation_deviation(safe)


def _nearest_rotations(R: np.ndarray) -> np.ndarray:
    """(N, 3, 3) nearest proper rotations (Frobenius norm) by SVD: ``U diag(1, 1, d) V^T``."""
    U, _, Vt = np.linalg.svd(R)
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.tile(np.eye(3), (len(R), 1, 1))
    D[:, 2, 2] = d
    return U @ D @ Vt


def _orthonormalize(
    Ts: np.ndarray, name: str, max_deviation: float, labels: Sequence[str] | None
) -> tuple[np.ndarray, int, float]:
    """Checked, projected copy of ``(N, 4, 4)`` poses; the count projected; their max deviation."""
    a = np.array(Ts, dtype=np.float64)
    if a.ndim != 3 or a.shape[1:] != (4, 4):
        raise ConfigError(f"{name}: poses have shape {a.shape}; expected (N, 4, 4)")
    if not (max_deviation >= 0 and math.isfinite(max_deviation)):
        raise ConfigError(f"max_deviation={max_deviation!r}: must be a number >= 0")

    def label(i: int) -> str:
        return f"{name} ({labels[i]})" if labels is not None else f"{name}[{i}]"

    row_ok, det, dev = _pose_problems(a)
    for i in np.flatnonzero(~row_ok)[:1]:
        raise ConfigError(
            f"{label(i)}: not a rigid pose (NaN/inf, or last row {a[i, 3].tolist()} is not "
            "[0, 0, 0, 1]). Fix: correct or drop that pose"
        )
    for i in np.flatnonzero(det <= 0)[:1]:
        raise ConfigError(
            f"{label(i)}: the rotation block has det {det[i]:.6g}, a reflection. Fix: check "
            "the source's handedness (labkit.camera.left_handed_to_opencv for negative fy)"
        )
    bad = np.flatnonzero(dev > max_deviation)
    if bad.size:
        i = int(bad[np.argmax(dev[bad])])
        raise ConfigError(
            f"{label(i)}: the rotation block deviates from a rotation by max |R R^T - I| = "
            f"{dev[i]:.3g} (> max_deviation={max_deviation:g}; {bad.size} of {len(a)} poses). "
            "That is more than lost digits: check the file's convention (4x4 camera-to-world, "
            "row-major), or raise max_deviation to project it anyway"
        )
    fix = dev >= _EXACT_DEVIATION
    if np.any(fix):
        a[fix, :3, :3] = _nearest_rotations(a[fix, :3, :3])
    a[:, 3] = [0.0, 0.0, 0.0, 1.0]
    return a, int(fix.sum()), float(dev[fix].max()) if np.any(fix) else 0.0


def orthonormalize_poses(
    Ts: np.ndarray,
    *,
    name: str = "poses",
    max_deviation: float = 1e-2,
    labels: Sequence[str] | None = None,
) -> np.ndarray:
    """Project the rotation blocks of nearly-rigid poses onto the nearest rotations.

    Text files store poses with a few digits, so their rotation blocks are orthonormal only
    to about 1e-6 .. 1e-4, which :class:`Frame` (tolerance 1e-5) refuses. Poses within
    ``max_deviation`` are repaired (SVD projection, det +1) and **one**
    :class:`~labkit.errors.LabkitWarning` for the whole array states how many were projected
    and the largest deviation; poses further off are refused, since they are not rotations
    that lost digits but something else.

    Parameters
    ----------
    Ts : (N, 4, 4) float
        Camera-to-world poses.
    name : str
        What the poses are (a file or folder), for the messages.
    max_deviation : float, dimensionless
        Largest ``max |R R^T - I|`` that is repaired.
    labels : sequence of N str, optional
        Per-pose names (file names) for the error message.

    Returns
    -------
    (N, 4, 4) float64
        A copy: poses whose deviation is below 1e-9 unchanged, the others with the projected
        rotation (translation unchanged); every last row exactly ``[0, 0, 0, 1]``.

    Raises
    ------
    ConfigError
        A pose with NaN/inf, a last row other than ``[0, 0, 0, 1]`` (within 1e-6), a
        reflection (det <= 0) or a deviation above ``max_deviation`` (stated in the message).
    """
    out, n_fixed, dev = _orthonormalize(Ts, name, max_deviation, labels)
    if n_fixed:
        warnings.warn(
            f"{name}: projected {n_fixed} of {len(out)} poses onto the nearest rotation "
            f"(max |R R^T - I| = {dev:.3g}, within max_deviation={max_deviation:g})",
            LabkitWarning,
            stacklevel=2,
        )
    return out


def orthonormalize_pose(
    T: np.ndarray, *, name: str = "pose", max_deviation: float = 1e-2
) -> np.ndarray:
    """Project the rotation block of a nearly-rigid pose onto the nearest rotation.

    Parameters
    ----------
    T : (4, 4) float
        A camera-to-world pose whose rotation block is orthonormal only approximately (a
        pose written with few digits).
    name : str
        What the pose is (a file, a parameter), for the messages.
    max_deviation : float, dimensionless
        Largest ``max |R R^T - I|`` that is repaired, with a
        :class:`~labkit.errors.LabkitWarning` stating the deviation; anything larger raises.

    Returns
    -------
    (4, 4) float64
        ``T`` itself (a float64 copy) when its deviation is below 1e-9, else ``T`` with the
        rotation ``U V^T`` of the SVD ``R = U S V^T`` (det +1) and the translation unchanged.

    Raises
    ------
    ConfigError
        Not (4, 4), NaN/inf, last row not ``[0, 0, 0, 1]`` within 1e-6, det <= 0, or a
        deviation above ``max_deviation`` (the message states the deviation).
    """
    a = np.asarray(T, dtype=np.float64)
    if a.shape != (4, 4):
        raise ConfigError(f"{name} has shape {a.shape}: expected (4, 4)")
    out, n_fixed, dev = _orthonormalize(a[None], name, max_deviation, None)
    if n_fixed:
        warnings.warn(
            f"{name}: projected onto the nearest rotation (max |R R^T - I| = {dev:.3g}, "
            f"within max_deviation={max_deviation:g})",
            LabkitWarning,
            stacklevel=2,
        )
    return out[0]


def make_pose(
    R: np.ndarray | None = None, t: Sequence[float] | np.ndarray | None = None
) -> np.ndarray:
    """4x4 rigid transform from a rotation (3x3) and a translation (3,)."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = np.asarray(t, dtype=np.float64).ravel()
    return T


def compose(*Ts: np.ndarray) -> np.ndarray:
    """Product ``Ts[0] @ Ts[1] @ ...`` (``T_a_c = compose(T_a_b, T_b_c)``)."""
    out = np.eye(4)
    for T in Ts:
        out = out @ np.asarray(T, dtype=np.float64)
    return out


def look_at(
    eye: Sequence[float] | np.ndarray,
    target: Sequence[float] | np.ndarray,
    up: Sequence[float] | np.ndarray = (0.0, 0.0, 1.0),
) -> np.ndarray:
    """``T_world_cam`` of an OpenCV camera at ``eye`` whose optical axis (z) passes through
    ``target``, with zero roll about ``up``: the camera's x axis (right) is ``z x up``,
    normalised, so perpendicular to ``up`` (horizontal for the default world z up, the
    convention of :mod:`labkit.rig`'s zero-roll cameras), and y (down) is ``z x x``.

    The one look-at of labkit (``labkit.sim.look_at`` and ``labkit.rig.look_at`` are this
    function).

    Parameters
    ----------
    eye, target : (3,) float, metres, world frame
    up : (3,) float, world up (default +z)

    Returns
    -------
    (4, 4) float64 ``T_world_cam``

    Raises
    ------
    ConfigError
        When ``eye`` and ``target`` coincide, or the viewing direction is parallel to ``up``
        (straight up or down for the default ``up``: the roll is undefined).
    """
    eye, target, up = (np.asarray(v, dtype=np.float64).ravel() for v in (eye, target, up))
    z = target - eye
    if np.linalg.norm(z) == 0:
        raise ConfigError("look_at: eye and target coincide")
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise ConfigError("look_at: viewing direction is parallel to up; pass another up")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_pose(np.stack([x, y, z], axis=1), eye)


def nearest_rigid(T: np.ndarray) -> np.ndarray:
    """``T`` with its rotation block replaced by the nearest rotation (SVD, det +1).

    Tracking composes each pose from the last one and the odometry's
    increment, which starts from ``invert(T_ref) @ T_pred``; ``invert`` transposes the
    rotation, so a rotation that is orthonormal only to rounding comes back with its error
    roughly tripled, frame after frame: on 7-Scenes redkitchen ``max |R R^T - I|`` grew from
    4e-15 to 0.1 in 30 frames and the tracker, rendering the model from a sheared camera,
    slid 20 cm in three frames. Projecting every tracked pose keeps it at rounding.
    """
    out = np.array(T, dtype=np.float64, copy=True)
    U, _, Vt = np.linalg.svd(out[:3, :3])
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    out[:3, :3] = R
    out[3] = (0.0, 0.0, 0.0, 1.0)
    return out


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform (exact: uses the transpose of the rotation)."""
    T = np.asarray(T, dtype=np.float64)
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def rotation(axis: Sequence[float] | np.ndarray, angle_rad: float) -> np.ndarray:
    """3x3 rotation by ``angle_rad`` (right-hand rule) about ``axis`` (Rodrigues)."""
    a = np.asarray(axis, dtype=np.float64).ravel()
    n = np.linalg.norm(a)
    if a.shape != (3,) or n == 0:
        raise ConfigError(f"rotation axis {axis!r}: expected a non-zero 3-vector")
    a = a / n
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle_rad) * K + (1 - math.cos(angle_rad)) * (K @ K)


def rot_x(angle_rad: float) -> np.ndarray:
    return rotation((1, 0, 0), angle_rad)


def rot_y(angle_rad: float) -> np.ndarray:
    return rotation((0, 1, 0), angle_rad)


def rot_z(angle_rad: float) -> np.ndarray:
    return rotation((0, 0, 1), angle_rad)


def yaw_of(T: np.ndarray, up: Sequence[float] = (0, 0, 1)) -> float:
    """Heading (radians) about the ``up`` axis of a pose's forward (z) axis.

    For the default z-up world, yaw is the angle of the camera's optical axis projected on
    the x-y plane, measured from +x towards +y.
    """
    up_v = np.asarray(up, dtype=np.float64)
    up_v = up_v / np.linalg.norm(up_v)
    fwd = np.asarray(T, dtype=np.float64)[:3, 2]
    fwd = fwd - up_v * (fwd @ up_v)
    # an orthonormal basis (e1, e2) of the plane normal to up, right-handed with up
    e1 = np.array([1.0, 0, 0]) if abs(up_v[0]) < 0.9 else np.array([0, 1.0, 0])
    e1 = e1 - up_v * (e1 @ up_v)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up_v, e1)
    return math.atan2(fwd @ e2, fwd @ e1)


def apply(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to ``(N, 3)`` points."""
    p = np.asarray(points, dtype=np.float64)
    T = np.asarray(T, dtype=np.float64)
    return p @ T[:3, :3].T + T[:3, 3]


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
