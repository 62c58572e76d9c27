"""Training data for the depth members: poses, rendered twin scenes, real-camera degradations."""

from __future__ import annotations

import hashlib
import math
from pathlib import Path
from typing import Any

import numpy as np

from labkit.atomic import atomic_path
from labkit.camera import realsense_preset
from labkit.config import load_config
from labkit.errors import ConfigError
from labkit.progress import progress
from labkit.sim import (
    REGIONS,
    DepthSensorConfig,
    d435_rgb,
    look_at,
    random_room,
    random_vignette,
    render_frame,
)

# --------------------------------------------------------------------------------------------
# Data
# --------------------------------------------------------------------------------------------


CACHE_DIR = Path(__file__).resolve().parents[2] / "reports" / "cache" / "depth_train"
#: the command's name, and the stem of its TOML (``experiments/train_depth.toml``)
COMMAND = "train-depth"


def default_config() -> dict[str, Any]:
    """The values of ``experiments/train_depth.toml`` (without ``[quick]``): the one source
    of train-depth defaults. :func:`train_member` and :func:`training_frames` take the keys
    a config lacks from here; this module has no defaults of its own."""
    return load_config(COMMAND)


def with_defaults(config: dict[str, Any]) -> dict[str, Any]:
    """``config`` with the keys it lacks taken from :func:`default_config` (a nested table
    such as ``member_steps`` given in ``config`` replaces the TOML's whole)."""
    return {**default_config(), **config}



def sample_pose(scene, rng: np.random.Generator) -> np.ndarray:
    """A random ``T_world_cam`` inside a random room: half facing the far wall like the study
    (level, from 1-4.5 m), half anywhere with random yaw and a small pitch."""
    sx, sy, H = scene.meta["size_m"]
    X, Y = sx / 2, sy / 2
    h = rng.uniform(0.3, min(1.6, H - 0.3))
    if rng.uniform() < 0.5:
        y = rng.uniform(-Y + 0.3, max(-Y + 0.35, Y - 1.0))
        x = rng.uniform(-X * 0.5, X * 0.5)
        target = (x + rng.uniform(-0.3, 0.3), Y, h + rng.uniform(-0.3, 0.1))
        return look_at((x, y, h), target)
    x, y = rng.uniform(-X + 0.3, X - 0.3), rng.uniform(-Y + 0.3, Y - 0.3)
    yaw = rng.uniform(-math.pi, math.pi)
    pitch = rng.uniform(-0.45, 0.15)
    d = np.array(
        [math.cos(yaw) * math.cos(pitch), math.sin(yaw) * math.cos(pitch), math.sin(pitch)]
    )
    return look_at((x, y, h), np.array([x, y, h]) + d)


def _probe_rays(T: np.ndarray, n: int = 9, half_fov: float = 0.6):
    """A coarse ``n x n`` fan of z-normalised rays of pose ``T`` (for pose rejection)."""
    u = np.linspace(-half_fov, half_fov, n)
    uu, vv = np.meshgrid(u, u * 0.75)
    d = np.stack([uu.ravel(), vv.ravel(), np.ones(n * n)], 1) @ T[:3, :3].T
    return T[:3, 3].astype(np.float32), d.astype(np.float32)


def vignette_pose(scene, rng: np.random.Generator) -> np.ndarray:
    """The start camera of a :func:`labkit.sim.random_vignette`, moved forward by up to
    ``far_wall_distance_m - 0.6`` m (as a drone approaching the wall, until the wall fills
    the view) and yawed by up to +-0.15 rad."""
    T = np.array(scene.meta["T_world_cam_start"], dtype=np.float64)
    fwd = T[:3, 2] * np.array([1.0, 1.0, 0.0])
    fwd /= max(np.linalg.norm(fwd), 1e-9)
    T[:3, 3] += fwd * rng.uniform(0.0, max(0.0, float(scene.meta["far_wall_distance_m"]) - 0.6))
    a = float(rng.uniform(-0.15, 0.15))
    Rz = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    T[:3, :3] = Rz @ T[:3, :3]
    return T


def level_vignette_pose(scene, rng: np.random.Generator) -> np.ndarray:
    """A study-like view of a :func:`labkit.sim.random_vignette`: from the start camera's
    position, nearly level (pitch -0.06..+0.03 rad) and nearly square to the far wall (yaw
    +-0.1 rad), moved forward by up to ``far_wall_distance_m - 0.6`` m, as the study's camera
    approaches its wall."""
    T = np.array(scene.meta["T_world_cam_start"], dtype=np.float64)
    c = T[:3, 3] + np.array([0.0, 1.0, 0.0]) * rng.uniform(
        0.0, max(0.0, float(scene.meta["far_wall_distance_m"]) - 0.6)
    )
    yaw, pitch = float(rng.uniform(-0.1, 0.1)), float(rng.uniform(-0.06, 0.03))
    d = np.array([math.sin(yaw) * math.cos(pitch), math.cos(yaw) * math.cos(pitch),
                  math.sin(pitch)])
    return look_at(c, c + d)


VIGNETTE_POSES = {"approach": vignette_pose, "level": level_vignette_pose}
#: RealSense presets whose depth intrinsics training frames can be rendered with
TRAINING_CAMERAS = ("D435i", "D415")


def _clear_pose(scene, rng: np.random.Generator, sample, min_median_m: float | None):
    """A pose from ``sample(scene, rng)`` that is not inside or against an object: under 5 %
    of a coarse ray fan closer than 0.3 m (and, given ``min_median_m``, a median range above
    it); the 20th try is taken as it is."""
    for _attempt in range(20):
        T = sample(scene, rng)
        probe = scene.cast(*_probe_rays(T))
        z = np.where(probe.hit, probe.t, 0.0)
        if np.mean(z < 0.3) < 0.05 and (min_median_m is None or np.median(z) > min_median_m):
            break
    return T


def _cache_path(cache_dir: Path | None, key: str) -> Path | None:
    """Where frames of cache ``key`` are kept (None: no cache)."""
    if cache_dir is None:
        return None
    return Path(cache_dir) / f"{hashlib.sha1(key.encode()).hexdigest()[:12]}_{key}.npz"


def _cached(path: Path | None) -> dict[str, np.ndarray] | None:
    """The frame set kept at ``path``, or None (no cache, or not rendered yet)."""
    if path is None or not path.is_file():
        return None
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


class _Shots:
    """Frames rendered one at a time with a camera preset's depth intrinsics (scaled to
    ``size``) into the arrays of a frame set (:func:`render_dataset`'s ``Returns``)."""

    def __init__(self, camera: str, size: tuple[int, int]):
        if camera not in TRAINING_CAMERAS:
            raise ConfigError(f"camera={camera!r}; choose one of {list(TRAINING_CAMERAS)}")
        intr = realsense_preset(camera, "depth", 640, 480).scaled(*size)
        self.depth_config = DepthSensorConfig(intrinsics=intr)
        self.arrays: dict[str, list] = {"rgb": [], "depth": [], "region": [], "room": []}

    def shoot(self, scene, T, rng, room_id: int, exposure=(0.7, 1.4), white_balance=(0.9, 1.1)):
        """Render ``scene`` from ``T``: the colour camera's exposure and white balance drawn
        from ``rng`` in these ranges first, then the frame with the same ``rng``."""
        ccfg = d435_rgb(
            exposure=float(rng.uniform(*exposure)),
            white_balance=tuple(rng.uniform(*white_balance, 3)),
        )
        r = render_frame(scene, T, rng, depth_config=self.depth_config, color_config=ccfg)
        self.arrays["rgb"].append(r.rgb)
        self.arrays["depth"].append(r.gt_depth)
        self.arrays["region"].append(scene.region_map(r.object_id).astype(np.int8))
        self.arrays["room"].append(room_id)

    def data(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) if k == "room" else np.stack(v) for k, v in self.arrays.items()}


def _store(path: Path | None, data: dict[str, np.ndarray]) -> None:
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp:
            np.savez(tmp, **data)


def render_dataset(
    n_rooms: int,
    views_per_room: int,
    seed: int,
    split: str = "train",
    size: tuple[int, int] = (256, 192),
    cache_dir: Path | None = CACHE_DIR,
    n_vignettes: int = 0,
    vignette_views: int = 2,
    vignette_pose_kind: str = "approach",
    camera: str = "D435i",
) -> dict[str, np.ndarray]:
    """Render (or load from the cache) frames of random rooms and wall-facing vignettes.

    ``n_rooms`` :func:`labkit.sim.random_room` scenes (seeds ``seed + i``) seen from
    ``views_per_room`` random poses each (:func:`sample_pose`), then ``n_vignettes``
    :func:`labkit.sim.random_vignette` scenes (seeds ``seed + i``) from ``vignette_views``
    poses each (``vignette_pose_kind``: ``"approach"`` = :func:`vignette_pose`, ``"level"``
    = :func:`level_vignette_pose`). ``camera`` names the RealSense preset whose depth
    intrinsics (scaled to ``size``) the frames are rendered with, colour aligned to depth as
    the study's frames are: "D435i" (horizontal field of view 79 deg) or "D415" (58 deg, the
    study's camera).

    Returns
    -------
    dict: ``rgb`` (N, H, W, 3) uint8, ``depth`` (N, H, W) float32 metres (exact ground
    truth, 0 = no surface), ``region`` (N, H, W) int8 (index into :data:`labkit.sim.REGIONS`,
    -1 = no surface), ``room`` (N,) int seeds (vignettes: ``-1 - seed``)
    """
    if vignette_pose_kind not in VIGNETTE_POSES:
        raise ConfigError(
            f"vignette_pose_kind={vignette_pose_kind!r}; choose one of {sorted(VIGNETTE_POSES)}"
        )
    shots = _Shots(camera, size)  # the camera checked before the cache is looked at
    key = f"{split}-{seed}-{n_rooms}-{views_per_room}-{size[0]}x{size[1]}-v3"
    if camera != "D435i":  # the frames cached before the option keep their names
        key += f"-{camera}"
    if n_vignettes:
        key += f"-vig{n_vignettes}x{vignette_views}p2"
        if vignette_pose_kind != "approach":
            key += f"-{vignette_pose_kind}"
    path = _cache_path(cache_dir, key)
    if (data := _cached(path)) is not None:
        return data
    for i in progress(range(n_rooms), desc="rooms", unit="room"):
        scene = random_room(seed + i, split=split)
        rng = np.random.default_rng([seed + i, 77])
        for _ in range(views_per_room):
            shots.shoot(scene, _clear_pose(scene, rng, sample_pose, 0.6), rng, seed + i)
    for i in progress(range(n_vignettes), desc="vignettes", unit="scene"):
        scene = random_vignette(seed + i, split=split)
        rng = np.random.default_rng([seed + i, 78])
        for _ in range(vignette_views):
            T = _clear_pose(scene, rng, VIGNETTE_POSES[vignette_pose_kind], None)
            shots.shoot(scene, T, rng, -1 - (seed + i))
    data = shots.data()
    _store(path, data)
    return data


#: the ``room`` code of a family scene's frames: ``-offset - seed`` (negative like vignettes')
FAMILY_ROOM_CODES = {"clutter": 10_000_000, "corridor": 20_000_000}


def render_family(
    family: str,
    n: int,
    views: int,
    seed: int,
    split: str = "train",
    size: tuple[int, int] = (256, 192),
    cache_dir: Path | None = CACHE_DIR,
    camera: str = "D435i",
) -> dict[str, np.ndarray]:
    """Frames of ``n`` scenes of a :data:`labkit.sim.scenes.families.FAMILIES` family (seeds
    ``seed + i``), ``views`` poses each (:func:`~labkit.sim.scenes.families.family_pose`), as
    :func:`render_dataset` returns them (cached the same way)."""
    from labkit.sim.scenes.families import FAMILIES, family_pose

    if family not in FAMILIES:
        raise ConfigError(f"family={family!r}; choose one of {sorted(FAMILIES)}")
    shots = _Shots(camera, size)
    key = f"{family}-{split}-{seed}-{n}x{views}-{size[0]}x{size[1]}-{camera}-v1"
    path = _cache_path(cache_dir, key)
    if (data := _cached(path)) is not None:
        return data
    for i in progress(range(n), desc=family, unit="scene"):
        scene = FAMILIES[family](seed + i, split=split)
        rng = np.random.default_rng([seed + i, 79, FAMILY_ROOM_CODES[family]])
        for v in range(views):
            T = scene.meta["T_world_cam_start"] if v == 0 else family_pose(scene, rng)
            shots.shoot(scene, T, rng, -FAMILY_ROOM_CODES[family] - (seed + i),
                        exposure=(0.6, 1.5), white_balance=(0.85, 1.15))
    data = shots.data()
    _store(path, data)
    return data


def scene_thumbnails(config: dict[str, Any], path: Path | str, per_family: int = 4) -> Path:
    """A grid of the training scenes a config draws from: ``per_family`` colour frames of each
    family it uses (random rooms, vignettes, clutter, corridors; the first scenes of each,
    from their first training pose), degraded as training sees them; written to ``path``."""
    import matplotlib.pyplot as plt

    from labkit import plots

    config = with_defaults(config)
    size = (128, 96)
    seed = int(config["data_seed"])
    rows: dict[str, np.ndarray] = {}
    if int(config["n_rooms"]):
        rows["random rooms"] = render_dataset(per_family, 1, seed, size=size, cache_dir=None,
                                              camera=str(config["camera"]))["rgb"]
    if int(config["n_vignettes"]) or int(config["n_level_vignettes"]):
        rows["vignettes"] = render_dataset(0, 0, seed, size=size, cache_dir=None,
                                           n_vignettes=per_family, vignette_views=1,
                                           camera=str(config["camera"]))["rgb"]
    for family in ("clutter", "corridor"):
        if int(config[f"n_{family}"]):
            rows[family] = render_family(family, per_family, 1, seed, size=size, cache_dir=None,
                                         camera=str(config["camera"]))["rgb"]
    fig, axes = plt.subplots(len(rows), per_family, figsize=(2.2 * per_family, 1.8 * len(rows)),
                             squeeze=False)
    for r, (label, imgs) in enumerate(rows.items()):
        imgs = degrade(imgs, config, seed + r)
        for c in range(per_family):
            axes[r, c].imshow(imgs[c])
            axes[r, c].set_xticks([])
            axes[r, c].set_yticks([])
        axes[r, 0].set_ylabel(label)
    fig.suptitle("training scenes (first scenes of each family, as training sees them)")
    fig.tight_layout()
    return plots.finish(fig, path)


def degrade(rgb: np.ndarray, config: dict[str, Any], seed: int) -> np.ndarray:
    """Real-camera degradations of training images ``(N, H, W, 3) uint8``, each image with
    probability ``degrade_p``: Gaussian blur (sigma up to ``degrade_blur_sigma_px``), a gamma
    drawn from ``degrade_gamma``, white-balance gains within ``1 +- degrade_white_balance``,
    Gaussian noise (std up to ``degrade_noise_std`` grey levels) and JPEG compression (quality
    drawn from ``degrade_jpeg_quality``), in that order. Seeded; the depth stays as it is."""
    import cv2

    p = float(config["degrade_p"])
    if p <= 0:
        return rgb
    rng = np.random.default_rng([int(seed), 0xDE6])
    g_lo, g_hi = (float(x) for x in config["degrade_gamma"])
    q_lo, q_hi = (int(x) for x in config["degrade_jpeg_quality"])
    out = rgb.copy()
    for i in range(len(out)):
        if rng.uniform() >= p:
            continue
        x = out[i].astype(np.float32) / 255.0
        sigma = float(rng.uniform(0.0, float(config["degrade_blur_sigma_px"])))
        if sigma > 0.3:
            x = cv2.GaussianBlur(x, (0, 0), sigma)
        x = np.clip(x, 0.0, 1.0) ** float(rng.uniform(g_lo, g_hi))
        wb = float(config["degrade_white_balance"])
        x = x * rng.uniform(1.0 - wb, 1.0 + wb, 3).astype(np.float32)
        x = x + rng.normal(0.0, rng.uniform(0.0, float(config["degrade_noise_std"])) / 255.0,
                           x.shape).astype(np.float32)
        img = np.clip(x * 255.0 + 0.5, 0, 255).astype(np.uint8)
        ok, buf = cv2.imencode(".jpg", img[..., ::-1],
                               [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(q_lo, q_hi + 1))])
        out[i] = cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1] if ok else img
    return out


def training_frames(config: dict[str, Any], split: str = "train") -> dict[str, np.ndarray]:
    """The training (``split="train"``) or held-out (``"test"``) frames of a train-depth
    config: its random rooms, then its vignettes, each set cached on its own. Keys the
    config lacks take the TOML's values (:func:`with_defaults`)."""
    config = with_defaults(config)
    size = (int(config["render_width"]), int(config["render_height"]))
    if split == "train":
        rooms, views = int(config["n_rooms"]), int(config["views_per_room"])
        vig, vviews = int(config["n_vignettes"]), int(config["vignette_views"])
        seed = int(config["data_seed"])
    elif split == "test":
        rooms, views = int(config["heldout_rooms"]), int(config["heldout_views"])
        vig, vviews = int(config["heldout_vignettes"]), int(config["heldout_vignette_views"])
        seed = int(config["heldout_seed"])
    else:
        raise ConfigError(f"training_frames: split={split!r}; choose 'train' or 'test'")
    camera = str(config["camera"])
    parts = []
    if rooms and views:
        parts.append(render_dataset(rooms, views, seed, split, size, camera=camera))
    if vig and vviews:
        parts.append(render_dataset(0, 0, seed, split, size, n_vignettes=vig,
                                    vignette_views=vviews, camera=camera))
    level = int(config["n_level_vignettes"]) if split == "train" else 0
    # study-like level views of further vignettes (seeds after the approach ones), rendered
    # in chunks so that two processes can fill the cache side by side
    chunk = int(config["level_chunk"])
    for start in range(0, level, chunk):
        parts.append(render_dataset(0, 0, seed + vig + start, split, size,
                                    n_vignettes=min(chunk, level - start),
                                    vignette_views=vviews, vignette_pose_kind="level",
                                    camera=camera))
    for family in ("clutter", "corridor"):  # the scene families (labkit.sim.scenes.families)
        n = int(config[f"n_{family}"] if split == "train" else config[f"heldout_{family}"])
        if n:
            parts.append(render_family(family, n, int(config[f"{family}_views"]),
                                       seed, split, size, camera=camera))
    if not parts:
        raise ConfigError(f"train-depth: no {split} frames; set n_rooms or n_vignettes above 0")
    data = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    if split == "train":
        data["rgb"] = degrade(data["rgb"], config, seed)
    return data


def _object_mask(region: np.ndarray) -> np.ndarray:
    """Pixels on objects: any region other than wall, floor, ceiling (and no surface)."""
    room = [REGIONS.index(r) for r in ("wall", "floor", "ceiling")]
    return (region >= 0) & ~np.isin(region, room)


def _prepare(
    data: dict[str, np.ndarray], preprocess, output_kind: str, dtype=np.float32,
    objects: bool = False,
):
    """Network inputs (N, 3, h, w) ``dtype``, targets (N, h, w) float32 (0 = invalid) and
    object masks (N, h, w) bool: None unless ``objects``, all False where ``data`` has no
    ``region``."""
    import cv2

    X = T = O = None
    regions = data.get("region")
    for i, (rgb, depth) in enumerate(zip(data["rgb"], data["depth"], strict=True)):
        x = preprocess(rgb)[0]
        h, w = x.shape[1:]
        if X is None:  # filled in place: no float32 copy of the whole set next to it
            X = np.empty((len(data["rgb"]), 3, h, w), dtype)
            T = np.empty((len(data["rgb"]), h, w), np.float32)
            O = np.zeros((len(data["rgb"]), h, w), bool) if objects else None
        d = cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST)
        if output_kind == "relative_disparity":
            t = np.where(d > 0, 1.0 / np.maximum(d, 1e-3), 0.0)
        else:
            t = d
        X[i] = x
        T[i] = t
        if O is not None and regions is not None:
            r = cv2.resize(regions[i].astype(np.int16), (w, h), interpolation=cv2.INTER_NEAREST)
            O[i] = _object_mask(r)
    return X, T, O


def _illumination_field(x, rng: np.random.Generator, amplitude: float, offset):
    """Multiply each image of the normalised batch ``x`` (B, 3, h, w) by a smooth random
    brightness field: a 3 x 4 grid of factors ``1 + u``, ``u`` uniform in ``+-a`` with ``a``
    uniform in ``[0, amplitude]`` per image, bilinearly interpolated over the image (uneven
    lighting and vignetting, which the depth target does not follow)."""
    import torch
    import torch.nn.functional as F

    b = x.shape[0]
    a = rng.uniform(0.0, amplitude, (b, 1, 1, 1))
    grid = 1.0 + a * rng.uniform(-1.0, 1.0, (b, 1, 3, 4))
    f = F.interpolate(torch.from_numpy(grid.astype(np.float32)), size=x.shape[2:],
                      mode="bilinear", align_corners=True)
    return x * f + offset * (f - 1.0)
