"""The notebooks' studies over seeds: every study a sweep, its tables with 95 % intervals.

Each study of notebooks 01-04 (the figure scan's fragmentation variants, the room scan's
pan step, static against mobile, the drift of a long traverse, the headline runs of each
experiment) is a list of :class:`Variant` s of one ``labkit run`` experiment. Running a study
over seeds is one :func:`labkit.runner.sweep.run_sweep` per variant (a cell per seed, each its own
run folder ``<out>/<study>/<variant>/cells/default/seed-<n>/``, resumable: a cell already
complete with the same config is read back), on one Dask client for the whole notebook
(:func:`run_studies`). The same seed gives the same numbers as the notebook's own loop over
the variants did: seed ``s`` of a variant is ``labkit run EXPERIMENT --seed s --set ...``.

What comes back (:class:`StudiesResult`):

* :meth:`StudiesResult.summary`: per variant and metric the mean, std, n and the 95 %
  percentile-bootstrap interval of the mean (:func:`labkit.runner.sweep.bootstrap_ci`);
* :meth:`StudiesResult.table`: the study's wide table, a row per variant, a column per metric
  (the mean over the seeds), with ``<metric> ci_low`` / ``ci_high`` columns when there are
  two seeds or more;
* :meth:`StudiesResult.per_seed`: the notebook's headline numbers per seed, the names of its
  experiment's ``[targets]`` (a variant's ``prefix`` names its metrics, e.g.
  ``yaw_icp.wall_rms_mm``; :data:`DERIVED` adds paired ones such as the static minus the
  mobile voxel gap of the same seed);
* :meth:`StudiesResult.targets`: those targets against the intervals
  (:func:`labkit.results.check_targets_interval`: met, missed, within noise, absent).

How many seeds (:func:`seed_count`): the notebooks' ``SEEDS`` parameter; by default 2 in
QUICK mode and 1 in full mode, so that ``make reproduce`` stays the one-seed figures job;
``python -m labkit reproduce --seeds 10`` (``make sweeps``) runs the same notebooks over 10
seeds. With one seed a study is the notebook's own loop (no intervals). The headline runs
(a study with ``headline=True``: the experiment's own run, scanned again per seed) run in
full mode with two seeds or more only.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from labkit.atomic import atomic_path
from labkit.config import load_config
from labkit.errors import ConfigError, LabkitError
from labkit.parallel import resolve_workers
from labkit.results import check_targets_interval, load_targets
from labkit.runner import sweep
from labkit.runner.registry import DEPTH_STUDY
from labkit.scans.experiments import (
    DRIFT_KEYS,
    DRIFT_VARIANTS,
    FIGURE_SCAN,
    FIGURE_VARIANT_KEYS,
    MOBILE_SCAN,
    ROOM_SCAN,
    ROOM_STEP_KEYS,
    STATIC_MOBILE_KEYS,
    static_vs_mobile_values,
)

__all__ = [
    "Variant",
    "Study",
    "STUDIES",
    "seed_count",
    "run_studies",
    "StudiesResult",
    "plot_intervals",
    "targets_markdown",
    "headline_markdown",
]


@dataclasses.dataclass(frozen=True)
class Variant:
    """One row of a study: ``label`` as the tables show it, the ``--set`` overrides of its
    runs, the ``prefix`` its metrics take among the headline numbers (None: not a headline;
    ``""``: unprefixed, the experiment's own run) and the modes it runs in."""

    label: str
    overrides: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    prefix: str | None = None
    modes: tuple[str, ...] = ("quick", "full")


@dataclasses.dataclass(frozen=True)
class Study:
    """A notebook study: its ``name`` (folder and key), the ``experiment`` its variants run,
    a ``title``, the variants, overrides of every run (``fixed``: a mapping, or a function
    of the notebook's config for values taken from it), the ``metrics`` its table shows and
    whether it is a ``headline`` run (skipped with one seed: the notebook ran it already)."""

    name: str
    experiment: str
    title: str
    variants: tuple[Variant, ...]
    metrics: tuple[str, ...]
    fixed: Mapping[str, Any] | Callable[[Mapping[str, Any]], Mapping[str, Any]] = (
        dataclasses.field(default_factory=dict)
    )
    headline: bool = False

    def fixed_for(self, config: Mapping[str, Any]) -> dict[str, Any]:
        return dict(self.fixed(config) if callable(self.fixed) else self.fixed)

    def variants_for(self, quick: bool) -> list[Variant]:
        mode = "quick" if quick else "full"
        return [v for v in self.variants if mode in v.modes]


FULL, QUICK = ("full",), ("quick",)

_FIGURE_KEYS = ("accuracy_mm", "completeness_pct", "fscore", "fragments", "points")
_ROOM_KEYS = ("accuracy_mm", "completeness_pct", "fscore", "missing_volume_pct", "voxel_gap_pct",
              "mesh_accuracy_mm", "wall_rms_mm", "wall_rms_cloud_mm")
_MOBILE_KEYS = ("accuracy_mm", "completeness_pct", "missing_volume_pct", "voxel_gap_pct",
                "mesh_accuracy_mm",
                "wall_rms_mm", "seam_mm", "drift_odometry_mm_per_2m",
                "drift_registered_mm_per_2m")


def _drift_base(config: Mapping[str, Any]) -> dict[str, Any]:
    """The drift study's traverse: ``drift_stops`` stops from ``drift_start``, no mesh."""
    return {"stops": config["drift_stops"], "start": list(config["drift_start"]), "mesh": False}


_FIGURE, _ROOM, _MOBILE = FIGURE_SCAN.experiment, ROOM_SCAN.experiment, MOBILE_SCAN.experiment
_DEPTH = DEPTH_STUDY.name

#: the studies of each notebook, in the order the notebook shows them
STUDIES: dict[str, tuple[Study, ...]] = {
    "01_figure_scan": (
        Study("figure", _FIGURE, "the figure scan (the study's 6 stops)",
              (Variant("figure scan", prefix=""),),
              (*_FIGURE_KEYS, "mesh_accuracy_mm", "mesh_completeness_pct"), headline=True),
        Study("fragmentation", _FIGURE, "fragmentation: rig errors, stops and ICP",
              (Variant("study: 6 stops"),
               Variant("6 stops, true radius 25 mm longer", {"radius_error_m": 0.025}),
               Variant("6 stops, eccentricity ignored",
                       {"eccentricity_m": 0.0, "eccentricity_error_m": 0.035}, modes=FULL),
               Variant("6 stops, radius 25 mm off + ICP", {"radius_error_m": 0.025, "icp": True}),
               Variant("12 stops", {"stops": 12}, modes=FULL),
               Variant("24 stops", {"stops": 24}, modes=FULL),
               Variant("24 stops + ICP", {"stops": 24, "icp": True}, prefix="stops24_icp",
                       modes=FULL)),
              tuple(k for k in FIGURE_VARIANT_KEYS if k != "time_processing_s"),
              fixed={"mesh": False}),
    ),
    "02_room_scan": (
        Study("room", _ROOM, "the room scan, without and with the sector ICP",
              (Variant("no ICP", prefix=""),
               Variant("yaw ICP + loop closure", {"icp": True}, prefix="yaw_icp")),
              _ROOM_KEYS, headline=True),
        Study("room_step", _ROOM, "completeness against the pan step",
              (Variant("10 deg (36 views)", {"step_deg": 10.0}, modes=FULL),
               Variant("20 deg (18 views)", {"step_deg": 20.0}, modes=FULL),
               Variant("30 deg (12 views)", {"step_deg": 30.0}),
               Variant("60 deg (6 views)", {"step_deg": 60.0}, modes=QUICK)),
              ROOM_STEP_KEYS, fixed={"mesh": False}),
    ),
    "03_mobile_scan": (
        Study("mobile", _MOBILE, "the mobile scan (2 stops)",
              (Variant("mobile scan", prefix=""),), _MOBILE_KEYS, headline=True),
        Study("static_vs_mobile", _MOBILE, "a static panorama against the mobile scan",
              (Variant("static (1 stop)", {"stops": 1}),
               Variant("mobile (2 stops)", {"stops": 2}),
               Variant("mobile (3 stops)", {"stops": 3}, modes=FULL),
               Variant("mobile (4 stops)", {"stops": 4}, modes=FULL)),
              STATIC_MOBILE_KEYS, fixed={"mesh": False}),
        Study("drift", _MOBILE, "drift of the long traverse",
              tuple(Variant(label, over, prefix="long_traverse" if label == "registered" else None)
                    for label, over in DRIFT_VARIANTS.items()),
              DRIFT_KEYS, fixed=_drift_base),
    ),
    "04_depth_study": (
        Study("depth", _DEPTH, "the five environments (no held-out scenes)",
              (Variant("depth study", prefix=""),),
              ("avg_abs_err_pct_mean", "foreground_abs_err_pct_mean",
               "avg_abs_err_vs_gt_pct_mean", "time_infer_ensemble_ms"),
              fixed={"heldout_scenes": 0}, headline=True),
    ),
}


#: headline numbers computed per seed from a study's variants (paired, the same seed)
DERIVED: dict[str, Callable[[Mapping[tuple[str, str], float]], dict[str, float]]] = {
    "static_vs_mobile": static_vs_mobile_values,
}


def seed_count(seeds: Any, quick: bool) -> int:
    """A notebook's ``SEEDS`` parameter: None gives 2 in QUICK mode and 1 in full mode; else a
    positive integer (papermill's ``-p SEEDS 10``).

    Raises
    ------
    ConfigError
        Naming the parameter and the spelling to use.
    """
    if seeds is None:
        return 2 if quick else 1
    if isinstance(seeds, str) and seeds.strip().isdigit():
        seeds = int(seeds)
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise ConfigError(
            f"notebook parameter SEEDS={seeds!r}: give a positive integer (papermill: -p SEEDS "
            "10), or None for the default (2 in QUICK mode, 1 in full mode)"
        )
    return seeds


def _slug(label: str) -> str:
    return sweep.plan._slug({"v": label}).split("=", 1)[1]


@dataclasses.dataclass
class StudiesResult:
    """The sweeps of one notebook's studies (:func:`run_studies`).

    Attributes
    ----------
    notebook : the notebook's name (a key of :data:`STUDIES`)
    seeds : the seeds run
    studies : the studies that ran, by name
    sweeps : ``{(study, variant label): SweepResult}``
    """

    notebook: str
    seeds: list[int]
    studies: dict[str, Study]
    sweeps: dict[tuple[str, str], sweep.SweepResult]

    def _ordered(self, study: str, wide):
        """``wide`` (a variant per row, a metric per column) in the study's order of
        variants and metrics, those it holds."""
        spec = self.studies[study]
        labels = [v.label for v in spec.variants if v.label in wide.index]
        return wide.loc[labels, [m for m in spec.metrics if m in wide.columns]]

    def _check(self, study: str) -> Study:
        if study not in self.studies:
            raise ConfigError(
                f"study {study!r} did not run in {self.notebook}; it ran: {sorted(self.studies)}"
            )
        return self.studies[study]

    def failures(self) -> list[str]:
        """``"<study> / <variant> / seed-<n>: <error>"`` of every failed cell."""
        out = []
        for (study, label), res in self.sweeps.items():
            out += [f"{study} / {label} / seed-{o.cell.seed}: {o.error}" for o in res.failed]
        return out

    def long(self, study: str):
        """The study's cells as one long table: ``variant, seed, metric, value``."""
        import pandas as pd

        self._check(study)
        frames = []
        for (name, label), res in self.sweeps.items():
            if name == study:
                ok = res.table[res.table["status"] == "ok"]
                frames.append(ok[["seed", "metric", "value"]].assign(variant=label))
        table = pd.concat(frames, ignore_index=True)
        return table[["variant", "seed", "metric", "value"]]

    def summary(self, study: str):
        """Per variant (in the study's order) and metric: mean, std, n, ci_low, ci_high."""
        import pandas as pd

        spec = self._check(study)
        rows = []
        for (name, label), res in self.sweeps.items():
            if name != study:
                continue
            part = res.summary[res.summary["metric"].isin(spec.metrics)]
            rows.append(part.drop(columns=["point"]).assign(variant=label))
        table = pd.concat(rows, ignore_index=True)
        order = {m: i for i, m in enumerate(spec.metrics)}
        table = table.sort_values("metric", key=lambda s: s.map(order), kind="stable")
        labels = [v.label for v in spec.variants]
        table = table.sort_values("variant", key=lambda s: s.map(labels.index), kind="stable")
        columns = ["variant", "metric", "mean", "std", "n", "ci_low", "ci_high", "n_failed"]
        return table[columns].reset_index(drop=True)

    def table(self, study: str, seed: int | None = None):
        """The study's wide table: a row per variant, the mean of each metric over the seeds
        and, with two seeds or more, its interval (``<metric> ci_low`` / ``ci_high``); with
        ``seed``, that seed's values alone (the notebook's own run, for its targets)."""
        if seed is not None:
            if seed not in self.seeds:
                raise ConfigError(f"seed {seed} was not run; the seeds: {self.seeds}")
            long = self.long(study)
            long = long[long["seed"] == seed]
            return self._ordered(study, long.pivot(index="variant", columns="metric",
                                                   values="value"))
        summary = self.summary(study)
        wide = self._ordered(study, summary.pivot(index="variant", columns="metric",
                                                  values="mean"))
        labels, metrics = list(wide.index), list(wide.columns)
        if len(self.seeds) > 1:
            for edge in ("ci_low", "ci_high"):
                part = summary.pivot(index="variant", columns="metric", values=edge)
                for m in metrics:
                    wide[f"{m} {edge}"] = part.loc[labels, m]
            wide = wide[[c for m in metrics for c in (m, f"{m} ci_low", f"{m} ci_high")]]
        wide["n"] = summary.groupby("variant")["n"].min().loc[labels]
        wide.index.name = "variant"
        return wide

    def text_table(self, study: str, digits: int = 2):
        """:meth:`table` for reading: a cell per variant and metric, ``mean [ci_low,
        ci_high]`` with two seeds or more, else the value; and the seeds' count ``n``."""
        summary = self.summary(study)

        def cell(r) -> str:
            if not math.isfinite(r["ci_low"]):
                return f"{r['mean']:.{digits}f}"
            return f"{r['mean']:.{digits}f} [{r['ci_low']:.{digits}f}, {r['ci_high']:.{digits}f}]"

        summary = summary.assign(text=[cell(r) for _, r in summary.iterrows()])
        wide = self._ordered(study, summary.pivot(index="variant", columns="metric",
                                                  values="text"))
        wide["n"] = summary.groupby("variant")["n"].min().loc[wide.index]
        wide.columns.name = None
        return wide

    def per_seed(self):
        """The notebook's headline numbers per seed: ``seed, metric, value`` with the names
        of its experiments' ``[targets]`` (a variant's prefix; :data:`DERIVED`)."""
        import pandas as pd

        rows = []
        for seed in self.seeds:
            for name, spec in self.studies.items():
                values = {}
                for (study, label), res in self.sweeps.items():
                    if study != name:
                        continue
                    variant = next(v for v in spec.variants if v.label == label)
                    ok = res.table[(res.table["status"] == "ok") & (res.table["seed"] == seed)]
                    for metric, value in zip(ok["metric"], ok["value"], strict=True):
                        values[(label, metric)] = float(value)
                        if variant.prefix is not None:
                            key = f"{variant.prefix}.{metric}" if variant.prefix else metric
                            rows.append({"seed": seed, "metric": key, "value": float(value)})
                if name in DERIVED:
                    rows += [
                        {"seed": seed, "metric": k, "value": v}
                        for k, v in DERIVED[name](values).items()
                    ]
        return pd.DataFrame(rows, columns=["seed", "metric", "value"])

    def headline(self):
        """:meth:`per_seed` summarised: per metric the mean, std, n and 95 % interval."""
        table = self.per_seed().assign(status="ok", point="", cell="")
        return sweep.summarise(table).drop(columns=["point", "n_failed"])

    def targets(self, experiment: str | None = None):
        """The ``[targets]`` of the notebook's experiment against :meth:`headline`'s
        intervals (``check_targets_interval``)."""
        experiment = experiment or next(iter(self.studies.values())).experiment
        return check_targets_interval(self.headline(), load_targets(experiment))


    def write(self, out_dir: Path | str) -> list[Path]:
        """``<study>_over_seeds.csv`` (:meth:`summary`) of each study, and with two seeds or
        more ``headline_over_seeds.csv`` (:meth:`headline`) and ``targets_over_seeds.csv``
        (:meth:`targets`) into ``out_dir``."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        paths = []
        for name in self.studies:
            paths.append(out / f"{name}_over_seeds.csv")
            with atomic_path(paths[-1]) as tmp:
                self.summary(name).to_csv(tmp, index=False)
        if len(self.seeds) > 1:
            paths.append(out / "headline_over_seeds.csv")
            with atomic_path(paths[-1]) as tmp:
                self.headline().to_csv(tmp, index=False)
            paths.append(out / "targets_over_seeds.csv")
            with atomic_path(paths[-1]) as tmp:
                self.targets().to_csv(tmp)
        return paths


def targets_markdown(table, digits: int = 2) -> str:
    """:meth:`StudiesResult.targets` as Markdown, a tally of met / missed / within noise /
    absent in front."""
    from labkit.results import markdown_table

    counts = table["status"].value_counts()
    states = ("met", "missed", "within noise", "absent")
    tally = ", ".join(f"{int(counts.get(s, 0))} {s}" for s in states)
    cols = ["what", "mean", "ci_low", "ci_high", "n", "limit", "status"]
    return f"**Targets over seeds: {tally}.**\n\n" + markdown_table(table[cols], digits)


def _client_for(scheduler: Any, workers: int | None, n_cells: int):
    """One Dask client for all the notebook's sweeps, or ``"serial"`` when one process is
    all there is (``LABKIT_WORKERS=1`` beside another notebook, or a single cell)."""
    import contextlib

    if scheduler is not None:
        return contextlib.nullcontext(scheduler)
    if resolve_workers(workers, n_cells) <= 1:
        return contextlib.nullcontext(sweep.SERIAL)
    return sweep.running._client(None, workers, n_cells)


def run_studies(
    notebook: str,
    config: Mapping[str, Any],
    seeds: int | Iterable[int],
    *,
    quick: bool,
    out_dir: Path | str,
    studies: Sequence[str] | None = None,
    scheduler: Any = None,
    workers: int | None = None,
    progress: bool | None = None,
    strict: bool = True,
) -> StudiesResult:
    """Run the studies of ``notebook`` (:data:`STUDIES`) over ``seeds`` (a count ``n``: the
    config's seed and the ``n - 1`` after it, so that the notebook's own seed is among them;
    or a list).

    Parameters
    ----------
    config
        The notebook's config (``load_config(EXPERIMENT, quick=QUICK, seed=SEED)``): the
        keys its studies take values from (``drift_stops``) and the overrides it carries
        besides the TOML's (they become ``--set`` overrides of every cell).
    quick
        QUICK mode (the TOML's ``[quick]`` values and the QUICK variants).
    out_dir
        The studies' folder (``<out_dir>/<study>/<variant>/``); reruns resume there.
    studies
        Names of the studies to run. Default: the notebook's studies, and its headline runs
        in full mode with two seeds or more (with one seed the notebook's own run is that
        seed; QUICK numbers are not the headline ones, and leaving them out keeps the QUICK
        suite short).
    scheduler, workers
        As :func:`labkit.runner.sweep.run_sweep`; one process (``LABKIT_WORKERS=1``) runs the cells
        serially in this one.
    strict
        Raise when a cell failed, after all have run (a table would otherwise lack that
        seed or variant without a word); False returns the result, failures in
        :meth:`StudiesResult.failures`.

    Raises
    ------
    ConfigError
        An unknown notebook or study, bad seeds; every cell's config is checked before any
        work.
    LabkitError
        With ``strict``, when a cell failed (naming each, with its error).
    """
    if notebook not in STUDIES:
        raise ConfigError(f"notebook {notebook!r} has no studies over seeds; {sorted(STUDIES)}")
    first = int(config.get("seed", 0))
    if isinstance(seeds, int) and not isinstance(seeds, bool):
        seed_list = list(range(first, first + seeds))  # the notebook's SEED first
    else:
        seed_list = sweep.parse_seeds(seeds)
    if not seed_list:
        raise ConfigError(f"seeds={seeds!r}: give at least one seed")
    known = {s.name: s for s in STUDIES[notebook]}
    headline = len(seed_list) > 1 and not quick
    names = list(studies) if studies is not None else [
        s.name for s in STUDIES[notebook] if headline or not s.headline
    ]
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ConfigError(f"{notebook}: no study {unknown[0]!r}; its studies: {sorted(known)}")
    out = Path(out_dir)
    plans = []
    for name in names:
        spec = known[name]
        base = _config_overrides(spec.experiment, config, quick)
        for v in spec.variants_for(quick):
            overrides = {**base, **spec.fixed_for(config), **dict(v.overrides)}
            folder = out / name / _slug(v.label)
            sweep.plan_cells(spec.experiment, {}, seed_list, quick=quick, overrides=overrides,
                             out_dir=folder)  # every config checked before any work
            plans.append((name, v.label, spec.experiment, overrides, folder))
    sweeps = {}
    with _client_for(scheduler, workers, len(plans) * len(seed_list)) as client:
        for name, label, experiment, overrides, folder in plans:
            sweeps[(name, label)] = sweep.run_sweep(
                experiment, {}, seed_list, quick=quick, scheduler=client, out_dir=folder,
                progress=progress, overrides=overrides,
            )
    result = StudiesResult(notebook, seed_list, {n: known[n] for n in names}, sweeps)
    failed = result.failures()
    if failed and strict:
        shown = "\n  ".join(failed[:10]) + ("\n  ..." if len(failed) > 10 else "")
        raise LabkitError(
            f"{notebook}: {len(failed)} of {len(plans) * len(seed_list)} cells failed (each "
            f"folder's {sweep.ERROR_FILE} has the traceback; a rerun with the same out_dir "
            f"runs only these again):\n  {shown}"
        )
    return result


def _config_overrides(experiment: str, config: Mapping[str, Any], quick: bool) -> dict:
    """The keys where the notebook's ``config`` differs from the TOML's (a notebook that sets
    a value of its own passes it on to its studies); ``seed`` aside."""
    base = load_config(experiment, quick=quick, seed=int(config.get("seed", 0)))
    return {k: v for k, v in config.items() if k in base and k != "seed" and base[k] != v}


def plot_intervals(result: StudiesResult, study: str, metrics: Sequence[str], path=None):
    """Each metric's mean over the seeds per variant with its 95 % interval (error bars;
    a point alone where there is one seed), one panel per metric. Returns the figure, or
    with ``path`` the PNG written there (the figure closed)."""
    import matplotlib.pyplot as plt
    import numpy as np

    from labkit import plots

    summary = result.summary(study)
    labels = [v.label for v in result.studies[study].variants
              if v.label in set(summary["variant"])]
    fig, axes = plt.subplots(1, len(metrics), figsize=(4.2 * len(metrics), 0.5 + 0.45 *
                                                         len(labels) + 1), squeeze=False)
    for ax, metric in zip(axes[0], metrics, strict=True):
        part = summary[summary["metric"] == metric].set_index("variant").reindex(labels)
        y = np.arange(len(labels))
        mean = part["mean"].to_numpy(float)
        lo = np.where(np.isfinite(part["ci_low"]), mean - part["ci_low"], 0.0)
        hi = np.where(np.isfinite(part["ci_high"]), part["ci_high"] - mean, 0.0)
        ax.errorbar(mean, y, xerr=[lo, hi], fmt="o", capsize=3)
        ax.set_yticks(y, labels if ax is axes[0][0] else [""] * len(labels))
        ax.invert_yaxis()
        ax.set_xlabel(metric)
        ax.grid(axis="x", alpha=0.3)
    n = len(result.seeds)
    what = "95 % interval of the mean" if n > 1 else "one seed, no interval"
    fig.suptitle(f"{result.studies[study].title}: {n} seed{'s' if n > 1 else ''} ({what})")
    fig.tight_layout()
    if path is None:
        return fig
    plots.save(fig, path)
    plt.close(fig)
    return Path(path)


def _fmt(value: float) -> str:
    if not math.isfinite(value):
        return "-"
    digits = 2 if abs(value) < 100 else 1
    return f"{value:.{digits}f}"


#: headline numbers besides the targets, per notebook (README's table of intervals)
HEADLINE_EXTRA: dict[str, tuple[str, ...]] = {
    "01_figure_scan": ("accuracy_mm", "completeness_pct", "mesh_accuracy_mm"),
    "02_room_scan": ("completeness_pct", "accuracy_mm", "yaw_icp.completeness_pct"),
    "03_mobile_scan": ("mesh_accuracy_mm", "completeness_pct", "accuracy_mm"),
    "04_depth_study": (),
}


def headline_markdown(figures_root: Path | str) -> str:
    """A Markdown table of the notebooks' headline numbers over seeds, from what
    :meth:`StudiesResult.write` left in ``figures_root/<notebook>/``
    (``targets_over_seeds.csv``, ``headline_over_seeds.csv``): notebook, metric, mean
    [95 % interval], n, target and status; the targets first, then :data:`HEADLINE_EXTRA`.

    Raises
    ------
    ConfigError
        When no notebook folder holds them (run ``python -m labkit reproduce --seeds 10``).
    """
    import pandas as pd

    root = Path(figures_root)
    lines = ["| notebook | metric | mean [95 % interval] | n | target | status |",
             "|---|---|---|---|---|---|"]
    found = 0
    for notebook in STUDIES:
        targets_csv = root / notebook / "targets_over_seeds.csv"
        headline_csv = root / notebook / "headline_over_seeds.csv"
        if not targets_csv.is_file() or not headline_csv.is_file():
            continue
        found += 1
        targets = pd.read_csv(targets_csv, index_col=0)
        for label, row in targets.iterrows():
            lines.append(_row(notebook, f"{row['what']} (`{str(label).split(' ')[0]}`)", row,
                              f"{label.split(' ', 1)[1]}", row["status"]))
        headline = pd.read_csv(headline_csv).set_index("metric")
        for metric in HEADLINE_EXTRA.get(notebook, ()):
            if metric in headline.index:
                lines.append(_row(notebook, f"`{metric}`", headline.loc[metric], "", ""))
    if not found:
        raise ConfigError(
            f"{root}: no notebook folder with targets_over_seeds.csv; run the notebooks over "
            "seeds first: python -m labkit reproduce --seeds 10 (make sweeps)"
        )
    return "\n".join(lines) + "\n"


def _row(notebook: str, what: str, row, bound: str, status: str) -> str:
    what = what.replace("|", "\\|")  # a target's text may hold |error|: not a column
    n = int(row["n"]) if math.isfinite(float(row["n"])) else 0
    interval = f"{_fmt(row['mean'])} [{_fmt(row['ci_low'])}, {_fmt(row['ci_high'])}]"
    return f"| {notebook} | {what} | {interval if n else '-'} | {n} | {bound} | {status} |"
