"""Parsing and planning: seeds, the grid, the cells and their config hashes."""

from __future__ import annotations

import difflib
import hashlib
import itertools
import json
import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from labkit.config import check_type, load_config, parse_value
from labkit.errors import ConfigError
from labkit.runner.experiment import resolve
from labkit.runner.sweep._common import _NOT_GRID, TABLE_COLUMNS, Cell

# --------------------------------------------------------------------------------------------
# Parsing and planning
# --------------------------------------------------------------------------------------------


def parse_seeds(seeds: str | int | Iterable[int]) -> list[int]:
    """Seeds from ``"0-9"`` (inclusive), ``"0,3,5"``, ``"0-3,7"``, an integer or a list.

    Raises
    ------
    ConfigError
        A spelling that is none of these, a range that runs backwards, a seed given twice or
        no seed, naming the value and the spelling to use.
    """
    how = 'give a range like 0-9 (inclusive), a list like 0,3,5 or both ("0-3,7")'
    if isinstance(seeds, bool):
        raise ConfigError(f"--seeds {seeds!r}: {how}")
    if isinstance(seeds, int):
        out = [seeds]
    elif isinstance(seeds, str):
        out = []
        for part in (p.strip() for p in seeds.split(",")):
            m = re.fullmatch(r"(\d+)(?:\s*-\s*(\d+))?", part)
            if not m:
                raise ConfigError(f"--seeds {seeds!r}: {part!r} is not a seed or range; {how}")
            lo, hi = int(m[1]), int(m[2] if m[2] is not None else m[1])
            if hi < lo:
                raise ConfigError(f"--seeds {seeds!r}: {part!r} runs backwards; write {hi}-{lo}")
            out.extend(range(lo, hi + 1))
    else:
        out = list(seeds)
        bad = [s for s in out if isinstance(s, bool) or not isinstance(s, int) or s < 0]
        if bad:
            raise ConfigError(f"seeds {out!r}: {bad[0]!r} is not an integer >= 0")
    dup = sorted({s for s in out if out.count(s) > 1})
    if dup:
        raise ConfigError(f"--seeds {seeds!r}: seed {dup[0]} is given twice; give each once")
    if not out:
        raise ConfigError(f"--seeds {seeds!r}: no seed; {how}")
    return out


def _split_values(text: str) -> list[str]:
    """``text`` split at the commas outside brackets, braces and quotes (``[1, 2],[3, 4]``)."""
    parts, depth, quote, start = [], 0, "", 0
    for i, ch in enumerate(text):
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    parts.append(text[start:])
    return [p.strip() for p in parts]


def parse_grid(items: Iterable[str]) -> dict[str, list]:
    """The grid of ``--grid key=v1,v2`` items: each value parsed as TOML
    (:func:`labkit.config.parse_value`; lists keep their commas: ``crop=[1, 2],[3, 4]``).

    Raises
    ------
    ConfigError
        An item without ``=``, without a value, or a key given twice.
    """
    grid: dict[str, list] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--grid {item!r}: expected key=v1,v2 (e.g. --grid views=4,5)")
        key, text = (s.strip() for s in item.split("=", 1))
        values = _split_values(text)
        if not key or any(v == "" for v in values):
            raise ConfigError(
                f"--grid {item!r}: give a key and comma-separated values, e.g. --grid views=4,5"
            )
        if key in grid:
            raise ConfigError(f"--grid {key}=... is given twice; give all its values in one")
        parsed = [parse_value(v) for v in values]
        seen: dict[str, str] = {}
        for raw, value in zip(values, parsed, strict=True):
            label = json.dumps(value, sort_keys=True, default=str)
            if label in seen:
                raise ConfigError(
                    f"--grid {item!r}: the value {raw.strip()!r} is given twice (as "
                    f"{seen[label]!r} before); two cells of one point would share a folder. "
                    "Give each value once"
                )
            seen[label] = raw.strip()
        grid[key] = parsed
    return grid


def _check_grid(experiment: str, grid: Mapping[str, list], base: dict[str, Any]) -> None:
    """Refuse a grid key the experiment's config lacks, a swept ``seed`` / ``quick``, an
    empty value list or a value of the wrong type, naming the key and the fix."""
    toml = f"experiments/{experiment.replace('-', '_')}.toml"
    for key, values in grid.items():
        if key in _NOT_GRID:
            raise ConfigError(f"--grid {key}=...: give {key} with {_NOT_GRID[key]}, not --grid")
        if key not in base:
            close = difflib.get_close_matches(key, list(base), n=1)
            hint = f"did you mean {close[0]!r}? " if close else ""
            raise ConfigError(
                f"--grid {key}=...: experiment {experiment!r} has no key {key!r} ({toml}); "
                f"{hint}keys: {sorted(k for k in base if k not in _NOT_GRID)}"
            )
        if key in TABLE_COLUMNS:
            raise ConfigError(f"--grid {key}=...: {key!r} is a column of the sweep's table")
        if isinstance(values, (str, bytes)) or not isinstance(values, Iterable):
            raise ConfigError(f"grid[{key!r}] = {values!r}: give a list of values")
        if len(list(values)) == 0:
            raise ConfigError(f"--grid {key}=: give at least one value")
        for value in values:
            check_type(key, value, base[key], where="--grid")


def _label(value: Any) -> str:
    """A grid value as the tables and folder names show it (TOML-like)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_label(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {_label(v)}" for k, v in value.items()) + "}"
    return str(value)


def _slug(point: Mapping[str, Any]) -> str:
    if not point:
        return "default"
    parts = []
    for key, value in point.items():
        text = re.sub(r"[^A-Za-z0-9._+-]+", "_", _label(value)).strip("_") or "_"
        parts.append(f"{key}={text}")
    return ",".join(parts)


def config_hash(experiment: str, config: Mapping[str, Any]) -> str:
    """SHA-256 of the experiment's name and its effective config (seed and quick included),
    as ``run.json`` records it (JSON, keys sorted): what makes two cells the same run."""
    recorded = json.loads(json.dumps(dict(config), default=str))
    text = json.dumps({"experiment": experiment, "config": recorded}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def plan_cells(
    experiment: str,
    grid: Mapping[str, list],
    seeds: str | int | Iterable[int],
    *,
    quick: bool = False,
    overrides: Mapping[str, Any] | None = None,
    out_dir: Path | str = ".",
) -> list[Cell]:
    """The cells of a sweep, every config checked (keys, types, ``[limits]``) before any
    work: the grid's points (the product of its values, in key order) times ``seeds``.

    Raises
    ------
    ConfigError
        An unknown experiment, grid key or ``overrides`` key, a value of the wrong type or
        out of range (naming the grid point), bad seeds.
    """
    resolve(experiment)
    seeds = parse_seeds(seeds)
    fixed = dict(overrides or {})
    base = load_config(experiment, fixed, quick=quick, seed=seeds[0])
    _check_grid(experiment, grid, base)
    keys = list(grid)
    points = [
        dict(zip(keys, combo, strict=True)) for combo in itertools.product(*(grid[k] for k in keys))
    ]
    slugs = [_slug(p) for p in points]
    if len(set(slugs)) < len(slugs) or any(len(s) > 120 for s in slugs):
        slugs = [f"{s[:100]}-{hashlib.sha256(s.encode()).hexdigest()[:8]}" for s in slugs]
    root = Path(out_dir).resolve() / "cells"
    cells = []
    for point, slug in zip(points, slugs, strict=True):
        for seed in seeds:
            merged = {**fixed, **point}
            try:
                config = load_config(experiment, merged, quick=quick, seed=seed)
            except ConfigError as exc:
                shown = ", ".join(f"{k}={_label(v)}" for k, v in point.items())
                raise ConfigError(f"--grid point {shown}: {exc}") from exc
            cells.append(
                Cell(
                    experiment,
                    dict(point),
                    seed,
                    slug,
                    root / slug / f"seed-{seed}",
                    merged,
                    bool(quick),
                    config_hash(experiment, config),
                )
            )
    return cells
