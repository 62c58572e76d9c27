"""Which layout a folder holds."""

from __future__ import annotations

from pathlib import Path

from labkit import io
from labkit.errors import DataFormatError, DatasetNotFoundError
from labkit.sequences._base import _FRAME_RE, _TUM_ASSOC, FORMAT_NEEDS, FORMATS, PathLike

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
