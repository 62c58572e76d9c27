"""The live view of a reconstruction while it fuses.

:class:`LiveView` is fed by :func:`labkit.recon.run_odometry` after every frame
(``live=`` there, ``--live`` on the command line). At most every ``min_interval_s`` it
composes one image, with OpenCV only (no plotting library in the loop):

- the input frame (colour when there is any, else its depth in false colour);
- the model raycast from the current pose (shaded by its normals: the surface the tracker
  sees), at a quarter of the frame's resolution;
- the trajectory so far, seen from above (ok green, recovered orange, relocalised blue,
  lost red) with the keyframes' loop edges once accepted;
- a status line: frame, tracking state, fitness, keyframes.

The image is written atomically to ``path`` (a PNG a file viewer can watch) and, in a
Jupyter kernel, shown in an ``ipywidgets.Image`` updated in place. ``updates`` counts the
images made, so a headless run can check that the view ran.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import numpy as np

from labkit.atomic import atomic_write_bytes
from labkit.poses import invert

__all__ = ["LiveView", "in_notebook", "project_points", "shade"]

_STATE_BGR = {
    "ok": (60, 180, 60),
    "recovered": (0, 140, 255),
    "relocalised": (255, 120, 0),
    "lost": (40, 40, 230),
}


def in_notebook() -> bool:
    """Whether this runs in a Jupyter kernel (where the view is a widget)."""
    try:
        from IPython import get_ipython
    except ImportError:
        return False
    shell = get_ipython()
    return shell is not None and "IPKernelApp" in getattr(shell, "config", {})


def _false_colour(depth: np.ndarray, depth_max_m: float) -> np.ndarray:
    import cv2

    scaled = np.clip(depth / max(depth_max_m, 1e-6) * 255.0, 0, 255).astype(np.uint8)
    img = cv2.applyColorMap(scaled, cv2.COLORMAP_TURBO)
    img[depth <= 0] = 0
    return img


def shade(depth: np.ndarray, fx: float, fy: float) -> np.ndarray:
    """A grey image of a depth map lit from the camera: the cosine between each pixel's
    normal (from depth differences) and the viewing direction; black where no depth."""
    dz_dx = np.zeros_like(depth)
    dz_dy = np.zeros_like(depth)
    dz_dx[:, 1:-1] = 0.5 * (depth[:, 2:] - depth[:, :-2])
    dz_dy[1:-1] = 0.5 * (depth[2:] - depth[:-2])
    z = np.maximum(depth, 1e-6)
    # normal of the surface z(u, v): (-dz/dx * fx / z, -dz/dy * fy / z, 1), normalised
    nx, ny = -dz_dx * fx / z, -dz_dy * fy / z
    lit = 1.0 / np.sqrt(nx * nx + ny * ny + 1.0)
    img = (255 * lit).astype(np.uint8)
    img[depth <= 0] = 0
    return np.repeat(img[..., None], 3, axis=2)


def project_points(points_world, T_world_cam, fx, fy, cx, cy, width, height, radius=1):
    """A z-buffered depth map (height, width) float32 of world points seen from
    ``T_world_cam``, each splatted over a ``2 * radius + 1`` pixel square."""
    depth = np.full(width * height, np.inf, np.float32)
    T = invert(T_world_cam)
    p = np.asarray(points_world, np.float64) @ T[:3, :3].T + T[:3, 3]
    p = p[p[:, 2] > 1e-3]
    u0 = np.round(fx * p[:, 0] / p[:, 2] + cx).astype(np.int64)
    v0 = np.round(fy * p[:, 1] / p[:, 2] + cy).astype(np.int64)
    for du in range(-radius, radius + 1):
        for dv in range(-radius, radius + 1):
            u, v = u0 + du, v0 + dv
            ok = (u >= 0) & (u < width) & (v >= 0) & (v < height)
            np.minimum.at(depth, v[ok] * width + u[ok], p[ok, 2].astype(np.float32))
    depth[~np.isfinite(depth)] = 0
    return depth.reshape(height, width)


class LiveView:
    """A periodically rewritten picture of the reconstruction (see the module docstring).

    Parameters
    ----------
    path : PNG to rewrite (None: no file, the widget only)
    min_interval_s : least time between two images (0.2: at most 5 a second)
    widget : show an ipywidgets.Image (None: when running in a Jupyter kernel)
    panel_width : width of each of the three panels, pixels
    """

    def __init__(
        self,
        path: str | os.PathLike | None = None,
        *,
        min_interval_s: float = 0.2,
        widget: bool | None = None,
        panel_width: int = 320,
    ):
        self.path = None if path is None else Path(path)
        self.min_interval_s = float(min_interval_s)
        self.panel_width = int(panel_width)
        self.updates = 0
        self.frames_seen = 0
        self.time_s = 0.0
        self.loop_edges: list[tuple[int, int]] = []
        self._last = -math.inf
        self._widget = None
        self._pending = None
        if widget or (widget is None and in_notebook()):
            import ipywidgets
            from IPython.display import display

            self._widget = ipywidgets.Image(format="png")
            display(self._widget)

    # -- feeding ------------------------------------------------------------------------------

    def update(self, index: int, frame, tracker) -> None:
        """Called after frame ``index`` was tracked (``tracker``: the odometry's state, with
        ``poses``, ``states``, ``stats``, ``keyframes`` and, for dense tracking, ``dense``)."""
        self.frames_seen += 1
        now = time.perf_counter()
        if now - self._last < self.min_interval_s:
            self._pending = (index, frame, tracker)
            return
        self._last = now
        self._pending = None
        self._draw(index, frame, tracker)
        self.time_s += time.perf_counter() - now

    def close(self) -> None:
        """Draw the last frame fed, if it was skipped by the interval."""
        if self._pending is not None:
            t0 = time.perf_counter()
            self._draw(*self._pending)
            self._pending = None
            self.time_s += time.perf_counter() - t0

    # -- drawing ------------------------------------------------------------------------------

    def _panel(self, img: np.ndarray) -> np.ndarray:
        import cv2

        h = int(round(img.shape[0] * self.panel_width / img.shape[1]))
        return cv2.resize(img, (self.panel_width, h), interpolation=cv2.INTER_NEAREST)

    def _model(self, frame, tracker, T: np.ndarray) -> np.ndarray:
        """The model from the current pose at a quarter of the resolution: the TSDF raycast
        (dense tracking) or the local map's points projected (sparse ICP)."""
        intr = frame.intrinsics
        w, h = intr.width // 4, intr.height // 4
        dense = getattr(tracker, "dense", None)
        if dense is not None and dense.volume.frames_integrated > 0:
            depth, _ = dense.raycast(T, downsample=4)
        else:
            cloud = getattr(getattr(tracker, "map", None), "cloud", None)
            pts = np.asarray(cloud.points) if cloud is not None else np.zeros((0, 3))
            depth = project_points(pts, T, intr.fx / 4, intr.fy / 4, intr.cx / 4, intr.cy / 4, w, h)
        return shade(depth, intr.fx / 4, intr.fy / 4)

    def _trajectory(self, tracker, height: int) -> np.ndarray:
        import cv2

        w = self.panel_width
        img = np.full((height, w, 3), 30, np.uint8)
        P = np.array([T[:3, 3] for T in tracker.poses])
        if len(P) == 0:
            return img
        xy = P[:, :2]
        lo, hi = xy.min(0), xy.max(0)
        span = max(float(np.max(hi - lo)), 0.05)
        scale = 0.85 * min(w, height) / span
        centre = 0.5 * (lo + hi)

        def px(p):
            q = (p - centre) * scale
            return int(w / 2 + q[0]), int(height / 2 - q[1])

        states = tracker.states
        for k in range(1, len(P)):
            colour = _STATE_BGR.get(states[k] if k < len(states) else "ok", (200, 200, 200))
            cv2.line(img, px(xy[k - 1]), px(xy[k]), colour, 2)
        kfs = tracker.keyframes
        for i, j in self.loop_edges:
            if i < len(kfs) and j < len(kfs):
                a, b = kfs[i].T_world_cam[:2, 3], kfs[j].T_world_cam[:2, 3]
                cv2.line(img, px(a), px(b), (220, 220, 0), 1)
        cv2.circle(img, px(xy[-1]), 4, (255, 255, 255), -1)
        return img

    def _draw(self, index: int, frame, tracker) -> None:
        import cv2

        T = tracker.poses[-1] if tracker.poses else np.eye(4)
        if frame.rgb is not None:
            inp = cv2.cvtColor(np.ascontiguousarray(frame.rgb), cv2.COLOR_RGB2BGR)
        else:
            inp = _false_colour(frame.depth, float(np.percentile(frame.depth[frame.depth > 0], 98))
                                if np.any(frame.depth > 0) else 1.0)
        left = self._panel(inp)
        middle = self._panel(self._model(frame, tracker, T))
        right = self._trajectory(tracker, left.shape[0])
        canvas = np.concatenate([left, middle, right], axis=1)
        state = tracker.states[-1] if tracker.states else "ok"
        fitness = tracker.stats[-1][1] if tracker.stats else float("nan")
        bar = np.full((28, canvas.shape[1], 3), 15, np.uint8)
        text = (
            f"frame {index}  {state}  fitness {fitness:.2f}  keyframes {len(tracker.keyframes)}"
            f"  loops {len(self.loop_edges)}"
        )
        cv2.putText(bar, text, (8, 19), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                    _STATE_BGR.get(state, (255, 255, 255)), 1, cv2.LINE_AA)
        canvas = np.concatenate([canvas, bar], axis=0)
        ok, png = cv2.imencode(".png", canvas)
        if not ok:  # pragma: no cover - OpenCV encodes any uint8 BGR image
            return
        data = png.tobytes()
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_bytes(self.path, data)
        if self._widget is not None:
            self._widget.value = data
        self.updates += 1
        self.image = canvas  # the last image (BGR), for tests and notebooks

    def summary(self) -> dict[str, float]:
        """Flat numbers: images made, frames fed, seconds spent drawing."""
        return {
            "live_updates": self.updates,
            "live_frames": self.frames_seen,
            "live_time_s": self.time_s,
        }

