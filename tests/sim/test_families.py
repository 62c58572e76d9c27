"""The training-scene families and the photo textures: seeded, split apart, what they claim."""

from __future__ import annotations

import numpy as np
import pytest

from labkit.errors import ConfigError
from labkit.sim import DepthSensorConfig, render_frame
from labkit.sim.scene import Material
from labkit.sim.scenes.families import family_pose, random_clutter, random_corridor

pytest.importorskip("skimage")


def _render(scene, T):
    from labkit.camera import realsense_preset

    intr = realsense_preset("D435i", "depth", 640, 480).scaled(128, 96)
    return render_frame(scene, T, np.random.default_rng(0),
                        depth_config=DepthSensorConfig(intrinsics=intr))


def test_a_photo_texture_shows_the_photograph_tinted_or_in_colour():
    from labkit.sim.photos import photo

    pts = np.random.default_rng(0).uniform(0, 2, (4000, 3))
    up = np.tile([0.0, 0.0, 1.0], (4000, 1))
    grey = Material("w", (0.9, 0.2, 0.2), texture="photo:brick", albedo2=(0.0, 0.0, 0.0))
    a = grey.albedo_at(pts, up)
    # a grey photograph runs from the dark tint to the light one, red over blue here
    assert a.std(axis=0)[0] > 0.05 and np.all(a[:, 0] >= a[:, 2] - 1e-6)
    colour = Material("c", texture="photo:coffee", texture_scale_m=1.0).albedo_at(pts, up)
    img = photo("coffee")
    np.testing.assert_allclose(colour.mean(axis=0), img.reshape(-1, 3).mean(axis=0), atol=0.05)
    with pytest.raises(ConfigError, match="photos:"):
        Material("x", texture="photo:no_such_picture")


@pytest.mark.parametrize("family", [random_clutter, random_corridor])
def test_a_family_scene_repeats_with_its_seed_and_differs_between_splits(family):
    a, b, test = family(3, "train"), family(3, "train"), family(3, "test")
    assert [o.name for o in a.objects] == [o.name for o in b.objects]
    np.testing.assert_array_equal(a.meta["T_world_cam_start"], b.meta["T_world_cam_start"])
    assert a.meta["size_m"] != test.meta["size_m"]
    with pytest.raises(ConfigError, match="split"):
        family(0, "val")


def test_clutter_is_close_and_the_corridor_far_as_their_families_say():
    clutter = [_render(s, s.meta["T_world_cam_start"]) for s in map(random_clutter, range(2))]
    corridor = [_render(s, s.meta["T_world_cam_start"]) for s in map(random_corridor, range(2))]
    near = [np.median(r.gt_depth[r.gt_depth > 0]) for r in clutter]
    far = [np.max(r.gt_depth) for r in corridor]
    assert max(near) < 1.3 and min(far) > 5.0
    scene = random_clutter(1)
    T = family_pose(scene, np.random.default_rng(1))
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
    assert np.mean(_render(scene, T).gt_depth > 0) > 0.95  # still looking at the scene
