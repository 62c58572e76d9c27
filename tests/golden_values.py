"""Golden values: every metric of a QUICK run (seed 0) against ``tests/golden/<name>.json``.

A golden file maps each metric to ``{"value": v, "abs": a, "rel": r}``: the run's value must
lie within ``max(a, r * |v|)`` of ``v`` (strings and booleans exactly). The tolerances are
stated per key in the file and chosen from the metric's unit when a key first enters it
(:func:`default_tolerance`); a run on the same machine reproduces every value exactly (two
runs with one seed, on one or two threads, give identical metrics), so the tolerances only
leave room for another CPU's floating-point paths. Wall-clock times are not golden.

A metric the run has and the file lacks, or the other way round, fails too: a new or renamed
metric is a change to review. To accept a change on purpose (and say why in the commit)::

    make golden

which reruns those QUICK runs with ``--refresh-golden`` (the real-data keys need the data
root, as ``make test`` has it) and rewrites the files, keeping the stated tolerance of every
key that stays.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

GOLDEN = Path(__file__).parent / "golden"

#: metrics that are wall-clock measurements of this machine, never golden
NOT_GOLDEN_PREFIXES = ("time_processing", "time_total", "time_inference", "time_wall")
NOT_GOLDEN_SUFFIXES = ("_ms_per_frame", "_fps", "_seconds")

REFRESH = False  # set by the --refresh-golden option (tests/conftest.py)


def is_golden(key: str, value) -> bool:
    if key.startswith(NOT_GOLDEN_PREFIXES) or key.endswith(NOT_GOLDEN_SUFFIXES):
        return False
    if "time" in key and "sim" not in key and not key.startswith("time_acquisition"):
        return False
    return value is None or isinstance(value, bool | int | float | str)


def default_tolerance(key: str, value) -> dict[str, float]:
    """The tolerance a key gets when it first enters a golden file, by its unit: 0.05 mm and
    1 % for millimetres and pixels, 0.2 points for percentages, 0.005 for scores and ratios of
    one, 1 % for counts of points and triangles, exact for small counts (views, edges,
    frames), 1e-6 relative for simulated times; 0.5 % otherwise."""
    if isinstance(value, bool | str) or value is None:
        return {"abs": 0.0, "rel": 0.0}
    k = key.lower()
    if k.endswith(("_mm", "_px", "_mm_per_2m")) or "_mm_" in k or "_px_" in k:
        return {"abs": 0.05, "rel": 0.01}
    if k.endswith("_pct") or "_pct_" in k:
        return {"abs": 0.2, "rel": 0.0}
    if k.endswith(("fscore", "_fraction", "_rate")) or "fscore" in k:
        return {"abs": 0.005, "rel": 0.0}
    if "points" in k or "triangles" in k or "vertices" in k:
        return {"abs": 0.0, "rel": 0.01}
    if k.startswith("time_") or k.endswith("_s"):
        return {"abs": 0.0, "rel": 1e-6}
    if isinstance(value, int) and abs(value) < 1000:
        return {"abs": 0.0, "rel": 0.0}
    return {"abs": 0.0, "rel": 0.005}


def _band(want: dict) -> float:
    v = want["value"]
    if isinstance(v, bool | str) or v is None:
        return 0.0
    return max(want["abs"], want["rel"] * abs(float(v)))


def _close(value, want: dict) -> bool:
    v = want["value"]
    if isinstance(v, bool | str) or v is None or isinstance(value, bool | str) or value is None:
        return value == v
    if isinstance(v, float) and math.isnan(v):
        return isinstance(value, float) and math.isnan(value)
    return abs(float(value) - float(v)) <= _band(want) + 1e-12


def check(name: str, metrics: dict) -> None:
    """Assert ``metrics`` (a QUICK run's, seed 0) against ``tests/golden/<name>.json``; with
    ``--refresh-golden``, rewrite that file from them instead."""
    path = GOLDEN / f"{name}.json"
    run = {k: v for k, v in metrics.items() if is_golden(k, v)}
    stored = json.loads(path.read_text()) if path.exists() else {}
    if REFRESH:
        out = {}
        for k in sorted(run):
            tol = stored.get(k) or default_tolerance(k, run[k])
            out[k] = {"value": run[k], "abs": tol["abs"], "rel": tol["rel"]}
        GOLDEN.mkdir(exist_ok=True)
        path.write_text(json.dumps(out, indent=1, sort_keys=True) + "\n")
        return
    how = "if the change is on purpose: make golden (tests/golden_values.py)"
    assert stored, f"{path} missing; {how}"
    new, gone = sorted(set(run) - set(stored)), sorted(set(stored) - set(run))
    assert not new and not gone, f"{name}: metrics not in {path.name}: {new}; gone: {gone}; {how}"
    moved = {
        k: f"{run[k]!r} (golden {want['value']!r} +- {_band(want):g})"
        for k, want in stored.items()
        if not _close(run[k], want)
    }
    assert not moved, f"{name}: {len(moved)} metric(s) moved from {path.name}: {moved}; {how}"
