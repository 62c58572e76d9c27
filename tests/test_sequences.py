"""labkit.sequences: readers of each layout, round trips through write_sequence, the errors."""

import json
import shutil
import warnings

import numpy as np
import pytest

from labkit import camera as C
from labkit import datasets, io
from labkit import poses as ps
from labkit import sequences as S
from labkit.errors import ConfigError, DataFormatError, DatasetNotFoundError, LabkitWarning
from tests.conftest import require_dataset

INTR = C.Intrinsics(80, 60, 70.0, 71.0, 39.25, 29.75)


def _poses(n: int) -> list[np.ndarray]:
    return [
        ps.make_pose(ps.rotation((1.0, 2.0, 0.5 + i), 0.1 + 0.3 * i), [0.2 * i, -0.1 * i, 0.05])
        for i in range(n)
    ]


def _frames(n: int = 4, intr: C.Intrinsics = INTR, rgb: bool = True) -> list[C.Frame]:
    """A tilted plane 1.2-2.0 m away, seen from ``n`` poses, with a textured colour image."""
    vv, uu = np.mgrid[0 : intr.height, 0 : intr.width]
    out = []
    for i, T in enumerate(_poses(n)):
        depth = (1.2 + 0.01 * uu + 0.002 * vv + 0.05 * i).astype(np.float32)
        depth[:3, :4] = 0.0  # a hole
        col = None
        if rgb:
            col = np.stack([(uu * 3 + i) % 256, (vv * 4) % 256, (uu + vv) % 256], -1)
            col = col.astype(np.uint8)
        out.append(C.Frame(col, depth, intr, T, timestamp=100.0 + 0.1 * i))
    return out


# --------------------------------------------------------------------------------------------
# round trips
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("fmt", ["tum", "frames", "redwood"])
def test_write_sequence_round_trips(tmp_path, fmt):
    frames = _frames()
    folder = S.write_sequence(tmp_path / fmt, frames, fmt)
    assert S.detect_format(folder) == fmt
    seq = S.open_sequence(folder)
    assert seq.format == fmt and len(seq) == 4
    assert seq.detected.startswith(f"auto: {fmt}")
    assert seq.intrinsics == INTR
    assert seq.depth_scale == S.DEFAULT_DEPTH_SCALES[fmt]
    assert seq.has_ground_truth and seq.gt_valid.all() and seq.color_registered
    for f, g in zip(frames, seq, strict=True):
        assert np.abs(g.depth - f.depth).max() <= 1.0 / seq.depth_scale
        assert np.all(g.depth[:3, :4] == 0)
        np.testing.assert_array_equal(g.rgb, f.rgb)
        np.testing.assert_allclose(g.T_world_cam, f.T_world_cam, rtol=0, atol=1e-9)
        assert g.meta["sequence_format"] == fmt and g.meta["gt_valid"]
    np.testing.assert_allclose(seq.ground_truth, np.stack(_poses(4)), rtol=0, atol=1e-9)
    if fmt == "tum":
        np.testing.assert_array_equal(seq.timestamps, [f.timestamp for f in frames])
    assert f"{fmt}: 4 frames 80x60" in seq.describe() and "ground truth yes" in seq.describe()


def test_write_sequence_depth_only_and_refusals(tmp_path):
    seq = S.open_sequence(S.write_sequence(tmp_path / "d", _frames(rgb=False), "tum"))
    assert not seq.color_registered and seq[0].rgb is None
    assert seq.color_registration == "no colour images"
    with pytest.raises(ConfigError, match="already holds"):
        S.write_sequence(tmp_path / "d", _frames(), "tum")
    distorted = C.Intrinsics(80, 60, 70, 70, 40, 30, (0.1, 0, 0, 0, 0))
    with pytest.raises(ConfigError, match="distortion"):
        S.write_sequence(tmp_path / "r", _frames(intr=distorted), "redwood")
    back = S.open_sequence(S.write_sequence(tmp_path / "t", _frames(intr=distorted), "tum"))
    assert back.intrinsics == distorted  # calibration.npz keeps the distortion
    mixed = _frames()
    mixed[2].rgb = None
    with pytest.raises(ConfigError, match="frame 2 lacks rgb"):
        S.write_sequence(tmp_path / "m", mixed, "frames")


# --------------------------------------------------------------------------------------------
# the sequence container
# --------------------------------------------------------------------------------------------


def test_indexing_stride_and_max_frames(tmp_path):
    folder = S.write_sequence(tmp_path / "f", _frames(6), "frames")
    seq = S.open_sequence(folder)
    assert seq[-1].meta["name"] == "frame-000005" and seq[5].meta["index"] == 5
    with pytest.raises(IndexError, match="frame 6 of a 6-frame"):
        seq[6]
    with pytest.raises(TypeError):
        seq["0"]
    sub = S.open_sequence(folder, stride=2, max_frames=2)
    assert len(sub) == 2 and sub.names == ["frame-000000", "frame-000002"]
    np.testing.assert_array_equal(sub.ground_truth, seq.ground_truth[[0, 2]])
    np.testing.assert_array_equal(sub.timestamps, seq.timestamps[[0, 2]])
    np.testing.assert_array_equal(sub[1].T_world_cam, seq[2].T_world_cam)
    for bad in ({"stride": 0}, {"max_frames": 0}, {"format": "kinect"}):
        with pytest.raises(ConfigError):
            S.open_sequence(folder, **bad)


# --------------------------------------------------------------------------------------------
# the shared data
# --------------------------------------------------------------------------------------------


def test_shelf_bin_frames_layout():
    folder = require_dataset("shelf_bin")
    seq = S.shelf_bin_sequence()
    assert seq.format == "frames" and len(seq) == 50
    assert seq.names[0] == "frame-000015" and seq.names[-1] == "frame-000113"
    assert seq.intrinsics.fx == pytest.approx(615.195, abs=1e-3)
    assert seq.intrinsics.cx == pytest.approx(298.443, abs=1e-3)
    assert seq.has_ground_truth and seq.gt_valid.all() and seq.color_registered
    f = seq[0]
    np.testing.assert_array_equal(f.T_world_cam, np.eye(4))
    assert np.median(f.depth[f.depth > 0]) == pytest.approx(0.41, abs=0.01)
    assert f.rgb.shape == (480, 640, 3)
    assert seq.timestamps[1] - seq.timestamps[0] == pytest.approx(2 / 30)
    assert S.detect_format(folder) == "frames"
    sub = S.open_sequence(folder, stride=7)
    assert len(sub) == 8
    np.testing.assert_array_equal(sub.ground_truth, seq.ground_truth[::7])


def test_redwood_synthetic_and_icl_nuim_readers():
    require_dataset("redwood_synthetic")
    seq = S.open_sequence(datasets.find("redwood_synthetic"))
    assert seq.format == "redwood" and len(seq) == 5 and seq.has_ground_truth
    assert seq.intrinsics == C.Intrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)
    for f, g in zip(seq, S.redwood_frames(), strict=True):
        np.testing.assert_allclose(f.T_world_cam, g.T_world_cam, atol=1e-12)
        np.testing.assert_array_equal(f.depth, g.depth)
    require_dataset("icl_nuim")
    icl = S.open_sequence(datasets.find("icl_nuim"))
    assert icl.format == "icl-nuim" and len(icl) == 5 and icl.has_ground_truth
    assert icl.intrinsics.fy == 480.0 and icl.intrinsics.fx == 481.2
    f = icl[0]
    assert np.median(f.depth[f.depth > 0]) == pytest.approx(3.03, abs=0.05)
    assert np.linalg.det(f.T_world_cam[:3, :3]) == pytest.approx(1.0, abs=1e-9)
    assert f.T_world_cam[1, 1] > 0.9  # the mirrored world is upright


def test_realsense_bag_reader():
    require_dataset("realsense_d435")
    seq = S.open_sequence(datasets.realsense_bag_path())
    assert seq.format == "bag" and len(seq) == 1 and seq.depth_scale is None
    assert seq.color_registered and not seq.has_ground_truth
    frames = list(seq)
    assert len(frames) == 1 and frames[0].rgb.shape == (480, 640, 3)
    assert frames[0].intrinsics.fx == pytest.approx(613.204, abs=1e-3)
    assert seq[-1].meta["name"] == seq.names[0] and "bag" in seq.describe()


# --------------------------------------------------------------------------------------------
# TUM: association and ground-truth interpolation
# --------------------------------------------------------------------------------------------


def _tum_folder(tmp_path):
    """A TUM folder from the shared fr2 desk pairs; rgb and depth stamps that need pairing."""
    src = require_dataset("tum_rgbd")
    folder = tmp_path / "rgbd_dataset_freiburg2_desk"
    for sub in ("rgb", "depth"):
        (folder / sub).mkdir(parents=True)
    files = {"d1": "fr2_desk_1_depth", "d2": "fr2_desk_2_depth"}
    for k, stem in files.items():
        shutil.copy(src / f"{stem}.png", folder / "depth" / f"{k}.png")
        shutil.copy(src / f"{stem.replace('depth', 'color')}.png", folder / "rgb" / f"{k}.png")
    (folder / "depth.txt").write_text(
        "# depth maps\n10.000 depth/d1.png\n10.500 depth/d2.png\n11.000 depth/d1.png\n"
        "12.000 depth/d2.png\n"
    )
    # 9.995 is nearer to 10.000 than 10.012; nothing within 0.02 s of 11.000
    (folder / "rgb.txt").write_text(
        "# color images\n9.995 rgb/d1.png\n10.012 rgb/d2.png\n10.490 rgb/d2.png\n"
        "11.030 rgb/d1.png\n12.001 rgb/d2.png\n"
    )
    axis = np.array([1.0, -2.0, 0.5])
    gt = [
        (9.95, ps.make_pose(ps.rotation(axis, 0.2), [0, 0, 0])),
        (10.05, ps.make_pose(ps.rotation(axis, 0.6), [1, 2, 3])),
        (10.45, ps.make_pose(ps.rot_x(0.0), [0, 0, 1])),
        (10.55, ps.make_pose(ps.rot_x(1.0), [0, 0, 2])),
    ]
    io.write_tum_trajectory(folder / "groundtruth.txt", [t for t, _ in gt], [T for _, T in gt])
    return folder, axis


def test_tum_association_and_slerp_ground_truth(tmp_path):
    folder, axis = _tum_folder(tmp_path)
    seq = S.open_sequence(folder)
    assert seq.format == "tum" and len(seq) == 3
    np.testing.assert_allclose(seq.timestamps, [10.0, 10.5, 12.0])
    assert any("1 of 4 depth frames" in n for n in seq.notes)
    assert seq.intrinsics == S.TUM_INTRINSICS["fr2"]  # from the folder name
    f0, f1, f2 = list(seq)
    assert f0.meta["color_file"].endswith("rgb/d1.png")  # 9.995, not 10.012
    assert f1.meta["color_file"].endswith("rgb/d2.png")
    # the midpoints, by hand: half the rotation angle about the same axis, half the path
    np.testing.assert_allclose(f0.T_world_cam[:3, :3], ps.rotation(axis, 0.4), atol=1e-12)
    np.testing.assert_allclose(f0.T_world_cam[:3, 3], [0.5, 1.0, 1.5], atol=1e-12)
    np.testing.assert_allclose(f1.T_world_cam, ps.make_pose(ps.rot_x(0.5), [0, 0, 1.5]), atol=1e-12)
    # 12.0 lies outside the ground truth's span: no pose, NaN in ground_truth, identity frame
    np.testing.assert_array_equal(seq.gt_valid, [True, True, False])
    assert np.isnan(seq.ground_truth[2]).all() and np.isfinite(seq.ground_truth[:2]).all()
    np.testing.assert_array_equal(f2.T_world_cam, np.eye(4))
    assert not f2.meta["gt_valid"] and "2/3 frames" in seq.describe()


@pytest.mark.parametrize("depth_first", [False, True])
def test_tum_association_file_either_order(tmp_path, depth_first):
    folder, _ = _tum_folder(tmp_path)
    (folder / "rgb.txt").unlink()
    (folder / "depth.txt").unlink()
    rows = [
        ("9.99", "rgb/d1.png", "10.0", "depth/d1.png"),
        ("10.49", "rgb/d2.png", "10.5", "depth/d2.png"),
    ]
    lines = [" ".join(r[2:] + r[:2]) if depth_first else " ".join(r) for r in rows]
    (folder / "associations.txt").write_text("\n".join(lines) + "\n")
    seq = S.open_sequence(folder)
    assert seq.detected == "auto: tum (associations.txt)"
    np.testing.assert_allclose(seq.timestamps, [10.0, 10.5])
    assert seq[1].meta["depth_file"].endswith("depth/d2.png")
    assert seq[1].meta["color_file"].endswith("rgb/d2.png")


def test_tum_without_intrinsics_says_how_to_give_them(tmp_path):
    folder, _ = _tum_folder(tmp_path)
    plain = folder.rename(tmp_path / "my_scan")
    with pytest.raises(ConfigError, match=r"intrinsics=.*--intrinsics FILE"):
        S.open_sequence(plain)
    seq = S.open_sequence(plain, intrinsics=S.TUM_INTRINSICS["fr2"])
    assert len(seq) == 3
    k = io.write_k_matrix(tmp_path / "K.txt", S.TUM_INTRINSICS["fr2"])
    assert S.open_sequence(plain, intrinsics=k).intrinsics == S.TUM_INTRINSICS["fr2"]


# --------------------------------------------------------------------------------------------
# detection
# --------------------------------------------------------------------------------------------


def test_auto_detection_of_every_layout(tmp_path):
    with io.CaptureWriter(tmp_path / "cap") as w:
        for f in _frames(2):
            w.add(f)
    expected = {tmp_path / "cap": "capture"}
    for fmt in ("tum", "frames", "redwood"):
        expected[S.write_sequence(tmp_path / fmt, _frames(2), fmt)] = fmt
    for name, fmt in (("shelf_bin", "frames"), ("redwood_synthetic", "redwood")):
        expected[require_dataset(name)] = fmt
    expected[require_dataset("icl_nuim")] = "icl-nuim"
    expected[require_dataset("realsense_d435") / "single_depth_color_640x480.bag"] = "bag"
    for path, fmt in expected.items():
        assert S.detect_format(path) == fmt, path


def test_ambiguous_and_unknown_layouts_are_refused(tmp_path):
    folder = S.write_sequence(tmp_path / "f", _frames(2), "frames")
    (folder / "depth.txt").write_text("1.0 frame-000000.depth.png\n")
    with pytest.raises(DataFormatError, match=r"ambiguous.*tum.*frames.*format=") as info:
        S.open_sequence(folder)
    assert "depth.txt" in str(info.value)
    assert S.open_sequence(folder, format="frames").format == "frames"
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataFormatError, match="no known RGB-D layout") as info:
        S.detect_format(tmp_path / "empty")
    msg = str(info.value)
    for fmt, needs in S.FORMAT_NEEDS.items():
        assert fmt in msg and needs in msg
    with pytest.raises(DatasetNotFoundError, match="no such file"):
        S.open_sequence(tmp_path / "nowhere")


# --------------------------------------------------------------------------------------------
# the error messages
# --------------------------------------------------------------------------------------------


def test_missing_listed_file_is_named(tmp_path):
    folder = S.write_sequence(tmp_path / "r", _frames(3), "redwood")
    (folder / "color" / "00001.png").unlink()
    with pytest.raises(DataFormatError, match=r"rgbd\.match:2 lists .*00001\.png"):
        S.open_sequence(folder)
    tum = S.write_sequence(tmp_path / "t", _frames(3), "tum")
    (tum / "depth" / "000002.png").unlink()
    with pytest.raises(DataFormatError, match=r"depth\.txt:5 lists .*000002\.png"):
        S.open_sequence(tum)


def test_wrong_depth_scale_is_refused_at_open():
    folder = require_dataset("shelf_bin")
    with pytest.raises(DataFormatError, match=r"frame-000015\.depth\.png.*depth_scale=5000"):
        S.open_sequence(folder, depth_scale=5000)


def test_size_mismatches_are_refused(tmp_path):
    folder = S.write_sequence(tmp_path / "f", _frames(2), "frames")
    with pytest.raises(ConfigError, match=r"40x30 but the depth images .* are 80x60.*scaled"):
        S.open_sequence(folder, intrinsics=INTR.scaled(40, 30))
    assert S.open_sequence(folder, intrinsics=INTR).intrinsics == INTR
    io.write_color(folder / "frame-000000.color.png", np.zeros((30, 40, 3), np.uint8))
    with pytest.raises(ConfigError, match=r"frame-000000\.color\.png is 40x30.*False"):
        S.open_sequence(folder, color_registered=True)
    seq = S.open_sequence(folder)  # auto: sizes differ, so not registered
    assert not seq.color_registered and "differ" in seq.color_registration
    f = seq[0]
    assert f.rgb is None and f.meta["color_file"].endswith("frame-000000.color.png")


def test_unparseable_and_non_rigid_poses(tmp_path):
    folder = S.write_sequence(tmp_path / "f", _frames(3), "frames")
    good = (folder / "frame-000001.pose.txt").read_text()
    (folder / "frame-000001.pose.txt").write_text("1 0 0 0\n0 1 0 oops\n0 0 1 0\n0 0 0 1\n")
    with pytest.raises(DataFormatError, match=r"frame-000001\.pose\.txt:2"):
        S.open_sequence(folder)
    (folder / "frame-000001.pose.txt").write_text(good.replace("0.0 0.0 0.0 1.0", "0 0 0 inf"))
    with pytest.raises(DataFormatError, match=r"frame-000001\.pose\.txt:4.*NaN/inf"):
        S.open_sequence(folder)
    for i, dev in ((1, 1e-4), (2, 1e-6)):
        T = _poses(3)[i]
        T[:3, :3] *= np.sqrt(1 + dev)
        np.savetxt(folder / f"frame-{i:06d}.pose.txt", T)
    with pytest.warns(LabkitWarning) as rec:
        seq = S.open_sequence(folder)
    assert len(rec) == 1
    assert "2 of 3 poses" in str(rec[0].message) and "0.0001" in str(rec[0].message)
    np.testing.assert_allclose(seq.ground_truth, np.stack(_poses(3)), atol=1e-9)
    T = _poses(3)[2]
    T[:3, :3] *= np.sqrt(1.1)
    np.savetxt(folder / "frame-000002.pose.txt", T)
    with pytest.raises(ConfigError, match=r"frame-000002\.pose\.txt.*0\.1"):
        S.open_sequence(folder)


def test_frames_sentinel_and_7scenes_colour(tmp_path):
    import cv2

    folder = S.write_sequence(tmp_path / "7-scenes-chess" / "seq-01", _frames(2), "frames")
    raw = cv2.imread(str(folder / "frame-000000.depth.png"), cv2.IMREAD_UNCHANGED)
    raw[:40] = 65535
    cv2.imwrite(str(folder / "frame-000000.depth.png"), raw)
    seq = S.open_sequence(folder)
    assert not seq.color_registered and "7-Scenes" in seq.color_registration
    f = seq[0]
    assert f.rgb is None and f.meta["color_file"].endswith(".color.png")
    assert np.all(f.depth[:40] == 0) and np.all(f.depth[41:] > 1.0)
    assert S.open_sequence(folder, color_registered=True)[0].rgb is not None


def test_capture_ground_truth_rule(tmp_path):
    frames = _frames(3)
    believed = [ps.compose(ps.make_pose(t=[0.01, 0, 0]), f.T_world_cam) for f in frames]
    with io.CaptureWriter(tmp_path / "plain") as w:
        for f, T in zip(frames, believed, strict=True):
            w.add(C.Frame(f.rgb, f.depth, f.intrinsics, T, f.timestamp))
    plain = S.open_sequence(tmp_path / "plain")
    assert plain.format == "capture" and not plain.has_ground_truth
    np.testing.assert_allclose(plain[1].T_world_cam, believed[1], atol=1e-12)
    with io.CaptureWriter(tmp_path / "sim") as w:
        for f, T in zip(frames, believed, strict=True):
            w.add(
                C.Frame(f.rgb, f.depth, f.intrinsics, T, f.timestamp),
                T_world_cam_true=f.T_world_cam,
            )
    sim = S.open_sequence(tmp_path / "sim")
    assert sim.has_ground_truth and sim.color_registered and sim.depth_scale == 1000.0
    np.testing.assert_allclose(sim.ground_truth, np.stack(_poses(3)), atol=1e-12)
    np.testing.assert_allclose(sim[2].T_world_cam, believed[2], atol=1e-12)  # the rig's belief
    np.testing.assert_allclose(sim.timestamps, [f.timestamp for f in frames])
    mpath = tmp_path / "plain" / "manifest.jsonl"
    header, rest = mpath.read_text().split("\n", 1)
    header = json.loads(header)
    header["meta"]["poses_are_ground_truth"] = True
    mpath.write_text(json.dumps(header) + "\n" + rest)
    assert S.open_sequence(tmp_path / "plain").gt_valid.all()


def test_redwood_without_camera_json_warns_primesense(tmp_path):
    intr = C.Intrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)
    folder = S.write_sequence(tmp_path / "r", _frames(2, intr=intr), "redwood")
    (folder / "camera_intrinsic.json").unlink()
    with pytest.warns(LabkitWarning, match="PrimeSense"):
        seq = S.open_sequence(folder)
    assert seq.intrinsics == intr
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        S.open_sequence(folder, intrinsics=intr)


# --------------------------------------------------------------------------------------------
# colour registration, measured
# --------------------------------------------------------------------------------------------


def test_check_color_registration_on_rendered_frames(tmp_path):
    folder = require_dataset("redwood_synthetic")
    seq = S.open_sequence(folder)
    good = S.check_color_registration(seq)
    assert good.registered is True and max(map(abs, good.shift_px)) <= 1
    shifted = []
    for f in seq:
        rgb = np.roll(f.rgb, 8, axis=1)
        shifted.append(C.Frame(rgb, f.depth, f.intrinsics, f.T_world_cam, f.timestamp))
    bad = S.check_color_registration(
        S.open_sequence(S.write_sequence(tmp_path / "shifted", shifted, "redwood"))
    )
    assert bad.registered is False and bad.shift_px[0] in (7, 8, 9)


def test_rgbd_match_must_pair_in_order(tmp_path):
    folder = S.write_sequence(tmp_path / "r", _frames(3), "redwood")
    lines = (folder / "rgbd.match").read_text().splitlines()
    d, c = lines[1].split(), lines[2].split()
    lines[1], lines[2] = f"{d[0]} {c[1]}", f"{c[0]} {d[1]}"  # colour 2 with depth 1, ...
    (folder / "rgbd.match").write_text("\n".join(lines) + "\n")
    with pytest.raises(DataFormatError, match=r"rgbd\.match:3: colour file 00001\.png"):
        S.open_sequence(folder)
    (folder / "rgbd.match").unlink()  # without it, files pair by number
    seq = S.open_sequence(folder)
    assert [f.meta["color_file"][-9:] for f in seq] == ["00000.png", "00001.png", "00002.png"]


def test_jpeg_and_65535_packaging_is_unregistered_whatever_the_folder_name_and_slice(tmp_path):
    import cv2

    folder = S.write_sequence(tmp_path / "kitchen_take2", _frames(3), "frames")
    for k in range(3):  # JPEG colour and the 65535 sentinel, as 7-Scenes ships them
        png = folder / f"frame-{k:06d}.color.png"
        cv2.imwrite(str(folder / f"frame-{k:06d}.color.jpg"), cv2.imread(str(png)))
        png.unlink()
        d = folder / f"frame-{k:06d}.depth.png"
        raw = cv2.imread(str(d), cv2.IMREAD_UNCHANGED)
        raw[:5] = 65535
        cv2.imwrite(str(d), raw)
    for max_frames in (None, 1, 2):
        seq = S.open_sequence(folder, max_frames=max_frames)
        assert not seq.color_registered and "65535" in seq.color_registration
        assert seq[0].rgb is None
    # the same frames with PNG colour and 0 = no depth stay registered (shelf-bin style)
    plain = S.write_sequence(tmp_path / "bin", _frames(2), "frames")
    plain_seq = S.open_sequence(plain)
    assert plain_seq.color_registered, plain_seq.color_registration


def test_the_shared_7scenes_frames_are_unregistered_at_any_length():
    folder = require_dataset("sevenscenes_redkitchen")
    for n in (5, 100, None):
        seq = S.open_sequence(folder, max_frames=n)
        assert not seq.color_registered


def test_a_pose_file_of_another_kind_is_named_not_quoted(tmp_path):
    folder = S.write_sequence(tmp_path / "scan", _frames(2), "frames")
    secret = tmp_path / "passwd"
    secret.write_text("root:x:0:0:root:/root:/bin/bash\nsecret-token-123 a b c\n")
    pose = folder / "frame-000001.pose.txt"
    pose.unlink()
    pose.symlink_to(secret)
    with pytest.raises(DataFormatError) as info:
        S.open_sequence(folder)
    message = str(info.value)
    assert "frame-000001.pose.txt" in message and "not numbers" in message
    assert "root" not in message.replace(str(tmp_path), "") and "secret" not in message


def test_a_depth_image_that_is_a_folder_is_named_as_one(tmp_path):
    folder = S.write_sequence(tmp_path / "scan", _frames(2), "frames")
    seq = S.open_sequence(folder)
    depth = folder / "frame-000001.depth.png"
    depth.unlink()
    (tmp_path / "somewhere").mkdir()
    depth.symlink_to(tmp_path / "somewhere")
    with pytest.raises(DataFormatError, match="is a folder"):
        seq[1]
