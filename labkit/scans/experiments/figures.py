"""A scan run's figures, clouds and meshes."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from labkit import io, metrics, plots, scans
from labkit.camera import Frame

# --------------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------------


def plot_views(frames: Sequence[Frame], path=None, max_views: int = 6, title: str = ""):
    """Colour and depth of up to ``max_views`` frames, evenly picked, in two rows."""
    import matplotlib.pyplot as plt

    idx = np.unique(np.linspace(0, len(frames) - 1, min(max_views, len(frames))).astype(int))
    fig, axes = plt.subplots(2, len(idx), figsize=(2.6 * len(idx), 4.4), squeeze=False)
    for j, i in enumerate(idx):
        f = frames[i]
        if f.rgb is not None:
            axes[0, j].imshow(f.rgb)
        axes[1, j].imshow(plots.depth_colormap(f.depth))
        angle = f.meta.get("servo_angle_deg")
        label = f"#{i}" + (f", {angle:.0f} deg" if angle is not None else "")
        axes[0, j].set_title(label, fontsize=9)
        axes[1, j].set_title(f"{100 * (f.depth > 0).mean():.0f} % valid", fontsize=9)
        for ax in axes[:, j]:
            ax.set_axis_off()
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return plots.save(fig, path)


def render_clouds(
    clouds: Sequence[Any], path, *, view: str = "iso", title: str = "", point_size: float = 2.0
):
    """Render several clouds in one picture, one colour each (tab20), off screen."""
    import matplotlib

    pts, cols = [], []
    cmap = matplotlib.colormaps["tab20"]
    for k, c in enumerate(clouds):
        p = metrics.as_points(c)
        pts.append(p)
        cols.append(np.tile(np.asarray(cmap(k % 20)[:3]), (len(p), 1)))
    return plots.render_point_cloud(
        np.concatenate(pts),
        path,
        colors=np.concatenate(cols),
        view=view,
        title=title,
        point_size=point_size,
    )


def render_mesh(mesh, path, *, view: str = "iso", title: str = "") -> Path:
    """Render a scan's triangle mesh off screen (:func:`labkit.plots.render_mesh`, z up:
    ``view`` "iso" or "top")."""
    return plots.render_mesh(mesh, path, view=view, title=title or None)


def _write_outputs(result: scans.ScanResult, out_dir: Path, name: str, view: str) -> None:
    import matplotlib.pyplot as plt

    fig = plot_views(result.frames, out_dir / f"{name}_views.png")
    plt.close(fig)
    render_clouds(
        result.clouds,
        out_dir / f"{name}_clouds_per_view.png",
        view=view,
        title="one colour per view",
    )
    plots.render_point_cloud(
        result.cloud, out_dir / f"{name}_fused.png", view=view, title="fused cloud"
    )
    io.write_point_cloud(out_dir / f"{name}_cloud.ply", result.cloud)
    if result.mesh is not None and len(result.mesh.triangles):
        title = "TSDF mesh" if result.mesh_method == "tsdf" else "Poisson mesh"
        render_mesh(result.mesh, out_dir / f"{name}_mesh.png", view=view, title=title)
        io.write_mesh(out_dir / f"{name}.stl", result.mesh)
        io.write_mesh(out_dir / f"{name}_mesh.ply", result.mesh)
