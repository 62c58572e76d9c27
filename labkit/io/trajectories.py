"""Trajectories: TUM text and Redwood .log."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from labkit.atomic import atomic_write_text
from labkit.errors import (
    ConfigError,
    DataFormatError,
)
from labkit.io._common import PathLike, _need_file, _read_text
from labkit.poses import orthonormalize_poses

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
    rotation with a :class:`LabkitWarning` (:func:`labkit.poses.orthonormalize_poses`).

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
