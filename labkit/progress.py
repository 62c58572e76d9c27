"""Progress bars on the long loops (frames, views, stops, scenes, training steps), silent when
nobody is watching.

:func:`progress` wraps an iterable in a ``tqdm`` bar (``tqdm.auto``: a widget in JupyterLab,
text on a terminal) when :func:`progress_enabled`, else returns it unchanged. A bar is shown on
a terminal (stderr is a TTY) and in an interactive JupyterLab kernel; never under papermill,
CI or a pipe, where it would only fill logs. ``LABKIT_PROGRESS=1`` / ``0`` forces it on / off.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable
from typing import Any, TypeVar

__all__ = ["progress_enabled", "progress"]

T = TypeVar("T")


def progress_enabled(enabled: bool | None = None) -> bool:
    """Whether to draw bars: ``enabled`` when given, else ``$LABKIT_PROGRESS`` (1 / 0), else
    on a terminal or in an interactive Jupyter kernel (one started by a Jupyter server, which
    names its session in ``JPY_SESSION_NAME``; papermill's kernels have none)."""
    if enabled is not None:
        return bool(enabled)
    forced = os.environ.get("LABKIT_PROGRESS", "").strip().lower()
    if forced in ("1", "true", "yes", "on"):
        return True
    if forced in ("0", "false", "no", "off"):
        return False
    if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
        return False
    try:
        if sys.stderr is not None and sys.stderr.isatty():
            return True
    except (AttributeError, ValueError):
        pass
    return "ipykernel" in sys.modules and bool(os.environ.get("JPY_SESSION_NAME"))


def progress(
    iterable: Iterable[T],
    *,
    total: int | None = None,
    desc: str = "",
    unit: str = "it",
    enabled: bool | None = None,
    **tqdm_kw: Any,
) -> Iterable[T]:
    """``iterable`` with a progress bar (``desc``, counted in ``unit``) when
    :func:`progress_enabled`; the iterable itself otherwise (no overhead, no output)."""
    if not progress_enabled(enabled):
        return iterable
    from tqdm.auto import tqdm

    if total is None and hasattr(iterable, "__len__"):
        total = len(iterable)  # type: ignore[arg-type]
    return tqdm(iterable, total=total, desc=desc, unit=unit, leave=False, **tqdm_kw)
