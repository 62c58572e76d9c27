"""Rigid poses: checks and repair of nearly-rigid rotations, composition, inversion, look-at,
elementary rotations, yaw."""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence

import numpy as np

from labkit.errors import ConfigError, LabkitWarning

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
            "labkit.poses.orthonormalize_pose(T)"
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
    out[:3, :3] = _nearest_rotations(out[None, :3, :3])[0]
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
