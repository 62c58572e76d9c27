"""3DMatch / 7-Scenes / tsdf-fusion frames."""

from __future__ import annotations

import functools
from collections.abc import Callable
from pathlib import Path

import numpy as np

from labkit import io
from labkit.camera import Intrinsics
from labkit.errors import DataFormatError
from labkit.poses import orthonormalize_poses
from labkit.sequences._base import (
    _FRAME_RE,
    _K_FILES,
    DEFAULT_DEPTH_SCALES,
    FORMAT_NEEDS,
    NOMINAL_FPS,
    _Item,
    _Layout,
    _read_pose_txt,
)

# --------------------------------------------------------------------------------------------
# 3DMatch / 7-Scenes / tsdf-fusion frames
# --------------------------------------------------------------------------------------------


def _frames_intrinsics(folder: Path) -> tuple[Callable[[int, int], Intrinsics] | None, str]:
    for d in (folder, folder.parent):
        for name in _K_FILES:
            k = d / name
            if k.is_file():
                return functools.partial(io.read_k_matrix, k), str(k)
    hint = f"no {' or '.join(_K_FILES)} in {folder} or its parent"
    if _is_7scenes(folder):
        hint += "; 7-Scenes documents fx=fy=585, cx=320, cy=240 for its depth camera"
    return None, hint


def _is_7scenes(folder: Path) -> bool:
    s = str(folder.resolve()).lower()
    names = ("7-scenes", "7scenes", "7_scenes", "sevenscenes", "seven-scenes", "seven_scenes")
    return any(n in s for n in names)


def _7scenes_packaging(first: _Item) -> bool:
    """7-Scenes as 3DMatch / tsdf-fusion package it, whatever the folder is called: JPEG
    colour beside 16-bit depth that marks "no depth" with 65535 (a Kinect frame always has
    some). Decided on the folder's first frame, so a slice of a recording gets the same
    answer as the whole of it."""
    import cv2

    if first.color_file is None or first.color_file.suffix.lower() not in (".jpg", ".jpeg"):
        return False
    raw = cv2.imread(str(first.depth_file), cv2.IMREAD_UNCHANGED)
    return raw is not None and raw.dtype == np.uint16 and bool(np.any(raw == 65535))


def _frames_poses(items: list[_Item], folder: Path, notes: list[str]):
    files = [folder / f"{it.name}.pose.txt" for it in items]
    have = np.array([f.is_file() for f in files])
    if not have.any():
        return None, None
    gt = np.full((len(items), 4, 4), np.nan)
    for k in np.flatnonzero(have):
        gt[k] = _read_pose_txt(files[k])
    labels = [f.name for f, h in zip(files, have, strict=True) if h]
    gt[have] = orthonormalize_poses(gt[have], name=str(folder), labels=labels)
    if not have.all():
        notes.append(f"{int((~have).sum())} of {len(items)} frames have no .pose.txt")
    return gt, have


def _read_frames(folder: Path) -> _Layout:
    found = []
    for f in folder.glob("frame-*.depth.png"):
        m = _FRAME_RE.match(f.name)
        if m:
            found.append((int(m.group(2)), m.group(1), f))
    if not found:
        raise DataFormatError(
            f"{folder}: no frame-XXXXXX.depth.png files ({FORMAT_NEEDS['frames']})"
        )
    items = []
    for number, stem, depth in sorted(found):
        colors = [folder / f"{stem}.color{e}" for e in (".png", ".jpg")]
        color = next((c for c in colors if c.is_file()), None)
        items.append(_Item(stem, depth, color, number / NOMINAL_FPS))
    notes: list[str] = []
    gt, valid = _frames_poses(items, folder, notes)
    intr, hint = _frames_intrinsics(folder)
    seven = _is_7scenes(folder) or _7scenes_packaging(items[0])
    return _Layout(
        "frames",
        folder,
        items,
        DEFAULT_DEPTH_SCALES["frames"],
        intr,
        intrinsics_hint=hint,
        ground_truth=gt,
        gt_valid=valid,
        registered=not seven,
        registration_reason=(
            "7-Scenes (by its name, or JPEG colour beside depth with 65535 = no depth): colour "
            "and depth come from two uncalibrated cameras"
            if seven
            # The edge-alignment detector (check_color_registration) is not reliable on real
            # frames: on shelf_bin, registered to about 2 px by inspection, it reports 3-7 px
            # or no clear peak; on the rs.align'ed D435 bag it reports 12 px. So it is not the
            # default; equal sizes are taken as registered.
            else "assumed from equal sizes; measure with check_color_registration"
        ),
        invalid_values=(65535,),
        notes=notes,
    )
