"""Scene families that real indoor recordings contain and the random rooms lack.

Two families for training and held-out tests of depth models, each a generator of one scene
from a seed and a split (``"train"`` / ``"test"``, disjoint random streams), surfaced partly
with real photographs (:mod:`labkit.sim.photos`):

- :func:`random_clutter`: close range, a desk or a shelf against a wall with 4-14 small
  objects on it (boxes, cans, balls, rolls of 3-25 cm), seen from 0.35-1.0 m, looking down;
- :func:`random_corridor`: a corridor 1.2-2.6 m wide and 6-14 m long with doors, cabinets
  and boxes along its walls at 1-4 m, seen along its length from 0.2-1.6 m above the floor
  (the low cameras see the floor at grazing angles).

``meta["T_world_cam_start"]`` is each scene's start camera; :func:`family_pose` draws
training poses around it.
"""

from __future__ import annotations

import math

import numpy as np

from labkit.errors import ConfigError
from labkit.poses import look_at
from labkit.sim.photos import GREY_PHOTOS, PHOTOS
from labkit.sim.scene import Light, Material, Scene, box, box_minmax, cylinder, rod
from labkit.sim.scenes._common import _SALT_TEST, _SALT_TRAIN, _plane
from labkit.sim.scenes.objects import _sphere
from labkit.sim.scenes.random import _ROOM_MATERIALS, _VIGNETTE_MATERIALS, _rand_material

__all__ = ["FAMILIES", "random_clutter", "random_corridor", "family_pose"]

#: salts of the two families' random streams (beside the splits' own)
_SALT_CLUTTER = 0xC1_077E
_SALT_CORRIDOR = 0xC0_441D
#: the surfaces' photographs: textures for walls and floors, pictures for objects and posters
_SURFACE_PHOTOS = ("brick", "gravel", "grass", "moon", "page", "text", "coins")
_PICTURE_PHOTOS = tuple(p for p in PHOTOS if p not in GREY_PHOTOS) + ("camera", "page", "text")


def _rng(seed: int, split: str, salt: int, family: str) -> np.random.Generator:
    if split not in ("train", "test"):
        raise ConfigError(f"{family}: split={split!r}; choose 'train' or 'test'")
    return np.random.default_rng([int(seed), _SALT_TRAIN if split == "train" else _SALT_TEST,
                                  salt])


def _material(rng: np.random.Generator, name: str, photo_p: float, photos=_SURFACE_PHOTOS,
              scale=(0.3, 1.5), small: bool = False) -> Material:
    """A photograph with probability ``photo_p`` (tinted from a random colour), else a random
    procedural or plain material of the random rooms' (``small``: the vignettes')."""
    if rng.uniform() < photo_p:
        light = tuple(np.clip(rng.uniform(0.35, 1.0, 3), 0, 1))
        dark = tuple(np.clip(np.asarray(light) * rng.uniform(0.05, 0.5), 0, 1))
        name_ = str(photos[int(rng.integers(len(photos)))])
        return Material(name, light, texture=f"photo:{name_}", albedo2=dark,
                        texture_scale_m=float(rng.uniform(*scale)),
                        surface="shiny" if rng.uniform() < 0.05 else "matte")
    return _rand_material(rng, name, 0.6, **(_VIGNETTE_MATERIALS if small else _ROOM_MATERIALS))


def _lights(rng: np.random.Generator, points) -> list[Light]:
    out = []
    for k, p in enumerate(points):
        power = rng.uniform(0.8, 2.6) if k == 0 else rng.uniform(0.2, 0.9)
        out.append(Light("point", tuple(float(c) for c in p), intensity=float(power),
                         cast_shadows=k == 0))
    return out


def _shell(sc: Scene, rng, X: float, y0: float, y1: float, H: float, photo_p: float) -> None:
    """Floor, ceiling and four walls of the box ``[-X, X] x [y0, y1] x [0, H]``."""
    t = 0.1
    sc.add(box_minmax((-X - t, y0 - t, -t), (X + t, y1 + t, 0)), "floor",
           _material(rng, "floor", photo_p), region="floor")
    sc.add(box_minmax((-X - t, y0 - t, H), (X + t, y1 + t, H + t)), "ceiling",
           Material("ceiling", (0.9, 0.9, 0.9), surface="textureless"), region="ceiling")
    wall = sc.add_material(_material(rng, "walls", photo_p * 0.6))
    sc.add(box_minmax((-X - t, y0, 0), (-X, y1, H)), "wall_west", wall, region="wall")
    sc.add(box_minmax((X, y0, 0), (X + t, y1, H)), "wall_east", wall, region="wall")
    sc.add(box_minmax((-X - t, y0 - t, 0), (X + t, y0, H)), "wall_south", wall, region="wall")
    sc.add(box_minmax((-X - t, y1, 0), (X + t, y1 + t, H)), "wall_north", wall, region="wall")


def _small_object(sc: Scene, rng, k: int, x: float, y: float, z0: float, mat) -> None:
    """A box, a can, a ball or a lying roll of 3-25 cm standing at ``(x, y, z0)``."""
    kind = int(rng.integers(4))
    if kind == 0:
        size = rng.uniform([0.04, 0.04, 0.03], [0.25, 0.2, 0.25])
        sc.add(box(size, (x, y, z0 + size[2] / 2), yaw_rad=float(rng.uniform(-1.5, 1.5))),
               f"item_box_{k}", mat)
    elif kind == 1:
        r, h = float(rng.uniform(0.02, 0.08)), float(rng.uniform(0.05, 0.25))
        sc.add(cylinder(r, h, (x, y, z0), 24), f"item_can_{k}", mat)
    elif kind == 2:
        r = float(rng.uniform(0.02, 0.08))
        sc.add(_sphere(r, (x, y, z0 + r)), f"item_ball_{k}", mat)
    else:
        r, ln = float(rng.uniform(0.015, 0.05)), float(rng.uniform(0.08, 0.3))
        a = float(rng.uniform(-math.pi, math.pi))
        d = np.array([math.cos(a), math.sin(a), 0.0]) * ln / 2
        c = np.array([x, y, z0 + r])
        sc.add(rod(c - d, c + d, r, 16), f"item_roll_{k}", mat)


def random_clutter(seed: int, split: str = "train") -> Scene:
    """A desk or a shelf against the north wall of a small room, 4-14 small objects on it, and
    a start camera 0.35-1.0 m away looking down at them (module docstring)."""
    rng = _rng(seed, split, _SALT_CLUTTER, "random_clutter")
    X, Y = float(rng.uniform(1.2, 2.5)), float(rng.uniform(1.5, 3.0))
    H = float(rng.uniform(2.3, 2.9))
    sc = Scene(name=f"random_clutter_{split}_{seed}", ambient=float(rng.uniform(0.15, 0.4)))
    _shell(sc, rng, X, -Y, Y, H, 0.6)
    w, dpt = float(rng.uniform(0.8, min(2.0, 2 * X - 0.2))), float(rng.uniform(0.4, 0.8))
    top_z = float(rng.uniform(0.45, 0.95))
    top = _material(rng, "desk", 0.5, small=True)
    y_c = Y - dpt / 2
    shelf = rng.uniform() < 0.35
    sc.add(box((w, dpt, 0.04), (0.0, y_c, top_z - 0.02)), "desk_top", top, region="support")
    if shelf:  # a shelf unit: a second board above, sides
        sc.add(box((w, dpt, 0.03), (0.0, y_c, top_z + 0.45)), "shelf_board", top,
               region="support")
        for s in (-1, 1):
            sc.add(box((0.03, dpt, top_z + 0.5), (s * (w / 2 - 0.015), y_c, (top_z + 0.5) / 2)),
                   f"shelf_side_{s}", top, region="support")
    else:
        for sx in (-1, 1):
            for sy in (-1, 1):
                sc.add(box((0.04, 0.04, top_z - 0.04),
                           (sx * (w / 2 - 0.03), y_c + sy * (dpt / 2 - 0.03), (top_z - 0.04) / 2)),
                       f"desk_leg_{sx}_{sy}", top, region="support")
    if rng.uniform() < 0.5:  # a poster or picture on the wall behind
        pw, ph = float(rng.uniform(0.3, 1.0)), float(rng.uniform(0.25, 0.8))
        pic = _material(rng, "picture", 1.0, photos=_PICTURE_PHOTOS, scale=(ph, ph))
        sc.add(box_minmax((-pw / 2, Y - 0.01, top_z + 0.1), (pw / 2, Y, top_z + 0.1 + ph)),
               "picture", pic, region="wall")
    for k in range(int(rng.integers(4, 15))):
        mat = _material(rng, f"item_{k}", 0.3, photos=_PICTURE_PHOTOS, scale=(0.05, 0.3),
                        small=True)
        x = float(rng.uniform(-w / 2 + 0.06, w / 2 - 0.06))
        y = float(rng.uniform(y_c - dpt / 2 + 0.05, y_c + dpt / 2 - 0.05))
        _small_object(sc, rng, k, x, y, top_z, mat)
    sc.lights = _lights(rng, [(rng.uniform(-X / 2, X / 2), rng.uniform(-Y / 2, Y / 2), H - 0.1),
                              (rng.uniform(-X, X) * 0.8, -Y * 0.6, rng.uniform(1.0, H - 0.2))])
    dist = float(rng.uniform(0.35, 1.0))
    pitch = float(rng.uniform(0.3, 0.9))  # below the horizon
    cam_z = top_z + dist * math.sin(pitch)
    cam = np.array([float(rng.uniform(-0.2, 0.2)), y_c - dist * math.cos(pitch), cam_z])
    target = np.array([float(rng.uniform(-0.15, 0.15)), y_c, top_z])
    sc.planes = {"floor": _plane((0, 0, 1), (0, 0, 0)), "far_wall": _plane((0, -1, 0), (0, Y, 0))}
    sc.meta.update(T_world_cam_start=look_at(cam, target), size_m=(2 * X, 2 * Y, H),
                   interior_box=(np.array([-X, -Y, 0.0]), np.array([X, Y, H])),
                   far_wall_id=sc.object("wall_north").object_id, split=split, seed=int(seed),
                   family="clutter")
    return sc


def random_corridor(seed: int, split: str = "train") -> Scene:
    """A corridor with doors, cabinets and boxes along its walls, seen along its length from
    a low or a standing height (module docstring)."""
    rng = _rng(seed, split, _SALT_CORRIDOR, "random_corridor")
    X, L = float(rng.uniform(0.6, 1.3)), float(rng.uniform(6.0, 14.0))
    H = float(rng.uniform(2.3, 3.0))
    sc = Scene(name=f"random_corridor_{split}_{seed}", ambient=float(rng.uniform(0.15, 0.35)))
    _shell(sc, rng, X, -0.5, L, H, 0.5)
    door = _material(rng, "doors", 0.3, small=True)
    y = float(rng.uniform(0.5, 2.0))
    k = 0
    while y < L - 1.0:  # doors recessed into the side walls, cabinets and boxes in front
        side = 1 if rng.uniform() < 0.5 else -1
        if rng.uniform() < 0.5:
            dw = float(rng.uniform(0.8, 1.0))
            sc.add(box_minmax((side * X - 0.02 if side > 0 else -X, y, 0.0),
                              (X if side > 0 else -X + 0.02, y + dw, 2.05)),
                   f"door_{k}", door, region="wall")
        else:
            size = rng.uniform([0.3, 0.4, 0.3], [0.6, 1.2, 1.6])
            mat = _material(rng, f"cabinet_{k}", 0.3, photos=_PICTURE_PHOTOS, scale=(0.3, 1.0),
                            small=True)
            sc.add(box(size, (side * (X - size[0] / 2), y + size[1] / 2, size[2] / 2)),
                   f"cabinet_{k}", mat)
        y += float(rng.uniform(0.8, 2.5))
        k += 1
    lights = [(0.0, float(yy), H - 0.1) for yy in np.arange(1.0, L, rng.uniform(2.0, 4.0))]
    sc.lights = _lights(rng, lights[:4])
    cam_z = float(rng.uniform(0.2, 1.6))
    pitch = float(rng.uniform(-0.25, 0.05))
    yaw = float(rng.uniform(-0.2, 0.2))
    d = np.array([math.sin(yaw) * math.cos(pitch), math.cos(yaw) * math.cos(pitch),
                  math.sin(pitch)])
    cam = np.array([float(rng.uniform(-X + 0.3, X - 0.3)), 0.0, cam_z])
    sc.planes = {"floor": _plane((0, 0, 1), (0, 0, 0)), "far_wall": _plane((0, -1, 0), (0, L, 0))}
    sc.meta.update(T_world_cam_start=look_at(cam, cam + d), size_m=(2 * X, L + 0.5, H),
                   interior_box=(np.array([-X, -0.5, 0.0]), np.array([X, L, H])),
                   far_wall_id=sc.object("wall_north").object_id, split=split, seed=int(seed),
                   family="corridor")
    return sc


#: the families by name (``train-depth``'s ``n_clutter`` and ``n_corridors``)
FAMILIES = {"clutter": random_clutter, "corridor": random_corridor}


def family_pose(scene: Scene, rng: np.random.Generator) -> np.ndarray:
    """A training pose near a family scene's start camera: moved by up to ``0.3 step`` along
    each axis and up to ``step`` forward (``step`` 0.15 m at a desk, 1 m in a corridor), kept
    0.15 m above the floor, turned by up to 0.15 rad of yaw and of pitch."""
    T0 = np.asarray(scene.meta["T_world_cam_start"], dtype=np.float64)
    c, fwd = T0[:3, 3], T0[:3, 2]
    step = 0.15 if scene.meta.get("family") == "clutter" else 1.0
    c = c + 0.3 * rng.uniform(-step, step, 3) + fwd * rng.uniform(0, step)
    c[2] = max(c[2], 0.15)
    yaw, pitch = rng.uniform(-0.15, 0.15, 2)
    cy, sy = math.cos(yaw), math.sin(yaw)
    d = np.array([cy * fwd[0] - sy * fwd[1], sy * fwd[0] + cy * fwd[1], fwd[2] + pitch])
    return look_at(c, c + d / np.linalg.norm(d))
