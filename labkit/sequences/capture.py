"""labkit capture sessions."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from labkit import io
from labkit.camera import Intrinsics
from labkit.errors import ConfigError, DataFormatError
from labkit.poses import orthonormalize_poses
from labkit.sequences._base import _Item, _Layout, _require_listed

# --------------------------------------------------------------------------------------------
# labkit captures
# --------------------------------------------------------------------------------------------


def _read_capture(folder: Path) -> _Layout:
    manifest = io.read_capture_manifest(folder)  # warns (and stops) at a torn record
    mpath, scale, entries = manifest.path, manifest.depth_scale, manifest.frames
    all_gt = bool((manifest.meta or {}).get("poses_are_ground_truth", False))
    items, intrs, metas, poses, truths = [], [], [], [], []
    for i, e in enumerate(entries):
        try:
            d = folder / e["depth"]
            c = folder / e["color"] if "color" in e else None
            intrs.append(Intrinsics.from_dict(e["intrinsics"]))
            poses.append(np.asarray(e["T_world_cam"], dtype=np.float64))
            meta = dict(e.get("meta", {}))
            true = meta.get("T_world_cam_true")
            truths.append(None if true is None else np.asarray(true, dtype=np.float64))
            items.append(_Item(d.stem, d, c, float(e["timestamp"])))
        except (KeyError, TypeError, ValueError, ConfigError) as exc:
            raise DataFormatError(f"{mpath}: frame {i} is broken ({exc!r})") from exc
        metas.append(meta)
    _require_listed(
        [(it.depth_file, mpath, 0) for it in items]
        + [(it.color_file, mpath, 0) for it in items if it.color_file is not None]
    )
    n = len(items)
    poses_a = orthonormalize_poses(np.reshape(poses, (n, 4, 4)), name=f"{mpath} T_world_cam")
    gt = np.full((n, 4, 4), np.nan)
    valid = np.zeros(n, dtype=bool)
    if all_gt:
        gt[:], valid[:] = poses_a, True
    have = [k for k, t in enumerate(truths) if t is not None]
    if have:
        gt[have] = orthonormalize_poses(
            np.stack([truths[k] for k in have]), name=f"{mpath} T_world_cam_true"
        )
        valid[have] = True
    return _Layout(
        "capture",
        folder,
        items,
        scale,
        lambda w, h: intrs[0],
        ground_truth=gt,
        gt_valid=valid,
        poses=poses_a,
        registration_reason="labkit captures store colour on the depth grid",
        frame_intrinsics=intrs,
        frame_meta=metas,
    )
