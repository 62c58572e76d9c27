"""Capture sessions as a durable store: lock, append-only manifest, checksums, resume, faults."""

from __future__ import annotations

import errno
import gc
import hashlib
import json
import os
import signal
import subprocess
import sys
import textwrap
import warnings

import numpy as np
import pytest

from labkit import camera as C
from labkit import io
from labkit import poses as ps
from labkit.errors import CaptureWriteError, ConfigError, DataFormatError, LabkitWarning

INTR = C.Intrinsics(8, 6, 5.0, 5.0, 3.5, 2.5)


def _frame(i: int, rgb: bool = True) -> C.Frame:
    rng = np.random.default_rng(i)
    return C.Frame(
        rng.integers(0, 256, (6, 8, 3), dtype=np.uint8) if rgb else None,
        np.round(rng.uniform(0.5, 2, (6, 8)), 3).astype(np.float32),
        INTR,
        ps.make_pose(ps.rot_z(0.1 * i), [i, 0, 0]),
        timestamp=i / 30,
        meta={"stop": i},
    )


def _same(got: C.Frame, want: C.Frame) -> None:
    np.testing.assert_array_equal(got.rgb, want.rgb)
    np.testing.assert_allclose(got.depth, want.depth, atol=5e-4)
    np.testing.assert_allclose(got.T_world_cam, want.T_world_cam)
    assert got.meta["stop"] == want.meta["stop"] and got.timestamp == want.timestamp


def _write(folder, n, **kw):
    with io.CaptureWriter(folder, **kw) as w:
        for i in range(n):
            w.add(_frame(i))
    return folder


def test_round_trip_with_checksums(tmp_path):
    folder = _write(tmp_path / "cap", 3, meta={"rig": "turntable"})
    lines = (folder / "manifest.jsonl").read_text().splitlines()
    header = json.loads(lines[0])
    assert header == {"format": "labkit-capture/2", "depth_scale": 1000.0,
                      "meta": {"rig": "turntable"}}
    assert len(lines) == 4
    for i, line in enumerate(lines[1:]):
        rec = json.loads(line)
        assert rec["index"] == i and set(rec["files"]) == {rec["depth"], rec["color"]}
        for rel, info in rec["files"].items():
            data = (folder / rel).read_bytes()
            assert info == {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}
    back = list(io.read_capture(folder))
    assert len(back) == 3 == io.capture_length(folder)
    for i, g in enumerate(back):
        _same(g, _frame(i))
    m = io.read_capture_manifest(folder)
    assert m.meta == {"rig": "turntable"} and m.dropped is None and len(m) == 3


def test_append_is_one_line_per_frame_and_never_rewrites(tmp_path, monkeypatch):
    """3000 adds: the manifest grows by exactly one line each, in place, earlier bytes kept."""
    synced = []  # counted, not done: the structure is under test here, not the disk
    monkeypatch.setattr(os, "fsync", synced.append)
    frame = C.Frame(None, np.full((3, 4), 1.0, np.float32), C.Intrinsics(4, 3, 3, 3, 1.5, 1))
    mpath = tmp_path / "cap" / "manifest.jsonl"
    with io.CaptureWriter(tmp_path / "cap") as w:
        inode = os.stat(mpath).st_ino
        prefix = hashlib.sha256(mpath.read_bytes())
        size = mpath.stat().st_size
        for i in range(3000):
            before = len(synced)
            w.add(frame, i=i)
            assert len(synced) - before >= 3  # the image, its folder, the manifest line
            with open(mpath, "rb") as f:
                f.seek(size)
                tail = f.read()
            assert tail.endswith(b"\n") and tail.count(b"\n") == 1
            assert json.loads(tail)["index"] == i
            prefix.update(tail)
            size += len(tail)
            if i % 500 == 499:  # earlier bytes unchanged: the whole file hashes as appended
                assert hashlib.sha256(mpath.read_bytes()).digest() == prefix.digest()
                assert os.stat(mpath).st_ino == inode  # not replaced by a rewrite
    assert io.capture_length(tmp_path / "cap") == 3000


def test_second_writer_is_refused_naming_the_pid(tmp_path):
    w = io.CaptureWriter(tmp_path / "cap")
    with pytest.raises(ConfigError, match=rf"cap.*another CaptureWriter.*PID {os.getpid()}"):
        io.CaptureWriter(tmp_path / "cap", resume=True)
    lock = json.loads((tmp_path / "cap" / "capture.lock").read_text())
    assert lock["pid"] == os.getpid() and lock["host"]
    w.add(_frame(0))
    w.close()
    with io.CaptureWriter(tmp_path / "cap", resume=True) as w2:  # released on close
        w2.add(_frame(1))
    del w2
    w3 = io.CaptureWriter(tmp_path / "cap", resume=True)
    assert len(w3) == 2
    del w3
    gc.collect()  # released on garbage collection
    with io.CaptureWriter(tmp_path / "cap", resume=True):
        pass


def _child(code: str, **kw) -> subprocess.Popen:
    src = "import os, signal, sys\nfrom labkit import io\n" + textwrap.dedent(code)
    return subprocess.Popen([sys.executable, "-c", src], **kw)


@pytest.mark.timeout(60)
def test_writer_in_another_process_is_refused_and_its_death_releases_the_lock(tmp_path):
    folder = tmp_path / "cap"
    child = _child(
        f"""
        w = io.CaptureWriter({str(folder)!r})
        print("locked", flush=True)
        sys.stdin.readline()
        os.kill(os.getpid(), signal.SIGKILL)
        """,
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )
    try:
        assert child.stdout.readline().strip() == "locked"
        with pytest.raises(ConfigError, match=rf"another CaptureWriter.*PID {child.pid}"):
            io.CaptureWriter(folder, resume=True)
        child.stdin.write("go\n")
        child.stdin.flush()
    finally:
        assert child.wait(timeout=30) == -signal.SIGKILL
    assert json.loads((folder / "capture.lock").read_text())["pid"] == child.pid  # stale file
    with io.CaptureWriter(folder, resume=True) as w:  # ... does not block
        w.add(_frame(0))
    assert io.capture_length(folder) == 1


@pytest.mark.timeout(120)
@pytest.mark.parametrize("k", [0, 4])
def test_sigkill_mid_manifest_write_loses_no_completed_frame_and_resume_continues(tmp_path, k):
    """A child writes k frames, then is killed with half of frame k's manifest line written."""
    n, folder = 7, tmp_path / "cap"
    child = _child(
        f"""
        import numpy as np
        sys.path.insert(0, {os.path.dirname(__file__)!r})
        from test_capture import _frame
        w = io.CaptureWriter({str(folder)!r})
        for i in range({k}):
            w.add(_frame(i))
        real_write = os.write
        def torn_write(fd, data):
            if fd == w._manifest_fd:
                real_write(fd, bytes(data[: len(data) // 2]))
                os.fsync(fd)
                os.kill(os.getpid(), signal.SIGKILL)
            return real_write(fd, data)
        os.write = torn_write
        w.add(_frame({k}))
        """
    )
    assert child.wait(timeout=60) == -signal.SIGKILL
    assert not (folder / "manifest.jsonl").read_bytes().endswith(b"\n")  # torn mid-line
    assert (folder / "depth" / f"{k:06d}.png").is_file()  # the incomplete frame's images
    with pytest.warns(LabkitWarning, match=rf"torn.*read the {k} complete frames"):
        back = list(io.read_capture(folder))
    assert len(back) == k
    for i, g in enumerate(back):
        _same(g, _frame(i))
    with pytest.warns(LabkitWarning, match=rf"resuming after frame {k - 1} .*removed"):
        w = io.CaptureWriter(folder, resume=True)
    with w:
        assert len(w) == k
        for i in range(k, n):
            w.add(_frame(i))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        back = list(io.read_capture(folder))
    assert len(back) == n
    for i, g in enumerate(back):
        _same(g, _frame(i))


def test_flipped_byte_in_an_image_is_detected(tmp_path):
    folder = _write(tmp_path / "cap", 3)
    p = folder / "color" / "000001.png"
    good = p.read_bytes()
    data = bytearray(good)
    data[len(data) // 2] ^= 0x01
    p.write_bytes(bytes(data))
    frames = io.read_capture(folder)
    _same(next(frames), _frame(0))
    with pytest.raises(DataFormatError, match=r"color/000001\.png.*SHA-256.*frame 1"):
        next(frames)
    p.write_bytes(good)
    (folder / "depth" / "000002.png").unlink()
    with pytest.raises(DataFormatError, match=r"depth/000002\.png.*cannot be read"):
        list(io.read_capture(folder, verify=True))
    unverified = io.read_capture(folder, verify=False)
    _same(next(unverified), _frame(0))
    _same(next(unverified), _frame(1))


def test_torn_or_garbled_manifest_line_warns_and_keeps_the_complete_frames(tmp_path):
    folder = _write(tmp_path / "cap", 4)
    mpath = folder / "manifest.jsonl"
    whole = mpath.read_bytes()
    mpath.write_bytes(whole[:-40])  # the last record torn
    with pytest.warns(LabkitWarning, match=r"line 5 is torn.*read the 3 complete frames"):
        assert len(list(io.read_capture(folder))) == 3
    assert io.capture_length(folder) == 3
    lines = whole.split(b"\n")
    lines[2] = lines[2][:10] + b"#" + lines[2][11:]  # frame 1 garbled: stop there
    mpath.write_bytes(b"\n".join(lines))
    with pytest.warns(LabkitWarning, match=r"line 3 is not a complete.*2 lines after.*read the 1"):
        assert len(list(io.read_capture(folder))) == 1
    mpath.write_bytes(b'{"format": "something else"}\n')
    with pytest.raises(DataFormatError, match=r"manifest\.jsonl:1: not a labkit capture"):
        io.capture_length(folder)


def test_existing_session_needs_resume_and_resume_keeps_its_settings(tmp_path):
    folder = _write(tmp_path / "cap", 2, depth_scale=5000.0, meta={"a": 1})
    with pytest.raises(ConfigError, match=r"already holds a capture.*resume=True"):
        io.CaptureWriter(folder)
    with pytest.raises(ConfigError, match=r"depth_scale=1000.*5000"):
        io.CaptureWriter(folder, resume=True, depth_scale=1000.0)
    with pytest.raises(ConfigError, match=r"meta differs"):
        io.CaptureWriter(folder, resume=True, meta={"a": 2})
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing to repair: no warning
        with io.CaptureWriter(folder, resume=True, meta={"a": 1}) as w:
            assert w.depth_scale == 5000.0 and len(w) == 2
            w.add(_frame(2))
    assert [f.meta["stop"] for f in io.read_capture(folder)] == [0, 1, 2]
    with io.CaptureWriter(tmp_path / "new", resume=True) as w:  # nothing to resume: a new one
        w.add(_frame(0))
    assert io.capture_length(tmp_path / "new") == 1


@pytest.mark.parametrize("where", ["image", "manifest"])
def test_disk_full_is_reported_with_the_path_and_earlier_frames_stay(tmp_path, monkeypatch, where):
    folder = tmp_path / "cap"
    w = io.CaptureWriter(folder)
    for i in range(3):
        w.add(_frame(i))
    real_write = os.write

    def full(fd, data):
        is_manifest = fd == w._manifest_fd
        if is_manifest == (where == "manifest"):
            if is_manifest:
                real_write(fd, bytes(data[:7]))  # a partial line, then the disk is full
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_write(fd, data)

    monkeypatch.setattr(os, "write", full)
    name = "manifest.jsonl" if where == "manifest" else r"depth/000003\.png"
    with pytest.raises(CaptureWriteError, match=rf"{name}.*frame 3.*disk is full.*3 frames"):
        w.add(_frame(3))
    with pytest.raises(OSError) as info:  # also an OSError, with its errno
        w.add(_frame(3))
    assert info.value.errno == errno.ENOSPC and isinstance(info.value, CaptureWriteError)
    monkeypatch.setattr(os, "write", real_write)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the partial manifest line was cut off again
        assert [f.meta["stop"] for f in io.read_capture(folder)] == [0, 1, 2]
    w.add(_frame(3))  # space again: the same writer continues
    w.close()
    assert [f.meta["stop"] for f in io.read_capture(folder)] == [0, 1, 2, 3]


def test_v1_manifest_sessions_still_read(tmp_path):
    folder = tmp_path / "old"
    entries = []
    for i in range(2):
        f = _frame(i)
        io.write_depth_png(folder / "depth" / f"{i:06d}.png", f.depth)
        io.write_color(folder / "color" / f"{i:06d}.png", f.rgb)
        entries.append({
            "depth": f"depth/{i:06d}.png", "color": f"color/{i:06d}.png",
            "intrinsics": INTR.to_dict(), "T_world_cam": f.T_world_cam.tolist(),
            "timestamp": f.timestamp, "meta": f.meta,
        })
    (folder / "manifest.json").write_text(json.dumps(
        {"format": "labkit-capture/1", "depth_scale": 1000.0, "meta": {}, "frames": entries}
    ))
    back = list(io.read_capture(folder))
    assert len(back) == 2 == io.capture_length(folder)
    for i, g in enumerate(back):
        _same(g, _frame(i))
    from labkit import sequences as S

    assert S.detect_format(folder) == "capture" and len(S.open_sequence(folder)) == 2
    with pytest.raises(ConfigError, match=r"already holds a capture \(manifest\.json\)"):
        io.CaptureWriter(folder)
    with pytest.raises(ConfigError, match=r"labkit-capture/1 session cannot be resumed"):
        io.CaptureWriter(folder, resume=True)


def test_sequences_read_a_torn_v2_capture(tmp_path):
    from labkit import sequences as S

    folder = _write(tmp_path / "cap", 3)
    assert S.detect_format(folder) == "capture"
    assert S.detect_format(folder / "manifest.jsonl") == "capture"
    mpath = folder / "manifest.jsonl"
    mpath.write_bytes(mpath.read_bytes()[:-5])
    with pytest.warns(LabkitWarning, match="read the 2 complete frames"):
        seq = S.open_sequence(folder)
    assert len(seq) == 2
    _same(seq[1], _frame(1))
