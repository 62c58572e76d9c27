"""Targets over seeds: each target against its 95 % interval."""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

from labkit.errors import ConfigError

# --------------------------------------------------------------------------------------------
# Targets over seeds
# --------------------------------------------------------------------------------------------


def target_intervals(sweep_dirs: Iterable[Path | str]):
    """Each sweep's experiment's ``[targets]`` against the 95 % intervals of its
    ``summary.csv`` (:func:`labkit.results.check_targets_interval`), one table for all:
    ``experiment``, ``point`` (the grid point; one row per point and target) and the
    columns of that function. A sweep folder without ``sweep.json`` / ``summary.csv`` is
    refused with the fix.
    """
    import pandas as pd

    from labkit.results import check_targets_interval, load_targets

    frames = []
    for folder in map(Path, sweep_dirs):
        manifest, summary_csv = folder / "sweep.json", folder / "summary.csv"
        if not manifest.is_file() or not summary_csv.is_file():
            raise ConfigError(
                f"{folder}: no sweep.json / summary.csv; run `python -m labkit sweep "
                f"EXPERIMENT --seeds 0-9 --out {folder}` first"
            )
        experiment = json.loads(manifest.read_text())["experiment"]
        summary = pd.read_csv(summary_csv)
        targets = load_targets(experiment)
        for point, part in summary.groupby("point", sort=False, dropna=False):
            table = check_targets_interval(part, targets).reset_index()
            table.insert(0, "point", "" if pd.isna(point) else str(point))
            table.insert(0, "experiment", experiment)
            frames.append(table)
    columns = ["experiment", "point", "target", "what", "mean", "ci_low", "ci_high", "n",
               "limit", "status", "source"]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=columns)
