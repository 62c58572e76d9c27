"""Dense frame-to-model tracking (KinectFusion's scheme on Open3D's tensor primitives).

Each frame is registered against the fused model, not against a sample of points: the TSDF
(:class:`labkit.recon.fusion.TsdfVolume`) is raycast from the last pose
(``VoxelBlockGrid.ray_cast``) and the frame's depth is aligned to that rendered depth by
projective point-to-plane odometry on an image pyramid
(``open3d.t.pipelines.odometry.rgbd_odometry_multi_scale``: every valid pixel at every
level), with a photometric term beside the geometric one when colour is registered to depth
(``Method.Hybrid``, ``dense_photometric``) and geometry alone where it is not or by default.

Two details matter for accuracy and are measured, not assumed:

- Open3D 0.20's CPU raycast looks voxels up by truncation, so its depth lies about half a
  voxel per axis behind the surface (on a 7-Scenes frame at 6 mm voxels the rendered depth
  was 4.3 mm behind the frame's own depth, 16 mm at 2 cm). Rendering from a camera shifted by
  the measured offset removes it (median 0.4-1.2 mm). :func:`raycast_offset_voxels` measures
  the offset once per process on a synthetic plane, so a fixed Open3D needs no change here.
- The raycast dominates the time per frame (about 100 ms at 640x480 on a 2-core VM), so
  frames wider than 400 pixels are tracked at half resolution (``downsample``), still every
  pixel of that grid; integration stays at full resolution.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math

import numpy as np

from labkit.camera import Frame, Intrinsics
from labkit.poses import invert, nearest_rigid
from labkit.recon.registration import correction_size

__all__ = [
    "DenseResult", "DenseTracker", "normal_share", "prime_raycast", "raycast_offset_voxels",
    "tracking_downsample",
]

log = logging.getLogger(__name__)


@dataclasses.dataclass
class DenseResult:
    """One frame's registration against the model.

    Attributes
    ----------
    T_world_cam : (4, 4) the estimated pose (the prediction when not accepted)
    fitness : share of the frame's tracking pixels with a model correspondence
    rmse_m : inlier residual, metres
    accepted : passed the gates (fitness, step size, a solvable system)
    reason : why not, when not
    """

    T_world_cam: np.ndarray
    fitness: float
    rmse_m: float
    accepted: bool
    reason: str = ""


@functools.cache
def raycast_offset_voxels() -> float:
    """The shift (in voxels, along +x, +y, +z of the world) of the raycasting camera that
    makes Open3D's raycast depth unbiased: 0.5 on Open3D 0.20 (voxels looked up by
    truncation), 0 where the lookup rounds. Measured once on a plane 1 m in front of a
    camera, among 0 and 0.5 voxel, by the median rendered-minus-true depth."""
    import open3d as o3d

    o3c = o3d.core
    w, h, voxel = 64, 48, 0.01
    K = np.array([[60.0, 0, 31.5], [0, 60.0, 23.5], [0, 0, 1]])
    depth = np.full((h, w), 1.0 + 0.37 * voxel, np.float32)  # off the voxel lattice
    grid = o3d.t.geometry.VoxelBlockGrid(
        ("tsdf", "weight"), (o3c.float32, o3c.float32), (1, 1), voxel, 8, 1000,
        o3c.Device("CPU:0"),
    )
    img = o3d.t.geometry.Image(o3c.Tensor(depth))
    Kt = o3c.Tensor(K, o3c.float64)
    eye = o3c.Tensor(np.eye(4), o3c.float64)
    blocks = grid.compute_unique_block_coordinates(img, Kt, eye, 1.0, 3.0, 4.0)
    grid.integrate(blocks, img, Kt, eye, 1.0, 3.0, 4.0)
    errors = {}
    for shift in (0.0, 0.5):
        T = np.eye(4)
        T[:3, 3] = shift * voxel
        r = grid.ray_cast(
            blocks, Kt, o3c.Tensor(invert(T), o3c.float64), w, h, ["depth"], 1.0, 0.1, 3.0,
            0.5, 4.0, 8,
        )
        d = r["depth"].numpy()[..., 0]
        ok = d > 0
        errors[shift] = abs(float(np.median(d[ok] - depth[ok]))) if ok.any() else math.inf
    best = min(errors, key=errors.get)
    log.info("raycast offset %.1f voxel (median depth errors %s)", best, errors)
    return best


def prime_raycast(grid, blocks: int = 200_000) -> None:
    """Grow ``grid``'s raycast range-map buffer once, beyond what a frame needs.

    Open3D 0.20 keeps, per ``VoxelBlockGrid``, a buffer of range "fragments" (about one per
    voxel block in view); a raycast that needs more than it holds warns ("Could not generate
    full range map"), grows it, and returns a depth map with some rays cut short: on a
    7-Scenes frame the first raycast after a growth differed from the same raycast repeated
    by up to 2.8 m on 0.07 % of the pixels, enough to send dense tracking off within 30
    frames. Here ``blocks`` block coordinates in front of a camera are raycast (twice: Open3D
    grows the buffer one fragment short) on the empty grid, which needs only the coordinates.
    """
    import open3d as o3d

    o3c = o3d.core
    n = int(math.ceil(blocks ** (1 / 3)))
    idx = np.stack(np.meshgrid(*(np.arange(n),) * 3, indexing="ij"), -1).reshape(-1, 3)
    keys = o3c.Tensor((idx[:blocks] - [n // 2, n // 2, -2]).astype(np.int32))
    K = o3c.Tensor(np.array([[50.0, 0, 31.5], [0, 50.0, 23.5], [0, 0, 1]]), o3c.float64)
    eye = o3c.Tensor(np.eye(4), o3c.float64)
    for _ in range(2):
        grid.ray_cast(keys, K, eye, 64, 48, ["depth"], 1.0, 0.01, 1e4, 0.5, 4.0, 1)


def normal_share(depth: np.ndarray) -> float:
    """The share of an image's pixels that have a vertex-map normal: valid depth at the
    pixel and at its right and lower neighbours (what projective point-to-plane needs of the
    model it registers against, and what a model fused from such depth holds).

    Depth reprojected into a larger colour grid (the shared shelf bin, RealSense depth
    aligned to colour) is a sieve of one-pixel holes: 34 % valid and 12 % with a normal at
    the tracking resolution, where dense tracking's fitness then stayed at 0.01-0.16; a Kinect
    or Redwood frame has 87-100 %."""
    v = np.asarray(depth) > 0
    if v.shape[0] < 2 or v.shape[1] < 2:
        return 0.0
    return float(np.count_nonzero(v[:-1, :-1] & v[1:, :-1] & v[:-1, 1:])) / v.size


def tracking_downsample(width: int) -> int:
    """Pixel stride of the tracking images: 2 for frames wider than 400 pixels, else 1."""
    return 2 if width > 400 else 1


class DenseTracker:
    """Registers frames against a :class:`labkit.recon.fusion.TsdfVolume` by its raycast.

    Parameters
    ----------
    volume : labkit.recon.fusion.TsdfVolume
        The model; the caller integrates each tracked frame into it.
    intrinsics : Intrinsics of the frames
    depth_min_m, depth_max_m : depth range used, metres
    depth_diff_m : float, metres
        Largest depth difference of a correspondence (Open3D's ``depth_outlier_trunc``); the
        Huber threshold is 5/7 of it (Open3D's default ratio).
    iterations : iterations per pyramid level, coarse to fine (its length is the levels)
    downsample : pixel stride of the tracking images (None: :func:`tracking_downsample`)
    min_fitness : gate on the share of pixels with a correspondence
    max_step_m, max_step_deg : gate on the correction of the prediction
    use_color : add the photometric term (colour must be registered to depth)
    """

    def __init__(
        self,
        volume,
        intrinsics: Intrinsics,
        *,
        depth_min_m: float,
        depth_max_m: float,
        depth_diff_m: float,
        iterations: tuple[int, ...] = (6, 3, 1),
        downsample: int | None = None,
        min_fitness: float = 0.3,
        max_step_m: float = 0.5,
        max_step_deg: float = 20.0,
        use_color: bool = False,
    ):
        import open3d as o3d

        self.volume = volume
        self.intrinsics = intrinsics
        self.depth_min_m = float(depth_min_m)
        self.depth_max_m = float(depth_max_m)
        self.depth_diff_m = float(depth_diff_m)
        self.ds = int(downsample or tracking_downsample(intrinsics.width))
        self.min_fitness = float(min_fitness)
        self.max_step_m = float(max_step_m)
        self.max_step_deg = float(max_step_deg)
        self.use_color = bool(use_color) and volume.color
        o3c = o3d.core
        odo = o3d.t.pipelines.odometry
        K = intrinsics.K.astype(np.float64).copy()
        K[:2] /= self.ds  # pixel j of the strided grid is pixel ds * j of the full one
        self.K = o3c.Tensor(K, o3c.float64)
        self.criteria = [odo.OdometryConvergenceCriteria(int(n)) for n in iterations]
        self.loss = odo.OdometryLossParams(self.depth_diff_m, 5.0 / 7.0 * self.depth_diff_m, 0.1)
        self.method = odo.Method.Hybrid if self.use_color else odo.Method.PointToPlane
        self.offset_m = raycast_offset_voxels() * volume.voxel_m
        self._blank = None
        if volume.frames_integrated == 0:
            prime_raycast(volume.grid)

    def raycast(self, T_world_cam: np.ndarray, *, downsample: int | None = None):
        """The model seen from ``T_world_cam``: rendered depth (h, w) float32 metres (0 where
        no surface) and colour (h, w, 3) float32 in [0, 1] (None unless the photometric term
        is on), at the tracking resolution (or at pixel stride ``downsample``)."""
        import open3d as o3d

        o3c = o3d.core
        ds = self.ds if downsample is None else int(downsample)
        K = self.intrinsics.K.astype(np.float64).copy()
        K[:2] /= ds
        w, h = self.intrinsics.width // ds, self.intrinsics.height // ds
        blocks = self.volume.last_blocks
        if blocks is None:
            return np.zeros((h, w), np.float32), None
        T = np.array(T_world_cam, dtype=np.float64)
        T[:3, 3] += self.offset_m
        # colour only for the photometric term: rendering it costs a third more (42 against
        # 33 ms at 320x240, 8 mm voxels, 2 cores)
        attrs = ["depth", "color"] if self.use_color else ["depth"]
        weight = min(3.0, float(self.volume.frames_integrated)) - 0.5
        r = self.volume.grid.ray_cast(
            blocks, o3c.Tensor(K, o3c.float64), o3c.Tensor(invert(T), o3c.float64), w, h,
            attrs, 1.0, self.depth_min_m, self.depth_max_m, weight,
            self.volume.trunc_voxels, 8,
        )
        # copies: the arrays must not outlive the tensors' memory
        depth = np.array(r["depth"].cpu().numpy()[..., 0], dtype=np.float32, copy=True)
        color = None
        if self.use_color:
            color = np.array(r["color"].cpu().numpy(), dtype=np.float32, copy=True)
        return depth, color

    def _rgbd(self, depth: np.ndarray, color: np.ndarray | None):
        """An Open3D RGBD image of copies of ``depth`` and ``color`` (blank when None)."""
        import open3d as o3d

        if color is None:
            if self._blank is None or self._blank.shape[:2] != depth.shape:
                self._blank = np.zeros(depth.shape + (3,), np.float32)
            color = self._blank
        t = o3d.core.Tensor  # copies
        return o3d.t.geometry.RGBDImage(
            o3d.t.geometry.Image(t(np.ascontiguousarray(color, dtype=np.float32))),
            o3d.t.geometry.Image(t(np.ascontiguousarray(depth, dtype=np.float32))),
        )

    def track(self, frame: Frame, T_ref: np.ndarray, T_pred: np.ndarray) -> DenseResult:
        """Register ``frame`` against the model raycast from ``T_ref`` (the last pose),
        starting from the prediction ``T_pred``."""
        import open3d as o3d

        ds = self.ds
        depth = frame.depth[::ds, ::ds]
        share = normal_share(depth)
        if share < self.min_fitness:  # the fitness gate cannot be passed: spare the raycast
            return DenseResult(
                T_pred, 0.0, math.inf, False,
                f"depth too sparse for dense tracking: {share:.0%} of the pixels have a normal "
                f"(min_fitness {self.min_fitness:.2f})",
            )
        model_depth, model_color = self.raycast(T_ref)
        if np.count_nonzero(model_depth) < 100:
            return DenseResult(T_pred, 0.0, math.inf, False, "the model raycast is empty")
        color = None
        if self.use_color and frame.rgb is not None and model_color is not None:
            color = frame.rgb[::ds, ::ds].astype(np.float32) * np.float32(1 / 255.0)
        if color is None:
            model_color = None
        method = self.method if color is not None else o3d.t.pipelines.odometry.Method.PointToPlane
        init = invert(T_ref) @ T_pred
        try:
            res = o3d.t.pipelines.odometry.rgbd_odometry_multi_scale(
                self._rgbd(depth, color),
                self._rgbd(model_depth, model_color),
                self.K,
                o3d.core.Tensor(init, o3d.core.float64),
                1.0,
                self.depth_max_m,
                self.criteria,
                method,
                self.loss,
            )
        except RuntimeError as exc:  # Open3D: "Singular 6x6 linear system detected"
            msg = str(exc).split("] ")[-1].split("\x1b")[0].strip()
            return DenseResult(T_pred, 0.0, math.inf, False, f"dense odometry failed: {msg}")
        T = T_ref @ res.transformation.cpu().numpy()
        if np.all(np.isfinite(T)):
            T = nearest_rigid(T)
        fitness, rmse = float(res.fitness), float(res.inlier_rmse)
        if not np.all(np.isfinite(T)):
            return DenseResult(T_pred, 0.0, math.inf, False, "dense odometry diverged")
        if fitness < self.min_fitness:
            return DenseResult(
                T_pred, fitness, rmse, False, f"fitness {fitness:.2f} < {self.min_fitness:.2f}"
            )
        dt, dr = correction_size(T_pred, T)
        if dt > self.max_step_m or dr > self.max_step_deg:
            return DenseResult(
                T_pred, fitness, rmse, False,
                f"correction {dt:.3f} m / {dr:.1f} deg beyond max_step "
                f"{self.max_step_m:.3f} m / {self.max_step_deg} deg",
            )
        return DenseResult(T, fitness, rmse, True)
