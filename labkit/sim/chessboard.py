"""The 9x6 chessboard calibration target of the digital twin.

The board frame has inner corner ``(i, j)`` at ``(i * s, j * s, 0)`` (``i = 0..8`` along x,
``j = 0..5`` along y, ``s`` the square size), exactly the object points OpenCV's
``calibrateCamera`` expects; the printed side faces ``-z``. 10 x 7 squares surround the inner
corners, with a white border (one square wide by default) around them.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from labkit.camera import Intrinsics, project
from labkit.errors import ConfigError
from labkit.poses import invert, make_pose, rotation
from labkit.progress import progress
from labkit.sim.actuators import make_rng
from labkit.sim.scene import Light, Material, Scene, plane_quad
from labkit.sim.sensor import ColorCameraConfig, d435_rgb, render_color

__all__ = [
    "PATTERN_SIZE",
    "chessboard_object_points",
    "chessboard_material",
    "add_chessboard",
    "ChessboardViews",
    "render_chessboard_views",
]

PATTERN_SIZE = (9, 6)
"""Inner corners (columns, rows), as passed to ``cv2.findChessboardCorners``."""


def chessboard_object_points(
    square_size_m: float = 0.025, pattern_size: tuple[int, int] = PATTERN_SIZE
) -> np.ndarray:
    """Inner-corner positions in the board frame.

    Returns
    -------
    (cols * rows, 3) float32, metres, row-major (x fastest), z = 0
    """
    cols, rows = pattern_size
    jj, ii = np.mgrid[0:rows, 0:cols]
    pts = np.zeros((rows * cols, 3), np.float32)
    pts[:, 0] = ii.ravel() * square_size_m
    pts[:, 1] = jj.ravel() * square_size_m
    return pts


def _board_extent(square_size_m: float, border_m: float, pattern_size: tuple[int, int]):
    cols, rows = pattern_size
    s = square_size_m
    lo = np.array([-s - border_m, -s - border_m])
    hi = np.array([cols * s + border_m, rows * s + border_m])
    return lo, hi


def chessboard_material(
    T_world_board: np.ndarray,
    square_size_m: float = 0.025,
    pattern_size: tuple[int, int] = PATTERN_SIZE,
    black: float = 0.04,
    white: float = 0.85,
) -> Material:
    """Procedural chessboard texture for a board at ``T_world_board`` (matte print)."""
    T_board_world = invert(T_world_board)
    cols, rows = pattern_size
    s = float(square_size_m)

    def tex(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        p = np.asarray(points, np.float64)
        R, t = T_board_world[:3, :3], T_board_world[:3, 3]
        # board-frame x, y (column arithmetic: no BLAS threads for a 3x3 product)
        bx = p[:, 0] * R[0, 0] + p[:, 1] * R[0, 1] + p[:, 2] * R[0, 2] + t[0]
        by = p[:, 0] * R[1, 0] + p[:, 1] * R[1, 1] + p[:, 2] * R[1, 2] + t[1]
        ix = np.floor(bx / s).astype(np.int64) + 1  # 0 .. cols
        iy = np.floor(by / s).astype(np.int64) + 1  # 0 .. rows
        inside = (ix >= 0) & (ix <= cols) & (iy >= 0) & (iy <= rows)
        dark = inside & ((ix + iy) % 2 == 0)
        v = np.where(dark, black, white).astype(np.float32)
        return np.repeat(v[:, None], 3, axis=1)

    return Material("chessboard_print", (white, white, white), texture=tex)


def add_chessboard(
    scene: Scene,
    T_world_board: np.ndarray,
    square_size_m: float = 0.025,
    border_m: float | None = None,
    pattern_size: tuple[int, int] = PATTERN_SIZE,
    name: str = "chessboard",
) -> int:
    """Add a flat chessboard target to a scene; returns its object id.

    Parameters
    ----------
    scene : Scene
    T_world_board : (4, 4) float
        Board pose (board frame as in the module docstring).
    square_size_m : float, metres, default 0.025
    border_m : float, metres, default one square
        White margin around the outer squares (OpenCV needs it to find the outer corners).
    pattern_size : (int, int), default (9, 6) inner corners
    name : str, default "chessboard"
    """
    if not square_size_m > 0:
        raise ConfigError(f"add_chessboard: square_size_m={square_size_m}; must be > 0 m")
    border = square_size_m if border_m is None else float(border_m)
    if border < 0:
        raise ConfigError(f"add_chessboard: border_m={border_m}; must be >= 0 m")
    lo, hi = _board_extent(square_size_m, border, pattern_size)
    T = np.asarray(T_world_board, np.float64)
    corner = T[:3, :3] @ np.array([lo[0], lo[1], 0.0]) + T[:3, 3]
    eu = T[:3, :3] @ np.array([hi[0] - lo[0], 0.0, 0.0])
    ev = T[:3, :3] @ np.array([0.0, hi[1] - lo[1], 0.0])
    mat = chessboard_material(T, square_size_m, pattern_size)
    return scene.add(plane_quad(corner, eu, ev), name, mat, region="foreground")


@dataclasses.dataclass
class ChessboardViews:
    """Rendered calibration views with their ground truth.

    Attributes
    ----------
    images : list of (H, W, 3) uint8
        Distorted colour images, as the camera records them.
    T_cam_board : (N, 4, 4) float64
        True board poses in the camera frame (OpenCV's rvec/tvec per view).
    intrinsics : Intrinsics
        True intrinsics and distortion of the camera.
    object_points : (54, 3) float32, metres, board frame
    image_points : (N, 54, 2) float64, pixels
        True (distorted) projections of the inner corners.
    pattern_size : (int, int)
    square_size_m : float
    """

    images: list[np.ndarray]
    T_cam_board: np.ndarray
    intrinsics: Intrinsics
    object_points: np.ndarray
    image_points: np.ndarray
    pattern_size: tuple[int, int]
    square_size_m: float


def render_chessboard_views(
    n_views: int = 18,
    rng: np.random.Generator | int = 0,
    color_config: ColorCameraConfig | None = None,
    square_size_m: float = 0.025,
    fill_range: tuple[float, float] = (0.3, 0.6),
    max_tilt_deg: float = 40.0,
    max_roll_deg: float = 20.0,
    margin_px: float = 12.0,
) -> ChessboardViews:
    """Render views of the 9x6 board for OpenCV calibration.

    Each view tilts the board by up to ``max_tilt_deg`` about a random in-plane axis and rolls
    it by up to ``max_roll_deg``, sets the distance so the board (white border included)
    covers a fraction in ``fill_range`` of the image, and shifts it sideways at random while
    keeping it ``margin_px`` inside the image. The board is evenly lit (frontal light plus
    ambient) in front of a grey wall.

    Parameters
    ----------
    n_views : int, default 18
    rng : numpy Generator or int seed, default 0
    color_config : ColorCameraConfig, default ``d435_rgb(supersample=2)``
    square_size_m : float, metres, default 0.025
    fill_range : (float, float), default (0.3, 0.6)
        Fraction of the image area the board covers.
    max_tilt_deg, max_roll_deg : float, degrees, default 40, 20
    margin_px : float, pixels, default 12

    Returns
    -------
    ChessboardViews
    """
    if n_views < 1:
        raise ConfigError(f"render_chessboard_views: n_views={n_views}; must be >= 1")
    lo_f, hi_f = fill_range
    if not 0 < lo_f <= hi_f < 1:
        raise ConfigError(f"render_chessboard_views: fill_range={fill_range}; need 0 < a <= b < 1")
    rng = make_rng(rng, name="rng")
    cfg = color_config or d435_rgb(supersample=2)
    intr = cfg.intrinsics
    s = float(square_size_m)
    border = s
    blo, bhi = _board_extent(s, border, PATTERN_SIZE)
    area = float(np.prod(bhi - blo))
    centre_b = np.array([(blo[0] + bhi[0]) / 2, (blo[1] + bhi[1]) / 2, 0.0])
    outline_b = np.array([[blo[0], blo[1], 0], [bhi[0], blo[1], 0], [bhi[0], bhi[1], 0],
                          [blo[0], bhi[1], 0]], dtype=np.float64)
    obj = chessboard_object_points(s)
    images, poses, img_pts = [], [], []
    for _ in progress(range(int(n_views)), desc="chessboard views", unit="view"):
        for _attempt in range(200):
            phi = rng.uniform(0, 2 * np.pi)
            tilt = math.radians(rng.uniform(0.0, max_tilt_deg))
            roll = math.radians(rng.uniform(-max_roll_deg, max_roll_deg))
            R = rotation((0, 0, 1), roll) @ rotation((math.cos(phi), math.sin(phi), 0), tilt)
            frac = rng.uniform(lo_f, hi_f)
            d = math.sqrt(area * math.cos(tilt) * intr.fx * intr.fy
                          / (frac * intr.width * intr.height))
            ox = rng.uniform(-0.25, 0.25) * d * intr.width / intr.fx
            oy = rng.uniform(-0.25, 0.25) * d * intr.height / intr.fy
            c = np.array([ox, oy, d])
            T = make_pose(R, c - R @ centre_b)
            pts = outline_b @ T[:3, :3].T + T[:3, 3]
            uv, z = project(pts, intr)
            inside = (
                np.all(z > 0) and np.all(np.isfinite(uv))
                and np.all(uv > margin_px)
                and np.all(uv[:, 0] < intr.width - margin_px)
                and np.all(uv[:, 1] < intr.height - margin_px)
            )
            if inside:
                break
        else:  # pragma: no cover - fill_range/margins impossible for the camera
            raise ConfigError(
                "render_chessboard_views: could not place the board inside the image; lower "
                "fill_range or margin_px"
            )
        sc = Scene(name="chessboard_view", ambient=0.45)
        add_chessboard(sc, T, s, border)
        wall_z = d + 0.6
        half = 2.0 * wall_z
        sc.add(plane_quad((-half, -half, wall_z), (2 * half, 0, 0), (0, 2 * half, 0)), "wall",
               Material("wall_grey", (0.33, 0.34, 0.35)), region="wall")
        sc.lights = [Light("directional", direction=(0.15, 0.1, 1.0), intensity=0.55,
                           cast_shadows=False)]
        images.append(render_color(sc, np.eye(4), rng, cfg))
        poses.append(T)
        uv, _ = project(obj.astype(np.float64) @ T[:3, :3].T + T[:3, 3], intr)
        img_pts.append(uv)
    return ChessboardViews(
        images=images,
        T_cam_board=np.stack(poses),
        intrinsics=intr,
        object_points=obj,
        image_points=np.stack(img_pts),
        pattern_size=PATTERN_SIZE,
        square_size_m=s,
    )
