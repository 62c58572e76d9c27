"""The room and the office of Experiments 2 and 3."""

from __future__ import annotations

import numpy as np

from labkit.errors import ConfigError
from labkit.sim.scene import Light, Material, Scene, box, box_minmax, cylinder
from labkit.sim.scenes._common import _plane

# --------------------------------------------------------------------------------------------
# The room
# --------------------------------------------------------------------------------------------


def _wall_with_openings(sc: Scene, name: str, axis: int, coord: float, outward: float,
                        span: tuple[float, float], height: float, openings, mat: int,
                        thickness: float = 0.1) -> None:
    """A wall plane at ``x`` (axis 0) or ``y`` (axis 1) = coord, cut by rectangular openings.

    ``openings``: list of (a0, a1, z0, z1) in the wall's horizontal coordinate and height. The
    wall is built from boxes of ``thickness`` behind the interior face (towards ``outward``).
    """
    a0, a1 = span
    pieces = []
    cuts = sorted(openings)
    # vertical strips between openings, and above/below each opening
    edges = [a0]
    for o in cuts:
        edges += [o[0], o[1]]
    edges.append(a1)
    for i in range(0, len(edges), 2):
        if edges[i + 1] - edges[i] > 1e-6:
            pieces.append((edges[i], edges[i + 1], 0.0, height))
    for o0, o1, z0, z1 in cuts:
        if z0 > 1e-6:
            pieces.append((o0, o1, 0.0, z0))
        if z1 < height - 1e-6:
            pieces.append((o0, o1, z1, height))
    w0, w1 = sorted((coord, coord + outward * thickness))
    for k, (p0, p1, z0, z1) in enumerate(pieces):
        if axis == 0:
            m = box_minmax((w0, p0, z0), (w1, p1, z1))
        else:
            m = box_minmax((p0, w0, z0), (p1, w1, z1))
        sc.add(m, name if k == 0 else f"{name}_part{k}", mat, region="wall")


def _room_shell(sc: Scene, jit, X: float, Y: float, H: float, seed: int, floor_texture: str):
    """The room's floor, ceiling, four walls (a door north, two windows east) and the corridor
    behind the door, into ``sc``; ``jit`` draws the openings' jitter in this order. Returns
    the door and the two windows as ``(a0, a1, z0, z1)``."""
    paint = sc.add_material(Material("wall_paint", (0.82, 0.8, 0.76), surface="textureless"))
    paint2 = sc.add_material(Material("wall_paint_warm", (0.8, 0.74, 0.64), surface="textureless"))
    if floor_texture == "wood":
        floor_mat = Material("oak_floor", (0.62, 0.45, 0.3), texture="wood",
                             albedo2=(0.4, 0.27, 0.16), texture_scale_m=0.15, seed=seed)
    else:
        floor_mat = Material("floor_tiles", (0.8, 0.78, 0.74), texture="tiles",
                             albedo2=(0.35, 0.33, 0.3), texture_scale_m=0.3, seed=seed)
    t = 0.1
    floor_id = sc.add_material(floor_mat)
    sc.add(box_minmax((-X - t, -Y - t, -t), (X + t, Y + t, 0.0)), "floor", floor_id,
           region="floor")
    sc.add(box_minmax((-X - t, -Y - t, H), (X + t, Y + t, H + t)), "ceiling",
           Material("ceiling_white", (0.9, 0.9, 0.9), surface="textureless"), region="ceiling")
    _wall_with_openings(sc, "wall_west", 0, -X, -1, (-Y - t, Y + t), H, [], paint)
    _wall_with_openings(sc, "wall_south", 1, -Y, -1, (-X, X), H, [], paint)
    door = (0.6 + jit(), 1.5 + jit(), 0.0, 2.05)
    _wall_with_openings(sc, "wall_north", 1, Y, +1, (-X, X), H, [door], paint2)
    win1 = (-1.1 + jit(), -0.3 + jit(), 0.9, 2.0)
    win2 = (0.4 + jit(), 1.2 + jit(), 0.9, 2.0)
    _wall_with_openings(sc, "wall_east", 0, X, +1, (-Y - t, Y + t), H, [win1, win2], paint2)
    glass = sc.add_material(Material("dark_glass", (0.04, 0.05, 0.06), surface="shiny",
                                     specular=0.8, shininess=120))
    for k, (a0, a1, z0, z1) in enumerate((win1, win2)):
        sc.add(box_minmax((X + 0.05, a0, z0), (X + 0.06, a1, z1)), f"window_{k + 1}", glass,
               region="wall")
    # corridor behind the door
    d0, d1 = door[0] - 0.3, door[1] + 0.3
    sc.add(box_minmax((d0, Y + 1.3, 0), (d1, Y + 1.4, H)), "corridor_wall", paint2, region="wall")
    sc.add(box_minmax((d0 - 0.1, Y + t, 0), (d0, Y + 1.3, H)), "corridor_side_a", paint2,
           region="wall")
    sc.add(box_minmax((d1, Y + t, 0), (d1 + 0.1, Y + 1.3, H)), "corridor_side_b", paint2,
           region="wall")
    sc.add(box_minmax((d0, Y, -t), (d1, Y + 1.3, 0)), "corridor_floor", floor_id,
           region="floor")
    return door, win1, win2


def _room_furniture(sc: Scene, jit, X: float, Y: float, seed: int) -> None:
    """The room's desk, monitor, chair, dresser, filing cabinet, cartons and bookshelf, into
    ``sc``; ``jit`` draws their jitter in this order."""
    wood = sc.add_material(Material("desk_wood", (0.55, 0.38, 0.22), texture="wood",
                                    albedo2=(0.38, 0.24, 0.12), texture_scale_m=0.12,
                                    seed=seed + 1))
    # desk against the south wall, 0.15 m away from it
    dx = -0.6 + jit()
    dy = -Y + 0.15 + 0.35
    sc.add(box((1.4, 0.7, 0.04), (dx, dy, 0.74)), "desk_top", wood)
    for k, (sx, sy) in enumerate(((-1, -1), (-1, 1), (1, -1), (1, 1))):
        sc.add(box((0.05, 0.05, 0.72), (dx + sx * 0.65, dy + sy * 0.3, 0.36)), f"desk_leg_{k}",
               wood)
    monitor = sc.add_material(Material("monitor_black", (0.03, 0.03, 0.035), surface="dark",
                                       specular=0.6, shininess=80))
    sc.add(box((0.62, 0.04, 0.38), (dx, dy - 0.12, 0.76 + 0.08 + 0.19)), "monitor", monitor)
    sc.add(box((0.06, 0.06, 0.1), (dx, dy - 0.12, 0.81)), "monitor_stand", monitor)
    chair = sc.add_material(Material("chair_fabric", (0.2, 0.3, 0.45), texture="noise",
                                     albedo2=(0.12, 0.2, 0.32), texture_scale_m=0.05))
    cx, cy = dx + 0.1 + jit(), dy + 0.65 + jit()
    sc.add(box((0.48, 0.48, 0.08), (cx, cy, 0.46)), "chair_seat", chair)
    sc.add(box((0.48, 0.06, 0.5), (cx, cy + 0.22, 0.75)), "chair_back", chair)
    sc.add(cylinder(0.03, 0.42, (cx, cy, 0.0)), "chair_post", monitor)
    # dresser against the west wall
    dres = sc.add_material(Material("dresser_white", (0.85, 0.84, 0.8), texture="stripes",
                                    albedo2=(0.7, 0.69, 0.66), texture_scale_m=0.25))
    ry = 0.5 + jit()
    sc.add(box((0.5, 1.1, 0.85), (-X + 0.12 + 0.25, ry, 0.425)), "dresser", dres)
    # filing cabinet in the north-west corner region
    metal = sc.add_material(Material("cabinet_metal", (0.55, 0.57, 0.6), surface="shiny",
                                     specular=0.5, shininess=60))
    sc.add(box((0.45, 0.6, 1.3), (-1.1 + jit(), Y - 0.1 - 0.3, 0.65)), "filing_cabinet", metal)
    # cartons on the floor near the east wall
    card = sc.add_material(Material("cardboard", (0.66, 0.5, 0.32), texture="noise",
                                    albedo2=(0.55, 0.4, 0.24), texture_scale_m=0.08))
    bx, by = X - 0.45, -Y + 0.55
    sc.add(box((0.5, 0.4, 0.35), (bx + jit(), by, 0.175), yaw_rad=0.1), "carton_1", card)
    sc.add(box((0.4, 0.35, 0.3), (bx - 0.55 + jit(), by + 0.1, 0.15), yaw_rad=-0.25), "carton_2",
           card)
    sc.add(box((0.35, 0.3, 0.25), (bx + jit(), by + 0.02, 0.35 + 0.125), yaw_rad=0.3), "carton_3",
           card)
    # low bookshelf on the east wall between the windows' bottoms
    shelf = sc.add_material(Material("shelf_books", (0.6, 0.2, 0.2), texture="stripes",
                                     albedo2=(0.2, 0.35, 0.55), texture_scale_m=0.06))
    sc.add(box((0.3, 0.9, 0.8), (X - 0.2, 0.55 + jit(), 0.4)), "bookshelf", shelf)


def room(
    seed: int = 0,
    size_x_m: float = 4.0,
    size_y_m: float = 3.5,
    height_m: float = 2.6,
    floor_texture: str = "wood",
) -> Scene:
    """A furnished room for the pan and hop-and-spin scans.

    The room spans ``x in [-size_x/2, size_x/2]``, ``y in [-size_y/2, size_y/2]``,
    ``z in [0, height]`` (default 4 x 3.5 x 2.6 m). Walls:

    - ``wall_west`` (x = -2) and ``wall_south`` (y = -1.75): plain, textureless, no openings
      (``scene.meta["plain_walls"]``);
    - ``wall_north`` (y = +1.75): a door opening 0.9 x 2.05 m onto a corridor (its far wall
      ``corridor_wall`` 1.2 m behind);
    - ``wall_east`` (x = +2): two windows with dark glass panes recessed in the opening.

    Furniture, set slightly away from the walls so a 360 deg scan from near (0, 0, 1.2-1.5)
    leaves real occlusion holes: a desk with a dark shiny monitor and a chair, a dresser, a
    filing cabinet (shiny metal), cartons on the floor, a low bookshelf. Floor: wood planks
    (``floor_texture`` "wood" or "tiles"); ceiling plain white; one ceiling light plus a
    window light.

    ``scene.planes`` holds the true interior planes of the four walls, the floor and the
    ceiling (``n @ p + d = 0``, ``n`` into the room). ``scene.meta["interior_box"]`` is the
    room's inside as ``(min, max)``: pass it as ``scene.sample_surface(n, rng,
    within=...)`` to sample only surfaces a scan from inside can ever see (the outer faces of
    the wall slabs and the corridor are dropped).

    Parameters
    ----------
    seed : int, default 0
        Jitters furniture positions (a few cm) and colours.
    size_x_m, size_y_m, height_m : float, metres, default 4.0, 3.5, 2.6
    floor_texture : {"wood", "tiles"}, default "wood"
    """
    if size_x_m < 3.0 or size_y_m < 2.8 or not 2.2 <= height_m <= 4.0:
        raise ConfigError(
            f"room: size {size_x_m} x {size_y_m} x {height_m} m is too small for the furniture; "
            "use size_x_m >= 3, size_y_m >= 2.8, height_m in [2.2, 4]"
        )
    if floor_texture not in ("wood", "tiles"):
        raise ConfigError(f"room: floor_texture={floor_texture!r}; choose 'wood' or 'tiles'")
    rng = np.random.default_rng([int(seed), 0x400])
    jit = lambda s=0.04: rng.uniform(-s, s)  # noqa: E731
    X, Y, H = size_x_m / 2, size_y_m / 2, height_m
    sc = Scene(name=f"room_{seed}", ambient=0.28)
    door, win1, win2 = _room_shell(sc, jit, X, Y, H, int(seed), floor_texture)
    _room_furniture(sc, jit, X, Y, int(seed))

    sc.lights = [
        Light("point", (0.2, 0.1, H - 0.15), intensity=2.2),
        Light("directional", direction=(-1.0, 0.2, -0.6), intensity=0.35, color=(1.0, 0.97, 0.9),
              cast_shadows=False),
    ]
    sc.planes = {
        "floor": _plane((0, 0, 1), (0, 0, 0)),
        "ceiling": _plane((0, 0, -1), (0, 0, H)),
        "wall_west": _plane((1, 0, 0), (-X, 0, 0)),
        "wall_east": _plane((-1, 0, 0), (X, 0, 0)),
        "wall_south": _plane((0, 1, 0), (0, -Y, 0)),
        "wall_north": _plane((0, -1, 0), (0, Y, 0)),
    }
    sc.meta.update(
        plain_walls=["wall_west", "wall_south"],
        size_m=(size_x_m, size_y_m, height_m),
        interior_box=(np.array([-X, -Y, 0.0]), np.array([X, Y, H])),
        scan_centre=np.array([0.0, 0.0, 1.35]),
        door=door, windows=(win1, win2), seed=int(seed),
    )
    return sc


#: where :func:`office_room` puts the furniture it adds to :func:`room`, by name: centre
#: (x, y) in metres; the rover's hops run along y = 0 from x = -1.0 (the long traverse) or
#: x = -0.2 (the mission), so everything stands at least 0.55 m off that line
OFFICE_FURNITURE = {
    "chair_2": (0.35, 0.72),
    "pedestal": (-0.8, 0.66),
    "waste_bin": (0.5, -0.62),
    "side_table": (1.0, -0.68),
    "backpack": (-0.2, 0.62),
    "box_floor": (1.05, 0.62),
}


def office_room(seed: int = 0) -> Scene:
    """:func:`room` furnished as a used office, for the hop-and-spin study: the same walls,
    windows (dark glass: depth drops out), monitor (dark, specular), desk, dresser, cabinet,
    cartons and bookshelf, plus six things that stand in the middle of the room, 0.55-0.75 m
    from the rover's line (:data:`OFFICE_FURNITURE`): a second office chair, a drawer
    pedestal, a waste bin, a round side table, a backpack and a box on the floor.

    Why: a camera 0.3 m above the floor sees the walls past everything that stands on the
    floor. Furniture against a wall hides only the wall behind it, from every reachable pose;
    a thing 0.6 m from the camera casts a shadow that widens to a metre on the wall, and a
    0.4 m hop sideways of it moves that shadow by about as much, uncovering what the first
    stop could not see. That is the effect the study's stage 3 measures (its room is not
    documented beyond a figure with two windows and a monitor); :func:`room` has too little
    of it (the study's "28 % -> 11 %" becomes 25 % -> 22 % there). ``seed`` jitters positions
    (a few cm) as in :func:`room`. The card: ``docs/scenes.md``.
    """
    sc = room(seed)
    sc.name = f"office_{seed}"
    rng = np.random.default_rng([int(seed), 0x0FF1CE])
    jit = lambda s=0.04: rng.uniform(-s, s)  # noqa: E731
    at = {k: (x + jit(), y + jit()) for k, (x, y) in OFFICE_FURNITURE.items()}
    fabric = sc.add_material(Material("chair2_fabric", (0.35, 0.18, 0.15), texture="noise",
                                      albedo2=(0.25, 0.12, 0.1), texture_scale_m=0.05))
    black = sc.add_material(Material("black_plastic", (0.05, 0.05, 0.06), surface="dark",
                                     specular=0.3, shininess=30))
    x, y = at["chair_2"]
    sc.add(box((0.5, 0.5, 0.08), (x, y, 0.47), yaw_rad=0.4), "chair_2_seat", fabric)
    sc.add(box((0.5, 0.06, 0.55), (x - 0.09, y + 0.21, 0.78), yaw_rad=0.4), "chair_2_back",
           fabric)
    sc.add(cylinder(0.03, 0.43, (x, y, 0.0)), "chair_2_post", black)
    sc.add(cylinder(0.28, 0.05, (x, y, 0.03), resolution=5), "chair_2_base", black)
    grey = sc.add_material(Material("pedestal_grey", (0.5, 0.52, 0.55), texture="stripes",
                                    albedo2=(0.42, 0.44, 0.47), texture_scale_m=0.2))
    x, y = at["pedestal"]
    sc.add(box((0.42, 0.55, 0.62), (x, y, 0.31), yaw_rad=-0.15), "pedestal", grey)
    x, y = at["waste_bin"]
    sc.add(cylinder(0.15, 0.38, (x, y, 0.0)), "waste_bin", black)
    wood = sc.add_material(Material("side_table_wood", (0.5, 0.34, 0.2), texture="wood",
                                    albedo2=(0.36, 0.22, 0.12), texture_scale_m=0.1,
                                    seed=int(seed) + 7))
    x, y = at["side_table"]
    sc.add(cylinder(0.3, 0.03, (x, y, 0.62), resolution=40), "side_table_top", wood)
    sc.add(cylinder(0.04, 0.62, (x, y, 0.0)), "side_table_post", wood)
    sc.add(cylinder(0.2, 0.03, (x, y, 0.0), resolution=24), "side_table_foot", wood)
    bag = sc.add_material(Material("backpack_nylon", (0.15, 0.25, 0.2), texture="noise",
                                   albedo2=(0.1, 0.18, 0.14), texture_scale_m=0.04))
    x, y = at["backpack"]
    sc.add(box((0.32, 0.22, 0.45), (x, y, 0.225), yaw_rad=0.5), "backpack", bag)
    card = sc.add_material(Material("box_cardboard", (0.68, 0.52, 0.34), texture="noise",
                                    albedo2=(0.56, 0.41, 0.25), texture_scale_m=0.08))
    x, y = at["box_floor"]
    sc.add(box((0.45, 0.38, 0.42), (x, y, 0.21), yaw_rad=-0.3), "box_floor", card)
    sc.meta["office_furniture"] = {k: tuple(float(c) for c in v) for k, v in at.items()}
    return sc
