"""Intra-op thread counts for depth inference (torch): one core left free by default, so
that a core taken by another process does not stall every layer (measurements in
:func:`inference_threads`)."""

from __future__ import annotations

import numpy as np

from labkit.errors import ConfigError
from labkit.parallel import available_cores

__all__ = ["inference_threads", "apply_inference_threads"]


def inference_threads(requested: int | None = None) -> int:
    """The torch intra-op thread count for depth inference.

    Parameters
    ----------
    requested : int >= 1 or None
        Given: used as it is (the study's ``threads = 1`` from its TOML). None: one thread
        fewer than the cores this process may run on (``len(os.sched_getaffinity(0)) - 1``),
        at least 1, so one core always stays free for whatever else runs on the machine.

    Returns
    -------
    int, >= 1

    Raises
    ------
    ConfigError
        When ``requested`` is not an integer >= 1.

    Why one core is left free: torch's OpenMP workers split each layer statically and
    spin-wait at its end, so when another process takes one of the cores the thread sharing
    it holds up every layer and the others burn their cores waiting. Measured 2026-12-16 on
    this machine (2 shared cores, other sessions' work beside it: load average 1.7 to 6.8;
    torch 2.13 CPU, OpenMP backend, inter-op threads untouched; one 640x480 frame through the
    three shipped members and the merge; "busy core": a pure-Python loop pinned to core 0;
    medians of 10-15 frames, quiet and busy blocks alternating;
    ``experiments/benchmarks/bench_depth_inference.py --contended``):

    ==================  =======  ==========  =============  ==================
    OMP_WAIT_POLICY     threads  quiet ms    contended ms   contended / quiet
    ==================  =======  ==========  =============  ==================
    (unset), load 1.7   1        30.0        57.6           1.92
    (unset), load 1.7   2        358         2238           6.3
    (unset), load 4.5   1        48.9        98.7           2.02
    (unset), load 4.5   2        437         1293           3.0
    PASSIVE, load 6.8   1        55.9        108.6          1.94
    PASSIVE, load 6.8   2        39.7        37.7           0.95 (one run of 4: 5.0)
    ==================  =======  ==========  =============  ==================

    (A previous session: 36.5 ms quiet at 2 threads, 838 ms with a busy core; 111 ms at 1.)
    One thread is as fast as two on a quiet machine here (small nets) and stays at about 2x
    with a busy core (1.9-2.3 over six runs: the busy loop shares this session's CPU share),
    while two spinning threads lose 3-23x. ``OMP_WAIT_POLICY=PASSIVE`` (it must be set
    before torch is imported; labkit does not set it) mostly removes the thrash at 2
    threads, but not always. Choosing by the current load (``os.getloadavg``) was rejected:
    the thread count, and with it the last bits of the float reductions (1 vs 2 threads:
    up to 3e-7 relative on the members' outputs, 3e-6 m on the merged map), would depend on
    whatever else happened to run.
    """
    if requested is None:
        return max(1, available_cores() - 1)
    if isinstance(requested, bool) or not isinstance(requested, (int, np.integer)):
        raise ConfigError(
            f"threads={requested!r}: need an integer >= 1 (intra-op threads for depth "
            "inference), or None for the default (the usable cores minus one)"
        )
    if int(requested) < 1:
        raise ConfigError(
            f"threads={int(requested)}: need an integer >= 1 (intra-op threads for depth "
            "inference), or None for the default (the usable cores minus one)"
        )
    return int(requested)


def apply_inference_threads(requested: int | None = None) -> int:
    """Set torch's intra-op threads to :func:`inference_threads` (``requested``); returns it.

    Process-wide (``torch.set_num_threads``), and only called when the count differs from
    the current one; torch's inter-op threads are left as they are.
    """
    import torch

    n = inference_threads(requested)
    if torch.get_num_threads() != n:
        torch.set_num_threads(n)
    return n
