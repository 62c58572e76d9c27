""":func:`open_sequence`: a folder or recording as a :class:`Sequence`."""

from __future__ import annotations

import dataclasses
import math
import numbers
import os
from pathlib import Path

import numpy as np

from labkit import io
from labkit.camera import Intrinsics
from labkit.errors import ConfigError, DataFormatError, DatasetNotFoundError
from labkit.sequences._base import (
    FORMATS,
    PathLike,
    Sequence,
    _intrinsics_file,
    _Item,
    _Layout,
    log,
)
from labkit.sequences.bag import _open_bag
from labkit.sequences.capture import _read_capture
from labkit.sequences.detection import _detect
from labkit.sequences.frames import _read_frames
from labkit.sequences.icl import _read_icl
from labkit.sequences.redwood import _read_redwood
from labkit.sequences.tum import _read_tum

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
