"""RGB-D sequences on disk: one random-access reader for the common dataset layouts.

:func:`open_sequence` reads a folder (or a recording) as a :class:`Sequence`: sized, indexable
and iterable, each item a :class:`labkit.camera.Frame` in labkit's conventions (depth float32
metres with 0 = invalid, OpenCV axes, ``T_world_cam`` camera-to-world). Layouts (``FORMATS``):

``tum``
    TUM RGB-D: ``rgb.txt`` + ``depth.txt`` (``timestamp path`` lines), associated like TUM's
    ``associate.py`` (each depth frame with the nearest unused colour frame within 0.02 s;
    unmatched frames dropped and counted in ``Sequence.notes``), or an association file
    (``associations.txt`` / ``assoc.txt``: ``t_rgb rgb t_depth depth`` or depth first, told
    apart by the paths). ``groundtruth.txt`` is interpolated to each depth timestamp (linear
    translation, SLERP rotation); frames whose nearest ground-truth sample is more than 0.1 s
    away, or outside its time span, have none (``gt_valid``). 5000 units per metre.
    Intrinsics: ``calibration.npz`` in the folder (as :func:`write_sequence` writes), else
    the fr1/fr2/fr3 defaults from the folder name (``freiburg2`` or ``fr2``), else pass
    ``intrinsics=``.
``redwood``
    ``color/``, ``depth/``, ``rgbd.match`` (``depth/x.png color/y.jpg`` lines; without it
    files are paired by their number), ``trajectory.log`` (optional, camera-to-world),
    ``camera*.json`` (Open3D; without one the PrimeSense default 525/525/319.5/239.5 with a
    warning). 1000 units per metre.
``frames``
    3DMatch / 7-Scenes / tsdf-fusion: ``frame-XXXXXX.{color.png|color.jpg, depth.png,
    pose.txt}`` (numbers need not be contiguous), ``camera-intrinsics.txt`` or
    ``intrinsics.K.txt`` (3x3, in the folder or its parent). Millimetres; 65535 = invalid.
``icl-nuim``
    ``color/N.png``, ``depth/N.png``, ``pose.txt`` (``tx ty tz qx qy qz qw`` per frame, or
    with a leading timestamp), 5000 per metre, the left-handed ``fy = -480`` camera converted
    with :func:`labkit.camera.left_handed_to_opencv` (poses mirrored ``F T F``).
``capture``
    A labkit capture (``manifest.jsonl``, or an older ``manifest.json``;
    :class:`labkit.io.CaptureWriter`), read up to a torn last record. The manifest's
    ``T_world_cam`` is the pose the rig *believed* and becomes ``Frame.T_world_cam``; it is
    ground truth only where labkit wrote it as such: a frame whose meta holds
    ``T_world_cam_true`` (``writer.add(frame, T_world_cam_true=gt.T_world_cam)``) has that
    as its ground truth, and a manifest whose meta says ``"poses_are_ground_truth": true``
    makes every pose ground truth. Otherwise there is none.
``bag``
    A RealSense ``.bag`` / ``.db3`` played through
    :meth:`labkit.devices.realsense.RealSenseCamera.from_file` (depth aligned to colour).
    Opening plays the file once to count the frames (nothing is kept). Iterating plays it once
    more; ``seq[i]`` replays from the start up to frame ``i`` (cost grows with ``i``: iterate
    rather than index long recordings).

Frames without timestamps in their layout (redwood, frames, icl-nuim) get ``number / 30``
seconds (the nominal 30 Hz of those sensors). Frames carry the ground-truth pose as
``T_world_cam`` where the layout has one (identity elsewhere; ``capture``: see above), and
``meta`` with ``sequence_format``, ``index``, ``name``, ``depth_file``, ``color_file`` and
``gt_valid``. When colour is not registered to the depth grid, ``Frame.rgb`` is None and the
colour stays reachable through ``meta["color_file"]``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import logging
import math
import numbers
import operator
import os
import re
import time
import warnings
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from labkit import io
from labkit.atomic import atomic_write_text
from labkit.camera import Frame, Intrinsics, left_handed_to_opencv, orthonormalize_poses
from labkit.devices.realsense import RealSenseCamera
from labkit.errors import ConfigError, DataFormatError, DatasetNotFoundError, LabkitWarning
from labkit.progress import progress

__all__ = [
    "FORMATS",
    "DEFAULT_DEPTH_SCALES",
    "Sequence",
    "open_sequence",
    "detect_format",
    "write_sequence",
    "check_color_registration",
    "RegistrationCheck",
]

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
# opening
# --------------------------------------------------------------------------------------------


def open_sequence(
    path: PathLike,
    format: str = "auto",
    depth_scale: float | None = None,
    intrinsics: Intrinsics | PathLike | None = None,
    *,
    color_registered: bool | None = None,
    stride: int = 1,
    max_frames: int | None = None,
    check_plausible: bool = True,
) -> Sequence:
    """Open an RGB-D sequence on disk.

    Parameters
    ----------
    path : folder of the layout, or a ``.bag`` / ``.db3`` recording
    format : ``"auto"`` or one of ``FORMATS``
        ``"auto"`` recognises the layout from its files (see :func:`detect_format`).
    depth_scale : float, units per metre, optional
        Overrides the layout's convention (tum/icl-nuim 5000, redwood 1000, frames 1000,
        capture: its manifest). The first frame is checked at once: a scale that makes its
        median depth implausible indoors is refused, naming the file.
    intrinsics : Intrinsics or path, optional
        An :class:`Intrinsics`, or a file: ``calibration.npz``, an Open3D camera JSON, or a
        3x3 camera-matrix text file. Default: the layout's own.
    color_registered : bool, optional
        Whether colour is on the depth pixel grid. None: different sizes mean not registered;
        equal sizes mean registered, except a 7-Scenes folder (whose colour and depth come from
        two uncalibrated cameras). The measured check is :func:`check_color_registration`.
    stride : int
        Keep every ``stride``-th frame.
    max_frames : int, optional
        Keep at most this many frames (after ``stride``).
    check_plausible : bool
        Passed to :func:`labkit.io.read_depth` for every frame.

    Returns
    -------
    Sequence

    Raises
    ------
    DataFormatError
        Unrecognised or broken layout (the message names the file, line and fix).
    ConfigError
        A bad parameter, or intrinsics that do not fit the depth images.
    DatasetNotFoundError
        ``path`` does not exist.
    """
    p = Path(path).expanduser()
    if not p.exists():
        raise DatasetNotFoundError(
            f"{p}: no such file or folder. Fix: pass the folder of a sequence "
            f"({', '.join(FORMATS)}) or a .bag/.db3 recording"
        )
    if not (isinstance(stride, int) and stride >= 1):
        raise ConfigError(f"stride={stride!r}: must be an integer >= 1")
    if max_frames is not None and not (isinstance(max_frames, int) and max_frames >= 1):
        raise ConfigError(f"max_frames={max_frames!r}: must be None or an integer >= 1")
    if depth_scale is not None and not (
        isinstance(depth_scale, numbers.Real)
        and not isinstance(depth_scale, bool)
        and depth_scale > 0
        and math.isfinite(depth_scale)
    ):
        raise ConfigError(f"depth_scale={depth_scale!r}: must be a positive number (units/m)")
    if format == "auto":
        fmt, why = _detect(p)
        detected = f"auto: {fmt} ({why})"
        log.info("%s: detected format %r (%s)", p, fmt, why)
    elif format in FORMATS:
        fmt, detected = format, f"given: format={format!r}"
    else:
        raise ConfigError(f"format={format!r}: choose 'auto' or one of {', '.join(FORMATS)}")
    if fmt == "bag":
        return _open_bag(p, intrinsics, color_registered, stride, max_frames, detected)
    readers = {
        "tum": _read_tum,
        "redwood": _read_redwood,
        "frames": _read_frames,
        "icl-nuim": _read_icl,
        "capture": _read_capture,
    }
    if p.is_file() and not (fmt == "tum" and p.suffix == ".txt"):
        if fmt == "capture" and p.name in io.MANIFEST_FILES:
            p = p.parent
        else:
            raise ConfigError(f"{p}: format {fmt!r} reads a folder; pass the folder holding it")
    layout = readers[fmt](p)
    layout = _subsample(layout, stride, max_frames)
    return _finish(layout, depth_scale, intrinsics, color_registered, check_plausible, detected)


def _subsample(layout: _Layout, stride: int, max_frames: int | None) -> _Layout:
    n = len(layout.items)
    if n == 0:
        raise DataFormatError(f"{layout.path}: the {layout.format} layout lists no frames")
    keep = np.arange(0, n, stride)[:max_frames]
    if len(keep) == n:
        return layout

    def pick(a):
        return None if a is None else a[keep]

    def pick_list(a):
        return None if a is None else [a[k] for k in keep]

    return dataclasses.replace(
        layout,
        items=pick_list(layout.items),
        ground_truth=pick(layout.ground_truth),
        gt_valid=pick(layout.gt_valid),
        poses=pick(layout.poses),
        frame_intrinsics=pick_list(layout.frame_intrinsics),
        frame_meta=pick_list(layout.frame_meta),
    )


def _finish(
    layout: _Layout,
    depth_scale: float | None,
    intrinsics: Intrinsics | PathLike | None,
    color_registered: bool | None,
    check_plausible: bool,
    detected: str,
) -> Sequence:
    """The checks at open time: scale on the first frame, intrinsics size, colour grid."""
    scale = float(depth_scale) if depth_scale is not None else layout.default_scale
    first = layout.items[0]
    depth0 = io.read_depth(
        first.depth_file,
        scale,
        check_plausible=check_plausible,
        invalid_values=layout.invalid_values,
    )
    h, w = depth0.shape
    intr, source = _resolve_intrinsics(intrinsics, layout, w, h)
    if intr.size != (w, h):
        raise ConfigError(
            f"{source}: the intrinsics are {intr.width}x{intr.height} but the depth images "
            f"({first.depth_file}) are {w}x{h}. Fix: pass intrinsics of this camera mode, or "
            f"intr.scaled({w}, {h}) (labkit.camera.Intrinsics.scaled) where the images were "
            "resampled"
        )
    if intrinsics is not None and layout.frame_intrinsics is not None:
        layout.frame_intrinsics = None  # the caller's intrinsics replace the per-frame ones
    with_color = next((it for it in layout.items if it.color_file is not None), first)
    registered, reason = _registration(layout, color_registered, with_color, (w, h))
    seq = Sequence(
        layout,
        intrinsics=intr,
        depth_scale=scale,
        color_registered=registered,
        color_registration=reason,
        check_plausible=check_plausible,
        detected=detected,
    )
    log.info("opened %s", seq.describe())
    return seq


def _registration(
    layout: _Layout, claim: bool | None, first: _Item, depth_size: tuple[int, int]
) -> tuple[bool, str]:
    """``(registered, reason)`` from the caller's claim, the sizes and the layout."""
    if first.color_file is None:
        if claim:
            raise ConfigError(
                f"color_registered=True but {layout.path} has no colour images for "
                f"{first.name}. Fix: leave color_registered=None"
            )
        return False, "no colour images"
    size = _image_size(first.color_file)
    w, h = depth_size
    if claim is True:
        if size != depth_size:
            raise ConfigError(
                f"color_registered=True but colour {first.color_file} is {size[0]}x{size[1]} "
                f"and depth {first.depth_file} is {w}x{h}: colour on another grid is not "
                "registered. Fix: pass color_registered=False (or None)"
            )
        return True, "color_registered=True given"
    if claim is False:
        return False, "color_registered=False given"
    if size != depth_size:
        reason = f"colour {size[0]}x{size[1]} and depth {w}x{h} differ"
        log.info("%s: colour not registered: %s", layout.path, reason)
        return False, reason
    log.info(
        "%s: colour registered=%s: %s", layout.path, layout.registered, layout.registration_reason
    )
    return layout.registered, layout.registration_reason


def _image_size(path: Path) -> tuple[int, int]:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DataFormatError(f"{path}: not an image OpenCV can read")
    return img.shape[1], img.shape[0]


def _resolve_intrinsics(
    arg: Intrinsics | PathLike | None, layout: _Layout, width: int, height: int
) -> tuple[Intrinsics, str]:
    """The intrinsics to use and where they came from (for messages)."""
    if isinstance(arg, Intrinsics):
        return arg, "intrinsics="
    if isinstance(arg, str | os.PathLike):
        return _intrinsics_file(Path(arg), width, height), str(arg)
    if arg is not None:
        raise ConfigError(
            f"intrinsics={arg!r}: pass an labkit.camera.Intrinsics, a calibration.npz, an "
            "Open3D camera JSON or a 3x3 camera-matrix text file"
        )
    if layout.intrinsics is None:
        raise ConfigError(
            f"{layout.path}: the {layout.format} layout holds no intrinsics"
            + (f" ({layout.intrinsics_hint})" if layout.intrinsics_hint else "")
            + ". Fix: pass intrinsics=Intrinsics(...) or intrinsics=FILE (calibration.npz, "
            "Open3D camera JSON, 3x3 K text), or --intrinsics FILE on the command line"
        )
    return layout.intrinsics(width, height), f"{layout.path} ({layout.format} intrinsics)"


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


# --------------------------------------------------------------------------------------------
# detection
# --------------------------------------------------------------------------------------------


def _numbered(folder: Path) -> bool:
    return folder.is_dir() and any(
        f.stem.isdigit() and f.suffix.lower() == ".png" for f in folder.iterdir()
    )


def _evidence(p: Path) -> dict[str, str]:
    """Per format, the files that suggest it (only formats with some evidence)."""
    if p.is_file():
        if p.suffix.lower() in (".bag", ".db3"):
            return {"bag": f"a {p.suffix} file"}
        if p.name in io.MANIFEST_FILES:
            return {"capture": p.name}
        if p.suffix == ".txt":
            return {"tum": f"an association file {p.name}"}
        return {}
    ev: dict[str, str] = {}
    if io.is_capture(p):
        ev["capture"] = next(n for n in io.MANIFEST_FILES if (p / n).is_file())
    assoc = [n for n in _TUM_ASSOC if (p / n).is_file()]
    if assoc:
        ev["tum"] = assoc[0]
    elif (p / "depth.txt").is_file():
        ev["tum"] = "rgb.txt and depth.txt" if (p / "rgb.txt").is_file() else "depth.txt"
    red = [n for n in ("trajectory.log", "rgbd.match") if (p / n).is_file()]
    cams = sorted(f.name for f in p.glob("camera*.json"))
    if red or ((p / "color").is_dir() and (p / "depth").is_dir() and cams):
        ev["redwood"] = ", ".join(red) if red else f"color/, depth/ and {cams[0]}"
    if any(_FRAME_RE.match(f.name) for f in p.glob("frame-*.depth.png")):
        ev["frames"] = "frame-*.depth.png files"
    if (p / "pose.txt").is_file() and (p / "color").is_dir() and _numbered(p / "depth"):
        ev["icl-nuim"] = "pose.txt, color/ and numbered depth/ images"
    return ev


def _detect(p: Path) -> tuple[str, str]:
    ev = _evidence(p)
    needs = "; ".join(f"{k}: {v}" for k, v in FORMAT_NEEDS.items())
    if len(ev) == 1:
        return next(iter(ev.items()))
    if not ev:
        raise DataFormatError(
            f"{p}: no known RGB-D layout. Each format needs - {needs}. "
            "Fix: point at such a folder, or give --format (format= in Python), one of "
            + ", ".join(FORMATS)
        )
    found = "; ".join(f"{k} ({v})" for k, v in ev.items())
    raise DataFormatError(
        f"{p}: ambiguous layout, it looks like {found}. Fix: give --format (format= in "
        f"Python), one of {', '.join(ev)}. Each format needs - {needs}"
    )


def detect_format(path: PathLike) -> str:
    """The layout of ``path`` (one of ``FORMATS``), recognised from its files.

    A ``.bag``/``.db3`` file is ``bag``; a folder with ``manifest.jsonl`` (or ``.json``) is
    ``capture``;
    ``rgb.txt`` + ``depth.txt`` or an association file is ``tum``; ``trajectory.log``,
    ``rgbd.match``, or ``color/`` + ``depth/`` with a ``camera*.json`` is ``redwood``;
    ``frame-*.depth.png`` is ``frames``; ``pose.txt`` + ``color/`` + numbered ``depth/``
    images is ``icl-nuim``.

    Raises
    ------
    DataFormatError
        Nothing matches, or several layouts do (the message lists what each format needs
        and says to pass ``format=``).
    """
    p = Path(path).expanduser()
    if not p.exists():
        raise DatasetNotFoundError(f"{p}: no such file or folder")
    return _detect(p)[0]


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


# --------------------------------------------------------------------------------------------
# TUM RGB-D
# --------------------------------------------------------------------------------------------


def _tum_list(path: Path) -> list[tuple[float, Path, int]]:
    out = []
    for lineno, f in _rows(path):
        if len(f) < 2:
            raise DataFormatError(
                f"{path}:{lineno}: expected 'timestamp path', got {len(f)} field(s)"
            )
        t = _floats(path, lineno, f[:1], "the timestamp")[0]
        out.append((t, path.parent / f[1], lineno))
    return out


def _kind(rel: str) -> str | None:
    head = rel.replace("\\", "/").split("/")[0].lower()
    if "depth" in head:
        return "depth"
    if any(k in head for k in ("rgb", "color", "colour", "image")):
        return "rgb"
    return None


def _tum_association(path: Path) -> list[tuple[float, Path, Path, int]]:
    """``(t_depth, depth, rgb, line)`` of an association file, either column order."""
    out = []
    for lineno, f in _rows(path):
        if len(f) < 4:
            raise DataFormatError(
                f"{path}:{lineno}: an association line is 't_rgb rgb_path t_depth depth_path' "
                f"(or depth first), got {len(f)} fields"
            )
        kinds = (_kind(f[1]), _kind(f[3]))
        if kinds == ("rgb", "depth"):
            t, d, c = f[2], f[3], f[1]
        elif kinds == ("depth", "rgb"):
            t, d, c = f[0], f[1], f[3]
        else:
            raise DataFormatError(
                f"{path}:{lineno}: cannot tell the depth path from the colour path in "
                f"{f[1]!r} and {f[3]!r} (expected them under depth/ and rgb/). Fix: write the "
                "association as 't_rgb rgb/x.png t_depth depth/y.png'"
            )
        tt = _floats(path, lineno, [t], "the timestamp")[0]
        out.append((tt, path.parent / d, path.parent / c, lineno))
    return out


def _associate(t_a: np.ndarray, t_b: np.ndarray, max_dt: float) -> list[tuple[int, int]]:
    """One-to-one pairs ``(i, j)`` with ``|t_a[i] - t_b[j]| < max_dt``, closest first
    (the rule of TUM's ``associate.py``), sorted by ``i``."""
    order = np.argsort(t_b, kind="stable")
    tb = t_b[order]
    lo = np.searchsorted(tb, t_a - max_dt, "left")
    hi = np.searchsorted(tb, t_a + max_dt, "right")
    cand = []
    for i, (a, b) in enumerate(zip(lo, hi, strict=True)):
        for k in range(a, b):
            d = abs(t_a[i] - tb[k])
            if d < max_dt:
                cand.append((d, i, int(order[k])))
    cand.sort()
    used_a: set[int] = set()
    used_b: set[int] = set()
    pairs = []
    for _, i, j in cand:
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            pairs.append((i, j))
    return sorted(pairs)


def _interpolate_poses(
    t: np.ndarray, t_gt: np.ndarray, T_gt: np.ndarray, max_gap: float = GT_MAX_GAP_S
) -> tuple[np.ndarray, np.ndarray]:
    """Ground truth at times ``t``: linear translation, SLERP rotation.

    Returns ``(poses (N, 4, 4) NaN where invalid, valid (N,) bool)``; a time is valid inside
    the ground truth's span with a sample within ``max_gap`` seconds.
    """
    from scipy.spatial.transform import Rotation, Slerp

    order = np.argsort(t_gt, kind="stable")
    t_gt, T_gt = t_gt[order], T_gt[order]
    keep = np.concatenate([[True], np.diff(t_gt) > 0])
    t_gt, T_gt = t_gt[keep], T_gt[keep]
    idx = np.clip(np.searchsorted(t_gt, t), 1, max(len(t_gt) - 1, 1))
    near = np.minimum(np.abs(t - t_gt[idx - 1]), np.abs(t - t_gt[np.minimum(idx, len(t_gt) - 1)]))
    valid = (t >= t_gt[0]) & (t <= t_gt[-1]) & (near <= max_gap)
    out = np.full((len(t), 4, 4), np.nan)
    if not valid.any():
        return out, valid
    tv = t[valid]
    P = np.tile(np.eye(4), (len(tv), 1, 1))
    if len(t_gt) == 1:
        P[:] = T_gt[0]
    else:
        P[:, :3, :3] = Slerp(t_gt, Rotation.from_matrix(T_gt[:, :3, :3]))(tv).as_matrix()
        for k in range(3):
            P[:, k, 3] = np.interp(tv, t_gt, T_gt[:, k, 3])
    out[valid] = P
    return out, valid


def _tum_pairs(folder: Path, assoc: Path | None, notes: list[str]):
    """``(t_depth, depth, rgb or None, listing, line)`` per frame, in time order."""
    if assoc is not None:
        return [(t, d, c, assoc, ln) for t, d, c, ln in _tum_association(assoc)]
    depth_txt = folder / "depth.txt"
    depths = _tum_list(depth_txt)
    rgb_txt = folder / "rgb.txt"
    if not rgb_txt.is_file():
        notes.append("no rgb.txt: depth only")
        return [(t, d, None, depth_txt, ln) for t, d, ln in depths]
    rgbs = _tum_list(rgb_txt)
    pairs = _associate(
        np.array([t for t, _, _ in depths]), np.array([t for t, _, _ in rgbs]), TUM_MAX_DT_S
    )
    dropped = len(depths) - len(pairs)
    if dropped:
        msg = (
            f"{dropped} of {len(depths)} depth frames have no colour frame within "
            f"{TUM_MAX_DT_S} s in rgb.txt and were dropped"
        )
        notes.append(msg)
        log.warning("%s: %s", folder, msg)
    return [(depths[i][0], depths[i][1], rgbs[j][1], depth_txt, depths[i][2]) for i, j in pairs]


def _fixed(intr: Intrinsics) -> Callable[[int, int], Intrinsics]:
    return lambda w, h: intr


def _tum_intrinsics(folder: Path) -> tuple[Callable[[int, int], Intrinsics] | None, str]:
    calib = folder / "calibration.npz"
    if calib.is_file():
        return (lambda w, h: io.load_calibration(calib)), str(calib)

    for part in (folder.name, folder.parent.name):
        m = re.search(r"(?:freiburg|fr)([123])(?!\d)", part.lower())
        if m:
            key = f"fr{m.group(1)}"
            return _fixed(TUM_INTRINSICS[key]), f"TUM {key} defaults (folder name)"
    return None, "no calibration.npz, and no fr1/fr2/fr3 in the folder name"


def _read_tum(path: Path) -> _Layout:
    folder, assoc = (path.parent, path) if path.is_file() else (path, None)
    if assoc is None:
        assoc = next((folder / n for n in _TUM_ASSOC if (folder / n).is_file()), None)
    notes: list[str] = []
    rows = sorted(_tum_pairs(folder, assoc, notes), key=lambda r: r[0])
    listed = [(d, lst, ln) for _, d, _, lst, ln in rows]
    listed += [(c, lst, ln) for _, _, c, lst, ln in rows if c is not None]
    _require_listed(listed)
    items = [_Item(d.stem, d, c, t) for t, d, c, _, _ in rows]
    gt = valid = None
    gt_file = folder / "groundtruth.txt"
    if gt_file.is_file() and items:
        t_gt, T_gt = io.read_tum_trajectory(gt_file)
        gt, valid = _interpolate_poses(np.array([it.timestamp for it in items]), t_gt, T_gt)
        if not valid.all():
            notes.append(
                f"{int((~valid).sum())} of {len(items)} frames lie outside groundtruth.txt's "
                f"coverage (no sample within {GT_MAX_GAP_S} s): no ground truth for them"
            )
    intr, hint = _tum_intrinsics(folder)
    if intr is not None:
        notes.append(f"intrinsics: {hint}")
    return _Layout(
        "tum",
        folder,
        items,
        DEFAULT_DEPTH_SCALES["tum"],
        intr,
        intrinsics_hint=hint,
        ground_truth=gt,
        gt_valid=valid,
        registration_reason="TUM depth is registered to colour by the benchmark",
        notes=notes,
    )


# --------------------------------------------------------------------------------------------
# Redwood
# --------------------------------------------------------------------------------------------


def _rgbd_match(match: Path) -> list[tuple[Path, Path, int]]:
    out = []
    for lineno, f in _rows(match):
        if len(f) < 2:
            raise DataFormatError(f"{match}:{lineno}: expected 'depth/x.png color/y.jpg'")
        out.append((match.parent / f[0], match.parent / f[1], lineno))
    for key, what in ((0, "depth"), (1, "colour")):
        nums = [_number(r[key].stem) for r in out]
        if None in nums:
            continue
        for a, b, r in zip(nums, nums[1:], out[1:], strict=False):
            if b <= a:
                raise DataFormatError(
                    f"{match}:{r[2]}: {what} file {r[key].name} does not follow the previous "
                    f"line's (numbers must increase). Fix: sort rgbd.match by frame"
                )
    _require_listed([(d, match, ln) for d, _, ln in out] + [(c, match, ln) for _, c, ln in out])
    return out


def _pair_by_number(folder: Path, notes: list[str]) -> list[tuple[Path, Path | None, int]]:
    def numbered(sub: str, exts: tuple[str, ...]) -> dict[int, Path]:
        d = folder / sub
        files = sorted(d.iterdir()) if d.is_dir() else []
        return {
            n: f for f in files if f.suffix.lower() in exts and (n := _number(f.stem)) is not None
        }

    depths = numbered("depth", (".png",))
    colors = numbered("color", (".jpg", ".jpeg", ".png"))
    if not depths:
        raise DataFormatError(f"{folder / 'depth'}: no numbered depth PNGs")
    unmatched = sorted(set(depths) - set(colors))
    if colors and unmatched:
        notes.append(f"{len(unmatched)} depth images have no colour image of the same number")
    return [(depths[n], colors.get(n), 0) for n in sorted(depths)]


def _redwood_intrinsics(folder: Path, notes: list[str]) -> Callable[[int, int], Intrinsics]:
    cams = sorted(folder.glob("camera*.json"))

    def load(w: int, h: int) -> Intrinsics:
        if len(cams) == 1:
            return io.read_open3d_intrinsics(cams[0])
        if len(cams) > 1:
            raise DataFormatError(
                f"{folder}: several camera JSON files ({', '.join(c.name for c in cams)}). "
                "Fix: give --intrinsics FILE (intrinsics= in Python) with the right one"
            )
        warnings.warn(
            f"{folder}: no camera*.json; using the PrimeSense default (fx=fy=525, cx=319.5, "
            "cy=239.5). Pass intrinsics= if this is another camera",
            LabkitWarning,
            stacklevel=4,
        )
        notes.append("intrinsics: PrimeSense default (no camera*.json)")
        return PRIMESENSE

    return load


def _read_redwood(folder: Path) -> _Layout:
    notes: list[str] = []
    match = folder / "rgbd.match"
    pairs = _rgbd_match(match) if match.is_file() else _pair_by_number(folder, notes)
    items = []
    for i, (d, c, _) in enumerate(pairs):
        n = _number(d.stem)
        items.append(_Item(d.stem, d, c, (i if n is None else n) / NOMINAL_FPS))
    gt = valid = None
    traj = folder / "trajectory.log"
    if traj.is_file():
        _, poses = io.read_redwood_log(traj)
        if len(poses) != len(items):
            raise DataFormatError(
                f"{traj}: {len(poses)} poses for {len(items)} frames"
                f"{' in ' + str(match) if match.is_file() else ''}. Fix: one pose per frame, "
                "in frame order"
            )
        gt = orthonormalize_poses(poses, name=str(traj))
        valid = np.ones(len(items), dtype=bool)
    return _Layout(
        "redwood",
        folder,
        items,
        DEFAULT_DEPTH_SCALES["redwood"],
        _redwood_intrinsics(folder, notes),
        ground_truth=gt,
        gt_valid=valid,
        registration_reason="Redwood colour and depth share the depth grid",
        notes=notes,
    )


# --------------------------------------------------------------------------------------------
# 3DMatch / 7-Scenes / tsdf-fusion frames
# --------------------------------------------------------------------------------------------


def _frames_intrinsics(folder: Path) -> tuple[Callable[[int, int], Intrinsics] | None, str]:
    for d in (folder, folder.parent):
        for name in _K_FILES:
            k = d / name
            if k.is_file():
                return functools.partial(io.read_k_matrix, k), str(k)
    hint = f"no {' or '.join(_K_FILES)} in {folder} or its parent"
    if _is_7scenes(folder):
        hint += "; 7-Scenes documents fx=fy=585, cx=320, cy=240 for its depth camera"
    return None, hint


def _is_7scenes(folder: Path) -> bool:
    s = str(folder.resolve()).lower()
    names = ("7-scenes", "7scenes", "7_scenes", "sevenscenes", "seven-scenes", "seven_scenes")
    return any(n in s for n in names)


def _7scenes_packaging(first: _Item) -> bool:
    """7-Scenes as 3DMatch / tsdf-fusion package it, whatever the folder is called: JPEG
    colour beside 16-bit depth that marks "no depth" with 65535 (a Kinect frame always has
    some). Decided on the folder's first frame, so a slice of a recording gets the same
    answer as the whole of it."""
    import cv2

    if first.color_file is None or first.color_file.suffix.lower() not in (".jpg", ".jpeg"):
        return False
    raw = cv2.imread(str(first.depth_file), cv2.IMREAD_UNCHANGED)
    return raw is not None and raw.dtype == np.uint16 and bool(np.any(raw == 65535))


def _frames_poses(items: list[_Item], folder: Path, notes: list[str]):
    files = [folder / f"{it.name}.pose.txt" for it in items]
    have = np.array([f.is_file() for f in files])
    if not have.any():
        return None, None
    gt = np.full((len(items), 4, 4), np.nan)
    for k in np.flatnonzero(have):
        gt[k] = _read_pose_txt(files[k])
    labels = [f.name for f, h in zip(files, have, strict=True) if h]
    gt[have] = orthonormalize_poses(gt[have], name=str(folder), labels=labels)
    if not have.all():
        notes.append(f"{int((~have).sum())} of {len(items)} frames have no .pose.txt")
    return gt, have


def _read_frames(folder: Path) -> _Layout:
    found = []
    for f in folder.glob("frame-*.depth.png"):
        m = _FRAME_RE.match(f.name)
        if m:
            found.append((int(m.group(2)), m.group(1), f))
    if not found:
        raise DataFormatError(
            f"{folder}: no frame-XXXXXX.depth.png files ({FORMAT_NEEDS['frames']})"
        )
    items = []
    for number, stem, depth in sorted(found):
        colors = [folder / f"{stem}.color{e}" for e in (".png", ".jpg")]
        color = next((c for c in colors if c.is_file()), None)
        items.append(_Item(stem, depth, color, number / NOMINAL_FPS))
    notes: list[str] = []
    gt, valid = _frames_poses(items, folder, notes)
    intr, hint = _frames_intrinsics(folder)
    seven = _is_7scenes(folder) or _7scenes_packaging(items[0])
    return _Layout(
        "frames",
        folder,
        items,
        DEFAULT_DEPTH_SCALES["frames"],
        intr,
        intrinsics_hint=hint,
        ground_truth=gt,
        gt_valid=valid,
        registered=not seven,
        registration_reason=(
            "7-Scenes (by its name, or JPEG colour beside depth with 65535 = no depth): colour "
            "and depth come from two uncalibrated cameras"
            if seven
            # The edge-alignment detector (check_color_registration) is not reliable on real
            # frames: on shelf_bin, registered to about 2 px by inspection, it reports 3-7 px
            # or no clear peak; on the rs.align'ed D435 bag it reports 12 px. So it is not the
            # default; equal sizes are taken as registered.
            else "assumed from equal sizes; measure with check_color_registration"
        ),
        invalid_values=(65535,),
        notes=notes,
    )


# --------------------------------------------------------------------------------------------
# ICL-NUIM
# --------------------------------------------------------------------------------------------


def _icl_poses(pose_file: Path) -> np.ndarray:
    """``pose.txt`` (``tx ty tz qx qy qz qw``, optionally a leading timestamp) -> (N, 4, 4)."""
    from scipy.spatial.transform import Rotation

    rows = []
    for lineno, f in _rows(pose_file):
        if len(f) not in (7, 8):
            raise DataFormatError(
                f"{pose_file}:{lineno}: an ICL-NUIM pose line is 'tx ty tz qx qy qz qw' "
                f"(optionally after a timestamp), got {len(f)} fields"
            )
        v = _floats(pose_file, lineno, f[-7:], "the pose")
        if np.linalg.norm(v[3:]) < 1e-9:
            raise DataFormatError(f"{pose_file}:{lineno}: zero quaternion")
        rows.append(v)
    a = np.asarray(rows, dtype=np.float64).reshape(-1, 7)
    poses = np.tile(np.eye(4), (len(a), 1, 1))
    poses[:, :3, :3] = Rotation.from_quat(a[:, 3:7]).as_matrix()
    poses[:, :3, 3] = a[:, :3]
    return poses


def _read_icl(folder: Path) -> _Layout:
    depths = sorted((int(f.stem), f) for f in (folder / "depth").glob("*.png") if f.stem.isdigit())
    if not depths:
        raise DataFormatError(f"{folder / 'depth'}: no numbered depth PNGs (1.png, 2.png, ...)")
    items = []
    for n, d in depths:
        c = folder / "color" / d.name
        items.append(_Item(d.stem, d, c if c.is_file() else None, n / NOMINAL_FPS))
    pose_file = folder / "pose.txt"
    poses = _icl_poses(pose_file)
    if len(poses) != len(items):
        raise DataFormatError(
            f"{pose_file}: {len(poses)} poses for {len(items)} depth images in "
            f"{folder / 'depth'}. Fix: one line per frame, in frame order"
        )
    _, poses_rh = left_handed_to_opencv(ICL_K, poses, 640, 480)

    def intrinsics(w: int, h: int) -> Intrinsics:
        return left_handed_to_opencv(ICL_K, np.eye(4)[None], w, h)[0]

    return _Layout(
        "icl-nuim",
        folder,
        items,
        DEFAULT_DEPTH_SCALES["icl-nuim"],
        intrinsics,
        ground_truth=poses_rh,
        gt_valid=np.ones(len(items), dtype=bool),
        registration_reason="ICL-NUIM renders colour and depth from one camera",
        notes=["left-handed camera (fy = -480) converted: fy > 0, poses mirrored F T F"],
    )


# --------------------------------------------------------------------------------------------
# labkit captures
# --------------------------------------------------------------------------------------------


def _read_capture(folder: Path) -> _Layout:
    manifest = io.read_capture_manifest(folder)  # warns (and stops) at a torn record
    mpath, scale, entries = manifest.path, manifest.depth_scale, manifest.frames
    all_gt = bool((manifest.meta or {}).get("poses_are_ground_truth", False))
    items, intrs, metas, poses, truths = [], [], [], [], []
    for i, e in enumerate(entries):
        try:
            d = folder / e["depth"]
            c = folder / e["color"] if "color" in e else None
            intrs.append(Intrinsics.from_dict(e["intrinsics"]))
            poses.append(np.asarray(e["T_world_cam"], dtype=np.float64))
            meta = dict(e.get("meta", {}))
            true = meta.get("T_world_cam_true")
            truths.append(None if true is None else np.asarray(true, dtype=np.float64))
            items.append(_Item(d.stem, d, c, float(e["timestamp"])))
        except (KeyError, TypeError, ValueError, ConfigError) as exc:
            raise DataFormatError(f"{mpath}: frame {i} is broken ({exc!r})") from exc
        metas.append(meta)
    _require_listed(
        [(it.depth_file, mpath, 0) for it in items]
        + [(it.color_file, mpath, 0) for it in items if it.color_file is not None]
    )
    n = len(items)
    poses_a = orthonormalize_poses(np.reshape(poses, (n, 4, 4)), name=f"{mpath} T_world_cam")
    gt = np.full((n, 4, 4), np.nan)
    valid = np.zeros(n, dtype=bool)
    if all_gt:
        gt[:], valid[:] = poses_a, True
    have = [k for k, t in enumerate(truths) if t is not None]
    if have:
        gt[have] = orthonormalize_poses(
            np.stack([truths[k] for k in have]), name=f"{mpath} T_world_cam_true"
        )
        valid[have] = True
    return _Layout(
        "capture",
        folder,
        items,
        scale,
        lambda w, h: intrs[0],
        ground_truth=gt,
        gt_valid=valid,
        poses=poses_a,
        registration_reason="labkit captures store colour on the depth grid",
        frame_intrinsics=intrs,
        frame_meta=metas,
    )


# --------------------------------------------------------------------------------------------
# RealSense recordings
# --------------------------------------------------------------------------------------------


#: Replays of a recording tried before a frame counts as lost, and the pause between them.
BAG_ATTEMPTS = 8
BAG_RETRY_PAUSE_S = 0.2


class _BagSequence(Sequence):
    """A RealSense recording: counted at open, replayed to iterate or index.

    Frames are identified by their depth frame number, not by their position in a replay:
    the playback (``labkit.devices.realsense``) loses a colour frame at start-up on some
    plays (one in six to eight of the sample D435 bag's, sometimes several in a row), and
    with it the frame it pairs.
    Iteration and indexing therefore replay again, up to ``BAG_ATTEMPTS`` times, when a
    frame they need did not come. A frame that the counting pass itself lost is not counted.
    """

    def __init__(
        self,
        path: Path,
        intrinsics: Intrinsics | None,
        registered: bool | None,
        stride: int,
        max_frames: int | None,
        detected: str,
    ):
        self._bag = path
        self._user_intrinsics = intrinsics
        self._wanted: dict[str, int] = {}
        for attempt in range(BAG_ATTEMPTS):
            if attempt:
                time.sleep(BAG_RETRY_PAUSE_S)
            found = [(self._name(f), f.timestamp, f) for f in self._play()]
            if found:
                break
        else:
            raise DataFormatError(f"{path}: the recording delivered no frames")
        kept = found[::stride][:max_frames]
        self._wanted = {name: i for i, (name, _, _) in enumerate(kept)}
        first = kept[0][2]
        has_rgb = first.rgb is not None
        if registered and not has_rgb:
            raise ConfigError(
                f"color_registered=True but {path} has no colour stream. Fix: leave it None"
            )
        reason = (
            "depth aligned to colour by librealsense"
            if has_rgb and registered is not False
            else ("color_registered=False given" if has_rgb else "no colour stream")
        )
        items = [_Item(name, path, None, t) for name, t, _ in kept]
        super().__init__(
            _Layout("bag", path, items, None, None),
            intrinsics=intrinsics or first.intrinsics,
            depth_scale=None,
            color_registered=has_rgb and registered is not False,
            color_registration=reason,
            check_plausible=False,
            detected=detected,
        )

    @staticmethod
    def _name(f: Frame) -> str:
        return f"frame {f.meta.get('frame_number', '?')}"

    def _play(self) -> Iterator[Frame]:
        with RealSenseCamera.from_file(self._bag) as cam:
            yield from cam.frames()

    def _replay(self, start: int) -> Iterator[tuple[int, Frame]]:
        """``(index, frame)`` for indices ``start, start + 1, ...`` in order, replaying again
        where the playback lost the next one; stops at the end of the sequence."""
        expected = start
        for attempt in range(BAG_ATTEMPTS):
            if attempt:
                time.sleep(BAG_RETRY_PAUSE_S)
            with contextlib.closing(self._play()) as frames:
                for f in frames:
                    i = self._wanted.get(self._name(f))
                    if i is None or i < expected:
                        continue
                    if i > expected:
                        break  # this replay lost frame `expected`: play again
                    yield i, f
                    expected += 1
                    if expected == len(self):
                        return
        raise DataFormatError(
            f"{self._bag}: {BAG_ATTEMPTS} replays did not deliver {self.names[expected]} "
            f"(frame {expected} of {len(self)}). Fix: check the file (rs-convert, "
            "realsense-viewer)"
        )

    def _finish_frame(self, i: int, f: Frame) -> Frame:
        intr = self._user_intrinsics or f.intrinsics
        if f.depth.shape != (intr.height, intr.width):
            raise ConfigError(
                f"{self._bag}: depth is {f.depth.shape[1]}x{f.depth.shape[0]} but intrinsics= "
                f"is {intr.width}x{intr.height}. Fix: Intrinsics.scaled() or other intrinsics"
            )
        meta = dict(f.meta)
        meta.update(
            sequence_format="bag",
            index=i,
            name=self.names[i],
            depth_file=str(self._bag),
            color_file=None,
            gt_valid=False,
        )
        rgb = f.rgb if self.color_registered else None
        return Frame(rgb, f.depth, intr, np.eye(4), f.timestamp, meta)

    def __iter__(self) -> Iterator[Frame]:
        with contextlib.closing(self._replay(0)) as frames:
            for i, f in frames:
                yield self._finish_frame(i, f)

    def _load(self, i: int) -> Frame:
        # replays from the start: O(i) decoding (iterate instead for whole recordings)
        with contextlib.closing(self._replay(i)) as frames:
            for k, f in frames:
                return self._finish_frame(k, f)
        raise DataFormatError(f"{self._bag}: frame {i} not delivered on replay")

    def _depth_and_color(self, i: int) -> tuple[np.ndarray, np.ndarray | None]:
        f = self._load(i)
        return f.depth, f.rgb


def _open_bag(p: Path, intrinsics, color_registered, stride, max_frames, detected) -> Sequence:
    if not p.is_file() or p.suffix.lower() not in (".bag", ".db3"):
        raise ConfigError(f"{p}: format 'bag' reads a .bag or .db3 file")
    intr = None
    if intrinsics is not None:
        if isinstance(intrinsics, Intrinsics):
            intr = intrinsics
        else:
            with RealSenseCamera.from_file(p) as cam:
                size = cam.intrinsics.size
            intr = _intrinsics_file(Path(intrinsics), *size)
    seq = _BagSequence(p, intr, color_registered, stride, max_frames, detected)
    log.info("opened %s", seq.describe())
    return seq


# --------------------------------------------------------------------------------------------
# writing
# --------------------------------------------------------------------------------------------

_WRITE_FORMATS = ("tum", "frames", "redwood")


def _write_stamps(frames: list[Frame]) -> np.ndarray:
    ts = np.array([f.timestamp for f in frames], dtype=np.float64)
    if len(ts) > 1 and np.all(ts == ts[0]):
        warnings.warn(
            f"write_sequence: all {len(ts)} frames have timestamp {ts[0]:g}; writing "
            f"i / {NOMINAL_FPS:g} s instead",
            LabkitWarning,
            stacklevel=3,
        )
        return np.arange(len(ts)) / NOMINAL_FPS
    if not np.all(np.diff(ts) > 0):
        raise ConfigError(
            "write_sequence(format='tum'): frame timestamps must increase strictly (TUM pairs "
            "colour and depth by time). Fix: set Frame.timestamp, e.g. i / 30"
        )
    return ts


def _check_frames(frames: list[Frame], fmt: str) -> tuple[Intrinsics, bool]:
    if not frames:
        raise ConfigError("write_sequence: no frames given")
    intr = frames[0].intrinsics
    with_rgb = frames[0].rgb is not None
    for i, f in enumerate(frames):
        if f.intrinsics != intr:
            raise ConfigError(
                f"write_sequence: frame {i} has other intrinsics than frame 0; the {fmt} "
                "layout holds one camera. Fix: write each camera's frames to its own folder"
            )
        if (f.rgb is not None) != with_rgb:
            raise ConfigError(
                f"write_sequence: frame {i} {'lacks' if with_rgb else 'has'} rgb, frame 0 "
                f"{'has' if with_rgb else 'lacks'} it: give colour on all frames or none"
            )
    if intr.has_distortion and fmt != "tum":
        raise ConfigError(
            f"write_sequence(format={fmt!r}): the layout stores no distortion but the "
            f"intrinsics have dist={list(intr.dist)}. Fix: undistort the frames, or write "
            "format='tum' (which keeps a calibration.npz)"
        )
    return intr, with_rgb


def _write_tum(folder: Path, frames: list[Frame], intr: Intrinsics, rgb: bool, scale: float):
    ts = _write_stamps(frames)
    head = "written by labkit.sequences.write_sequence\n# timestamp filename"
    depth_lines = [f"# depth maps {head}"]
    rgb_lines = [f"# color images {head}"]
    pairs = progress(zip(frames, ts, strict=True), total=len(frames), desc="write", unit="frame")
    for i, (f, t) in enumerate(pairs):
        io.write_depth_png(folder / "depth" / f"{i:06d}.png", f.depth, scale)
        depth_lines.append(f"{float(t)!r} depth/{i:06d}.png")
        if rgb:
            io.write_color(folder / "rgb" / f"{i:06d}.png", f.rgb)
            rgb_lines.append(f"{float(t)!r} rgb/{i:06d}.png")
    atomic_write_text(folder / "depth.txt", "\n".join(depth_lines) + "\n")
    if rgb:
        atomic_write_text(folder / "rgb.txt", "\n".join(rgb_lines) + "\n")
    poses = np.stack([f.T_world_cam for f in frames])
    io.write_tum_trajectory(folder / "groundtruth.txt", ts, poses)
    io.save_calibration(folder / "calibration.npz", intr)


def _write_frames(folder: Path, frames: list[Frame], intr: Intrinsics, rgb: bool, scale: float):
    for i, f in enumerate(progress(frames, desc="write", unit="frame")):
        stem = folder / f"frame-{i:06d}"
        io.write_depth_png(f"{stem}.depth.png", f.depth, scale)
        if rgb:
            io.write_color(f"{stem}.color.png", f.rgb)
        rows = (" ".join(repr(float(v)) for v in row) for row in f.T_world_cam)
        atomic_write_text(f"{stem}.pose.txt", "\n".join(rows) + "\n")
    io.write_k_matrix(folder / "intrinsics.K.txt", intr)


def _write_redwood(folder: Path, frames: list[Frame], intr: Intrinsics, rgb: bool, scale: float):
    match = []
    for i, f in enumerate(progress(frames, desc="write", unit="frame")):
        io.write_depth_png(folder / "depth" / f"{i:05d}.png", f.depth, scale)
        if rgb:
            io.write_color(folder / "color" / f"{i:05d}.png", f.rgb)
            match.append(f"depth/{i:05d}.png color/{i:05d}.png")
    if rgb:
        atomic_write_text(folder / "rgbd.match", "\n".join(match) + "\n")
    io.write_redwood_log(folder / "trajectory.log", np.stack([f.T_world_cam for f in frames]))
    io.write_open3d_intrinsics(folder / "camera_intrinsic.json", intr)


def write_sequence(
    folder: PathLike,
    frames: Iterable[Frame],
    format: str = "tum",
    *,
    depth_scale: float | None = None,
) -> Path:
    """Write frames as a sequence that :func:`open_sequence` reads back.

    Each frame's ``T_world_cam`` is written as its ground-truth pose, and its timestamp where
    the layout has one (``tum``; if all frames share one timestamp, ``i / 30`` s is written
    with a warning).

    Parameters
    ----------
    folder : path
        Created if needed; it must not already hold a sequence.
    frames : iterable of Frame
        One camera (equal intrinsics), colour on all frames or on none.
    format : {"tum", "frames", "redwood"}
        ``tum``: ``rgb/``, ``depth/``, ``rgb.txt``, ``depth.txt``, ``groundtruth.txt`` and a
        ``calibration.npz`` with the intrinsics (5000 per metre). ``frames``:
        ``frame-XXXXXX.{color,depth}.png``, ``.pose.txt``, ``intrinsics.K.txt`` (millimetres).
        ``redwood``: ``color/``, ``depth/``, ``rgbd.match``, ``trajectory.log``,
        ``camera_intrinsic.json`` (1000 per metre). Colour is written as PNG (lossless).
    depth_scale : float, units per metre, optional
        Another scale than the layout's; then pass the same ``depth_scale`` to
        :func:`open_sequence`, since these layouts do not record it.

    Returns
    -------
    Path of the folder.

    Notes
    -----
    Depth round-trips to half a unit (0.1 mm at 5000 per metre), poses to about 1e-15 and
    intrinsics exactly (``frames`` and ``redwood`` cannot hold distortion and refuse it).
    """
    if format not in _WRITE_FORMATS:
        raise ConfigError(f"write_sequence format={format!r}: choose one of {_WRITE_FORMATS}")
    scale = float(depth_scale) if depth_scale is not None else DEFAULT_DEPTH_SCALES[format]
    if not (scale > 0 and math.isfinite(scale)):
        raise ConfigError(f"depth_scale={depth_scale!r}: must be a positive number (units/m)")
    out = Path(folder)
    if out.exists() and (not out.is_dir() or _evidence(out)):
        raise ConfigError(
            f"{out} already holds a sequence or is a file; choose an empty or new folder"
        )
    out.mkdir(parents=True, exist_ok=True)
    frames = list(frames)
    intr, rgb = _check_frames(frames, format)
    writer = {"tum": _write_tum, "frames": _write_frames, "redwood": _write_redwood}[format]
    writer(out, frames, intr, rgb, scale)
    log.info("wrote %d frames to %s (%s, %g units/m)", len(frames), out, format, scale)
    return out


# --------------------------------------------------------------------------------------------
# colour registration, measured
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class RegistrationCheck:
    """Result of :func:`check_color_registration`.

    Attributes
    ----------
    registered : bool or None
        True: the depth edges line up with colour edges within 2 px; False: they line up
        clearly better at another shift; None: no clear answer (too little structure, or a
        broad peak).
    shift_px : (int, int)
        ``(dx, dy)``, pixels, of the best alignment: colour content at ``(u + dx, v + dy)``
        matches depth edges at ``(u, v)``.
    best_score, zero_score, median_score : float
        Normalised cross-correlation at the best shift, at no shift, and the median over all
        shifts tried.
    frames_used : list of int
    reason : str
    """

    registered: bool | None
    shift_px: tuple[int, int]
    best_score: float
    zero_score: float
    median_score: float
    frames_used: list[int]
    reason: str


def _depth_edges(depth: np.ndarray) -> np.ndarray:
    """(H, W) float32 relative depth-gradient magnitude, 0 away from measured depth.

    Holes are filled from their farther neighbours first, so an edge sits on the near
    object's outline rather than inside its occlusion shadow.
    """
    import cv2

    d = depth.astype(np.float32).copy()
    age = np.where(d > 0, 0, 99).astype(np.float32)
    kernel = np.ones((3, 3), np.uint8)
    for it in range(1, 31):
        holes = d <= 0
        if not holes.any():
            break
        grown = cv2.dilate(d, kernel)
        new = holes & (grown > 0)
        d[new] = grown[new]
        age[new] = it
    gx = cv2.Sobel(d, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(d, cv2.CV_32F, 0, 1, ksize=3)
    g = np.hypot(gx, gy) / np.maximum(d, 1e-3) / 8.0
    ok = (d > 0) & (cv2.dilate(age, kernel) <= 8)
    return np.where(ok, np.clip(g, 0.0, 0.1), 0.0).astype(np.float32)


def _color_gradient(rgb: np.ndarray) -> np.ndarray:
    import cv2

    g = cv2.GaussianBlur(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32), (0, 0), 1.5)
    return np.hypot(cv2.Sobel(g, cv2.CV_32F, 1, 0), cv2.Sobel(g, cv2.CV_32F, 0, 1))


def _shift_scores(depth: np.ndarray, rgb: np.ndarray, r: int) -> np.ndarray | None:
    """(2r+1, 2r+1) NCC of depth edges with colour gradients; ``[r + dy, r + dx]``."""
    import cv2

    E = _depth_edges(depth)
    h, w = E.shape
    T = E[r : h - r, r : w - r]
    if float(T.std()) == 0.0:
        return None
    return cv2.matchTemplate(_color_gradient(rgb).astype(np.float32), T, cv2.TM_CCOEFF_NORMED)


def check_color_registration(
    seq: Sequence, *, frames: int = 3, max_shift_px: int = 12, tolerance_px: int = 2
) -> RegistrationCheck:
    """Measure whether colour is on the depth pixel grid, from edge alignment.

    For ``frames`` frames spread over the sequence, the depth-discontinuity map is correlated
    (normalised cross-correlation) with the colour gradient magnitude at every integer shift
    within ``max_shift_px``; the scores are averaged over the frames. Registered when the
    best shift is within ``tolerance_px`` of zero and clearly better than every shift 6 px or
    more away; not registered when a shift beyond ``tolerance_px`` is clearly better than
    those near zero; otherwise undecided.

    Reliability, measured on the shared data: right on rendered frames (Redwood synthetic,
    ICL-NUIM: shift 0 or 1 px, and 4-8 px shifts applied to their colour found to within
    1 px). Not reliable on real frames, where depth silhouettes lose pixels on one side and
    occlusion shadows pull the peak: on shelf_bin, registered to about 2 px by inspection, it
    reports 3-7 px or no clear peak (undecided on 3 frames); on the rs.align'ed D435 sample
    bag it says not registered (12 px); single TUM frames give 1-10 px. So
    :func:`open_sequence` does not use it; treat a ``False`` on real data as a reason to
    look, not as proof.

    Parameters
    ----------
    seq : Sequence
    frames : int
    max_shift_px, tolerance_px : int, pixels
    """
    r = int(max_shift_px)
    n = len(seq)
    picks = sorted({int(round(k)) for k in np.linspace(0, n - 1, min(frames, n))})
    acc, used = None, []
    for i in picks:
        depth, rgb = seq._depth_and_color(i)
        if rgb is None:
            continue
        if rgb.shape[:2] != depth.shape:
            return RegistrationCheck(
                False,
                (0, 0),
                0.0,
                0.0,
                0.0,
                [i],
                f"colour {rgb.shape[1]}x{rgb.shape[0]} and depth {depth.shape[1]}x"
                f"{depth.shape[0]} differ",
            )
        s = _shift_scores(depth, rgb, r)
        if s is not None:
            acc = s if acc is None else acc + s
            used.append(i)
    if acc is None:
        return RegistrationCheck(None, (0, 0), 0.0, 0.0, 0.0, used, "no colour or no depth edges")
    S = acc / len(used)
    return _verdict(S, r, tolerance_px, used)


def _verdict(S: np.ndarray, r: int, tol: int, used: list[int]) -> RegistrationCheck:
    med, best = float(np.median(S)), float(S.max())
    iy, ix = np.unravel_index(int(np.argmax(S)), S.shape)
    shift = (int(ix) - r, int(iy) - r)
    dy, dx = np.mgrid[-r : r + 1, -r : r + 1]
    cheb = np.maximum(np.abs(dx), np.abs(dy))
    near = float(S[cheb <= tol].max()) - med
    far = float(S[cheb >= 6].max()) - med if r >= 6 else -np.inf
    contrast = best - med
    off = max(abs(shift[0]), abs(shift[1]))
    if contrast < 0.02:
        registered, why = None, f"no clear correlation peak (contrast {contrast:.3f})"
    elif off <= tol and near >= 1.25 * far:
        registered, why = True, f"edges align at shift {shift} px"
    elif off > tol and far >= 1.25 * near:
        registered, why = False, f"edges align best at shift {shift} px, not near 0"
    else:
        registered, why = None, f"broad peak: best at {shift} px, shift 0 nearly as good"
    return RegistrationCheck(registered, shift, best, float(S[r, r]), med, used, why)
