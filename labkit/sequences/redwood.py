"""Redwood: color/, depth/, rgbd.match, trajectory.log."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np

from labkit import io
from labkit.camera import Intrinsics
from labkit.errors import DataFormatError, LabkitWarning
from labkit.poses import orthonormalize_poses
from labkit.sequences._base import (
    DEFAULT_DEPTH_SCALES,
    NOMINAL_FPS,
    PRIMESENSE,
    _Item,
    _Layout,
    _number,
    _require_listed,
    _rows,
)

# --------------------------------------------------------------------------------------------
# Redwood
# --------------------------------------------------------------------------------------------


def _rgbd_match(match: Path) -> list[tuple[Path, Path, int]]:
    out = []
    for lineno, f in _rows(match):
        if len(f) < 2:
            raise DataFormatError(f"{match}:{lineno}: expected 'depth/x.png color/y.jpg'")
        out.append((match.parent / f[0], match.parent / f[1], lineno))
    for key, what in ((0, "depth"), (1, "colour")):
        nums = [_number(r[key].stem) for r in out]
        if None in nums:
            continue
        for a, b, r in zip(nums, nums[1:], out[1:], strict=False):
            if b <= a:
                raise DataFormatError(
                    f"{match}:{r[2]}: {what} file {r[key].name} does not follow the previous "
                    f"line's (numbers must increase). Fix: sort rgbd.match by frame"
                )
    _require_listed([(d, match, ln) for d, _, ln in out] + [(c, match, ln) for _, c, ln in out])
    return out


def _pair_by_number(folder: Path, notes: list[str]) -> list[tuple[Path, Path | None, int]]:
    def numbered(sub: str, exts: tuple[str, ...]) -> dict[int, Path]:
        d = folder / sub
        files = sorted(d.iterdir()) if d.is_dir() else []
        return {
            n: f for f in files if f.suffix.lower() in exts and (n := _number(f.stem)) is not None
        }

    depths = numbered("depth", (".png",))
    colors = numbered("color", (".jpg", ".jpeg", ".png"))
    if not depths:
        raise DataFormatError(f"{folder / 'depth'}: no numbered depth PNGs")
    unmatched = sorted(set(depths) - set(colors))
    if colors and unmatched:
        notes.append(f"{len(unmatched)} depth images have no colour image of the same number")
    return [(depths[n], colors.get(n), 0) for n in sorted(depths)]


def _redwood_intrinsics(folder: Path, notes: list[str]) -> Callable[[int, int], Intrinsics]:
    cams = sorted(folder.glob("camera*.json"))

    def load(w: int, h: int) -> Intrinsics:
        if len(cams) == 1:
            return io.read_open3d_intrinsics(cams[0])
        if len(cams) > 1:
            raise DataFormatError(
                f"{folder}: several camera JSON files ({', '.join(c.name for c in cams)}). "
                "Fix: give --intrinsics FILE (intrinsics= in Python) with the right one"
            )
        warnings.warn(
            f"{folder}: no camera*.json; using the PrimeSense default (fx=fy=525, cx=319.5, "
            "cy=239.5). Pass intrinsics= if this is another camera",
            LabkitWarning,
            stacklevel=4,
        )
        notes.append("intrinsics: PrimeSense default (no camera*.json)")
        return PRIMESENSE

    return load


def _read_redwood(folder: Path) -> _Layout:
    notes: list[str] = []
    match = folder / "rgbd.match"
    pairs = _rgbd_match(match) if match.is_file() else _pair_by_number(folder, notes)
    items = []
    for i, (d, c, _) in enumerate(pairs):
        n = _number(d.stem)
        items.append(_Item(d.stem, d, c, (i if n is None else n) / NOMINAL_FPS))
    gt = valid = None
    traj = folder / "trajectory.log"
    if traj.is_file():
        _, poses = io.read_redwood_log(traj)
        if len(poses) != len(items):
            raise DataFormatError(
                f"{traj}: {len(poses)} poses for {len(items)} frames"
                f"{' in ' + str(match) if match.is_file() else ''}. Fix: one pose per frame, "
                "in frame order"
            )
        gt = orthonormalize_poses(poses, name=str(traj))
        valid = np.ones(len(items), dtype=bool)
    return _Layout(
        "redwood",
        folder,
        items,
        DEFAULT_DEPTH_SCALES["redwood"],
        _redwood_intrinsics(folder, notes),
        ground_truth=gt,
        gt_valid=valid,
        registration_reason="Redwood colour and depth share the depth grid",
        notes=notes,
    )
