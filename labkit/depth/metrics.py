"""Error statistics of metric depth predictions.

Study B's error: ``(real - corrected) / real * 100`` percent, sampled on a regular grid every
``step_px`` = 50 px, points whose reference depth is 0 (or non-finite) excluded, summarised
per environment as min, max and mean absolute error +- std (:func:`grid_errors`,
:func:`error_stats`). Negative errors mean the correction *overestimates* distance.

Also the standard dense metrics (:func:`depth_metrics`): ``abs_rel``, ``sq_rel``, ``rmse``
(metres), ``rmse_log`` and the threshold accuracies ``delta1..3`` (share of pixels with
``max(pred / gt, gt / pred) < 1.25 ** i``), and splits of both by region (wall, floor,
foreground) from masks (:func:`region_errors`).

For evaluations on real frames (NYU-style): :func:`valid_depth_mask` keeps the reference pixels
inside a depth range (e.g. 0.1-10 m), and :func:`paired_win_fraction` compares two methods
image by image (the share of images where one has the lower error).
"""

from __future__ import annotations

import numpy as np

from labkit.errors import ConfigError

__all__ = [
    "grid_points",
    "grid_errors",
    "error_stats",
    "depth_metrics",
    "region_errors",
    "valid_depth_mask",
    "paired_win_fraction",
    "STAT_KEYS",
    "DEPTH_METRIC_KEYS",
]

STAT_KEYS = ("n", "min_pct", "max_pct", "mean_pct", "std_pct", "abs_mean_pct", "abs_std_pct")
DEPTH_METRIC_KEYS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "delta1", "delta2", "delta3")


def grid_points(
    shape: tuple[int, int], step_px: int = 50, offset_px: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Row and column indices of a regular grid every ``step_px`` pixels.

    Parameters
    ----------
    shape : (H, W)
    step_px : int, pixels, default 50 (the study's spacing)
    offset_px : int, pixels, default ``step_px // 2``
        First row/column sampled (25 keeps the grid off the image border).

    Returns
    -------
    rows, cols : (N,) int arrays (row-major order)
    """
    if step_px < 1:
        raise ConfigError(f"step_px={step_px}: must be >= 1 pixel")
    off = step_px // 2 if offset_px is None else int(offset_px)
    h, w = int(shape[0]), int(shape[1])
    if not 0 <= off < min(h, w):
        raise ConfigError(f"offset_px={off}: must be in [0, {min(h, w)}) for a {h}x{w} image")
    rr, cc = np.meshgrid(np.arange(off, h, step_px), np.arange(off, w, step_px), indexing="ij")
    return rr.ravel(), cc.ravel()


def grid_errors(
    real: np.ndarray,
    corrected: np.ndarray,
    step_px: int = 50,
    offset_px: int | None = None,
    mask: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Percent errors ``(real - corrected) / real * 100`` on the sampling grid.

    Parameters
    ----------
    real : (H, W) float32, metres, 0 = invalid (excluded)
    corrected : (H, W) float32, metres
    step_px, offset_px : see :func:`grid_points`
    mask : (H, W) bool, optional; only grid points inside it are kept (e.g. one region)

    Returns
    -------
    dict with ``rows``, ``cols`` (int), ``real``, ``corrected`` (metres) and ``err_pct`` of
    the kept grid points
    """
    real = np.asarray(real, dtype=np.float64)
    corrected = np.asarray(corrected, dtype=np.float64)
    if real.shape != corrected.shape:
        raise ConfigError(f"real {real.shape} and corrected {corrected.shape} differ in shape")
    rows, cols = grid_points(real.shape, step_px, offset_px)
    r, c = real[rows, cols], corrected[rows, cols]
    keep = np.isfinite(r) & (r > 0) & np.isfinite(c)
    if mask is not None:
        keep &= np.asarray(mask, dtype=bool)[rows, cols]
    r, c = r[keep], c[keep]
    return {
        "rows": rows[keep],
        "cols": cols[keep],
        "real": r,
        "corrected": c,
        "err_pct": (r - c) / r * 100.0,
    }


def error_stats(err_pct: np.ndarray) -> dict[str, float]:
    """Summary of percent errors: n, min, max, mean, std, mean |err| and std of |err|.

    Empty input gives ``n = 0`` and NaN elsewhere.
    """
    e = np.asarray(err_pct, dtype=np.float64).ravel()
    e = e[np.isfinite(e)]
    if e.size == 0:
        return {k: (0 if k == "n" else float("nan")) for k in STAT_KEYS}
    a = np.abs(e)
    return {
        "n": int(e.size),
        "min_pct": float(e.min()),
        "max_pct": float(e.max()),
        "mean_pct": float(e.mean()),
        "std_pct": float(e.std()),
        "abs_mean_pct": float(a.mean()),
        "abs_std_pct": float(a.std()),
    }


def depth_metrics(
    pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None = None, min_depth_m: float = 1e-3
) -> dict[str, float]:
    """Dense metrics of ``pred`` against ``gt`` over valid pixels (gt finite and > 0).

    Parameters
    ----------
    pred : (H, W) float, metres (clipped below at ``min_depth_m``)
    gt : (H, W) float32, metres, 0 = invalid
    mask : (H, W) bool, optional

    Returns
    -------
    dict: abs_rel, sq_rel (metres), rmse (metres), rmse_log, delta1, delta2, delta3, n
    """
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if pred.shape != gt.shape:
        raise ConfigError(f"pred {pred.shape} and gt {gt.shape} differ in shape")
    m = np.isfinite(gt) & (gt > 0) & np.isfinite(pred)
    if mask is not None:
        m &= np.asarray(mask, dtype=bool)
    if not m.any():
        out = {k: float("nan") for k in DEPTH_METRIC_KEYS}
        out["n"] = 0
        return out
    p = np.maximum(pred[m], min_depth_m)
    g = gt[m]
    ratio = np.maximum(p / g, g / p)
    return {
        "abs_rel": float(np.mean(np.abs(p - g) / g)),
        "sq_rel": float(np.mean((p - g) ** 2 / g)),
        "rmse": float(np.sqrt(np.mean((p - g) ** 2))),
        "rmse_log": float(np.sqrt(np.mean((np.log(p) - np.log(g)) ** 2))),
        "delta1": float(np.mean(ratio < 1.25)),
        "delta2": float(np.mean(ratio < 1.25**2)),
        "delta3": float(np.mean(ratio < 1.25**3)),
        "n": int(m.sum()),
    }


def region_errors(
    real: np.ndarray,
    corrected: np.ndarray,
    regions: dict[str, np.ndarray],
    step_px: int = 50,
    offset_px: int | None = None,
) -> dict[str, np.ndarray]:
    """Grid percent errors split by region: ``{name: err_pct (N_name,)}``.

    ``regions`` maps a name ("wall", "floor", "foreground" ...) to an ``(H, W)`` bool mask.
    """
    return {
        name: grid_errors(real, corrected, step_px, offset_px, mask)["err_pct"]
        for name, mask in regions.items()
    }


def valid_depth_mask(
    gt: np.ndarray, min_depth_m: float = 0.1, max_depth_m: float = 10.0
) -> np.ndarray:
    """Reference pixels an evaluation counts: finite, > 0 and in ``[min_depth_m, max_depth_m]``.

    Parameters
    ----------
    gt : (H, W) float32, metres, 0 = invalid
    min_depth_m, max_depth_m : float, metres (NYU-style evaluation: 0.1 and 10)

    Returns
    -------
    (H, W) bool
    """
    if not 0 < min_depth_m < max_depth_m:
        raise ConfigError(
            f"depth range [{min_depth_m}, {max_depth_m}] m: need 0 < min_depth_m < max_depth_m"
        )
    g = np.asarray(gt, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return np.isfinite(g) & (g > 0) & (g >= min_depth_m) & (g <= max_depth_m)


def paired_win_fraction(errors: np.ndarray, baseline: np.ndarray) -> tuple[float, int, int]:
    """Share of paired images where ``errors`` is strictly below ``baseline``.

    Parameters
    ----------
    errors, baseline : (N,) float, one error per image (e.g. abs_rel of a model and of a
        prior on the same images, in the same order); pairs with a NaN are left out

    Returns
    -------
    fraction : float in [0, 1] (NaN when no pair is left)
    wins : int, images where ``errors < baseline``
    n : int, pairs compared
    """
    a = np.asarray(errors, dtype=np.float64).ravel()
    b = np.asarray(baseline, dtype=np.float64).ravel()
    if a.shape != b.shape:
        raise ConfigError(f"paired_win_fraction: {a.size} errors but {b.size} baseline values")
    keep = np.isfinite(a) & np.isfinite(b)
    n = int(keep.sum())
    wins = int(np.sum(a[keep] < b[keep]))
    return (wins / n if n else float("nan")), wins, n
