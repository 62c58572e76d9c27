"""Every file format labkit reads or writes, in one place.

- depth images (16-bit PNG/TIFF) with an explicit scale: 1000 units per metre for RealSense
  and Redwood, 5000 for TUM RGB-D and ICL-NUIM. The scale is never guessed;
- colour images (uint8 RGB);
- ``calibration.npz`` with ``mtx`` (3x3) and ``dist`` as the scanning study writes it;
- meshes (PLY, OBJ, STL; STL in millimetres as the study exports) and point clouds;
- trajectories: TUM text (``timestamp tx ty tz qx qy qz qw``) and Redwood ``.log``;
- capture sessions: one file per frame plus a JSON manifest, written frame by frame so that a
  fault during a capture loses no frame already taken.

Geometry code never touches the file system; it goes through these functions.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from labkit.camera import Frame, Intrinsics
from labkit.errors import ConfigError, DataFormatError

__all__ = [
    "DEPTH_SCALES",
    "read_depth",
    "read_depth_png",
    "write_depth_png",
    "read_color",
    "write_color",
    "save_calibration",
    "load_calibration",
    "read_mesh",
    "write_mesh",
    "read_point_cloud",
    "write_point_cloud",
    "read_tum_trajectory",
    "write_tum_trajectory",
    "read_redwood_log",
    "write_redwood_log",
    "read_open3d_intrinsics",
    "write_open3d_intrinsics",
    "read_k_matrix",
    "write_k_matrix",
    "CaptureWriter",
    "read_capture",
]

PathLike = str | os.PathLike

#: Known depth-image conventions, units per metre.
DEPTH_SCALES: dict[str, float] = {
    "realsense": 1000.0,
    "redwood": 1000.0,
    "kinect_mm": 1000.0,
    "tum": 5000.0,
    "icl_nuim": 5000.0,
}

#: Median valid depth (metres) that is plausible for an indoor RGB-D frame.
PLAUSIBLE_MEDIAN_M = (0.15, 8.0)


def _need_file(path: PathLike) -> Path:
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such file")
    return p


# --------------------------------------------------------------------------------------------
# Depth and colour images
# --------------------------------------------------------------------------------------------


def _convention_hint(raw_median: float) -> str:
    hints = []
    for name, scale in (
        ("RealSense/Redwood (1000 per metre)", 1000.0),
        ("TUM/ICL-NUIM (5000 per metre)", 5000.0),
    ):
        m = raw_median / scale
        if PLAUSIBLE_MEDIAN_M[0] <= m <= PLAUSIBLE_MEDIAN_M[1]:
            hints.append(f"{name} gives a median of {m:.2f} m")
    return "; ".join(hints) if hints else "no known convention gives a plausible indoor depth"


def read_depth(
    path: PathLike,
    depth_scale: float | None = None,
    *,
    check_plausible: bool = True,
    plausible_median_m: tuple[float, float] = PLAUSIBLE_MEDIAN_M,
    invalid_values: Sequence[float] = (),
) -> np.ndarray:
    """Read a 16-bit depth image (PNG or TIFF) as metres.

    Parameters
    ----------
    path : path of a single-channel 16-bit image (or a 32-bit integer / float TIFF)
    depth_scale : float, units per metre
        Required: 1000 for RealSense/Redwood/Kinect-mm, 5000 for TUM and ICL-NUIM
        (``labkit.io.DEPTH_SCALES``). There is no default, because guessing silently gives
        a depth five times wrong.
    check_plausible : bool
        Refuse a result whose median valid depth lies outside ``plausible_median_m``
        (indoor scenes), naming the convention the values look like. Pass ``False`` to
        read an unusual scene anyway.
    plausible_median_m : (float, float), metres
    invalid_values : sequence of raw values
        Sentinels that mark "no depth" besides 0, for example ``(65535,)`` in 7-Scenes and
        3DMatch. They become 0 and do not count in the plausibility median.

    Returns
    -------
    depth : (H, W) float32, metres, 0 = invalid
        Never NaN or inf: non-finite and negative raw values (float TIFFs) are invalid (0).
    """
    import cv2

    p = _need_file(path)
    raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise DataFormatError(f"{p}: not an image OpenCV can read")
    if raw.ndim != 2 or raw.dtype not in (np.uint16, np.uint32, np.int32, np.float32, np.float64):
        raise DataFormatError(
            f"{p}: a depth image must be single-channel 16-bit, got {raw.dtype} shape {raw.shape}"
        )
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(raw) & (raw > 0)
    for v in invalid_values:
        valid &= raw != v
    raw_median = float(np.median(raw[valid])) if np.any(valid) else 0.0
    if depth_scale is None:
        raise ConfigError(
            f"{p}: depth_scale is required (units per metre): pass depth_scale=1000 for "
            f"RealSense/Redwood or depth_scale=5000 for TUM/ICL-NUIM. Here: "
            f"{_convention_hint(raw_median)}"
        )
    if not (depth_scale > 0 and np.isfinite(depth_scale)):
        raise ConfigError(
            f"depth_scale={depth_scale!r}: must be a positive number (units per metre)"
        )
    with np.errstate(invalid="ignore", over="ignore"):
        depth = raw.astype(np.float32) / np.float32(depth_scale)
    depth[~(valid & np.isfinite(depth))] = 0.0  # float TIFFs: no inf/NaN/negative leaves here
    if check_plausible and np.any(valid):
        median = raw_median / depth_scale
        lo, hi = plausible_median_m
        if not lo <= median <= hi:
            sentinel = ""
            if raw.dtype == np.uint16 and np.any(raw[valid] == 65535):
                sentinel = (
                    " Some pixels are 65535, which 7-Scenes/3DMatch use for 'no depth': pass "
                    "invalid_values=(65535,)."
                )
            raise DataFormatError(
                f"{p}: with depth_scale={depth_scale:g} the median valid depth is {median:.2f} m, "
                f"implausible indoors ({lo}-{hi} m). {_convention_hint(raw_median)}. "
                "Pass the right depth_scale, or check_plausible=False to override." + sentinel
            )
    return depth


read_depth_png = read_depth


def write_depth_png(path: PathLike, depth_m: np.ndarray, depth_scale: float = 1000.0) -> Path:
    """Write a depth map (metres, 0 = invalid) as a 16-bit PNG with ``depth_scale`` units/m.

    Values are rounded to the nearest unit; a depth that does not fit in 16 bits raises.
    """
    import cv2

    d = np.asarray(depth_m, dtype=np.float64)
    if d.ndim != 2:
        raise ConfigError(f"depth_m has shape {d.shape}: expected (H, W)")
    if not np.all(np.isfinite(d)) or np.any(d < 0):
        raise ConfigError("depth_m must be finite and >= 0 (0 marks invalid)")
    raw = np.rint(d * depth_scale)
    if raw.max(initial=0) > 65535:
        raise ConfigError(
            f"depth up to {d.max():.2f} m does not fit 16 bits at depth_scale={depth_scale:g} "
            f"(max {65535 / depth_scale:.2f} m): use a smaller depth_scale"
        )
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(p), raw.astype(np.uint16)):
        raise DataFormatError(f"{p}: OpenCV could not write a 16-bit PNG there")
    return p


def read_color(path: PathLike) -> np.ndarray:
    """Read a colour image as ``(H, W, 3) uint8`` RGB (16-bit images are scaled down)."""
    import cv2

    p = _need_file(path)
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DataFormatError(f"{p}: not an image OpenCV can read")
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    if img.dtype != np.uint8:
        raise DataFormatError(f"{p}: colour image of type {img.dtype}, expected 8 or 16 bit")
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    else:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return np.ascontiguousarray(img)


def write_color(path: PathLike, rgb: np.ndarray) -> Path:
    """Write ``(H, W, 3) uint8`` RGB (PNG is lossless; JPEG by extension)."""
    import cv2

    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ConfigError(f"rgb is {rgb.dtype} {rgb.shape}: expected uint8 (H, W, 3)")
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(p), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise DataFormatError(f"{p}: OpenCV could not write an image there")
    return p


# --------------------------------------------------------------------------------------------
# Calibration
# --------------------------------------------------------------------------------------------


def save_calibration(path: PathLike, intrinsics: Intrinsics, **extra: Any) -> Path:
    """Write ``calibration.npz`` with ``mtx`` (3x3), ``dist`` (1, K) and ``image_size`` (w, h).

    Extra arrays (for example ``rms_px``) are stored beside them.
    """
    mtx, dist = intrinsics.to_opencv()
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    np.savez(p, mtx=mtx, dist=dist, image_size=np.array(intrinsics.size), **extra)
    return p


def load_calibration(
    path: PathLike, width: int | None = None, height: int | None = None
) -> Intrinsics:
    """Read ``calibration.npz`` (``mtx``, ``dist``; ``image_size`` optional).

    The study's files hold only ``mtx`` and ``dist``; then ``width`` and ``height`` must be
    given. When both the file and the caller give a size and they differ, the intrinsics are
    scaled to the caller's size.
    """
    p = _need_file(path)
    try:
        with np.load(p) as z:
            data = {k: z[k] for k in z.files}
    except Exception as exc:  # noqa: BLE001 - any unreadable archive
        raise DataFormatError(f"{p}: not a readable .npz archive ({exc})") from exc
    missing = [k for k in ("mtx", "dist") if k not in data]
    if missing:
        raise DataFormatError(
            f"{p}: calibration.npz needs arrays 'mtx' and 'dist'; missing {missing} "
            f"(has {sorted(data)})"
        )
    if "image_size" in data:
        w0, h0 = (int(v) for v in data["image_size"])
    elif width is not None and height is not None:
        w0, h0 = width, height
    else:
        raise ConfigError(
            f"{p} has no image_size: pass width= and height= of the calibrated images"
        )
    intr = Intrinsics.from_opencv(data["mtx"], data["dist"], w0, h0)
    if width is not None and height is not None and (width, height) != (w0, h0):
        intr = intr.scaled(width, height)
    return intr


def read_open3d_intrinsics(path: PathLike) -> Intrinsics:
    """Read an Open3D ``PinholeCameraIntrinsic`` JSON (column-major ``intrinsic_matrix``)."""
    p = _need_file(path)
    try:
        d = json.loads(p.read_text())
        m = np.asarray(d["intrinsic_matrix"], dtype=np.float64).reshape(3, 3).T
        return Intrinsics.from_opencv(m, None, int(d["width"]), int(d["height"]))
    except (KeyError, ValueError, json.JSONDecodeError) as exc:
        raise DataFormatError(f"{p}: not an Open3D camera intrinsic JSON ({exc})") from exc


def write_open3d_intrinsics(path: PathLike, intrinsics: Intrinsics) -> Path:
    """Write an Open3D ``PinholeCameraIntrinsic`` JSON that :func:`read_open3d_intrinsics` reads.

    Values are written with full float64 precision (round trip exact). Open3D's format has no
    distortion: intrinsics with distortion are refused (undistort the images first).
    """
    if intrinsics.has_distortion:
        raise ConfigError(
            f"{path}: an Open3D camera JSON stores no distortion, but the intrinsics have "
            f"dist={list(intrinsics.dist)}. Fix: undistort the images first, or save the "
            "intrinsics with labkit.io.save_calibration (calibration.npz)"
        )
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    d = {
        "width": intrinsics.width,
        "height": intrinsics.height,
        "intrinsic_matrix": [float(v) for v in intrinsics.K.T.ravel()],
    }
    p.write_text(json.dumps(d, indent=1) + "\n")
    return p


def read_k_matrix(path: PathLike, width: int, height: int) -> Intrinsics:
    """Read a 3x3 camera matrix from a text file (3DMatch ``camera-intrinsics.txt``,
    tsdf-fusion ``intrinsics.K.txt``): three rows of three numbers.

    The file holds no image size, so ``width`` and ``height`` (pixels) are those of the
    images it belongs to.
    """
    p = _need_file(path)
    rows = []
    for lineno, line in enumerate(p.read_text().splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        try:
            rows.append([float(v) for v in s.replace(",", " ").split()])
        except ValueError as exc:
            raise DataFormatError(f"{p}:{lineno}: not a row of numbers ({exc})") from exc
    K = np.asarray(rows, dtype=np.float64) if rows else np.zeros((0, 0))
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise DataFormatError(
            f"{p}: a camera matrix file holds 3 rows of 3 finite numbers "
            f"([[fx 0 cx] [0 fy cy] [0 0 1]]), got shape {K.shape}"
        )
    try:
        return Intrinsics.from_opencv(K, None, width, height)
    except ConfigError as exc:
        raise DataFormatError(f"{p}: {exc}") from exc


def write_k_matrix(path: PathLike, intrinsics: Intrinsics) -> Path:
    """Write the 3x3 camera matrix as text (full precision; no size, no distortion)."""
    if intrinsics.has_distortion:
        raise ConfigError(
            f"{path}: a 3x3 camera matrix file stores no distortion, but the intrinsics have "
            f"dist={list(intrinsics.dist)}. Fix: undistort the images first"
        )
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text("\n".join(" ".join(repr(float(v)) for v in row) for row in intrinsics.K) + "\n")
    return p


# --------------------------------------------------------------------------------------------
# Meshes and point clouds
# --------------------------------------------------------------------------------------------

_MESH_EXT = {".ply", ".obj", ".stl", ".off", ".gltf", ".glb"}


def read_mesh(path: PathLike, *, stl_units: str = "mm"):
    """Read a triangle mesh (PLY, OBJ, STL, ...) with Open3D.

    ``stl_units`` says what an STL file holds: ``"mm"`` (labkit's own STL files and the
    study's) returns the coordinates as stored, in millimetres; ``"m->m"`` is not offered
    because STL has no units field. Use ``mesh.scale(1e-3, center=(0, 0, 0))`` for metres.
    """
    import open3d as o3d

    p = _need_file(path)
    if p.suffix.lower() not in _MESH_EXT:
        raise ConfigError(f"{p}: unknown mesh extension; use one of {sorted(_MESH_EXT)}")
    mesh = o3d.io.read_triangle_mesh(str(p))
    if len(mesh.vertices) == 0:
        raise DataFormatError(f"{p}: Open3D read no vertices from it")
    return mesh


def write_mesh(path: PathLike, mesh, *, stl_scale: float = 1000.0) -> Path:
    """Write a mesh in metres; an STL is scaled by ``stl_scale`` (x1000: millimetres).

    Vertex and triangle normals are computed for STL, which stores facet normals.
    """
    import copy

    import open3d as o3d

    p = Path(path)
    ext = p.suffix.lower()
    if ext not in _MESH_EXT:
        raise ConfigError(f"{p}: unknown mesh extension; use one of {sorted(_MESH_EXT)}")
    p.parent.mkdir(parents=True, exist_ok=True)
    out = mesh
    if ext == ".stl":
        out = copy.deepcopy(mesh)
        out.scale(stl_scale, center=(0.0, 0.0, 0.0))
        out.compute_triangle_normals()
        out.compute_vertex_normals()
    if not o3d.io.write_triangle_mesh(str(p), out):
        raise DataFormatError(f"{p}: Open3D could not write the mesh")
    return p


def read_point_cloud(path: PathLike):
    import open3d as o3d

    p = _need_file(path)
    pcd = o3d.io.read_point_cloud(str(p))
    if len(pcd.points) == 0:
        raise DataFormatError(f"{p}: Open3D read no points from it")
    return pcd


def write_point_cloud(path: PathLike, pcd) -> Path:
    import open3d as o3d

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    if not o3d.io.write_point_cloud(str(p), pcd):
        raise DataFormatError(f"{p}: Open3D could not write the point cloud")
    return p


# --------------------------------------------------------------------------------------------
# Trajectories
# --------------------------------------------------------------------------------------------


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions ``qx qy qz qw`` -> (N, 3, 3) rotations (normalised first)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(q).as_matrix()


def _matrix_to_quat(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_quat(canonical=True)


def read_tum_trajectory(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM trajectory: lines ``timestamp tx ty tz qx qy qz qw`` (``#`` comments).

    Returns
    -------
    timestamps : (N,) float64, seconds
    poses : (N, 4, 4) float64, camera-to-world
    """
    p = _need_file(path)
    rows = []
    for lineno, line in enumerate(p.read_text().splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.replace(",", " ").split()
        if len(parts) != 8:
            raise DataFormatError(
                f"{p}:{lineno}: a TUM trajectory line has 8 fields "
                f"(timestamp tx ty tz qx qy qz qw), got {len(parts)}"
            )
        try:
            rows.append([float(v) for v in parts])
        except ValueError as exc:
            raise DataFormatError(f"{p}:{lineno}: {exc}") from exc
    if not rows:
        raise DataFormatError(f"{p}: no poses in it")
    a = np.asarray(rows)
    poses = np.tile(np.eye(4), (len(a), 1, 1))
    poses[:, :3, :3] = _quat_to_matrix(a[:, 4:8])
    poses[:, :3, 3] = a[:, 1:4]
    return a[:, 0], poses


def write_tum_trajectory(path: PathLike, timestamps: Sequence[float], poses: np.ndarray) -> Path:
    """Write a TUM trajectory with full float64 precision (round-trips to ~1e-15)."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    ts = np.asarray(timestamps, dtype=np.float64).ravel()
    if len(ts) != len(poses):
        raise ConfigError(f"{len(ts)} timestamps for {len(poses)} poses")
    q = _matrix_to_quat(poses[:, :3, :3])
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    for t, T, qq in zip(ts, poses, q, strict=True):
        vals = [t, *T[:3, 3], *qq]
        lines.append(" ".join(repr(float(v)) for v in vals))
    p.write_text("\n".join(lines) + "\n")
    return p


def read_redwood_log(path: PathLike) -> tuple[list[tuple[int, ...]], np.ndarray]:
    """Read a Redwood ``.log`` trajectory: per pose a metadata line and 4 matrix rows.

    Returns
    -------
    meta : list of int tuples (the metadata line, e.g. ``(id, id, frame)``)
    poses : (N, 4, 4) float64
    """
    p = _need_file(path)
    lines = [ln for ln in p.read_text().splitlines() if ln.strip()]
    if len(lines) % 5:
        raise DataFormatError(
            f"{p}: a Redwood .log has 5 lines per pose (metadata + 4x4), got {len(lines)} lines"
        )
    meta, poses = [], []
    for i in range(0, len(lines), 5):
        try:
            meta.append(tuple(int(v) for v in lines[i].split()))
            poses.append([[float(v) for v in lines[i + r].split()] for r in range(1, 5)])
        except ValueError as exc:
            raise DataFormatError(f"{p}:{i + 1}: {exc}") from exc
    arr = np.asarray(poses, dtype=np.float64)
    if arr.shape[1:] != (4, 4):
        raise DataFormatError(f"{p}: matrix rows must hold 4 numbers each")
    return meta, arr


def write_redwood_log(
    path: PathLike, poses: np.ndarray, meta: Sequence[Sequence[int]] | None = None
) -> Path:
    """Write a Redwood ``.log``; ``meta`` defaults to ``(i, i, i + 1)`` per pose."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    if meta is None:
        meta = [(i, i, i + 1) for i in range(len(poses))]
    if len(meta) != len(poses):
        raise ConfigError(f"{len(meta)} metadata lines for {len(poses)} poses")
    out = []
    for m, T in zip(meta, poses, strict=True):
        out.append("\t".join(str(int(v)) for v in m))
        out.extend(" ".join(repr(float(v)) for v in row) for row in T)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text("\n".join(out) + "\n")
    return p


# --------------------------------------------------------------------------------------------
# Capture sessions
# --------------------------------------------------------------------------------------------

MANIFEST = "manifest.json"


class CaptureWriter:
    """Write a capture session to a folder, one file per frame, as frames arrive.

    Layout: ``color/NNNNNN.png``, ``depth/NNNNNN.png`` (uint16, ``depth_scale`` per metre),
    ``manifest.json`` (intrinsics, per-frame pose, timestamp, meta) rewritten atomically after
    every frame, so that a fault in the middle of a capture keeps every frame already taken.
    Use as a context manager or call :meth:`close`.
    """

    def __init__(self, folder: PathLike, *, depth_scale: float = 1000.0, meta: dict | None = None):
        self.folder = Path(folder)
        self.depth_scale = float(depth_scale)
        self.folder.mkdir(parents=True, exist_ok=True)
        if (self.folder / MANIFEST).exists():
            raise ConfigError(
                f"{self.folder} already holds a capture ({MANIFEST}); choose an empty folder"
            )
        self._manifest: dict[str, Any] = {
            "format": "labkit-capture/1",
            "depth_scale": self.depth_scale,
            "meta": meta or {},
            "frames": [],
        }

    def __enter__(self) -> CaptureWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __len__(self) -> int:
        return len(self._manifest["frames"])

    def add(self, frame: Frame, **extra: Any) -> None:
        i = len(self)
        name = f"{i:06d}.png"
        write_depth_png(self.folder / "depth" / name, frame.depth, self.depth_scale)
        entry: dict[str, Any] = {
            "depth": f"depth/{name}",
            "intrinsics": frame.intrinsics.to_dict(),
            "T_world_cam": np.asarray(frame.T_world_cam).tolist(),
            "timestamp": float(frame.timestamp),
            "meta": _jsonable(frame.meta | extra),
        }
        if frame.rgb is not None:
            write_color(self.folder / "color" / name, frame.rgb)
            entry["color"] = f"color/{name}"
        self._manifest["frames"].append(entry)
        self._flush()

    def _flush(self) -> None:
        tmp = self.folder / (MANIFEST + ".tmp")
        tmp.write_text(json.dumps(self._manifest, indent=1))
        os.replace(tmp, self.folder / MANIFEST)

    def close(self) -> None:
        self._flush()


def _jsonable(d: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        if isinstance(v, np.ndarray):
            v = v.tolist()
        elif isinstance(v, np.generic):
            v = v.item()
        elif dataclasses.is_dataclass(v) and not isinstance(v, type):
            v = dataclasses.asdict(v)
        out[str(k)] = v
    return out


def read_capture(folder: PathLike) -> Iterator[Frame]:
    """Yield the frames of a capture session written by :class:`CaptureWriter`."""
    folder = Path(folder)
    mpath = folder / MANIFEST
    if not mpath.is_file():
        raise FileNotFoundError(f"{folder}: no {MANIFEST}; not a labkit capture folder")
    try:
        manifest = json.loads(mpath.read_text())
    except json.JSONDecodeError as exc:
        raise DataFormatError(f"{mpath}: broken JSON ({exc})") from exc
    scale = float(manifest["depth_scale"])
    for entry in manifest["frames"]:
        depth = read_depth(folder / entry["depth"], scale, check_plausible=False)
        rgb = read_color(folder / entry["color"]) if "color" in entry else None
        yield Frame(
            rgb=rgb,
            depth=depth,
            intrinsics=Intrinsics.from_dict(entry["intrinsics"]),
            T_world_cam=np.asarray(entry["T_world_cam"]),
            timestamp=entry["timestamp"],
            meta=entry.get("meta", {}),
        )
