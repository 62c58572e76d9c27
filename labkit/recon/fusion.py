"""Fusion of RGB-D frames into one world-frame point cloud (and Open3D's TSDF volume)."""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Iterable
from typing import Any

import numpy as np

from labkit.camera import Frame, Intrinsics, pixel_rays
from labkit.errors import ConfigError
from labkit.poses import invert

__all__ = [
    "fuse_point_clouds",
    "registration_cloud",
    "downsample",
    "merge_clouds",
    "TsdfVolume",
    "integrate_frames",
    "cloud_distance",
]

log = logging.getLogger(__name__)


def fuse_point_clouds(
    frames: Iterable[Frame],
    *,
    voxel_m: float | None = 0.01,
    stride: int = 1,
    depth_max_m: float | None = None,
):
    """Back-project every frame with its ``T_world_cam`` and merge the clouds.

    Parameters
    ----------
    frames : iterable of Frame
    voxel_m : float, metres, or None
        Voxel down-sampling of the merged cloud (None keeps every point).
    stride : int
        Pixel stride of the back-projection.
    depth_max_m : float, metres, optional
        Truncate depth beyond this (the room scan truncates at 6 m).

    Returns
    -------
    open3d.geometry.PointCloud in the world frame (coloured when the frames have colour).
    """
    import open3d as o3d

    merged = o3d.geometry.PointCloud()
    n = 0
    for frame in frames:
        merged += frame.to_pointcloud(stride=stride, depth_max_m=depth_max_m)
        n += 1
    if n == 0:
        raise ConfigError("fuse_point_clouds: no frames given")
    if voxel_m:
        merged = merged.voxel_down_sample(voxel_m)
    return merged


def merge_clouds(clouds: Iterable[Any], voxel_m: float | None = None):
    """Concatenate Open3D point clouds (points, colours, normals) into a new one, voxel
    down-sampled to ``voxel_m`` metres when given."""
    import open3d as o3d

    merged = o3d.geometry.PointCloud()
    for c in clouds:
        merged += c
    return merged.voxel_down_sample(voxel_m) if voxel_m else merged


#: grazing limit of :func:`registration_cloud`: a point whose surface normal is more than
#: 80 deg from its viewing ray is left out (the noisiest depth, and what a depth jump at an
#: occlusion edge, a "flying pixel", looks like)
GRAZING_LIMIT_DEG = 80.0


@functools.lru_cache(maxsize=16)
def _block_rays(intrinsics: Intrinsics, k: int) -> np.ndarray:
    """Mean normalised ray of each ``k x k`` pixel block, (H // k, W // k, 2), read-only."""
    rays = pixel_rays(intrinsics, 1)
    h, w = intrinsics.height // k * k, intrinsics.width // k * k
    out = rays[:h, :w].reshape(h // k, k, w // k, k, 2).mean(axis=(1, 3))
    out.setflags(write=False)
    return out


def registration_block(frame: Frame, voxel_m: float, depth_max_m: float | None) -> int:
    """Pixel block edge ``k`` of :func:`registration_cloud`: the largest whose footprint at
    the frame's median depth (``k * z / fx``) is at most ``voxel_m``, so that a voxel still
    gets a sample at that depth, and at least 1."""
    z = frame.depth[::8, ::8]
    z = z[(z > 0) & (z <= (depth_max_m or np.inf))]
    if len(z) == 0:
        return 1
    return max(1, int(voxel_m * frame.intrinsics.fx / float(np.median(z))))


def registration_cloud(
    frame: Frame,
    *,
    voxel_m: float,
    depth_max_m: float | None = None,
    block: int | None = None,
    T_world_cam: np.ndarray | None = None,
):
    """A frame's cloud for registration, at the ICP's scale, in one pass over the image.

    The depth map is averaged over ``block x block`` pixel blocks (only blocks whose pixels
    are all valid and within ``depth_max_m``; ``block=None``: :func:`registration_block`),
    which lowers the sensor noise by the block's width; each block's normal is the cross
    product of its neighbours' differences (a vertex map's normal, as in KinectFusion, with
    Sobel weights over the 3 x 3 blocks around it, all of which must be valid), oriented
    towards the camera; points seen at more than :data:`GRAZING_LIMIT_DEG` from
    their normal are left out (grazing surfaces and flying pixels at depth edges, so no
    statistical outlier removal is needed); then the cloud is moved to the world
    (``T_world_cam``, default the frame's pose) and averaged on a ``voxel_m`` grid
    (:func:`downsample`).

    Returns
    -------
    open3d.geometry.PointCloud with unit normals (world frame, metres), no colours
    """
    if not voxel_m > 0:
        raise ConfigError(f"registration_cloud voxel_m={voxel_m!r}: a positive length (m)")
    k = registration_block(frame, voxel_m, depth_max_m) if block is None else int(block)
    if k < 1:
        raise ConfigError(f"registration_cloud block={block!r}: a pixel count >= 1")
    intr = frame.intrinsics
    h, w = intr.height // k * k, intr.width // k * k
    d = frame.depth[:h, :w]
    # an invalid pixel (0, or beyond depth_max_m) is NaN, so that its block's mean is NaN:
    # only blocks whose pixels are all valid survive (two contiguous sums, not a reduction
    # over strided axes)
    d = np.where((d > 0) & (d <= (depth_max_m or np.inf)), d.astype(np.float64), np.nan)
    z = d.reshape(h, w // k, k).sum(axis=2).reshape(h // k, k, w // k).sum(axis=1) / k**2
    z = np.nan_to_num(z, nan=0.0)
    rays = _block_rays(intr, k)
    V = np.concatenate([rays * z[..., None], z[..., None]], axis=-1)
    # Sobel-weighted differences over the 3 x 3 neighbourhood (rows 1, 2, 1): the normal's
    # noise is 0.6 of a single central difference's
    du = V[:, 2:] - V[:, :-2]
    dv = V[2:] - V[:-2]
    du = du[:-2] + 2 * du[1:-1] + du[2:]
    dv = dv[:, :-2] + 2 * dv[:, 1:-1] + dv[:, 2:]
    n = np.cross(du, dv)
    seen = z > 0
    ok = seen[1:-1, 1:-1].copy()
    for i in (0, 1, 2):
        for j in (0, 1, 2):
            ok &= seen[i : i + seen.shape[0] - 2, j : j + seen.shape[1] - 2]
    P, N = V[1:-1, 1:-1][ok], n[ok]
    N /= np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-300)
    cos = np.einsum("ij,ij->i", N, P) / np.linalg.norm(P, axis=1)
    N[cos > 0] *= -1  # towards the camera
    keep = np.abs(cos) >= math.cos(math.radians(GRAZING_LIMIT_DEG))
    P, N = P[keep], N[keep]
    T = frame.T_world_cam if T_world_cam is None else np.asarray(T_world_cam, np.float64)
    return downsample(P @ T[:3, :3].T + T[:3, 3], voxel_m, N @ T[:3, :3].T)


def downsample(points, voxel_m: float, normals=None):
    """Average points (and normals, re-normalised) per ``voxel_m`` voxel of a grid anchored
    at the origin; ``points`` an (N, 3) array or an Open3D cloud (its normals used).

    Returns
    -------
    open3d.geometry.PointCloud (with normals when there were any)
    """
    import open3d as o3d

    if hasattr(points, "points"):
        normals = np.asarray(points.normals) if points.has_normals() else None
        points = np.asarray(points.points)
    P = np.asarray(points, dtype=np.float64)
    out = o3d.geometry.PointCloud()
    if len(P) == 0:
        return out
    key = np.floor(P / voxel_m).astype(np.int64)
    key -= key.min(axis=0)
    span = key.max(axis=0) + 1
    flat = (key[:, 0] * span[1] + key[:, 1]) * span[2] + key[:, 2]
    _, inv, count = np.unique(flat, return_inverse=True, return_counts=True)
    inv = inv.ravel()

    def mean(a):
        return np.stack([np.bincount(inv, a[:, j], len(count)) for j in range(3)], axis=1)

    out.points = o3d.utility.Vector3dVector(mean(P) / count[:, None])
    if normals is not None:
        Nv = mean(np.asarray(normals, dtype=np.float64))
        Nv /= np.maximum(np.linalg.norm(Nv, axis=1, keepdims=True), 1e-300)
        out.normals = o3d.utility.Vector3dVector(Nv)
    return out


def _tensor_device(device: str | None):
    """Open3D device: ``None`` / ``"auto"`` picks ``CUDA:0`` when this Open3D build has CUDA
    and a GPU is visible, else ``CPU:0``."""
    import open3d as o3d

    if device in (None, "auto"):
        return o3d.core.Device("CUDA:0" if o3d.core.cuda.is_available() else "CPU:0")
    if str(device).upper().startswith("CUDA") and not o3d.core.cuda.is_available():
        raise ConfigError(
            f"device={device!r}: this Open3D build sees no CUDA GPU; use device='cpu' (or "
            "'auto') or install a CUDA build of Open3D on a machine with a GPU"
        )
    return o3d.core.Device(str(device).upper().replace("CPU", "CPU:0").replace(":0:0", ":0"))


#: surface a TSDF volume is sized for from the start (m^2): a 4 x 4 x 2.5 m room's walls,
#: floor and ceiling (72 m^2) and its furniture
TSDF_SURFACE_M2 = 80.0
#: the most memory a TSDF volume allocates up front (MB)
TSDF_PREALLOC_MB = 512


def tsdf_block_count(voxel_m: float, block_resolution: int = 8) -> int:
    """Initial block capacity of a :class:`TsdfVolume` for :data:`TSDF_SURFACE_M2` of
    surface: three times the blocks that tile it (a surface crosses block faces obliquely,
    and the truncation band is about one 8-voxel block thick), at least 1000 and at most what
    :data:`TSDF_PREALLOC_MB` holds (voxels of at most 20 bytes: TSDF, weight, colour), beyond which
    the map grows."""
    edge = voxel_m * block_resolution
    cap = TSDF_PREALLOC_MB * 1e6 / (20 * block_resolution**3)
    return int(max(1000, min(cap, math.ceil(3 * TSDF_SURFACE_M2 / edge**2))))


class TsdfVolume:
    """A truncated signed distance volume (Open3D's tensor ``VoxelBlockGrid``) that frames
    are integrated into one at a time, so that nothing but the volume is kept.

    Parameters
    ----------
    voxel_m : float, metres
        Voxel edge length.
    trunc_voxels : float
        Truncation distance of the signed distance, in voxels (Open3D's
        ``trunc_voxel_multiplier``; Open3D defaults to 8, 4 keeps thin structures and single views
        sharper: its skirts at occlusion edges are half as long).
    depth_max_m : float, metres
        Depth beyond this is not integrated.
    block_resolution : int
        Voxels per block edge (8: blocks of 8^3 voxels). Blocks are allocated where the
        truncation band passes, so smaller blocks hold fewer empty voxels: on the 2-stop
        mission (24 frames, 2 cm voxels) 8 against Open3D's customary 16 took 0.93 against 1.5
        CPU s for integration and extraction together, for the same surface.
    block_count : int or None
        Initial capacity of the block hash map; it grows when exceeded, but a grown map
        integrates about 2.5x slower on Open3D 0.20's CPU (measured: 31 against 12 ms per
        640x480 frame), so the capacity should hold the scene from the start. Each block
        holds ``block_resolution^3`` voxels allocated up front (1000 blocks of 8^3 voxels
        with colour: 10 MB). None: room for :data:`TSDF_SURFACE_M2` of surface
        (:func:`tsdf_block_count`).
    device : "auto", "cpu" or "cuda:0"
        Where the volume lives; "auto" takes the GPU when Open3D has CUDA and one is visible.
    color : bool
        Integrate colour (frames without colour give grey).

    Notes
    -----
    The integration is a pinhole projection: lens distortion in the intrinsics is ignored
    (a warning is logged once), so undistort such frames first.
    """

    def __init__(
        self,
        voxel_m: float = 0.01,
        *,
        trunc_voxels: float = 4.0,
        depth_max_m: float = 6.0,
        block_resolution: int = 8,
        block_count: int | None = None,
        device: str | None = "auto",
        color: bool = True,
    ):
        import open3d as o3d

        if not (voxel_m > 0 and math.isfinite(voxel_m)):
            raise ConfigError(f"TSDF voxel_m={voxel_m!r}: must be a positive length in metres")
        if not trunc_voxels >= 1:
            raise ConfigError(f"TSDF trunc_voxels={trunc_voxels!r}: must be >= 1 voxel")
        if not depth_max_m > 0:
            raise ConfigError(f"TSDF depth_max_m={depth_max_m!r}: must be positive (metres)")
        self.voxel_m = float(voxel_m)
        self.trunc_voxels = float(trunc_voxels)
        self.depth_max_m = float(depth_max_m)
        self.device = _tensor_device(device)
        self.color = bool(color)
        # with colour, weights (frame counts) and colours (8-bit averages; Open3D scales
        # them by 255 to store them) are uint16: 12 bytes a voxel against 20, the same
        # surface. Open3D 0.20 integrates uint16 weights only beside uint16 colours.
        small = o3d.core.uint16 if self.color else o3d.core.float32
        names = ["tsdf", "weight"]
        dtypes, channels = [o3d.core.float32, small], [1, 1]
        if self.color:
            names.append("color")
            dtypes.append(small)
            channels.append(3)
        self._grid = o3d.t.geometry.VoxelBlockGrid(
            attr_names=names,
            attr_dtypes=dtypes,
            attr_channels=channels,
            voxel_size=self.voxel_m,
            block_resolution=int(block_resolution),
            block_count=int(
                tsdf_block_count(self.voxel_m, int(block_resolution))
                if block_count is None
                else block_count
            ),
            device=self.device,
        )
        self.frames_integrated = 0
        self.frames_skipped = 0
        self._warned_distortion = False
        #: voxel blocks of the last integrated frame (what a raycast from near its pose sees)
        self.last_blocks = None

    @property
    def grid(self):
        """The underlying ``open3d.t.geometry.VoxelBlockGrid``."""
        return self._grid

    def integrate(self, frame: Frame, T_world_cam: np.ndarray | None = None) -> bool:
        """Integrate one frame at ``T_world_cam`` (default: the frame's own pose).

        A frame without a valid depth pixel within ``depth_max_m`` (a camera against a wall,
        a covered lens) has nothing to integrate: it is skipped (counted in
        ``frames_skipped``) rather than stopping the scan. Returns whether it was integrated.
        """
        import open3d as o3d

        d = frame.depth
        if not np.any((d > 0) & (d <= self.depth_max_m)):
            self.frames_skipped += 1
            log.info("TSDF: a frame without valid depth within %.2f m skipped", self.depth_max_m)
            return False
        o3c = o3d.core
        intr = frame.intrinsics
        if intr.has_distortion and not self._warned_distortion:
            log.warning("TSDF integration ignores lens distortion: undistort the frames first")
            self._warned_distortion = True
        T = frame.T_world_cam if T_world_cam is None else np.asarray(T_world_cam, np.float64)
        K = o3c.Tensor(intr.K, o3c.float64)
        ext = o3c.Tensor(invert(T), o3c.float64)
        on_cpu = self.device.get_type() == o3c.Device.DeviceType.CPU

        def image(a: np.ndarray):
            # shares the array's memory (no copy) for the call; the GPU gets its own copy
            img = o3d.t.geometry.Image(o3c.Tensor.from_numpy(np.ascontiguousarray(a)))
            return img if on_cpu else img.to(self.device)

        depth = image(frame.depth.astype(np.float32, copy=False))
        blocks = self._grid.compute_unique_block_coordinates(
            depth, K, ext, 1.0, self.depth_max_m, self.trunc_voxels
        )
        if self.color:
            col = self._colour_buffer(frame.depth.shape)
            if frame.rgb is None:
                col.fill(0.5)
            else:
                np.multiply(frame.rgb, np.float32(1 / 255.0), out=col, dtype=np.float32)
            self._grid.integrate(
                blocks, depth, image(col), K, K, ext, 1.0, self.depth_max_m, self.trunc_voxels
            )
        else:
            self._grid.integrate(blocks, depth, K, ext, 1.0, self.depth_max_m, self.trunc_voxels)
        self.last_blocks = blocks
        self.frames_integrated += 1
        return True

    def _colour_buffer(self, shape: tuple[int, int]) -> np.ndarray:
        """One float32 colour image reused for every frame of this size (a fresh 3.7 MB
        array per 640x480 frame cost its page faults every time)."""
        buf = getattr(self, "_colour", None)
        if buf is None or buf.shape[:2] != tuple(shape):
            buf = self._colour = np.empty(tuple(shape) + (3,), np.float32)
        return buf

    def _check(self) -> None:
        if self.frames_integrated == 0:
            if self.frames_skipped:
                raise ConfigError(
                    f"TsdfVolume: none of the {self.frames_skipped} frames had valid depth "
                    f"within depth_max_m={self.depth_max_m}: check that depth is in metres "
                    "and the depth range"
                )
            raise ConfigError("TsdfVolume: no frame integrated yet; call integrate(frame) first")

    def mesh(self, *, min_observations: int = 1):
        """The zero level set as a legacy ``open3d.geometry.TriangleMesh`` (metres, world
        frame, vertex colours and normals), from voxels seen in at least
        ``min_observations`` frames. Raises when it is empty (nothing observed)."""
        self._check()
        if min_observations < 1:
            raise ConfigError(f"min_observations={min_observations!r}: must be >= 1")
        # Open3D keeps voxels whose weight exceeds the threshold strictly
        grid_mesh = self._grid.extract_triangle_mesh(weight_threshold=min_observations - 0.5)
        if "positions" not in grid_mesh.vertex or len(grid_mesh.vertex["positions"]) == 0:
            raise ConfigError(
                f"TSDF mesh is empty after {self.frames_integrated} frames (min_observations="
                f"{min_observations}): check the poses, depth_max_m={self.depth_max_m} and "
                "that depth is in metres"
            )
        # straight from the tensor mesh's arrays (its legacy copy cost as much as sorting)
        vertex = grid_mesh.vertex
        mesh = canonical_mesh_arrays(
            vertex["positions"].cpu().numpy(),
            grid_mesh.triangle["indices"].cpu().numpy(),
            vertex["colors"].cpu().numpy() if "colors" in vertex else None,
        )
        mesh.compute_vertex_normals()
        return mesh

    def point_cloud(self, *, min_observations: int = 1):
        """Surface points (the mesh's vertices, with colours and normals) as a legacy
        ``open3d.geometry.PointCloud``; Open3D 0.20's own point extraction of a
        ``VoxelBlockGrid`` returns no points on CPU, so the mesh is the source."""
        return mesh_vertex_cloud(self.mesh(min_observations=min_observations))

    @property
    def n_blocks(self) -> int:
        """Allocated voxel blocks (memory grows with these)."""
        return int(self._grid.hashmap().size())


def mesh_vertex_cloud(mesh):
    """A triangle mesh's vertices, with their colours and normals, as a point cloud."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(mesh.vertices)
    pcd.colors = mesh.vertex_colors
    pcd.normals = mesh.vertex_normals
    return pcd


def canonical_mesh(mesh):
    """The same triangle mesh in an order that depends only on its geometry: vertices sorted
    by (x, y, z) with coincident ones merged (their colours averaged), each triangle started
    at its smallest index (its orientation kept) and the triangles sorted.

    Open3D's TSDF extraction is multi-threaded: its blocks, and so its vertices and
    triangles, come out in a different order from run to run, which changes the points
    sampled on the mesh and the last digits of every sum over it. After this, the same
    volume gives the same arrays. Normals are dropped (recompute them).
    """
    colours = np.asarray(mesh.vertex_colors) if mesh.has_vertex_colors() else None
    return canonical_mesh_arrays(np.asarray(mesh.vertices), np.asarray(mesh.triangles), colours)


def _order_key(values: np.ndarray) -> np.ndarray:
    """uint32 keys in the order of float32 ``values`` (equal values, -0.0 and 0.0 aside,
    equal keys): the IEEE bit patterns with the sign bit flipped for positive numbers and
    every bit flipped for negative ones."""
    bits = values.view(np.uint32)
    top = np.uint32(1 << 31)
    return np.where(bits & top, ~bits, bits | top)


def _vertex_order(V: np.ndarray) -> np.ndarray:
    """``np.lexsort((z, y, x))`` of an (N, 3) float array, in one fewer pass for float32
    coordinates (x and y's keys packed into one 64-bit key)."""
    if V.dtype == np.float32:
        k = _order_key(np.ascontiguousarray(V)).astype(np.uint64)
        return np.lexsort((k[:, 2], (k[:, 0] << np.uint64(32)) | k[:, 1]))
    return np.lexsort((V[:, 2], V[:, 1], V[:, 0]))


def canonical_mesh_arrays(V: np.ndarray, F: np.ndarray, colours: np.ndarray | None = None):
    """:func:`canonical_mesh` of a mesh given as arrays: vertices ``V`` (N, 3; float32 as
    Open3D's tensor meshes hold them, or float64), triangles ``F`` (M, 3) and optional vertex
    colours (N, 3). Returns a legacy ``open3d.geometry.TriangleMesh`` (float64 vertices; the
    same arrays whichever of the two dtypes the vertices came in)."""
    import open3d as o3d

    order = _vertex_order(V)
    Vs = V[order].astype(np.float64, copy=False)
    new = np.r_[True, np.any(Vs[1:] != Vs[:-1], axis=1)]
    group = np.cumsum(new) - 1
    index = np.empty(len(V), dtype=np.int64)
    index[order] = group
    F = index[F]
    a, b, c = F[:, 0], F[:, 1], F[:, 2]
    keep = (a != b) & (b != c) & (a != c)
    a, b, c = a[keep], b[keep], c[keep]
    # start each triangle at its smallest index, keeping its cyclic order
    at_b = (b < a) & (b < c)
    at_c = (c < a) & (c < b)
    F = np.empty((len(a), 3), dtype=np.int64)
    F[:, 0] = np.where(at_b, b, np.where(at_c, c, a))
    F[:, 1] = np.where(at_b, c, np.where(at_c, a, b))
    F[:, 2] = np.where(at_b, a, np.where(at_c, b, c))
    n = np.int64(max(len(Vs), 1))
    if n < 2_000_000:  # one int64 key per triangle: n^3 < 2^63
        F = F[np.argsort((F[:, 0] * n + F[:, 1]) * n + F[:, 2])]
    else:
        F = F[np.lexsort((F[:, 2], F[:, 1], F[:, 0]))]
    out = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(Vs[new]), o3d.utility.Vector3iVector(F.astype(np.int32))
    )
    if colours is not None and len(colours):
        C = colours[order].astype(np.float64, copy=False)
        count = np.bincount(group)
        out.vertex_colors = o3d.utility.Vector3dVector(
            np.stack([np.bincount(group, C[:, j]) for j in range(3)], axis=1) / count[:, None]
        )
    return out


def integrate_frames(
    volume: TsdfVolume,
    frames: Iterable[Frame],
    poses: np.ndarray | None = None,
    *,
    use: np.ndarray | None = None,
    wrap: Any = None,
) -> TsdfVolume:
    """Integrate ``frames`` into ``volume`` (a :class:`TsdfVolume`), each at ``poses[i]``
    (``(N, 4, 4)``; None: each frame's own ``T_world_cam``); ``use`` (N,) bool leaves frames
    out; ``wrap`` (e.g. a progress bar) wraps the frame iterator. The one TSDF path of labkit:
    the scans' meshes and ``labkit reconstruct`` integrate through it. A frame without valid
    depth is counted in ``volume.frames_skipped``; ``volume.mesh()`` raises when none was
    integrated. Returns ``volume``."""
    it = frames if wrap is None else wrap(frames)
    n = 0
    for i, frame in enumerate(it):
        if poses is not None and i >= len(poses):
            raise ConfigError(f"integrate_frames: more frames than the {len(poses)} poses")
        if use is None or use[i]:
            volume.integrate(frame, None if poses is None else poses[i])
        n += 1
    if poses is not None and n != len(poses):
        raise ConfigError(f"integrate_frames: {len(poses)} poses but {n} frames")
    if use is not None and len(use) != n:
        raise ConfigError(f"integrate_frames: use has {len(use)} entries for {n} frames")
    return volume


def cloud_distance(source, target) -> np.ndarray:
    """Distance (metres) from each point of ``source`` to its nearest point in ``target``."""
    return np.asarray(source.compute_point_cloud_distance(target))


def pose_consistency(frames: list[Frame], reference: int = 0, *, stride: int = 2) -> np.ndarray:
    """Mean nearest-neighbour distance (metres) from each frame's world cloud to the reference
    frame's: a few millimetres when the poses and their convention are right."""
    ref = frames[reference].to_pointcloud(stride=stride)
    return np.array(
        [float(cloud_distance(f.to_pointcloud(stride=stride), ref).mean()) for f in frames]
    )


def frame_cloud(
    frame: Frame,
    *,
    stride: int = 1,
    depth_max_m: float | None = None,
    normals_radius_m: float | None = 0.1,
    normals_max_nn: int = 30,
):
    """World-frame cloud of one frame with normals oriented towards the camera.

    Normals use Open3D's hybrid KD-tree search (``normals_radius_m`` metres, at most
    ``normals_max_nn`` neighbours; the study's 0.1 m / 30), estimated in the camera frame
    and oriented towards the optical centre before the world transform, so that each
    normal points to where it was seen from. ``normals_radius_m=None`` skips normals.
    """
    import open3d as o3d

    pcd = frame.to_pointcloud(world=False, stride=stride, depth_max_m=depth_max_m)
    if normals_radius_m and len(pcd.points) >= 3:
        pcd.estimate_normals(
            o3d.geometry.KDTreeSearchParamHybrid(radius=normals_radius_m, max_nn=normals_max_nn)
        )
        pcd.orient_normals_towards_camera_location(np.zeros(3))
    return pcd.transform(frame.T_world_cam)


def crop_box(pcd, center, size):
    """Keep the points inside an axis-aligned box (``center`` and ``size`` in metres)."""
    import open3d as o3d

    c = np.asarray(center, dtype=np.float64)
    half = 0.5 * np.asarray(size, dtype=np.float64)
    if np.any(half <= 0):
        raise ConfigError(f"crop_box size {size!r}: every side must be positive")
    box = o3d.geometry.AxisAlignedBoundingBox(c - half, c + half)
    return pcd.crop(box)


def remove_outliers(pcd, nb_neighbors: int = 100, std_ratio: float = 2.0):
    """Statistical outlier removal (the study's 100 neighbours, 2.0 sigma).

    Returns the filtered cloud; clouds with fewer points than ``nb_neighbors`` come back
    unchanged (the statistic is undefined there).
    """
    if len(pcd.points) <= nb_neighbors:
        return pcd
    filtered, _ = pcd.remove_statistical_outlier(nb_neighbors=nb_neighbors, std_ratio=std_ratio)
    return filtered
