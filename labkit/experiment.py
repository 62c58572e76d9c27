"""Experiment plumbing: configs in ``experiments/<name>.toml``, ``metrics.json``, the registry.

Every experiment is a function ``run(config: dict, out_dir: Path) -> dict`` that writes its
figures and artefacts under ``out_dir`` and returns a flat dict of named numbers and strings,
which :func:`run_experiment` writes to ``out_dir/metrics.json``. ``config`` holds the TOML
values with ``--set`` overrides applied, plus ``quick`` (bool) and ``seed`` (int).
"""

from __future__ import annotations

import importlib
import json
import math
import time
from pathlib import Path
from typing import Any

from labkit.errors import ConfigError

try:  # Python 3.11 has tomllib; tomli is the same parser for older ones
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib

REPO_ROOT = Path(__file__).resolve().parent.parent
CONFIG_DIR = REPO_ROOT / "experiments"

#: experiment name -> "module:function"
EXPERIMENTS: dict[str, str] = {
    "calibration": "labkit.calibration:run_experiment",
    "figure-scan": "labkit.scans:run_figure_scan",
    "room-scan": "labkit.scans:run_room_scan",
    "mobile-scan": "labkit.scans:run_mobile_scan",
    "depth-study": "labkit.depth.study:run_experiment",
}


def parse_value(text: str) -> Any:
    """Parse a ``--set`` value as TOML (numbers, booleans, strings, lists); else a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def load_config(
    name: str,
    overrides: dict[str, Any] | None = None,
    *,
    quick: bool = False,
    seed: int | None = None,
    config_dir: Path | None = None,
) -> dict[str, Any]:
    """The config of experiment ``name``: its TOML, then ``[quick]`` values when ``quick``,
    then ``overrides``. Unknown override keys raise, naming the keys the config has.

    ``config["seed"]`` is ``seed`` when given, else the TOML's (or an override's) ``seed``,
    else 0; a ``seed`` that disagrees with an overridden ``seed`` raises."""
    path = (config_dir or CONFIG_DIR) / f"{name.replace('-', '_')}.toml"
    if not path.is_file():
        raise ConfigError(f"experiment {name!r} has no config file {path}")
    with path.open("rb") as fh:
        raw = tomllib.load(fh)
    quick_values = raw.pop("quick", {})
    config = dict(raw)
    if quick:
        config.update(quick_values)
    for key, value in (overrides or {}).items():
        if key not in config:
            raise ConfigError(
                f"--set {key}=...: {path.name} has no key {key!r}; keys: {sorted(config)}"
            )
        config[key] = value
    config["quick"] = bool(quick)
    if seed is None:
        config["seed"] = int(config.get("seed", 0))
    else:
        if "seed" in (overrides or {}) and int(overrides["seed"]) != int(seed):
            raise ConfigError(
                f"seed={seed} and --set seed={overrides['seed']} disagree; give one of them"
            )
        config["seed"] = int(seed)
    return config


def _check_flat(metrics: dict[str, Any]) -> None:
    for key, value in metrics.items():
        if not isinstance(key, str):
            raise ConfigError(f"metrics key {key!r} is not a string")
        if isinstance(value, bool) or isinstance(value, (int, str)) or value is None:
            continue
        if isinstance(value, float):
            if not math.isfinite(value):
                raise ConfigError(f"metrics[{key!r}] = {value}: not finite")
            continue
        raise ConfigError(f"metrics[{key!r}] is {type(value).__name__}: metrics.json is flat")


def write_metrics(out_dir: Path, metrics: dict[str, Any]) -> Path:
    """Write a flat ``metrics.json`` (numbers, strings, booleans) and return its path."""
    clean = {k: (v.item() if hasattr(v, "item") else v) for k, v in metrics.items()}
    _check_flat(clean)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "metrics.json"
    path.write_text(json.dumps(clean, indent=2, sort_keys=True) + "\n")
    return path


def resolve(name: str):
    if name not in EXPERIMENTS:
        raise ConfigError(f"unknown experiment {name!r}; choose one of {sorted(EXPERIMENTS)}")
    module_name, func = EXPERIMENTS[name].split(":")
    try:
        module = importlib.import_module(module_name)
        return getattr(module, func)
    except (ModuleNotFoundError, AttributeError) as exc:
        raise ConfigError(f"experiment {name!r} is not implemented yet ({exc})") from exc


def run_experiment(
    name: str,
    out_dir: Path | str,
    *,
    quick: bool = False,
    seed: int = 0,
    overrides: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Run one experiment end to end and write ``out_dir/metrics.json``."""
    out_dir = Path(out_dir)
    func = resolve(name)
    config = load_config(name, overrides, quick=quick, seed=seed)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    metrics = dict(func(config, out_dir))
    metrics.setdefault("experiment", name)
    metrics.setdefault("quick", bool(quick))
    metrics.setdefault("seed", int(seed))
    metrics.setdefault("time_total_s", time.perf_counter() - t0)
    write_metrics(out_dir, metrics)
    return metrics
