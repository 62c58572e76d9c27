"""Paths, known depth scales and text reading shared by the formats."""

from __future__ import annotations

import os
from pathlib import Path

from labkit.errors import (
    DataFormatError,
    DatasetNotFoundError,
)

PathLike = str | os.PathLike

#: Known depth-image conventions, units per metre.
DEPTH_SCALES: dict[str, float] = {
    "realsense": 1000.0,
    "redwood": 1000.0,
    "kinect_mm": 1000.0,
    "tum": 5000.0,
    "icl_nuim": 5000.0,
}

#: Median valid depth (metres) that is plausible for an indoor RGB-D frame.
PLAUSIBLE_MEDIAN_M = (0.15, 8.0)


def _need_file(path: PathLike) -> Path:
    """``path`` as a Path, or a DatasetNotFoundError (a FileNotFoundError) naming it."""
    p = Path(path)
    if not p.is_file():
        raise DatasetNotFoundError(
            f"{p}: no such file. Fix: check the path (and LABKIT_DATA for a dataset)"
        )
    return p


def _read_text(p: Path) -> str:
    """The text of ``p`` (UTF-8); undecodable bytes are a :class:`DataFormatError`."""
    try:
        return p.read_text()
    except UnicodeDecodeError as exc:
        raise DataFormatError(
            f"{p}: not a text file (byte {exc.start} is not UTF-8). Fix: point at the right "
            "file, or restore it from a copy"
        ) from exc
