"""From relative predictions to metres: the study's correction and the standard alternatives.

Study B's correction (``real = scale * merged + shift``):

- **scale** from a degree-1 least-squares line (``np.polyfit``) of real depth against the
  merged prediction over every valid pixel (real depth 0 or non-finite removed), averaged
  over the first ``n_scale_frames`` = 5 frames of an environment (:func:`study_scale`);
- **shift** per frame from one known distance, the far wall:
  ``shift = mean(real at wall pixels) - scale * mean(merged at wall pixels)``
  (:func:`wall_shift`), the wall distance being known from the drone's localisation.

Alternatives, for comparison (each returns an :class:`Alignment`):

- :func:`align_lsq_depth`: per-frame least-squares scale and shift in depth space;
- :func:`align_lsq_disparity`: least squares in inverse-depth space, as MiDaS's authors
  evaluate (the prediction must be disparity-like, larger = nearer);
- :func:`align_median`: per-frame median scaling (no shift), as Monodepth2 evaluates;
- :func:`temporal_average`: the study's future work, averaging the prediction over the last
  ``k`` frames before correcting it;
- :func:`motion_compensated_average`: the same on corrected metric depth maps, each earlier
  frame first warped into the current view with the known camera motion;
- ``"study_rma"`` (:func:`align_study` with ``scale_estimator="rma"``): the study's
  correction with the reduced-major-axis scale ``sign(r) * std(real) / std(merged)``
  instead of the polyfit slope. Regressing real depth on a prediction with errors
  uncorrelated to depth shrinks the polyfit slope by ``r^2`` (regression dilution), which
  pulls near objects towards the wall; the RMA slope is the polyfit slope divided by ``r``,
  shrunk by ``r`` only.

All fits use only *valid* pixels: finite prediction, finite real depth ``> 0``, and the
optional mask.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from labkit.errors import ConfigError

__all__ = [
    "ALIGN_METHODS",
    "Alignment",
    "valid_mask",
    "fit_line",
    "SCALE_ESTIMATORS",
    "rma_slope",
    "study_scale",
    "wall_shift",
    "align_study",
    "align_lsq_depth",
    "align_lsq_disparity",
    "align_median",
    "temporal_average",
    "motion_compensated_average",
]

ALIGN_METHODS = ("study", "study_rma", "lsq_depth", "lsq_disparity", "median")
SCALE_ESTIMATORS = ("polyfit", "rma")


@dataclasses.dataclass(frozen=True)
class Alignment:
    """``corrected = scale * pred + shift`` in ``space`` ("depth" or "disparity").

    In disparity space the result is ``1 / (scale * pred + shift)``, clipped to
    ``[min_depth_m, max_depth_m]``.
    """

    scale: float
    shift: float
    space: str = "depth"
    min_depth_m: float = 0.05
    max_depth_m: float = 50.0

    def apply(self, pred: np.ndarray) -> np.ndarray:
        """``(H, W)`` prediction -> ``(H, W) float32`` metres."""
        p = np.asarray(pred, dtype=np.float64)
        y = self.scale * p + self.shift
        if self.space == "disparity":
            y = 1.0 / np.clip(y, 1.0 / self.max_depth_m, 1.0 / self.min_depth_m)
        elif self.space != "depth":
            raise ConfigError(f"Alignment.space={self.space!r}; use 'depth' or 'disparity'")
        return y.astype(np.float32)


def valid_mask(pred: np.ndarray, real: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Pixels usable for a fit: finite prediction, finite real depth > 0, and ``mask``."""
    pred = np.asarray(pred)
    real = np.asarray(real)
    if pred.shape != real.shape:
        raise ConfigError(f"pred {pred.shape} and real {real.shape} differ in shape")
    m = np.isfinite(pred) & np.isfinite(real) & (real > 0)
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != real.shape:
            raise ConfigError(f"mask {mask.shape} does not match the depth map {real.shape}")
        m &= mask
    return m


def _need(m: np.ndarray, n: int, what: str) -> None:
    if int(m.sum()) < n:
        raise ConfigError(
            f"{what}: only {int(m.sum())} valid pixels (need >= {n}); the reference depth is "
            "0 or non-finite almost everywhere, or the mask selects nothing"
        )


def fit_line(
    pred: np.ndarray, real: np.ndarray, mask: np.ndarray | None = None
) -> tuple[float, float]:
    """Least-squares line ``real ~ slope * pred + intercept`` (degree 1, as ``np.polyfit``).

    Parameters
    ----------
    pred : (H, W) float, merged prediction
    real : (H, W) float32, metres, 0 = invalid
    mask : (H, W) bool, optional extra selection

    Returns
    -------
    slope, intercept : float (intercept in metres)
    """
    m = valid_mask(pred, real, mask)
    _need(m, 2, "fit_line")
    return _line(np.asarray(pred, np.float64)[m], np.asarray(real, np.float64)[m])


def _line(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Degree-1 least squares ``y ~ slope * x + intercept``; a constant ``x`` (a constant
    prior) gives slope 0 and the mean of ``y``, its least-squares fit, without a rank
    warning."""
    if float(np.ptp(x)) <= 1e-12 * max(1.0, float(np.abs(x).max())):
        return 0.0, float(np.mean(y))
    # the normal equations of the centred line (what np.polyfit solves through an SVD of the
    # Vandermonde matrix; equal to 1e-12, 16x faster on 300 k pixels)
    xm, ym = float(np.mean(x)), float(np.mean(y))
    dx = x - xm
    slope = float(np.dot(dx, y - ym) / np.dot(dx, dx))
    return slope, ym - slope * xm


def rma_slope(pred: np.ndarray, real: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Reduced-major-axis slope ``sign(corr) * std(real) / std(pred)`` over valid pixels."""
    m = valid_mask(pred, real, mask)
    _need(m, 2, "rma_slope")
    p = np.asarray(pred, np.float64)[m]
    r = np.asarray(real, np.float64)[m]
    sp = float(p.std())
    if sp < 1e-12:
        raise ConfigError("rma_slope: the prediction is constant over the valid pixels")
    c = float(np.corrcoef(p, r)[0, 1]) if r.std() > 0 else 1.0
    return float(np.sign(c) or 1.0) * float(r.std()) / sp


def study_scale(
    preds: Sequence[np.ndarray],
    reals: Sequence[np.ndarray],
    n_scale_frames: int = 5,
    masks: Sequence[np.ndarray | None] | None = None,
    estimator: str = "polyfit",
) -> float:
    """The study's scale: the mean polyfit slope over the first ``n_scale_frames`` frames
    (``estimator="rma"``: the mean reduced-major-axis slope, :func:`rma_slope`, which
    regression dilution shrinks by ``r`` instead of ``r^2``)."""
    if estimator not in SCALE_ESTIMATORS:
        raise ConfigError(f"scale estimator {estimator!r}; choose one of {SCALE_ESTIMATORS}")
    if n_scale_frames < 1:
        raise ConfigError(f"n_scale_frames={n_scale_frames}: must be >= 1")
    if len(preds) != len(reals) or not preds:
        raise ConfigError(f"study_scale: {len(preds)} predictions for {len(reals)} references")
    n = min(n_scale_frames, len(preds))
    masks = masks or [None] * len(preds)
    if estimator == "rma":
        return float(np.mean([rma_slope(preds[i], reals[i], masks[i]) for i in range(n)]))
    return float(np.mean([fit_line(preds[i], reals[i], masks[i])[0] for i in range(n)]))


def wall_shift(pred: np.ndarray, real: np.ndarray, wall_mask: np.ndarray, scale: float) -> float:
    """``mean(real at wall) - scale * mean(pred at wall)``, metres (valid wall pixels only)."""
    m = valid_mask(pred, real, wall_mask)
    _need(m, 1, "wall_shift (no valid far-wall pixel in this frame)")
    return float(
        np.mean(np.asarray(real, np.float64)[m]) - scale * np.mean(np.asarray(pred, np.float64)[m])
    )


def align_study(
    preds: Sequence[np.ndarray],
    reals: Sequence[np.ndarray],
    wall_masks: Sequence[np.ndarray],
    n_scale_frames: int = 5,
    scale_estimator: str = "polyfit",
) -> list[Alignment]:
    """The study's correction for every frame of one environment.

    Parameters
    ----------
    preds : list of (H, W) merged predictions of one environment, in time order
    reals : list of (H, W) float32 reference depth, metres, 0 = invalid
    wall_masks : list of (H, W) bool, far-wall pixels
    n_scale_frames : int, default 5
    scale_estimator : {"polyfit", "rma"}, default "polyfit" (the study's)

    Returns
    -------
    list of Alignment, one per frame (same scale, per-frame shift)
    """
    if not (len(preds) == len(reals) == len(wall_masks)):
        raise ConfigError("align_study: preds, reals and wall_masks need one entry per frame")
    scale = study_scale(preds, reals, n_scale_frames, estimator=scale_estimator)
    return [
        Alignment(scale, wall_shift(p, r, w, scale))
        for p, r, w in zip(preds, reals, wall_masks, strict=True)
    ]


def align_lsq_depth(
    pred: np.ndarray, real: np.ndarray, mask: np.ndarray | None = None
) -> Alignment:
    """Per-frame least-squares scale and shift in depth space."""
    s, t = fit_line(pred, real, mask)
    return Alignment(s, t, "depth")


def align_lsq_disparity(
    pred_disparity: np.ndarray,
    real: np.ndarray,
    mask: np.ndarray | None = None,
    min_depth_m: float = 0.05,
    max_depth_m: float = 50.0,
) -> Alignment:
    """Least squares ``1 / real ~ scale * pred + shift`` (MiDaS's evaluation protocol).

    ``pred_disparity`` must be disparity-like (larger = nearer), e.g.
    :meth:`labkit.depth.ensemble.Ensemble.merge_disparity` or a MiDaS output.
    """
    m = valid_mask(pred_disparity, real, mask)
    _need(m, 2, "align_lsq_disparity")
    inv = np.zeros(np.shape(real), np.float64)
    inv[m] = 1.0 / np.asarray(real, np.float64)[m]
    s, t = _line(np.asarray(pred_disparity, np.float64)[m], inv[m])
    return Alignment(s, t, "disparity", min_depth_m, max_depth_m)


def align_median(pred: np.ndarray, real: np.ndarray, mask: np.ndarray | None = None) -> Alignment:
    """Median scaling ``scale = median(real) / median(pred)``, no shift (Monodepth2)."""
    m = valid_mask(pred, real, mask)
    _need(m, 1, "align_median")
    med_p = float(np.median(np.asarray(pred, np.float64)[m]))
    if abs(med_p) < 1e-12:
        raise ConfigError("align_median: the median prediction is 0; median scaling is undefined")
    return Alignment(float(np.median(np.asarray(real, np.float64)[m])) / med_p, 0.0, "depth")


def temporal_average(preds: Sequence[np.ndarray], k: int) -> list[np.ndarray]:
    """Causal running mean of the last ``k`` predictions (fewer at the start).

    Parameters
    ----------
    preds : list of (H, W) float predictions in time order
    k : int >= 1, window length in frames (1 returns the input)

    Returns
    -------
    list of (H, W) float32
    """
    if k < 1:
        raise ConfigError(f"temporal window k={k}: must be >= 1 frame")
    stack = [np.asarray(p, dtype=np.float64) for p in preds]
    out = []
    for i in range(len(stack)):
        window = stack[max(0, i - k + 1) : i + 1]
        out.append(np.mean(window, axis=0).astype(np.float32))
    return out


def motion_compensated_average(
    depths: Sequence[np.ndarray], poses: Sequence[np.ndarray], intrinsics, k: int
) -> list[np.ndarray]:
    """Causal running mean of the last ``k`` metric depth maps, motion compensated.

    For frame ``i`` each pixel is back-projected with its own depth, moved into each earlier
    frame ``j`` of the window with the known poses (``T_world_cam``, camera to world), looked
    up there (bilinear; all four neighbours must be known), and the depth found there is
    moved back into frame ``i``: a point that came 5 cm nearer since frame ``j`` is averaged
    at its present distance, not at its past one. A pixel whose look-up falls outside frame
    ``j`` (or on an unknown depth there) is averaged over the frames that do see it. The
    pinhole model of ``intrinsics`` is used (the depth grid, no distortion).

    Parameters
    ----------
    depths : list of (H, W) float, metres, in time order (0 or non-finite = unknown)
    poses : list of (4, 4) float, camera-to-world pose of each frame
    intrinsics : labkit.camera.Intrinsics of the (H, W) grid
    k : int >= 1, window length in frames (1 returns the input)

    Returns
    -------
    list of (H, W) float32; 0 where frame ``i``'s own depth is unknown (the look-up needs it)
    """
    if k < 1:
        raise ConfigError(f"temporal window k={k}: must be >= 1 frame")
    if len(depths) != len(poses):
        raise ConfigError(
            f"motion_compensated_average: {len(depths)} depth maps but {len(poses)} poses; "
            "pass one camera pose per frame"
        )
    import cv2

    maps = [np.where(np.isfinite(d) & (d > 0), d, 0.0).astype(np.float32) for d in depths]
    h, w = maps[0].shape
    if (w, h) != (intrinsics.width, intrinsics.height):
        raise ConfigError(
            f"motion_compensated_average: depth maps are {w}x{h}, intrinsics "
            f"{intrinsics.width}x{intrinsics.height}: use Intrinsics.scaled()"
        )
    fx, fy, cx, cy = intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy
    uu, vv = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    rx, ry = (uu - cx) / fx, (vv - cy) / fy
    known = [(m > 0).astype(np.float32) for m in maps]
    T = [np.asarray(p, dtype=np.float64) for p in poses]
    out = []
    for i, d_i in enumerate(maps):
        total = d_i.astype(np.float64)
        count = known[i].astype(np.float64)
        x, y = rx * d_i, ry * d_i
        for j in range(max(0, i - k + 1), i):
            T_ji = np.linalg.inv(T[j]) @ T[i]  # frame i -> frame j
            M = T_ji.astype(np.float32)
            qx = M[0, 0] * x + M[0, 1] * y + M[0, 2] * d_i + M[0, 3]
            qy = M[1, 0] * x + M[1, 1] * y + M[1, 2] * d_i + M[1, 3]
            qz = M[2, 0] * x + M[2, 1] * y + M[2, 2] * d_i + M[2, 3]
            front = (d_i > 0) & (qz > 1e-6)
            zs = np.where(front, qz, np.float32(1.0))
            u = np.where(front, fx * qx / zs + cx, np.float32(-10.0)).astype(np.float32)
            v = np.where(front, fy * qy / zs + cy, np.float32(-10.0)).astype(np.float32)
            dj = cv2.remap(maps[j], u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
            # all four neighbours inside frame j and known: no blending with unknown pixels
            ok = cv2.remap(known[j], u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
            ok = front & (ok > 0.999)
            # the point seen in frame j, moved back into frame i: its depth there
            N = np.linalg.inv(T_ji).astype(np.float32)  # frame j -> frame i
            z_i = (N[2, 0] * (u - cx) / fx + N[2, 1] * (v - cy) / fy + N[2, 2]) * dj + N[2, 3]
            ok &= z_i > 0
            total += np.where(ok, z_i, 0.0)
            count += ok
        out.append(np.where(count > 0, total / np.maximum(count, 1), 0.0).astype(np.float32))
    return out
