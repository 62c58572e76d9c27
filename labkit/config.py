"""Experiment configs: ``experiments/<name>.toml`` loaded, type-checked and range-checked.

The one way labkit reads a config: :func:`load_config` gives an experiment's TOML, then its
``[quick]`` values in QUICK mode, then ``--set`` overrides, each override of the type of the
value it replaces (:func:`check_type`) and every value within the TOML's ``[limits]``
(:func:`check_limits`). ``[targets]`` are read by :func:`labkit.results.load_targets`.

An override must have the type of the value it replaces: booleans are ``true``/``false``,
integers ``3``, numbers ``0.5`` (an integer is fine for a number), strings ``"text"``, lists
``[1, 2]``; anything else is refused with that spelling. An optional ``[limits]`` table gives
each key's range, checked on the effective config before any work::

    [limits]
    stops = [1, 1e9]          # [min, max], both inclusive
    step_deg = { gt = 0, le = 360 }   # or a table of ge / gt / le / lt bounds
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Any

from labkit.datasets import REPO_ROOT
from labkit.errors import ConfigError

__all__ = [
    "CONFIG_DIR", "TOML_SPELLING", "check_limits", "check_type", "config_path", "load_config",
    "parse_value",
]

CONFIG_DIR = REPO_ROOT / "experiments"



def parse_value(text: str) -> Any:
    """Parse a ``--set`` value as TOML (numbers, booleans, strings, lists); else a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


#: the TOML spelling of each kind of value, named in refusals
TOML_SPELLING = {
    "a boolean": "true/false (lower case, no quotes)",
    "an integer": "an integer like 3 (no quotes, no decimal point)",
    "a number": "a number like 0.5 or 3 (no quotes)",
    "a string": 'a quoted string like "text"',
    "a list": "a list like [1, 2]",
    "a table": "an inline table like { a = 1 }",
}


def _kind(default: Any) -> str | None:
    if isinstance(default, bool):
        return "a boolean"
    if isinstance(default, int):
        return "an integer"
    if isinstance(default, float) or default is None:
        return "a number"
    if isinstance(default, str):
        return "a string"
    if isinstance(default, (list, tuple)):
        return "a list"
    if isinstance(default, dict):
        return "a table"
    return None


def check_type(key: str, value: Any, default: Any, *, where: str = "--set") -> Any:
    """Check ``value`` against the type of ``default`` and return it (an integer given for a
    number is returned as a float).

    Parameters
    ----------
    key, value
        The setting and its new value (``--set`` values are parsed by :func:`parse_value`).
    default
        The value it replaces; ``None`` stands for an optional number.
    where
        How the refusal names the source (``"--set"``, a file name, ``"notebook parameter"``).

    Raises
    ------
    ConfigError
        When the types differ, naming the key, the value, the default and the TOML spelling.
    """
    kind = _kind(default)
    if kind is None or (default is None and value is None):
        return value
    ok = {
        "a boolean": isinstance(value, bool),
        "an integer": isinstance(value, int) and not isinstance(value, bool),
        "a number": isinstance(value, (int, float)) and not isinstance(value, bool),
        "a string": isinstance(value, str),
        "a list": isinstance(value, (list, tuple)),
        "a table": isinstance(value, dict),
    }[kind]
    if not ok:
        hint = ""
        if isinstance(value, str) and kind != "a string":
            parsed = parse_value(value)
            if not isinstance(parsed, str) and _kind(parsed) == kind:
                hint = f" (write {value} without quotes)"
        shown = default if not isinstance(default, tuple) else list(default)
        raise ConfigError(
            f"{where} {key}={value!r}: {key} is {kind} (default {_toml(shown)}); "
            f"TOML spelling: {TOML_SPELLING[kind]}{hint}"
        )
    if kind == "a number":
        return float(value)
    return value


def _toml(value: Any) -> str:
    """``value`` as TOML would spell it (for messages)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return repr(value)


def _bounds(key: str, spec: Any, path: Path) -> dict[str, float]:
    """``[min, max]`` or ``{ge/gt/le/lt = x}`` -> a dict of bounds."""
    if isinstance(spec, (list, tuple)) and len(spec) == 2:
        return {"ge": spec[0], "le": spec[1]}
    if isinstance(spec, dict) and spec and set(spec) <= {"ge", "gt", "le", "lt"}:
        return dict(spec)
    raise ConfigError(
        f"{path.name} [limits] {key} = {spec!r}: give [min, max] or a table of ge/gt/le/lt, "
        "e.g. { gt = 0, le = 360 }"
    )


def check_limits(config: dict[str, Any], limits: dict[str, Any], path: Path) -> None:
    """Refuse a value of ``config`` outside its ``[limits]`` range (lists: every element),
    naming the key, the value and the range."""
    symbols = {"ge": ">=", "gt": ">", "le": "<=", "lt": "<"}
    tests = {
        "ge": lambda v, b: v >= b,
        "gt": lambda v, b: v > b,
        "le": lambda v, b: v <= b,
        "lt": lambda v, b: v < b,
    }
    for key, spec in limits.items():
        if key not in config:
            raise ConfigError(f"{path.name} [limits] names {key!r}, which is not a key of it")
        bounds = _bounds(key, spec, path)
        value = config[key]
        items = value if isinstance(value, (list, tuple)) else [value]
        for item in items:
            if not isinstance(item, (int, float)) or isinstance(item, bool):
                continue  # the type check names wrong types
            bad = [f"{symbols[b]} {x:g}" for b, x in bounds.items() if not tests[b](item, x)]
            if bad or (isinstance(item, float) and not math.isfinite(item)):
                rng = " and ".join(f"{symbols[b]} {x:g}" for b, x in bounds.items())
                raise ConfigError(
                    f"{key}={_toml(value)} is out of range: {key} must be {rng} "
                    f"({path.name} [limits]); give a value in range with --set {key}=..."
                )


def config_path(name: str, config_dir: Path | None = None) -> Path:
    """Where experiment ``name``'s TOML lives: ``experiments/<name, - as _>.toml``."""
    return (config_dir or CONFIG_DIR) / f"{name.replace('-', '_')}.toml"


def load_config(
    name: str,
    overrides: dict[str, Any] | None = None,
    *,
    quick: bool = False,
    seed: int | None = None,
    config_dir: Path | None = None,
) -> dict[str, Any]:
    """The config of experiment ``name``: its TOML, then ``[quick]`` values when ``quick``,
    then ``overrides``. Unknown override keys raise, naming the keys the config has; an
    override of another type than its default (:func:`check_type`) and a value outside the
    TOML's ``[limits]`` (:func:`check_limits`) raise too.

    ``config["seed"]`` is ``seed`` when given, else the TOML's (or an override's) ``seed``,
    else 0; a ``seed`` that disagrees with an overridden ``seed`` raises."""
    path = config_path(name, config_dir)
    if not path.is_file():
        raise ConfigError(f"experiment {name!r} has no config file {path}")
    with path.open("rb") as fh:
        raw = tomllib.load(fh)
    quick_values = raw.pop("quick", {})
    limits = raw.pop("limits", {})
    raw.pop("targets", None)  # labkit.results.load_targets reads them
    config = dict(raw)
    if quick:
        config.update(quick_values)
    for key, value in (overrides or {}).items():
        if key not in config:
            raise ConfigError(
                f"--set {key}=...: {path.name} has no key {key!r}; keys: {sorted(config)}"
            )
        config[key] = check_type(key, value, config[key])
    check_limits(config, limits, path)
    config["quick"] = bool(quick)
    if seed is None:
        config["seed"] = int(config.get("seed", 0))
    else:
        if "seed" in (overrides or {}) and int(overrides["seed"]) != int(seed):
            raise ConfigError(
                f"seed={seed} and --set seed={overrides['seed']} disagree; give one of them"
            )
        config["seed"] = int(seed)
    if config["seed"] < 0:  # numpy's generators refuse it, deep inside the first draw
        raise ConfigError(
            f"{name}: seed={config['seed']}: give a non-negative integer (--seed 0, 1, ...)"
        )
    return config
