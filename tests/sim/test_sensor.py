"""D4xx sensor model: noise, holes, ground truth, determinism, colour."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from labkit.camera import Frame, Intrinsics, realsense_preset
from labkit.errors import ConfigError
from labkit.poses import rot_z
from labkit.sim import (
    INVALID_CODES,
    ColorCameraConfig,
    DepthSensorConfig,
    Light,
    Material,
    Scene,
    d435_rgb,
    fpv_poor,
    look_at,
    noise_rms_model,
    render_color,
    render_frame,
)
from labkit.sim.scene import box, box_minmax, plane_quad

INTR_320 = realsense_preset("D435i", "depth", 640, 480).scaled(320, 240)
CAM_H = 1.0


def small_config(**kw) -> DepthSensorConfig:
    return DepthSensorConfig(intrinsics=INTR_320, **kw)


def wall_scene(distance_m: float, material: Material | None = None) -> Scene:
    """A large wall y = distance_m facing a camera at (0, 0, 1) looking along +y."""
    sc = Scene(name="wall", ambient=0.4)
    sc.add(box_minmax((-20, distance_m, -20), (20, distance_m + 0.1, 20)), "wall",
           material or Material("paint", (0.6, 0.6, 0.6), surface="textureless"), region="wall")
    sc.lights = [Light("directional", direction=(0, 1, 0), intensity=0.5)]
    return sc


def cam_pose(yaw_rad: float = 0.0) -> np.ndarray:
    T = look_at((0, 0, CAM_H), (0, 1, CAM_H))
    if yaw_rad:
        T[:3, :3] = rot_z(yaw_rad) @ T[:3, :3]
    return T


def box_scene(wall_m: float = 2.0, box_m: float = 1.0, half_w: float = 0.15) -> Scene:
    sc = wall_scene(wall_m)
    sc.add(box_minmax((-half_w, box_m, CAM_H - 0.3), (half_w, box_m + 0.2, CAM_H + 0.3)), "box",
           Material("box", (0.8, 0.3, 0.2)))
    return sc


@pytest.mark.parametrize("distance_m", [1.0, 2.0])
def test_noise_rms_matches_model_and_is_unbiased(distance_m):
    cfg = small_config()
    r = render_frame(wall_scene(distance_m), cam_pose(), np.random.default_rng(3), cfg,
                     with_color=False)
    valid = r.depth > 0
    assert valid.mean() > 0.9
    vv, uu = np.nonzero(valid)
    z = r.depth[valid].astype(np.float64)
    A = np.stack([uu, vv, np.ones_like(uu)], axis=1).astype(np.float64)
    coef, *_ = np.linalg.lstsq(A, z, rcond=None)
    rms = np.sqrt(np.mean((z - A @ coef) ** 2))
    model = noise_rms_model(distance_m, cfg.intrinsics.fx, cfg.baseline_m, cfg.subpixel)
    assert abs(rms / model - 1) < 0.15, (rms, model)
    assert abs(z.mean() - distance_m) < 1e-3
    # quantised to 1 mm
    assert np.allclose(z * 1000, np.round(z * 1000), atol=1e-3)


def test_stereo_occlusion_on_the_side_the_second_imager_cannot_see():
    sc = box_scene()
    for side in (1, -1):
        cfg = small_config(second_imager_side=side, correlated_noise_fraction=0.0)
        r = render_frame(sc, cam_pose(), 0, cfg, with_color=False)
        box_id = sc.object("box").object_id
        cols = np.nonzero((r.object_id == box_id).any(axis=0))[0]
        c0, c1 = cols.min(), cols.max()
        occ = r.invalid_mask("stereo_occlusion")
        left = occ[:, : c0].sum()
        right = occ[:, c1 + 1:].sum()
        rows = (r.object_id == box_id).any(axis=1).sum()
        # expected shadow width: f B (1/Z_box - 1/Z_wall)
        width = cfg.intrinsics.fx * cfg.baseline_m * (1 / 1.0 - 1 / 2.0)
        near, far = (left, right) if side == 1 else (right, left)
        assert far == 0
        assert abs(near / rows - width) < 1.5, (near / rows, width)
        # nothing on the box itself
        assert not occ[:, c0:c1 + 1][r.object_id[:, c0:c1 + 1] == box_id].any()


def test_same_seed_same_frame_different_seed_different_noise():
    sc = box_scene()
    cfg = small_config()
    a = render_frame(sc, cam_pose(), np.random.default_rng(7), cfg)
    b = render_frame(sc, cam_pose(), np.random.default_rng(7), cfg)
    c = render_frame(sc, cam_pose(), np.random.default_rng(8), cfg)
    assert np.array_equal(a.depth, b.depth) and np.array_equal(a.rgb, b.rgb)
    assert np.array_equal(a.invalid, b.invalid)
    assert not np.array_equal(a.depth, c.depth)
    assert not np.array_equal(a.rgb, c.rgb)
    assert np.array_equal(a.gt_depth, c.gt_depth)


def test_ground_truth_depth_matches_analytic_plane_and_box():
    yaw = np.radians(20)
    sc = box_scene()
    T = cam_pose(yaw)
    r = render_frame(sc, T, 0, small_config(), with_color=False)
    intr = r.intrinsics
    vv, uu = np.mgrid[0:intr.height, 0:intr.width]
    d_cam = np.stack([(uu - intr.cx) / intr.fx, (vv - intr.cy) / intr.fy, np.ones_like(uu)], -1)
    d_w = d_cam @ T[:3, :3].T
    cy = T[1, 3]
    box_id = sc.object("box").object_id
    wall_id = sc.object("wall").object_id
    for oid, plane_y in ((wall_id, 2.0), (box_id, 1.0)):
        m = r.object_id == oid
        assert m.sum() > 500
        expected = (plane_y - cy) / d_w[..., 1]
        # the box front face is the plane y = 1 only where the ray hits it from the front
        if oid == box_id:
            m &= np.abs(r.normals[..., 1] + 1) < 1e-4
        assert np.max(np.abs(r.gt_depth[m] - expected[m])) < 1e-4


def test_dark_and_shiny_dropouts_at_configured_probabilities():
    sc = Scene(name="panels")
    sc.add(box_minmax((-3, 1.5, -3), (0, 1.6, 5)), "dark_panel",
           Material("black", (0.03, 0.03, 0.03), surface="dark"))
    sc.add(box_minmax((0, 1.5, -3), (3, 1.6, 5)), "shiny_panel",
           Material("chrome", (0.6, 0.6, 0.6), surface="shiny"))
    cfg = small_config(dark_invalid_prob=0.5, shiny_invalid_prob=0.2)
    r = render_frame(sc, cam_pose(), 1, cfg, with_color=False)
    inner = np.zeros_like(r.depth, bool)
    inner[:, 30:] = True  # skip the left band
    for name, p in (("dark_panel", 0.5), ("shiny_panel", 0.2)):
        m = (r.object_id == sc.object(name).object_id) & inner
        cause = "dark" if name == "dark_panel" else "shiny"
        frac = r.invalid_mask(cause)[m].mean()
        assert abs(frac - p) < 0.08, (name, frac)
        assert (r.depth[m] == 0).mean() == pytest.approx(frac, abs=0.01)


def test_grazing_floor_gets_holes():
    sc = Scene(name="floor")
    sc.add(box_minmax((-20, -1, -0.1), (20, 40, 0.0)), "floor",
           Material("floor", (0.5, 0.5, 0.5), surface="textureless"), region="floor")
    T = look_at((0, 0, 0.3), (0, 1, 0.3))  # level camera 0.3 m above the floor
    cfg = small_config(max_range_m=100.0)
    r = render_frame(sc, T, 0, cfg, with_color=False)
    hit = r.gt_depth > 0
    cam = T[:3, 3]
    vv, uu = np.nonzero(hit)
    # incidence angle from the ground truth geometry: cos = height / distance
    z = r.gt_depth[hit]
    intr = r.intrinsics
    x = (uu - intr.cx) / intr.fx * z
    y = (vv - intr.cy) / intr.fy * z
    dist = np.sqrt(x**2 + y**2 + z**2)
    inc = np.degrees(np.arccos(cam[2] / dist))
    graz = r.invalid[hit] == INVALID_CODES["grazing"]
    assert graz[inc > 86].mean() > 0.99
    assert graz[inc < 74].mean() == 0.0
    band = (inc > 79) & (inc < 81)
    assert 0.3 < graz[band].mean() < 0.7


def test_left_band_range_and_min_z():
    cfg = small_config()
    r = render_frame(wall_scene(1.0), cam_pose(), 0, cfg, with_color=False)
    band = cfg.intrinsics.fx * cfg.baseline_m / 1.0  # columns with u - fB/Z < -0.5
    lb = r.invalid_mask("left_band")
    assert lb[:, : int(band - 0.5)].all()
    assert not lb[:, int(np.ceil(band)) + 1:].any()
    assert (r.depth[:, : int(band - 0.5)] == 0).all()
    fixed = render_frame(wall_scene(1.0), cam_pose(), 0, small_config(left_band_px=25),
                         with_color=False)
    assert (fixed.depth[:, :25] == 0).all() and fixed.invalid_mask("left_band")[:, 25:].sum() == 0
    far = render_frame(wall_scene(7.0), cam_pose(), 0, cfg, with_color=False)
    assert (far.depth == 0).all() and far.invalid_mask("range").all()
    far10 = render_frame(wall_scene(7.0), cam_pose(), 0, small_config(max_range_m=10.0),
                         with_color=False)
    assert (far10.depth > 0).mean() > 0.9
    near = render_frame(wall_scene(0.06), cam_pose(), 0, cfg, with_color=False)
    assert cfg.min_z == pytest.approx(cfg.intrinsics.fx * 0.05 / 126)
    assert near.invalid_mask("min_z").all()
    assert DepthSensorConfig().min_z == pytest.approx(0.155, abs=0.002)


def test_flying_pixels_mix_depth_across_edges():
    sc = box_scene()
    base = render_frame(sc, cam_pose(), 0, small_config(subpixel=0.0), with_color=False)
    fly = render_frame(sc, cam_pose(), 0, small_config(subpixel=0.0, flying_pixels=True),
                       with_color=False)
    between = lambda d: ((d > 1.05) & (d < 1.95)).sum()  # noqa: E731
    assert between(base.depth) == 0
    assert between(fly.depth) > 20


def test_render_to_frame_and_config_errors():
    r = render_frame(box_scene(), cam_pose(), 0, small_config())
    f = r.to_frame(timestamp=1.5)
    assert isinstance(f, Frame) and f.rgb.shape == (240, 320, 3) and f.timestamp == 1.5
    assert r.depth.dtype == np.float32 and r.rgb.dtype == np.uint8
    with pytest.raises(ConfigError, match="subpixel"):
        DepthSensorConfig(subpixel=-1)
    with pytest.raises(ConfigError, match="rng"):
        render_frame(box_scene(), cam_pose(), None, small_config())
    assert DepthSensorConfig(width=848, height=480).intrinsics.width == 848
    with pytest.raises(ConfigError, match="intrinsics=None"):
        DepthSensorConfig(width=848, height=480, intrinsics=INTR_320)


# ---- colour -------------------------------------------------------------------------------


def test_cast_shadows_darken_the_floor():
    sc = Scene(name="shadow", ambient=0.15)
    sc.add(box_minmax((-5, -5, -0.1), (5, 5, 0.0)), "floor",
           Material("floor", (0.6, 0.6, 0.6), surface="textureless"), region="floor")
    sc.add(box((0.4, 0.4, 0.6), (0, 1.5, 0.3)), "block", Material("block", (0.7, 0.2, 0.2)))
    sc.lights = [Light("directional", direction=(-1.0, 0.0, -0.8), intensity=0.8)]
    T = look_at((0, -0.5, 1.5), (0, 1.5, 0))
    cfg = small_config()
    ccfg = d435_rgb(noise_std=0.0)
    r = render_frame(sc, T, 0, cfg, ccfg)
    floor = r.object_id == sc.object("floor").object_id
    # ground-truth shadow mask: floor points whose way to the light is blocked
    intr = r.intrinsics
    vv, uu = np.nonzero(floor)
    z = r.gt_depth[floor]
    pc = np.stack([(uu - intr.cx) / intr.fx * z, (vv - intr.cy) / intr.fy * z, z], 1)
    pw = pc @ T[:3, :3].T + T[:3, 3] + [0, 0, 1e-4]
    to_light = np.tile(np.array([1.0, 0.0, 0.8]) * 100, (len(pw), 1))
    shadow = sc.occluded_dirs(pw, to_light)
    assert shadow.sum() > 200
    grey = r.rgb[floor].astype(float).mean(axis=1)
    assert grey[shadow].mean() < 0.75 * grey[~shadow].mean()


def marker_scene(point: np.ndarray, size_m: float = 0.008) -> Scene:
    sc = Scene(name="marker", ambient=1.0)
    sc.add(plane_quad((-5, -5, 2.0), (10, 0, 0), (0, 10, 0)), "wall",
           Material("black", (0.0, 0.0, 0.0)))
    h = size_m / 2
    sc.add(plane_quad(point + [-h, -h, 0], (size_m, 0, 0), (0, size_m, 0)), "marker",
           Material("white", (1.0, 1.0, 1.0)))
    return sc


@pytest.mark.parametrize("preset", ["d435", "fpv"])
def test_distortion_moves_points_as_projectpoints_predicts(preset):
    cfg = (d435_rgb(noise_std=0.0) if preset == "d435"
           else fpv_poor(noise_std=0.0, vignetting=0.0, exposure=1.0))
    intr = cfg.intrinsics
    K, dist = intr.to_opencv()
    for u_frac, v_frac in ((0.1, 0.12), (0.85, 0.8)):
        # a 3D point that an ideal pinhole would put near that image corner
        xn = (u_frac * intr.width - intr.cx) / intr.fx
        yn = (v_frac * intr.height - intr.cy) / intr.fy
        p = np.array([xn * 1.99, yn * 1.99, 1.99])
        img = render_color(marker_scene(p), np.eye(4), 0, cfg)
        g = img[..., 1].astype(float)
        w = np.clip(g - 20, 0, None)
        assert w.sum() > 0
        vv, uu = np.mgrid[0:intr.height, 0:intr.width]
        centroid = np.array([(w * uu).sum(), (w * vv).sum()]) / w.sum()
        pred, _ = cv2.projectPoints(p.reshape(1, 3), np.zeros(3), np.zeros(3), K, dist)
        pinhole = np.array([intr.fx * xn + intr.cx, intr.fy * yn + intr.cy])
        assert np.linalg.norm(centroid - pred.ravel()) < 0.5
        assert np.linalg.norm(pred.ravel() - pinhole) > (1.0 if preset == "d435" else 10.0)


def test_fpv_preset_has_green_tint():
    sc = wall_scene(1.5, Material("grey", (0.35, 0.35, 0.35), surface="textureless"))
    img = render_color(sc, cam_pose(), 0, fpv_poor())
    m = img.reshape(-1, 3).astype(float).mean(axis=0)
    assert m[1] > m[0] + 10 and m[1] > m[2] + 10
    good = render_color(sc, cam_pose(), 0, d435_rgb())
    g = good.reshape(-1, 3).astype(float).mean(axis=0)
    assert np.ptp(g) < 3


def test_unaligned_color_uses_color_camera():
    small = Intrinsics(160, 120, 100.0, 100.0, 79.5, 59.5, (0.05, 0.0, 0.0, 0.0, 0.0))
    ccfg = ColorCameraConfig(small, noise_std=0.0)
    r = render_frame(box_scene(), cam_pose(), 0, small_config(), ccfg, aligned=False)
    assert r.rgb.shape == (120, 160, 3) and r.color_intrinsics == small
    assert r.to_frame().rgb is None
