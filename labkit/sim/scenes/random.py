"""Random rooms and vignettes for training depth models."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from labkit.errors import ConfigError
from labkit.poses import look_at  # re-exported: labkit.sim.look_at
from labkit.sim.scene import Light, Material, Scene, box, box_minmax, cylinder, rod
from labkit.sim.scenes._common import _SALT_TEST, _SALT_TRAIN, _SALT_VIGNETTE, _plane
from labkit.sim.scenes.objects import _sphere

# --------------------------------------------------------------------------------------------
# Random rooms
# --------------------------------------------------------------------------------------------

_PALETTE = [
    (0.8, 0.78, 0.72), (0.6, 0.7, 0.8), (0.85, 0.8, 0.6), (0.7, 0.8, 0.7), (0.9, 0.9, 0.9),
    (0.75, 0.6, 0.55), (0.5, 0.55, 0.6), (0.95, 0.9, 0.8),
]


_TEXTURES = ("checker", "tiles", "wood", "noise", "stripes")
#: the material draws of random_room (kept as they were: its stream must not change)
_ROOM_MATERIALS = dict(gain_lo=0.6, saturated_p=0.0, dark_p=0.08, dark_gain=0.1,
                       shiny_p=0.07, scale_lo_m=0.05)
#: random_vignette's: saturated object colours, a little less dark and shiny, finer textures
_VIGNETTE_MATERIALS = dict(gain_lo=0.5, saturated_p=0.35, dark_p=0.06, dark_gain=0.15,
                           shiny_p=0.06, scale_lo_m=0.03)


def _rand_material(rng: np.random.Generator, name: str, textured_p: float, *, gain_lo: float,
                   saturated_p: float, dark_p: float, dark_gain: float, shiny_p: float,
                   scale_lo_m: float) -> Material:
    """A random palette colour (times ``gain_lo..1.1``; with probability ``saturated_p`` any
    saturated colour instead), textured with probability ``textured_p``, dark with
    probability ``dark_p`` (albedo times ``dark_gain``) or else shiny with ``shiny_p``."""
    c1 = tuple(np.clip(np.asarray(_PALETTE[rng.integers(len(_PALETTE))]) *
                       rng.uniform(gain_lo, 1.1, 3), 0, 1))
    if saturated_p and rng.uniform() < saturated_p:  # cushions, bins, bags
        c1 = tuple(np.clip(rng.uniform(0.05, 0.95, 3), 0, 1))
    tex = _TEXTURES[rng.integers(len(_TEXTURES))] if rng.uniform() < textured_p else None
    c2 = tuple(np.clip(np.asarray(c1) * rng.uniform(0.3, 0.8), 0, 1))
    surf = "textureless" if tex is None else "matte"
    r = rng.uniform()
    if r < dark_p:
        surf = "dark"
        c1 = tuple(np.asarray(c1) * dark_gain)
    elif r < dark_p + shiny_p:
        surf = "shiny"
    return Material(name, c1, surface=surf, texture=tex, albedo2=c2,
                    texture_scale_m=float(rng.uniform(scale_lo_m, 0.4)),
                    seed=int(rng.integers(1 << 30)))


def random_room(seed: int, split: str = "train", n_objects: int | None = None) -> Scene:
    """A random furnished room for training or held-out testing of depth models.

    Dimensions 3-6 x 2.5-5 x 2.3-3 m, 3-9 boxes and cylinders of random sizes and materials
    (textured or plain), random wall/floor textures, 1-3 lights. The random stream is
    ``default_rng([seed, salt])`` with a salt per split, distinct from the salt of
    :func:`depth_environments`, so random rooms never repeat a study environment and the
    "train" and "test" splits never share a room.

    Parameters
    ----------
    seed : int
    split : {"train", "test"}, default "train"
    n_objects : int or None, default None (random 3-9)

    ``meta["T_world_cam_start"]`` is a level camera 0.5 m inside the south wall looking north.
    """
    if split not in ("train", "test"):
        raise ConfigError(f"random_room: split={split!r}; choose 'train' or 'test'")
    salt = _SALT_TRAIN if split == "train" else _SALT_TEST
    rng = np.random.default_rng([int(seed), salt])
    sx, sy, H = rng.uniform(3.0, 6.0), rng.uniform(2.5, 5.0), rng.uniform(2.3, 3.0)
    X, Y = sx / 2, sy / 2
    sc = Scene(name=f"random_room_{split}_{seed}", ambient=float(rng.uniform(0.15, 0.4)))

    def rand_mat(name: str, textured_p: float = 0.5) -> Material:
        return _rand_material(rng, name, textured_p, **_ROOM_MATERIALS)

    t = 0.1
    sc.add(box_minmax((-X - t, -Y - t, -t), (X + t, Y + t, 0)), "floor", rand_mat("floor", 0.9),
           region="floor")
    sc.add(box_minmax((-X - t, -Y - t, H), (X + t, Y + t, H + t)), "ceiling",
           Material("ceiling", (0.9, 0.9, 0.9), surface="textureless"), region="ceiling")
    wall = sc.add_material(rand_mat("walls", 0.3))
    sc.add(box_minmax((-X - t, -Y, 0), (-X, Y, H)), "wall_west", wall, region="wall")
    sc.add(box_minmax((X, -Y, 0), (X + t, Y, H)), "wall_east", wall, region="wall")
    sc.add(box_minmax((-X - t, -Y - t, 0), (X + t, -Y, H)), "wall_south", wall, region="wall")
    sc.add(box_minmax((-X - t, Y, 0), (X + t, Y + t, H)), "wall_north", wall, region="wall")
    n = int(rng.integers(3, 10)) if n_objects is None else int(n_objects)
    for k in range(n):
        mat = rand_mat(f"obj_{k}")
        if rng.uniform() < 0.6:
            size = rng.uniform([0.2, 0.2, 0.2], [1.2, 0.9, 1.6])
            cx = rng.uniform(-X + size[0] / 2, X - size[0] / 2)
            cy = rng.uniform(-Y + 0.8, Y - size[1] / 2)
            sc.add(box(size, (cx, cy, size[2] / 2), yaw_rad=float(rng.uniform(-0.5, 0.5))),
                   f"box_{k}", mat)
        else:
            r, hgt = rng.uniform(0.08, 0.4), rng.uniform(0.2, 1.4)
            sc.add(cylinder(r, hgt, (rng.uniform(-X + r, X - r), rng.uniform(-Y + 0.8, Y - r), 0)),
                   f"cylinder_{k}", mat)
    lights = [Light("point", (rng.uniform(-X / 2, X / 2), rng.uniform(-Y / 2, Y / 2), H - 0.1),
                    intensity=float(rng.uniform(1.2, 3.0)))]
    for _ in range(int(rng.integers(0, 3))):
        lights.append(Light("point", (rng.uniform(-X, X) * 0.8, rng.uniform(-Y, Y) * 0.8,
                                      rng.uniform(1.0, H - 0.2)),
                            intensity=float(rng.uniform(0.3, 1.0)), cast_shadows=False))
    sc.lights = lights
    sc.planes = {
        "floor": _plane((0, 0, 1), (0, 0, 0)),
        "wall_north": _plane((0, -1, 0), (0, Y, 0)),
        "far_wall": _plane((0, -1, 0), (0, Y, 0)),
    }
    cam_h = float(rng.uniform(0.4, 1.5))
    sc.meta.update(
        T_world_cam_start=look_at((0.0, -Y + 0.5, cam_h), (0.0, Y, cam_h)),
        far_wall_id=sc.object("wall_north").object_id,
        far_wall_distance_m=2 * Y - 0.5,
        size_m=(sx, sy, H), split=split, seed=int(seed),
        interior_box=(np.array([-X, -Y, 0.0]), np.array([X, Y, H])),
    )
    return sc


def random_rooms(n: int, seed: int = 0, split: str = "train") -> Iterator[Scene]:
    """Yield ``n`` random rooms ``random_room(seed + i, split)`` for i in 0..n-1."""
    for i in range(int(n)):
        yield random_room(int(seed) + i, split=split)




def _vignette_material(rng: np.random.Generator, name: str, textured_p: float) -> Material:
    return _rand_material(rng, name, textured_p, **_VIGNETTE_MATERIALS)


def _vignette_shell(
    sc: Scene, rng: np.random.Generator, D: float, X: float, H: float, back: float
) -> tuple[Material, Material | None]:
    """The far wall ``D`` ahead, side and back walls, floor, ceiling and (40 %) a panel flush
    on the far wall. Returns ``(far-wall material, panel material or None)``."""
    t = 0.1
    wall = _vignette_material(rng, "far_wall", 0.25)
    sc.add(box_minmax((-X, D, 0), (X, D + t, H)), "far_wall", wall, region="wall")
    side = _vignette_material(rng, "side_walls", 0.25) if rng.uniform() < 0.5 else wall
    sc.add(box_minmax((-X - t, back, 0), (-X, D + t, H)), "wall_west", side, region="wall")
    sc.add(box_minmax((X, back, 0), (X + t, D + t, H)), "wall_east", side, region="wall")
    sc.add(box_minmax((-X - t, back - t, 0), (X + t, back, H)), "wall_back", side, region="wall")
    sc.add(box_minmax((-X, back, -t), (X, D, 0)), "floor", _vignette_material(rng, "floor", 0.85),
           region="floor")
    sc.add(box_minmax((-X, back, H), (X, D, H + t)), "ceiling",
           Material("ceiling", (0.9, 0.9, 0.9), surface="textureless"), region="ceiling")
    panel = None
    if rng.uniform() < 0.4:  # panelling or a poster flush on the far wall
        pw, ph = rng.uniform(0.6, 2 * X - 0.2), rng.uniform(0.5, 1.6)
        px, pz = rng.uniform(-X + pw / 2, X - pw / 2), rng.uniform(0.0, 0.8)
        panel = _vignette_material(rng, "wall_panel", 0.8)
        sc.add(box_minmax((px - pw / 2, D - 0.02, pz), (px + pw / 2, D, pz + ph)), "wall_panel",
               panel, region="wall")
    return wall, panel


#: (x, y, z_top, half size) of the tops later objects may stand on
_Top = tuple[float, float, float, float]


def _stack_on(rng: np.random.Generator, tops: list[_Top], p: float, x: float, y: float):
    """With probability ``p`` (when there are tops) one of ``tops`` to stand on, else the
    floor at ``(x, y)``: ``(x, y, z0, half size or None)``."""
    if tops and rng.uniform() < p:
        return tops[int(rng.integers(len(tops)))]
    return x, y, 0.0, None


def _add_sofa(sc, rng, k, mat, x, y, D, tops) -> None:
    """A low block with a back, against the far wall."""
    w, dpt = rng.uniform(0.8, 2.0), rng.uniform(0.5, 0.9)
    sh = rng.uniform(0.3, 0.5)
    sc.add(box((w, dpt, sh), (x, D - dpt / 2, sh / 2)), f"sofa_seat_{k}", mat)
    sc.add(box((w, 0.2, sh + 0.4), (x, D - 0.1, (sh + 0.4) / 2)), f"sofa_back_{k}", mat)
    tops.append((x, D - dpt / 2 - 0.05, sh, 0.25))


def _add_table(sc, rng, k, mat, x, y, D, tops) -> None:
    """A table top on four legs."""
    w, dpt, th = rng.uniform(0.4, 1.2), rng.uniform(0.4, 0.8), rng.uniform(0.4, 0.8)
    sc.add(box((w, dpt, 0.04), (x, y, th - 0.02)), f"table_top_{k}", mat)
    for sx in (-1, 1):
        for sy in (-1, 1):
            sc.add(box((0.04, 0.04, th - 0.04),
                       (x + sx * (w / 2 - 0.03), y + sy * (dpt / 2 - 0.03),
                        (th - 0.04) / 2)), f"table_leg_{k}_{sx}_{sy}", mat)
    tops.append((x, y, th, min(w, dpt) / 2))


def _add_box(sc, rng, k, mat, x, y, D, tops) -> None:
    """A yawed box on the floor or (30 %) on an earlier top, no wider than it."""
    size = rng.uniform([0.1, 0.1, 0.08], [0.9, 0.7, 1.0])
    x, y, z0, hs = _stack_on(rng, tops, 0.3, x, y)
    if hs is not None:
        size[:2] = np.minimum(size[:2], 2 * hs)
    sc.add(box(size, (x, y, z0 + size[2] / 2), yaw_rad=float(rng.uniform(-0.8, 0.8))),
           f"box_{k}", mat)
    tops.append((x, y, z0 + size[2], float(min(size[:2])) / 2))


def _add_cylinder(sc, rng, k, mat, x, y, D, tops) -> None:
    """An upright cylinder on the floor or (30 %) on an earlier top, no wider than it."""
    r, hh = float(rng.uniform(0.03, 0.3)), float(rng.uniform(0.1, 1.2))
    x, y, z0, hs = _stack_on(rng, tops, 0.3, x, y)
    if hs is not None:
        r = min(r, hs)
    sc.add(cylinder(r, hh, (x, y, z0), 32), f"cylinder_{k}", mat)
    tops.append((x, y, z0 + hh, r))


def _add_sphere(sc, rng, k, mat, x, y, D, tops) -> None:
    """A ball on the floor or (50 %) on an earlier top."""
    r = float(rng.uniform(0.06, 0.3))
    x, y, z0, _hs = _stack_on(rng, tops, 0.5, x, y)
    sc.add(_sphere(r, (x, y, z0 + r)), f"sphere_{k}", mat)


def _add_lying(sc, rng, k, mat, x, y, D, tops) -> None:
    """A lying cylinder (a bag, a roll), half of them with rounded ends."""
    r, ln = float(rng.uniform(0.06, 0.25)), float(rng.uniform(0.2, 1.0))
    a = float(rng.uniform(-0.6, 0.6))
    d = np.array([math.cos(a), math.sin(a), 0.0]) * ln / 2
    c = np.array([x, y, r])
    sc.add(rod(c - d, c + d, r, 32), f"lying_{k}", mat)
    if rng.uniform() < 0.5:
        sc.add(_sphere(r, c - d), f"lying_end_a_{k}", mat)
        sc.add(_sphere(r, c + d), f"lying_end_b_{k}", mat)


_VIGNETTE_KINDS = ["box", "box", "cylinder", "sphere", "lying", "table", "sofa"]
_VIGNETTE_BUILDERS = {"box": _add_box, "cylinder": _add_cylinder, "sphere": _add_sphere,
                      "lying": _add_lying, "table": _add_table, "sofa": _add_sofa}


def _vignette_objects(
    sc: Scene, rng: np.random.Generator, D: float, X: float, wall: Material,
    panel: Material | None,
) -> None:
    """1-7 objects in the start camera's view between it and the far wall ``D`` ahead; now
    and then (12 %) one coloured like the wall or its panel (low contrast)."""
    tops: list[_Top] = []
    n = int(rng.integers(1, 8))
    for k in range(n):
        y = float(rng.uniform(0.5, D - 0.1))
        half_fov = 0.6 * y  # about the D4xx colour camera's half field of view
        x = float(np.clip(rng.uniform(-half_fov, half_fov), -X + 0.3, X - 0.3))
        mat = _vignette_material(rng, f"obj_{k}", 0.5)
        if rng.uniform() < 0.12:  # low contrast: coloured like the wall (or its panel)
            like = panel if panel is not None and rng.uniform() < 0.5 else wall
            mat = Material(f"obj_{k}", tuple(np.round(like.mean_albedo(), 3)))
        kind = rng.choice(_VIGNETTE_KINDS)
        _VIGNETTE_BUILDERS[str(kind)](sc, rng, k, mat, x, y, D, tops)


def _vignette_lights(
    rng: np.random.Generator, D: float, X: float, H: float, back: float
) -> list[Light]:
    """A ceiling light over the room and (70 %) a fill light behind the camera."""
    lights = [Light("point", (float(rng.uniform(-X / 2, X / 2)), D * rng.uniform(0.3, 0.7),
                              H - 0.15), intensity=float(rng.uniform(1.2, 2.8)))]
    if rng.uniform() < 0.7:
        lights.append(Light("point", (float(rng.uniform(-0.6, 0.6)), back * 0.5,
                                      float(rng.uniform(0.8, 1.8))),
                            intensity=float(rng.uniform(0.3, 1.0)), cast_shadows=False))
    return lights


def _vignette_start_pose(rng: np.random.Generator, h: float) -> np.ndarray:
    """The start camera at height ``h``: yaw +-0.3 rad about +y, pitch -0.3..+0.08 rad."""
    yaw = float(rng.uniform(-0.3, 0.3))
    pitch = float(rng.uniform(-0.3, 0.08))
    d = np.array([math.sin(yaw) * math.cos(pitch), math.cos(yaw) * math.cos(pitch),
                  math.sin(pitch)])
    return look_at((0.0, 0.0, h), np.array([0.0, 0.0, h]) + d)


def random_vignette(seed: int, split: str = "train") -> Scene:
    """A random wall-facing composition for training and held-out tests of depth models.

    A room whose far wall stands 1.0-4.0 m ahead of a start camera (height 0.3-1.5 m,
    looking roughly along +y), with 1-7 objects in the camera's view between them: boxes,
    upright and lying cylinders, spheres resting on the floor or on other objects, a
    low table, sofa-like blocks against the wall, and now and then a panel flush on the
    wall or an object coloured like what stands behind it (low contrast). The stream is
    ``default_rng([seed, split salt, vignette salt])``, disjoint from the study environments'
    and from :func:`random_room`'s.

    ``meta["T_world_cam_start"]`` is the start camera; ``meta["far_wall_distance_m"]`` the
    distance from it to the far-wall plane ``planes["far_wall"]``.
    """
    if split not in ("train", "test"):
        raise ConfigError(f"random_vignette: split={split!r}; choose 'train' or 'test'")
    salt = _SALT_TRAIN if split == "train" else _SALT_TEST
    rng = np.random.default_rng([int(seed), salt, _SALT_VIGNETTE])
    D = float(rng.uniform(1.0, 4.0))  # far wall, metres ahead of the camera
    X = float(rng.uniform(1.2, 2.8))  # half width
    H = float(rng.uniform(2.3, 3.0))
    back = -float(rng.uniform(0.5, 2.0))
    sc = Scene(name=f"random_vignette_{split}_{seed}", ambient=float(rng.uniform(0.2, 0.4)))
    wall, panel = _vignette_shell(sc, rng, D, X, H, back)
    h = float(rng.uniform(0.3, 1.5))  # camera height, drawn before the objects
    _vignette_objects(sc, rng, D, X, wall, panel)
    sc.lights = _vignette_lights(rng, D, X, H, back)
    sc.planes = {"far_wall": _plane((0, -1, 0), (0, D, 0)), "floor": _plane((0, 0, 1), (0, 0, 0))}
    sc.meta.update(
        T_world_cam_start=_vignette_start_pose(rng, h),
        far_wall_id=sc.object("far_wall").object_id,
        far_wall_distance_m=D,
        size_m=(2 * X, D - back, H),
        interior_box=(np.array([-X, back, 0.0]), np.array([X, D, H])),
        split=split,
        seed=int(seed),
    )
    return sc
