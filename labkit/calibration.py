"""Chessboard calibration (OpenCV) and the ``calibration`` experiment.

The study calibrates its colour camera with a 9x6-inner-corner chessboard and keeps
``calibration.npz`` (``mtx``, ``dist``) with a reprojection error below 0.3 px as the target.
On the simulated rig the true intrinsics and distortion are known, so the experiment also
reports how far the calibration is from the truth.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from labkit import io, plots
from labkit.camera import Intrinsics, pixel_rays, project
from labkit.errors import ConfigError
from labkit.progress import progress
from labkit.results import check_targets, load_targets
from labkit.sim import chessboard, sensor

#: this experiment's name (``labkit run calibration``, ``experiments/calibration.toml``)
EXPERIMENT = "calibration"

__all__ = [
    "CalibrationResult",
    "detect_corners",
    "calibrate_chessboard",
    "compare_to_truth",
    "distortion_difference_px",
    "plot_corners",
    "plot_per_view",
    "plot_model_error",
    "simulate_views",
    "run_experiment",
]


@dataclasses.dataclass
class CalibrationResult:
    """Outcome of a chessboard calibration.

    Attributes
    ----------
    intrinsics : Intrinsics with the fitted ``mtx`` and ``dist``
    rms_px : float, RMS reprojection error over all corners (OpenCV's return value)
    per_view_rms_px : (V,) RMS per used view
    used_views : indices of the input images in which the board was found
    corners : list of (54, 2) detected corner positions (pixels) of the used views
    rvecs, tvecs : the fitted board poses of the used views
    """

    intrinsics: Intrinsics
    rms_px: float
    per_view_rms_px: np.ndarray
    used_views: list[int]
    corners: list[np.ndarray]
    rvecs: list[np.ndarray]
    tvecs: list[np.ndarray]


def detect_corners(image: np.ndarray, pattern_size: tuple[int, int] = (9, 6)) -> np.ndarray | None:
    """Inner chessboard corners of an RGB image, refined to sub-pixel; None when not found.

    Returns
    -------
    (cols * rows, 2) float32 pixels, OpenCV's order, or None
    """
    import cv2

    gray = cv2.cvtColor(np.asarray(image), cv2.COLOR_RGB2GRAY)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(gray, pattern_size, flags=flags)
    if not found:
        return None
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
    corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), criteria)
    return corners.reshape(-1, 2)


def calibrate_chessboard(
    images: Sequence[np.ndarray],
    square_size_m: float = 0.025,
    pattern_size: tuple[int, int] = (9, 6),
    *,
    min_views: int = 10,
) -> CalibrationResult:
    """Calibrate a camera from chessboard images (5-coefficient Brown-Conrady model).

    Raises
    ------
    ConfigError when the board is found in fewer than ``min_views`` images.
    """
    import cv2

    if not images:
        raise ConfigError("calibrate_chessboard: no images given")
    h, w = np.asarray(images[0]).shape[:2]
    cols, rows = pattern_size
    obj = np.zeros((cols * rows, 3), np.float32)
    obj[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_size_m
    used, found_corners = [], []
    for i, img in enumerate(progress(images, desc="chessboard", unit="image")):
        c = detect_corners(img, pattern_size)
        if c is not None:
            used.append(i)
            found_corners.append(c)
    if len(used) < min_views:
        raise ConfigError(
            f"the {cols}x{rows} chessboard was found in {len(used)} of {len(images)} images; "
            f"calibration needs at least min_views={min_views}: add views with the whole "
            "board visible and well lit"
        )
    rms, mtx, dist, rvecs, tvecs = cv2.calibrateCamera(
        [obj] * len(used), [c.reshape(-1, 1, 2) for c in found_corners], (w, h), None, None
    )
    per_view = []
    for c, rv, tv in zip(found_corners, rvecs, tvecs, strict=True):
        proj, _ = cv2.projectPoints(obj, rv, tv, mtx, dist)
        per_view.append(float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - c) ** 2, axis=1)))))
    return CalibrationResult(
        intrinsics=Intrinsics.from_opencv(mtx, dist.ravel()[:5], w, h),
        rms_px=float(rms),
        per_view_rms_px=np.asarray(per_view),
        used_views=used,
        corners=found_corners,
        rvecs=list(rvecs),
        tvecs=list(tvecs),
    )


def distortion_difference_px(
    estimated: Intrinsics, true: Intrinsics, step_px: int = 16
) -> np.ndarray:
    """Pixel displacement between two cameras' projections of the same rays.

    Rays through a grid of the true camera's pixels are projected with the estimated
    camera; the result ``(N,)`` is the distance (pixels) to where the true camera puts them:
    the whole calibration error (focal, centre and distortion) in the image, one number per
    grid point.
    """
    rays = pixel_rays(true, step_px).reshape(-1, 2)
    pts = np.c_[rays, np.ones(len(rays))]
    uv_true, _ = project(pts, true)
    uv_est, _ = project(pts, estimated)
    return np.linalg.norm(uv_est - uv_true, axis=1)


def compare_to_truth(result: CalibrationResult, true: Intrinsics) -> dict[str, float]:
    """Relative errors (%) of fx, fy, cx, cy and the image-space error of the whole model."""
    est = result.intrinsics
    out = {
        f"{k}_rel_err_pct": 100.0 * abs(getattr(est, k) - getattr(true, k)) / abs(getattr(true, k))
        for k in ("fx", "fy", "cx", "cy")
    }
    for i, name in enumerate(("k1", "k2", "p1", "p2", "k3")):
        t = true.dist[i] if i < len(true.dist) else 0.0
        out[f"{name}_abs_err"] = float(abs(est.dist[i] - t))
        out[f"{name}_true"] = float(t)
        out[f"{name}_est"] = float(est.dist[i])
    step = 16
    diff = distortion_difference_px(est, true, step)
    out["model_err_px_mean"] = float(diff.mean())
    out["model_err_px_max"] = float(diff.max())
    # inside the image region the detected corners cover, the model is interpolated, not
    # extrapolated: the number a user can trust
    uv = np.concatenate(result.corners)
    gu, gv = np.meshgrid(np.arange(0, true.width, step), np.arange(0, true.height, step))
    inside = (
        (gu >= uv[:, 0].min())
        & (gu <= uv[:, 0].max())
        & (gv >= uv[:, 1].min())
        & (gv <= uv[:, 1].max())
    ).ravel()
    out["model_err_px_covered_mean"] = float(diff[inside].mean())
    out["model_err_px_covered_max"] = float(diff[inside].max())
    out["corner_coverage_pct"] = 100.0 * float(inside.mean())
    return out


def plot_corners(
    image: np.ndarray, corners: np.ndarray, pattern_size=(9, 6), path=None, title: str = ""
):
    """An image with its detected chessboard corners drawn (OpenCV's colouring)."""
    import cv2
    import matplotlib.pyplot as plt

    img = np.ascontiguousarray(np.asarray(image).copy())
    cv2.drawChessboardCorners(img, pattern_size, corners.reshape(-1, 1, 2).astype(np.float32), True)
    fig, ax = plt.subplots(figsize=(7, 5.4))
    ax.imshow(img)
    ax.set_title(title or f"{len(corners)} corners detected")
    ax.set_axis_off()
    return plots.save(fig, path)


def _rms_target_px() -> float | None:
    """The reprojection target of ``experiments/calibration.toml`` ``[targets]`` (px)."""
    return next((t.limit for t in load_targets(EXPERIMENT) if t.metric == "rms_px"), None)


def plot_per_view(result: CalibrationResult, path=None, target_px: float | None = None):
    """Bar chart of the RMS reprojection error per view, with the target line (default: the
    ``rms_px`` target of ``experiments/calibration.toml``)."""
    if target_px is None:
        target_px = _rms_target_px()
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.2))
    ax.bar([str(v) for v in result.used_views], result.per_view_rms_px, color="tab:blue")
    ax.axhline(target_px, color="tab:red", ls="--", label=f"target {target_px} px")
    ax.set_xlabel("view")
    ax.set_ylabel("RMS reprojection error (px)")
    ax.set_title(f"overall RMS {result.rms_px:.3f} px over {len(result.used_views)} views")
    ax.legend()
    return plots.save(fig, path)


def plot_model_error(result: CalibrationResult, true: Intrinsics, path=None, step_px: int = 16):
    """Map of the image displacement between the calibrated and the true camera model,
    with the region covered by detected corners outlined."""
    import matplotlib.pyplot as plt

    diff = distortion_difference_px(result.intrinsics, true, step_px)
    gw = len(range(0, true.width, step_px))
    fig, ax = plt.subplots(figsize=(7, 5))
    im = ax.imshow(diff.reshape(-1, gw), cmap="magma", extent=(0, true.width, true.height, 0))
    uv = np.concatenate(result.corners)
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    ax.plot(
        [lo[0], hi[0], hi[0], lo[0], lo[0]],
        [lo[1], lo[1], hi[1], hi[1], lo[1]],
        color="cyan",
        lw=1,
        label="covered by corners",
    )
    ax.legend(loc="lower right")
    fig.colorbar(im, ax=ax, label="px")
    ax.set_title("calibrated vs true camera: image displacement (px)")
    return plots.save(fig, path)


def simulate_views(config: dict[str, Any]):
    """Render the chessboard views of a calibration config on the simulated colour camera."""
    cfg = sensor.d435_rgb(
        width=int(config["width"]),
        height=int(config["height"]),
        supersample=int(config["supersample"]),
    )
    return chessboard.render_chessboard_views(
        n_views=int(config["views"]),
        rng=np.random.default_rng(config["seed"]),
        color_config=cfg,
        square_size_m=float(config["square_size_m"]),
        max_tilt_deg=float(config["max_tilt_deg"]),
    )


def run_experiment(config: dict[str, Any], out_dir: Path) -> dict[str, Any]:
    """Render chessboard views on the simulated colour camera, calibrate, compare to truth.

    Writes ``calibration.npz``, ``corners.png`` (detected corners on one view),
    ``reprojection_per_view.png`` and ``model_error_map.png``.
    """
    import matplotlib.pyplot as plt

    views = simulate_views(config)
    result = calibrate_chessboard(
        views.images, views.square_size_m, views.pattern_size, min_views=int(config["min_views"])
    )
    cmp = compare_to_truth(result, views.intrinsics)
    io.save_calibration(
        out_dir / "calibration.npz", result.intrinsics, rms_px=np.float64(result.rms_px)
    )
    i0 = result.used_views[0]
    for fig in (
        plot_corners(
            views.images[i0],
            result.corners[0],
            views.pattern_size,
            out_dir / "corners.png",
            f"view {i0}",
        ),
        plot_per_view(result, out_dir / "reprojection_per_view.png", _rms_target_px()),
        plot_model_error(result, views.intrinsics, out_dir / "model_error_map.png"),
    ):
        plt.close(fig)
    m = {
        "rms_px": result.rms_px,
        "views_rendered": len(views.images),
        "views_used": len(result.used_views),
        "fx": result.intrinsics.fx,
        "fy": result.intrinsics.fy,
        "cx": result.intrinsics.cx,
        "cy": result.intrinsics.cy,
        **cmp,
    }
    # the targets of experiments/calibration.toml [targets] (also in the run's targets.csv)
    status = check_targets(m, load_targets(EXPERIMENT))["status"]
    m["meets_targets"] = bool((status == "met").all())
    return m
