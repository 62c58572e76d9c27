"""Fine-tuning a built-in depth member on your own RGB-D recording.

``python -m labkit train-depth --from SOURCE [--format F] [--member NAME] [--steps N]``: any
recording :func:`labkit.sequences.open_sequence` reads (a path, or a dataset name of a data
root), its depth as the supervision. The
frames are split in time, not at random, so that the held-out frames are not the neighbours of
training frames: the last ``heldout_fraction`` of the recording is held out, the
``gap_fraction`` before it is left out, and the rest trains (200 frames, the defaults: frames
0-149 train, 150-174 are the gap, 175-199 are held out).

The member starts from its shipped weights and trains with the loss, optimiser and
augmentation of ``labkit train-depth`` (``experiments/train_depth.toml``; ``steps`` and ``lr``
are this command's). The held-out frames are evaluated before and after, under the same
per-image least-squares alignment as :func:`labkit.depth.train.evaluate`, beside the vertical
ramp prior and the best constant. The output folder holds ``<member>.pt`` and its model card
``<member>.json`` (the training source, the split, the steps, the time, the metrics before and
after, the weights' SHA-256), which :func:`labkit.depth.models.load_builtin` loads with
``model_dir=`` that folder and ``depth-eval`` evaluates by path (``--set models=[...,"DIR"]``);
``depth-eval`` refuses to score it on the recording it learnt from
(:mod:`labkit.depth.provenance`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from labkit.atomic import atomic_path, atomic_write_text
from labkit.errors import ConfigError

__all__ = [
    "FINETUNE_STEPS",
    "time_split",
    "finetune",
    "ramp_metrics",
    "card_table",
    "card_metrics",
    "card_targets",
    "heldout_figure",
]

#: fine-tuning steps unless told otherwise (batch 4: 1000 steps see each of 150 frames about 27
#: times). On the shared 7-Scenes frames (0-149 train, 175-199 held out, unet_s_256x192, one
#: CPU thread): 300 steps (74 s) took the held-out abs_rel 0.182 -> 0.145, 1000 steps (255 s)
#: to 0.125; the ramp prior there: 0.184
FINETUNE_STEPS = 1000


def time_split(
    n: int, heldout_fraction: float = 0.125, gap_fraction: float = 0.125
) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the training and the held-out frames of an ``n``-frame recording: the last
    ``ceil(heldout_fraction * n)`` held out, the ``ceil(gap_fraction * n)`` before them left
    out, the rest for training."""
    if not 0 < heldout_fraction < 1 or not 0 <= gap_fraction < 1:
        raise ConfigError(
            f"heldout_fraction={heldout_fraction}, gap_fraction={gap_fraction}: each a "
            "fraction of the recording, held out > 0"
        )
    held = max(1, math.ceil(heldout_fraction * n))
    gap = math.ceil(gap_fraction * n)
    n_train = n - held - gap
    if n_train < 8 or held < 2:
        raise ConfigError(
            f"a recording of {n} frames leaves {max(n_train, 0)} for training and {held} held "
            "out: give a longer recording (training needs 8 frames, the held-out slice 2)"
        )
    return np.arange(n_train), np.arange(n - held, n)


def _frames_data(frames, source: str) -> dict[str, np.ndarray]:
    """Colour and depth of ``frames``. Where the colour is not registered to depth (7-Scenes:
    two cameras), the colour file beside each depth map is used as it is: the supervision is
    then off by the cameras' offset (a few pixels), for training and held-out frames alike,
    and the model card says so."""
    import cv2

    from labkit import io

    rgbs = []
    for f in frames:
        rgb = f.rgb
        if rgb is None and f.meta.get("color_file"):
            rgb = io.read_color(f.meta["color_file"])
            if rgb.shape[:2] != f.depth.shape:
                rgb = cv2.resize(rgb, f.depth.shape[::-1], interpolation=cv2.INTER_AREA)
        if rgb is None:
            raise ConfigError(f"{source}: frame {f.meta.get('index')} has no colour image; a "
                              "monocular model needs the colour stream")
        rgbs.append(rgb)
    return {"rgb": np.stack(rgbs),
            "depth": np.stack([np.asarray(f.depth, np.float32) for f in frames])}


def ramp_metrics(data: dict[str, np.ndarray], max_depth_m: float = 10.0) -> dict[str, float]:
    """The vertical ramp prior (:func:`labkit.depth.evaluation.ramp_prior`: depth growing
    from the bottom row to the top) on ``data``, aligned per image in disparity as the
    members are: the bar a model must clear to have learnt more than "the floor is near"."""
    from labkit.depth.align import align_lsq_disparity
    from labkit.depth.evaluation import ramp_prior
    from labkit.depth.metrics import depth_metrics

    rows = []
    for gt in data["depth"]:
        disp = 1.0 / ramp_prior(gt.shape)
        rows.append(depth_metrics(
            align_lsq_disparity(disp, gt, max_depth_m=max_depth_m).apply(disp), gt))
    return {k: float(np.mean([r[k] for r in rows])) for k in ("abs_rel", "rmse", "delta1")}


def finetune(
    source: str | Path,
    out_dir: str | Path,
    *,
    member: str = "unet_s_256x192",
    steps: int | None = None,
    lr: float = 5e-4,
    format: str | None = None,
    stride: int = 1,
    heldout_fraction: float = 0.125,
    gap_fraction: float = 0.125,
    overrides: dict[str, Any] | None = None,
    verbose: bool = True,
) -> dict[str, Any]:
    """Fine-tune built-in ``member`` on the recording ``source`` (module docstring), every
    ``stride``-th frame of it (the frames are held in memory: a long recording wants a stride);
    returns the model card written to ``out_dir``."""
    import torch

    from labkit import datasets
    from labkit.config import load_config
    from labkit.depth.models import load_builtin, weights_sha256
    from labkit.depth.train import _fit, _member_options, _training_tensors, evaluate
    from labkit.depth.train_data import COMMAND, with_defaults
    from labkit.sequences import open_sequence

    steps = FINETUNE_STEPS if steps is None else steps
    if int(steps) < 1 or not float(lr) > 0:
        raise ConfigError(f"--steps {steps}, lr={lr}: give at least one step and lr > 0")
    config = with_defaults(load_config(COMMAND, overrides))
    opts = dataclasses.replace(
        _member_options(member, config), steps=int(steps), lr=float(lr),
        object_weight=1.0, planar_grad=1.0,  # a recording has no object masks
    )
    if str(source) in datasets.DATASETS:  # a named dataset of a data root
        source = datasets.require(str(source))
    if int(stride) < 1:
        raise ConfigError(f"stride={stride}: give 1 (every frame) or more")
    seq = open_sequence(source, format=format or "auto", stride=int(stride))
    frames = list(seq)
    train_idx, held_idx = time_split(len(frames), heldout_fraction, gap_fraction)
    train = _frames_data([frames[i] for i in train_idx], str(source))
    held = _frames_data([frames[i] for i in held_idx], str(source))
    torch.set_num_threads(int(config["threads"]))
    torch.manual_seed(int(config["seed"]))
    rng = np.random.default_rng(int(config["seed"]))
    model = load_builtin(member)
    before = evaluate(model, held)
    X, T, _ = _training_tensors(model, train, False)
    net, curve, train_time = _fit(model, X, T, None, rng, opts, verbose)
    after = evaluate(model, held)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    wpath = out / f"{member}.pt"
    with atomic_path(wpath) as tmp:
        torch.save({"config": opts.spec, "state_dict": net.state_dict()}, tmp)
    card = {
        "name": member,
        "fine_tuned_from": f"builtin:{member}",
        "training_sources": [str(Path(source).resolve())],
        "format": format,
        "stride": int(stride),
        "color_registered": bool(seq.color_registered),
        "split": {"frames": len(frames), "train": [int(train_idx[0]), int(train_idx[-1])],
                  "heldout": [int(held_idx[0]), int(held_idx[-1])],
                  "gap_frames": int(held_idx[0] - train_idx[-1] - 1)},
        "steps": opts.steps, "lr": opts.lr, "batch_size": opts.batch_size,
        "device": opts.device, "precision": opts.precision,
        "train_time_s": round(train_time, 1), "loss_curve": curve,
        "heldout_before": before, "heldout_after": after, "heldout_ramp": ramp_metrics(held),
        "weights_sha256": weights_sha256(wpath),
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    atomic_write_text(out / f"{member}.json", json.dumps(card, indent=1) + "\n")
    if verbose:
        print(f"{member} on {source}: held-out frames {held_idx[0]}-{held_idx[-1]} abs_rel "
              f"{before['abs_rel']:.3f} -> {after['abs_rel']:.3f} (ramp prior "
              f"{card['heldout_ramp']['abs_rel']:.3f}); {train_time:.0f} s; wrote {out}")
    return card


# --------------------------------------------------------------------------------------------
# what a fine-tune measured: the card as a table, flat metrics, a held-out frame
# --------------------------------------------------------------------------------------------


def card_table(card: dict[str, Any]):
    """The held-out metrics of a fine-tune's model card, one row each: the built-in member
    (before), the fine-tuned member (after), the vertical ramp prior and the best constant
    depth; ``abs_rel``, ``rmse_m``, ``delta1`` and abs_rel's change against the built-in."""
    import pandas as pd

    before, after, ramp = card["heldout_before"], card["heldout_after"], card["heldout_ramp"]
    rows = {
        f"{card['name']}, built-in (before)": before,
        f"{card['name']}, fine-tuned ({card['steps']} steps)": after,
        "vertical ramp prior": ramp,
        "best constant depth": {k: before[f"baseline_{k}"] for k in ("abs_rel", "rmse", "delta1")},
    }
    table = pd.DataFrame(
        {
            "abs_rel": {k: v["abs_rel"] for k, v in rows.items()},
            "rmse_m": {k: v["rmse"] for k, v in rows.items()},
            "delta1": {k: v["delta1"] for k, v in rows.items()},
        }
    )
    table["abs_rel_vs_before_pct"] = 100.0 * (table["abs_rel"] / before["abs_rel"] - 1.0)
    first, last = card["split"]["heldout"]
    table.index.name = f"held-out frames {first}-{last}"
    return table


def card_metrics(card: dict[str, Any]) -> dict[str, Any]:
    """Flat metrics of a fine-tune (``finetune_*``): held-out abs_rel before, after and of the
    ramp prior, the drop in % (> 0: better), the gain over the ramp (> 0: the fine-tuned member
    beats it), steps and training time."""
    b = float(card["heldout_before"]["abs_rel"])
    a = float(card["heldout_after"]["abs_rel"])
    r = float(card["heldout_ramp"]["abs_rel"])
    return {
        "finetune_abs_rel_before": b,
        "finetune_abs_rel_after": a,
        "finetune_abs_rel_ramp": r,
        "finetune_abs_rel_drop_pct": 100.0 * (1.0 - a / b),
        "finetune_abs_rel_gain_vs_ramp": r - a,
        "finetune_steps": int(card["steps"]),
        "finetune_train_time_s": float(card["train_time_s"]),
        "finetune_frames_train": int(card["split"]["train"][1] - card["split"]["train"][0] + 1),
        "finetune_frames_heldout": int(card["split"]["heldout"][1]
                                       - card["split"]["heldout"][0] + 1),
    }


def card_targets(card: dict[str, Any]):
    """:func:`card_metrics` against the fine-tuning targets of ``experiments/train_depth.toml``
    (:func:`labkit.results.check_targets`)."""
    from labkit.depth.train_data import COMMAND
    from labkit.results import check_targets, load_targets

    return check_targets(card_metrics(card), load_targets(COMMAND))


def heldout_figure(card: dict[str, Any], model_dir: str | Path, path: str | Path | None = None,
                   which: int = -1, max_depth_m: float = 10.0):
    """One held-out frame of a fine-tune: colour, the recording's depth, the built-in member's
    and the fine-tuned member's aligned predictions (per-image least squares, as the card's
    metrics), each titled with its abs_rel on that frame."""
    import matplotlib.pyplot as plt

    from labkit import plots
    from labkit.depth.align import align_lsq_depth, align_lsq_disparity
    from labkit.depth.metrics import depth_metrics
    from labkit.depth.models import load_builtin
    from labkit.sequences import open_sequence

    first, last = card["split"]["heldout"]
    index = list(range(first, last + 1))[which]
    seq = open_sequence(card["training_sources"][0], format=card.get("format") or "auto",
                        stride=int(card.get("stride", 1)))
    data = _frames_data([seq[index]], card["training_sources"][0])
    rgb, gt = data["rgb"][0], data["depth"][0]

    def aligned(model):
        pred = model.predict(rgb)
        if model.output_kind == "relative_disparity":
            return align_lsq_disparity(pred, gt, max_depth_m=max_depth_m).apply(pred)
        return np.clip(align_lsq_depth(pred, gt).apply(pred), 1e-3, max_depth_m)

    name = card["name"]
    maps = {"built-in": aligned(load_builtin(name)),
            "fine-tuned": aligned(load_builtin(name, model_dir=model_dir))}
    vmax = float(np.percentile(gt[gt > 0], 99)) if np.any(gt > 0) else max_depth_m
    fig, axes = plt.subplots(1, 4, figsize=(14, 3.2))
    axes[0].imshow(rgb)
    axes[0].set_title(f"{name}, held-out frame {index}")
    axes[1].imshow(plots.depth_colormap(gt, vmax))
    axes[1].set_title("recorded depth")
    for ax, (label, depth) in zip(axes[2:], maps.items(), strict=True):
        ax.imshow(plots.depth_colormap(np.where(gt > 0, depth, 0.0), vmax))
        ax.set_title(f"{label}: abs_rel {depth_metrics(depth, gt)['abs_rel']:.3f}")
    for ax in axes:
        ax.axis("off")
    fig.tight_layout()
    return plots.finish(fig, path)
