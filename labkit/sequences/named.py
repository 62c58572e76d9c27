"""The frames of the named datasets (:mod:`labkit.datasets` finds their folders).

Each loader resolves its dataset from the data roots (or Open3D's downloader where
:mod:`labkit.datasets` allows it) and returns labkit :class:`~labkit.camera.Frame` objects,
or a :class:`~labkit.sequences.Sequence` for the layouts :func:`open_sequence` reads.
"""

from __future__ import annotations

from pathlib import Path

from labkit import io
from labkit.camera import Frame, Intrinsics
from labkit.datasets import _need, _not_found, _open3d_dataset, find, require
from labkit.errors import DataFormatError, DatasetNotFoundError
from labkit.sequences._base import TUM_INTRINSICS
from labkit.sequences.opening import open_sequence

__all__ = [
    "tum_frame",
    "redwood_frames",
    "icl_nuim_frames",
    "pcl_kinect_frames",
    "shelf_bin_sequence",
]

def tum_frame(sequence: str = "fr3_long_office", index: int = 1) -> Frame:
    """A TUM RGB-D frame (Kinect v1, depth 5000 per metre) with its sequence's intrinsics.

    ``sequence``: ``fr3_long_office`` or ``fr2_desk`` (``index`` 1 or 2) in a data root.
    Without a data root, Open3D's sample TUM image is used (``fr3_long_office`` only).
    """
    folder = find("tum_rgbd")
    intr = TUM_INTRINSICS[sequence[:3]]
    if folder is not None:
        stem = sequence if sequence.startswith("fr3") else f"{sequence}_{index}"
        color, depth = folder / f"{stem}_color.png", folder / f"{stem}_depth.png"
        _need(depth, "tum_rgbd")
        _need(color, "tum_rgbd")
    else:
        if sequence != "fr3_long_office":
            raise _not_found("tum_rgbd")
        ds = _open3d_dataset("tum_rgbd")
        color, depth = Path(ds.color_path), Path(ds.depth_path)
    return Frame(
        rgb=io.read_color(color),
        depth=io.read_depth(depth, io.DEPTH_SCALES["tum"]),
        intrinsics=intr,
        meta={"dataset": "tum_rgbd", "sequence": sequence, "file": str(depth)},
    )


def redwood_frames() -> list[Frame]:
    """The five synthetic Redwood frames placed with their ground-truth ``trajectory.log``.

    Raises
    ------
    DatasetNotFoundError
        A file of the dataset (intrinsics, ``rgbd.match``, trajectory, a frame) is missing.
    DataFormatError
        ``rgbd.match`` pairs a depth and a colour image of different frame numbers, or its
        frames are not in increasing order.
    """
    name = "redwood_synthetic"
    folder = find(name)
    if folder is not None:
        intr = io.read_open3d_intrinsics(_need(folder / "camera_primesense.json", name))
        pairs = _redwood_pairs(_need(folder / "rgbd.match", name))
        traj = _need(folder / "trajectory.log", name)
        for d, c in pairs:
            _need(d, name)
            _need(c, name)
    else:
        ds = _open3d_dataset("redwood_synthetic")
        intr = io.read_open3d_intrinsics(ds.camera_intrinsic_path)
        pairs = list(zip(map(Path, ds.depth_paths), map(Path, ds.color_paths), strict=True))
        traj = Path(ds.trajectory_log_path)
    _, poses = io.read_redwood_log(traj)
    if len(poses) != len(pairs):
        raise DatasetNotFoundError(f"{traj}: {len(poses)} poses for {len(pairs)} frames")
    return [
        Frame(
            rgb=io.read_color(c),
            depth=io.read_depth(d, io.DEPTH_SCALES["redwood"]),
            intrinsics=intr,
            T_world_cam=T,
            timestamp=float(i),
            meta={"dataset": "redwood_synthetic", "file": str(d)},
        )
        for i, ((d, c), T) in enumerate(zip(pairs, poses, strict=True))
    ]


def _redwood_pairs(match: Path) -> list[tuple[Path, Path]]:
    """``(depth, colour)`` paths of ``rgbd.match``, checked: same frame number, increasing."""
    import re

    pairs, prev = [], None
    for lineno, line in enumerate(match.read_text().splitlines(), 1):
        words = line.split()
        if not words:
            continue
        if len(words) < 2:
            raise DataFormatError(f"{match}:{lineno}: expected 'depth/N.png color/N.jpg'")
        d, c = words[:2]
        nd, nc = (re.findall(r"\d+", Path(w).stem) for w in (d, c))
        if nd and nc and nd[-1] != nc[-1]:
            raise DataFormatError(
                f"{match}:{lineno}: pairs depth {d} with colour {c}, another frame. Fix: "
                "restore rgbd.match (one 'depth/N.png color/N.jpg' line per frame)"
            )
        if nd and prev is not None and int(nd[-1]) <= prev:
            raise DataFormatError(
                f"{match}:{lineno}: frame {d} comes after frame {prev}; the lines must be in "
                "increasing frame order (they pair with trajectory.log's poses in order)"
            )
        prev = int(nd[-1]) if nd else prev
        pairs.append((match.parent / d, match.parent / c))
    return pairs


def icl_nuim_frames() -> list[Frame]:
    """ICL-NUIM living-room frames, converted to labkit's right-handed OpenCV convention.

    ICL-NUIM renders with POV-Ray (left-handed, ``fy = -480``);
    :func:`labkit.camera.left_handed_to_opencv` mirrors its world in y so that every pose is
    a proper rotation and ``fy`` is positive. A thin wrapper over
    ``labkit.sequences.open_sequence(folder, "icl-nuim")``; each frame's ``T_world_cam`` is
    its ground-truth pose.
    """

    seq = open_sequence(require("icl_nuim"), "icl-nuim")
    frames = list(seq)
    for f in frames:
        f.meta["dataset"] = "icl_nuim"
    return frames


def shelf_bin_sequence(**kw):
    """The tsdf-fusion shelf-bin sequence as a :class:`labkit.sequences.Sequence`.

    50 frames (numbers 15, 17, ..., 113), depth in millimetres, arm poses as ground truth
    (frame 15 = identity), intrinsics from ``intrinsics.K.txt``. Keyword arguments go to
    :func:`labkit.sequences.open_sequence` (``stride``, ``max_frames``, ...).
    """

    return open_sequence(require("shelf_bin"), "frames", **kw)


def pcl_kinect_frames() -> list[Frame]:
    """The three PCL Kinect frames (depth TIFF in millimetres; intrinsics from the XML)."""
    import xml.etree.ElementTree as ET

    folder = require("pcl_kinect")
    frames = []
    if not list((folder / "tiff").glob("*_depth.tiff")):
        raise DatasetNotFoundError(f"{folder / 'tiff'}: no *_depth.tiff frames in pcl_kinect")
    for depth_path in sorted((folder / "tiff").glob("*_depth.tiff")):
        stem = depth_path.name[: -len("_depth.tiff")]
        # the XML holds two top-level elements; ElementTree needs a wrapper
        xml = _need(folder / "pclzf" / f"{stem}.xml", "pcl_kinect")
        rgb = _need(folder / "tiff" / f"{stem}_rgb.tiff", "pcl_kinect")
        text = xml.read_text().split("?>", 1)[-1]
        root = ET.fromstring(f"<r>{text}</r>")
        d = root.find("depth")
        if d is None:
            raise DataFormatError(f"{xml}: no <depth> element with the intrinsics")
        intr = Intrinsics(
            640,
            480,
            float(d.findtext("focal_length_x")),
            float(d.findtext("focal_length_y")),
            float(d.findtext("principal_point_x")),
            float(d.findtext("principal_point_y")),
        )
        scale = 1.0 / float(d.findtext("z_multiplication_factor"))
        frames.append(
            Frame(
                rgb=io.read_color(rgb),
                depth=io.read_depth(depth_path, scale),
                intrinsics=intr,
                meta={"dataset": "pcl_kinect", "file": str(depth_path)},
            )
        )
    return frames
