"""Procedural scenes of the digital twin, each from a seed and a few named parameters.

- :func:`figurine`, :func:`bunny`: small objects on a plinth for the turntable scan (Study A,
  stage 1), inside the 0.26 x 0.26 x 0.2 m crop box centred at the world origin, z in [0, 0.2].
- :func:`room`: a furnished 4 x 3.5 x 2.6 m room (Study A, stages 2-3) with named plain walls
  and their true planes.
- :func:`depth_environments`: the five household environments of Study B, each with a far
  wall ~2 m ahead of a start pose.
- :func:`random_room` / :func:`random_rooms`: further random rooms for training and held-out
  tests, disjoint from the five study environments.
- :func:`random_vignette`: a random wall-facing composition (a far wall 1.0-4.0 m ahead,
  objects standing between it and the camera) for training and held-out tests.

World frame: z up, floor at z = 0, metres. ``scene.planes[name] = (n, d)`` with
``n @ p + d = 0`` on the plane and ``n`` pointing into free space.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from labkit.camera import look_at  # re-exported: labkit.sim.look_at
from labkit.datasets import bunny_mesh_path
from labkit.errors import ConfigError, DatasetNotFoundError
from labkit.sim.scene import Light, Material, Scene, box, box_minmax, cylinder, lathe, rod

__all__ = [
    "CROP_BOX_MIN",
    "CROP_BOX_MAX",
    "figurine",
    "bunny",
    "room",
    "office_room",
    "OFFICE_FURNITURE",
    "depth_environments",
    "random_room",
    "random_rooms",
    "random_vignette",
    "look_at",
]

CROP_BOX_MIN = np.array([-0.13, -0.13, 0.0])
"""Study A's figure-scan crop box (0.26 x 0.26 x 0.2 m) around the object, min corner, m."""
CROP_BOX_MAX = np.array([0.13, 0.13, 0.2])
"""Max corner of the crop box, metres."""

# salts that separate the random streams of the builders (disjoint seeds)
_SALT_ENV = 0x5EED_E7
_SALT_TRAIN = 0x7A1_2
_SALT_TEST = 0x7E57_3
_SALT_VIGNETTE = 0x71_6E77


def _plane(n, point) -> tuple[np.ndarray, float]:
    n = np.asarray(n, dtype=np.float64)
    n = n / np.linalg.norm(n)
    return n, float(-n @ np.asarray(point, dtype=np.float64))


# --------------------------------------------------------------------------------------------
# Figure-scan objects
# --------------------------------------------------------------------------------------------


def _plinth(scene: Scene, radius_m: float, height_m: float) -> None:
    mat = Material("plinth_wood", (0.55, 0.42, 0.3), texture="wood", albedo2=(0.35, 0.24, 0.15),
                   texture_scale_m=0.03)
    scene.add(cylinder(radius_m, height_m, (0, 0, 0), 64), "plinth", mat, region="support")
    table = Material("table", (0.75, 0.75, 0.72), surface="textureless")
    scene.add(box((2.0, 2.0, 0.02), (0, 0, -0.01)), "table", table, region="floor")
    scene.planes["table"] = _plane((0, 0, 1), (0, 0, 0))
    scene.lights = [
        Light("point", (0.6, -0.5, 1.2), intensity=1.4),
        Light("point", (-0.8, 0.6, 1.0), intensity=0.6, cast_shadows=False),
    ]
    scene.ambient = 0.3


def figurine(
    seed: int = 0,
    plinth_radius_m: float = 0.11,
    plinth_height_m: float = 0.01,
    body_height_m: float = 0.12,
    arm_radius_m: float = 0.004,
) -> Scene:
    """A small figurine on a plinth for the turntable scan.

    A cup-shaped body (lathe profile with an open cavity: a real concavity), a small bowl
    beside it, two thin arms (rods of ``arm_radius_m``), a thin ring handle and a ball head,
    standing on a thin disc plinth on a table top at z = 0. Everything lies inside the crop
    box ``CROP_BOX_MIN .. CROP_BOX_MAX`` (x, y in [-0.13, 0.13], z in [0, 0.2]); the table top
    (object "table", region "floor") is the support plane just below z = 0.

    Parameters
    ----------
    seed : int, default 0
        Jitters proportions and colours (a few millimetres / percent).
    plinth_radius_m : float, metres, default 0.11
    plinth_height_m : float, metres, default 0.01
    body_height_m : float, metres, default 0.12
    arm_radius_m : float, metres, default 0.004 (the thin parts)
    """
    if not 0 < plinth_radius_m <= 0.13:
        raise ConfigError(f"figurine: plinth_radius_m={plinth_radius_m}; must be in (0, 0.13]")
    if not 0.02 <= body_height_m <= 0.14:
        raise ConfigError(f"figurine: body_height_m={body_height_m}; must be in [0.02, 0.14]")
    rng = np.random.default_rng([int(seed), 0xF16])
    j = lambda s: 1.0 + rng.uniform(-s, s)  # noqa: E731
    sc = Scene(name=f"figurine_{seed}")
    _plinth(sc, plinth_radius_m, plinth_height_m)
    z0 = plinth_height_m
    hb = body_height_m * j(0.05)
    rb = 0.035 * j(0.08)
    # cup body: outside up, rim, inside down to an inner floor (open cavity)
    prof = np.array([
        [0.0, 0.0], [rb * 0.8, 0.0], [rb, 0.15 * hb], [rb * 1.1, 0.5 * hb], [rb * 0.8, 0.85 * hb],
        [rb * 0.9, hb], [rb * 0.75, hb], [rb * 0.65, 0.85 * hb], [rb * 0.9, 0.5 * hb],
        [rb * 0.75, 0.3 * hb], [0.0, 0.3 * hb],
    ])
    body_mat = Material("glaze", (0.75, 0.35, 0.25), texture="noise", albedo2=(0.55, 0.2, 0.15),
                        texture_scale_m=0.02, seed=int(seed))
    bid = sc.add_material(body_mat)
    sc.add(lathe(prof, (0, 0, z0), 48), "body", bid)
    # ball head on a neck rod, offset so the cup stays open
    sc.add(rod((0.0, rb * 1.2, z0 + 0.7 * hb), (0.0, rb * 1.6, z0 + hb + 0.02), 0.006), "neck", bid)
    sc.add(_sphere(0.018 * j(0.1), (0.0, rb * 1.7, z0 + hb + 0.035)), "head", bid)
    # thin arms
    arm_mat = sc.add_material(Material("arm_paint", (0.2, 0.45, 0.7)))
    za = z0 + 0.55 * hb
    sc.add(rod((rb * 1.05, 0, za), (0.085, 0.02, za + 0.04 * j(0.2)), arm_radius_m), "arm_right",
           arm_mat)
    sc.add(rod((-rb * 1.05, 0, za), (-0.085, -0.015, za + 0.03 * j(0.2)), arm_radius_m),
           "arm_left", arm_mat)
    # ring handle on the back (thin torus)
    import open3d as o3d

    ring = o3d.geometry.TriangleMesh.create_torus(0.022, 0.0035, 48, 12)
    ring.rotate(np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]), center=(0, 0, 0))  # vertical
    ring.translate((0.0, -rb - 0.018, z0 + 0.5 * hb))
    sc.add(ring, "handle", arm_mat)
    # small bowl beside the body (concave)
    rbo = 0.028 * j(0.1)
    hbo = 0.025
    bowl = np.array([[0, 0], [rbo * 0.5, 0], [rbo, hbo], [rbo * 0.9, hbo], [rbo * 0.45, 0.15 * hbo],
                     [0, 0.15 * hbo]])
    sc.add(lathe(bowl, (0.06, -0.06, z0), 40), "bowl",
           Material("bowl_glaze", (0.85, 0.8, 0.6), surface="matte"))
    sc.meta.update(crop_box=(CROP_BOX_MIN.copy(), CROP_BOX_MAX.copy()), seed=int(seed))
    return sc


def _sphere(radius: float, center) -> object:
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_sphere(radius, 20)
    m.translate(tuple(float(c) for c in center))
    return m


def bunny(
    seed: int = 0,
    height_m: float = 0.15,
    plinth_radius_m: float = 0.11,
    plinth_height_m: float = 0.01,
    resolution: int = 1,
) -> Scene:
    """The Stanford bunny on a plinth, placed like :func:`figurine` (inside the crop box).

    Parameters
    ----------
    seed : int, default 0
        Yaw of the bunny on the plinth (uniform) and its colour.
    height_m : float, metres, default 0.15
        Bunny height after scaling (the mesh is rescaled uniformly; must leave it inside the
        crop box).
    plinth_radius_m, plinth_height_m : float, metres, default 0.11, 0.01
    resolution : int, default 1
        1 = full mesh, 2..4 = decimated (``labkit.datasets.bunny_mesh_path``).

    Raises
    ------
    DatasetNotFoundError
        When the bunny mesh is in no data root (set ``LABKIT_DATA``).
    """
    import open3d as o3d

    path = bunny_mesh_path(resolution)
    if not path.exists():
        raise DatasetNotFoundError(f"bunny mesh {path} is missing: set LABKIT_DATA")
    mesh = o3d.io.read_triangle_mesh(str(path))
    if len(mesh.triangles) == 0:
        raise DatasetNotFoundError(f"bunny mesh {path} could not be read")
    rng = np.random.default_rng([int(seed), 0xB0B])
    mesh.rotate(np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]), center=(0, 0, 0))  # y up -> z up
    yaw = rng.uniform(0, 2 * np.pi)
    c, s = math.cos(yaw), math.sin(yaw)
    mesh.rotate(np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]), center=(0, 0, 0))
    v = np.asarray(mesh.vertices)
    lo, hi = v.min(0), v.max(0)
    scale = height_m / (hi[2] - lo[2])
    v = (v - [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]]) * scale
    v[:, 2] += plinth_height_m
    if np.any(np.abs(v[:, :2]) > 0.13) or v[:, 2].max() > 0.2:
        raise ConfigError(
            f"bunny: height_m={height_m} makes the bunny leave the 0.26 x 0.26 x 0.2 m crop box; "
            "use height_m <= 0.17"
        )
    mesh.vertices = o3d.utility.Vector3dVector(v)
    mesh.compute_triangle_normals()
    sc = Scene(name=f"bunny_{seed}")
    _plinth(sc, plinth_radius_m, plinth_height_m)
    tint = rng.uniform(0.85, 1.0)
    sc.add(mesh, "bunny", Material("bunny_clay", (0.78 * tint, 0.7 * tint, 0.58), texture="noise",
                                   albedo2=(0.6, 0.52, 0.42), texture_scale_m=0.015))
    sc.meta.update(crop_box=(CROP_BOX_MIN.copy(), CROP_BOX_MAX.copy()), seed=int(seed))
    return sc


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
    paint = sc.add_material(Material("wall_paint", (0.82, 0.8, 0.76), surface="textureless"))
    paint2 = sc.add_material(Material("wall_paint_warm", (0.8, 0.74, 0.64), surface="textureless"))
    if floor_texture == "wood":
        floor_mat = Material("oak_floor", (0.62, 0.45, 0.3), texture="wood",
                             albedo2=(0.4, 0.27, 0.16), texture_scale_m=0.15, seed=int(seed))
    else:
        floor_mat = Material("floor_tiles", (0.8, 0.78, 0.74), texture="tiles",
                             albedo2=(0.35, 0.33, 0.3), texture_scale_m=0.3, seed=int(seed))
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

    # furniture ---------------------------------------------------------------------------
    wood = sc.add_material(Material("desk_wood", (0.55, 0.38, 0.22), texture="wood",
                                    albedo2=(0.38, 0.24, 0.12), texture_scale_m=0.12,
                                    seed=int(seed) + 1))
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
