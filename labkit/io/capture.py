"""Capture sessions: one file per frame and an append-only, fsync'ed manifest."""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import fcntl
import hashlib
import json
import os
import socket
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from labkit.atomic import record_output
from labkit.camera import Frame, Intrinsics
from labkit.errors import (
    CaptureWriteError,
    ConfigError,
    DataFormatError,
    DatasetNotFoundError,
    LabkitError,
    LabkitWarning,
)
from labkit.io._common import PathLike, _read_text
from labkit.io.images import _depth_raw, read_color, read_depth

# --------------------------------------------------------------------------------------------
# Capture sessions
# --------------------------------------------------------------------------------------------

#: The manifest of a labkit-capture/1 session (one JSON document, rewritten per frame): read only.
MANIFEST = "manifest.json"
#: The append-only manifest of a labkit-capture/2 session: a header line, then one line a frame.
MANIFEST_LINES = "manifest.jsonl"
#: Either manifest, newest layout first.
MANIFEST_FILES = (MANIFEST_LINES, MANIFEST)
#: The lock file a :class:`CaptureWriter` holds (``flock``) while it writes a session.
LOCK_FILE = "capture.lock"
CAPTURE_FORMAT = "labkit-capture/2"


def is_capture(path: PathLike) -> bool:
    """Whether ``path`` is a capture folder (it holds ``manifest.jsonl`` or ``manifest.json``)."""
    p = Path(path)
    return any((p / name).is_file() for name in MANIFEST_FILES)


@dataclasses.dataclass
class CaptureManifest:
    """What a capture session's manifest holds, without its images.

    Attributes
    ----------
    path : the manifest file
    format : ``"labkit-capture/2"`` (``manifest.jsonl``) or ``"labkit-capture/1"``
    depth_scale : units per metre of the depth images
    meta : the session's meta
    frames : one dict per complete frame (files, intrinsics, pose, timestamp, meta and, in
        format 2, ``files``: per image file its ``sha256`` and ``bytes``)
    complete_bytes : bytes of the manifest that hold the header and the complete frames
    dropped : why reading stopped before the end of the file (None where nothing was dropped)
    """

    path: Path
    format: str
    depth_scale: float
    meta: dict[str, Any]
    frames: list[dict[str, Any]]
    complete_bytes: int
    dropped: str | None = None

    def __len__(self) -> int:
        return len(self.frames)


def _manifest_file(folder: Path) -> Path:
    for name in MANIFEST_FILES:
        if (folder / name).is_file():
            return folder / name
    raise DatasetNotFoundError(
        f"{folder}: no {MANIFEST_LINES} (or {MANIFEST}); not a labkit capture folder"
    )


def _frame_record(raw: bytes, index: int) -> dict[str, Any] | None:
    """A frame line of a format-2 manifest, or None where it is not a complete record."""
    try:
        e = json.loads(raw)
        ok = (
            isinstance(e, dict)
            and e.get("index") == index
            and isinstance(e.get("depth"), str)
            and isinstance(e.get("files"), dict)
            and e["depth"] in e["files"]
            and ("color" not in e or e["color"] in e["files"])
            and all(
                isinstance(v, dict)
                and isinstance(v.get("sha256"), str)
                and len(v["sha256"]) == 64
                and isinstance(v.get("bytes"), int)
                for v in e["files"].values()
            )
            and all(k in e for k in ("intrinsics", "T_world_cam", "timestamp"))
        )
    except (ValueError, UnicodeDecodeError):
        return None
    return e if ok else None


def _read_manifest_lines(mpath: Path) -> CaptureManifest:
    data = mpath.read_bytes()
    lines = data.split(b"\n")
    try:
        if len(lines) < 2:
            raise ValueError("the header line is incomplete")
        header = json.loads(lines[0])
        if not isinstance(header, dict) or header.get("format") != CAPTURE_FORMAT:
            raise ValueError(f"the first line is not a {CAPTURE_FORMAT} header")
        scale = float(header["depth_scale"])
        meta = header.get("meta") or {}
        if not (scale > 0 and np.isfinite(scale)) or not isinstance(meta, dict):
            raise ValueError("depth_scale must be a finite number > 0 and meta a dict")
    except (ValueError, KeyError, TypeError, RecursionError, OverflowError) as exc:
        raise DataFormatError(
            f"{mpath}:1: not a labkit capture manifest ({exc}). Fix: point at a folder that "
            "CaptureWriter wrote"
        ) from exc
    frames: list[dict[str, Any]] = []
    offset, dropped = len(lines[0]) + 1, None
    for lineno, raw in enumerate(lines[1:-1], 2):
        entry = _frame_record(raw, len(frames))
        if entry is None:
            later = len(lines) - 1 - lineno + (1 if lines[-1] else 0)
            dropped = f"line {lineno} is not a complete frame record ({later} lines after it)"
            break
        frames.append(entry)
        offset += len(raw) + 1
    else:
        if lines[-1]:
            dropped = f"line {len(lines)} is torn (it has no end of line)"
    return CaptureManifest(mpath, CAPTURE_FORMAT, scale, meta, frames, offset, dropped)


def _read_manifest_v1(mpath: Path) -> CaptureManifest:
    text = _read_text(mpath)
    try:
        m = json.loads(text)
        scale = float(m["depth_scale"])
        frames = list(m["frames"])
        meta = m.get("meta") or {}
        if not (scale > 0 and np.isfinite(scale)) or not isinstance(meta, dict):
            raise ValueError("depth_scale must be a finite number > 0 and meta a dict")
        if not all(isinstance(f, dict) for f in frames):
            raise ValueError("every frame must be a JSON object")
    except (ValueError, KeyError, TypeError, AttributeError, RecursionError, OverflowError) as exc:
        raise DataFormatError(f"{mpath}: not a labkit capture manifest ({exc})") from exc
    fmt = str(m.get("format", "labkit-capture/1"))
    return CaptureManifest(mpath, fmt, scale, meta, frames, len(text.encode()))


def read_capture_manifest(folder: PathLike, *, warn: bool = True) -> CaptureManifest:
    """Read a capture session's manifest (no image is opened): its length, scale, meta, frames.

    A format-2 manifest (``manifest.jsonl``) is read up to its first torn or unparseable
    line, which is what a kill or a power cut in the middle of a write leaves; a
    :class:`LabkitWarning` then says how many complete frames were read.

    Raises
    ------
    DatasetNotFoundError
        The folder holds no manifest.
    DataFormatError
        The manifest's header (or a format-1 manifest) cannot be parsed.
    """
    folder = Path(folder)
    mpath = _manifest_file(folder)
    m = _read_manifest_v1(mpath) if mpath.name == MANIFEST else _read_manifest_lines(mpath)
    if m.dropped and warn:
        warnings.warn(
            f"{mpath}: {m.dropped}; read the {len(m.frames)} complete frames before it (a "
            "capture killed or cut off in the middle of a write leaves this). Fix: nothing "
            "for reading; CaptureWriter(folder, resume=True) drops the torn record and "
            f"continues after frame {len(m.frames)}",
            LabkitWarning,
            stacklevel=2,
        )
    return m


def capture_length(folder: PathLike) -> int:
    """Number of complete frames in a capture session (reads only its manifest)."""
    return len(read_capture_manifest(folder, warn=False))


def _verified(folder: Path, m: CaptureManifest, i: int, rel: str) -> Path:
    """``folder / rel`` after checking it against frame ``i``'s checksum in the manifest."""
    p = folder / rel
    want = m.frames[i].get("files", {}).get(rel)
    if want is None:  # format 1: no checksums
        return p
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise DataFormatError(
            f"{p}: frame {i} of {m.path} lists it but it cannot be read ({exc.strerror}). "
            "Fix: restore it from a copy of the session"
        ) from exc
    got = hashlib.sha256(data).hexdigest()
    if len(data) != want["bytes"] or got != want["sha256"]:
        raise DataFormatError(
            f"{p}: {len(data)} bytes with SHA-256 {got[:16]}..., but frame {i} of {m.path} "
            f"wrote {want['bytes']} bytes with SHA-256 {want['sha256'][:16]}...: the file "
            "was changed or damaged after the capture. Fix: restore it from a copy of the "
            f"session (the {i} frames before it are intact)"
        )
    return p


def read_capture(folder: PathLike, *, verify: bool = True) -> Iterator[Frame]:
    """Yield the frames of a capture session written by :class:`CaptureWriter`.

    Each image file is checked against the SHA-256 and size in the manifest (``verify``);
    a torn last record gives a :class:`LabkitWarning` and the complete frames before it.
    Format-1 sessions (``manifest.json``, no checksums) are read as before.

    Raises
    ------
    DataFormatError
        An image file does not match its checksum, or cannot be read (names the file).
    """
    folder = Path(folder)
    m = read_capture_manifest(folder)
    for i, entry in enumerate(m.frames):
        try:
            frame = _capture_frame(folder, m, i, entry, verify)
        except LabkitError:
            raise
        except (KeyError, TypeError, ValueError, IndexError, AttributeError, OverflowError) as exc:
            raise DataFormatError(
                f"{m.path}: frame {i} is not a valid record ({type(exc).__name__}: {exc}). "
                f"Fix: restore the manifest from a copy of the session (the {i} frames "
                "before it are intact)"
            ) from exc
        yield frame


def _capture_frame(
    folder: Path, m: CaptureManifest, i: int, entry: dict[str, Any], verify: bool
) -> Frame:
    """Frame ``i`` of a capture session (its images read, checked against the manifest)."""

    def path(rel: str) -> Path:
        if not isinstance(rel, str):
            raise TypeError(f"file name {rel!r} is not a string")
        return _verified(folder, m, i, rel) if verify else folder / rel

    depth = read_depth(path(entry["depth"]), m.depth_scale, check_plausible=False)
    rgb = read_color(path(entry["color"])) if "color" in entry else None
    timestamp = float(entry["timestamp"])
    T = np.asarray(entry["T_world_cam"], dtype=np.float64)
    if not np.isfinite(timestamp) or T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"timestamp {timestamp!r} and T_world_cam {T.shape} must be finite")
    meta = entry.get("meta", {})
    if not isinstance(meta, dict):
        raise TypeError(f"meta is a {type(meta).__name__}, not an object")
    intr = Intrinsics.from_dict(entry["intrinsics"])
    if not np.all(np.isfinite(intr.dist)):
        raise ValueError(f"the intrinsics' distortion {list(intr.dist)} is not finite")
    return Frame(
        rgb=rgb,
        depth=depth,
        intrinsics=intr,
        T_world_cam=T,
        timestamp=timestamp,
        meta=meta,
    )


def _jsonable(d: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        if isinstance(v, np.ndarray):
            v = v.tolist()
        elif isinstance(v, np.generic):
            v = v.item()
        elif dataclasses.is_dataclass(v) and not isinstance(v, type):
            v = dataclasses.asdict(v)
        out[str(k)] = v
    return out


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _encode_png(img: np.ndarray, what: Path) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise DataFormatError(f"{what}: OpenCV could not encode this image as PNG")
    return buf.tobytes()


def _lock_holder(fd: int) -> str:
    try:
        info = json.loads(os.pread(fd, 4096, 0) or b"{}")
        return f"PID {info['pid']} on host {info['host']}"
    except (OSError, ValueError, KeyError, TypeError):
        return "PID unknown (the holder has not written it yet)"


def _take_lock(folder: Path) -> int:
    """Open and ``flock`` ``folder / LOCK_FILE`` (exclusive, non-blocking); the open fd."""
    path = folder / LOCK_FILE
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        err = CaptureWriteError(f"{path}: cannot create the capture lock ({exc.strerror})")
        err.errno, err.path = exc.errno, path
        raise err from exc
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = _lock_holder(fd)
        os.close(fd)
        raise ConfigError(
            f"{folder}: another CaptureWriter is writing this capture session ({holder}, "
            f"lock {path}). Fix: close that writer or stop that process, or capture into "
            "another folder"
        ) from None
    except OSError as exc:
        os.close(fd)
        err = CaptureWriteError(f"{path}: cannot lock the capture ({exc.strerror})")
        err.errno, err.path = exc.errno, path
        raise err from exc
    info = {"pid": os.getpid(), "host": socket.gethostname()}
    os.ftruncate(fd, 0)
    os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
    return fd


class CaptureWriter:
    """Write a capture session to a folder, one file per frame, as frames arrive.

    Layout: ``color/NNNNNN.png``, ``depth/NNNNNN.png`` (uint16, ``depth_scale`` per metre) and
    ``manifest.jsonl``: a header line (``format``, ``depth_scale``, ``meta``), then one JSON
    line per frame (its files with their SHA-256 and size, intrinsics, pose, timestamp, meta).
    Adding a frame writes and fsyncs its images, then appends and fsyncs one manifest line, so
    a kill or a power cut at any point loses no frame that :meth:`add` returned.

    While it is open the writer holds an exclusive lock (``capture.lock``, ``flock``): a
    second writer on the folder, in this or another process, is refused. The kernel drops
    the lock when the process dies, so a killed capture does not block the next.

    Parameters
    ----------
    folder : the session folder (created)
    depth_scale : units per metre of the depth PNGs (default 1000; on resume, the session's)
    meta : the session's meta (JSON-able; on resume it must match the session's, or be None)
    resume : continue an existing session after its last complete frame (a torn last record
        is dropped and the image files of the incomplete frame removed). Without it, a folder
        that already holds a session is refused.

    Use as a context manager or call :meth:`close`.
    """

    def __init__(
        self,
        folder: PathLike,
        *,
        depth_scale: float | None = None,
        meta: dict | None = None,
        resume: bool = False,
    ):
        self.folder = Path(folder)
        self._lock_fd: int | None = None
        self._manifest_fd: int | None = None
        self._offset = 0
        self._n = 0
        self._broken = False
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise self._error(self.folder, exc, "cannot create the capture folder") from exc
        self._lock_fd = _take_lock(self.folder)
        try:
            if is_capture(self.folder):
                if not resume:
                    name = _manifest_file(self.folder).name
                    raise ConfigError(
                        f"{self.folder} already holds a capture ({name}): choose an empty "
                        "folder, or pass resume=True to continue it"
                    )
                self._resume(depth_scale, meta)
            else:
                self._create(1000.0 if depth_scale is None else float(depth_scale), meta)
        except BaseException:
            self.close()
            raise

    @property
    def manifest_path(self) -> Path:
        return self.folder / MANIFEST_LINES

    def _create(self, depth_scale: float, meta: dict | None) -> None:
        if not depth_scale > 0:
            raise ConfigError(f"depth_scale={depth_scale}: must be > 0 (units per metre)")
        self.depth_scale = depth_scale
        self.meta = _jsonable(meta or {})
        header = {"format": CAPTURE_FORMAT, "depth_scale": depth_scale, "meta": self.meta}
        tmp = self.folder / (MANIFEST_LINES + ".tmp")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            try:
                _write_all(fd, (json.dumps(header) + "\n").encode())
                os.fsync(fd)
            finally:
                os.close(fd)
            os.replace(tmp, self.manifest_path)
            _fsync_dir(self.folder)
            record_output(self.manifest_path)
            self._open_manifest()
        except OSError as exc:
            raise self._error(self.manifest_path, exc, "cannot start the capture") from exc

    def _open_manifest(self) -> None:
        self._manifest_fd = os.open(self.manifest_path, os.O_WRONLY | os.O_APPEND)
        self._offset = os.fstat(self._manifest_fd).st_size

    def _resume(self, depth_scale: float | None, meta: dict | None) -> None:
        mpath = _manifest_file(self.folder)
        if mpath.name != MANIFEST_LINES:
            raise ConfigError(
                f"{mpath}: a labkit-capture/1 session cannot be resumed (no checksums, "
                "rewritten per frame). Fix: capture the rest into a new folder"
            )
        m = _read_manifest_lines(mpath)
        if depth_scale is not None and float(depth_scale) != m.depth_scale:
            raise ConfigError(
                f"depth_scale={depth_scale}: the session in {self.folder} has "
                f"{m.depth_scale:g}. Fix: leave depth_scale out when resuming"
            )
        if meta is not None and json.loads(json.dumps(_jsonable(meta))) != m.meta:
            raise ConfigError(
                f"meta differs from the session's in {mpath} ({m.meta}). Fix: leave meta "
                "out when resuming"
            )
        self.depth_scale, self.meta, self._n = m.depth_scale, m.meta, len(m)
        try:
            self._open_manifest()
            removed = self._drop_incomplete(m)
        except OSError as exc:
            raise self._error(mpath, exc, "cannot repair the capture to resume it") from exc
        if m.dropped or removed:
            warnings.warn(
                f"{mpath}: resuming after frame {len(m) - 1} ({len(m)} complete frames); "
                f"{m.dropped or 'no torn record'}, dropped; {removed} image files of an "
                "incomplete frame removed",
                LabkitWarning,
                stacklevel=3,
            )

    def _drop_incomplete(self, m: CaptureManifest) -> int:
        """Truncate a torn tail of the manifest and remove images of frames past the last."""
        if self._offset > m.complete_bytes:
            os.ftruncate(self._manifest_fd, m.complete_bytes)
            os.fsync(self._manifest_fd)
            self._offset = m.complete_bytes
        removed = 0
        for sub in ("depth", "color"):
            d = self.folder / sub
            if not d.is_dir():
                continue
            for f in d.iterdir():
                if f.stem.isdigit() and int(f.stem) >= len(m):
                    f.unlink()
                    removed += 1
            if removed:
                _fsync_dir(d)
        return removed

    def __enter__(self) -> CaptureWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __len__(self) -> int:
        return self._n

    def add(self, frame: Frame, **extra: Any) -> None:
        """Write ``frame`` (and ``extra`` into its meta); durable on disk when this returns.

        Raises
        ------
        CaptureWriteError
            The disk is full or another OS error stopped the write (names the path; the
            frames before it stay readable).
        """
        if self._manifest_fd is None:
            raise ConfigError(f"{self.folder}: this CaptureWriter is closed")
        if self._broken:
            raise ConfigError(
                f"{self.manifest_path}: an earlier write error left it unrepaired. Fix: "
                f"reopen with CaptureWriter({str(self.folder)!r}, resume=True)"
            )
        import cv2

        i, name = self._n, f"{self._n:06d}.png"
        raw = _depth_raw(frame.depth, self.depth_scale)
        blobs = [("depth", _encode_png(raw, self.folder / "depth" / name))]
        if frame.rgb is not None:
            rgb = np.asarray(frame.rgb)
            if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
                raise ConfigError(f"rgb is {rgb.dtype} {rgb.shape}: expected uint8 (H, W, 3)")
            bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
            blobs.append(("color", _encode_png(bgr, self.folder / "color" / name)))
        entry: dict[str, Any] = {"index": i}
        files: dict[str, dict[str, Any]] = {}
        for key, data in blobs:
            rel = f"{key}/{name}"
            self._write_file(rel, data)
            entry[key] = rel
            files[rel] = {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}
        entry |= {
            "intrinsics": frame.intrinsics.to_dict(),
            "T_world_cam": np.asarray(frame.T_world_cam).tolist(),
            "timestamp": float(frame.timestamp),
            "meta": _jsonable(frame.meta | extra),
            "files": files,
        }
        self._append((json.dumps(entry, separators=(",", ":")) + "\n").encode())
        self._n += 1

    def _write_file(self, rel: str, data: bytes) -> None:
        path = self.folder / rel
        try:
            if not path.parent.is_dir():
                path.parent.mkdir()
                _fsync_dir(self.folder)
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            try:
                _write_all(fd, data)
                os.fsync(fd)
            finally:
                os.close(fd)
            _fsync_dir(path.parent)
        except OSError as exc:
            raise self._error(path, exc) from exc
        record_output(path)  # a frame is listed in the manifest only after this

    def _append(self, line: bytes) -> None:
        fd = self._manifest_fd
        try:
            _write_all(fd, line)
            os.fsync(fd)
        except OSError as exc:
            try:  # a partial line would glue itself to the next frame's: cut it off
                os.ftruncate(fd, self._offset)
                os.fsync(fd)
            except OSError:
                self._broken = True
            raise self._error(self.manifest_path, exc) from exc
        self._offset += len(line)

    def _error(self, path: Path, exc: OSError, doing: str | None = None) -> CaptureWriteError:
        what = "the disk is full" if exc.errno == errno.ENOSPC else (exc.strerror or str(exc))
        if doing is None:
            doing = f"could not write frame {self._n} of the capture"
            safe = (
                f"The {self._n} frames before it are safe in {self.folder} (read_capture "
                "reads them). Fix: free space or fix the device, then continue with "
                f"CaptureWriter({str(self.folder)!r}, resume=True)"
            )
        else:
            safe = "Fix: free space, fix the permissions or the device, or use another folder"
        err = CaptureWriteError(f"{path}: {doing}: {what}. {safe}")
        err.errno, err.path = exc.errno, path
        return err

    def close(self) -> None:
        """Close the manifest and release the lock (every frame added is already durable)."""
        fd, self._manifest_fd = self._manifest_fd, None
        if fd is not None:
            os.close(fd)
        lock, self._lock_fd = self._lock_fd, None
        if lock is not None:
            with contextlib.suppress(OSError):
                os.ftruncate(lock, 0)
            os.close(lock)  # releases the flock

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.close()
