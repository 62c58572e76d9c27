"""The D4xx sensor model and the colour cameras of the digital twin.

Depth (:func:`render_frame`) is ray cast from the *depth origin*, which on an Intel RealSense
D4xx is the left infrared imager; the right imager sits ``baseline_m`` along the depth
camera's **+x** axis (to the right, looking out of the camera). Consequences, all modelled:

- **Stereo occlusion.** A point seen from the left imager but hidden from the right one has
  no match and reads 0. The right imager looks from further right, so a foreground object
  hides the background just to its **left** in the image: holes appear on the left side of
  foreground objects (the same side as the left band).
- **Left band.** The leftmost columns of the left imager see space outside the right
  imager's field of view: invalid when ``u - fx * baseline / Z < 0`` (about 20 px at 1 m at
  640x480, 10 px at 2 m), or a fixed ``left_band_px`` columns.
- **Minimum Z.** The disparity search covers ``max_disparity_px`` = 126 px, so depth closer
  than ``fx * baseline / 126`` (0.155 m at 640x480, 0.168 m at 848x480) is invalid.
- **Noise.** RMS error ``Z^2 * subpixel / (fx * baseline)`` (Intel's formula; metres in,
  metres out): a per-pixel Gaussian plus a small spatially smooth (low-frequency) component
  with the same total variance, unbiased, then quantised to ``depth_units_m``.
- **Dropouts** on grazing surfaces (probabilistic ramp around ``grazing_angle_deg``), on dark
  and on shiny materials (spatially clumped, marginal probability as configured), beyond
  ``max_range_m`` (the study's 6 m truncation; the sensor's own range is ~10 m) and where the
  ray hits nothing.

Every frame comes with its ground truth: exact z-depth, normals, object and material ids,
and a per-pixel invalid-cause map (:data:`INVALID_CODES`).

Colour is albedo (plain or procedural texture) x Lambertian shading from the scene's lights
with shadow rays, plus ambient and a Blinn-Phong highlight on shiny materials, then
exposure, white balance, vignetting, gamma, seeded noise and uint8 clipping. The aligned
colour image shares the depth pixel grid (like ``rs.align``); :func:`render_color` renders
the colour camera itself, with its lens distortion applied exactly (each output pixel is
traced along its undistorted ray).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import numpy as np

from labkit.camera import Frame, Intrinsics, pixel_rays, realsense_preset
from labkit.errors import ConfigError
from labkit.poses import make_pose
from labkit.sim.actuators import make_rng
from labkit.sim.scene import SURFACE_CLASSES, Scene
from labkit.sim.shading import (  # noqa: F401
    _dot,
    _expose,
    _gamma_lut,
    _normalize,
    shade,
)

__all__ = [
    "INVALID_CODES",
    "DepthSensorConfig",
    "ColorCameraConfig",
    "d435_rgb",
    "d415_rgb",
    "fpv_poor",
    "RenderResult",
    "render_frame",
    "render_color",
    "shade",
    "noise_rms_model",
    "camera_rays",
    "to_frame",
]

INVALID_CODES: dict[str, int] = {
    "valid": 0,
    "range": 1,  # nothing hit, or beyond max_range_m
    "min_z": 2,  # closer than the minimum Z
    "left_band": 3,  # outside the second imager's field of view
    "stereo_occlusion": 4,  # hidden from the second imager
    "grazing": 5,  # incidence too oblique
    "dark": 6,  # dark material dropout
    "shiny": 7,  # specular material dropout
}
"""uint8 codes of :attr:`RenderResult.invalid` (0 = valid); the first cause found wins."""


# --------------------------------------------------------------------------------------------
# Configurations
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass
class DepthSensorConfig:
    """Parameters of the simulated D4xx depth stream (defaults: D435i at 640x480).

    Parameters
    ----------
    width, height : int, pixels, default 640, 480
        Stream resolution; 640x480 and 848x480 have presets.
    intrinsics : Intrinsics or None, default None
        Depth intrinsics; ``None`` takes ``realsense_preset(model, "depth", width, height)``.
    model : str, default "D435i"
        Preset name used when ``intrinsics`` is None.
    subpixel : float, pixels, default 0.08
        RMS subpixel disparity error (Intel: ~0.08, 0.03 on well-textured scenes).
    baseline_m : float, metres, default 0.050
        Stereo baseline (D435/D435i: 50 mm; pass 0.055 for a D415); the second (right) imager
        sits at ``second_imager_side * baseline_m`` along the camera x axis.
    second_imager_side : {+1, -1}, default +1
        +1 puts the second imager to the right (+x), as on a real D4xx (depth origin = left
        imager); stereo-occlusion holes then appear on the left of foreground objects.
    depth_units_m : float, metres, default 0.001
        Quantisation step (Z16 depth units).
    min_z_m : float or None, metres, default None
        Minimum Z; ``None`` computes ``fx * baseline_m / max_disparity_px`` (0.155 m for the
        640x480 preset, 0.168 m at 848x480; datasheet: 0.105-0.175 m by resolution).
    max_disparity_px : float, pixels, default 126
        Disparity search range used for the default ``min_z_m``.
    max_range_m : float, metres, default 6.0
        Depth beyond this reads 0 (the study truncates at 6 m; the D435 itself reaches ~10 m,
        pass 10.0 to model the bare sensor).
    correlated_noise_fraction : float in [0, 1), default 0.2
        Share (in RMS) of the noise that is spatially smooth; the white part gets
        ``sqrt(1 - f^2)`` so the total RMS still follows the model.
    correlated_noise_scale_px : float, pixels, default 40
        Correlation length (grid spacing) of the smooth noise component.
    grazing_angle_deg : float, degrees, default 80
        Incidence angle (between the ray and the surface normal) at which half the pixels
        drop out.
    grazing_ramp_deg : float, degrees, default 10
        Width of the linear dropout ramp centred on ``grazing_angle_deg`` (0 -> 1).
    dark_invalid_prob : float, default 0.5
        Probability a pixel on a "dark" material reads 0.
    shiny_invalid_prob : float, default 0.3
        Probability a pixel on a "shiny" material reads 0.
    dropout_blob_px : float, pixels, default 6
        Correlation length of the dark/shiny dropout field (holes come in blobs); 0 gives
        independent pixels.
    left_band_px : int or None, default None
        ``None``: the geometric band (points outside the second imager's view); an int forces
        that many invalid columns on the left edge instead.
    occlusion_margin_m : float, metres, default 0.005
        A blocker must be at least this far in front of the point (seen from the second
        imager) to count as a stereo occlusion.
    flying_pixels : bool, default False
        Mix depth across depth edges (a fraction of edge pixels get a depth between the near
        and far side).
    flying_pixel_prob : float, default 0.5
        Share of depth-edge pixels that become flying pixels when enabled.
    flying_edge_m : float, metres, default 0.05
        Depth jump within a 3x3 neighbourhood that makes an edge.
    """

    width: int = 640
    height: int = 480
    intrinsics: Intrinsics | None = None
    model: str = "D435i"
    subpixel: float = 0.08
    baseline_m: float = 0.050
    second_imager_side: int = 1
    depth_units_m: float = 0.001
    min_z_m: float | None = None
    max_disparity_px: float = 126.0
    max_range_m: float = 6.0
    correlated_noise_fraction: float = 0.2
    correlated_noise_scale_px: float = 40.0
    grazing_angle_deg: float = 80.0
    grazing_ramp_deg: float = 10.0
    dark_invalid_prob: float = 0.5
    shiny_invalid_prob: float = 0.3
    dropout_blob_px: float = 6.0
    left_band_px: int | None = None
    occlusion_margin_m: float = 0.005
    flying_pixels: bool = False
    flying_pixel_prob: float = 0.5
    flying_edge_m: float = 0.05

    def __post_init__(self) -> None:
        if self.intrinsics is None:
            self.intrinsics = realsense_preset(self.model, "depth", self.width, self.height)
        else:
            size = (self.intrinsics.width, self.intrinsics.height)
            if (self.width, self.height) not in ((640, 480), size):
                raise ConfigError(
                    f"DepthSensorConfig: width x height = {self.width} x {self.height} but the "
                    f"intrinsics are {size[0]} x {size[1]}; pass intrinsics=None to take the "
                    "preset of that size, or scale the intrinsics with Intrinsics.scaled()"
                )
            self.width, self.height = size
        if self.intrinsics.has_distortion:
            raise ConfigError(
                "DepthSensorConfig.intrinsics has distortion: D4xx depth is rectified; pass "
                "intrinsics.undistorted()"
            )
        checks = [
            ("subpixel", self.subpixel >= 0, ">= 0 px"),
            ("baseline_m", self.baseline_m > 0, "> 0 m (0.050 for a D435)"),
            ("depth_units_m", self.depth_units_m >= 0, ">= 0 m (0 disables quantisation)"),
            ("max_range_m", self.max_range_m > 0, "> 0 m"),
            ("max_disparity_px", self.max_disparity_px > 0, "> 0 px"),
            ("correlated_noise_fraction", 0 <= self.correlated_noise_fraction < 1, "in [0, 1)"),
            ("correlated_noise_scale_px", self.correlated_noise_scale_px >= 1, ">= 1 px"),
            ("grazing_angle_deg", 0 < self.grazing_angle_deg <= 90, "in (0, 90] degrees"),
            ("grazing_ramp_deg", self.grazing_ramp_deg >= 0, ">= 0 degrees"),
            ("dark_invalid_prob", 0 <= self.dark_invalid_prob <= 1, "in [0, 1]"),
            ("shiny_invalid_prob", 0 <= self.shiny_invalid_prob <= 1, "in [0, 1]"),
            ("dropout_blob_px", self.dropout_blob_px >= 0, ">= 0 px"),
            ("occlusion_margin_m", self.occlusion_margin_m >= 0, ">= 0 m"),
            ("flying_pixel_prob", 0 <= self.flying_pixel_prob <= 1, "in [0, 1]"),
            ("second_imager_side", self.second_imager_side in (1, -1), "+1 or -1"),
        ]
        for name, ok, what in checks:
            if not ok:
                raise ConfigError(
                    f"DepthSensorConfig.{name}={getattr(self, name)!r}: must be {what}"
                )
        if self.min_z_m is not None and self.min_z_m < 0:
            raise ConfigError(f"DepthSensorConfig.min_z_m={self.min_z_m}: must be >= 0 m or None")
        if self.left_band_px is not None and not 0 <= self.left_band_px < self.width:
            raise ConfigError(
                f"DepthSensorConfig.left_band_px={self.left_band_px}: must be None (geometric) "
                f"or an int in [0, {self.width})"
            )

    @property
    def min_z(self) -> float:
        """Effective minimum Z in metres."""
        if self.min_z_m is not None:
            return float(self.min_z_m)
        return float(self.intrinsics.fx * self.baseline_m / self.max_disparity_px)

    def noise_rms(self, z_m: np.ndarray | float) -> np.ndarray | float:
        """Model depth RMS (metres) at z-depth ``z_m`` (metres)."""
        return noise_rms_model(z_m, self.intrinsics.fx, self.baseline_m, self.subpixel)


def noise_rms_model(z_m, f_px: float, baseline_m: float, subpixel: float = 0.08):
    """Intel's D4xx depth RMS error ``Z^2 * subpixel / (f_px * baseline)``.

    Parameters
    ----------
    z_m : float or array, metres
    f_px : float, pixels
    baseline_m : float, metres
    subpixel : float, pixels

    Returns
    -------
    float or array, metres
    """
    return np.asarray(z_m, dtype=np.float64) ** 2 * subpixel / (f_px * baseline_m)


@dataclasses.dataclass
class ColorCameraConfig:
    """A colour camera: geometry (intrinsics with distortion, mounting) and photometry.

    Parameters
    ----------
    intrinsics : Intrinsics
        With OpenCV (Brown-Conrady) distortion coefficients; rendering is exact for them.
    T_depth_color : (4, 4) float, default identity
        Pose of the colour camera in the depth camera's frame (``T_depth_color``); the D435's
        RGB imager sits ~15 mm to the right of the depth origin.
    exposure : float, default 1.0
        Gain on linear radiance before gamma (> 1 overexposes).
    white_balance : (3,) float, default (1, 1, 1)
        Per-channel gains (a green tint: G > R, B).
    gamma : float, default 2.2
        Display gamma; output = linear ** (1 / gamma).
    noise_std : float, default 0.01
        Std of additive Gaussian noise on the [0, 1] output, before quantisation.
    vignetting : float, default 0.0
        Radial fall-off strength: gain ``1 - vignetting * r^2`` with r = 1 at the image corner.
    supersample : int, default 1
        Rays per pixel along each axis (area averaged), for anti-aliased edges.
    background : (3,) float, default (0.02, 0.02, 0.02)
        Linear radiance of rays that hit nothing.
    name : str, default "color"
    """

    intrinsics: Intrinsics
    T_depth_color: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(4))
    exposure: float = 1.0
    white_balance: tuple[float, float, float] = (1.0, 1.0, 1.0)
    gamma: float = 2.2
    noise_std: float = 0.01
    vignetting: float = 0.0
    supersample: int = 1
    background: tuple[float, float, float] = (0.02, 0.02, 0.02)
    name: str = "color"

    def __post_init__(self) -> None:
        if self.exposure <= 0:
            raise ConfigError(f"ColorCameraConfig.exposure={self.exposure}: must be > 0")
        if self.gamma <= 0:
            raise ConfigError(f"ColorCameraConfig.gamma={self.gamma}: must be > 0 (2.2 sRGB-ish)")
        if self.noise_std < 0:
            raise ConfigError(f"ColorCameraConfig.noise_std={self.noise_std}: must be >= 0")
        if int(self.supersample) != self.supersample or self.supersample < 1:
            raise ConfigError(
                f"ColorCameraConfig.supersample={self.supersample}: must be an integer >= 1"
            )
        self.supersample = int(self.supersample)
        T = np.asarray(self.T_depth_color, dtype=np.float64)
        if T.shape != (4, 4):
            raise ConfigError("ColorCameraConfig.T_depth_color must be a 4x4 rigid transform")
        self.T_depth_color = T
        wb = np.asarray(self.white_balance, dtype=float).ravel()
        if wb.shape != (3,) or np.any(wb < 0):
            raise ConfigError("ColorCameraConfig.white_balance must be three gains >= 0")
        self.white_balance = tuple(float(x) for x in wb)


def d435_rgb(width: int = 640, height: int = 480, **overrides: Any) -> ColorCameraConfig:
    """D435/D435i RGB camera: preset intrinsics, mild Brown-Conrady distortion, mild noise.

    Distortion ``(k1, k2, p1, p2, k3) = (0.045, -0.11, 0.0004, -0.0003, 0.05)``: about 1 px
    at the corners of a 640x480 image, a plausible calibration result. Mounted 15 mm to the
    right (+x) of the depth origin.
    """
    base = realsense_preset("D435i", "color", width, height)
    intr = dataclasses.replace(base, dist=(0.045, -0.11, 0.0004, -0.0003, 0.05))
    kw: dict[str, Any] = dict(
        intrinsics=intr, T_depth_color=make_pose(t=(0.015, 0.0, 0.0)), noise_std=0.008,
        name="d435_rgb",
    )
    kw.update(overrides)
    return ColorCameraConfig(**kw)


def d415_rgb(width: int = 640, height: int = 480, **overrides: Any) -> ColorCameraConfig:
    """D415 RGB camera (the study's error-script intrinsics), mild distortion and noise."""
    base = realsense_preset("D415", "color", width, height)
    intr = dataclasses.replace(base, dist=(0.035, -0.09, 0.0003, 0.0002, 0.03))
    kw: dict[str, Any] = dict(
        intrinsics=intr, T_depth_color=make_pose(t=(0.015, 0.0, 0.0)), noise_std=0.008,
        name="d415_rgb",
    )
    kw.update(overrides)
    return ColorCameraConfig(**kw)


def fpv_poor(width: int = 320, height: int = 240, **overrides: Any) -> ColorCameraConfig:
    """The study's Wolfwhoop WT05-class 600 TVL FPV camera: a poor image on purpose.

    Native 320x240 (analogue video has ~600 TV lines, i.e. well under VGA detail), ~100 deg
    pinhole HFOV with strong barrel distortion ``k1=-0.30, k2=0.08`` (fisheye-like, the
    standard OpenCV model, monotonic over the whole image), overexposure (gain 1.8), a green
    tint (white balance 0.85 / 1.15 / 0.80), heavy noise (std 0.05) and vignetting.
    """
    fx = 0.5 * width / math.tan(math.radians(50.0))
    intr = Intrinsics(
        width, height, fx, fx, (width - 1) / 2 + 3.0, (height - 1) / 2 - 2.0,
        (-0.30, 0.08, 0.001, -0.001, 0.0),
    )
    kw: dict[str, Any] = dict(
        intrinsics=intr, exposure=1.8, white_balance=(0.85, 1.15, 0.80), noise_std=0.05,
        vignetting=0.35, name="fpv_poor",
    )
    kw.update(overrides)
    return ColorCameraConfig(**kw)


# --------------------------------------------------------------------------------------------
# Rays
# --------------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=16)
def _camera_rays_cached(intrinsics: Intrinsics) -> np.ndarray:
    xy = pixel_rays(intrinsics).reshape(-1, 2)
    d = np.empty((xy.shape[0], 3), dtype=np.float32)
    d[:, :2] = xy
    d[:, 2] = 1.0
    d.setflags(write=False)
    return d


def camera_rays(intrinsics: Intrinsics) -> np.ndarray:
    """Camera-frame ray directions ``(x/z, y/z, 1)`` of every pixel, row-major.

    Distortion is removed (each pixel's true ray); cast along these, the ray parameter of a
    hit is its z-depth. Cached per intrinsics.

    Returns
    -------
    (H*W, 3) float32, read-only
    """
    return _camera_rays_cached(intrinsics)


def _smooth_field(rng: np.random.Generator, h: int, w: int, scale_px: float) -> np.ndarray:
    """Zero-mean, unit-std spatially smooth Gaussian field (H, W) float32."""
    import cv2

    gh = max(2, int(math.ceil(h / scale_px)) + 1)
    gw = max(2, int(math.ceil(w / scale_px)) + 1)
    coarse = rng.standard_normal((gh, gw)).astype(np.float32)
    f = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)
    f -= f.mean()
    s = f.std()
    return f / s if s > 0 else f


# --------------------------------------------------------------------------------------------
# Rendering
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass
class RenderResult:
    """One simulated RGB-D frame with its ground truth.

    Attributes
    ----------
    rgb : (H, W, 3) uint8 or None
        Aligned colour (depth pixel grid) when ``aligned``; otherwise the colour camera's own
        distorted image ``(Hc, Wc, 3)``; None when colour was not requested.
    depth : (H, W) float32, metres, 0 = invalid
        Sensor output: noise, holes, quantisation.
    gt_depth : (H, W) float32, metres, 0 = no surface
        Exact z-depth of the first surface along each pixel's ray.
    normals : (H, W, 3) float32
        Unit face normals at the hit, world frame, facing the camera (0 where no hit).
    object_id, material_id : (H, W) int32, -1 where nothing is hit
    invalid : (H, W) uint8
        Cause of each invalid pixel (:data:`INVALID_CODES`), 0 where ``depth`` is valid.
    intrinsics : Intrinsics
        Of the depth grid (and of ``rgb`` when aligned).
    T_world_cam : (4, 4) float64
        True pose of the depth origin.
    color_intrinsics : Intrinsics or None
        Of ``rgb`` when not aligned.
    """

    rgb: np.ndarray | None
    depth: np.ndarray
    gt_depth: np.ndarray
    normals: np.ndarray
    object_id: np.ndarray
    material_id: np.ndarray
    invalid: np.ndarray
    intrinsics: Intrinsics
    T_world_cam: np.ndarray
    color_intrinsics: Intrinsics | None = None

    def invalid_mask(self, cause: str) -> np.ndarray:
        """(H, W) bool mask of pixels invalid for ``cause`` (a key of INVALID_CODES)."""
        if cause not in INVALID_CODES:
            raise ConfigError(f"cause={cause!r}; choose one of {list(INVALID_CODES)}")
        return self.invalid == INVALID_CODES[cause]

    def to_frame(self, timestamp: float = 0.0, meta: dict[str, Any] | None = None,
                 T_world_cam: np.ndarray | None = None) -> Frame:
        """A :class:`labkit.camera.Frame` (aligned colour only; otherwise rgb=None).

        ``T_world_cam`` overrides the stored true pose (e.g. with what the rig believes).
        """
        rgb = self.rgb
        if rgb is not None and rgb.shape[:2] != self.depth.shape:
            rgb = None
        return Frame(
            rgb=rgb, depth=self.depth, intrinsics=self.intrinsics,
            T_world_cam=self.T_world_cam if T_world_cam is None else T_world_cam,
            timestamp=timestamp, meta=dict(meta or {}),
        )


def to_frame(result: RenderResult, **kwargs: Any) -> Frame:
    """Same as :meth:`RenderResult.to_frame`."""
    return result.to_frame(**kwargs)


def _world_rays(intrinsics: Intrinsics, T_world_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    T = np.asarray(T_world_cam, dtype=np.float64)
    if T.shape != (4, 4):
        raise ConfigError(f"T_world_cam has shape {T.shape}: expected (4, 4)")
    R64 = T[:3, :3]
    if not np.allclose(R64 @ R64.T, np.eye(3), atol=1e-5) or np.linalg.det(R64) < 0:
        raise ConfigError(
            "T_world_cam: the rotation block is not a proper rotation; build poses with "
            "labkit.poses.make_pose or labkit.sim.look_at"
        )
    d_cam = camera_rays(intrinsics)
    R = T[:3, :3].astype(np.float32)
    out = np.empty_like(d_cam)
    for k in range(3):  # column arithmetic: faster than a BLAS call with a 3-wide inner size
        out[:, k] = d_cam[:, 0] * R[k, 0] + d_cam[:, 1] * R[k, 1] + d_cam[:, 2] * R[k, 2]
    return T[:3, 3].astype(np.float32), out


def _invalid_codes(scene: Scene, hits, dirs, gt, T, cfg: DepthSensorConfig, rng) -> np.ndarray:
    """Per pixel, why the D4xx returns no depth (:data:`INVALID_CODES`; 0: valid): beyond
    range or under the minimum distance, outside the second imager's view, stereo occlusion,
    grazing incidence, dark and shiny dropouts (random draws in this order)."""
    intr = cfg.intrinsics
    h, w = intr.height, intr.width
    code = np.zeros(h * w, dtype=np.uint8)

    def mark(mask: np.ndarray, name: str) -> None:
        code[mask & (code == 0)] = INVALID_CODES[name]

    mark(~hits.hit | (gt > cfg.max_range_m), "range")
    mark(gt < cfg.min_z, "min_z")

    # left band: outside the second imager's view (rectified pair: u2 = u - side * f B / Z)
    uu = np.tile(np.arange(w, dtype=np.float32), h)
    if cfg.left_band_px is None:
        with np.errstate(divide="ignore"):
            u2 = uu - cfg.second_imager_side * intr.fx * cfg.baseline_m / np.maximum(gt, 1e-6)
        mark(hits.hit & ((u2 < -0.5) | (u2 > w - 0.5)), "left_band")
    else:
        mark(uu < cfg.left_band_px, "left_band")

    # stereo occlusion: the segment from the second imager to the point is blocked
    c2 = (T[:3, 3] + cfg.second_imager_side * cfg.baseline_m * T[:3, 0]).astype(np.float32)
    cand = np.nonzero(code == 0)[0]
    if cand.size:
        blocked = scene.occluded(c2, hits.points[cand], margin_m=cfg.occlusion_margin_m)
        code[cand[blocked]] = INVALID_CODES["stereo_occlusion"]

    # grazing incidence: probabilistic ramp
    dn = np.sqrt(_dot(dirs, dirs))
    cos_inc = np.abs(_dot(hits.normals, dirs)) / dn
    inc_deg = np.degrees(np.arccos(np.clip(cos_inc, 0.0, 1.0)))
    if cfg.grazing_ramp_deg > 0:
        p_graze = np.clip((inc_deg - cfg.grazing_angle_deg) / cfg.grazing_ramp_deg + 0.5, 0, 1)
    else:
        p_graze = (inc_deg >= cfg.grazing_angle_deg).astype(np.float32)
    u_graze = rng.uniform(size=h * w).astype(np.float32)
    mark(hits.hit & (u_graze < p_graze), "grazing")

    # dark / shiny dropouts, spatially clumped with the configured marginal probability
    n_mat = max(scene.materials, default=0) + 2
    surf = np.zeros(n_mat, dtype=np.int8)
    for m_id, mat in scene.materials.items():
        surf[m_id] = SURFACE_CLASSES.index(mat.surface)
    s_px = surf[np.where(hits.hit, hits.material_id, n_mat - 1)]
    for name, prob in (("dark", cfg.dark_invalid_prob), ("shiny", cfg.shiny_invalid_prob)):
        if cfg.dropout_blob_px > 0:
            from scipy.special import ndtr

            u = ndtr(_smooth_field(rng, h, w, cfg.dropout_blob_px)).ravel()
        else:
            u = rng.uniform(size=h * w)
        mark(hits.hit & (s_px == SURFACE_CLASSES.index(name)) & (u < prob), name)

    return code


def _measured_depth(gt, code, cfg: DepthSensorConfig, rng) -> np.ndarray:
    """The depth the sensor reports where ``code`` is 0: the true depth with white and
    smooth noise, flying pixels at depth edges, quantised to the depth unit; 0 elsewhere."""
    intr = cfg.intrinsics
    h, w = intr.height, intr.width
    # noise: white + smooth, total RMS = Z^2 subpixel / (f B)
    sigma = (gt * gt) * np.float32(cfg.subpixel / (intr.fx * cfg.baseline_m))
    f = cfg.correlated_noise_fraction
    white = rng.standard_normal(h * w, dtype=np.float32)
    noise = np.float32(math.sqrt(1.0 - f * f)) * white
    if f > 0:
        noise += np.float32(f) * _smooth_field(rng, h, w, cfg.correlated_noise_scale_px).ravel()
    z = gt + sigma * noise

    if cfg.flying_pixels:
        import cv2

        g2 = gt.reshape(h, w)
        far = np.where(g2 > 0, g2, 0).astype(np.float32)
        near = np.where(g2 > 0, g2, np.float32(1e9)).astype(np.float32)
        k = np.ones((3, 3), np.uint8)
        zmax = cv2.dilate(far, k).ravel()
        zmin = cv2.erode(near, k).ravel()
        edge = (zmax - zmin > cfg.flying_edge_m) & (zmin < 1e8)
        u_fly = rng.uniform(size=h * w).astype(np.float32)
        a = rng.uniform(size=h * w).astype(np.float32)
        fly = edge & (u_fly < cfg.flying_pixel_prob) & (code == 0)
        z = np.where(fly, zmin + a * (zmax - zmin), z)

    if cfg.depth_units_m > 0:
        z = np.rint(z / np.float32(cfg.depth_units_m)) * np.float32(cfg.depth_units_m)
    depth = np.where((code == 0) & (z > 0), z, 0.0).astype(np.float32)
    return depth


def render_frame(
    scene: Scene,
    T_world_cam: np.ndarray,
    rng: np.random.Generator | int,
    depth_config: DepthSensorConfig | None = None,
    color_config: ColorCameraConfig | None = None,
    aligned: bool = True,
    with_color: bool = True,
) -> RenderResult:
    """Render one D4xx RGB-D frame (all rays of a frame cast in one batch).

    Parameters
    ----------
    scene : Scene
    T_world_cam : (4, 4) float, camera-to-world pose of the depth origin (left imager)
    rng : numpy Generator or int seed
        All noise and dropouts; the same seed gives bit-identical frames.
    depth_config : DepthSensorConfig, default ``DepthSensorConfig()`` (D435i 640x480)
    color_config : ColorCameraConfig, default :func:`d435_rgb`
        Photometry (and, when not aligned, geometry) of the colour image.
    aligned : bool, default True
        True: colour on the depth pixel grid from the depth origin, undistorted (what
        ``rs.align`` gives); False: the colour camera's own image (its intrinsics, distortion
        and mounting ``T_depth_color``), as :func:`render_color`.
    with_color : bool, default True
        False skips the colour image (``rgb=None``).

    Returns
    -------
    RenderResult
    """
    rng = make_rng(rng, name="rng")  # None refused
    cfg = depth_config or DepthSensorConfig()
    intr = cfg.intrinsics
    h, w = intr.height, intr.width
    origin, dirs = _world_rays(intr, T_world_cam)
    hits = scene.cast(origin, dirs)
    gt = np.where(hits.hit, hits.t, 0.0).astype(np.float32)
    T = np.asarray(T_world_cam, dtype=np.float64)
    code = _invalid_codes(scene, hits, dirs, gt, T, cfg, rng)
    depth = _measured_depth(gt, code, cfg, rng)

    rgb = None
    color_intr = None
    if with_color:
        ccfg = color_config or d435_rgb()
        if aligned:
            rad = shade(scene, hits, origin)
            rgb = _expose(rad, h, w, ccfg, rng, hits.hit)
        else:
            T_world_color = T @ ccfg.T_depth_color
            rgb = render_color(scene, T_world_color, rng, ccfg)
            color_intr = ccfg.intrinsics

    return RenderResult(
        rgb=rgb,
        depth=depth.reshape(h, w),
        gt_depth=gt.reshape(h, w),
        normals=hits.normals.reshape(h, w, 3),
        object_id=hits.object_id.reshape(h, w),
        material_id=hits.material_id.reshape(h, w),
        invalid=code.reshape(h, w),
        intrinsics=intr,
        T_world_cam=T.copy(),
        color_intrinsics=color_intr,
    )


def render_color(
    scene: Scene,
    T_world_cam: np.ndarray,
    rng: np.random.Generator | int,
    color_config: ColorCameraConfig | None = None,
) -> np.ndarray:
    """Render the colour camera's own image, lens distortion included (exact per pixel).

    Parameters
    ----------
    scene : Scene
    T_world_cam : (4, 4) float
        Camera-to-world pose **of the colour camera** (for a RealSense mounted at a depth pose
        ``T``, pass ``T @ color_config.T_depth_color``).
    rng : numpy Generator or int seed
    color_config : ColorCameraConfig, default :func:`d435_rgb`

    Returns
    -------
    (H, W, 3) uint8, the distorted image a camera with ``color_config.intrinsics`` records
    (so ``cv2.projectPoints`` with those intrinsics lands on the right pixel).
    """
    rng = make_rng(rng, name="rng")  # None refused
    cfg = color_config or d435_rgb()
    intr = cfg.intrinsics
    s = cfg.supersample
    hi = intr.scaled(intr.width * s, intr.height * s) if s > 1 else intr
    origin, dirs = _world_rays(hi, T_world_cam)
    hits = scene.cast(origin, dirs)
    rad = shade(scene, hits, origin)
    return _expose(rad, intr.height, intr.width, cfg, rng, hits.hit, supersample=s)
