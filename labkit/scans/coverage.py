"""Where a room scan's data is missing: the study's "missing-data volume" as maps.

:func:`labkit.metrics.observed_volume` says, per 5 cm voxel of the room's box, whether the
scan's frames looked at it and whether they measured depth there. :func:`scan_coverage`
computes that for the static pan (the first stop's frames) and for the whole mobile scan
on one box, and :func:`plot_missing` draws where the missing voxels are: from above (how
much of each floor column is missing) and on each wall of the box (the missing voxels within
``wall_band_m`` of it, as the wall's elevation). No ground truth is used.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from labkit import metrics, plots
from labkit.errors import ConfigError

__all__ = ["scan_coverage", "plot_missing", "missing_causes", "cause_table", "CAUSES", "WALLS"]

#: the box's four walls: (name, axis, side) with side 0 the low and 1 the high end
WALLS = (("x min", 0, 0), ("x max", 0, 1), ("y min", 1, 0), ("y max", 1, 1))


def scan_coverage(
    result: Any,
    *,
    voxel_m: float = 0.05,
    depth_max_m: float = 6.0,
    stops: Sequence[int] | None = None,
    box=None,
) -> dict[str, dict[str, Any]]:
    """The observed volume of a mobile scan's first ``n`` stops for each ``n`` in ``stops``
    (default: the first stop alone and all of them), on one box (``box``, or the
    :func:`labkit.metrics.room_box` of the scan's cloud), keyed "1 stop", "2 stops", ...

    Each value: :func:`labkit.metrics.observed_volume`'s grids plus ``box``, ``voxel_m``,
    ``frames`` (the indices of the frames it counts) and ``missing_pct`` (what
    :func:`labkit.metrics.missing_volume_pct` reports)."""
    stop_of = np.asarray(result.extra.get("stop_of_frame", np.zeros(len(result.frames), int)))
    n_stops = int(stop_of.max()) + 1 if len(stop_of) else 0
    wanted = sorted(set(stops)) if stops is not None else sorted({1, n_stops})
    bad = [n for n in wanted if not 1 <= n <= n_stops]
    if bad:
        raise ConfigError(f"scan_coverage: stops {bad}: the scan has {n_stops} stop(s)")
    box = box if box is not None else metrics.room_box(result.cloud)
    intr = result.frames[0].intrinsics
    out = {}
    for n in wanted:
        keep = np.flatnonzero(stop_of < n)
        grid = metrics.observed_volume(
            [result.frames[i].depth for i in keep], result.poses[keep], intr, box,
            voxel_m=voxel_m, depth_max_m=depth_max_m,
        )
        seen = grid["in_view"].sum()
        grid["missing_pct"] = float(
            100.0 * (1 - grid["observed"][grid["in_view"]].sum() / max(seen, 1))
        )
        grid["box"], grid["voxel_m"], grid["frames"] = box, voxel_m, keep
        out[f"{n} stop" if n == 1 else f"{n} stops"] = grid
    return out


#: why a voxel in view was not observed (:func:`missing_causes`), in the order they are tested
CAUSES = ("inside", "hidden", "no_return")


def missing_causes(
    grid: Mapping[str, Any],
    poses,
    intrinsics,
    scene,
    *,
    depth_max_m: float = 6.0,
    room_regions: Sequence[str] = ("wall", "floor", "ceiling"),
) -> dict[str, Any]:
    """Why each missing voxel of ``grid`` (:func:`labkit.metrics.observed_volume` of the
    frames at ``poses``) was not observed, from the simulated scene's ground truth:

    - ``inside``: its centre lies inside a closed object of the scene (a cupboard's body):
      no camera anywhere could observe it;
    - ``hidden``: no frame that has it in view has a free line of sight to it (the true
      scene blocks every ray: the shadow of something nearer); another viewpoint could see it;
    - ``no_return``: some frame looks at it unblocked, yet measured no depth there, or a
      depth in front of it (glass, a dark or shiny surface, a grazing angle, noise).

    Needs ground truth (``scene``). Every closed object mesh (no boundary edges) outside
    ``room_regions`` counts as solid; walls, floor and ceiling bound the room and are never
    "inside" (inside is tested by ray parity, object by object).

    Returns
    -------
    dict: ``counts`` (cause -> voxels), ``pct`` (cause -> % of the volume in view, so that
    they sum to the missing volume), ``cause`` (an int8 grid: -1 not missing, else the index
    in :data:`CAUSES`)
    """
    import open3d as o3d

    from labkit.camera import project

    in_view, observed = np.asarray(grid["in_view"]), np.asarray(grid["observed"])
    centres = np.asarray(grid["centres"]).reshape(-1, 3)
    missing = (in_view & ~observed).ravel()
    idx = np.flatnonzero(missing)
    cause = np.full(missing.shape, -1, np.int8)
    pts = centres[idx]
    inside = np.zeros(len(idx), bool)
    solid = [o for o in scene.objects if o.region not in room_regions]
    for obj in solid:
        if not obj.mesh.is_edge_manifold(allow_boundary_edges=False):
            continue
        rc = o3d.t.geometry.RaycastingScene()
        rc.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(obj.mesh))
        todo = np.flatnonzero(~inside)
        if len(todo):
            occ = rc.compute_occupancy(o3d.core.Tensor(pts[todo].astype(np.float32))).numpy()
            inside[todo[occ > 0.5]] = True
    seen_free = np.zeros(len(idx), bool)
    w, h = intrinsics.width, intrinsics.height
    for T in np.asarray(poses, dtype=np.float64):
        todo = np.flatnonzero(~inside & ~seen_free)
        if not len(todo):
            break
        pc = (pts[todo] - T[:3, 3]) @ T[:3, :3]
        uv, z = project(pc, intrinsics)
        ui, vi = np.rint(uv[:, 0]), np.rint(uv[:, 1])
        look = (z > 0) & (z <= depth_max_m) & (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
        look &= np.isfinite(ui)
        if not look.any():
            continue
        sel = todo[look]
        blocked = scene.occluded(T[:3, 3], pts[sel], margin_m=1e-3)
        seen_free[sel[~blocked]] = True
    cause[idx[inside]] = 0
    cause[idx[~inside & ~seen_free]] = 1
    cause[idx[~inside & seen_free]] = 2
    n_view = max(int(in_view.sum()), 1)
    counts = {c: int(np.count_nonzero(cause == k)) for k, c in enumerate(CAUSES)}
    return {
        "counts": counts,
        "pct": {c: 100.0 * n / n_view for c, n in counts.items()},
        "cause": cause.reshape(in_view.shape),
    }


def cause_table(
    coverage: Mapping[str, Mapping[str, Any]], result: Any, scene, *, depth_max_m: float = 6.0
):
    """:func:`missing_causes` of each entry of ``coverage`` (:func:`scan_coverage` of
    ``result``) as a table: one row per entry ("1 stop", "2 stops", ...), the missing volume
    and its share of each cause (% of the volume in view; they sum to ``missing_pct``).
    Needs the simulated scene's ground truth."""
    import pandas as pd

    rows = {}
    intr = result.frames[0].intrinsics
    for label, g in coverage.items():
        out = missing_causes(g, result.poses[np.asarray(g["frames"])], intr, scene,
                             depth_max_m=depth_max_m)
        rows[label] = {"missing_pct": g["missing_pct"],
                       **{f"{c}_pct": v for c, v in out["pct"].items()}}
    return pd.DataFrame.from_dict(rows, orient="index")


def _wall_image(missing: np.ndarray, axis: int, side: int, band: int) -> np.ndarray:
    """Missing voxels within ``band`` voxels of one wall, counted through the band:
    (horizontal along the wall, z)."""
    sl = [slice(None)] * 3
    n = missing.shape[axis]
    sl[axis] = slice(0, band) if side == 0 else slice(max(n - band, 0), n)
    return missing[tuple(sl)].sum(axis=axis)


def plot_missing(
    coverage: Mapping[str, Mapping[str, Any]],
    path: str | Path | None = None,
    *,
    wall_band_m: float = 0.15,
):
    """Where the missing voxels are, one row per entry of ``coverage``
    (:func:`scan_coverage`): from above, the missing height of each floor column (metres:
    missing voxels times ``voxel_m``), and on each wall of the box the share of the
    ``wall_band_m`` band in front of it that is missing, as the wall's elevation. Voxels out
    of every frame's view are not missing (grey). Returns the path (or the figure)."""
    import matplotlib.pyplot as plt

    if not coverage:
        raise ConfigError("plot_missing: no coverage to draw")
    rows = list(coverage.items())
    fig, axes = plt.subplots(len(rows), 5, figsize=(19, 3.6 * len(rows)), squeeze=False,
                             gridspec_kw={"width_ratios": [1.3, 1, 1, 1, 1]})
    for r, (label, g) in enumerate(rows):
        v = float(g["voxel_m"])
        _, lo, hi = g["box"]
        missing = g["in_view"] & ~g["observed"]
        top = np.where(g["in_view"].any(2), missing.sum(2) * v, np.nan)
        ax = axes[r, 0]
        im = ax.imshow(top.T, origin="lower", extent=[lo[0], hi[0], lo[1], hi[1]],
                       cmap="magma_r", vmin=0)
        ax.set_title(f"{label}: {g['missing_pct']:.1f} % of the volume in view missing",
                     fontsize=9)
        ax.set_xlabel("x (m, room box)")
        ax.set_ylabel("y (m)")
        fig.colorbar(im, ax=ax, label="missing height (m)", shrink=0.8)
        band = max(1, int(round(wall_band_m / v)))
        for c, (name, axis, side) in enumerate(WALLS, 1):
            seen = _wall_image(g["in_view"], axis, side, band)
            img = np.where(seen > 0, _wall_image(missing, axis, side, band) / np.maximum(seen, 1),
                           np.nan)
            other = 1 - axis
            ax = axes[r, c]
            ax.imshow(img.T, origin="lower", extent=[lo[other], hi[other], lo[2], hi[2]],
                      cmap="magma_r", vmin=0, vmax=1, aspect="auto")
            share = 100 * np.nansum(img * seen) / max(seen.sum(), 1)
            ax.set_title(f"wall at {name}: {share:.0f} % missing", fontsize=9)
            ax.set_xlabel(f"{'xy'[other]} (m)")
            ax.set_ylabel("z (m)")
    fig.tight_layout()
    return plots.finish(fig, path)
