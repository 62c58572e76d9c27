"""Every file format labkit reads or writes, in one place.

- depth images (16-bit PNG/TIFF) with an explicit scale: 1000 units per metre for RealSense
  and Redwood, 5000 for TUM RGB-D and ICL-NUIM. The scale is never guessed;
- colour images (uint8 RGB);
- ``calibration.npz`` with ``mtx`` (3x3) and ``dist`` as the scanning study writes it;
- meshes (PLY, OBJ, STL; STL in millimetres as the study exports) and point clouds;
- trajectories: TUM text (``timestamp tx ty tz qx qy qz qw``) and Redwood ``.log``;
- capture sessions: one file per frame plus an append-only JSON-lines manifest with each
  file's SHA-256, locked against a second writer and fsync'ed frame by frame, so that a fault
  or a kill during a capture loses no frame already taken (see :class:`CaptureWriter`).

Geometry code never touches the file system; it goes through these functions.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import fcntl
import hashlib
import json
import os
import socket
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from labkit.atomic import atomic_path, atomic_write_text, record_output
from labkit.camera import Frame, Intrinsics, orthonormalize_poses
from labkit.errors import (
    CaptureWriteError,
    ConfigError,
    DataFormatError,
    DatasetNotFoundError,
    LabkitError,
    LabkitWarning,
)

__all__ = [
    "DEPTH_SCALES",
    "read_depth",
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
    "CaptureManifest",
    "read_capture",
    "read_capture_manifest",
    "capture_length",
    "is_capture",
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
    """``path`` as a Path, or a DatasetNotFoundError (a FileNotFoundError) naming it."""
    p = Path(path)
    if not p.is_file():
        raise DatasetNotFoundError(
            f"{p}: no such file. Fix: check the path (and LABKIT_DATA for a dataset)"
        )
    return p


def _read_text(p: Path) -> str:
    """The text of ``p`` (UTF-8); undecodable bytes are a :class:`DataFormatError`."""
    try:
        return p.read_text()
    except UnicodeDecodeError as exc:
        raise DataFormatError(
            f"{p}: not a text file (byte {exc.start} is not UTF-8). Fix: point at the right "
            "file, or restore it from a copy"
        ) from exc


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


def _imread(p: Path) -> np.ndarray | None:
    """``cv2.imread(p, IMREAD_UNCHANGED)``; OpenCV's own exceptions become DataFormatError."""
    import cv2

    try:
        return cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:
        raise DataFormatError(f"{p}: OpenCV cannot decode it ({exc}). Fix: restore it") from exc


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

    p = _need_file(path)
    raw = _imread(p)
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
            f"{p}: depth_scale is required (units per metre): give --depth-scale 1000 "
            f"(depth_scale=1000 in Python) for RealSense/Redwood or --depth-scale 5000 "
            f"(depth_scale=5000) for TUM/ICL-NUIM. Here: "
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


def write_depth_png(path: PathLike, depth_m: np.ndarray, depth_scale: float = 1000.0) -> Path:
    """Write a depth map (metres, 0 = invalid) as a 16-bit PNG with ``depth_scale`` units/m.

    Values are rounded to the nearest unit; a depth that does not fit in 16 bits raises.
    """
    import cv2

    raw = _depth_raw(depth_m, depth_scale)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(p) as tmp:
        if not cv2.imwrite(str(tmp), raw):
            raise DataFormatError(f"{p}: OpenCV could not write a 16-bit PNG there")
    return p


def _depth_raw(depth_m: np.ndarray, depth_scale: float) -> np.ndarray:
    """Depth in metres as uint16 units (checked: 2-D, finite, >= 0, fits 16 bits)."""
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
    return raw.astype(np.uint16)


def read_color(path: PathLike) -> np.ndarray:
    """Read a colour image as ``(H, W, 3) uint8`` RGB (16-bit images are scaled down)."""
    import cv2

    p = _need_file(path)
    img = _imread(p)
    if img is None:
        raise DataFormatError(f"{p}: not an image OpenCV can read")
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    if img.dtype != np.uint8:
        raise DataFormatError(f"{p}: colour image of type {img.dtype}, expected 8 or 16 bit")
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] in (3, 4))):
        raise DataFormatError(
            f"{p}: a colour image has 1, 3 or 4 channels, got shape {img.shape}"
        )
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
    with atomic_path(p) as tmp:
        if not cv2.imwrite(str(tmp), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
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
    with atomic_path(p) as tmp:
        np.savez(tmp, mtx=mtx, dist=dist, image_size=np.array(intrinsics.size), **extra)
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
    try:
        return _calibration_from(p, data, width, height)
    except (DataFormatError, ConfigError):
        raise
    except (ValueError, TypeError, IndexError, OverflowError) as exc:
        raise DataFormatError(
            f"{p}: not a usable calibration ({type(exc).__name__}: {exc}). Fix: write it "
            "again with labkit.io.save_calibration or run the calibration again"
        ) from exc


def _calibration_from(
    p: Path, data: dict[str, np.ndarray], width: int | None, height: int | None
) -> Intrinsics:
    if "image_size" in data:
        size = np.asarray(data["image_size"]).ravel()
        if size.shape != (2,) or not np.all(np.isfinite(size)):
            raise DataFormatError(f"{p}: image_size must hold 2 numbers, got {size.tolist()}")
        w0, h0 = (int(v) for v in size)
    elif width is not None and height is not None:
        w0, h0 = width, height
    else:
        raise ConfigError(
            f"{p} has no image_size: pass width= and height= of the calibrated images"
        )
    mtx = np.asarray(data["mtx"], dtype=np.float64)
    dist = np.asarray(data["dist"], dtype=np.float64)
    if mtx.shape != (3, 3) or not np.all(np.isfinite(mtx)) or not np.all(np.isfinite(dist)):
        raise DataFormatError(
            f"{p}: mtx must be a finite 3x3 matrix and dist finite, got mtx {mtx.shape}"
        )
    intr = Intrinsics.from_opencv(mtx, dist, w0, h0)
    if width is not None and height is not None and (width, height) != (w0, h0):
        intr = intr.scaled(width, height)
    return intr


def read_open3d_intrinsics(path: PathLike) -> Intrinsics:
    """Read an Open3D ``PinholeCameraIntrinsic`` JSON (column-major ``intrinsic_matrix``)."""
    p = _need_file(path)
    try:
        d = json.loads(_read_text(p))
        m = np.asarray(d["intrinsic_matrix"], dtype=np.float64).reshape(3, 3).T
        return Intrinsics.from_opencv(m, None, int(d["width"]), int(d["height"]))
    except (KeyError, ValueError, TypeError, IndexError, OverflowError) as exc:
        raise DataFormatError(
            f"{p}: not an Open3D camera intrinsic JSON ({type(exc).__name__}: {exc}). Fix: "
            "write it with labkit.io.write_open3d_intrinsics or Open3D"
        ) from exc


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
    atomic_write_text(p, json.dumps(d, indent=1) + "\n")
    return p


def read_k_matrix(path: PathLike, width: int, height: int) -> Intrinsics:
    """Read a 3x3 camera matrix from a text file (3DMatch ``camera-intrinsics.txt``,
    tsdf-fusion ``intrinsics.K.txt``): three rows of three numbers.

    The file holds no image size, so ``width`` and ``height`` (pixels) are those of the
    images it belongs to.
    """
    p = _need_file(path)
    rows = []
    for lineno, line in enumerate(_read_text(p).splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        try:
            rows.append([float(v) for v in s.replace(",", " ").split()])
        except ValueError as exc:
            raise DataFormatError(f"{p}:{lineno}: not a row of numbers ({exc})") from exc
        if len(rows[-1]) != 3:
            raise DataFormatError(
                f"{p}:{lineno}: a camera matrix row holds 3 numbers, got {len(rows[-1])}"
            )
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
    atomic_write_text(
        p, "\n".join(" ".join(repr(float(v)) for v in row) for row in intrinsics.K) + "\n"
    )
    return p


# --------------------------------------------------------------------------------------------
# Meshes and point clouds
# --------------------------------------------------------------------------------------------

_MESH_EXT = {".ply", ".obj", ".stl", ".off", ".gltf", ".glb"}


_PLY_TYPES = {
    "char": 1, "int8": 1, "uchar": 1, "uint8": 1, "short": 2, "int16": 2, "ushort": 2,
    "uint16": 2, "int": 4, "int32": 4, "uint": 4, "uint32": 4, "float": 4, "float32": 4,
    "double": 8, "float64": 8,
}  # fmt: skip


@dataclasses.dataclass
class _Counts:
    """What a mesh file's header (or its lines) says it holds."""

    vertices: int
    faces: int
    exact_vertices: bool = True  # OBJ with vt/vn: Open3D may split vertices


def _ply_header(p: Path, data: bytes) -> tuple[str, list[tuple[str, int, list[list[str]]]], int]:
    """Format, elements ``(name, count, properties)`` and header length of a PLY file."""
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise DataFormatError(f"{p}: not a PLY file (no 'ply' ... 'end_header' header)")
    nl = data.find(b"\n", end)
    header_len = len(data) if nl < 0 else nl + 1
    try:
        text = data[:end].decode("ascii")
    except UnicodeDecodeError as exc:
        raise DataFormatError(f"{p}: PLY header is not ASCII text ({exc})") from exc
    fmt, elements = "", []
    for lineno, line in enumerate(text.splitlines(), 1):
        words = line.split()
        try:
            if words[:1] == ["format"]:
                fmt = words[1]
            elif words[:1] == ["element"]:
                count = int(words[2])
                if count < 0:
                    raise ValueError(f"negative count {count}")
                elements.append((words[1], count, []))
            elif words[:1] == ["property"]:
                elements[-1][2].append(words[1:])
        except (IndexError, ValueError) as exc:
            raise DataFormatError(f"{p}:{lineno}: bad PLY header line {line!r} ({exc})") from exc
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise DataFormatError(f"{p}: PLY format {fmt!r} is not ascii or binary")
    return fmt, elements, header_len


def _ply_min_size(p: Path, props: list[list[str]], list_len: int) -> int:
    """Smallest byte size of one binary PLY element (lists of ``list_len`` items)."""
    size = 0
    for prop in props:
        try:
            if prop[0] == "list":
                size += _PLY_TYPES[prop[1]] + list_len * _PLY_TYPES[prop[2]]
            else:
                size += _PLY_TYPES[prop[0]]
        except (IndexError, KeyError) as exc:
            raise DataFormatError(f"{p}: bad PLY property {' '.join(prop)!r}") from exc
    return size


def _ply_counts(p: Path) -> _Counts:
    """Check a PLY file's size (binary) or line count (ASCII) against its header."""
    data = p.read_bytes()
    fmt, elements, header_len = _ply_header(p, data)
    counts = {name: n for name, n, _ in elements}
    nv, nf = counts.get("vertex", 0), counts.get("face", 0)
    body = len(data) - header_len
    if fmt == "ascii":
        rows = sum(1 for ln in data[header_len:].splitlines() if ln.strip())
        need = sum(n for _, n, _ in elements)
        if rows < need:
            raise DataFormatError(
                f"{p}: truncated: header says {nv} vertices and {nf} faces ({need} rows), the "
                f"file holds {rows}. Fix: write the file again, or restore it from a copy"
            )
        return _Counts(nv, nf)
    sizes = [_ply_min_size(p, props, 3 if name == "face" else 0) for name, _, props in elements]
    total = sum(n * size for (_, n, _), size in zip(elements, sizes, strict=True))
    need = 0
    for (name, n, _), size in zip(elements, sizes, strict=True):
        if body < need + n * size:
            room = max(0, body - need) // size
            what = "vertices" if name == "vertex" else f"{name} elements"
            raise DataFormatError(
                f"{p}: truncated: header says {n} {what}, file holds room for {room} "
                f"({body} data bytes; {nv} vertices and {nf} faces need at least "
                f"{total}). Fix: write the file again, or restore it from a copy"
            )
        need += n * size
    _ply_check_lists(p, data, header_len, fmt, elements, nv)
    return _Counts(nv, nf)


_PLY_NP = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip


def _ply_check_lists(
    p: Path, data: bytes, offset: int, fmt: str, elements: list, nv: int
) -> None:
    """Walk the list properties of a binary PLY: sizes and face indices (0 .. nv-1) checked.

    Open3D's reader does not check face indices, and an index past the vertices crashes it.
    """
    end = "<" if fmt == "binary_little_endian" else ">"
    for name, n, props in elements:
        lists = [pr for pr in props if pr[0] == "list"]
        if not lists:
            offset += n * _ply_min_size(p, props, 0)
            continue
        dts = [(np.dtype(end + _PLY_NP[pr[1]]), np.dtype(end + _PLY_NP[pr[2]])) if pr[0] == "list"
               else np.dtype(end + _PLY_NP[pr[0]]) for pr in props]  # fmt: skip
        idx = None
        if len(props) == 1:  # the usual face element: only the triangles' vertex indices
            cnt_t, idx_t = dts[0]
            row = cnt_t.itemsize + 3 * idx_t.itemsize
            if n * row <= len(data) - offset:
                block = np.frombuffer(data, np.uint8, n * row, offset).reshape(n, row)
                if np.all(block[:, : cnt_t.itemsize].copy().view(cnt_t).ravel() == 3):
                    idx = block[:, cnt_t.itemsize :].copy().view(idx_t)
                    offset += n * row
        if idx is None:
            idx, offset = _ply_walk(p, data, offset, n, dts, name)
        if name == "face" and idx.size and (idx.min() < 0 or idx.max() >= nv):
            raise DataFormatError(
                f"{p}: a face refers to vertex {int(idx.max())} (or {int(idx.min())}), but the "
                f"header says {nv} vertices: the file is damaged. Fix: write it again, or "
                "restore it from a copy"
            )


def _ply_walk(p: Path, data: bytes, offset: int, n: int, dts: list, name: str):
    """Row by row through ``n`` binary PLY rows with list properties; (indices, new offset)."""
    idx: list[np.ndarray] = []
    try:
        for _ in range(n):
            for dt in dts:
                if isinstance(dt, tuple):
                    k = int(np.frombuffer(data, dt[0], 1, offset)[0])
                    offset += dt[0].itemsize
                    if k < (3 if name == "face" else 0):
                        raise ValueError(f"a list of {k} items")
                    idx.append(np.frombuffer(data, dt[1], k, offset).astype(np.int64))
                    offset += k * dt[1].itemsize
                else:
                    offset += dt.itemsize
        if offset > len(data):
            raise ValueError("past the end of the file")
    except ValueError as exc:
        raise DataFormatError(
            f"{p}: truncated or damaged: a {name} row cannot be read ({exc}). Fix: write it "
            "again, or restore it from a copy"
        ) from exc
    return (np.concatenate(idx) if idx else np.zeros(0, np.int64)), offset


def _stl_counts(p: Path) -> _Counts:
    """Triangles of a binary STL (80-byte header + uint32 count, 50 bytes a triangle), or of
    an ASCII STL (``endfacet`` lines)."""
    data = p.read_bytes()
    n = int.from_bytes(data[80:84], "little") if len(data) >= 84 else -1
    if n >= 0 and len(data) == 84 + 50 * n:
        return _Counts(3 * n, n, exact_vertices=False)
    if data.lstrip()[:5].lower() == b"solid":
        facets = data.lower().count(b"endfacet")
        return _Counts(3 * facets, facets, exact_vertices=False)
    if n < 0:
        raise DataFormatError(f"{p}: {len(data)} bytes, too short for an STL file")
    raise DataFormatError(
        f"{p}: truncated or damaged binary STL: header says {n} triangles "
        f"({84 + 50 * n} bytes), the file has {len(data)} bytes. Fix: export it again"
    )


def _obj_counts(p: Path) -> _Counts:
    """``v`` and ``f`` lines of an OBJ file."""
    nv = nf = 0
    split = False
    for raw in p.read_bytes().splitlines():
        word = raw.split(None, 1)[:1]
        if word == [b"v"]:
            nv += 1
        elif word == [b"f"]:
            nf += 1
        elif word in ([b"vt"], [b"vn"]):
            split = True
    return _Counts(nv, nf, exact_vertices=not split)


def _expected_counts(p: Path) -> _Counts | None:
    ext = p.suffix.lower()
    reader = {".ply": _ply_counts, ".stl": _stl_counts, ".obj": _obj_counts}.get(ext)
    return reader(p) if reader else None


def _check_read(p: Path, what: str, n_read: int, points, want: _Counts | None,
                n_faces: int | None = None, triangles=None) -> None:
    """Compare what Open3D read with the header's counts; refuse non-finite coordinates."""
    if n_read == 0:
        raise DataFormatError(f"{p}: Open3D read no {what} from it")
    if want is not None:
        if (n_read != want.vertices) if want.exact_vertices else (n_read < 3 and want.faces):
            raise DataFormatError(
                f"{p}: the file says {want.vertices} vertices, Open3D read {n_read} (damaged "
                "or truncated). Fix: write the file again, or restore it from a copy"
            )
        if n_faces is not None and n_faces < want.faces:
            raise DataFormatError(
                f"{p}: the file says {want.faces} faces, Open3D read {n_faces} triangles "
                "(damaged or truncated). Fix: write the file again, or restore it from a copy"
            )
    pts = np.asarray(points)
    if not np.all(np.isfinite(pts)):
        bad = int(np.count_nonzero(~np.all(np.isfinite(pts), axis=1)))
        raise DataFormatError(
            f"{p}: {bad} of {len(pts)} {what} have NaN or inf coordinates. Fix: remove them "
            "(e.g. pcd.remove_non_finite_points()) and write the file again"
        )
    if triangles is not None and len(triangles):
        tri = np.asarray(triangles)
        if tri.min() < 0 or tri.max() >= n_read:
            raise DataFormatError(
                f"{p}: a face refers to vertex {int(tri.max())} of {n_read} (or below 0)"
            )


def read_mesh(path: PathLike, *, stl_units: str = "mm"):
    """Read a triangle mesh (PLY, OBJ, STL, ...) with Open3D, checked against its header.

    ``stl_units`` says what an STL file holds: ``"mm"`` (labkit's own STL files and the
    study's) returns the coordinates as stored, in millimetres; ``"m->m"`` is not offered
    because STL has no units field. Use ``mesh.scale(1e-3, center=(0, 0, 0))`` for metres.

    Raises
    ------
    DataFormatError
        The file is truncated (a PLY's size or lines, a binary STL's size, fewer vertices or
        faces than its header or lines say), damaged, or has NaN/inf vertex coordinates.
    """
    import open3d as o3d

    p = _need_file(path)
    if p.suffix.lower() not in _MESH_EXT:
        raise ConfigError(f"{p}: unknown mesh extension; use one of {sorted(_MESH_EXT)}")
    want = _expected_counts(p)
    mesh = o3d.io.read_triangle_mesh(str(p))
    _check_read(p, "vertices", len(mesh.vertices), mesh.vertices, want,
                len(mesh.triangles), mesh.triangles)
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
    with atomic_path(p) as tmp:
        if not o3d.io.write_triangle_mesh(str(tmp), out):
            raise DataFormatError(f"{p}: Open3D could not write the mesh")
    return p


def read_point_cloud(path: PathLike):
    """Read a point cloud (PLY, PCD, XYZ, ...) with Open3D, checked against its header.

    Raises
    ------
    DataFormatError
        The file is truncated (a PLY's size or lines against its header), Open3D read no
        points, or some points have NaN/inf coordinates.
    """
    import open3d as o3d

    p = _need_file(path)
    want = _expected_counts(p) if p.suffix.lower() in (".ply", ".obj") else None
    pcd = o3d.io.read_point_cloud(str(p))
    _check_read(p, "points", len(pcd.points), pcd.points, want)
    return pcd


def write_point_cloud(path: PathLike, pcd) -> Path:
    import open3d as o3d

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(p) as tmp:
        if not o3d.io.write_point_cloud(str(tmp), pcd):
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

    Quaternions are normalised; one whose norm is off by more than 1e-2 (not a rotation that
    lost digits) is refused.

    Returns
    -------
    timestamps : (N,) float64, seconds, strictly increasing
    poses : (N, 4, 4) float64, camera-to-world

    Raises
    ------
    DataFormatError
        A line without 8 numbers, NaN/inf, a timestamp not after the previous one, or a
        quaternion far from unit length (each names ``file:line``).
    """
    p = _need_file(path)
    rows, where = [], []
    for lineno, line in enumerate(_read_text(p).splitlines(), 1):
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
            row = [float(v) for v in parts]
        except ValueError as exc:
            raise DataFormatError(f"{p}:{lineno}: {exc}") from exc
        _check_tum_row(p, lineno, row, rows[-1][0] if rows else None)
        rows.append(row)
        where.append(lineno)
    if not rows:
        raise DataFormatError(f"{p}: no poses in it")
    a = np.asarray(rows)
    poses = np.tile(np.eye(4), (len(a), 1, 1))
    poses[:, :3, :3] = _quat_to_matrix(a[:, 4:8])
    poses[:, :3, 3] = a[:, 1:4]
    return a[:, 0], poses


def _check_tum_row(p: Path, lineno: int, row: list[float], prev_t: float | None) -> None:
    """Refuse a TUM row with NaN/inf, a timestamp not after ``prev_t`` or a non-unit quaternion."""
    if not all(np.isfinite(row)):
        raise DataFormatError(
            f"{p}:{lineno}: NaN or inf in a pose ({' '.join(map(repr, row))}). Fix: drop or "
            "repair that line"
        )
    if prev_t is not None and not row[0] > prev_t:
        raise DataFormatError(
            f"{p}:{lineno}: timestamp {row[0]!r} is not after the previous one ({prev_t!r}); "
            "a TUM trajectory's timestamps increase. Fix: sort the lines by timestamp and "
            "drop duplicates"
        )
    norm = float(np.linalg.norm(row[4:8]))
    if abs(norm - 1.0) > 1e-2:
        raise DataFormatError(
            f"{p}:{lineno}: quaternion qx qy qz qw = {row[4:8]} has norm {norm:.4g}, not a "
            "rotation (a unit quaternion within 1e-2 is expected). Fix: check the column "
            "order (timestamp tx ty tz qx qy qz qw)"
        )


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
    atomic_write_text(p, "\n".join(lines) + "\n")
    return p


def read_redwood_log(path: PathLike) -> tuple[list[tuple[int, ...]], np.ndarray]:
    """Read a Redwood ``.log`` trajectory: per pose a metadata line and 4 matrix rows.

    Rotation blocks that are orthonormal only to a few digits are projected onto the nearest
    rotation with a :class:`LabkitWarning` (:func:`labkit.camera.orthonormalize_poses`).

    Returns
    -------
    meta : list of int tuples (the metadata line, e.g. ``(id, id, frame)``)
    poses : (N, 4, 4) float64, rigid

    Raises
    ------
    DataFormatError
        A line count that is not a multiple of 5, a row without 4 numbers, NaN/inf, a last
        row other than ``0 0 0 1`` or a matrix that is not a rotation plus a translation
        (each names ``file:line``).
    """
    p = _need_file(path)
    numbered = [(i, ln) for i, ln in enumerate(_read_text(p).splitlines(), 1) if ln.strip()]
    if len(numbered) % 5 or not numbered:
        raise DataFormatError(
            f"{p}: a Redwood .log has 5 lines per pose (metadata + 4x4), got {len(numbered)} "
            "lines"
        )
    meta, poses = [], []
    for k in range(0, len(numbered), 5):
        lineno = numbered[k][0]
        try:
            meta.append(tuple(int(v) for v in numbered[k][1].split()))
        except ValueError as exc:
            raise DataFormatError(f"{p}:{lineno}: metadata line of integers ({exc})") from exc
        poses.append(_redwood_matrix(p, numbered[k + 1 : k + 5]))
    arr = np.asarray(poses, dtype=np.float64)
    labels = [f"line {numbered[k][0]}" for k in range(0, len(numbered), 5)]
    try:
        arr = orthonormalize_poses(arr, name=str(p), labels=labels)
    except ConfigError as exc:
        raise DataFormatError(
            f"{exc}. Fix: a Redwood .log holds rigid camera-to-world matrices (rotation, "
            "translation, last row 0 0 0 1); repair or drop that pose"
        ) from exc
    return meta, arr


def _redwood_matrix(p: Path, rows: list[tuple[int, str]]) -> list[list[float]]:
    """The 4x4 matrix of 4 numbered Redwood lines (finite, last row ``0 0 0 1``)."""
    out = []
    for lineno, line in rows:
        try:
            vals = [float(v) for v in line.split()]
        except ValueError as exc:
            raise DataFormatError(f"{p}:{lineno}: {exc}") from exc
        if len(vals) != 4 or not all(np.isfinite(vals)):
            raise DataFormatError(
                f"{p}:{lineno}: a matrix row holds 4 finite numbers, got {line.strip()!r}"
            )
        out.append(vals)
    if not np.allclose(out[3], [0.0, 0.0, 0.0, 1.0], rtol=0.0, atol=1e-6):
        raise DataFormatError(
            f"{p}:{rows[3][0]}: the last matrix row is {rows[3][1].strip()!r}, not 0 0 0 1; "
            "not a rigid pose. Fix: repair or drop that pose"
        )
    return out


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
    atomic_write_text(p, "\n".join(out) + "\n")
    return p


# --------------------------------------------------------------------------------------------
# Capture sessions
# --------------------------------------------------------------------------------------------

#: The manifest of a labkit-capture/1 session (one JSON document, rewritten per frame): read only.
MANIFEST = "manifest.json"
#: The append-only manifest of a labkit-capture/2 session: a header line, then one line a frame.
MANIFEST_LINES = "manifest.jsonl"
#: Either manifest, newest layout first.
MANIFEST_FILES = (MANIFEST_LINES, MANIFEST)
#: The lock file a :class:`CaptureWriter` holds (``flock``) while it writes a session.
LOCK_FILE = "capture.lock"
CAPTURE_FORMAT = "labkit-capture/2"


def is_capture(path: PathLike) -> bool:
    """Whether ``path`` is a capture folder (it holds ``manifest.jsonl`` or ``manifest.json``)."""
    p = Path(path)
    return any((p / name).is_file() for name in MANIFEST_FILES)


@dataclasses.dataclass
class CaptureManifest:
    """What a capture session's manifest holds, without its images.

    Attributes
    ----------
    path : the manifest file
    format : ``"labkit-capture/2"`` (``manifest.jsonl``) or ``"labkit-capture/1"``
    depth_scale : units per metre of the depth images
    meta : the session's meta
    frames : one dict per complete frame (files, intrinsics, pose, timestamp, meta and, in
        format 2, ``files``: per image file its ``sha256`` and ``bytes``)
    complete_bytes : bytes of the manifest that hold the header and the complete frames
    dropped : why reading stopped before the end of the file (None where nothing was dropped)
    """

    path: Path
    format: str
    depth_scale: float
    meta: dict[str, Any]
    frames: list[dict[str, Any]]
    complete_bytes: int
    dropped: str | None = None

    def __len__(self) -> int:
        return len(self.frames)


def _manifest_file(folder: Path) -> Path:
    for name in MANIFEST_FILES:
        if (folder / name).is_file():
            return folder / name
    raise DatasetNotFoundError(
        f"{folder}: no {MANIFEST_LINES} (or {MANIFEST}); not a labkit capture folder"
    )


def _frame_record(raw: bytes, index: int) -> dict[str, Any] | None:
    """A frame line of a format-2 manifest, or None where it is not a complete record."""
    try:
        e = json.loads(raw)
        ok = (
            isinstance(e, dict)
            and e.get("index") == index
            and isinstance(e.get("depth"), str)
            and isinstance(e.get("files"), dict)
            and e["depth"] in e["files"]
            and ("color" not in e or e["color"] in e["files"])
            and all(
                isinstance(v, dict)
                and isinstance(v.get("sha256"), str)
                and len(v["sha256"]) == 64
                and isinstance(v.get("bytes"), int)
                for v in e["files"].values()
            )
            and all(k in e for k in ("intrinsics", "T_world_cam", "timestamp"))
        )
    except (ValueError, UnicodeDecodeError):
        return None
    return e if ok else None


def _read_manifest_lines(mpath: Path) -> CaptureManifest:
    data = mpath.read_bytes()
    lines = data.split(b"\n")
    try:
        if len(lines) < 2:
            raise ValueError("the header line is incomplete")
        header = json.loads(lines[0])
        if not isinstance(header, dict) or header.get("format") != CAPTURE_FORMAT:
            raise ValueError(f"the first line is not a {CAPTURE_FORMAT} header")
        scale = float(header["depth_scale"])
        meta = header.get("meta") or {}
        if not (scale > 0 and np.isfinite(scale)) or not isinstance(meta, dict):
            raise ValueError("depth_scale must be a finite number > 0 and meta a dict")
    except (ValueError, KeyError, TypeError, RecursionError, OverflowError) as exc:
        raise DataFormatError(
            f"{mpath}:1: not a labkit capture manifest ({exc}). Fix: point at a folder that "
            "CaptureWriter wrote"
        ) from exc
    frames: list[dict[str, Any]] = []
    offset, dropped = len(lines[0]) + 1, None
    for lineno, raw in enumerate(lines[1:-1], 2):
        entry = _frame_record(raw, len(frames))
        if entry is None:
            later = len(lines) - 1 - lineno + (1 if lines[-1] else 0)
            dropped = f"line {lineno} is not a complete frame record ({later} lines after it)"
            break
        frames.append(entry)
        offset += len(raw) + 1
    else:
        if lines[-1]:
            dropped = f"line {len(lines)} is torn (it has no end of line)"
    return CaptureManifest(mpath, CAPTURE_FORMAT, scale, meta, frames, offset, dropped)


def _read_manifest_v1(mpath: Path) -> CaptureManifest:
    text = _read_text(mpath)
    try:
        m = json.loads(text)
        scale = float(m["depth_scale"])
        frames = list(m["frames"])
        meta = m.get("meta") or {}
        if not (scale > 0 and np.isfinite(scale)) or not isinstance(meta, dict):
            raise ValueError("depth_scale must be a finite number > 0 and meta a dict")
        if not all(isinstance(f, dict) for f in frames):
            raise ValueError("every frame must be a JSON object")
    except (ValueError, KeyError, TypeError, AttributeError, RecursionError, OverflowError) as exc:
        raise DataFormatError(f"{mpath}: not a labkit capture manifest ({exc})") from exc
    fmt = str(m.get("format", "labkit-capture/1"))
    return CaptureManifest(mpath, fmt, scale, meta, frames, len(text.encode()))


def read_capture_manifest(folder: PathLike, *, warn: bool = True) -> CaptureManifest:
    """Read a capture session's manifest (no image is opened): its length, scale, meta, frames.

    A format-2 manifest (``manifest.jsonl``) is read up to its first torn or unparseable
    line, which is what a kill or a power cut in the middle of a write leaves; a
    :class:`LabkitWarning` then says how many complete frames were read.

    Raises
    ------
    DatasetNotFoundError
        The folder holds no manifest.
    DataFormatError
        The manifest's header (or a format-1 manifest) cannot be parsed.
    """
    folder = Path(folder)
    mpath = _manifest_file(folder)
    m = _read_manifest_v1(mpath) if mpath.name == MANIFEST else _read_manifest_lines(mpath)
    if m.dropped and warn:
        warnings.warn(
            f"{mpath}: {m.dropped}; read the {len(m.frames)} complete frames before it (a "
            "capture killed or cut off in the middle of a write leaves this). Fix: nothing "
            "for reading; CaptureWriter(folder, resume=True) drops the torn record and "
            f"continues after frame {len(m.frames)}",
            LabkitWarning,
            stacklevel=2,
        )
    return m


def capture_length(folder: PathLike) -> int:
    """Number of complete frames in a capture session (reads only its manifest)."""
    return len(read_capture_manifest(folder, warn=False))


def _verified(folder: Path, m: CaptureManifest, i: int, rel: str) -> Path:
    """``folder / rel`` after checking it against frame ``i``'s checksum in the manifest."""
    p = folder / rel
    want = m.frames[i].get("files", {}).get(rel)
    if want is None:  # format 1: no checksums
        return p
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise DataFormatError(
            f"{p}: frame {i} of {m.path} lists it but it cannot be read ({exc.strerror}). "
            "Fix: restore it from a copy of the session"
        ) from exc
    got = hashlib.sha256(data).hexdigest()
    if len(data) != want["bytes"] or got != want["sha256"]:
        raise DataFormatError(
            f"{p}: {len(data)} bytes with SHA-256 {got[:16]}..., but frame {i} of {m.path} "
            f"wrote {want['bytes']} bytes with SHA-256 {want['sha256'][:16]}...: the file "
            "was changed or damaged after the capture. Fix: restore it from a copy of the "
            f"session (the {i} frames before it are intact)"
        )
    return p


def read_capture(folder: PathLike, *, verify: bool = True) -> Iterator[Frame]:
    """Yield the frames of a capture session written by :class:`CaptureWriter`.

    Each image file is checked against the SHA-256 and size in the manifest (``verify``);
    a torn last record gives a :class:`LabkitWarning` and the complete frames before it.
    Format-1 sessions (``manifest.json``, no checksums) are read as before.

    Raises
    ------
    DataFormatError
        An image file does not match its checksum, or cannot be read (names the file).
    """
    folder = Path(folder)
    m = read_capture_manifest(folder)
    for i, entry in enumerate(m.frames):
        try:
            frame = _capture_frame(folder, m, i, entry, verify)
        except LabkitError:
            raise
        except (KeyError, TypeError, ValueError, IndexError, AttributeError, OverflowError) as exc:
            raise DataFormatError(
                f"{m.path}: frame {i} is not a valid record ({type(exc).__name__}: {exc}). "
                f"Fix: restore the manifest from a copy of the session (the {i} frames "
                "before it are intact)"
            ) from exc
        yield frame


def _capture_frame(
    folder: Path, m: CaptureManifest, i: int, entry: dict[str, Any], verify: bool
) -> Frame:
    """Frame ``i`` of a capture session (its images read, checked against the manifest)."""

    def path(rel: str) -> Path:
        if not isinstance(rel, str):
            raise TypeError(f"file name {rel!r} is not a string")
        return _verified(folder, m, i, rel) if verify else folder / rel

    depth = read_depth(path(entry["depth"]), m.depth_scale, check_plausible=False)
    rgb = read_color(path(entry["color"])) if "color" in entry else None
    timestamp = float(entry["timestamp"])
    T = np.asarray(entry["T_world_cam"], dtype=np.float64)
    if not np.isfinite(timestamp) or T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"timestamp {timestamp!r} and T_world_cam {T.shape} must be finite")
    meta = entry.get("meta", {})
    if not isinstance(meta, dict):
        raise TypeError(f"meta is a {type(meta).__name__}, not an object")
    intr = Intrinsics.from_dict(entry["intrinsics"])
    if not np.all(np.isfinite(intr.dist)):
        raise ValueError(f"the intrinsics' distortion {list(intr.dist)} is not finite")
    return Frame(
        rgb=rgb,
        depth=depth,
        intrinsics=intr,
        T_world_cam=T,
        timestamp=timestamp,
        meta=meta,
    )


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


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _encode_png(img: np.ndarray, what: Path) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise DataFormatError(f"{what}: OpenCV could not encode this image as PNG")
    return buf.tobytes()


def _lock_holder(fd: int) -> str:
    try:
        info = json.loads(os.pread(fd, 4096, 0) or b"{}")
        return f"PID {info['pid']} on host {info['host']}"
    except (OSError, ValueError, KeyError, TypeError):
        return "PID unknown (the holder has not written it yet)"


def _take_lock(folder: Path) -> int:
    """Open and ``flock`` ``folder / LOCK_FILE`` (exclusive, non-blocking); the open fd."""
    path = folder / LOCK_FILE
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        err = CaptureWriteError(f"{path}: cannot create the capture lock ({exc.strerror})")
        err.errno, err.path = exc.errno, path
        raise err from exc
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = _lock_holder(fd)
        os.close(fd)
        raise ConfigError(
            f"{folder}: another CaptureWriter is writing this capture session ({holder}, "
            f"lock {path}). Fix: close that writer or stop that process, or capture into "
            "another folder"
        ) from None
    except OSError as exc:
        os.close(fd)
        err = CaptureWriteError(f"{path}: cannot lock the capture ({exc.strerror})")
        err.errno, err.path = exc.errno, path
        raise err from exc
    info = {"pid": os.getpid(), "host": socket.gethostname()}
    os.ftruncate(fd, 0)
    os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
    return fd


class CaptureWriter:
    """Write a capture session to a folder, one file per frame, as frames arrive.

    Layout: ``color/NNNNNN.png``, ``depth/NNNNNN.png`` (uint16, ``depth_scale`` per metre) and
    ``manifest.jsonl``: a header line (``format``, ``depth_scale``, ``meta``), then one JSON
    line per frame (its files with their SHA-256 and size, intrinsics, pose, timestamp, meta).
    Adding a frame writes and fsyncs its images, then appends and fsyncs one manifest line, so
    a kill or a power cut at any point loses no frame that :meth:`add` returned.

    While it is open the writer holds an exclusive lock (``capture.lock``, ``flock``): a
    second writer on the folder, in this or another process, is refused. The kernel drops
    the lock when the process dies, so a killed capture does not block the next.

    Parameters
    ----------
    folder : the session folder (created)
    depth_scale : units per metre of the depth PNGs (default 1000; on resume, the session's)
    meta : the session's meta (JSON-able; on resume it must match the session's, or be None)
    resume : continue an existing session after its last complete frame (a torn last record
        is dropped and the image files of the incomplete frame removed). Without it, a folder
        that already holds a session is refused.

    Use as a context manager or call :meth:`close`.
    """

    def __init__(
        self,
        folder: PathLike,
        *,
        depth_scale: float | None = None,
        meta: dict | None = None,
        resume: bool = False,
    ):
        self.folder = Path(folder)
        self._lock_fd: int | None = None
        self._manifest_fd: int | None = None
        self._offset = 0
        self._n = 0
        self._broken = False
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise self._error(self.folder, exc, "cannot create the capture folder") from exc
        self._lock_fd = _take_lock(self.folder)
        try:
            if is_capture(self.folder):
                if not resume:
                    name = _manifest_file(self.folder).name
                    raise ConfigError(
                        f"{self.folder} already holds a capture ({name}): choose an empty "
                        "folder, or pass resume=True to continue it"
                    )
                self._resume(depth_scale, meta)
            else:
                self._create(1000.0 if depth_scale is None else float(depth_scale), meta)
        except BaseException:
            self.close()
            raise

    @property
    def manifest_path(self) -> Path:
        return self.folder / MANIFEST_LINES

    def _create(self, depth_scale: float, meta: dict | None) -> None:
        if not depth_scale > 0:
            raise ConfigError(f"depth_scale={depth_scale}: must be > 0 (units per metre)")
        self.depth_scale = depth_scale
        self.meta = _jsonable(meta or {})
        header = {"format": CAPTURE_FORMAT, "depth_scale": depth_scale, "meta": self.meta}
        tmp = self.folder / (MANIFEST_LINES + ".tmp")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            try:
                _write_all(fd, (json.dumps(header) + "\n").encode())
                os.fsync(fd)
            finally:
                os.close(fd)
            os.replace(tmp, self.manifest_path)
            _fsync_dir(self.folder)
            record_output(self.manifest_path)
            self._open_manifest()
        except OSError as exc:
            raise self._error(self.manifest_path, exc, "cannot start the capture") from exc

    def _open_manifest(self) -> None:
        self._manifest_fd = os.open(self.manifest_path, os.O_WRONLY | os.O_APPEND)
        self._offset = os.fstat(self._manifest_fd).st_size

    def _resume(self, depth_scale: float | None, meta: dict | None) -> None:
        mpath = _manifest_file(self.folder)
        if mpath.name != MANIFEST_LINES:
            raise ConfigError(
                f"{mpath}: a labkit-capture/1 session cannot be resumed (no checksums, "
                "rewritten per frame). Fix: capture the rest into a new folder"
            )
        m = _read_manifest_lines(mpath)
        if depth_scale is not None and float(depth_scale) != m.depth_scale:
            raise ConfigError(
                f"depth_scale={depth_scale}: the session in {self.folder} has "
                f"{m.depth_scale:g}. Fix: leave depth_scale out when resuming"
            )
        if meta is not None and json.loads(json.dumps(_jsonable(meta))) != m.meta:
            raise ConfigError(
                f"meta differs from the session's in {mpath} ({m.meta}). Fix: leave meta "
                "out when resuming"
            )
        self.depth_scale, self.meta, self._n = m.depth_scale, m.meta, len(m)
        try:
            self._open_manifest()
            removed = self._drop_incomplete(m)
        except OSError as exc:
            raise self._error(mpath, exc, "cannot repair the capture to resume it") from exc
        if m.dropped or removed:
            warnings.warn(
                f"{mpath}: resuming after frame {len(m) - 1} ({len(m)} complete frames); "
                f"{m.dropped or 'no torn record'}, dropped; {removed} image files of an "
                "incomplete frame removed",
                LabkitWarning,
                stacklevel=3,
            )

    def _drop_incomplete(self, m: CaptureManifest) -> int:
        """Truncate a torn tail of the manifest and remove images of frames past the last."""
        if self._offset > m.complete_bytes:
            os.ftruncate(self._manifest_fd, m.complete_bytes)
            os.fsync(self._manifest_fd)
            self._offset = m.complete_bytes
        removed = 0
        for sub in ("depth", "color"):
            d = self.folder / sub
            if not d.is_dir():
                continue
            for f in d.iterdir():
                if f.stem.isdigit() and int(f.stem) >= len(m):
                    f.unlink()
                    removed += 1
            if removed:
                _fsync_dir(d)
        return removed

    def __enter__(self) -> CaptureWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __len__(self) -> int:
        return self._n

    def add(self, frame: Frame, **extra: Any) -> None:
        """Write ``frame`` (and ``extra`` into its meta); durable on disk when this returns.

        Raises
        ------
        CaptureWriteError
            The disk is full or another OS error stopped the write (names the path; the
            frames before it stay readable).
        """
        if self._manifest_fd is None:
            raise ConfigError(f"{self.folder}: this CaptureWriter is closed")
        if self._broken:
            raise ConfigError(
                f"{self.manifest_path}: an earlier write error left it unrepaired. Fix: "
                f"reopen with CaptureWriter({str(self.folder)!r}, resume=True)"
            )
        import cv2

        i, name = self._n, f"{self._n:06d}.png"
        raw = _depth_raw(frame.depth, self.depth_scale)
        blobs = [("depth", _encode_png(raw, self.folder / "depth" / name))]
        if frame.rgb is not None:
            rgb = np.asarray(frame.rgb)
            if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
                raise ConfigError(f"rgb is {rgb.dtype} {rgb.shape}: expected uint8 (H, W, 3)")
            bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
            blobs.append(("color", _encode_png(bgr, self.folder / "color" / name)))
        entry: dict[str, Any] = {"index": i}
        files: dict[str, dict[str, Any]] = {}
        for key, data in blobs:
            rel = f"{key}/{name}"
            self._write_file(rel, data)
            entry[key] = rel
            files[rel] = {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}
        entry |= {
            "intrinsics": frame.intrinsics.to_dict(),
            "T_world_cam": np.asarray(frame.T_world_cam).tolist(),
            "timestamp": float(frame.timestamp),
            "meta": _jsonable(frame.meta | extra),
            "files": files,
        }
        self._append((json.dumps(entry, separators=(",", ":")) + "\n").encode())
        self._n += 1

    def _write_file(self, rel: str, data: bytes) -> None:
        path = self.folder / rel
        try:
            if not path.parent.is_dir():
                path.parent.mkdir()
                _fsync_dir(self.folder)
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            try:
                _write_all(fd, data)
                os.fsync(fd)
            finally:
                os.close(fd)
            _fsync_dir(path.parent)
        except OSError as exc:
            raise self._error(path, exc) from exc
        record_output(path)  # a frame is listed in the manifest only after this

    def _append(self, line: bytes) -> None:
        fd = self._manifest_fd
        try:
            _write_all(fd, line)
            os.fsync(fd)
        except OSError as exc:
            try:  # a partial line would glue itself to the next frame's: cut it off
                os.ftruncate(fd, self._offset)
                os.fsync(fd)
            except OSError:
                self._broken = True
            raise self._error(self.manifest_path, exc) from exc
        self._offset += len(line)

    def _error(self, path: Path, exc: OSError, doing: str | None = None) -> CaptureWriteError:
        what = "the disk is full" if exc.errno == errno.ENOSPC else (exc.strerror or str(exc))
        if doing is None:
            doing = f"could not write frame {self._n} of the capture"
            safe = (
                f"The {self._n} frames before it are safe in {self.folder} (read_capture "
                "reads them). Fix: free space or fix the device, then continue with "
                f"CaptureWriter({str(self.folder)!r}, resume=True)"
            )
        else:
            safe = "Fix: free space, fix the permissions or the device, or use another folder"
        err = CaptureWriteError(f"{path}: {doing}: {what}. {safe}")
        err.errno, err.path = exc.errno, path
        return err

    def close(self) -> None:
        """Close the manifest and release the lock (every frame added is already durable)."""
        fd, self._manifest_fd = self._manifest_fd, None
        if fd is not None:
            os.close(fd)
        lock, self._lock_fd = self._lock_fd, None
        if lock is not None:
            with contextlib.suppress(OSError):
                os.ftruncate(lock, 0)
            os.close(lock)  # releases the flock

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.close()
