"""Camera calibration files: calibration.npz, Open3D camera JSON, 3x3 K text."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from labkit.atomic import atomic_path, atomic_write_text
from labkit.camera import Intrinsics
from labkit.errors import (
    ConfigError,
    DataFormatError,
)
from labkit.io._common import PathLike, _need_file, _read_text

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
