"""Named datasets, resolved from data roots.

A *data root* is a folder laid out like ``../shared/data``: one sub-folder per dataset
(``tum_rgbd/``, ``redwood_synthetic/`` ...). The roots are taken from the environment variable
``LABKIT_DATA`` (an ``os.pathsep``-separated list), then ``./data/datasets`` of the checkout.
Where a dataset is in no root, Open3D's own downloader is used for the data Open3D knows (the
bunny mesh, the sample Redwood and TUM RGB-D images) unless ``LABKIT_OFFLINE=1``; otherwise a
:class:`~labkit.errors.DatasetNotFoundError` says where to put the files and where to get them.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from labkit import io
from labkit.camera import Frame, Intrinsics
from labkit.errors import ConfigError, DataFormatError, DatasetNotFoundError
from labkit.sequences import TUM_INTRINSICS, open_sequence

__all__ = [
    "DATASETS",
    "Dataset",
    "data_roots",
    "find",
    "available",
    "tum_frame",
    "redwood_frames",
    "icl_nuim_frames",
    "pcl_kinect_frames",
    "bunny_mesh_path",
    "realsense_bag_path",
    "shelf_bin_sequence",
]

REPO_ROOT = Path(__file__).resolve().parent.parent


@dataclasses.dataclass(frozen=True)
class Dataset:
    name: str
    description: str
    marker: str  # a file inside the folder that proves it is there
    source: str  # where to download it
    licence: str
    open3d: str | None = None  # name of the Open3D dataset that holds the same data


DATASETS: dict[str, Dataset] = {
    d.name: d
    for d in [
        Dataset(
            "realsense_d435",
            "0.17 s RealSense D435 recording, 2 depth + 1 colour frame, 640x480 (ROS1 .bag)",
            "single_depth_color_640x480.bag",
            "librealsense unit-test resources: "
            "https://librealsense.intel.com/rs-tests/TestData/single_depth_color_640x480.bag",
            "Apache-2.0",
        ),
        Dataset(
            "stanford_bunny",
            "Stanford bunny mesh (reconstruction/bun_zipper*.ply) and 10 range scans",
            "reconstruction/bun_zipper.ply",
            "http://graphics.stanford.edu/pub/3Dscanrep/bunny.tar.gz",
            "Stanford 3D Scanning Repository (research use, acknowledge the source)",
            open3d="BunnyMesh",
        ),
        Dataset(
            "tum_rgbd",
            "TUM RGB-D frames: fr3_long_office (1 pair), fr2_desk_1/2 (2 pairs); depth x5000",
            "fr3_long_office_depth.png",
            "https://cvg.cit.tum.de/data/datasets/rgbd-dataset/download",
            "CC BY 4.0",
            open3d="SampleTUMRGBDImage",
        ),
        Dataset(
            "redwood_synthetic",
            "5 frames of synthetic Redwood 'living room 1' with trajectory.log; depth x1000",
            "trajectory.log",
            "http://redwood-data.org/indoor/dataset.html (or Open3D's SampleRedwoodRGBDImages)",
            "MIT (Open3D test data)",
            open3d="SampleRedwoodRGBDImages",
        ),
        Dataset(
            "icl_nuim",
            "5 ICL-NUIM living-room frames with pose.txt (negative fy); depth x5000",
            "pose.txt",
            "https://www.doc.ic.ac.uk/~ahanda/VaFRIC/iclnuim.html (slambook2 ch12/dense_RGBD/data)",
            "CC BY 3.0",
        ),
        Dataset(
            "pcl_kinect",
            "3 consecutive Kinect frames, colour and depth TIFF (millimetres)",
            "tiff",
            "https://github.com/PointCloudLibrary/pcl/tree/master/test/grabber_sequences",
            "BSD-3",
        ),
        Dataset(
            "shelf_bin",
            "50 frames of a RealSense-class camera on a robot arm around a shelf bin "
            "(3DMatch / tsdf-fusion layout, poses from the arm); depth in millimetres",
            "intrinsics.K.txt",
            "https://github.com/andyzeng/tsdf-fusion (old-version/data/sample)",
            "BSD-2-Clause",
        ),
        Dataset(
            "sevenscenes_redkitchen",
            "200 hand-held Kinect v1 frames (500-699) of 7-Scenes redkitchen sequence 1, "
            "3DMatch / tsdf-fusion layout, KinectFusion poses; depth in millimetres, 65535 = "
            "no depth, colour not registered to depth",
            "camera-intrinsics.txt",
            "https://www.microsoft.com/en-us/research/project/rgb-d-dataset-7-scenes/ "
            "(packaged by andyzeng/tsdf-fusion-python, data/)",
            "7-Scenes: Microsoft Research, non-commercial research use",
        ),
    ]
}



def data_roots() -> list[Path]:
    """The data roots in search order (``LABKIT_DATA`` entries, then ``data/datasets``)."""
    roots = [Path(p).expanduser() for p in os.environ.get("LABKIT_DATA", "").split(os.pathsep) if p]
    roots.append(REPO_ROOT / "data" / "datasets")
    return roots


def _spec(name: str) -> Dataset:
    if name not in DATASETS:
        raise ConfigError(f"unknown dataset {name!r}; known: {sorted(DATASETS)}")
    return DATASETS[name]


def _offline() -> bool:
    return os.environ.get("LABKIT_OFFLINE", "") not in ("", "0", "false")


def find(name: str) -> Path | None:
    """Folder of dataset ``name`` in the data roots, or None."""
    spec = _spec(name)
    for root in data_roots():
        folder = root / name
        if (folder / spec.marker).exists():
            return folder
    return None


def available(name: str) -> bool:
    """Whether ``name`` is in a data root (downloads are not tried)."""
    return find(name) is not None


def _not_found(name: str, extra: str = "") -> DatasetNotFoundError:
    spec = _spec(name)
    roots = ", ".join(str(r) for r in data_roots())
    return DatasetNotFoundError(
        f"dataset {name!r} ({spec.description}) is in no data root. Put its files in "
        f"<root>/{name}/ (expects {spec.marker}) under one of: {roots}; or point LABKIT_DATA "
        f"at a folder laid out like that. Download: {spec.source}. Licence: {spec.licence}."
        + (f" {extra}" if extra else "")
    )


def _open3d_dataset(name: str):
    """The Open3D dataset object for ``name`` (downloads on first use), or raise."""
    spec = _spec(name)
    if spec.open3d is None:
        raise _not_found(name)
    if _offline():
        raise _not_found(name, "(LABKIT_OFFLINE is set, so Open3D's downloader was not tried)")
    import open3d as o3d

    try:
        return getattr(o3d.data, spec.open3d)()
    except Exception as exc:  # noqa: BLE001 - network errors of any kind
        raise _not_found(name, f"(Open3D's downloader failed too: {exc})") from exc


def _need(path: Path, name: str) -> Path:
    """``path`` inside dataset ``name``'s folder, or a DatasetNotFoundError naming it."""
    if not Path(path).is_file():
        raise DatasetNotFoundError(
            f"{path}: missing from dataset {name!r} (its folder is there but this file is "
            f"not). Fix: copy the complete dataset again; download: {_spec(name).source}"
        )
    return Path(path)


def require(name: str) -> Path:
    """Folder of ``name`` in the data roots, or a DatasetNotFoundError saying where to put it."""
    folder = find(name)
    if folder is None:
        raise _not_found(name)
    return folder


# --------------------------------------------------------------------------------------------
# Loaders
# --------------------------------------------------------------------------------------------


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


def bunny_mesh_path(resolution: int = 1) -> Path:
    """Path of the Stanford bunny mesh (``resolution`` 1 = full, 2..4 decimated)."""
    folder = find("stanford_bunny")
    if folder is not None:
        name = "bun_zipper.ply" if resolution == 1 else f"bun_zipper_res{resolution}.ply"
        return folder / "reconstruction" / name
    if resolution != 1:
        raise _not_found("stanford_bunny")
    return Path(_open3d_dataset("stanford_bunny").path)


def realsense_bag_path() -> Path:
    """Path of the sample RealSense D435 recording."""
    return require("realsense_d435") / DATASETS["realsense_d435"].marker
