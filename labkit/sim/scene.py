"""Scenes of the digital twin: triangle meshes with materials and lights, ray cast with Open3D.

A :class:`Scene` is a list of :class:`SceneObject` (an Open3D ``TriangleMesh`` in world
coordinates with an object id, a name, a material id and a region label), a table of
:class:`Material`, a list of :class:`Light` and an ambient term. It is ray cast with
``open3d.t.geometry.RaycastingScene``; :meth:`Scene.cast` returns, per ray, the exact
ground truth: distance along the ray, hit point, face normal, object id and material id.

World frame of every scene: z up, floor at ``z = 0``, metres.

Materials are either a plain albedo or a procedural texture evaluated at the 3D hit point
(``"checker"``, ``"tiles"``, ``"wood"``, ``"noise"``, ``"stripes"`` or a callable), so texture
needs no UV maps and is exact at any resolution.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Sequence
from typing import Any

import numpy as np

from labkit.errors import ConfigError
from labkit.sim.actuators import make_rng
from labkit.sim.primitives import (  # noqa: F401
    box,
    box_minmax,
    cylinder,
    lathe,
    plane_quad,
    rod,
)

__all__ = [
    "SURFACE_CLASSES",
    "TEXTURES",
    "REGIONS",
    "Material",
    "Light",
    "SceneObject",
    "Scene",
    "RayHits",
    "value_noise",
    "value_noise_2d",
]

SURFACE_CLASSES = ("matte", "dark", "shiny", "textureless")
"""Surface classes; they decide how the D4xx model drops depth (see labkit.sim.sensor)."""

TEXTURES = (None, "checker", "tiles", "wood", "noise", "stripes")
"""Built-in procedural textures (a callable, or ``"photo:NAME"`` for a photograph of
:data:`labkit.sim.photos.PHOTOS`, is also accepted)."""

REGIONS = ("wall", "floor", "ceiling", "foreground", "support", "other")
"""Region labels of scene objects (used by the monocular-depth study)."""

NO_HIT = -1
"""Object/material id of a ray that hits nothing."""


# --------------------------------------------------------------------------------------------
# Procedural noise
# --------------------------------------------------------------------------------------------


def _hash3(ix: np.ndarray, iy: np.ndarray, iz: np.ndarray, seed: int) -> np.ndarray:
    """Deterministic pseudo-random values in [0, 1) on the integer lattice (vectorised)."""
    u32 = np.uint32
    h = (
        ix.astype(u32) * u32(73856093)
        ^ iy.astype(u32) * u32(19349663)
        ^ iz.astype(u32) * u32(83492791)
        ^ u32((int(seed) * 2654435761) & 0xFFFFFFFF)
    )
    h ^= h >> u32(16)
    h *= u32(0x45D9F3B)
    h ^= h >> u32(16)
    h *= u32(0x45D9F3B)
    h ^= h >> u32(16)
    return (h >> u32(8)).astype(np.float32) * np.float32(1.0 / 16777216.0)


def value_noise(points: np.ndarray, scale_m: float, seed: int = 0) -> np.ndarray:
    """Smooth 3D value noise in [0, 1].

    Parameters
    ----------
    points : (N, 3) float, metres
    scale_m : float, metres
        Lattice spacing (feature size) of the noise.
    seed : int
        Selects an independent noise field.

    Returns
    -------
    (N,) float32 in [0, 1]
    """
    p = np.asarray(points, dtype=np.float64) / float(scale_m)
    i0 = np.floor(p)
    f = (p - i0).astype(np.float32)
    f = f * f * (3.0 - 2.0 * f)  # smoothstep
    i0 = i0.astype(np.int64)
    out = np.zeros(p.shape[0], dtype=np.float32)
    for dx in (0, 1):
        wx = f[:, 0] if dx else 1.0 - f[:, 0]
        for dy in (0, 1):
            wy = f[:, 1] if dy else 1.0 - f[:, 1]
            for dz in (0, 1):
                wz = f[:, 2] if dz else 1.0 - f[:, 2]
                v = _hash3(i0[:, 0] + dx, i0[:, 1] + dy, i0[:, 2] + dz, seed)
                out += wx * wy * wz * v
    return out


def value_noise_2d(a: np.ndarray, b: np.ndarray, scale_m: float, seed: int = 0) -> np.ndarray:
    """Smooth 2D value noise in [0, 1] of in-plane coordinates ``a, b`` (metres), (N,) float32."""
    pa = np.asarray(a, dtype=np.float64) / float(scale_m)
    pb = np.asarray(b, dtype=np.float64) / float(scale_m)
    ia, ib = np.floor(pa), np.floor(pb)
    fa, fb = (pa - ia).astype(np.float32), (pb - ib).astype(np.float32)
    fa = fa * fa * (3.0 - 2.0 * fa)
    fb = fb * fb * (3.0 - 2.0 * fb)
    ia, ib = ia.astype(np.int64), ib.astype(np.int64)
    z = np.zeros_like(ia)
    v00 = _hash3(ia, ib, z, seed)
    v10 = _hash3(ia + 1, ib, z, seed)
    v01 = _hash3(ia, ib + 1, z, seed)
    v11 = _hash3(ia + 1, ib + 1, z, seed)
    top = v00 + fa * (v10 - v00)
    bot = v01 + fa * (v11 - v01)
    return top + fb * (bot - top)


def _in_plane_coords(points: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two in-plane coordinates per point: the world axes other than the normal's dominant one.

    Using the face's own plane avoids the speckle a 3D checker shows on faces that lie exactly
    on a cell boundary.
    """
    dom = np.argmax(np.abs(normals), axis=1)
    a = np.where(dom == 0, points[:, 1], points[:, 0])
    b = np.where(dom == 2, points[:, 1], points[:, 2])
    return a, b


# --------------------------------------------------------------------------------------------
# Materials and lights
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass
class Material:
    """Surface appearance and class.

    Parameters
    ----------
    name : str
        Human-readable name ("wall_paint", "oak_floor", ...).
    albedo : (3,) float in [0, 1], default (0.7, 0.7, 0.7)
        Linear RGB diffuse reflectance (the first colour of a texture).
    surface : {"matte", "dark", "shiny", "textureless"}, default "matte"
        Class that decides D4xx dropouts: dark and shiny surfaces lose depth with the
        probabilities of :class:`labkit.sim.sensor.DepthSensorConfig`; textureless surfaces
        keep depth (the D4xx IR projector adds texture) but give the monocular models nothing.
    texture : None, str or callable, default None
        ``None`` (plain albedo), ``"checker"``, ``"tiles"``, ``"wood"``, ``"noise"``,
        ``"stripes"`` or a function ``f(points (N,3) world m, normals (N,3)) -> (N,3) albedo``.
    albedo2 : (3,) float in [0, 1], default (0.3, 0.3, 0.3)
        Second colour of the texture (checker squares, grout, dark wood grain, noise extreme).
    texture_scale_m : float, metres, default 0.1
        Feature size: checker square, tile size, wood plank width, noise lattice spacing,
        stripe period.
    specular : float in [0, 1], default 0.0 (0.5 for shiny surfaces when left at 0)
        Strength of a Blinn-Phong highlight in the colour render.
    shininess : float, default 40.0
        Blinn-Phong exponent.
    seed : int, default 0
        Seed of the texture's noise (wood grain, noise).
    """

    name: str = "material"
    albedo: tuple[float, float, float] = (0.7, 0.7, 0.7)
    surface: str = "matte"
    texture: Any = None
    albedo2: tuple[float, float, float] = (0.3, 0.3, 0.3)
    texture_scale_m: float = 0.1
    specular: float = 0.0
    shininess: float = 40.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.surface not in SURFACE_CLASSES:
            raise ConfigError(
                f"Material {self.name!r}: surface={self.surface!r}; choose one of {SURFACE_CLASSES}"
            )
        if not (callable(self.texture) or self.texture in TEXTURES or self._photo()):
            raise ConfigError(
                f"Material {self.name!r}: texture={self.texture!r}; choose one of {TEXTURES}, "
                "'photo:NAME' (labkit.sim.photos.PHOTOS) or pass a callable "
                "f(points, normals) -> (N, 3) albedo"
            )
        for field in ("albedo", "albedo2"):
            v = np.asarray(getattr(self, field), dtype=float).ravel()
            if v.shape != (3,) or np.any(v < 0) or np.any(v > 1):
                raise ConfigError(
                    f"Material {self.name!r}: {field}={getattr(self, field)!r}; expected three "
                    "linear RGB values in [0, 1]"
                )
            setattr(self, field, tuple(float(x) for x in v))
        if not self.texture_scale_m > 0:
            raise ConfigError(
                f"Material {self.name!r}: texture_scale_m={self.texture_scale_m}; must be > 0 m"
            )
        if self.specular == 0.0 and self.surface == "shiny":
            self.specular = 0.5

    def _photo(self) -> str | None:
        """The photograph's name of a ``"photo:NAME"`` texture (checked), else None."""
        if not (isinstance(self.texture, str) and self.texture.startswith("photo:")):
            return None
        from labkit.sim.photos import PHOTOS

        name = self.texture.split(":", 1)[1]
        if name not in PHOTOS:
            raise ConfigError(f"Material {self.name!r}: texture={self.texture!r}; photos: "
                              f"{sorted(PHOTOS)}")
        return name

    def albedo_at(self, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """Linear RGB albedo at surface points.

        Parameters
        ----------
        points : (N, 3) float, metres, world frame
        normals : (N, 3) float, unit

        Returns
        -------
        (N, 3) float32 in [0, 1]
        """
        n = points.shape[0]
        c1 = np.asarray(self.albedo, dtype=np.float32)
        c2 = np.asarray(self.albedo2, dtype=np.float32)
        if self.texture is None or n == 0:
            return np.broadcast_to(c1, (n, 3)).astype(np.float32)
        if callable(self.texture):
            out = np.asarray(self.texture(points, normals), dtype=np.float32).reshape(n, 3)
            return np.clip(out, 0.0, 1.0)
        s = float(self.texture_scale_m)
        a, b = _in_plane_coords(points, normals)
        name = self._photo()
        if name is not None:
            from labkit.sim.photos import photo_albedo

            return photo_albedo(name, a, b, s, c1, c2)
        if self.texture == "checker":
            w = ((np.floor(a / s) + np.floor(b / s)) % 2).astype(np.float32)
        elif self.texture == "tiles":
            fa, fb = (a / s) % 1.0, (b / s) % 1.0
            grout = 0.04
            w = ((fa < grout) | (fb < grout)).astype(np.float32)
            w = np.maximum(w, 0.15 * value_noise_2d(a, b, s, self.seed))
        elif self.texture == "wood":
            # planks of width s along b, grain rings along a distorted by noise
            plank = np.floor(b / s).astype(np.int64)
            zero = np.zeros_like(plank)
            shift = _hash3(plank, zero, zero, self.seed)
            warp = value_noise_2d(a, b, 0.5 * s, self.seed + 1)
            grain = 0.5 + 0.5 * np.sin(2 * np.pi * (a / (0.35 * s) + 3.0 * warp + 7.0 * shift))
            gap = (((b / s) % 1.0) < 0.02).astype(np.float32)
            w = np.clip(0.55 * grain**3 + 0.25 * shift + gap, 0.0, 1.0).astype(np.float32)
        elif self.texture == "noise":
            w = value_noise(points, s, self.seed)
            w = np.clip(0.6 * w + 0.4 * value_noise(points, 0.3 * s, self.seed + 7), 0.0, 1.0)
        elif self.texture == "stripes":
            w = (((a + b) / s) % 1.0 < 0.5).astype(np.float32)
        else:  # pragma: no cover - guarded in __post_init__
            raise ConfigError(f"unknown texture {self.texture!r}")
        w = w.astype(np.float32)[:, None]
        return (c1 * (1.0 - w) + c2 * w).astype(np.float32)

    def mean_albedo(self, n: int = 4096, extent_m: float = 1.0) -> np.ndarray:
        """Mean albedo (3,) of the texture over a patch of a z-facing plane (for tests/figures)."""
        rng = np.random.default_rng(0)
        pts = np.zeros((n, 3))
        pts[:, :2] = rng.uniform(0, extent_m, (n, 2))
        nrm = np.tile([0.0, 0.0, 1.0], (n, 1))
        return self.albedo_at(pts, nrm).mean(axis=0)


@dataclasses.dataclass
class Light:
    """A light source for the colour render.

    Parameters
    ----------
    kind : {"point", "directional"}, default "point"
    position : (3,) float, metres, world frame, default (0, 0, 2.4)
        Position of a point light (unused for directional lights).
    direction : (3,) float, default (0, 0, -1)
        Direction the light travels, for a directional light (need not be unit).
    intensity : float, default 1.0
        Point light: irradiance on a surface facing it at 1 m (falls off as 1/d^2).
        Directional: irradiance on a surface facing it.
    color : (3,) float, default (1, 1, 1)
        Linear RGB tint of the light.
    cast_shadows : bool, default True
        Trace a shadow ray per pixel for this light.
    """

    kind: str = "point"
    position: tuple[float, float, float] = (0.0, 0.0, 2.4)
    direction: tuple[float, float, float] = (0.0, 0.0, -1.0)
    intensity: float = 1.0
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    cast_shadows: bool = True

    def __post_init__(self) -> None:
        if self.kind not in ("point", "directional"):
            raise ConfigError(f"Light.kind={self.kind!r}; choose 'point' or 'directional'")
        if self.intensity < 0:
            raise ConfigError(f"Light.intensity={self.intensity}; must be >= 0")
        d = np.asarray(self.direction, dtype=float)
        if self.kind == "directional" and not np.linalg.norm(d) > 0:
            raise ConfigError("Light.direction must be a non-zero 3-vector for a directional light")


# --------------------------------------------------------------------------------------------
# Objects and scenes
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass
class SceneObject:
    """One triangle mesh of a scene.

    Parameters
    ----------
    mesh : open3d.geometry.TriangleMesh
        In world coordinates, metres.
    object_id : int
        Unique id (>= 0) reported per pixel by the renderer.
    name : str
        Unique name ("wall_west", "desk", "bottle" ...).
    material_id : int
        Key into :attr:`Scene.materials`.
    region : str, default "foreground"
        One of :data:`REGIONS` (wall / floor / ceiling / foreground / support / other).
    """

    mesh: Any
    object_id: int
    name: str
    material_id: int
    region: str = "foreground"

    def __post_init__(self) -> None:
        if self.region not in REGIONS:
            raise ConfigError(
                f"SceneObject {self.name!r}: region={self.region!r}; choose one of {REGIONS}"
            )
        if self.object_id < 0:
            raise ConfigError(f"SceneObject {self.name!r}: object_id must be >= 0")

    def __getstate__(self) -> dict[str, Any]:
        # Open3D meshes do not pickle: store their arrays (for multiprocessing, deepcopy)
        state = self.__dict__.copy()
        state["mesh"] = (
            np.asarray(self.mesh.vertices).copy(),
            np.asarray(self.mesh.triangles).copy(),
        )
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        import open3d as o3d

        v, f = state["mesh"]
        mesh = o3d.geometry.TriangleMesh(
            o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f)
        )
        mesh.compute_triangle_normals()
        self.__dict__.update({**state, "mesh": mesh})


@dataclasses.dataclass
class RayHits:
    """Ground truth of a batch of rays.

    Attributes
    ----------
    t : (N,) float32
        Ray parameter of the first hit (``inf`` where nothing is hit); with direction vectors
        whose camera-z component is 1 it is the z-depth in metres.
    points : (N, 3) float32, metres, world frame (NaN where nothing is hit)
    normals : (N, 3) float32, unit face normals, world frame, flipped to face the ray origin
        (0 where nothing is hit)
    object_id : (N,) int32, -1 where nothing is hit
    material_id : (N,) int32, -1 where nothing is hit
    hit : (N,) bool
    """

    t: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    object_id: np.ndarray
    material_id: np.ndarray
    hit: np.ndarray


class Scene:
    """Meshes with materials and lights, ray cast by Open3D.

    Parameters
    ----------
    objects : sequence of SceneObject, optional
    materials : dict int -> Material, optional
    lights : sequence of Light, optional
    ambient : float, default 0.25
        Ambient irradiance added everywhere in the colour render (no shadowing).
    name : str, default "scene"
    planes : dict str -> ((3,) normal, float offset), optional
        True planes of named flat objects: points ``p`` on the plane satisfy
        ``normal @ p + offset == 0``; the normal is unit and points into the free space
        (into the room).
    meta : dict, optional
        Free-form extras of the builders (start poses, ids of special objects ...).

    Notes
    -----
    Objects are added with :meth:`add`; the Open3D raycasting scene is built lazily on the
    first cast and rebuilt after changes.
    """

    def __init__(
        self,
        objects: Sequence[SceneObject] = (),
        materials: dict[int, Material] | None = None,
        lights: Sequence[Light] = (),
        ambient: float = 0.25,
        name: str = "scene",
        planes: dict[str, tuple[np.ndarray, float]] | None = None,
        meta: dict[str, Any] | None = None,
    ) -> None:
        self.objects: list[SceneObject] = list(objects)
        self.materials: dict[int, Material] = dict(materials or {})
        self.lights: list[Light] = list(lights)
        self.ambient = float(ambient)
        self.name = name
        self.planes: dict[str, tuple[np.ndarray, float]] = dict(planes or {})
        self.meta: dict[str, Any] = dict(meta or {})
        self._rc = None
        self._lut_obj: np.ndarray | None = None
        self._lut_mat: np.ndarray | None = None

    def __getstate__(self) -> dict[str, Any]:
        # the Open3D raycasting scene cannot be pickled or copied: rebuild it on demand
        state = self.__dict__.copy()
        state["_rc"] = None
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)

    # ---- building ----------------------------------------------------------------------

    def add_material(self, material: Material) -> int:
        """Add a material; returns its id."""
        mid = max(self.materials, default=-1) + 1
        self.materials[mid] = material
        return mid

    def add(
        self, mesh: Any, name: str, material: int | Material, region: str = "foreground"
    ) -> int:
        """Add a mesh (world coordinates, metres); returns its new object id.

        ``material`` is a material id or a :class:`Material` (added to the table).
        """
        if isinstance(material, Material):
            material = self.add_material(material)
        if material not in self.materials:
            raise ConfigError(
                f"Scene.add({name!r}): material id {material} is not in scene.materials; "
                "add it with scene.add_material() first"
            )
        if any(o.name == name for o in self.objects):
            raise ConfigError(f"Scene.add: an object named {name!r} exists; names are unique")
        if len(mesh.triangles) == 0:
            raise ConfigError(f"Scene.add({name!r}): the mesh has no triangles")
        oid = max((o.object_id for o in self.objects), default=-1) + 1
        self.objects.append(SceneObject(mesh, oid, name, int(material), region))
        self._rc = None
        return oid

    def object(self, name_or_id: str | int) -> SceneObject:
        """The object with that name or id."""
        for o in self.objects:
            if o.name == name_or_id or o.object_id == name_or_id:
                return o
        raise ConfigError(
            f"Scene {self.name!r} has no object {name_or_id!r}; "
            f"names: {[o.name for o in self.objects]}"
        )

    def ids(self, region: str | None = None, names: Sequence[str] | None = None) -> list[int]:
        """Object ids of a region label and/or a list of names."""
        out = []
        for o in self.objects:
            if region is not None and o.region != region:
                continue
            if names is not None and o.name not in names:
                continue
            out.append(o.object_id)
        return out

    def region_map(self, object_id: np.ndarray) -> np.ndarray:
        """Region index (into :data:`REGIONS`, -1 = no hit) of an object-id image."""
        lut = np.full(max((o.object_id for o in self.objects), default=0) + 2, -1, np.int16)
        for o in self.objects:
            lut[o.object_id] = REGIONS.index(o.region)
        oid = np.asarray(object_id)
        return np.where(oid >= 0, lut[np.clip(oid, 0, None)], -1).astype(np.int16)

    # ---- ray casting -------------------------------------------------------------------

    def _raycaster(self):
        if self._rc is None:
            import open3d as o3d

            if not self.objects:
                raise ConfigError(f"Scene {self.name!r} is empty: add objects before casting")
            rc = o3d.t.geometry.RaycastingScene()
            lut_obj, lut_mat = [], []
            for o in self.objects:
                v = np.asarray(o.mesh.vertices, dtype=np.float32)
                f = np.asarray(o.mesh.triangles, dtype=np.uint32)
                gid = rc.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(f))
                assert gid == len(lut_obj)
                lut_obj.append(o.object_id)
                lut_mat.append(o.material_id)
            self._rc = rc
            self._lut_obj = np.asarray(lut_obj + [NO_HIT], dtype=np.int32)
            self._lut_mat = np.asarray(lut_mat + [NO_HIT], dtype=np.int32)
        return self._rc

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> RayHits:
        """Cast a batch of rays (one Open3D call).

        Parameters
        ----------
        origins : (N, 3) or (3,) float, metres, world frame
        directions : (N, 3) float, world frame (need not be unit; ``t`` is in their units)

        Returns
        -------
        RayHits
        """
        import open3d as o3d

        rc = self._raycaster()
        d = np.asarray(directions, dtype=np.float32).reshape(-1, 3)
        rays = np.empty((d.shape[0], 6), dtype=np.float32)
        rays[:, :3] = np.asarray(origins, dtype=np.float32).reshape(-1, 3)
        rays[:, 3:] = d
        o = rays[:, :3]
        ans = rc.cast_rays(o3d.core.Tensor(rays))
        t = ans["t_hit"].numpy()
        gid = ans["geometry_ids"].numpy().astype(np.int64)
        hit = np.isfinite(t)
        gidx = np.where(hit, gid, len(self._lut_obj) - 1)
        nrm = ans["primitive_normals"].numpy()
        ndd = nrm[:, 0] * d[:, 0] + nrm[:, 1] * d[:, 1] + nrm[:, 2] * d[:, 2]
        sign = np.where(ndd > 0, np.float32(-1.0), np.float32(1.0))
        sign[~hit] = 0.0
        nrm *= sign[:, None]
        pts = o + d * np.where(hit, t, np.float32(np.nan))[:, None]
        return RayHits(
            t=t.astype(np.float32),
            points=pts.astype(np.float32),
            normals=nrm.astype(np.float32),
            object_id=self._lut_obj[gidx],
            material_id=self._lut_mat[gidx],
            hit=hit,
        )

    def occluded(
        self, origins: np.ndarray, targets: np.ndarray, margin_m: float = 0.0
    ) -> np.ndarray:
        """Whether the segments ``origins -> targets`` are blocked by any surface.

        Parameters
        ----------
        origins : (N, 3) or (3,) float, metres
        targets : (N, 3) float, metres
        margin_m : float, metres, default 0
            Length cut from the target end (a hit closer than that to the target does not
            count), so a target on a surface does not occlude itself.

        Returns
        -------
        (N,) bool
        """
        import open3d as o3d

        rc = self._raycaster()
        tg = np.asarray(targets, dtype=np.float32).reshape(-1, 3)
        rays = np.empty((tg.shape[0], 6), dtype=np.float32)
        rays[:, :3] = np.asarray(origins, dtype=np.float32).reshape(-1, 3)
        d = rays[:, 3:]
        np.subtract(tg, rays[:, :3], out=d)
        length = np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2 + d[:, 2] ** 2)
        keep = np.clip((length - np.float32(margin_m)) / np.maximum(length, np.float32(1e-12)),
                       0.0, 1.0)
        d *= keep[:, None]
        return rc.test_occlusions(o3d.core.Tensor(rays), tnear=0.0, tfar=1.0).numpy()

    def occluded_dirs(
        self, origins: np.ndarray, directions: np.ndarray, tnear: float = 0.0
    ) -> np.ndarray:
        """Whether rays ``origins + t * directions`` (t in ``(tnear, 1]``) hit anything."""
        import open3d as o3d

        rc = self._raycaster()
        d = np.asarray(directions, dtype=np.float32).reshape(-1, 3)
        o = np.broadcast_to(np.asarray(origins, dtype=np.float32).reshape(-1, 3), d.shape)
        rays = np.concatenate([o, d], axis=1).astype(np.float32)
        return rc.test_occlusions(o3d.core.Tensor(rays), tnear=tnear, tfar=1.0).numpy()

    # ---- ground truth ------------------------------------------------------------------

    def mesh(self, object_ids: Sequence[int] | None = None):
        """The merged ground-truth mesh (``open3d.geometry.TriangleMesh``), world frame, metres.

        ``object_ids`` restricts it to those objects (all by default).
        """
        import open3d as o3d

        out = o3d.geometry.TriangleMesh()
        for o in self.objects:
            if object_ids is None or o.object_id in object_ids:
                out += o.mesh
        return out

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds ``(min (3,), max (3,))`` of all objects, metres."""
        vs = np.concatenate([np.asarray(o.mesh.vertices) for o in self.objects])
        return vs.min(axis=0), vs.max(axis=0)

    def _triangles(self, object_ids: Sequence[int] | None = None):
        tris, ids = [], []
        for o in self.objects:
            if object_ids is not None and o.object_id not in object_ids:
                continue
            v = np.asarray(o.mesh.vertices, dtype=np.float64)
            f = np.asarray(o.mesh.triangles, dtype=np.int64)
            tris.append(v[f])
            ids.append(np.full(len(f), o.object_id, np.int32))
        if not tris:
            raise ConfigError("Scene has no triangles for these object_ids")
        return np.concatenate(tris), np.concatenate(ids)

    def surface_area(self, object_ids: Sequence[int] | None = None) -> float:
        """Total triangle area, square metres."""
        tri, _ = self._triangles(object_ids)
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        return float(0.5 * np.linalg.norm(cross, axis=1).sum())

    def sample_surface(
        self,
        n: int,
        rng: np.random.Generator | int | None = None,
        object_ids: Sequence[int] | None = None,
        within: tuple[Sequence[float], Sequence[float]] | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Points sampled uniformly by area on the ground-truth surfaces.

        Parameters
        ----------
        n : int
            Number of points (200k+ for accuracy/completeness metrics is fine: vectorised).
        rng : numpy Generator or int seed, default seed 0
        object_ids : sequence of int, optional
            Restrict to these objects.
        within : ((3,), (3,)) float, metres, optional
            Keep only surface inside this axis-aligned box ``(min, max)`` (inclusive), e.g.
            ``scene.meta["interior_box"]`` of a room, which drops the never-visible outer
            faces of wall and floor slabs. Sampling stays uniform over the area inside.

        Returns
        -------
        points : (n, 3) float64, metres, world frame
        normals : (n, 3) float64, unit face normals (mesh winding)
        object_ids : (n,) int32
        """
        n = int(n)
        if n < 1:
            raise ConfigError(f"sample_surface: n={n}; must be >= 1")
        rng = make_rng(rng, default=0, name="rng")
        tri, ids = self._triangles(object_ids)
        if within is not None:
            lo = np.asarray(within[0], float) - 1e-9
            hi = np.asarray(within[1], float) + 1e-9
            if lo.shape != (3,) or hi.shape != (3,) or np.any(hi <= lo):
                raise ConfigError(
                    f"sample_surface: within={within!r}; pass ((xmin, ymin, zmin), "
                    "(xmax, ymax, zmax)) with max > min"
                )
            # drop triangles entirely outside the box (rejection handles the rest)
            tmin, tmax = tri.min(axis=1), tri.max(axis=1)
            keep = np.all(tmax >= lo, axis=1) & np.all(tmin <= hi, axis=1)
            tri, ids = tri[keep], ids[keep]
            if len(tri) == 0:
                raise ConfigError(f"sample_surface: no surface inside within={within!r}")
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        area2 = np.linalg.norm(cross, axis=1)
        ok = area2 > 0
        tri, ids, cross, area2 = tri[ok], ids[ok], cross[ok], area2[ok]
        cdf = np.cumsum(area2)
        out_p, out_n, out_i, have = [], [], [], 0
        for _ in range(100):
            m = n - have if within is None else int(1.2 * (n - have)) + 64
            pick = np.searchsorted(cdf, rng.uniform(0.0, cdf[-1], m), side="right")
            pick = np.minimum(pick, len(cdf) - 1)
            r1 = np.sqrt(rng.uniform(size=m))
            r2 = rng.uniform(size=m)
            t = tri[pick]
            pts = (
                (1 - r1)[:, None] * t[:, 0]
                + (r1 * (1 - r2))[:, None] * t[:, 1]
                + (r1 * r2)[:, None] * t[:, 2]
            )
            if within is not None:
                inside = np.all((pts >= lo) & (pts <= hi), axis=1)
                pts, pick = pts[inside], pick[inside]
            out_p.append(pts)
            out_n.append(cross[pick] / area2[pick, None])
            out_i.append(ids[pick])
            have += len(pts)
            if have >= n:
                break
        else:
            raise ConfigError(
                f"sample_surface: within={within!r} keeps too little of the surface to sample"
            )
        return (np.concatenate(out_p)[:n], np.concatenate(out_n)[:n],
                np.concatenate(out_i)[:n])

    def fingerprint(self) -> str:
        """SHA-1 of geometry and materials (equal fingerprints = identical scenes)."""
        h = hashlib.sha1()
        for o in self.objects:
            h.update(np.asarray(o.mesh.vertices, dtype=np.float64).tobytes())
            h.update(np.asarray(o.mesh.triangles, dtype=np.int64).tobytes())
            m = self.materials[o.material_id]
            h.update(repr((m.albedo, m.albedo2, m.surface, str(m.texture), m.seed)).encode())
        return h.hexdigest()

    def __repr__(self) -> str:
        return (
            f"Scene({self.name!r}, {len(self.objects)} objects, {len(self.materials)} materials, "
            f"{len(self.lights)} lights)"
        )


