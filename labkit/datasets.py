"""Named datasets, resolved from data roots.

A *data root* is a folder laid out like ``../shared/data``: one sub-folder per dataset
(``tum_rgbd/``, ``redwood_synthetic/`` ...). The roots are taken from the environment variable
``LABKIT_DATA`` (an ``os.pathsep``-separated list), then ``./data/datasets`` of the checkout.
Where a dataset is in no root, Open3D's own downloader is used for the data Open3D knows (the
bunny mesh, the sample Redwood and TUM RGB-D images) when ``LABKIT_ALLOW_DOWNLOAD=1`` asks for it
(and ``LABKIT_OFFLINE=1`` does not forbid it); otherwise a
:class:`~labkit.errors.DatasetNotFoundError` says where to put the files and where to get them.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from labkit.errors import ConfigError, DatasetNotFoundError

__all__ = [
    "DATASETS",
    "Dataset",
    "data_roots",
    "find",
    "available",
    "bunny_mesh_path",
    "realsense_bag_path",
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


def _downloads_allowed() -> bool:
    """Open3D's downloader runs only when asked for (``LABKIT_ALLOW_DOWNLOAD=1``) and not
    switched off (``LABKIT_OFFLINE=1``): nothing is fetched at run time by default."""
    allowed = os.environ.get("LABKIT_ALLOW_DOWNLOAD", "") not in ("", "0", "false")
    return allowed and not _offline()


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
    if not _downloads_allowed():
        raise _not_found(name, "(or set LABKIT_ALLOW_DOWNLOAD=1 to let Open3D's downloader "
                               "fetch it)")
    import open3d as o3d

    try:
        return getattr(o3d.data, spec.open3d)()
    except Exception as exc:  # noqa: BLE001 - network errors of any kind
        raise _not_found(name, f"(Open3D's downloader failed too: {_library_message(exc)})") \
            from exc


def _library_message(exc: Exception) -> str:
    """The last sentence of a library's error, without terminal colours or the C++ signature
    Open3D puts before it (``[Open3D Error] (std::string ...) file.cpp:182: Downloading ...``)."""
    import re

    text = re.sub(r"\x1b\[[0-9;]*m", "", str(exc)).strip()
    return text.rsplit(": ", 1)[-1].strip() if "[Open3D" in text else text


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
