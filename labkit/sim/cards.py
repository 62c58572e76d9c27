"""Scene cards: a top-down figure of a twin room, its furniture named, and where the rover
stands (the figures of ``docs/scenes.md``, written by
``python -m labkit.scans.experiments.cards docs/figures``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from labkit import plots

__all__ = ["plot_top_view"]


def plot_top_view(scene, path=None, *, stops_xy: Sequence[Sequence[float]] = (), title=None):
    """The scene from above: every object's footprint (the convex hull of its vertices, in
    its material's colour, darker the taller it is), the room's interior box, and
    ``stops_xy`` (the rover's stops, in order). Returns the path (or the figure)."""
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon, Rectangle
    from scipy.spatial import ConvexHull

    lo, hi = scene.meta["interior_box"]
    fig, ax = plt.subplots(figsize=(7.5, 7))
    ax.add_patch(Rectangle(lo[:2], *(hi - lo)[:2], fill=False, lw=2, ec="k"))
    objects = sorted(scene.objects, key=lambda o: np.asarray(o.mesh.vertices)[:, 2].max())
    groups: dict[str, list[np.ndarray]] = {}
    for o in objects:
        if o.region in ("floor", "ceiling"):
            continue
        v = np.asarray(o.mesh.vertices)
        try:
            hull = v[ConvexHull(v[:, :2]).vertices, :2]
        except Exception:  # a degenerate (flat) footprint
            continue
        albedo = np.asarray(scene.materials[o.material_id].albedo, dtype=float)
        ax.add_patch(Polygon(hull, closed=True, fc=np.clip(albedo, 0, 1), ec="0.2", lw=0.6,
                             alpha=0.9))
        if o.region != "wall":
            groups.setdefault(_base_name(o.name), []).append(v)
    for name, parts in groups.items():
        v = np.concatenate(parts)
        ax.annotate(f"{name}\n{v[:, 2].max():.2f} m", v[:, :2].mean(0), fontsize=6.5,
                    ha="center", va="center")
    stops = np.asarray(stops_xy, dtype=float).reshape(-1, 2)
    if len(stops):
        ax.plot(stops[:, 0], stops[:, 1], "-o", color="tab:red", ms=5, label="rover stops")
        ax.legend(loc="lower right", fontsize=8)
    pad = 1.6
    ax.set_xlim(lo[0] - 0.3, hi[0] + 0.3)
    ax.set_ylim(lo[1] - 0.3, hi[1] + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or f"{scene.name}, from above (labels: object, height)")
    return plots.finish(fig, path)


_PARTS = {"seat", "back", "post", "base", "top", "foot", "stand", "leg"}


def _base_name(name: str) -> str:
    """The piece of furniture an object belongs to: ``chair_2_seat`` -> ``chair_2``,
    ``desk_leg_3`` -> ``desk``."""
    parts = name.split("_")
    while len(parts) > 1 and (parts[-1] in _PARTS or parts[-1].isdigit() and parts[-2] in _PARTS):
        parts = parts[:-2] if parts[-1].isdigit() else parts[:-1]
    return "_".join(parts)
