"""RealSense backend: playback of the real D435 recording, synthetic recordings, listing.

No camera is needed: the real code path (pipeline, alignment, depth units, end of stream) runs
on recordings. Every wait is bounded (``timeout_s``) and each test has a hard time limit.
"""

from __future__ import annotations

import subprocess
import sys
import threading

import numpy as np
import pytest

from labkit import io
from labkit.camera import Frame, Intrinsics
from labkit.errors import ConfigError, DeviceError
from tests.conftest import require_dataset

rs = pytest.importorskip("pyrealsense2")

from labkit.devices.realsense import EndOfStream, RealSenseCamera, record_frames  # noqa: E402

# librealsense calls block in C++: the thread method can interrupt them, the signal one cannot
pytestmark = pytest.mark.timeout(30, method="thread")

# measured on single_depth_color_640x480.bag (librealsense 2.59.1): median valid aligned
# depth 1.533 m, 97.8 % of the colour grid valid
BAG_MEDIAN_M = 1.533
BAG_VALID_FRACTION = 0.978


def _bag_path():
    require_dataset("realsense_d435")
    from labkit.datasets import realsense_bag_path

    return realsense_bag_path()


def synthetic_frames(n: int = 4, intr: Intrinsics | None = None, color: bool = True, seed=0):
    """A tilted plane with a gradient and a noise texture, a band of invalid depth."""
    intr = intr or Intrinsics(640, 480, 600.0, 601.0, 320.5, 240.5)
    rng = np.random.default_rng(seed)
    vv, uu = np.mgrid[0 : intr.height, 0 : intr.width]
    frames = []
    for i in range(n):
        depth = (1.2 + 0.0008 * uu + 0.0004 * vv + 0.02 * i).astype(np.float32)
        depth[:, :12] = 0.0  # the D4xx's invalid band on the left
        rgb = None
        if color:
            rgb = np.stack(
                [(uu // 3 + 7 * i) % 256, (vv // 2) % 256, rng.integers(0, 256, uu.shape)],
                axis=-1,
            ).astype(np.uint8)
        frames.append(Frame(rgb, depth, intr, timestamp=0.5 + i / 30.0, meta={"i": i}))
    return frames


@pytest.fixture(scope="module")
def synthetic_session(tmp_path_factory):
    frames = synthetic_frames()
    path = record_frames(tmp_path_factory.mktemp("rec") / "synthetic.db3", frames, fps=30)
    return path, frames


# ---- the real D435 recording -----------------------------------------------------------------


def test_bag_plays_aligned_to_colour_with_colour_intrinsics():
    with RealSenseCamera.from_file(_bag_path()) as cam:
        assert cam.is_playback and cam.aligned  # depth (fx 390) is not on the colour grid
        K = cam.intrinsics
        assert (K.width, K.height) == (640, 480)
        np.testing.assert_allclose(
            [K.fx, K.fy, K.cx, K.cy], [613.204, 613.419, 319.939, 239.183], atol=1e-3
        )
        assert cam.depth_units_m == pytest.approx(0.001, rel=1e-6)
        frame = cam.capture()
        with pytest.raises(EndOfStream, match="end of the recording"):
            cam.capture()
    assert frame.depth.dtype == np.float32 and frame.depth.shape == (480, 640)
    assert frame.rgb.dtype == np.uint8 and frame.rgb.shape == (480, 640, 3)
    assert frame.intrinsics == K
    assert frame.meta["depth_units_m"] == pytest.approx(0.001, rel=1e-6)
    valid = frame.depth > 0
    assert valid.mean() == pytest.approx(BAG_VALID_FRACTION, abs=0.01)
    assert float(np.median(frame.depth[valid])) == pytest.approx(BAG_MEDIAN_M, abs=0.05)
    # aligned depth is quantised to the sensor's unit
    mm = frame.depth[valid] / frame.meta["depth_units_m"]
    np.testing.assert_allclose(mm, np.rint(mm), atol=1e-3)


def test_bag_frames_iterator_stops_at_the_end():
    with RealSenseCamera.from_file(_bag_path()) as cam:
        frames = list(cam.frames())
        assert list(cam.frames()) == []  # still at the end, no hang
    # the file holds 2 depth frames and 1 colour frame: one complete frameset
    assert len(frames) == 1


# ---- synthetic recordings through the software device ---------------------------------------


def test_synthetic_session_plays_back_identically(synthetic_session):
    from labkit.devices import Camera

    path, frames = synthetic_session
    with RealSenseCamera.from_file(path) as cam:
        assert isinstance(cam, Camera)
        assert cam.intrinsics == frames[0].intrinsics
        assert not cam.aligned  # same grid, identity extrinsic: alignment is skipped
        assert cam.depth_units_m == pytest.approx(0.001, rel=1e-6)
        out = list(cam.frames())
    assert len(out) == len(frames)  # nothing dropped, nothing duplicated
    for i, (a, b) in enumerate(zip(frames, out, strict=True)):
        assert b.meta["frame_number"] == i + 1 and b.meta["color_frame_number"] == i + 1
        units = b.meta["depth_units_m"]
        np.testing.assert_array_equal(np.rint(a.depth / 0.001), np.rint(b.depth / units))
        assert np.abs(a.depth - b.depth).max() <= 0.0005 + 1e-6
        np.testing.assert_array_equal(a.rgb, b.rgb)
        assert b.intrinsics == a.intrinsics
        assert b.timestamp == pytest.approx(a.timestamp, abs=1e-6)
        assert b.meta["source"] == "realsense-playback"


def test_synthetic_depth_only_848_with_distortion(tmp_path):
    intr = Intrinsics(848, 480, 424.0, 424.0, 423.5, 239.5, (0.125, -0.0625, 0.0, 0.0, 0.0))
    frames = synthetic_frames(2, intr, color=False)
    path = record_frames(tmp_path / "depth_only.db3", frames, fps=15, depth_units_m=0.0001)
    with RealSenseCamera.from_file(path) as cam:
        out = list(cam.frames())
        assert cam.intrinsics == intr
    assert len(out) == 2 and out[0].rgb is None
    assert out[0].meta["depth_units_m"] == pytest.approx(0.0001, rel=1e-5)
    np.testing.assert_allclose(out[1].depth, frames[1].depth, atol=0.00005 + 1e-6)


def test_calibration_file_overrides_stream_intrinsics(synthetic_session, tmp_path):
    path, _ = synthetic_session
    calib = Intrinsics(640, 480, 605.0, 606.0, 321.0, 239.0, (0.01, 0.0, 0.0, 0.0, 0.0))
    npz = io.save_calibration(tmp_path / "calibration.npz", calib)
    with RealSenseCamera.from_file(path, calibration=npz) as cam:
        assert cam.intrinsics == calib
        assert cam.stream_intrinsics.fx == pytest.approx(600.0)
        assert cam.capture().intrinsics == calib


def test_close_mid_stream_is_clean_and_idempotent(synthetic_session):
    path, _ = synthetic_session
    cam = RealSenseCamera.from_file(path)
    cam.capture()
    cam.close()
    cam.close()
    with pytest.raises(DeviceError, match="closed"):
        cam.capture()


def test_record_frames_checks_its_input(tmp_path):
    frames = synthetic_frames(2)
    with pytest.raises(ConfigError, match=r"\.db3"):
        record_frames(tmp_path / "x.bag", frames)
    with pytest.raises(ConfigError, match="no frames"):
        record_frames(tmp_path / "x.db3", [])
    far = Frame(None, np.full((480, 640), 70.0, np.float32), frames[0].intrinsics)
    with pytest.raises(ConfigError, match="depth_units"):
        record_frames(tmp_path / "x.db3", [far])
    other = synthetic_frames(1, Intrinsics(640, 480, 500.0, 500.0, 320.0, 240.0))
    with pytest.raises(ConfigError, match="other intrinsics"):
        record_frames(tmp_path / "x.db3", [frames[0], other[0]])
    with pytest.raises(ConfigError, match="not both"):
        record_frames(tmp_path / "x.db3", frames, depth_units_m=0.001, depth_units=0.001)


def test_record_frames_takes_the_old_depth_units_keyword(tmp_path):
    frames = synthetic_frames(1)
    path = record_frames(tmp_path / "old.db3", frames, depth_units=0.0001)
    with RealSenseCamera.from_file(path) as cam:
        out = cam.capture()
        assert cam.depth_units == cam.depth_units_m
    assert out.meta["depth_units_m"] == pytest.approx(0.0001, rel=1e-5)


def test_from_file_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        RealSenseCamera.from_file(tmp_path / "missing.bag")
    (tmp_path / "x.mp4").write_bytes(b"")
    with pytest.raises(ConfigError, match=r"\.bag"):
        RealSenseCamera.from_file(tmp_path / "x.mp4")


def test_live_camera_validates_mode_and_reports_no_camera(tmp_path):
    with pytest.raises(ConfigError, match=r"records only '\.db3'"):
        RealSenseCamera(record_to=tmp_path / "session.bag")
    with pytest.raises(ConfigError, match="640x480"):
        RealSenseCamera(width=1280, height=720)
    with pytest.raises(ConfigError, match="fps"):
        RealSenseCamera(fps=60)
    if len(rs.context().query_devices()):
        pytest.skip("a RealSense camera is connected")
    with pytest.raises(DeviceError, match="no RealSense camera connected"):
        RealSenseCamera()


# ---- listing ---------------------------------------------------------------------------------


def test_devices_command_reports_none_found_and_exits_0(capsys):
    from labkit import cli
    from labkit.devices.listing import list_realsense

    assert cli.main(["devices"]) == 0
    out = capsys.readouterr().out
    assert "RealSense cameras:" in out and "Serial ports:" in out
    if not list_realsense():
        assert "no RealSense devices found" in out


def test_devices_command_as_a_process():
    res = subprocess.run([sys.executable, "-m", "labkit", "devices"], capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert "Serial ports:" in res.stdout


def test_slow_consumer_loses_no_frame(tmp_path):
    # more frames than the playback queue holds, read slowly: back-pressure, not drops
    frames = synthetic_frames(10, Intrinsics(160, 120, 150.0, 150.0, 79.5, 59.5))
    path = record_frames(tmp_path / "long.db3", frames, fps=30)
    with RealSenseCamera.from_file(path) as cam:
        first = cam.capture()
        # wait until the playback is held by the full queue, then read the rest
        assert cam._reader.queue_full.wait(20), "the playback never filled its queue"
        out = [first, *cam.frames()]
    assert [f.meta["frame_number"] for f in out] == list(range(1, 11))
    for a, b in zip(frames, out, strict=True):
        np.testing.assert_array_equal(a.rgb, b.rgb)


def test_close_while_the_playback_waits_on_a_full_queue(tmp_path):
    frames = synthetic_frames(12, Intrinsics(160, 120, 150.0, 150.0, 79.5, 59.5))
    path = record_frames(tmp_path / "long.db3", frames, fps=30)
    cam = RealSenseCamera.from_file(path)
    cam.capture()
    assert cam._reader.queue_full.wait(20), "the playback never filled its queue"
    closer = threading.Thread(target=cam.close, daemon=True)
    closer.start()
    closer.join(20)  # a generous bound: a slow machine only waits longer
    assert not closer.is_alive(), "close() hangs while the playback waits on a full queue"
    assert cam._reader is None and cam._closed
