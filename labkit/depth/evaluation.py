"""Monocular depth on real RGB-D frames, beside a constant and a vertical-ramp prior.

``python -m labkit run depth-eval [--quick]`` (config ``experiments/depth_eval.toml``) or
:func:`run` from a notebook (``notebooks/06_depth_real.ipynb``).

Sources
    Each entry of ``sources`` is a dataset name of a data root (``LABKIT_DATA``, see
    :mod:`labkit.datasets`: ``tum_rgbd``, ``redwood_synthetic``, ``icl_nuim``, ``pcl_kinect``,
    ``shelf_bin``, ``realsense_d435``) or a path to any sequence
    :func:`labkit.sequences.open_sequence` reads (TUM, Redwood, 3DMatch / 7-Scenes frames,
    ICL-NUIM, a labkit capture, a RealSense ``.bag`` / ``.db3``). The frames' own depth is
    the reference. ``stride`` / ``max_frames`` thin every source; ``source_options`` sets
    ``stride``, ``max_frames``, ``format``, ``depth_scale`` and ``wall_distance_m`` per
    source (by name; a path's name is its file or folder stem). A named dataset that is in
    no data root is skipped with a warning (``sources_skipped`` in ``metrics.json``); a
    path that does not exist is an error.

Protocol (NYU-style)
    Valid reference pixels: finite, > 0 and in ``[min_depth_m, max_depth_m]`` (0.1-10 m).
    Every alignment is fitted on the valid pixels of the image it is applied to, the
    aligned depth is clamped to the same range, and ``abs_rel``, ``sq_rel``, ``rmse``,
    ``rmse_log``, ``delta1..3`` (:func:`labkit.depth.metrics.depth_metrics`) are measured
    on those pixels, per image; summaries are means over images (per dataset, over all
    images, over the images of real sensors, and the mean of the dataset means).

Models and their outputs
    ``"ensemble"`` is :func:`labkit.depth.ensemble.default_ensemble` (the three built-in
    members, 5 : 1 : 1, merged-depth normalisation); each built-in member is also evaluated
    alone. Every output is used in two orientations: *depth-like* (larger = farther: the
    ensemble's merge, a relative-depth member's raw output, a disparity output flipped
    linearly) and *disparity-like* (larger = nearer: :meth:`Ensemble.merge_disparity`, a
    disparity output as it is, a depth output flipped linearly ``1 - minmax``, as
    merged-depth flips). A least-squares fit absorbs any affine change of its input, so the
    flip never changes a fit; what matters is the space the fit is made in.

Alignments (:data:`ALIGNMENTS`)
    ``lsq_depth``: scale and shift in depth (:func:`labkit.depth.align.align_lsq_depth`);
    ``lsq_disparity``: scale and shift on inverse depth, inverted and clamped to the range
    (:func:`~labkit.depth.align.align_lsq_disparity`, MiDaS's protocol); ``median``: median
    scaling, no shift (Monodepth2's); ``wall``: Study B's correction, only on sources whose
    ``source_options`` give ``wall_distance_m`` (a far wall, or any surface, at a known
    distance): the wall pixels are the valid pixels whose reference depth lies within
    ``wall_tol_m`` of that distance, the scale is the mean polyfit slope over the first
    ``n_scale_frames`` images of the source (:func:`~labkit.depth.align.study_scale`), the
    shift per image from its wall pixels (:func:`~labkit.depth.align.wall_shift`). An image
    without wall pixels has no ``wall`` rows (absent, not faked).

    Which to use (:data:`NATIVE_ALIGNMENT`, the ``native`` column of ``summary.csv``): an
    output that is affine in inverse depth (``relative_disparity``, MiDaS-like) in
    disparity; an output affine in depth (``relative_depth``: the built-in members and the
    ensemble's merge) in depth; a metric output by median scaling (only its global scale is
    in question). Every alignment is still reported for every model.

Priors (:data:`PRIORS`)
    ``constant``: one value everywhere (its least-squares fit is the best constant of each
    image); ``ramp``: depth growing linearly from the bottom row to the top row
    (:func:`ramp_prior`; ``ramp_top_over_bottom`` is the top / bottom ratio, which only
    median scaling sees). Both go through the same alignment as the models, and
    ``wins.csv`` holds the paired win fraction: the share of images where a model's
    ``abs_rel`` is below the prior's (:func:`labkit.depth.metrics.paired_win_fraction`).

Outputs in ``out_dir``: ``per_image.csv`` (dataset, image, model, alignment, metric, value),
``summary.csv`` (means over images with std and image count), ``wins.csv``, the figures
``abs_rel_by_dataset.png`` and ``image_grid.png``, and the flat metrics returned for
``metrics.json`` (:func:`flat_metrics`). Real frames are for evaluation only: nothing here
is fitted across images except the ``wall`` scale, which is the study's own calibration.
"""

from __future__ import annotations

import dataclasses
import itertools
import time
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from labkit import datasets, results, sequences
from labkit.atomic import atomic_path
from labkit.depth import align as al
from labkit.depth import metrics as mt
from labkit.depth.eval_tables import (  # noqa: F401
    ALL,
    DATASETS_MEAN,
    NATIVE_ALIGNMENT,
    PRIORS,
    SENSOR,
    _kinds,
    _order,
    findings,
    flat_metrics,
    metric_table,
    summarise,
    win_pivot,
    win_table,
)
from labkit.errors import ConfigError, DatasetNotFoundError, LabkitWarning

#: this experiment's name (``labkit run depth-eval``, ``experiments/depth_eval.toml``)
EXPERIMENT = "depth-eval"

__all__ = [
    "ALIGNMENTS",
    "PRIORS",
    "NATIVE_ALIGNMENT",
    "RENDERED_DATASETS",
    "SOURCE_OPTIONS",
    "DepthEvalResult",
    "Source",
    "load_config",
    "resolve_sources",
    "source_frames",
    "constant_prior",
    "ramp_prior",
    "depth_like",
    "disparity_like",
    "align_prediction",
    "evaluate_image",
    "summarise",
    "win_table",
    "flat_metrics",
    "metric_table",
    "win_pivot",
    "findings",
    "run",
    "run_experiment",
]

ALIGNMENTS = ("lsq_depth", "lsq_disparity", "median", "wall")
#: shared datasets rendered rather than recorded by a sensor (left out of the "sensor" rows)
RENDERED_DATASETS = ("redwood_synthetic", "icl_nuim")
SOURCE_OPTIONS = ("stride", "max_frames", "format", "depth_scale", "wall_distance_m")
KEYS = ("dataset", "image", "model", "alignment", "metric")


@dataclasses.dataclass
class Source:
    """One source of frames: its name, where it is, whether a sensor recorded it, and its
    per-source options (``stride``, ``max_frames``, ``format``, ``depth_scale``,
    ``wall_distance_m``)."""

    name: str
    entry: str
    path: Path
    rendered: bool
    options: dict[str, Any]

    @property
    def wall_distance_m(self) -> float | None:
        w = self.options.get("wall_distance_m")
        return None if w is None else float(w)


@dataclasses.dataclass
class DepthEvalResult:
    """The tables (pandas), the flat metrics, the figures and notes of one evaluation."""

    per_image: Any
    summary: Any
    wins: Any
    metrics: dict[str, Any]
    figures: list[Path]
    out_dir: Path
    notes: list[str]


def load_config(quick: bool = False, seed: int = 0, **overrides) -> dict[str, Any]:
    """``experiments/depth_eval.toml`` (``[quick]`` applied when ``quick``)."""
    from labkit.config import load_config as load_experiment_config

    return load_experiment_config(EXPERIMENT, overrides, quick=quick, seed=seed)


# --------------------------------------------------------------------------------------------
# sources
# --------------------------------------------------------------------------------------------


def _options(name: str, config: dict[str, Any]) -> dict[str, Any]:
    table = config.get("source_options") or {}
    if not isinstance(table, dict):
        raise ConfigError(f"source_options={table!r}: give a table {{ name = {{ stride = 2 }} }}")
    own = table.get(name, {})
    if not isinstance(own, dict):
        raise ConfigError(f"source_options.{name}={own!r}: give a table, e.g. {{ stride = 2 }}")
    unknown = sorted(set(own) - set(SOURCE_OPTIONS))
    if unknown:
        raise ConfigError(
            f"source_options.{name}: unknown option(s) {unknown}; options: {list(SOURCE_OPTIONS)}"
        )
    opts = {"stride": int(config["stride"]), "max_frames": int(config["max_frames"])}
    opts.update(own)
    if int(opts["stride"]) < 1 or int(opts["max_frames"]) < 0:
        raise ConfigError(
            f"source {name!r}: stride={opts['stride']} and max_frames={opts['max_frames']}: "
            "need stride >= 1 and max_frames >= 0 (0 = every frame)"
        )
    return opts


def _source(entry: str, config: dict[str, Any]) -> Source | None:
    """The :class:`Source` of one ``sources`` entry; None for a named dataset in no root."""
    if entry in datasets.DATASETS:
        folder = datasets.find(entry)
        if folder is None:
            return None
        path = datasets.realsense_bag_path() if entry == "realsense_d435" else folder
        return Source(entry, entry, path, entry in RENDERED_DATASETS, _options(entry, config))
    path = Path(entry).expanduser()
    if not path.exists():
        raise ConfigError(
            f"sources: {entry!r} is neither a dataset of a data root (known: "
            f"{', '.join(sorted(datasets.DATASETS))}) nor an existing file or folder. Fix: "
            "correct the path in experiments/depth_eval.toml or --set sources=[...], or put "
            "the dataset under a root named by LABKIT_DATA"
        )
    name = path.stem if path.is_file() else path.name
    return Source(name, entry, path, False, _options(name, config))


def resolve_sources(config: dict[str, Any]) -> tuple[list[Source], list[str]]:
    """The readable sources of ``config["sources"]`` and the names skipped (a named dataset
    in no data root, with a warning).

    Raises
    ------
    ConfigError
        A source that is neither a known dataset nor an existing path (naming it and the fix).
    DatasetNotFoundError
        No source is readable at all.
    """
    found, skipped = [], []
    for entry in config["sources"]:
        src = _source(str(entry), config)
        if src is None:
            skipped.append(str(entry))
            warnings.warn(
                f"depth-eval: dataset {entry!r} is in no data root; skipped",
                LabkitWarning,
                stacklevel=2,
            )
        else:
            found.append(src)
    names = [s.name for s in found]
    if len(set(names)) != len(names):
        raise ConfigError(f"sources: two sources share a name ({names}); rename a folder")
    if not found:
        roots = ", ".join(str(r) for r in datasets.data_roots())
        raise DatasetNotFoundError(
            f"depth-eval: none of the sources {list(config['sources'])} is readable (data "
            f"roots: {roots}). Point LABKIT_DATA at a folder laid out like ../shared/data, "
            "or give paths of your own sequences with --set sources=[...]"
        )
    return found, skipped


def _tum_loose(folder: Path) -> list[tuple[str, Any]]:
    """The shared TUM frames (``<sequence>[_<n>]_depth.png`` + ``_color.png`` pairs)."""
    out = []
    for depth in sorted(folder.glob("fr*_depth.png")):
        stem = depth.name[: -len("_depth.png")]
        seq, _, idx = stem.rpartition("_")
        if idx.isdigit():
            out.append((stem, sequences.tum_frame(seq, int(idx))))
        else:
            out.append((stem, sequences.tum_frame(stem)))
    return out


def _listed(src: Source) -> list[tuple[str, Any]] | None:
    """Frames of the shared datasets that are not an :func:`open_sequence` layout."""
    tum_layout = (src.path / "rgb.txt").is_file() or (src.path / "associations.txt").is_file()
    if src.entry == "tum_rgbd" and not tum_layout:
        return _tum_loose(src.path)
    if src.entry == "pcl_kinect":
        return [
            (Path(f.meta["file"]).name.split("_depth")[0], f) for f in sequences.pcl_kinect_frames()
        ]
    return None


def source_frames(src: Source) -> Iterator[tuple[str, Any]]:
    """``(image name, Frame)`` of a source, thinned by its ``stride`` and ``max_frames``
    (a fresh iterator each call; frames are read one at a time)."""
    stride, n_max = int(src.options["stride"]), int(src.options["max_frames"]) or None
    listed = _listed(src)
    if listed is not None:
        yield from listed[::stride][:n_max]
        return
    seq = sequences.open_sequence(
        src.path,
        src.options.get("format", "auto"),
        src.options.get("depth_scale"),
        stride=stride,
        max_frames=n_max,
    )
    if not seq.color_registered:
        raise ConfigError(
            f"source {src.name!r} ({src.path}): colour is not on the depth grid "
            f"({seq.color_registration}); depth-eval needs registered colour. Fix: register "
            "the colour to depth (e.g. record with rs.align) or drop the source"
        )
    for i, frame in enumerate(seq):
        yield seq.names[i], frame


# --------------------------------------------------------------------------------------------
# priors and outputs
# --------------------------------------------------------------------------------------------


def constant_prior(shape: tuple[int, int]) -> np.ndarray:
    """``(H, W) float32`` ones: the same depth everywhere."""
    return np.ones(shape, np.float32)


def ramp_prior(shape: tuple[int, int], top_over_bottom: float = 2.0) -> np.ndarray:
    """Depth growing linearly from the bottom row (1) to the top row (``top_over_bottom``).

    Parameters
    ----------
    shape : (H, W)
    top_over_bottom : float > 0, the top row's value over the bottom row's

    Returns
    -------
    (H, W) float32, constant along each row
    """
    h, w = int(shape[0]), int(shape[1])
    if top_over_bottom <= 0:
        raise ConfigError(f"ramp_top_over_bottom={top_over_bottom}: must be > 0")
    up = (h - 1 - np.arange(h, dtype=np.float64)) / max(h - 1, 1)  # 0 at the bottom, 1 at top
    col = 1.0 + (float(top_over_bottom) - 1.0) * up
    return np.repeat(col[:, None], w, axis=1).astype(np.float32)


def _flip(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, np.float64)
    lo, hi = float(np.min(x)), float(np.max(x))
    return (1.0 - (x - lo) / max(hi - lo, 1e-12)).astype(np.float32)


def depth_like(pred: np.ndarray, kind: str) -> np.ndarray:
    """An output oriented larger = farther (a disparity output flipped ``1 - minmax``)."""
    return _flip(pred) if kind == "relative_disparity" else np.asarray(pred, np.float32)


def disparity_like(pred: np.ndarray, kind: str) -> np.ndarray:
    """An output oriented larger = nearer (a depth output flipped ``1 - minmax``)."""
    return np.asarray(pred, np.float32) if kind == "relative_disparity" else _flip(pred)


class ModelSet:
    """The built-in ensemble (its members predict once per image, merged for ``ensemble``) and
    the models loaded from folders (``models`` entries that are paths:
    :func:`labkit.depth.provenance.model_folder`), each under its label."""

    def __init__(self, ens, folders: dict[str, Any] | None = None):
        self.ens = ens
        self.folders = dict(folders or {})
        self.names = [*ens.names, *self.folders]
        self.kinds = {m.name: m.output_kind for m in ens.members}
        self.kinds.update({k: t.model.output_kind for k, t in self.folders.items()})

    def predict(self, rgb: np.ndarray) -> tuple[list, dict[str, np.ndarray]]:
        """The ensemble members' raw outputs and every model's (members and folders), by
        name."""
        member_preds = self.ens.predict_members(rgb)
        by_name = dict(zip(self.ens.names, member_preds, strict=True))
        for label, trained in self.folders.items():
            by_name[label] = trained.model.predict(rgb)
        return member_preds, by_name


def _outputs(mset: ModelSet, models: list[str], rgb: np.ndarray, top_over_bottom: float) -> dict:
    """``{model: (kind, depth-like, disparity-like)}`` for the models and both priors."""
    shape = rgb.shape[:2]
    out: dict[str, tuple[str, np.ndarray, np.ndarray]] = {}
    ens = mset.ens
    if any(m not in PRIORS for m in models):
        member_preds, by_name = mset.predict(rgb)
        kinds = mset.kinds
        for m in models:
            if m == "ensemble":
                out[m] = (
                    "relative_depth",
                    ens.merge(member_preds),
                    ens.merge_disparity(member_preds),
                )
            else:
                p, k = by_name[m], kinds[m]
                out[m] = (k, depth_like(p, k), disparity_like(p, k))
    const = constant_prior(shape)
    ramp = ramp_prior(shape, top_over_bottom)
    out["constant"] = ("relative_depth", const, const)
    out["ramp"] = ("relative_depth", ramp, _flip(ramp))
    return out


# --------------------------------------------------------------------------------------------
# alignment and metrics of one image
# --------------------------------------------------------------------------------------------


def align_prediction(
    method: str,
    depth_pred: np.ndarray,
    disp_pred: np.ndarray,
    gt: np.ndarray,
    valid: np.ndarray,
    min_depth_m: float = 0.1,
    max_depth_m: float = 10.0,
    wall: tuple[float, np.ndarray] | None = None,
) -> np.ndarray | None:
    """One prediction in metres by ``method`` (:data:`ALIGNMENTS`), clamped to the range.

    Parameters
    ----------
    method : "lsq_depth", "lsq_disparity", "median" or "wall"
    depth_pred, disp_pred : (H, W) float, the output depth-like and disparity-like
    gt : (H, W) float32, metres, 0 = invalid
    valid : (H, W) bool, the pixels fitted (and evaluated)
    min_depth_m, max_depth_m : float, metres, the clamp of the aligned depth
    wall : (scale, wall_mask) for ``"wall"``: the study's scale of this model on this source
        and the image's wall pixels; None: ``"wall"`` gives None

    Returns
    -------
    (H, W) float32 metres, or None where the method does not apply (no wall)
    """
    if method == "lsq_depth":
        a = al.align_lsq_depth(depth_pred, gt, valid)
    elif method == "lsq_disparity":
        a = al.align_lsq_disparity(disp_pred, gt, valid, min_depth_m, max_depth_m)
    elif method == "median":
        a = al.align_median(depth_pred, gt, valid)
    elif method == "wall":
        if wall is None or not np.any(wall[1] & valid):
            return None
        scale, mask = wall
        a = al.Alignment(scale, al.wall_shift(depth_pred, gt, mask & valid, scale))
    else:
        raise ConfigError(f"alignment {method!r}: choose from {', '.join(ALIGNMENTS)}")
    src = disp_pred if method == "lsq_disparity" else depth_pred
    return np.clip(a.apply(src), min_depth_m, max_depth_m).astype(np.float32)


def _wall_mask(gt: np.ndarray, valid: np.ndarray, distance_m: float, tol_m: float) -> np.ndarray:
    return valid & (np.abs(np.asarray(gt, np.float64) - distance_m) <= tol_m)


def evaluate_image(
    outputs: dict, gt: np.ndarray, config: dict[str, Any], wall: dict | None = None
) -> tuple[list[dict[str, Any]], dict[tuple[str, str], np.ndarray]]:
    """Rows ``(model, alignment, metric, value)`` of one image and its aligned maps.

    ``outputs``: ``{model: (kind, depth-like, disparity-like)}``; ``wall``: ``{model:
    (scale, wall_mask)}`` where the ``wall`` alignment applies.
    """
    lo, hi = float(config["min_depth_m"]), float(config["max_depth_m"])
    valid = mt.valid_depth_mask(gt, lo, hi)
    rows, maps = [], {}
    for model, (_kind, dep, disp) in outputs.items():
        for method in config["alignments"]:
            w = (wall or {}).get(model)
            aligned = align_prediction(method, dep, disp, gt, valid, lo, hi, w)
            if aligned is None:
                continue
            maps[(model, method)] = aligned
            m = mt.depth_metrics(aligned, gt, valid, min_depth_m=lo)
            rows += [
                {"model": model, "alignment": method, "metric": k, "value": v} for k, v in m.items()
            ]
    return rows, maps


# --------------------------------------------------------------------------------------------
# one source
# --------------------------------------------------------------------------------------------


def _model_set(config: dict[str, Any], ens) -> tuple[ModelSet, list[str]]:
    """The models of ``config["models"]``: ``ensemble``, built-in members by name, and model
    folders by path (labelled ``<member>@<folder>``); their labels in order."""
    from labkit.depth.provenance import model_folder

    known = ["ensemble", *ens.names]
    folders, models, bad = {}, [], []
    for entry in (str(m) for m in config["models"]):
        if entry in known:
            models.append(entry)
        elif Path(entry).expanduser().exists():
            trained = model_folder(entry, threads=int(config["threads"]))
            if trained.label in folders or trained.label in known:
                raise ConfigError(f"models: two models are labelled {trained.label!r}; rename "
                                  f"the folder {entry!r}")
            folders[trained.label] = trained
            models.append(trained.label)
        else:
            bad.append(entry)
    if bad:
        raise ConfigError(
            f"models: unknown {bad}; choose from {known} or give a model folder's path "
            f"(train-depth --from writes one; the priors {list(PRIORS)} are always evaluated)"
        )
    return ModelSet(ens, folders), models


def _check_leaks(config: dict[str, Any], mset: ModelSet, models: list[str], srcs) -> list[str]:
    """Refuse (or, with ``allow_training_sources``, name) every source a model learnt from."""
    from labkit.depth.models import MODEL_DIR, model_card
    from labkit.depth.provenance import TrainedModel, leak_message, leaks

    folder = Path(config.get("model_dir") or MODEL_DIR)
    used = [
        TrainedModel(m.name, m, model_card(m.name, folder), folder / f"{m.name}.json")
        for m in mset.ens.members
        if "ensemble" in models or m.name in models
    ]
    used += [mset.folders[k] for k in models if k in mset.folders]
    found = leaks(used, [(s.name, s.path) for s in srcs])
    if found and not bool(config.get("allow_training_sources", False)):
        raise ConfigError(leak_message(found))
    return sorted({f"{m.label}:{name}" for m, name, _p, _t in found})


def _check_alignments(config: dict[str, Any]) -> None:
    bad = [a for a in config["alignments"] if a not in ALIGNMENTS]
    if bad or not config["alignments"]:
        raise ConfigError(f"alignments={list(config['alignments'])}: choose from {ALIGNMENTS}")


def _wall_scales(src: Source, ens, models, config) -> dict[str, float] | None:
    """The study's scale of every model and prior on ``src``: the mean polyfit slope over
    its first ``n_scale_frames`` images (None where ``wall`` does not apply)."""
    if "wall" not in config["alignments"] or src.wall_distance_m is None:
        return None
    lo, hi = float(config["min_depth_m"]), float(config["max_depth_m"])
    preds: dict[str, list] = {}
    reals, masks = [], []
    for _, f in itertools.islice(source_frames(src), int(config["n_scale_frames"])):
        outs = _outputs(ens, models, f.rgb, float(config["ramp_top_over_bottom"]))
        for m, (_k, dep, _d) in outs.items():
            preds.setdefault(m, []).append(dep)
        reals.append(f.depth)
        masks.append(mt.valid_depth_mask(f.depth, lo, hi))
    return {m: al.study_scale(p, reals, len(p), masks) for m, p in preds.items()}


def _evaluate_source(src: Source, ens, models, config, clock) -> tuple[list, list, list]:
    """Rows of every image of ``src``, the figure panels of its first image, and notes."""
    scales = _wall_scales(src, ens, models, config)
    rows, panels, notes = [], [], []
    lo, hi = float(config["min_depth_m"]), float(config["max_depth_m"])
    for name, f in source_frames(src):
        valid = mt.valid_depth_mask(f.depth, lo, hi)
        if int(valid.sum()) < int(config["min_valid_px"]):
            notes.append(f"{src.name}/{name}: {int(valid.sum())} valid pixels, skipped")
            continue
        t0 = time.perf_counter()
        outs = _outputs(ens, models, f.rgb, float(config["ramp_top_over_bottom"]))
        clock["predict_s"] += time.perf_counter() - t0
        wall = None
        if scales is not None:
            mask = _wall_mask(f.depth, valid, src.wall_distance_m, float(config["wall_tol_m"]))
            wall = {m: (s, mask) for m, s in scales.items()}
        img_rows, maps = evaluate_image(outs, f.depth, config, wall)
        rows += [{"dataset": src.name, "image": name, **r} for r in img_rows]
        if not panels:
            panels.append(
                {
                    "dataset": src.name,
                    "image": name,
                    "rgb": f.rgb,
                    "gt": f.depth,
                    "valid": valid,
                    "maps": maps,
                }
            )
    return rows, panels, notes


# --------------------------------------------------------------------------------------------
# the run
# --------------------------------------------------------------------------------------------


def _ensemble(config: dict[str, Any]):
    import torch

    from labkit.depth.ensemble import default_ensemble

    torch.set_num_threads(int(config["threads"]))
    return default_ensemble(
        str(config["normalisation"]),
        model_dir=config.get("model_dir") or None,
        threads=int(config["threads"]),
        common_max_m=float(config["common_max_m"]),
    )


def _figures(summary, panels, config, out_dir: Path, headline) -> list[Path]:
    from labkit.depth import plots as dp

    model, _prior, method = headline
    paths = [out_dir / "abs_rel_by_dataset.png"]
    dp.eval_bars(summary, [*config["models"], *PRIORS], list(config["alignments"]), path=paths[0])
    n = int(config["grid_images"])
    chosen = [p for p in panels if (model, method) in p["maps"]][:n]
    if chosen:
        grid = [
            {
                "title": f"{p['dataset']}/{p['image']}",
                "rgb": p["rgb"],
                "gt": p["gt"],
                "valid": p["valid"],
                "aligned": p["maps"][(model, method)],
                "label": f"{model}, {method}",
            }
            for p in chosen
        ]
        paths.append(out_dir / "image_grid.png")
        dp.eval_grid(grid, path=paths[-1], vmax=float(config["max_depth_m"]))
    return paths


def _headline(config: dict[str, Any], models: list[str]) -> tuple[str, str, str]:
    model = "ensemble" if "ensemble" in models else models[0]
    methods = list(config["alignments"])
    method = "lsq_disparity" if "lsq_disparity" in methods else methods[0]
    return model, "ramp", method


def run(
    config: dict[str, Any], out_dir: Path | str, progress: Callable[[str], None] | None = None
) -> DepthEvalResult:
    """Evaluate every model and prior on every source (see the module docstring); write the
    tables and figures into ``out_dir``."""
    out_dir = Path(out_dir)
    t0 = time.perf_counter()
    _check_alignments(config)  # the settings first: a wrong one needs no data to be named
    ens, models = _model_set(config, _ensemble(config))
    srcs, skipped = resolve_sources(config)
    leaked = _check_leaks(config, ens, models, srcs)  # refused before anything is written
    out_dir.mkdir(parents=True, exist_ok=True)
    rows, panels, notes = [], [], [f"{s}: in no data root, skipped" for s in skipped]
    notes += [f"{pair}: scored on a recording it was trained on (allow_training_sources)"
              for pair in leaked]
    clock = {"predict_s": 0.0}
    evaluated = []
    for src in srcs:
        if progress:
            progress(f"depth-eval: {src.name} ({src.path})")
        r, p, n = _evaluate_source(src, ens, models, config, clock)
        rows, panels, notes = rows + r, panels + p, notes + n
        if r:
            evaluated.append(src)
            continue
        why = f"no image with at least min_valid_px={config['min_valid_px']} valid depths"
        skipped.append(f"{src.name} ({why})")
        notes.append(f"{src.name}: {why}, skipped")
        warnings.warn(f"depth-eval: source {src.name} ({src.path}): {why}; skipped",
                      LabkitWarning, stacklevel=2)
    if not rows:
        raise DatasetNotFoundError(
            f"depth-eval: no source left with an image of enough valid depth ({'; '.join(notes)})"
        )
    srcs = evaluated
    per_image = results.tidy(rows, KEYS)
    rendered = {s.name: s.rendered for s in srcs}
    summary = summarise(per_image, rendered, _kinds(models, ens.kinds))
    wins = win_table(per_image, rendered)
    headline = _headline(config, models)
    results.write_table(per_image, out_dir, "per_image")
    with atomic_path(out_dir / "summary.csv") as tmp:
        summary.to_csv(tmp, index=False)
    with atomic_path(out_dir / "wins.csv") as tmp:
        wins.to_csv(tmp, index=False)
    figures = _figures(summary, panels, config, out_dir, headline)
    metrics = flat_metrics(summary, wins, headline)
    n_images = per_image.groupby(["dataset", "image"]).ngroups
    metrics.update(
        n_images=int(n_images),
        n_sources=len(srcs),
        sources=",".join(s.name for s in srcs),
        sources_skipped=",".join(skipped),
        training_sources_evaluated=",".join(leaked),
        headline=":".join(headline),
        time_predict_s=clock["predict_s"],
        time_eval_s=time.perf_counter() - t0,
    )
    return DepthEvalResult(per_image, summary, wins, metrics, figures, out_dir, notes)


def run_experiment(config: dict[str, Any], out_dir: Path) -> dict[str, Any]:
    """Registry entry point (``depth-eval``): :func:`run`, return the flat metrics."""
    return run(config, out_dir).metrics
