"""Figures of the monocular depth study (matplotlib; point clouds through labkit.plots).

Each function takes arrays, returns the figure and writes a PNG when ``path`` is given.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from labkit.plots import render_point_cloud, save
from labkit.poses import rot_x, rot_y

__all__ = [
    "panels",
    "scatter_fit",
    "depth_curve",
    "fit_lines",
    "error_grid",
    "timing_bars",
    "overlay_point_clouds",
    "eval_bars",
    "eval_grid",
]


def _nan0(d: np.ndarray) -> np.ndarray:
    return np.where(np.asarray(d) > 0, d, np.nan)


def panels(rows: Sequence[dict], path=None, vmax: float | None = None):
    """One row per entry: RGB, reference depth, merged prediction, corrected depth (metres).

    ``rows``: dicts with ``title``, ``rgb``, ``reference``, ``merged`` and optionally
    ``corrected``.
    """
    import matplotlib.pyplot as plt

    ncol = 4 if any("corrected" in r for r in rows) else 3
    fig, axes = plt.subplots(len(rows), ncol, figsize=(3.3 * ncol, 2.6 * len(rows)), squeeze=False)
    for ax_row, r in zip(axes, rows, strict=True):
        ref = _nan0(r["reference"])
        top = vmax or float(np.nanpercentile(ref, 99))
        ax_row[0].imshow(r["rgb"])
        ax_row[0].set_title(f"{r['title']}: RGB", fontsize=9)
        im = ax_row[1].imshow(ref, cmap="turbo", vmin=0, vmax=top)
        ax_row[1].set_title("reference depth (m)", fontsize=9)
        fig.colorbar(im, ax=ax_row[1], fraction=0.046, pad=0.02)
        im = ax_row[2].imshow(r["merged"], cmap="turbo")
        ax_row[2].set_title("merged prediction (pseudo-m)", fontsize=9)
        fig.colorbar(im, ax=ax_row[2], fraction=0.046, pad=0.02)
        if ncol == 4:
            im = ax_row[3].imshow(r["corrected"], cmap="turbo", vmin=0, vmax=top)
            ax_row[3].set_title("corrected (m)", fontsize=9)
            fig.colorbar(im, ax=ax_row[3], fraction=0.046, pad=0.02)
        for ax in ax_row:
            ax.set_axis_off()
    fig.tight_layout()
    return save(fig, path)


def _valid(merged, real, n_max=20000, seed=0):
    m = np.isfinite(merged) & (real > 0)
    x, y = np.asarray(merged)[m], np.asarray(real)[m]
    if x.size > n_max:
        idx = np.random.default_rng(seed).choice(x.size, n_max, replace=False)
        x, y = x[idx], y[idx]
    return x, y


def scatter_fit(samples: Sequence[dict], path=None):
    """Real vs merged scatter with the least-squares line and Pearson r, one panel each.

    ``samples``: dicts with ``title``, ``merged``, ``real`` (metres, 0 = invalid).
    """
    import matplotlib.pyplot as plt

    n = len(samples)
    fig, axes = plt.subplots(1, n, figsize=(3.4 * n, 3.2), squeeze=False)
    for ax, s in zip(axes[0], samples, strict=True):
        x, y = _valid(s["merged"], s["real"])
        k, b = np.polyfit(x, y, 1)
        r = float(np.corrcoef(x, y)[0, 1])
        ax.scatter(x, y, s=1, alpha=0.15, color="tab:blue", rasterized=True)
        xs = np.linspace(x.min(), x.max(), 2)
        ax.plot(xs, k * xs + b, color="tab:red", lw=1.5, label=f"real = {k:.3f} m + {b:.2f}")
        ax.set_title(f"{s['title']}: r = {r:.2f}", fontsize=9)
        ax.set_xlabel("merged prediction (pseudo-m)")
        ax.set_ylabel("reference depth (m)")
        ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    return save(fig, path)


def depth_curve(samples: Sequence[dict], path=None, bin_m: float = 0.1):
    """Mean merged prediction per real-depth bin (one curve per sample), with +-1 std."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4))
    for s in samples:
        x, y = _valid(s["merged"], s["real"], n_max=10**7)
        edges = np.arange(np.floor(y.min() / bin_m) * bin_m, y.max() + bin_m, bin_m)
        idx = np.digitize(y, edges) - 1
        cs, ms, ss = [], [], []
        for i in range(len(edges) - 1):
            sel = idx == i
            if sel.sum() >= 20:
                cs.append(0.5 * (edges[i] + edges[i + 1]))
                ms.append(x[sel].mean())
                ss.append(x[sel].std())
        cs, ms, ss = map(np.asarray, (cs, ms, ss))
        ax.plot(cs, ms, label=s["title"])
        ax.fill_between(cs, ms - ss, ms + ss, alpha=0.15)
    ax.set_xlabel(f"reference depth (m), {bin_m * 100:.0f} cm bins")
    ax.set_ylabel("mean merged prediction (pseudo-m)")
    ax.set_title("prediction averaged per real depth", fontsize=10)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return save(fig, path)


def fit_lines(frames: Sequence[dict], path=None, title: str = ""):
    """The least-squares line of several frames on one plot (``title``, ``merged``, ``real``)."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4))
    for f in frames:
        x, y = _valid(f["merged"], f["real"])
        k, b = np.polyfit(x, y, 1)
        xs = np.linspace(np.percentile(x, 1), np.percentile(x, 99), 2)
        ax.plot(xs, k * xs + b, label=f"{f['title']}: slope {k:.3f}, icpt {b:.2f} m")
    ax.set_xlabel("merged prediction (pseudo-m)")
    ax.set_ylabel("reference depth (m)")
    ax.set_title(title or "per-frame fit lines", fontsize=10)
    ax.legend(fontsize=6)
    fig.tight_layout()
    return save(fig, path)


def error_grid(rgb, grid: dict, path=None, title: str = "", clip_pct: float = 50.0):
    """Percent errors written on the image at the grid points, plus their histogram.

    ``grid``: output of :func:`labkit.depth.metrics.grid_errors`.
    """
    import matplotlib.pyplot as plt

    fig, (a0, a1) = plt.subplots(1, 2, figsize=(12, 4.4), gridspec_kw={"width_ratios": [1.6, 1]})
    a0.imshow(rgb)
    e = grid["err_pct"]
    sc = a0.scatter(
        grid["cols"],
        grid["rows"],
        c=np.clip(e, -clip_pct, clip_pct),
        cmap="coolwarm",
        vmin=-clip_pct,
        vmax=clip_pct,
        s=18,
        edgecolors="k",
        linewidths=0.3,
    )
    fs = 5 if len(e) > 80 else 7
    for r, c, v in zip(grid["rows"], grid["cols"], e, strict=True):
        a0.annotate(
            f"{v:.0f}",
            (c, r),
            xytext=(2, -3),
            textcoords="offset points",
            fontsize=fs,
            color="white",
            weight="bold",
        ).set_in_layout(False)  # inside the image: the layout need not measure each label
    fig.colorbar(sc, ax=a0, fraction=0.035, pad=0.01, label="error % (real - corrected) / real")
    a0.set_title(f"{title} error grid (%)", fontsize=10)
    a0.set_axis_off()
    a1.hist(e, bins=30, color="tab:blue", alpha=0.8)
    a1.axvline(0, color="k", lw=0.8)
    if len(e):
        a1.set_title(
            f"mean |err| {np.mean(np.abs(e)):.1f} +- {np.std(np.abs(e)):.1f} %, n = {len(e)}",
            fontsize=10,
        )
    a1.set_xlabel("error %  (negative: distance overestimated)")
    a1.set_ylabel("grid points")
    fig.tight_layout()
    return save(fig, path)


def timing_bars(table, path=None):
    """Bar chart of ``table`` (pandas, columns ``model``, ``mean_ms``, ``std_ms``)."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.bar(table["model"], table["mean_ms"], yerr=table["std_ms"], color="tab:green", capsize=3)
    ax.axhline(100.0, color="tab:red", ls="--", lw=1, label="100 ms budget (10 Hz)")
    ax.set_ylabel("ms per 640x480 frame (CPU)")
    ax.tick_params(axis="x", labelsize=7, rotation=15)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save(fig, path)


def overlay_point_clouds(
    reference: np.ndarray,
    corrected: np.ndarray,
    path: str | Path,
    title: str = "",
    yaw_deg: float = 30.0,
    pitch_deg: float = 15.0,
) -> Path:
    """Render two ``(N, 3)`` camera-frame clouds overlaid (reference blue, corrected red).

    The clouds are turned by ``yaw_deg`` about the camera's vertical axis and ``pitch_deg``
    about its horizontal axis (around the reference cloud's centre) and seen from behind
    the camera, so depth errors show as offsets between the two colours.
    """
    ref = np.asarray(reference, dtype=np.float64)
    cor = np.asarray(corrected, dtype=np.float64)
    centre = np.median(ref, axis=0) if len(ref) else np.zeros(3)
    R = rot_x(np.radians(-pitch_deg)) @ rot_y(np.radians(yaw_deg))
    pts = (np.concatenate([ref, cor]) - centre) @ R.T + centre
    colors = np.concatenate(
        [
            np.tile(np.array([[30, 90, 220]], np.uint8), (len(ref), 1)),
            np.tile(np.array([[220, 50, 40]], np.uint8), (len(cor), 1)),
        ]
    )
    return render_point_cloud(
        pts,
        path,
        colors=colors,
        view="camera",
        point_size=2.0,
        title=title,
        window_size=(800, 600),
    )


#: the pooled rows of a depth-eval summary, drawn after the datasets
_POOLED = ("all", "sensor")


def eval_bars(summary, models: Sequence[str], alignments: Sequence[str], path=None,
              metric: str = "abs_rel"):
    """Per-dataset bars of ``metric`` (mean over images, std as error bars) of every model
    and prior, one panel per alignment (a ``labkit.depth.evaluation.summarise`` table)."""
    import matplotlib.pyplot as plt

    s = summary[summary["metric"] == metric]
    per_ds = [d for d in s["dataset"].unique() if d not in (*_POOLED, "datasets_mean")]
    cols = per_ds + [d for d in _POOLED if d in set(s["dataset"])]
    methods = [a for a in alignments if a in set(s["alignment"])]
    fig, axes = plt.subplots(len(methods), 1, figsize=(max(7.0, 1.3 * len(cols)),
                                                       2.8 * len(methods)), squeeze=False)
    width = 0.8 / max(len(models), 1)
    x = np.arange(len(cols))
    for ax, method in zip(axes[:, 0], methods, strict=True):
        sub = s[s["alignment"] == method].set_index(["dataset", "model"])
        for i, m in enumerate(models):
            vals = [sub["value"].get((d, m), np.nan) for d in cols]
            err = [sub["std"].get((d, m), np.nan) for d in cols]
            hatch = "//" if m in ("constant", "ramp") else None
            ax.bar(x + (i - (len(models) - 1) / 2) * width, vals, width, yerr=err,
                   label=m, hatch=hatch, capsize=2, error_kw={"lw": 0.6})
        ax.set_xticks(x, cols, fontsize=8)
        ax.set_ylabel(metric)
        ax.set_title(f"{metric} per dataset, alignment {method} (mean over images)", fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    axes[0, 0].legend(fontsize=7, ncol=min(len(models), 6), loc="upper left")
    fig.tight_layout()
    return save(fig, path)


def eval_grid(rows: Sequence[dict], path=None, vmax: float | None = None):
    """One row per image: RGB, reference depth, aligned prediction (metres) and its
    relative error ``|pred - gt| / gt`` on the valid pixels.

    ``rows``: dicts with ``title``, ``rgb``, ``gt``, ``valid`` (bool mask), ``aligned`` and
    ``label`` (what was aligned how).
    """
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(rows), 4, figsize=(13.2, 2.6 * len(rows)), squeeze=False)
    for ax_row, r in zip(axes, rows, strict=True):
        gt = np.where(r["valid"], r["gt"], np.nan)
        err = np.abs(np.asarray(r["aligned"], np.float64) - gt) / gt
        mean_err = float(np.nanmean(err))
        top = float(np.nanpercentile(gt, 99.5)) * 1.2
        top = min(top, vmax) if vmax is not None else top
        # every second pixel is plenty on a 3 cm panel (and draws 4x faster)
        gt, err, aligned, rgb = (a[::2, ::2] for a in (gt, err, r["aligned"], r["rgb"]))
        ax_row[0].imshow(rgb)
        ax_row[0].set_title(f"{r['title']}: RGB", fontsize=8)
        im = ax_row[1].imshow(gt, cmap="turbo", vmin=0, vmax=top)
        ax_row[1].set_title("reference depth (m)", fontsize=8)
        fig.colorbar(im, ax=ax_row[1], fraction=0.046, pad=0.02)
        im = ax_row[2].imshow(aligned, cmap="turbo", vmin=0, vmax=top)
        ax_row[2].set_title(f"{r['label']} (m)", fontsize=8)
        fig.colorbar(im, ax=ax_row[2], fraction=0.046, pad=0.02)
        im = ax_row[3].imshow(err, cmap="magma", vmin=0, vmax=0.5)
        ax_row[3].set_title(f"|error| / depth (abs_rel {mean_err:.3f})", fontsize=8)
        fig.colorbar(im, ax=ax_row[3], fraction=0.046, pad=0.02)
        for ax in ax_row:
            ax.set_axis_off()
    fig.tight_layout()
    return save(fig, path)
