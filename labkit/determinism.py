"""Same seed, same numbers: Open3D's order-dependent parallel reductions on one thread.

Open3D 0.20 runs its CPU kernels on oneAPI TBB, which ignores ``OMP_NUM_THREADS``. A parallel
sum (ICP's ``J^T J`` and ``J^T r``, the information matrix, the pose graph's linear system)
adds its terms in an order that depends on how TBB splits the work, so two identical runs can
differ in the last bits, and a gated ICP or a later threshold can turn such a difference into
a different result. :func:`single_threaded` (a context manager and a decorator) runs a block
on one Open3D thread and restores the previous limit afterwards; :func:`set_deterministic`
pins the whole process. Screened Poisson is pinned separately (``n_threads=1`` in
:func:`labkit.recon.meshing.poisson_mesh`).

The limit is process-wide: while a :func:`single_threaded` block runs, Open3D calls from other
Python threads are single-threaded too.
"""

from __future__ import annotations

import contextlib
import functools
import threading
from collections.abc import Callable
from typing import Any, TypeVar

__all__ = ["single_threaded", "set_deterministic"]

F = TypeVar("F", bound=Callable[..., Any])

_lock = threading.RLock()
_depth = 0
_saved: int | None = None


class _SingleThreaded(contextlib.ContextDecorator):
    """Context manager / decorator: Open3D limited to one thread inside, restored after."""

    def __enter__(self) -> _SingleThreaded:
        global _depth, _saved
        import open3d as o3d

        with _lock:
            if _depth == 0:
                _saved = int(o3d.utility.get_max_threads())
                o3d.utility.set_max_threads(1)
            _depth += 1
        return self

    def __exit__(self, *exc: object) -> None:
        global _depth
        import open3d as o3d

        with _lock:
            _depth -= 1
            if _depth == 0 and _saved is not None:
                o3d.utility.set_max_threads(_saved)


def single_threaded(func: F | None = None) -> Any:
    """Run Open3D on one thread: ``with single_threaded(): ...`` or ``@single_threaded``.

    Parameters
    ----------
    func : callable, optional
        The function to wrap (decorator use without parentheses).

    Returns
    -------
    A context manager, or ``func`` wrapped so that each call runs single-threaded.
    """
    if func is None:
        return _SingleThreaded()
    return functools.wraps(func)(_SingleThreaded()(func))


def set_deterministic(enabled: bool = True) -> None:
    """Pin every Open3D call of this process to one thread (``False``: TBB's default again).

    Only needed for Open3D calls outside labkit's own pinned stages (ICP, pose graph and
    Poisson already run single-threaded).
    """
    import open3d as o3d

    o3d.utility.set_max_threads(1 if enabled else 0)

