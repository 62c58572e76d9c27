"""Files that appear whole or not at all, never through a link, each one recorded.

Every artefact labkit writes (PLY, STL, OBJ, NPZ, PNG, CSV, Parquet, trajectories, JSON)
goes through :func:`atomic_path`: the writer (Open3D, matplotlib, OpenCV, pandas, numpy or
plain Python) writes a temporary file in the same folder that keeps the extension (so a
writer that picks its format by the extension still does), which is then flushed to disk and
renamed over the final name. A kill at any point leaves either the previous file or the
complete new one under the final name, and at most a hidden ``.<name>.<pid>.tmp<ext>``
beside it (:func:`is_temporary` recognises them).

An existing entry that is a symbolic link is refused (:class:`labkit.errors.ConfigError`):
writing to it would change a file outside the folder the user named.

While a :class:`labkit.runner.experiment.RunFolder` is open, each file written under it is appended
to its journal (:func:`set_journal`), so that the run owns exactly what it wrote.
"""

from __future__ import annotations

import contextlib
import os
import re
from collections.abc import Callable, Iterator
from pathlib import Path

from labkit.errors import ConfigError

__all__ = [
    "atomic_path",
    "atomic_write_bytes",
    "atomic_write_text",
    "check_not_link",
    "is_temporary",
    "record_output",
    "set_journal",
]

_TMP = re.compile(r"^\..+\.\d+\.tmp(\.[A-Za-z0-9]+)?$")
_journal: Callable[[Path], None] | None = None


def set_journal(record: Callable[[Path], None] | None) -> Callable[[Path], None] | None:
    """Call ``record(path)`` after each file :func:`atomic_path` completes (None: stop);
    returns the previous recorder."""
    global _journal
    previous, _journal = _journal, record
    return previous


def record_output(path: Path | str) -> None:
    """Tell the open run folder (if any) that ``path`` is one of its outputs: for files a
    writer keeps open and appends to (a capture session's manifest), which do not go
    through :func:`atomic_path`."""
    if _journal is not None:
        _journal(Path(path))


def is_temporary(name: str) -> bool:
    """Whether a file name is one of :func:`atomic_path`'s temporary names."""
    return bool(_TMP.match(name))


def check_not_link(path: Path | str, *, what: str = "output") -> Path:
    """Refuse a path whose existing entry is a symbolic link (naming it and its target)."""
    p = Path(path)
    if p.is_symlink():
        target = os.readlink(p)
        raise ConfigError(
            f"{what} {p} is a symbolic link (to {target}): labkit does not write through "
            "links, which would change a file outside the output folder. Remove the link or "
            "choose another output folder"
        )
    return p


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # pragma: no cover - folders cannot be opened on some systems
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: Path | str) -> Iterator[Path]:
    """A temporary path to write ``path`` through (see the module docstring).

    Usage::

        with atomic_path(out / "mesh.ply") as tmp:
            o3d.io.write_triangle_mesh(str(tmp), mesh)

    On leaving normally the temporary file must exist; it is fsync'ed and renamed over
    ``path`` (then the folder is fsync'ed). On an exception it is removed and ``path`` is
    left as it was.

    Raises
    ------
    ConfigError
        ``path`` is a symbolic link, or the folder cannot be written (naming the path).
    """
    final = check_not_link(path)
    suffix = final.suffix if re.fullmatch(r"\.[A-Za-z0-9]+", final.suffix or "") else ""
    stem = final.name[: -len(suffix)] if suffix else final.name
    tmp = final.with_name(f".{stem}.{os.getpid()}.tmp{suffix}")
    try:
        yield tmp
        if not tmp.is_file():
            raise ConfigError(f"writing {final}: the writer produced no file")
        _fsync_file(tmp)
        os.replace(tmp, final)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise ConfigError(
            f"could not write {final} ({exc.strerror or exc}); free space or fix permissions "
            "there, the previous file is unchanged"
        ) from exc
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(final.parent)
    if _journal is not None:
        _journal(final)


def atomic_write_bytes(path: Path | str, data: bytes) -> Path:
    """Write ``data`` to ``path`` through :func:`atomic_path`; returns the path."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: Path | str, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` through :func:`atomic_path`; returns the path."""
    return atomic_write_bytes(path, text.encode("utf-8"))
