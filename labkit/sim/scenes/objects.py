"""Experiment 1's objects: the figurine and the bunny."""

from __future__ import annotations

import math

import numpy as np

from labkit.datasets import bunny_mesh_path
from labkit.errors import ConfigError, DatasetNotFoundError
from labkit.sim.scene import Light, Material, Scene, box, cylinder, lathe, rod
from labkit.sim.scenes._common import CROP_BOX_MAX, CROP_BOX_MIN, _plane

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
