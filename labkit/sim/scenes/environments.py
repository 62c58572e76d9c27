"""Study B's five depth environments."""

from __future__ import annotations

import numpy as np

from labkit.errors import ConfigError
from labkit.poses import look_at  # re-exported: labkit.sim.look_at
from labkit.sim.scene import Light, Material, Scene, box, box_minmax, cylinder, rod
from labkit.sim.scenes._common import _SALT_ENV, _plane
from labkit.sim.scenes.objects import _sphere

# --------------------------------------------------------------------------------------------
# Study B environments
# --------------------------------------------------------------------------------------------


def _env_shell(sc: Scene, rng: np.random.Generator, wall_mat: Material, floor_mat: Material,
               wall_y: float, half_width: float, height: float) -> int:
    wall_id = sc.add(box_minmax((-half_width, wall_y, 0), (half_width, wall_y + 0.1, height)),
                     "far_wall", wall_mat, region="wall")
    side = sc.add_material(Material("side_wall", tuple(np.clip(np.asarray(wall_mat.albedo) *
                                    rng.uniform(0.9, 1.0), 0, 1)), surface="textureless"))
    sc.add(box_minmax((-half_width - 0.1, -1.5, 0), (-half_width, wall_y + 0.1, height)),
           "left_wall", side, region="wall")
    sc.add(box_minmax((half_width, -1.5, 0), (half_width + 0.1, wall_y + 0.1, height)),
           "right_wall", side, region="wall")
    sc.add(box_minmax((-half_width, -1.5, -0.1), (half_width, wall_y, 0.0)), "floor", floor_mat,
           region="floor")
    sc.add(box_minmax((-half_width, -1.5, height), (half_width, wall_y, height + 0.1)), "ceiling",
           Material("ceiling", (0.9, 0.9, 0.9), surface="textureless"), region="ceiling")
    sc.planes["far_wall"] = _plane((0, -1, 0), (0, wall_y, 0))
    sc.planes["floor"] = _plane((0, 0, 1), (0, 0, 0))
    return wall_id


def _env_furniture(sc: Scene, env: int, W: float, jit) -> None:
    """The foreground objects of environment ``env`` (its docstring's list), in front of the
    far wall at ``W``; ``jit`` draws the seed's small jitters (in this order)."""
    if env == 1:
        panel = Material("wood_panel", (0.5, 0.34, 0.2), texture="wood",
                         albedo2=(0.42, 0.28, 0.16), texture_scale_m=0.1, seed=11)
        sc.add(box_minmax((-0.9, W - 0.02, 0.0), (0.9, W, 1.1)), "wall_panel", panel,
               region="wall")
        bottle_mat = Material("bottle_brown", tuple(np.round(panel.mean_albedo(), 3)))
        bx = 0.1 + jit()
        by = W - 0.25
        sc.add(cylinder(0.035, 0.22, (bx, by, 0.0), 32), "bottle", bottle_mat)
        sc.add(cylinder(0.014, 0.06, (bx, by, 0.22), 16), "bottle_neck", bottle_mat)
        sc.add(box((0.6, 0.4, 0.45), (-0.8, W - 0.6, 0.225)), "side_table",
               Material("table_white", (0.9, 0.9, 0.88)))
        sc.meta.update(trap_object="bottle", trap_background="wall_panel")
    elif env == 2:
        couch = sc.add_material(Material("couch_fabric", (0.6, 0.15, 0.12), texture="noise",
                                         albedo2=(0.45, 0.08, 0.06), texture_scale_m=0.05))
        cx = jit(0.1)
        sc.add(box((1.8, 0.85, 0.42), (cx, W - 0.5, 0.21)), "couch_seat", couch)
        sc.add(box((1.8, 0.2, 0.45), (cx, W - 0.15, 0.62)), "couch_back", couch)
        sc.add(box((0.2, 0.85, 0.25), (cx - 0.8, W - 0.5, 0.55)), "couch_arm_l", couch)
        sc.add(box((0.2, 0.85, 0.25), (cx + 0.8, W - 0.5, 0.55)), "couch_arm_r", couch)
        sc.add(box((0.4, 0.15, 0.35), (cx + 0.3, W - 0.35, 0.6), yaw_rad=0.2), "cushion",
               Material("cushion", (0.95, 0.85, 0.2)))
    elif env == 3:
        sc.add(cylinder(0.16, 0.4, (-0.3 + jit(), W - 0.6, 0.0), 40), "bin",
               Material("bin_blue", (0.1, 0.25, 0.7)))
        sc.add(cylinder(0.12, 0.25, (0.5 + jit(), W - 0.4, 0.0), 32), "plant_pot",
               Material("terracotta", (0.7, 0.35, 0.2)))
        sc.add(_sphere(0.2, (0.5, W - 0.4, 0.45)), "plant",
               Material("leaves", (0.15, 0.5, 0.15), texture="noise",
                        albedo2=(0.05, 0.3, 0.05), texture_scale_m=0.03))
    elif env == 4:
        sc.add(box((0.5, 0.4, 0.4), (0.1 + jit(), W - 0.8, 0.2), yaw_rad=0.3), "box",
               Material("cardboard", (0.66, 0.5, 0.32), texture="noise",
                        albedo2=(0.5, 0.36, 0.2), texture_scale_m=0.08))
        sc.add(cylinder(0.17, 0.45, (-0.6 + jit(), W - 0.5, 0.0), 32), "stool",
               Material("stool_black", (0.12, 0.12, 0.12)))
    else:
        bag = Material("duffel_green", (0.15, 0.45, 0.25), texture="stripes",
                       albedo2=(0.1, 0.3, 0.16), texture_scale_m=0.3)
        bx = 0.0 + jit(0.1)
        by = W - 0.9
        sc.add(rod((bx - 0.3, by, 0.16), (bx + 0.3, by, 0.16), 0.16, 32), "duffel_bag", bag)
        sc.add(_sphere(0.16, (bx - 0.3, by, 0.16)), "duffel_end_l", bag)
        sc.add(_sphere(0.16, (bx + 0.3, by, 0.16)), "duffel_end_r", bag)
        sc.add(box((0.35, 0.22, 0.13), (0.7, W - 0.4, 0.065)), "shoe_box",
               Material("shoe_box", (0.9, 0.9, 0.92)))


def depth_environments(
    seed: int = 0,
    wall_distance_m: float = 2.0,
    camera_height_m: float = 0.6,
) -> list[Scene]:
    """The five household environments of the monocular-depth study (Study B).

    Each scene has a far wall (object ``far_wall``, plane ``planes["far_wall"]``) at
    ``wall_distance_m`` (default 2 m) ahead of the start pose
    ``scene.meta["T_world_cam_start"]`` (camera at ``(0, 0, camera_height_m)`` looking along
    +y, level), side walls, a floor, a ceiling and foreground objects; regions (wall / floor /
    foreground) are the objects' ``region`` labels (``scene.region_map(object_id)``).

    1. wood-panelled far wall with a water bottle standing right in front of the panelling and
       coloured like it (the low-contrast trap: ``meta["trap_object"] = "bottle"``,
       ``meta["trap_background"] = "wall_panel"``), a small table;
    2. a couch against the wall, a cushion;
    3. a waste bin and a plant pot;
    4. a cardboard box and a stool;
    5. a duffel bag lying on the floor and a shoe box.

    All well lit (a ceiling light and a frontal fill) and, apart from the trap, high contrast.

    Parameters
    ----------
    seed : int, default 0
        Jitters positions and colours slightly (the study's layouts stay recognisable).
    wall_distance_m : float, metres, default 2.0
    camera_height_m : float, metres, default 0.6
    """
    if not 1.0 <= wall_distance_m <= 6.0:
        raise ConfigError(f"depth_environments: wall_distance_m={wall_distance_m}; use 1..6 m")
    scenes = []
    for env in range(1, 6):
        rng = np.random.default_rng([int(seed), env, _SALT_ENV])
        jit = lambda s=0.03, rng=rng: rng.uniform(-s, s)  # noqa: E731
        sc = Scene(name=f"depth_env_{env}", ambient=0.3)
        W = wall_distance_m
        wall_colors = {1: (0.8, 0.78, 0.72), 2: (0.55, 0.68, 0.78), 3: (0.85, 0.82, 0.7),
                       4: (0.7, 0.75, 0.65), 5: (0.82, 0.7, 0.68)}
        wall_mat = Material(f"wall_{env}", wall_colors[env], surface="textureless")
        floor_kind = {1: "wood", 2: "tiles", 3: "wood", 4: "checker", 5: "tiles"}[env]
        wood = floor_kind == "wood"
        floor_mat = Material(f"floor_{env}", (0.6, 0.45, 0.32) if wood else (0.78, 0.76, 0.72),
                             texture=floor_kind,
                             albedo2=(0.38, 0.26, 0.16) if wood else (0.3, 0.3, 0.3),
                             texture_scale_m=0.2 if floor_kind != "checker" else 0.3, seed=env)
        wall_id = _env_shell(sc, rng, wall_mat, floor_mat, W, 1.8, 2.5)
        _env_furniture(sc, env, W, jit)
        sc.lights = [
            Light("point", (0.0, W * 0.5, 2.35), intensity=2.0),
            Light("point", (0.3, -0.8, 1.2), intensity=0.8, cast_shadows=False),
        ]
        sc.meta.update(
            environment=env,
            T_world_cam_start=look_at((0.0, 0.0, camera_height_m), (0.0, 1.0, camera_height_m)),
            far_wall_id=wall_id,
            far_wall_distance_m=W,
            seed=int(seed),
        )
        scenes.append(sc)
    return scenes
