"""TUM RGB-D: association, interpolated ground truth, the fr1-fr3 intrinsics."""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path

import numpy as np

from labkit import io
from labkit.camera import Intrinsics
from labkit.errors import DataFormatError
from labkit.sequences._base import (
    _TUM_ASSOC,
    DEFAULT_DEPTH_SCALES,
    GT_MAX_GAP_S,
    TUM_INTRINSICS,
    TUM_MAX_DT_S,
    _floats,
    _Item,
    _Layout,
    _require_listed,
    _rows,
    log,
)

# --------------------------------------------------------------------------------------------
# TUM RGB-D
# --------------------------------------------------------------------------------------------


def _tum_list(path: Path) -> list[tuple[float, Path, int]]:
    out = []
    for lineno, f in _rows(path):
        if len(f) < 2:
            raise DataFormatError(
                f"{path}:{lineno}: expected 'timestamp path', got {len(f)} field(s)"
            )
        t = _floats(path, lineno, f[:1], "the timestamp")[0]
        out.append((t, path.parent / f[1], lineno))
    return out


def _kind(rel: str) -> str | None:
    head = rel.replace("\\", "/").split("/")[0].lower()
    if "depth" in head:
        return "depth"
    if any(k in head for k in ("rgb", "color", "colour", "image")):
        return "rgb"
    return None


def _tum_association(path: Path) -> list[tuple[float, Path, Path, int]]:
    """``(t_depth, depth, rgb, line)`` of an association file, either column order."""
    out = []
    for lineno, f in _rows(path):
        if len(f) < 4:
            raise DataFormatError(
                f"{path}:{lineno}: an association line is 't_rgb rgb_path t_depth depth_path' "
                f"(or depth first), got {len(f)} fields"
            )
        kinds = (_kind(f[1]), _kind(f[3]))
        if kinds == ("rgb", "depth"):
            t, d, c = f[2], f[3], f[1]
        elif kinds == ("depth", "rgb"):
            t, d, c = f[0], f[1], f[3]
        else:
            raise DataFormatError(
                f"{path}:{lineno}: cannot tell the depth path from the colour path in "
                f"{f[1]!r} and {f[3]!r} (expected them under depth/ and rgb/). Fix: write the "
                "association as 't_rgb rgb/x.png t_depth depth/y.png'"
            )
        tt = _floats(path, lineno, [t], "the timestamp")[0]
        out.append((tt, path.parent / d, path.parent / c, lineno))
    return out


def _associate(t_a: np.ndarray, t_b: np.ndarray, max_dt: float) -> list[tuple[int, int]]:
    """One-to-one pairs ``(i, j)`` with ``|t_a[i] - t_b[j]| < max_dt``, closest first
    (the rule of TUM's ``associate.py``), sorted by ``i``."""
    order = np.argsort(t_b, kind="stable")
    tb = t_b[order]
    lo = np.searchsorted(tb, t_a - max_dt, "left")
    hi = np.searchsorted(tb, t_a + max_dt, "right")
    cand = []
    for i, (a, b) in enumerate(zip(lo, hi, strict=True)):
        for k in range(a, b):
            d = abs(t_a[i] - tb[k])
            if d < max_dt:
                cand.append((d, i, int(order[k])))
    cand.sort()
    used_a: set[int] = set()
    used_b: set[int] = set()
    pairs = []
    for _, i, j in cand:
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            pairs.append((i, j))
    return sorted(pairs)


def _interpolate_poses(
    t: np.ndarray, t_gt: np.ndarray, T_gt: np.ndarray, max_gap: float = GT_MAX_GAP_S
) -> tuple[np.ndarray, np.ndarray]:
    """Ground truth at times ``t``: linear translation, SLERP rotation.

    Returns ``(poses (N, 4, 4) NaN where invalid, valid (N,) bool)``; a time is valid inside
    the ground truth's span with a sample within ``max_gap`` seconds.
    """
    from scipy.spatial.transform import Rotation, Slerp

    order = np.argsort(t_gt, kind="stable")
    t_gt, T_gt = t_gt[order], T_gt[order]
    keep = np.concatenate([[True], np.diff(t_gt) > 0])
    t_gt, T_gt = t_gt[keep], T_gt[keep]
    idx = np.clip(np.searchsorted(t_gt, t), 1, max(len(t_gt) - 1, 1))
    near = np.minimum(np.abs(t - t_gt[idx - 1]), np.abs(t - t_gt[np.minimum(idx, len(t_gt) - 1)]))
    valid = (t >= t_gt[0]) & (t <= t_gt[-1]) & (near <= max_gap)
    out = np.full((len(t), 4, 4), np.nan)
    if not valid.any():
        return out, valid
    tv = t[valid]
    P = np.tile(np.eye(4), (len(tv), 1, 1))
    if len(t_gt) == 1:
        P[:] = T_gt[0]
    else:
        P[:, :3, :3] = Slerp(t_gt, Rotation.from_matrix(T_gt[:, :3, :3]))(tv).as_matrix()
        for k in range(3):
            P[:, k, 3] = np.interp(tv, t_gt, T_gt[:, k, 3])
    out[valid] = P
    return out, valid


def _tum_pairs(folder: Path, assoc: Path | None, notes: list[str]):
    """``(t_depth, depth, rgb or None, listing, line)`` per frame, in time order."""
    if assoc is not None:
        return [(t, d, c, assoc, ln) for t, d, c, ln in _tum_association(assoc)]
    depth_txt = folder / "depth.txt"
    depths = _tum_list(depth_txt)
    rgb_txt = folder / "rgb.txt"
    if not rgb_txt.is_file():
        notes.append("no rgb.txt: depth only")
        return [(t, d, None, depth_txt, ln) for t, d, ln in depths]
    rgbs = _tum_list(rgb_txt)
    pairs = _associate(
        np.array([t for t, _, _ in depths]), np.array([t for t, _, _ in rgbs]), TUM_MAX_DT_S
    )
    dropped = len(depths) - len(pairs)
    if dropped:
        msg = (
            f"{dropped} of {len(depths)} depth frames have no colour frame within "
            f"{TUM_MAX_DT_S} s in rgb.txt and were dropped"
        )
        notes.append(msg)
        log.warning("%s: %s", folder, msg)
    return [(depths[i][0], depths[i][1], rgbs[j][1], depth_txt, depths[i][2]) for i, j in pairs]


def _fixed(intr: Intrinsics) -> Callable[[int, int], Intrinsics]:
    return lambda w, h: intr


def _tum_intrinsics(folder: Path) -> tuple[Callable[[int, int], Intrinsics] | None, str]:
    calib = folder / "calibration.npz"
    if calib.is_file():
        return (lambda w, h: io.load_calibration(calib)), str(calib)

    for part in (folder.name, folder.parent.name):
        m = re.search(r"(?:freiburg|fr)([123])(?!\d)", part.lower())
        if m:
            key = f"fr{m.group(1)}"
            return _fixed(TUM_INTRINSICS[key]), f"TUM {key} defaults (folder name)"
    return None, "no calibration.npz, and no fr1/fr2/fr3 in the folder name"


def _read_tum(path: Path) -> _Layout:
    folder, assoc = (path.parent, path) if path.is_file() else (path, None)
    if assoc is None:
        assoc = next((folder / n for n in _TUM_ASSOC if (folder / n).is_file()), None)
    notes: list[str] = []
    rows = sorted(_tum_pairs(folder, assoc, notes), key=lambda r: r[0])
    listed = [(d, lst, ln) for _, d, _, lst, ln in rows]
    listed += [(c, lst, ln) for _, _, c, lst, ln in rows if c is not None]
    _require_listed(listed)
    items = [_Item(d.stem, d, c, t) for t, d, c, _, _ in rows]
    gt = valid = None
    gt_file = folder / "groundtruth.txt"
    if gt_file.is_file() and items:
        t_gt, T_gt = io.read_tum_trajectory(gt_file)
        gt, valid = _interpolate_poses(np.array([it.timestamp for it in items]), t_gt, T_gt)
        if not valid.all():
            notes.append(
                f"{int((~valid).sum())} of {len(items)} frames lie outside groundtruth.txt's "
                f"coverage (no sample within {GT_MAX_GAP_S} s): no ground truth for them"
            )
    intr, hint = _tum_intrinsics(folder)
    if intr is not None:
        notes.append(f"intrinsics: {hint}")
    return _Layout(
        "tum",
        folder,
        items,
        DEFAULT_DEPTH_SCALES["tum"],
        intr,
        intrinsics_hint=hint,
        ground_truth=gt,
        gt_valid=valid,
        registration_reason="TUM depth is registered to colour by the benchmark",
        notes=notes,
    )
