"""Tables: every cell's metrics, and the summary over seeds with bootstrap intervals."""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

from labkit.errors import ConfigError
from labkit.results import _is_number
from labkit.runner.sweep._common import BOOTSTRAP_RESAMPLES, BOOTSTRAP_SEED, CellOutcome
from labkit.runner.sweep.plan import _label

# --------------------------------------------------------------------------------------------
# Tables
# --------------------------------------------------------------------------------------------


def cells_table(outcomes: Iterable[CellOutcome], grid_keys: Iterable[str]):
    """The long-form table of a sweep: a row per cell and numeric metric (see the module);
    a failed cell is one row with ``status "failed"``, its ``error`` and no value.

    Grid values are shown as given (lists and tables in TOML spelling); booleans and
    strings of a cell's metrics are labels, not measurements, and are left out.
    """
    import pandas as pd

    keys = list(grid_keys)
    rows = []
    for o in outcomes:
        c = o.cell
        label = {k: (c.point[k] if _is_number(c.point[k]) else _label(c.point[k])) for k in keys}
        head = {"experiment": c.experiment, "point": c.slug, "cell": c.name, **label}
        head["seed"] = c.seed
        if o.status == "failed":
            rows.append(
                {
                    **head,
                    "metric": "",
                    "value": math.nan,
                    "status": "failed",
                    "error": o.error or "",
                }
            )
            continue
        for metric, value in o.metrics.items():
            if _is_number(value) and math.isfinite(float(value)):
                rows.append(
                    {**head, "metric": metric, "value": float(value), "status": "ok", "error": ""}
                )
    columns = ["experiment", "point", "cell", *keys, "seed", "metric", "value", "status", "error"]
    table = pd.DataFrame(rows, columns=columns)
    table["value"] = table["value"].astype(float)
    return table


def bootstrap_ci(
    values: Iterable[float],
    confidence: float = 0.95,
    resamples: int = BOOTSTRAP_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of ``values``.

    ``resamples`` resamples of ``len(values)`` values drawn with replacement by
    ``numpy.random.default_rng(seed)`` (the same interval on every run); the interval is
    the ``(1 - confidence) / 2`` and ``(1 + confidence) / 2`` percentiles of their means
    (numpy's linear interpolation). Fewer than two values: ``(nan, nan)`` (one value has no
    spread to resample).
    """
    import numpy as np

    x = np.asarray(list(values), dtype=float)
    if x.size < 2:
        return math.nan, math.nan
    if not 0 < confidence < 1:
        raise ConfigError(f"confidence={confidence!r}: give a fraction in (0, 1), e.g. 0.95")
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, x.size, size=(int(resamples), x.size))].mean(axis=1)
    lo, hi = np.percentile(means, [50 * (1 - confidence), 50 * (1 + confidence)])
    return float(lo), float(hi)


def summarise(table, grid_keys: Iterable[str] = (), **bootstrap: Any):
    """Per grid point and metric of a :func:`cells_table`: ``mean``, ``std`` (ddof 1, NaN for
    one value), ``n``, ``ci_low`` / ``ci_high`` (:func:`bootstrap_ci`, ``bootstrap``
    passed on) and ``n_failed`` (the point's failed cells, which have no metrics)."""
    import pandas as pd

    keys = ["point", *grid_keys]
    ok = table[table["status"] == "ok"]
    failed = table[table["status"] == "failed"].groupby("point")["cell"].nunique()
    rows = []
    for group, frame in ok.groupby([*keys, "metric"], sort=False, dropna=False):
        values = frame["value"].to_numpy(dtype=float)
        lo, hi = bootstrap_ci(values, **bootstrap)
        rows.append(
            {
                **dict(zip([*keys, "metric"], group, strict=True)),
                "mean": float(values.mean()),
                "std": float(values.std(ddof=1)) if values.size > 1 else math.nan,
                "n": int(values.size),
                "ci_low": lo,
                "ci_high": hi,
                "n_failed": int(failed.get(frame["point"].iloc[0], 0)),
            }
        )
    columns = [*keys, "metric", "mean", "std", "n", "ci_low", "ci_high", "n_failed"]
    return pd.DataFrame(rows, columns=columns)


def _manifest(experiment, grid, outcomes, out, **info: Any) -> dict[str, Any]:
    return {
        "experiment": experiment,
        "grid": {k: [_label(v) for v in vs] for k, vs in grid.items()},
        **info,
        "cells": [
            {
                "cell": o.cell.name,
                "point": o.cell.point,
                "seed": o.cell.seed,
                "status": o.status,
                "error": o.error,
                "config_hash": o.cell.config_hash,
                "folder": o.cell.folder.relative_to(out).as_posix(),
            }
            for o in outcomes
        ],
    }
