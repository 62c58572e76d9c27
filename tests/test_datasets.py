"""Real data from ../shared/data: conventions checked against what the sensors measured."""

import numpy as np
import open3d as o3d
import pytest

from labkit import camera as C
from labkit import datasets, io, sequences
from labkit import poses as ps
from labkit.errors import DataFormatError, DatasetNotFoundError
from labkit.recon import fusion
from tests.conftest import require_dataset


def test_tum_depth_scale_convention():
    folder = require_dataset("tum_rgbd")
    depth = io.read_depth(folder / "fr3_long_office_depth.png", 5000)
    median = float(np.median(depth[depth > 0]))
    assert 2.41 <= median <= 2.42
    with pytest.raises(DataFormatError, match=r"12\.\d+ m.*TUM"):
        io.read_depth(folder / "fr3_long_office_depth.png", 1000)
    raw = io.read_depth(folder / "fr3_long_office_depth.png", 1000, check_plausible=False)
    assert np.median(raw[raw > 0]) == pytest.approx(5 * median, rel=1e-6)


def test_tum_frames_load_with_their_intrinsics():
    require_dataset("tum_rgbd")
    f3 = sequences.tum_frame("fr3_long_office")
    f2 = sequences.tum_frame("fr2_desk", 2)
    assert f3.intrinsics.fx == 535.4 and f2.intrinsics.fx == 520.9
    assert f3.rgb.shape == (480, 640, 3) and f2.depth.dtype == np.float32


def test_redwood_trajectory_convention_is_camera_to_world():
    require_dataset("redwood_synthetic")
    frames = sequences.redwood_frames()
    assert len(frames) == 5
    right = fusion.pose_consistency(frames)[4]
    wrong = [C.Frame(f.rgb, f.depth, f.intrinsics, ps.invert(f.T_world_cam)) for f in frames]
    inverted = fusion.pose_consistency(wrong)[4]
    assert right < 0.01, right  # about 6 mm
    assert inverted > 0.03, inverted


def test_icl_nuim_is_right_handed_and_upright():
    require_dataset("icl_nuim")
    frames = sequences.icl_nuim_frames()
    assert len(frames) == 5
    for f in frames:
        assert f.intrinsics.fy > 0
        assert np.linalg.det(f.T_world_cam[:3, :3]) == pytest.approx(1.0, abs=1e-9)
        # the image's "down" is the world's down (+y after the mirror) for every frame
        assert f.T_world_cam[1, 1] > 0.9
    # upright image: the top rows of frame 0 lie above its bottom rows in the world
    pts, _, pix = C.backproject(frames[0].depth, frames[0].intrinsics)
    world = ps.apply(frames[0].T_world_cam, pts)
    top, bottom = world[pix[:, 1] < 60, 1].mean(), world[pix[:, 1] > 420, 1].mean()
    assert top < bottom - 0.3
    # the poses agree: frames 3 and 4 overlap frame 0 to about 1.5 cm (median); and with
    # the mirror applied to the points but not to the poses they do not
    clouds = [f.to_pointcloud(stride=4) for f in frames]
    for i in (3, 4):
        d = np.asarray(clouds[i].compute_point_cloud_distance(clouds[0]))
        assert np.median(d) < 0.03
    mirrored = []
    for f in (frames[0], frames[4]):
        pts, _, _ = C.backproject(f.depth, f.intrinsics, stride=4)
        mirrored.append(
            o3d.geometry.PointCloud(
                o3d.utility.Vector3dVector(ps.apply(f.T_world_cam, pts * [1, -1, 1]))
            )
        )
    d = np.asarray(mirrored[1].compute_point_cloud_distance(mirrored[0]))
    assert np.median(d) > 0.04  # about 5.7 cm against 1.3 cm


def test_pcl_kinect_frames():
    require_dataset("pcl_kinect")
    frames = sequences.pcl_kinect_frames()
    assert len(frames) == 3
    assert frames[0].intrinsics.fx == 525.0
    median = float(np.median(frames[0].depth[frames[0].depth > 0]))
    assert 0.5 < median < 3.0


def test_bunny_and_bag_paths():
    require_dataset("stanford_bunny")
    mesh = io.read_mesh(datasets.bunny_mesh_path())
    assert len(mesh.vertices) == 35947
    extent = mesh.get_axis_aligned_bounding_box().get_extent()
    np.testing.assert_allclose(extent, [0.155, 0.153, 0.12], atol=0.005)
    require_dataset("realsense_d435")
    assert datasets.realsense_bag_path().stat().st_size > 0


def test_missing_dataset_error_says_where_to_put_it(monkeypatch, tmp_path):
    monkeypatch.setenv("LABKIT_DATA", str(tmp_path))
    monkeypatch.setenv("LABKIT_OFFLINE", "1")
    with pytest.raises(DatasetNotFoundError) as info:
        sequences.redwood_frames()
    msg = str(info.value)
    assert str(tmp_path) in msg and "redwood_synthetic" in msg and "trajectory.log" in msg
    assert "LABKIT_OFFLINE" in msg
    with pytest.raises(DatasetNotFoundError, match="icl_nuim"):
        sequences.icl_nuim_frames()


def test_nothing_is_downloaded_unless_asked_and_a_failed_download_reads_cleanly(
    monkeypatch, tmp_path
):
    import open3d as o3d

    monkeypatch.setenv("LABKIT_DATA", str(tmp_path))
    monkeypatch.delenv("LABKIT_OFFLINE", raising=False)
    monkeypatch.delenv("LABKIT_ALLOW_DOWNLOAD", raising=False)
    tried = []

    def failing_download(*a, **k):
        tried.append(1)
        raise RuntimeError("\x1b[1;31m[Open3D Error] (std::string open3d::utility::Download("
                           "const string&)) Download.cpp:182: Downloading failed from "
                           "available mirrors.\n\x1b[0;m")

    monkeypatch.setattr(o3d.data, "SampleTUMRGBDImage", failing_download)
    with pytest.raises(DatasetNotFoundError, match="LABKIT_ALLOW_DOWNLOAD=1"):
        sequences.tum_frame("fr3_long_office")
    assert tried == []  # the default fetches nothing
    monkeypatch.setenv("LABKIT_ALLOW_DOWNLOAD", "1")
    with pytest.raises(DatasetNotFoundError) as info:
        sequences.tum_frame("fr3_long_office")
    msg = str(info.value)
    assert tried == [1] and msg.endswith(
        "(Open3D's downloader failed too: Downloading failed from available mirrors.)")
    assert "\x1b" not in msg and "std::string" not in msg


def _copy_dataset(name, tmp_path, monkeypatch):
    import shutil

    src = require_dataset(name)
    dst = tmp_path / name
    shutil.copytree(src, dst)
    monkeypatch.setenv("LABKIT_DATA", str(tmp_path))
    return dst


def test_a_missing_file_of_a_dataset_is_named(monkeypatch, tmp_path):
    folder = _copy_dataset("redwood_synthetic", tmp_path, monkeypatch)
    (folder / "color" / "00003.jpg").unlink()
    with pytest.raises(DatasetNotFoundError, match=r"00003\.jpg: missing from dataset"):
        sequences.redwood_frames()
    (folder / "camera_primesense.json").unlink()
    with pytest.raises(DatasetNotFoundError, match=r"camera_primesense\.json"):
        sequences.redwood_frames()


def test_tum_frame_without_its_colour_image_is_named(monkeypatch, tmp_path):
    folder = _copy_dataset("tum_rgbd", tmp_path, monkeypatch)
    (folder / "fr2_desk_2_color.png").unlink()
    with pytest.raises(DatasetNotFoundError, match=r"fr2_desk_2_color\.png"):
        sequences.tum_frame("fr2_desk", 2)


def test_swapped_rgbd_match_lines_are_refused(monkeypatch, tmp_path):
    folder = _copy_dataset("redwood_synthetic", tmp_path, monkeypatch)
    match = folder / "rgbd.match"
    lines = match.read_text().splitlines()
    lines[1], lines[2] = lines[2], lines[1]
    match.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataFormatError, match=r"rgbd\.match:3: .*increasing frame order"):
        sequences.redwood_frames()
    d0, _ = lines[0].split()[:2]
    lines = [f"{d0} color/00004.jpg", *lines[1:]]
    match.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataFormatError, match=r"rgbd\.match:1: pairs depth"):
        sequences.redwood_frames()
