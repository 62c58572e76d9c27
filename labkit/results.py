"""Results as data: long-form (tidy) tables, their flattening into ``metrics.json``, and the
targets each experiment is measured against.

A study's results are one long-form table, a row per measured number::

    scene | variant_kind | variant | region | metric | value

(:data:`COLUMNS`; a study may add key columns of its own). ``metrics.json`` is a flattening of
it (:func:`flatten`), summaries are group-bys of it, and a value that could not be measured
is absent or NaN, never a sentinel such as -1. :func:`write_table` writes the table as CSV
(and Parquet when ``pyarrow`` is installed) next to ``metrics.json``.

Targets live in each experiment's TOML under ``[targets]``::

    [targets]
    wall_rms_mm = { le = 9.7, what = "mesh wall RMS to the true plane", source = "Study A" }

:func:`load_targets` reads them and :func:`check_targets` measures a run's metrics against
them: one row per target with the value, the limit and ``met`` / ``missed`` / ``absent``.
:func:`markdown_table` renders any table as Markdown for a notebook's generated findings.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import tomllib
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

from labkit.atomic import atomic_path
from labkit.errors import ConfigError

__all__ = [
    "COLUMNS",
    "tidy",
    "metrics_rows",
    "flatten",
    "write_table",
    "read_table",
    "markdown_table",
    "Target",
    "OPS",
    "parse_targets",
    "load_targets",
    "check_targets",
    "targets_markdown",
]

#: the experiments' TOML files (as :data:`labkit.config.CONFIG_DIR`)
CONFIG_DIR = Path(__file__).resolve().parent.parent / "experiments"

#: the key columns of a long-form results table, then ``value``
COLUMNS = ("scene", "variant_kind", "variant", "region", "metric")

#: comparison of a target: name -> (symbol, test)
OPS: dict[str, tuple[str, Callable[[float, float], bool]]] = {
    "le": ("<=", lambda v, x: v <= x),
    "lt": ("<", lambda v, x: v < x),
    "ge": (">=", lambda v, x: v >= x),
    "gt": (">", lambda v, x: v > x),
}


def _is_number(value: Any) -> bool:
    """A real number (numpy scalars included), not a bool."""
    import numpy as np

    return isinstance(value, numbers.Real) and not isinstance(value, bool | np.bool_)


def _is_missing(value: Any) -> bool:
    return value is None or (_is_number(value) and math.isnan(float(value)))


def tidy(rows: Iterable[Mapping[str, Any]], columns: Iterable[str] = COLUMNS):
    """A long-form table from row dicts: every row gets every key column (missing ones are
    ``""``), ``value`` is a float; rows without a value (None or NaN) are dropped, so that a
    number that could not be measured is absent rather than faked.

    Returns
    -------
    pandas.DataFrame with the key ``columns`` (in order), ``value``, then any other keys the
    rows carry (e.g. ``unit``)
    """
    import pandas as pd

    columns = list(columns)
    out = []
    for row in rows:
        if "metric" not in row or "value" not in row:
            raise ValueError(f"tidy: every row needs 'metric' and 'value', got {sorted(row)}")
        value = row["value"]
        if _is_missing(value):
            continue
        if isinstance(value, bool):
            value = float(value)
        if not _is_number(value):
            raise ValueError(f"tidy: metric {row['metric']!r} has a non-numeric value {value!r}")
        out.append({**{c: "" for c in columns}, **row, "value": float(value)})
    extra = sorted({k for r in out for k in r} - set(columns) - {"value"})
    out = [{**{k: "" for k in extra}, **r} for r in out]  # absent labels: "" as in the CSV
    return pd.DataFrame(out, columns=[*columns, "value", *extra])


def metrics_rows(
    metrics: Mapping[str, Any], scene: str = "", variant_kind: str = "run", variant: str = ""
):
    """A flat metrics dict (a run's, or a study variant's) as a long-form table
    (:func:`tidy`): a row per numeric metric; strings and flags are labels, not
    measurements, and are left out; missing values are absent."""
    rows = [
        {"scene": scene, "variant_kind": variant_kind, "variant": variant, "metric": k, "value": v}
        for k, v in metrics.items()
        if _is_number(v)
    ]
    return tidy(rows)


def flatten(table, key: Callable[[Mapping[str, Any]], str | None]) -> dict[str, float]:
    """``metrics.json``'s flat dict from a long-form table: ``key(row)`` names each row's
    entry (None leaves the row out). Two rows that map to one key raise: the flattening must
    not lose numbers silently."""
    flat: dict[str, float] = {}
    for row in table.to_dict("records"):
        name = key(row)
        if name is None:
            continue
        if name in flat:
            raise ValueError(f"flatten: two rows map to the key {name!r}; make the key unique")
        flat[name] = float(row["value"])
    return flat


def write_table(table, out_dir: Path | str, name: str = "results") -> list[Path]:
    """Write ``table`` as ``out_dir/<name>.csv`` (and ``<name>.parquet`` when pyarrow is
    installed); returns the paths written."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / f"{name}.csv"]
    with atomic_path(paths[0]) as tmp:
        table.to_csv(tmp, index=False)
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        return paths
    paths.append(out_dir / f"{name}.parquet")
    with atomic_path(paths[1]) as tmp:
        table.to_parquet(tmp, index=False)
    return paths


def read_table(path: Path | str):
    """A long-form table written by :func:`write_table` (CSV or Parquet); key columns are
    read as strings (an empty key stays ``""``)."""
    import pandas as pd

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no results table there (run the experiment first)")
    if path.suffix == ".parquet":
        return pd.read_parquet(path)
    table = pd.read_csv(path, keep_default_na=False, na_values={"value": ["", "nan", "NaN"]})
    for c in table.columns:
        if c != "value" and table[c].dtype == object:
            table[c] = table[c].astype(str)
    return table


def _cell(value: Any, digits: int) -> str:
    if _is_missing(value):
        return ""
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        if value.is_integer() and abs(value) >= 1000:
            return f"{value:,.0f}"
        return f"{value:.{digits}f}"
    return str(value).replace("|", "\\|")


def markdown_table(table, digits: int = 2, index: bool = True) -> str:
    """A pandas DataFrame (or Series) as a GitHub Markdown table, floats to ``digits``
    decimals (for generated findings; no extra dependency)."""
    import pandas as pd

    if isinstance(table, pd.Series):
        table = table.to_frame()
    cols = ([table.index.name or ""] if index else []) + [str(c) for c in table.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for idx, row in table.iterrows():
        cells = ([_cell(idx, digits)] if index else []) + [_cell(v, digits) for v in row]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# Targets
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Target:
    """One target: ``metric`` ``op`` ``limit`` (e.g. ``wall_rms_mm <= 9.7``).

    Attributes
    ----------
    metric : the key of the run's metrics it tests
    op : "le", "lt", "ge" or "gt" (:data:`OPS`)
    limit : the bound, in the metric's unit
    what : what it means, for the table
    source : where it comes from (the study, an issue, ...)
    """

    metric: str
    op: str
    limit: float
    what: str = ""
    source: str = ""

    def __post_init__(self) -> None:
        if self.op not in OPS:
            raise ConfigError(f"target {self.metric!r}: op {self.op!r}, use one of {list(OPS)}")

    def test(self, value: float) -> bool:
        return bool(OPS[self.op][1](value, self.limit))

    @property
    def label(self) -> str:
        return f"{self.metric} {OPS[self.op][0]} {self.limit:g}"


def parse_targets(table: Mapping[str, Any], where: str = "[targets]") -> list[Target]:
    """Targets from a TOML ``[targets]`` table: ``metric = { le = 9.7, what = "...",
    source = "..." }``, exactly one of ``le`` / ``lt`` / ``ge`` / ``gt`` each."""
    out = []
    for metric, spec in table.items():
        if not isinstance(spec, Mapping):
            raise ConfigError(
                f'{where} {metric} = {spec!r}: give a table, e.g. {{ le = 9.7, what = "..." }}'
            )
        unknown = set(spec) - set(OPS) - {"what", "source"}
        ops = [k for k in spec if k in OPS]
        if unknown or len(ops) != 1:
            raise ConfigError(
                f"{where} {metric}: give exactly one of le / lt / ge / gt (and optionally what, "
                f"source); got keys {sorted(spec)}"
            )
        limit = spec[ops[0]]
        if isinstance(limit, bool) or not isinstance(limit, int | float):
            raise ConfigError(f"{where} {metric}: {ops[0]} = {limit!r} is not a number")
        out.append(
            Target(
                metric,
                ops[0],
                float(limit),
                str(spec.get("what", "")),
                str(spec.get("source", "")),
            )
        )
    return out


def load_targets(name: str, config_dir: Path | None = None) -> list[Target]:
    """The ``[targets]`` of experiment ``name``'s TOML (``experiments/<name>.toml``); empty
    when it has none."""
    path = (config_dir or CONFIG_DIR) / f"{name.replace('-', '_')}.toml"
    if not path.is_file():
        raise ConfigError(f"experiment {name!r} has no config file {path}")
    with path.open("rb") as fh:
        raw = tomllib.load(fh)
    return parse_targets(raw.get("targets", {}), f"{path.name} [targets]")


def check_targets(metrics: Mapping[str, Any], targets: Iterable[Target]):
    """A run's metrics against its targets.

    Returns
    -------
    pandas.DataFrame, one row per target (index: its label, e.g. ``wall_rms_mm <= 9.7``) with
    ``what``, ``value``, ``limit``, ``status`` ("met", "missed", or "absent" where the run has
    no such metric or it is NaN) and ``source``
    """
    import pandas as pd

    rows = {}
    for t in targets:
        value = metrics.get(t.metric)
        if not _is_number(value) or _is_missing(value):
            status, value = "absent", float("nan")
        else:
            status = "met" if t.test(float(value)) else "missed"
        rows[t.label] = {
            "what": t.what,
            "value": float(value),
            "limit": t.limit,
            "status": status,
            "source": t.source,
        }
    table = pd.DataFrame.from_dict(
        rows, orient="index", columns=["what", "value", "limit", "status", "source"]
    )
    table.index.name = "target"
    return table


def targets_markdown(table, digits: int = 2, source: bool = True) -> str:
    """The :func:`check_targets` table as Markdown with a one-line tally in front (and the
    ``source`` column, where each target comes from, unless ``source=False``)."""
    counts = table["status"].value_counts()
    tally = ", ".join(f"{int(counts.get(s, 0))} {s}" for s in ("met", "missed", "absent"))
    cols = ["what", "value", "limit", "status"] + (["source"] if source else [])
    return f"**Targets: {tally}.**\n\n" + markdown_table(table[cols], digits)


def check_targets_interval(summary, targets: Iterable[Target]):
    """Targets against the 95 % interval of a metric over seeds (a sweep's ``summary.csv``:
    ``metric``, ``mean``, ``ci_low``, ``ci_high``, ``n``), so that a miss can be told from
    noise.

    ``status`` is "met" when the whole interval meets the bound, "missed" when none of it
    does, "within noise" when the bound lies inside the interval (one seed could meet it and
    another miss it), and "absent" where the sweep has no such metric (or one seed only, which
    has no interval).

    Returns
    -------
    pandas.DataFrame, one row per target (index: its label) with ``what``, ``mean``,
    ``ci_low``, ``ci_high``, ``n``, ``limit``, ``status`` and ``source``
    """
    import pandas as pd

    by_metric = {str(r["metric"]): r for _, r in summary.iterrows()}
    rows = {}
    for t in targets:
        r = by_metric.get(t.metric)
        lo, hi = (float(r["ci_low"]), float(r["ci_high"])) if r is not None else (math.nan,) * 2
        if r is None or math.isnan(lo) or math.isnan(hi):
            status = "absent"
        else:
            ends = (t.test(lo), t.test(hi))
            status = "met" if all(ends) else "missed" if not any(ends) else "within noise"
        rows[t.label] = {
            "what": t.what,
            "mean": float(r["mean"]) if r is not None else math.nan,
            "ci_low": lo,
            "ci_high": hi,
            "n": int(r["n"]) if r is not None else 0,
            "limit": t.limit,
            "status": status,
            "source": t.source,
        }
    columns = ["what", "mean", "ci_low", "ci_high", "n", "limit", "status", "source"]
    table = pd.DataFrame.from_dict(rows, orient="index", columns=columns)
    table.index.name = "target"
    return table
