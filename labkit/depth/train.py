"""Training of the built-in depth members on simulated rooms (``python -m labkit train-depth``).

Data: frames rendered from :func:`labkit.sim.random_room` (random camera poses) and
:func:`labkit.sim.random_vignette` (wall-facing scenes, seen approaching the wall and, for
``n_level_vignettes`` further scenes, level and square to it), all of split ``"train"`` and
never one of the five study environments, at ``render_width x render_height``, cached as
``.npz`` under ``reports/cache/depth_train/`` (not committed). Targets are the exact
ground-truth depth. Held-out metrics use rooms and vignettes of the ``"test"`` split.

Precision: with ``precision = "bf16"`` the forward pass is autocast to bfloat16 where the CPU
has native kernels (weights, optimiser and loss stay float32), and ``channels_last`` stores
activations NHWC; together about 1.9x faster on this CPU. A non-finite loss stops the run
with an error (oneDNN's bf16 channels-last backward of the dilated net gives NaN gradients,
hence ``member_channels_last``). Inference is float32.

Loss (MiDaS-style, in the member's output space: disparity ``1 / depth`` for
``relative_disparity`` members, depth for ``relative_depth`` ones): target and prediction
are compared after per-image standardisation:

``L = mean((p' - t')^2) + grad_weight / K * sum_k mean(|grad_x R_k| + |grad_y R_k|)``

with ``p'``, ``t'`` the prediction and target standardised per image (mean 0, std 1 over
valid pixels: scale and shift invariant with a positive scale, as MiDaS's normalisation),
and ``R_k`` the residual ``p' - t'`` subsampled by ``2^k``, k < K = ``grad_scales`` (the
multi-scale gradient-matching term).

Config: ``experiments/train_depth.toml`` is the one source of defaults; a config given to
:func:`train_member` or :func:`training_frames` takes the keys it lacks from it
(:func:`with_defaults`).

Outputs per member: ``data/models/<name>.pt`` (``{"config", "state_dict"}``) and the model
card ``data/models/<name>.json`` (data seed, frames, steps, loss curve, held-out metrics
against a constant-depth baseline, training time, architecture, parameter count).
"""

from __future__ import annotations

import dataclasses
import json
import math
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from labkit.atomic import atomic_path, atomic_write_text
from labkit.config import load_config
from labkit.depth.align import align_lsq_depth, align_lsq_disparity
from labkit.depth.metrics import depth_metrics
from labkit.depth.models import BUILTIN_MEMBERS, MODEL_DIR, model_from_config, weights_sha256
from labkit.depth.train_data import (  # noqa: F401
    CACHE_DIR,
    COMMAND,
    TRAINING_CAMERAS,
    VIGNETTE_POSES,
    _clear_pose,
    _illumination_field,
    _object_mask,
    _prepare,
    _probe_rays,
    default_config,
    level_vignette_pose,
    render_dataset,
    sample_pose,
    training_frames,
    vignette_pose,
    with_defaults,
)
from labkit.errors import ConfigError
from labkit.progress import progress

__all__ = [
    "CACHE_DIR",
    "sample_pose",
    "vignette_pose",
    "level_vignette_pose",
    "VIGNETTE_POSES",
    "render_dataset",
    "training_frames",
    "ssi_loss",
    "PRECISIONS",
    "training_precision",
    "default_config",
    "with_defaults",
    "train_member",
    "evaluate",
    "main",
]


# --------------------------------------------------------------------------------------------
# Loss
# --------------------------------------------------------------------------------------------


def _standardise(x, m, n):
    """Per-image ``(x - mean) / std`` over the valid pixels ``m`` (float mask, counts ``n``)."""
    mu = (x * m).sum((1, 2)) / n
    xc = (x - mu[:, None, None]) * m
    sd = ((xc * xc).sum((1, 2)) / n).sqrt().clamp_min(1e-6)
    return xc / sd[:, None, None]


def ssi_loss(pred, target, mask, grad_weight: float = 0.5, grad_scales: int = 4, weight=None,
             grad_pixel_weight=None):
    """Scale-and-shift-invariant MSE plus multi-scale gradient matching.

    Prediction and target are standardised per image over the valid pixels (mean 0, std 1:
    a *positive* scale, so the sign of the output is fixed, unlike a free least-squares
    fit), so the data term is ``mean((p' - t')^2) = 2 (1 - corr(p, t))``. The gradient term
    is the mean absolute image gradient of the residual ``p' - t'`` at ``grad_scales``
    scales (subsampled by 2 each).

    Parameters
    ----------
    pred, target : (B, h, w) torch tensors (target in the member's output space)
    mask : (B, h, w) bool tensor of valid target pixels
    weight : (B, h, w) tensor, optional
        Per-pixel weights of the data term, ``sum(w r^2) / sum(w)`` over the valid pixels
        (the standardisation stays unweighted); e.g. more weight on objects than on walls.
    grad_pixel_weight : (B, h, w) tensor, optional
        Per-pixel weights of the gradient term (a pixel pair weighs the mean of its two
        pixels' weights); e.g. flatter walls and floors than objects.

    Returns
    -------
    scalar tensor
    """
    m = mask.float()
    n = m.sum((1, 2)).clamp_min(1.0)
    r = _standardise(pred, m, n) - _standardise(target, m, n)
    if weight is None:
        loss = ((r * r).sum((1, 2)) / n).mean()
    else:
        wm = weight * m
        loss = ((wm * r * r).sum((1, 2)) / wm.sum((1, 2)).clamp_min(1e-6)).mean()
    if grad_weight > 0:
        g = 0.0
        rk, mk = r, m
        gw = grad_pixel_weight
        for _ in range(grad_scales):
            gx = (rk[:, :, 1:] - rk[:, :, :-1]).abs() * (mk[:, :, 1:] * mk[:, :, :-1])
            gy = (rk[:, 1:, :] - rk[:, :-1, :]).abs() * (mk[:, 1:, :] * mk[:, :-1, :])
            if gw is not None:
                gx = gx * (0.5 * (gw[:, :, 1:] + gw[:, :, :-1]))
                gy = gy * (0.5 * (gw[:, 1:, :] + gw[:, :-1, :]))
                gw = gw[:, ::2, ::2]
            g = g + (gx.sum() + gy.sum()) / mk.sum().clamp_min(1.0)
            rk, mk = rk[:, ::2, ::2], mk[:, ::2, ::2]
        loss = loss + grad_weight * g / grad_scales
    return loss


# --------------------------------------------------------------------------------------------
# Evaluation
# --------------------------------------------------------------------------------------------


def evaluate(model, data: dict[str, np.ndarray], max_depth_m: float = 10.0) -> dict[str, float]:
    """Held-out metrics after per-image least-squares alignment in the output space.

    Aligned depth is capped at ``max_depth_m`` (10 m indoors, as MiDaS evaluates on NYU): a
    disparity fit can reach ~0 disparity at a few pixels, which would otherwise dominate
    abs_rel.

    Also the constant-depth baseline (best constant per image: its least-squares fit is the
    mean depth), so the gain is visible. Keys: ``abs_rel``, ``rmse``, ``delta1``,
    ``baseline_abs_rel``, ``baseline_rmse``, ``baseline_delta1``, ``n_frames``.
    """
    rows, base = [], []
    pairs = zip(data["rgb"], data["depth"], strict=True)
    for rgb, gt in progress(pairs, total=len(data["rgb"]), desc="evaluate", unit="frame"):
        pred = model.predict(rgb)
        if model.output_kind == "relative_disparity":
            corrected = align_lsq_disparity(pred, gt, max_depth_m=max_depth_m).apply(pred)
        else:
            corrected = np.clip(align_lsq_depth(pred, gt).apply(pred), 1e-3, max_depth_m)
        rows.append(depth_metrics(corrected, gt))
        const = np.full_like(gt, float(gt[gt > 0].mean()))
        base.append(depth_metrics(const, gt))
    out = {k: float(np.mean([r[k] for r in rows])) for k in ("abs_rel", "rmse", "delta1")}
    out.update(
        {
            f"baseline_{k}": float(np.mean([r[k] for r in base]))
            for k in ("abs_rel", "rmse", "delta1")
        }
    )
    out["n_frames"] = len(rows)
    return out


# --------------------------------------------------------------------------------------------
# Training
# --------------------------------------------------------------------------------------------


PRECISIONS = ("fp32", "bf16")


DEVICES = ("cpu", "cuda", "auto")


def training_device(device: str) -> str:
    """The device training runs on: ``"cpu"``, ``"cuda"`` (fails with a clear message where
    no CUDA GPU is visible) or ``"auto"`` (``"cuda"`` where one is, else ``"cpu"``)."""
    import torch

    if device not in DEVICES:
        raise ConfigError(f"train-depth: device={device!r}; choose one of {DEVICES}")
    has_cuda = bool(torch.cuda.is_available())
    if device == "cuda" and not has_cuda:
        raise ConfigError(
            "train-depth: device='cuda' but torch sees no CUDA GPU "
            f"(torch {torch.__version__}, built for CUDA {torch.version.cuda}); install a CUDA "
            "build of torch on a GPU machine, or train with --set device=cpu (or auto)"
        )
    if device == "auto":
        return "cuda" if has_cuda else "cpu"
    return device


def training_precision(precision: str, device: str = "cpu") -> str:
    """The precision training runs in: ``"bf16"`` (autocast of the forward pass to bfloat16,
    weights, optimiser and loss in float32) where the device has native bfloat16 kernels (on
    the CPU: oneDNN on AVX512-BF16 / AMX, about 1.9x faster here; on CUDA: Ampere or newer),
    else ``"fp32"``. Inference always runs in float32 on the CPU."""
    import torch

    if precision not in PRECISIONS:
        raise ConfigError(f"train-depth: precision={precision!r}; choose one of {PRECISIONS}")
    if precision == "bf16":
        try:
            if device == "cuda":
                ok = bool(torch.cuda.is_bf16_supported())
            else:
                ok = bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
        except (AttributeError, RuntimeError):
            ok = False
        if not ok:
            return "fp32"
    return precision




def _training_options(config: dict[str, Any]) -> tuple[str, str, float]:
    """``(device, precision, object_weight)`` of a complete train-depth config, checked (a
    bad value raises :class:`ConfigError` naming it)."""
    device = training_device(str(config["device"]))
    precision = training_precision(str(config["precision"]), device)
    object_weight = float(config["object_weight"])
    if object_weight <= 0:
        raise ConfigError(f"train-depth: object_weight={object_weight}; need > 0 (1 = no extra)")
    return device, precision, object_weight


@dataclasses.dataclass(frozen=True)
class _Options:
    """The checked settings of one member's training (from a complete config)."""

    name: str
    spec: dict[str, Any]
    device: str
    precision: str
    object_weight: float
    planar_grad: float
    illumination: float
    channels_last: bool
    steps: int
    batch_size: int
    lr: float
    weight_decay: float
    grad_weight: float
    grad_scales: int
    log_every: int

    @property
    def weighted(self) -> bool:
        """Object masks needed (an object weight or a planar gradient weight other than 1)."""
        return self.object_weight != 1.0 or self.planar_grad != 1.0


def _member_options(name: str, config: dict[str, Any]) -> _Options:
    """Check a complete train-depth config for member ``name`` (before any rendering): a bad
    value raises :class:`ConfigError` naming its key."""
    if name not in BUILTIN_MEMBERS:
        raise ConfigError(f"--member {name!r}: choose one of {list(BUILTIN_MEMBERS)}")
    device, precision, object_weight = _training_options(config)
    planar_grad = float(config["planar_grad_weight"])
    if not planar_grad > 0:
        raise ConfigError(
            f"train-depth: planar_grad_weight={planar_grad}; use a factor > 0 (1 = the same "
            "gradient-matching weight on walls, floor and ceiling as on objects)"
        )
    illumination = float(config["illumination_aug"])
    if not 0.0 <= illumination < 1.0:
        raise ConfigError(
            f"train-depth: illumination_aug={illumination}; use 0 (off) to below 1 (the "
            "largest relative brightness change of the smooth illumination field)"
        )
    steps, bs = int(config["steps"]), int(config["batch_size"])
    if not config["quick"]:
        steps = int(config["member_steps"].get(name, steps))
        bs = int(config["member_batch_size"].get(name, bs))
    return _Options(
        name=name,
        spec=dict(BUILTIN_MEMBERS[name], name=name),
        device=device,
        precision=precision,
        object_weight=object_weight,
        planar_grad=planar_grad,
        illumination=illumination,
        channels_last=bool(config["member_channels_last"].get(name, config["channels_last"])),
        steps=steps,
        batch_size=bs,
        lr=float(config["lr"]),
        weight_decay=float(config["weight_decay"]),
        grad_weight=float(config["grad_weight"]),
        grad_scales=int(config["grad_scales"]),
        log_every=int(config["log_every"]),
    )


def _training_tensors(model, data: dict[str, np.ndarray], weighted: bool):
    """``(X, T, O)`` torch tensors of the training frames: inputs kept in float16 (half the
    memory of 10k frames; normalised values in about [-2.2, 2.7] keep 3 significant digits,
    cast back to float32 per batch), targets, object masks (None unless ``weighted``)."""
    import torch

    X, T, O = _prepare(data, model.preprocess, model.output_kind, np.float16, weighted)
    return torch.from_numpy(X), torch.from_numpy(T), torch.from_numpy(O) if weighted else None


def _brightness_offset(preprocess):
    """``mean / std`` per channel (1, 3, 1, 1): a brightness factor f on the [0, 1] image is
    ``x * f + (mean / std) * (f - 1)`` on the normalised input ``x = (image - mean) / std``."""
    import torch

    return torch.tensor(
        [m / s for m, s in zip(preprocess.mean, preprocess.std, strict=True)],
        dtype=torch.float32,
    )[None, :, None, None]


def _batch(X, T, O, rng: np.random.Generator, opts: _Options, offset):
    """One augmented training batch on ``opts.device``: ``(x, t, w, gw)`` (inputs, targets,
    data-term and gradient-term pixel weights, each None when unweighted).

    Augmentation: horizontal flip, brightness / contrast jitter in normalised space, and the
    smooth illumination field when ``opts.illumination > 0`` (0 draws no random numbers)."""
    import torch

    bs = opts.batch_size
    idx = torch.from_numpy(rng.integers(0, len(X), bs))
    x, t = X[idx].float(), T[idx]
    flip = torch.from_numpy(rng.uniform(size=bs) < 0.5)
    x[flip] = x[flip].flip(-1)
    t = torch.where(flip[:, None, None], t.flip(-1), t)
    gain = torch.from_numpy(rng.uniform(0.8, 1.2, (bs, 1, 1, 1)).astype(np.float32))
    bias = torch.from_numpy(rng.uniform(-0.2, 0.2, (bs, 1, 1, 1)).astype(np.float32))
    x = x * gain + bias
    if opts.illumination > 0:
        x = _illumination_field(x, rng, opts.illumination, offset)
    x, t = x.to(opts.device), t.to(opts.device)
    if opts.channels_last:
        x = x.contiguous(memory_format=torch.channels_last)
    w = gw = None
    if opts.weighted:  # object pixels weigh object_weight, the rest 1
        o = O[idx]
        o = torch.where(flip[:, None, None], o.flip(-1), o).to(opts.device).float()
        if opts.object_weight != 1.0:
            w = 1.0 + (opts.object_weight - 1.0) * o
        if opts.planar_grad != 1.0:  # walls, floor, ceiling: planar_grad x the gradient term
            gw = opts.planar_grad + (1.0 - opts.planar_grad) * o
    return x, t, w, gw


def _check_finite(loss: float, step: int, opts: _Options) -> None:
    if not math.isfinite(loss):
        raise ConfigError(
            f"train-depth: member {opts.name!r} diverged at step {step} (loss {loss}) "
            f"with precision={opts.precision!r}, channels_last={opts.channels_last}; retrain "
            "with --set precision=fp32 or channels_last=false (oneDNN's bf16 channels-last "
            "backward of dilated convolutions gives non-finite gradients), or a lower lr"
        )


def _fit(model, X, T, O, rng: np.random.Generator, opts: _Options, verbose: bool):
    """Train ``model.net`` in place (AdamW, one-cycle schedule) for ``opts.steps`` steps;
    returns the net (back on the CPU, contiguous, in eval mode), the loss curve (the mean
    loss of each ``log_every`` steps) and the training time in seconds."""
    import torch

    offset = _brightness_offset(model.preprocess)
    net = model.net.to(opts.device)
    if opts.channels_last:
        net = net.to(memory_format=torch.channels_last)
    opt = torch.optim.AdamW(net.parameters(), lr=opts.lr, weight_decay=opts.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(
        opt, max_lr=opts.lr, total_steps=max(opts.steps, 2), pct_start=0.15
    )
    curve, running = [], []
    t0 = time.perf_counter()
    net.train()
    for step in progress(range(1, opts.steps + 1), desc="training", unit="step"):
        x, t, w, gw = _batch(X, T, O, rng, opts, offset)
        with torch.autocast(opts.device, dtype=torch.bfloat16, enabled=opts.precision == "bf16"):
            pred = net(x)[:, 0]
        pred = pred.float()  # the loss in float32
        loss = ssi_loss(pred, t, t > 0, opts.grad_weight, opts.grad_scales, w, gw)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        running.append(loss.item())
        _check_finite(running[-1], step, opts)
        if step % opts.log_every == 0 or step == opts.steps:
            curve.append([step, float(np.mean(running))])
            running = []
            if verbose:
                el = time.perf_counter() - t0
                print(f"{opts.name}: step {step}/{opts.steps} loss {curve[-1][1]:.4f} "
                      f"({el:.0f} s)", flush=True)
    train_time = time.perf_counter() - t0
    net = net.to("cpu", memory_format=torch.contiguous_format)  # evaluated and saved on the CPU
    net.eval()
    return net, curve, train_time


def _heldout_metrics(model, heldout_data: dict[str, np.ndarray]):
    """Held-out metrics of all frames, and ``by_kind`` (``"rooms"``, ``"vignettes"``: the
    kinds present)."""
    heldout = evaluate(model, heldout_data)
    is_vig = np.asarray(heldout_data["room"]) < 0
    by_kind = {}
    for label, sel in (("rooms", ~is_vig), ("vignettes", is_vig)):
        if sel.any():
            sub = {k: np.asarray(v)[sel] for k, v in heldout_data.items()}
            by_kind[label] = evaluate(model, sub)
    return heldout, by_kind


def _loss_text(opts: _Options, config: dict[str, Any]) -> str:
    return (
        "scale-and-shift-invariant MSE in "
        + ("disparity" if opts.spec["output_kind"] == "relative_disparity" else "depth")
        + f" space + {config['grad_weight']} x {config['grad_scales']}-scale gradient matching"
        + (f"; object pixels weighted {opts.object_weight}x in the data term"
           if opts.object_weight != 1.0 else "")
        + (f"; wall, floor and ceiling pixels weighted {opts.planar_grad:g}x in the gradient "
           "term" if opts.planar_grad != 1.0 else "")
    )


def _model_card(opts: _Options, config: dict[str, Any], model, wpath: Path, run: dict[str, Any]):
    """The model card of a trained member; ``run``: ``n_frames``, ``curve``, ``heldout``,
    ``by_kind``, ``train_time``, ``render_time``."""
    import torch

    spec = opts.spec
    return {
        "name": opts.name,
        "architecture": spec["arch"],
        "arch_kwargs": spec["arch_kwargs"],
        "output_kind": spec["output_kind"],
        "ensemble_role": spec["role"],
        "preprocess": model.preprocess.to_dict(),
        "n_params": model.n_params(),
        "weights_file": wpath.name,
        "weights_size_mb": round(wpath.stat().st_size / 2**20, 3),
        "weights_sha256": weights_sha256(wpath),
        "training_data": {
            "generator": (
                "labkit.sim.random_room(split='train') from random poses (sample_pose) and "
                "labkit.sim.random_vignette(split='train') from vignette_pose and "
                "level_vignette_pose"
            ),
            "data_seed": int(config["data_seed"]),
            "n_rooms": int(config["n_rooms"]),
            "views_per_room": int(config["views_per_room"]),
            "n_vignettes": int(config["n_vignettes"]),
            "vignette_views": int(config["vignette_views"]),
            "n_level_vignettes": int(config["n_level_vignettes"]),
            "families": {f: [int(config[f"n_{f}"]), int(config[f"{f}_views"])]
                         for f in ("clutter", "corridor") if int(config[f"n_{f}"])},
            "degradations": (
                {k.removeprefix("degrade_"): config[k] for k in sorted(config)
                 if k.startswith("degrade_")} if float(config["degrade_p"]) > 0 else None
            ),
            "init_from": str(config["init_from"]) or None,
            "n_frames": int(run["n_frames"]),
            "render_size": [int(config["render_width"]), int(config["render_height"])],
            "camera": str(config["camera"]),
            "target": "exact ground-truth depth (sim gt_depth)",
        },
        "loss": _loss_text(opts, config),
        "object_weight": opts.object_weight,
        "augmentation": "horizontal flip, brightness x0.8-1.2, offset +-0.2 (normalised)"
        + (f", smooth illumination field up to +-{opts.illumination:g}"
           if opts.illumination else ""),
        "illumination_aug": opts.illumination,
        "planar_grad_weight": opts.planar_grad,
        "steps": opts.steps,
        "batch_size": opts.batch_size,
        "lr": opts.lr,
        "device": opts.device
        + (f" ({torch.cuda.get_device_name()})" if opts.device == "cuda" else ""),
        "precision": opts.precision,
        "channels_last": opts.channels_last,
        "loss_curve": run["curve"],
        "heldout": {
            "generator": "labkit.sim.random_room(split='test') and random_vignette(split='test')",
            "seed": int(config["heldout_seed"]),
            "n_rooms": int(config["heldout_rooms"]),
            "views_per_room": int(config["heldout_views"]),
            "n_vignettes": int(config["heldout_vignettes"]),
            "vignette_views": int(config["heldout_vignette_views"]),
            "alignment": "per-image least squares in the output space",
            **run["heldout"],
            "by_kind": run["by_kind"],
        },
        "train_time_s": round(run["train_time"], 1),
        "render_time_s": round(run["render_time"], 1),
        "threads": int(config["threads"]),
        "quick": bool(config["quick"]),
        "torch": torch.__version__,
        "machine": platform.machine() + " " + platform.processor(),
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def train_member(
    name: str,
    config: dict[str, Any],
    model_dir: Path | str = MODEL_DIR,
    train_data: dict[str, np.ndarray] | None = None,
    heldout_data: dict[str, np.ndarray] | None = None,
    verbose: bool = True,
) -> dict[str, Any]:
    """Train one built-in member, write its weights and model card; return the card.

    ``config`` is a train-depth config (:func:`labkit.config.load_config`); the keys it
    lacks take the values of ``experiments/train_depth.toml`` (:func:`with_defaults`).
    ``train_data`` / ``heldout_data`` default to :func:`training_frames` of the config.
    """
    import torch

    config = with_defaults(config)
    opts = _member_options(name, config)  # every check before any rendering
    torch.set_num_threads(int(config["threads"]))
    torch.manual_seed(int(config["seed"]))
    rng = np.random.default_rng(int(config["seed"]))
    t_render = time.perf_counter()
    if train_data is None:
        train_data = training_frames(config, "train")
    if heldout_data is None:
        heldout_data = training_frames(config, "test")
    t_render = time.perf_counter() - t_render
    model = model_from_config(opts.spec)
    init = str(config["init_from"])
    if init:  # start from trained weights: the shipped member's ("builtin") or a folder's
        from labkit.depth.models import load_builtin

        start = load_builtin(name, None if init == "builtin" else init)
        model.net.load_state_dict(start.net.state_dict())
    X, T, O = _training_tensors(model, train_data, opts.weighted)
    net, curve, train_time = _fit(model, X, T, O, rng, opts, verbose)
    heldout, by_kind = _heldout_metrics(model, heldout_data)
    model_dir = Path(model_dir)
    model_dir.mkdir(parents=True, exist_ok=True)
    wpath = model_dir / f"{name}.pt"
    with atomic_path(wpath) as tmp:
        torch.save({"config": opts.spec, "state_dict": net.state_dict()}, tmp)
    run = {"n_frames": len(train_data["rgb"]), "curve": curve, "heldout": heldout,
           "by_kind": by_kind, "train_time": train_time, "render_time": t_render}
    card = _model_card(opts, config, model, wpath, run)
    if not config["quick"]:  # the scenes it learnt from, beside the card
        from labkit.depth.train_data import scene_thumbnails

        grid = scene_thumbnails(config, model_dir / f"{name}_training_scenes.png")
        card["training_data"]["thumbnails"] = grid.name
    atomic_write_text(model_dir / f"{name}.json", json.dumps(card, indent=1) + "\n")
    if verbose:
        print(
            f"{name}: {card['n_params']} params, {card['weights_size_mb']} MB, "
            f"{train_time:.0f} s; held-out abs_rel {heldout['abs_rel']:.3f} "
            f"(constant baseline {heldout['baseline_abs_rel']:.3f}), delta1 {heldout['delta1']:.3f}"
        )
    return card


def main(
    member: str | None = None,
    quick: bool = False,
    model_dir: str | Path | None = None,
    overrides: dict[str, Any] | None = None,
) -> int:
    """Train ``member`` (default: all three) with ``experiments/train_depth.toml``."""
    config = load_config(COMMAND, overrides, quick=quick)
    names = [member] if member else list(config["members"])
    for n in names:
        if n not in BUILTIN_MEMBERS:
            raise ConfigError(f"--member {n!r}: choose one of {list(BUILTIN_MEMBERS)}")
    _training_options(config)  # bad options fail before rendering
    out = Path(model_dir) if model_dir else MODEL_DIR
    if quick and model_dir is None:
        out = CACHE_DIR.parent / "depth_models_quick"  # never overwrite the shipped weights
        print(f"QUICK: writing to {out} (the shipped weights in {MODEL_DIR} stay untouched)")
    train = training_frames(config, "train")
    held = training_frames(config, "test")
    for n in names:
        train_member(n, config, out, train, held)
    return 0
