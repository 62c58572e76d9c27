"""Fuzz every reader: truncated, bit-flipped and type-confused files.

Each reader, fed a damaged copy of a valid file, must either return a valid result (finite
values, the right shapes and dtypes, rigid poses ...) or raise a
:class:`labkit.errors.LabkitError`. Any other exception is a *crash*; a result that breaks
the reader's contract (or a truncated binary mesh that is accepted) is *silent garbage*.

The short profile here (``FUZZ_EXAMPLES`` cases per reader, derandomised, so CI sees the
same cases every run) runs in ``make test``; ``experiments/benchmarks/fuzz_readers.py`` runs
the long one (10,000 cases per reader by default) with the same targets and mutations.
"""

from __future__ import annotations

import dataclasses
import json
import random
import re
import shutil
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from labkit import io
from labkit.camera import Frame, Intrinsics
from labkit.errors import LabkitError
from labkit.poses import POSE_TOLERANCE

FUZZ_EXAMPLES = 40

KINDS = ("truncate", "flip", "flip_block", "insert", "token", "swap")
#: What a number in a text file is replaced with (type confusion).
TOKENS = ("nan", "inf", "-inf", "-1", "0", "1e999", "1e-320", '"x"', "[]", "{}", "null",
          "true", "", "abc", "999999999999", "-0", "[1, 2]", "\x00", "é")  # fmt: skip


class Garbage(AssertionError):
    """A reader returned a result that breaks its contract."""


@dataclasses.dataclass
class Target:
    """A reader under test: how to make a valid file, read it and check what it returned."""

    name: str
    make: Callable[[Path], Path]  # writes a valid input under a folder, returns the file
    read: Callable[[Path], Any]
    check: Callable[[Any], None]  # raises Garbage
    strict_truncation: bool = False  # any shorter file must be refused (binary meshes)


# --------------------------------------------------------------------------------------------
# Valid inputs
# --------------------------------------------------------------------------------------------

INTR = Intrinsics(32, 24, 30.0, 31.0, 15.5, 11.5)


def _depth_m() -> np.ndarray:
    yy, xx = np.mgrid[0:24, 0:32]
    d = 1.0 + 0.01 * xx + 0.02 * yy
    d[3:5, 7:9] = 0.0
    return d


def _rgb() -> np.ndarray:
    return (np.arange(24 * 32 * 3).reshape(24, 32, 3) % 251).astype(np.uint8)


def _poses(n: int = 5) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.from_euler("xyz", np.linspace(0, 1, 3 * n).reshape(n, 3)).as_matrix()
    T[:, :3, 3] = np.linspace(-1, 1, 3 * n).reshape(n, 3)
    return T


def _mesh():
    import open3d as o3d

    return o3d.geometry.TriangleMesh.create_icosahedron(0.1)


def _make_depth_png(d: Path) -> Path:
    return io.write_depth_png(d / "depth.png", _depth_m(), 1000.0)


def _make_depth_tiff(d: Path) -> Path:
    import cv2

    p = d / "depth.tiff"
    cv2.imwrite(str(p), np.rint(_depth_m() * 1000).astype(np.uint16))
    return p


def _make_color(d: Path) -> Path:
    return io.write_color(d / "color.png", _rgb())


def _make_calibration(d: Path) -> Path:
    intr = Intrinsics(32, 24, 30.0, 31.0, 15.5, 11.5, dist=(0.1, -0.05, 0.0, 0.0, 0.01))
    return io.save_calibration(d / "calibration.npz", intr, rms_px=np.array(0.3))


def _make_cloud(d: Path) -> Path:
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(_mesh().vertices)))
    return io.write_point_cloud(d / "cloud.ply", pcd)


def _make_tum(d: Path) -> Path:
    return io.write_tum_trajectory(d / "groundtruth.txt", np.arange(5) * 0.1 + 1.0, _poses())


def _make_redwood(d: Path) -> Path:
    return io.write_redwood_log(d / "trajectory.log", _poses())


def _make_capture(d: Path) -> Path:
    folder = d / "capture"
    with io.CaptureWriter(folder, depth_scale=1000.0, meta={"rig": "fuzz"}) as w:
        for i, T in enumerate(_poses(2)):
            w.add(Frame(_rgb(), _depth_m().astype(np.float32), INTR, T, timestamp=0.1 * i))
    return folder / io.MANIFEST_LINES


def _make_capture_v1(d: Path) -> Path:
    p = _make_capture(d)
    lines = p.read_text().splitlines()
    head = json.loads(lines[0])
    frames = [json.loads(ln) for ln in lines[1:]]
    v1 = {"format": "labkit-capture/1", "depth_scale": head["depth_scale"], "frames": frames}
    p.unlink()
    (p.parent / io.MANIFEST).write_text(json.dumps(v1))
    return p.parent / io.MANIFEST


def _make_card(d: Path) -> Path:
    from labkit.depth.models import MODEL_DIR

    return Path(shutil.copy(Path(MODEL_DIR) / "dilated_cnn_128x96.json", d))


# --------------------------------------------------------------------------------------------
# Contracts
# --------------------------------------------------------------------------------------------


def _expect(ok: bool, what: str) -> None:
    if not ok:
        raise Garbage(what)


def _check_depth(d: Any) -> None:
    _expect(isinstance(d, np.ndarray) and d.ndim == 2 and d.dtype == np.float32, "depth type")
    _expect(bool(np.all(np.isfinite(d)) and np.all(d >= 0)), "depth not finite and >= 0")


def _check_color(c: Any) -> None:
    ok = isinstance(c, np.ndarray) and c.ndim == 3 and c.shape[2] == 3 and c.dtype == np.uint8
    _expect(ok, "colour is not (H, W, 3) uint8")


def _check_intrinsics(k: Any) -> None:
    _expect(isinstance(k, Intrinsics), "not Intrinsics")
    vals = [k.fx, k.fy, k.cx, k.cy, *k.dist]
    _expect(all(np.isfinite(vals)) and k.fx > 0 and k.width > 0 and k.height > 0, "intrinsics")


def _check_rigid(T: np.ndarray, tol: float = 1e-6) -> None:
    """Rigid poses: trajectory readers project onto rotations (1e-6); a Frame allows 1e-5."""
    _expect(T.ndim == 3 and T.shape[1:] == (4, 4) and bool(np.all(np.isfinite(T))), "poses")
    R = T[:, :3, :3]
    err = np.abs(R @ np.swapaxes(R, 1, 2) - np.eye(3)).max(initial=0)
    _expect(err < tol and bool(np.all(np.linalg.det(R) > 0)), f"non-rigid pose ({err:.3g})")
    last = np.abs(T[:, 3] - [0, 0, 0, 1]).max(initial=0)
    _expect(last < 1e-9, f"last row off by {last:.3g}")


def _check_tum(r: Any) -> None:
    ts, T = r
    _expect(len(ts) == len(T) > 0 and bool(np.all(np.isfinite(ts))), "timestamps")
    _expect(bool(np.all(np.diff(ts) > 0)), "timestamps not increasing")
    _check_rigid(T)


def _check_redwood(r: Any) -> None:
    meta, T = r
    _expect(len(meta) == len(T) > 0, "meta")
    _check_rigid(T)


def _check_geometry(g: Any) -> None:
    pts = np.asarray(g.vertices if hasattr(g, "vertices") else g.points)
    _expect(pts.ndim == 2 and len(pts) > 0 and bool(np.all(np.isfinite(pts))), "vertices")
    if hasattr(g, "triangles") and len(g.triangles):
        tri = np.asarray(g.triangles)
        _expect(tri.min() >= 0 and tri.max() < len(pts), "face index out of range")


def _read_capture(p: Path) -> list[Frame]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return list(io.read_capture(p.parent))


def _check_capture(frames: Any) -> None:
    for f in frames:
        _expect(isinstance(f, Frame), "not a Frame")
        _check_depth(f.depth)
        if f.rgb is not None:
            _check_color(f.rgb)
        _check_intrinsics(f.intrinsics)
        _check_rigid(np.asarray(f.T_world_cam)[None], tol=POSE_TOLERANCE)  # what a Frame allows
        _expect(np.isfinite(f.timestamp), "timestamp")


def _read_manifest(p: Path) -> io.CaptureManifest:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return io.read_capture_manifest(p.parent)


def _check_manifest(m: Any) -> None:
    _expect(isinstance(m, io.CaptureManifest), "not a CaptureManifest")
    _expect(np.isfinite(m.depth_scale) and m.depth_scale > 0, "depth_scale")
    _expect(isinstance(m.meta, dict) and isinstance(m.frames, list), "meta / frames")


def _read_card(p: Path) -> dict:
    from labkit.depth.models import model_card

    return model_card(p.stem, p.parent)


def _check_card(c: Any) -> None:
    _expect(isinstance(c, dict), "card is not a dict")


def _read_mesh(p: Path):
    return io.read_mesh(p)


TARGETS: dict[str, Target] = {
    t.name: t
    for t in [
        Target("depth_png", _make_depth_png,
               lambda p: io.read_depth(p, 1000.0, check_plausible=False), _check_depth),
        Target("depth_tiff", _make_depth_tiff, lambda p: io.read_depth(p, 1000.0), _check_depth),
        Target("color_png", _make_color, io.read_color, _check_color),
        Target("calibration_npz", _make_calibration, io.load_calibration, _check_intrinsics),
        Target("mesh_ply", lambda d: io.write_mesh(d / "m.ply", _mesh()), _read_mesh,
               _check_geometry, strict_truncation=True),
        Target("mesh_stl", lambda d: io.write_mesh(d / "m.stl", _mesh()), _read_mesh,
               _check_geometry, strict_truncation=True),
        Target("mesh_obj", lambda d: io.write_mesh(d / "m.obj", _mesh()), _read_mesh,
               _check_geometry),
        Target("cloud_ply", _make_cloud, io.read_point_cloud, _check_geometry,
               strict_truncation=True),
        Target("tum_trajectory", _make_tum, io.read_tum_trajectory, _check_tum),
        Target("redwood_log", _make_redwood, io.read_redwood_log, _check_redwood),
        Target("capture", _make_capture, _read_capture, _check_capture),
        Target("capture_manifest", _make_capture, _read_manifest, _check_manifest),
        Target("capture_v1", _make_capture_v1, _read_capture, _check_capture),
        Target("open3d_json", lambda d: io.write_open3d_intrinsics(d / "cam.json", INTR),
               io.read_open3d_intrinsics, _check_intrinsics),
        Target("k_matrix", lambda d: io.write_k_matrix(d / "K.txt", INTR),
               lambda p: io.read_k_matrix(p, 32, 24), _check_intrinsics),
        Target("model_card", _make_card, _read_card, _check_card),
    ]
}  # fmt: skip


# --------------------------------------------------------------------------------------------
# Mutations and one case
# --------------------------------------------------------------------------------------------


def mutate(data: bytes, kind: str, seed: int, others: list[bytes]) -> bytes:
    """A damaged copy of ``data``: ``kind`` in :data:`KINDS`, everything else from ``seed``."""
    rng = random.Random(seed)
    n = len(data)
    if kind == "truncate":
        return data[: rng.randrange(n)] if n else data
    if kind == "flip":
        b = bytearray(data)
        for _ in range(rng.choice((1, 1, 2, 8, 64))):
            b[rng.randrange(n)] ^= 1 << rng.randrange(8)
        return bytes(b)
    if kind == "flip_block":
        start, size = rng.randrange(n), rng.choice((16, 256, 4096))
        return data[:start] + bytes(x ^ 0xFF for x in data[start : start + size]) + data[
            start + size :
        ]
    if kind == "insert":
        at = rng.randrange(n + 1)
        return data[:at] + rng.randbytes(rng.choice((1, 4, 100))) + data[at:]
    if kind == "token":  # type confusion: a number becomes another type or an extreme value
        nums = list(re.finditer(rb"-?\d+(\.\d+)?(e[-+]?\d+)?", data))
        if not nums:
            return data[::-1]
        out = data
        for m in sorted(rng.sample(nums, min(len(nums), rng.choice((1, 1, 3)))),
                        key=lambda m: -m.start()):  # fmt: skip
            out = out[: m.start()] + rng.choice(TOKENS).encode() + out[m.end() :]
        return out
    if kind == "swap":  # another reader's valid file, or a prefix of one
        other = rng.choice(others)
        return other[: rng.randrange(1, len(other) + 1)] if rng.random() < 0.5 else other
    raise ValueError(kind)


def run_case(target: Target, path: Path, valid: bytes, damaged: bytes) -> str:
    """Read ``damaged`` written at ``path``: ``"valid"``, ``"labkit_error"``; raise otherwise.

    Raises
    ------
    Garbage
        The reader returned a result that breaks its contract.
    Exception
        Whatever the reader raised that is not a LabkitError (a crash).
    """
    path.write_bytes(damaged)
    try:
        result = target.read(path)
    except LabkitError:
        return "labkit_error"
    finally:
        path.write_bytes(valid)
    if target.strict_truncation and len(damaged) < len(valid) and valid.startswith(damaged):
        raise Garbage(f"{target.name}: a file truncated to {len(damaged)} bytes was accepted")
    target.check(result)
    return "valid"


def prepare(target: Target, folder: Path) -> tuple[Path, bytes]:
    """Write the target's valid file under ``folder``; check it reads; return path and bytes."""
    folder.mkdir(parents=True, exist_ok=True)
    path = target.make(folder)
    valid = path.read_bytes()
    target.check(target.read(path))
    return path, valid


def corpus(folder: Path) -> list[bytes]:
    """One valid file of every target (for type confusion: a file of the wrong kind)."""
    out = []
    for name, t in TARGETS.items():
        out.append(t.make(_fresh(folder / f"corpus_{name}")).read_bytes())
    return out


def _fresh(d: Path) -> Path:
    d.mkdir(parents=True, exist_ok=True)
    return d


# --------------------------------------------------------------------------------------------
# The short profile (Hypothesis)
# --------------------------------------------------------------------------------------------

hypothesis = pytest.importorskip("hypothesis")
st = hypothesis.strategies


@pytest.fixture(scope="module")
def others(tmp_path_factory):
    return corpus(tmp_path_factory.mktemp("fuzz_corpus"))


@pytest.mark.parametrize("name", list(TARGETS))
def test_reader_survives_damaged_input(name, tmp_path, others):
    target = TARGETS[name]
    path, valid = prepare(target, tmp_path / "case")

    @hypothesis.settings(
        max_examples=FUZZ_EXAMPLES,
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=list(hypothesis.HealthCheck),
    )
    @hypothesis.given(kind=st.sampled_from(KINDS), seed=st.integers(0, 2**32 - 1))
    def case(kind, seed):
        run_case(target, path, valid, mutate(valid, kind, seed, others))

    case()


def test_truncated_binary_ply_names_the_counts(tmp_path):
    path, valid = prepare(TARGETS["cloud_ply"], tmp_path)
    path.write_bytes(valid[:-40])
    with pytest.raises(LabkitError, match=r"cloud\.ply: truncated: header says 12 vertices, "
                       r"file holds room for 10"):  # fmt: skip
        io.read_point_cloud(path)
