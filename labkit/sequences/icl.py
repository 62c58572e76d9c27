"""ICL-NUIM: the left-handed camera converted."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from labkit.camera import Intrinsics, left_handed_to_opencv
from labkit.errors import DataFormatError
from labkit.sequences._base import (
    DEFAULT_DEPTH_SCALES,
    ICL_K,
    NOMINAL_FPS,
    _floats,
    _Item,
    _Layout,
    _rows,
)

# --------------------------------------------------------------------------------------------
# ICL-NUIM
# --------------------------------------------------------------------------------------------


def _icl_poses(pose_file: Path) -> np.ndarray:
    """``pose.txt`` (``tx ty tz qx qy qz qw``, optionally a leading timestamp) -> (N, 4, 4)."""
    from scipy.spatial.transform import Rotation

    rows = []
    for lineno, f in _rows(pose_file):
        if len(f) not in (7, 8):
            raise DataFormatError(
                f"{pose_file}:{lineno}: an ICL-NUIM pose line is 'tx ty tz qx qy qz qw' "
                f"(optionally after a timestamp), got {len(f)} fields"
            )
        v = _floats(pose_file, lineno, f[-7:], "the pose")
        if np.linalg.norm(v[3:]) < 1e-9:
            raise DataFormatError(f"{pose_file}:{lineno}: zero quaternion")
        rows.append(v)
    a = np.asarray(rows, dtype=np.float64).reshape(-1, 7)
    poses = np.tile(np.eye(4), (len(a), 1, 1))
    poses[:, :3, :3] = Rotation.from_quat(a[:, 3:7]).as_matrix()
    poses[:, :3, 3] = a[:, :3]
    return poses


def _read_icl(folder: Path) -> _Layout:
    depths = sorted((int(f.stem), f) for f in (folder / "depth").glob("*.png") if f.stem.isdigit())
    if not depths:
        raise DataFormatError(f"{folder / 'depth'}: no numbered depth PNGs (1.png, 2.png, ...)")
    items = []
    for n, d in depths:
        c = folder / "color" / d.name
        items.append(_Item(d.stem, d, c if c.is_file() else None, n / NOMINAL_FPS))
    pose_file = folder / "pose.txt"
    poses = _icl_poses(pose_file)
    if len(poses) != len(items):
        raise DataFormatError(
            f"{pose_file}: {len(poses)} poses for {len(items)} depth images in "
            f"{folder / 'depth'}. Fix: one line per frame, in frame order"
        )
    _, poses_rh = left_handed_to_opencv(ICL_K, poses, 640, 480)

    def intrinsics(w: int, h: int) -> Intrinsics:
        return left_handed_to_opencv(ICL_K, np.eye(4)[None], w, h)[0]

    return _Layout(
        "icl-nuim",
        folder,
        items,
        DEFAULT_DEPTH_SCALES["icl-nuim"],
        intrinsics,
        ground_truth=poses_rh,
        gt_valid=np.ones(len(items), dtype=bool),
        registration_reason="ICL-NUIM renders colour and depth from one camera",
        notes=["left-handed camera (fy = -480) converted: fy > 0, poses mirrored F T F"],
    )
