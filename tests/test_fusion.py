"""Merging point clouds."""

from __future__ import annotations

import numpy as np
import pytest

o3d = pytest.importorskip("open3d")

from labkit import fusion  # noqa: E402
from labkit.errors import ConfigError  # noqa: E402


def _cloud(points, colour):
    c = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, float)))
    c.colors = o3d.utility.Vector3dVector(np.tile(colour, (len(points), 1)))
    return c


def test_merge_clouds_keeps_every_point_and_colour_and_can_downsample():
    a = _cloud(np.random.default_rng(0).uniform(0, 0.1, (500, 3)), (1.0, 0.0, 0.0))
    b = _cloud(np.random.default_rng(1).uniform(1, 1.1, (300, 3)), (0.0, 0.0, 1.0))
    merged = fusion.merge_clouds([a, b])
    assert len(merged.points) == 800 and len(a.points) == 500  # inputs untouched
    np.testing.assert_array_equal(np.asarray(merged.points)[500:], np.asarray(b.points))
    assert np.asarray(merged.colors)[:500, 0].min() == 1.0
    coarse = fusion.merge_clouds([a, b], voxel_m=0.2)
    assert len(coarse.points) == 2  # one voxel per 0.1 m cube
    assert len(fusion.merge_clouds([]).points) == 0


def test_fuse_point_clouds_needs_frames():
    with pytest.raises(ConfigError, match="no frames"):
        fusion.fuse_point_clouds([])
