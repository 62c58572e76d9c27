"""Where a scan's data is missing, and why: the causes against a scene whose answer is known."""

from __future__ import annotations

import numpy as np
import pytest

from labkit import metrics
from labkit.camera import Intrinsics
from labkit.scans import coverage
from labkit.sim.primitives import box_minmax
from labkit.sim.scene import Material, Scene

INTR = Intrinsics(80, 60, 60.0, 60.0, 39.5, 29.5)


def _scene() -> Scene:
    """A wall at x = 3 m facing a camera at the origin, a closed 0.6 m cube in between."""
    sc = Scene(name="causes")
    grey = Material("grey", (0.5, 0.5, 0.5))
    sc.add(box_minmax((3.0, -3.0, -3.0), (3.1, 3.0, 3.0)), "wall", grey, region="wall")
    sc.add(box_minmax((1.5, -0.3, -0.3), (2.1, 0.3, 0.3)), "cube", grey)
    return sc


def _perfect_depth(scene: Scene, T: np.ndarray) -> np.ndarray:
    from labkit.camera import pixel_rays

    xy = pixel_rays(INTR).reshape(-1, 2)
    rays = np.column_stack([xy, np.ones(len(xy))])  # camera frame, z = 1
    hits = scene.cast(np.broadcast_to(T[:3, 3], rays.shape), rays @ T[:3, :3].T)
    return np.where(hits.hit, hits.t, 0.0).reshape(INTR.height, INTR.width).astype(np.float32)


def test_missing_voxels_are_told_apart_inside_hidden_and_no_return():
    scene = _scene()
    # camera at the origin looking along +x (OpenCV axes: z forward, x right, y down)
    T = np.eye(4)
    T[:3, :3] = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)
    depth = _perfect_depth(scene, T)
    depth[:, 60:] = 0.0  # the sensor returned nothing on the right quarter of the image
    box = (np.eye(3), np.array([0.2, -1.0, -0.5]), np.array([3.0, 1.0, 0.5]))
    grid = metrics.observed_volume([depth], T[None], INTR, box, voxel_m=0.1)
    out = coverage.missing_causes(grid, T[None], INTR, scene)
    cause = out["cause"]
    centres = grid["centres"]
    missing = grid["in_view"] & ~grid["observed"]
    assert (cause >= 0).sum() == missing.sum()  # every missing voxel has one cause

    def at(x, y, z):
        d = np.linalg.norm(centres - [x, y, z], axis=-1)
        return cause[np.unravel_index(np.argmin(d), d.shape)]

    assert coverage.CAUSES[at(1.8, 0.0, 0.0)] == "inside"  # the cube's body
    assert coverage.CAUSES[at(2.6, 0.0, 0.0)] == "hidden"  # its shadow on the way to the wall
    # the right of the image (camera x > 0 is world -y): free space the sensor did not measure
    assert coverage.CAUSES[at(1.0, -0.45, 0.0)] == "no_return"
    assert at(1.0, 0.45, 0.0) == -1  # the measured left side: observed, not missing
    pct = out["pct"]
    total = 100.0 * missing.sum() / grid["in_view"].sum()
    assert sum(pct.values()) == pytest.approx(total)
    assert all(out["counts"][c] > 0 for c in coverage.CAUSES)
