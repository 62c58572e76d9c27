"""The sequence class, layouts' shared constants and the small text parsers."""

from __future__ import annotations

import dataclasses
import logging
import math
import operator
import os
import re
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from labkit import io
from labkit.camera import Frame, Intrinsics
from labkit.errors import ConfigError, DataFormatError, DatasetNotFoundError

log = logging.getLogger("labkit.sequences")

PathLike = str | os.PathLike

FORMATS = ("tum", "redwood", "frames", "icl-nuim", "capture", "bag")

#: Units per metre of each layout's depth images (``capture``: its manifest; ``bag``: device).
DEFAULT_DEPTH_SCALES: dict[str, float] = {
    "tum": 5000.0,
    "icl-nuim": 5000.0,
    "redwood": 1000.0,
    "frames": 1000.0,
}

#: What each layout needs on disk (for the detection messages).
FORMAT_NEEDS: dict[str, str] = {
    "tum": "rgb.txt + depth.txt ('timestamp path' lines), or associations.txt / assoc.txt",
    "redwood": "color/ + depth/ with trajectory.log, rgbd.match or a camera*.json",
    "frames": "frame-XXXXXX.depth.png files (with .color.png/.jpg, .pose.txt, "
    "camera-intrinsics.txt or intrinsics.K.txt)",
    "icl-nuim": "pose.txt + color/ + depth/ with numbered images (1.png, 2.png, ...)",
    "capture": "manifest.jsonl or manifest.json (a labkit.io.CaptureWriter folder)",
    "bag": "a .bag or .db3 RealSense recording (a file, not a folder)",
}

NOMINAL_FPS = 30.0
TUM_MAX_DT_S = 0.02
GT_MAX_GAP_S = 0.1
_TUM_ASSOC = ("associations.txt", "assoc.txt", "association.txt")
_K_FILES = ("camera-intrinsics.txt", "intrinsics.K.txt")
_FRAME_RE = re.compile(r"^(frame-(\d+))\.depth\.png$")
#: Redwood / Open3D's default PrimeSense camera.
#: The TUM RGB-D benchmark's published colour-camera intrinsics per sensor (fr1, fr2, fr3).
TUM_INTRINSICS = {
    "fr1": Intrinsics(640, 480, 517.3, 516.5, 318.6, 255.3),
    "fr2": Intrinsics(640, 480, 520.9, 521.0, 325.1, 249.7),
    "fr3": Intrinsics(640, 480, 535.4, 539.2, 320.1, 247.6),
}

PRIMESENSE = Intrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)
#: ICL-NUIM's left-handed camera matrix (POV-Ray, negative fy).
ICL_K = np.array([[481.2, 0.0, 319.5], [0.0, -480.0, 239.5], [0.0, 0.0, 1.0]])


# --------------------------------------------------------------------------------------------
# the sequence
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass
class _Item:
    """One frame on disk."""

    name: str
    depth_file: Path
    color_file: Path | None
    timestamp: float


@dataclasses.dataclass
class _Layout:
    """What a reader found, before the checks common to every layout."""

    format: str
    path: Path
    items: list[_Item]
    default_scale: float | None
    intrinsics: Callable[[int, int], Intrinsics] | None  # (width, height) -> the layout's own
    intrinsics_hint: str = ""  # where a layout without intrinsics gets them
    ground_truth: np.ndarray | None = None  # (N, 4, 4), NaN where gt_valid is False
    gt_valid: np.ndarray | None = None  # (N,) bool
    poses: np.ndarray | None = None  # (N, 4, 4) Frame.T_world_cam when not the ground truth
    registered: bool = True  # the layout's claim when colour and depth sizes match
    registration_reason: str = ""
    invalid_values: tuple[float, ...] = ()
    notes: list[str] = dataclasses.field(default_factory=list)
    frame_intrinsics: list[Intrinsics] | None = None
    frame_meta: list[dict[str, Any]] | None = None


class Sequence:
    """A random-access, sized, iterable RGB-D sequence (open one with :func:`open_sequence`).

    Attributes
    ----------
    format : str
        One of ``FORMATS``.
    path : Path
        The folder (or recording file).
    intrinsics : Intrinsics
        Of the depth pixel grid (which registered colour shares).
    depth_scale : float or None, units per metre
        The scale used (None for ``bag``: the device's units, per frame).
    color_registered : bool
        Whether colour lies on the depth pixel grid (usable for colour terms); when False,
        ``Frame.rgb`` is None and ``meta["color_file"]`` names the colour image.
    color_registration : str
        How ``color_registered`` was decided.
    timestamps : (N,) float64, seconds
    ground_truth : (N, 4, 4) float64 or None
        Camera-to-world ground truth per frame; rows where ``gt_valid`` is False are NaN.
    gt_valid : (N,) bool
        Which frames have ground truth (all False without any).
    names : list of str
        Per-frame identifiers (file stems) for messages.
    detected : str
        Which format was used and why (auto-detection's evidence, or "given").
    notes : list of str
        What the reader dropped or assumed (unmatched frames, default intrinsics, ...).
    """

    def __init__(
        self,
        layout: _Layout,
        *,
        intrinsics: Intrinsics,
        depth_scale: float | None,
        color_registered: bool,
        color_registration: str,
        check_plausible: bool,
        detected: str,
    ):
        self.format = layout.format
        self.path = layout.path
        self.intrinsics = intrinsics
        self.depth_scale = depth_scale
        self.color_registered = bool(color_registered)
        self.color_registration = color_registration
        self.detected = detected
        self.notes = list(layout.notes)
        self._layout = layout
        self._items = layout.items
        self._check_plausible = check_plausible
        n = len(layout.items)
        self.timestamps = np.array([it.timestamp for it in layout.items], dtype=np.float64)
        self.names = [it.name for it in layout.items]
        self.gt_valid = (
            np.zeros(n, dtype=bool) if layout.gt_valid is None else layout.gt_valid.copy()
        )
        self.ground_truth = layout.ground_truth if self.gt_valid.any() else None
        if layout.poses is not None:
            self._poses = layout.poses
        else:
            self._poses = np.tile(np.eye(4), (n, 1, 1))
            if self.ground_truth is not None:
                self._poses[self.gt_valid] = self.ground_truth[self.gt_valid]

    # ---- container protocol ---------------------------------------------------------------

    @property
    def has_ground_truth(self) -> bool:
        """Whether any frame has a ground-truth pose."""
        return bool(self.gt_valid.any())

    def __len__(self) -> int:
        return len(self._items)

    def _index(self, i: Any) -> int:
        try:
            k = operator.index(i)
        except TypeError:
            raise TypeError(f"Sequence indices are integers, not {type(i).__name__}") from None
        n = len(self)
        if not -n <= k < n:
            raise IndexError(f"frame {i} of a {n}-frame sequence ({self.path})")
        return k % n

    def __getitem__(self, i: int) -> Frame:
        return self._load(self._index(i))

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self._load(i)

    def describe(self) -> str:
        """One line: format, frame count, size, depth scale, ground truth, colour registration."""
        n = len(self)
        scale = (
            "depth units from the device"
            if self.depth_scale is None
            else f"depth {self.depth_scale:g} units/m"
        )
        k = int(self.gt_valid.sum())
        gt = f"ground truth yes ({k}/{n} frames)" if k else "ground truth no"
        reg = "yes" if self.color_registered else "no"
        size = f"{self.intrinsics.width}x{self.intrinsics.height}"
        return (
            f"{self.format}: {n} frame{'s' if n != 1 else ''} {size}, "
            f"{scale}, {gt}, colour registered {reg} ({self.color_registration}); {self.path}"
        )

    def __repr__(self) -> str:
        return f"<Sequence {self.describe()}>"

    # ---- frames ---------------------------------------------------------------------------

    def _read_depth(self, item: _Item) -> np.ndarray:
        try:
            return io.read_depth(
                item.depth_file,
                self.depth_scale,
                check_plausible=self._check_plausible,
                invalid_values=self._layout.invalid_values,
            )
        except FileNotFoundError as exc:
            if item.depth_file.is_dir():
                raise DataFormatError(
                    f"{item.depth_file}: the depth image of frame {item.name} of {self.path} "
                    "is a folder (or a link to one), not an image. Fix: replace it with the "
                    "frame's 16-bit depth PNG"
                ) from exc
            raise DatasetNotFoundError(
                f"{item.depth_file}: depth image of frame {item.name} of {self.path} is gone "
                "(it was there when the sequence was opened). Fix: restore it, or reopen"
            ) from exc

    def _depth_and_color(self, i: int) -> tuple[np.ndarray, np.ndarray | None]:
        """Depth (metres) and colour (whatever its grid, or None) of frame ``i``."""
        item = self._items[i]
        depth = self._read_depth(item)
        rgb = io.read_color(item.color_file) if item.color_file is not None else None
        return depth, rgb

    def _load(self, i: int) -> Frame:
        item = self._items[i]
        depth = self._read_depth(item)
        intr = (
            self._layout.frame_intrinsics[i]
            if self._layout.frame_intrinsics is not None
            else self.intrinsics
        )
        if depth.shape != (intr.height, intr.width):
            raise ConfigError(
                f"{item.depth_file}: depth is {depth.shape[1]}x{depth.shape[0]} but the "
                f"intrinsics are {intr.width}x{intr.height}. Fix: pass intrinsics= of this "
                "size (Intrinsics.scaled(width, height) resamples a camera)"
            )
        rgb = None
        if self.color_registered and item.color_file is not None:
            rgb = io.read_color(item.color_file)
            if rgb.shape[:2] != depth.shape:
                raise ConfigError(
                    f"{item.color_file}: colour is {rgb.shape[1]}x{rgb.shape[0]}, depth "
                    f"{item.depth_file} is {depth.shape[1]}x{depth.shape[0]}: colour on another "
                    "grid is not registered. Fix: open with color_registered=False"
                )
        meta: dict[str, Any] = dict(self._layout.frame_meta[i]) if self._layout.frame_meta else {}
        meta.update(
            sequence_format=self.format,
            index=i,
            name=item.name,
            depth_file=str(item.depth_file),
            color_file=None if item.color_file is None else str(item.color_file),
            gt_valid=bool(self.gt_valid[i]),
        )
        return Frame(rgb, depth, intr, self._poses[i], item.timestamp, meta)


# --------------------------------------------------------------------------------------------
# small parsers
# --------------------------------------------------------------------------------------------


def _rows(path: Path) -> Iterator[tuple[int, list[str]]]:
    """``(line number, fields)`` of a text file, skipping blank and ``#`` lines."""
    if not path.is_file():
        raise DatasetNotFoundError(f"{path}: no such file")
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        s = line.strip()
        if s and not s.startswith("#"):
            yield lineno, s.replace(",", " ").split()


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _floats(path: Path, lineno: int, fields: list[str], what: str) -> list[float]:
    try:
        vals = [float(v) for v in fields]
    except ValueError as exc:  # the line itself is not quoted: the file may be anything
        bad = sum(1 for v in fields if not _is_number(v))
        raise DataFormatError(
            f"{path}:{lineno}: cannot parse {what}: {bad} of its {len(fields)} fields are not "
            "numbers. Fix: point at a file of this layout (is it the right file?)"
        ) from exc
    if not all(math.isfinite(v) for v in vals):
        raise DataFormatError(
            f"{path}:{lineno}: {what} has NaN/inf. Fix: correct that line or drop that frame"
        )
    return vals


def _require_listed(entries: list[tuple[Path, Path, int]]) -> None:
    """Raise for the first listed file that does not exist: (file, listing, line)."""
    missing = [e for e in entries if not e[0].is_file()]
    if missing:
        f, listing, lineno = missing[0]
        more = f" ({len(missing)} listed files are missing)" if len(missing) > 1 else ""
        where = f"{listing}:{lineno}" if lineno else str(listing)
        raise DataFormatError(
            f"{where} lists {f}, which does not exist{more}. Fix: restore the file, or "
            "remove its entry"
        )


def _number(stem: str) -> int | None:
    m = re.search(r"(\d+)$", stem)
    return int(m.group(1)) if m else None


def _read_pose_txt(path: Path) -> np.ndarray:
    """A 4x4 pose text file (4 rows of 4 numbers)."""
    rows = [_floats(path, ln, f, "a pose row") for ln, f in _rows(path)]
    if len(rows) != 4 or any(len(r) != 4 for r in rows):
        raise DataFormatError(
            f"{path}: a pose file holds 4 rows of 4 numbers (4x4 camera-to-world), got "
            f"{[len(r) for r in rows]}"
        )
    return np.asarray(rows, dtype=np.float64)


def _intrinsics_file(p: Path, width: int, height: int) -> Intrinsics:
    if not p.is_file():
        raise DatasetNotFoundError(
            f"intrinsics={str(p)!r}: no such file. Fix: pass an existing calibration.npz, "
            "Open3D camera JSON or 3x3 K text file"
        )
    suffix = p.suffix.lower()
    if suffix == ".npz":
        try:
            return io.load_calibration(p)
        except ConfigError:  # no image_size in the file: it is the images' own
            return io.load_calibration(p, width, height)
    if suffix == ".json":
        return io.read_open3d_intrinsics(p)
    return io.read_k_matrix(p, width, height)
