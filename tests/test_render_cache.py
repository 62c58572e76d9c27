"""The on-disk render cache of the simulated camera (labkit.sim.render_cache)."""

from __future__ import annotations

import dataclasses
import logging
import os
import pickle
from pathlib import Path

import numpy as np
import pytest

from labkit.camera import Intrinsics, realsense_preset
from labkit.devices.sim import SimCamera, SimPanServo, default_renderer
from labkit.rig import PanRig
from labkit.sim import Light, Material, Scene, look_at
from labkit.sim import render_cache as rc
from labkit.sim.render_cache import RenderCache, scene_fingerprint
from labkit.sim.scene import box_minmax
from labkit.sim.sensor import (
    ColorCameraConfig,
    DepthSensorConfig,
    RenderResult,
    d435_rgb,
    render_frame,
)

INTR_64 = realsense_preset("D435i", "depth", 640, 480).scaled(64, 48)
FIELDS = [f.name for f in dataclasses.fields(RenderResult)]


def small_config(**kw) -> DepthSensorConfig:
    return DepthSensorConfig(intrinsics=INTR_64, **kw)


def tiny_scene(albedo=(0.8, 0.3, 0.2), box_x: float = 0.0) -> Scene:
    """A wall 2 m ahead of a camera at (0, 0, 1) looking along +y, a box in front of it."""
    sc = Scene(name="tiny", ambient=0.3)
    sc.add(box_minmax((-5, 2.0, -1), (5, 2.1, 4)), "wall",
           Material("paint", (0.6, 0.6, 0.6), texture="checker"), region="wall")
    sc.add(box_minmax((box_x - 0.2, 1.2, 0.7), (box_x + 0.2, 1.4, 1.3)), "box",
           Material("box", albedo, surface="shiny"))
    sc.lights = [Light("point", position=(0.5, 0.0, 2.0), intensity=1.5)]
    return sc


POSE = look_at((0, 0, 1.0), (0, 1, 1.0))


def assert_same_result(a: RenderResult, b: RenderResult) -> None:
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray):
            assert isinstance(y, np.ndarray), name
            assert x.dtype == y.dtype and x.shape == y.shape, name
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), name
        else:
            assert x == y and type(x) is type(y), name


def render_two(renderer, seed: int = 5, **kw) -> tuple[list[RenderResult], dict]:
    """Two frames in a row from one generator (the second proves the state moved on)."""
    rng = np.random.default_rng(seed)
    out = [renderer(tiny_scene(), POSE, rng, depth_config=small_config(), **kw) for _ in "ab"]
    return out, rng.bit_generator.state


def test_miss_then_hit_is_bit_identical_and_restores_the_generator(tmp_path):
    cache = RenderCache(tmp_path)
    plain, plain_state = render_two(render_frame)
    first, first_state = render_two(cache)
    assert (cache.hits, cache.misses) == (0, 2)
    second, second_state = render_two(cache)
    assert (cache.hits, cache.misses) == (2, 2)
    for a, b, c in zip(plain, first, second, strict=True):
        assert_same_result(a, b)
        assert_same_result(a, c)
    assert plain_state == first_state == second_state
    assert not np.array_equal(plain[0].depth, plain[1].depth)  # the frames' noise differs
    # a hit is an exact RenderResult: None fields stay None, Intrinsics are Intrinsics
    assert second[0].color_intrinsics is None and isinstance(second[0].intrinsics, Intrinsics)
    assert second[0].object_id.dtype == plain[0].object_id.dtype == np.int32
    assert len(cache.entries()) == 2


def test_unaligned_colour_and_no_colour_round_trip(tmp_path):
    cache = RenderCache(tmp_path)
    small_rgb = ColorCameraConfig(intrinsics=INTR_64.scaled(48, 36), name="small")
    for kw in ({"aligned": False, "color_config": small_rgb}, {"with_color": False}):
        plain, _ = render_two(render_frame, **kw)
        render_two(cache, **kw)
        hit, _ = render_two(cache, **kw)
        for a, b in zip(plain, hit, strict=True):
            assert_same_result(a, b)
    assert cache.hits == 4 and cache.misses == 4
    assert hit[0].rgb is None


def test_defaults_filled_in_share_an_entry(tmp_path):
    cache = RenderCache(tmp_path)
    cfg = small_config()
    cache(tiny_scene(), POSE, np.random.default_rng(0), depth_config=cfg)
    cache(tiny_scene(), POSE, np.random.default_rng(0), cfg, None, True)  # positional
    cache(tiny_scene(), POSE, np.random.default_rng(0), depth_config=cfg, aligned=True,
          color_config=None, with_color=True)
    assert (cache.hits, cache.misses) == (2, 1)


def test_everything_that_decides_the_pixels_is_in_the_key(tmp_path):
    cache = RenderCache(tmp_path)
    cfg = small_config()

    def key(scene=None, T=POSE, rng=None, **kw):
        kw.setdefault("depth_config", cfg)
        return cache.key(tiny_scene() if scene is None else scene, T,
                         np.random.default_rng(0) if rng is None else rng, **kw)

    base = key()
    assert key() == base  # same content, a new Scene object: same key
    moved_pose = POSE.copy()
    moved_pose[0, 3] += 1e-9
    advanced = np.random.default_rng(0)
    advanced.uniform()
    moved = tiny_scene()
    v = np.asarray(moved.objects[1].mesh.vertices)
    v[0, 2] += 1e-6  # one vertex moved, in place
    others = {
        "pose": key(T=moved_pose),
        "rng state": key(rng=advanced),
        "other seed": key(rng=np.random.default_rng(1)),
        "int seed": key(rng=0),
        "depth config": key(depth_config=small_config(subpixel=0.081)),
        "colour config": key(color_config=d435_rgb(noise_std=0.0081)),
        "colour mounting": key(color_config=d435_rgb(
            T_depth_color=d435_rgb().T_depth_color + np.diag([0, 0, 0, 1e-12]))),
        "aligned": key(aligned=False),
        "albedo": key(scene=tiny_scene(albedo=(0.8, 0.3, 0.21))),
        "box moved": key(scene=tiny_scene(box_x=0.01)),
        "vertex": key(scene=moved),
    }
    lit = tiny_scene()
    lit.lights[0] = Light("point", position=(0.5, 0.0, 2.0), intensity=1.4)
    others["light"] = key(scene=lit)
    dim = tiny_scene()
    dim.ambient = 0.31
    others["ambient"] = key(scene=dim)
    bigger = tiny_scene()
    bigger.add(box_minmax((1, 1, 0), (1.1, 1.1, 0.1)), "cube", 0)
    others["object added"] = key(scene=bigger)
    keys = [base, *others.values()]
    assert len(set(keys)) == len(keys), others
    # ...and each of them is a miss when rendered
    cache(tiny_scene(), POSE, np.random.default_rng(0), depth_config=cfg)
    cache(tiny_scene(box_x=0.01), POSE, np.random.default_rng(0), depth_config=cfg)
    cache(tiny_scene(), moved_pose, np.random.default_rng(0), depth_config=cfg)
    assert (cache.hits, cache.misses) == (0, 3)


def test_scene_fingerprint_callable_textures_and_what_is_left_out():
    def stripes(scale):
        def tex(points, normals):
            return np.where((points[:, :1] / scale) % 1 < 0.5, 0.2, 0.8) * np.ones((1, 3))

        return tex

    def with_texture(texture) -> Scene:
        sc = tiny_scene()
        sc.materials[0] = dataclasses.replace(sc.materials[0], texture=texture)
        return sc

    a = scene_fingerprint(with_texture(stripes(0.1)))
    assert scene_fingerprint(with_texture(stripes(0.1))) == a  # a new closure, same content
    assert scene_fingerprint(with_texture(stripes(0.2))) != a  # closure value
    assert scene_fingerprint(with_texture(lambda p, n: 0.5 * np.ones((len(p), 3)))) != a
    sc = tiny_scene()
    before = scene_fingerprint(sc)
    sc.meta["start"] = (1, 2, 3)
    sc.planes["wall"] = (np.array([0.0, -1.0, 0.0]), 2.0)
    sc.name = "renamed"
    assert scene_fingerprint(sc) == before  # meta, planes, name do not change a pixel


def test_a_corrupt_entry_is_rendered_again(tmp_path, caplog):
    cache = RenderCache(tmp_path)
    plain, _ = render_two(render_frame)
    render_two(cache)
    paths = [p for _, _, p in cache.entries()]
    assert len(paths) == 2
    with open(paths[0], "r+b") as f:  # truncated
        f.truncate(os.path.getsize(paths[0]) // 2)
    paths[1].write_bytes(b"not a zip file")
    with caplog.at_level(logging.WARNING, logger="labkit.sim.render_cache"):
        again, _ = render_two(cache)
    assert "unreadable entry" in caplog.text
    assert (cache.hits, cache.misses) == (0, 4)
    for a, b in zip(plain, again, strict=True):
        assert_same_result(a, b)
    hit, _ = render_two(cache)  # stored again, whole
    assert cache.hits == 2
    assert_same_result(plain[1], hit[1])


def test_eviction_keeps_the_folder_under_max_bytes(tmp_path):
    probe = RenderCache(tmp_path / "probe")
    render_two(probe)
    entry = max(b for _, b, _ in probe.entries())
    cache = RenderCache(tmp_path / "c", max_bytes=int(2.5 * entry))
    cfg = small_config()

    def frame(seed):
        return cache(tiny_scene(), POSE, np.random.default_rng(seed), depth_config=cfg)

    def path(seed):
        return cache.path(cache.key(tiny_scene(), POSE, np.random.default_rng(seed),
                                    depth_config=cfg))

    for seed in range(5):
        frame(seed)
        assert cache.size_bytes() <= cache.max_bytes
    assert [p for _, _, p in cache.entries()] == [path(3), path(4)]
    # the least recently used go first: a hit touches its entry
    os.utime(path(3), (1, 1))
    os.utime(path(4), (2, 2))
    frame(3)
    assert cache.hits == 1
    stale = tmp_path / "c" / ".tmp-left-by-a-killed-writer.npz"
    stale.write_bytes(b"x")
    os.utime(stale, (0, 0))
    frame(5)
    assert {p for _, _, p in cache.entries()} == {path(3), path(5)}
    assert not stale.exists()


def test_eviction_tolerates_vanishing_files(tmp_path, monkeypatch):
    cache = RenderCache(tmp_path, max_bytes=0)
    render_two(render_frame)
    real = cache.entries

    def vanishing():
        out = real()
        for _, _, p in out:
            p.unlink()  # another process evicted them meanwhile
        return out

    monkeypatch.setattr(cache, "entries", vanishing)
    render_two(cache)  # stores, evicts files that are gone: no error
    assert cache.misses == 2


def test_max_bytes_from_the_environment(tmp_path, monkeypatch):
    monkeypatch.delenv("LABKIT_RENDER_CACHE_MAX_GB", raising=False)
    assert RenderCache(tmp_path).max_bytes == rc.DEFAULT_MAX_BYTES == 12 * 10**9
    monkeypatch.setenv("LABKIT_RENDER_CACHE_MAX_GB", "0.5")
    assert RenderCache(tmp_path).max_bytes == 500_000_000
    assert RenderCache(tmp_path, max_bytes=10).max_bytes == 10
    monkeypatch.setenv("LABKIT_RENDER_CACHE_MAX_GB", "lots")
    with pytest.raises(Exception, match="LABKIT_RENDER_CACHE_MAX_GB"):
        RenderCache(tmp_path)


def test_default_renderer_honours_the_environment(tmp_path, monkeypatch):
    monkeypatch.delenv("LABKIT_RENDER_CACHE", raising=False)
    assert default_renderer() is render_frame
    for off in ("", "off", "OFF", "0", " 0 "):
        monkeypatch.setenv("LABKIT_RENDER_CACHE", off)
        assert default_renderer() is render_frame
    monkeypatch.setenv("LABKIT_RENDER_CACHE", str(tmp_path / "renders"))
    r = default_renderer()
    assert isinstance(r, RenderCache) and r.renderer is render_frame
    assert r.folder == (tmp_path / "renders").resolve()
    assert default_renderer() is r  # one per folder: its counters see every camera
    assert SimCamera(tiny_scene()).renderer is r


def test_sim_camera_with_the_cache_captures_the_same_frames(tmp_path):
    def capture(renderer) -> tuple[list, dict]:
        cam = SimCamera(tiny_scene(), PanRig(height_m=1.0, yaw_offset_deg=90.0),
                        SimPanServo(seed=1), depth_config=small_config(), renderer=renderer,
                        seed=3)
        frames = []
        for _ in range(3):
            frames.append(cam.capture())
            cam.servo.rotate(5.0)
        return frames, cam.rng.bit_generator.state

    plain, plain_state = capture(render_frame)
    cache = RenderCache(tmp_path)
    for expect in ((0, 3), (3, 3)):
        frames, state = capture(cache)
        assert (cache.hits, cache.misses) == expect
        assert state == plain_state
        for a, b in zip(plain, frames, strict=True):
            assert np.array_equal(a.depth, b.depth) and np.array_equal(a.rgb, b.rgb)
            assert np.array_equal(a.T_world_cam, b.T_world_cam)
            assert a.meta == b.meta and a.intrinsics == b.intrinsics


def test_uncacheable_calls_go_straight_to_the_renderer(tmp_path):
    calls = []

    def renderer(scene, T_world_cam, rng, **kw):
        calls.append(kw)
        return "not a RenderResult"

    cache = RenderCache(tmp_path, renderer=renderer)
    assert cache(tiny_scene(), POSE, None) == "not a RenderResult"  # no generator state
    assert cache(tiny_scene(), POSE, np.random.default_rng(0)) == "not a RenderResult"
    assert cache.entries() == [] and len(calls) == 2
    shipped = pickle.loads(pickle.dumps(RenderCache(tmp_path)))  # to spawned workers
    assert shipped.folder == cache.folder and shipped.renderer is render_frame


def test_reproduce_turns_the_cache_on_unless_told_otherwise(tmp_path, monkeypatch, capsys):
    from labkit.runner import reproduce

    seen = []
    monkeypatch.setattr(reproduce, "_reproduce",
                        lambda **kw: seen.append(os.environ.get("LABKIT_RENDER_CACHE")) or [])
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.delenv("LABKIT_RENDER_CACHE", raising=False)
    assert reproduce.reproduce() == []
    assert seen[-1] == str(tmp_path / "xdg" / "labkit" / "renders")
    assert "LABKIT_RENDER_CACHE" not in os.environ  # restored for the caller
    out = capsys.readouterr().out
    assert str(tmp_path / "xdg" / "labkit" / "renders") in out and "=off" in out
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert reproduce.default_render_cache() == Path.home() / ".cache" / "labkit" / "renders"
    monkeypatch.setenv("LABKIT_RENDER_CACHE", "off")
    reproduce.reproduce()
    assert seen[-1] == "off" and os.environ["LABKIT_RENDER_CACHE"] == "off"
    assert "render cache: off" in capsys.readouterr().out
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("LABKIT_RENDER_CACHE", "mine")
    reproduce.reproduce()
    assert seen[-1] == str(tmp_path.resolve() / "mine")  # kernels run elsewhere: absolute
    assert os.environ["LABKIT_RENDER_CACHE"] == "mine"
