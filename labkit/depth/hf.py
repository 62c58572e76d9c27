"""Hugging Face backend: ``transformers`` depth-estimation models, offline first.

:class:`HfDepthModel` wraps ``AutoModelForDepthEstimation`` with its ``AutoImageProcessor``
(the DPT, Depth Anything / Depth Anything V2 and ZoeDepth families, and any other model the
auto class knows) as a labkit :class:`~labkit.depth.models.DepthModel`: ``predict(rgb)``
runs the model's own image processor and post-processing, so its output equals what
``transformers`` gives for the same image, resized to the input's ``(H, W)``.

Where the weights come from, in this order (:func:`resolve_hf_source`):

1. a local folder written by ``save_pretrained`` (model and image processor), when
   ``source`` is one;
2. the Hugging Face cache (``cache_dir``, default ``$HF_HUB_CACHE``, usually
   ``~/.cache/huggingface/hub``) for a model id such as
   ``"depth-anything/Depth-Anything-V2-Small-hf"``, read with ``local_files_only``;
3. a download into that cache, only when the user opts in (``allow_download=True`` or
   ``LABKIT_ALLOW_DOWNLOAD=1``) and the hub is not switched off (``HF_HUB_OFFLINE``).

Otherwise :class:`~labkit.depth.models.WeightsUnavailableError` names the model id, the
cache searched and the three fixes.

What the output means is read from the model's config (:func:`hf_output_kind`): DPT and
the relative Depth Anything heads predict relative inverse depth
(``"relative_disparity"``); ZoeDepth, GLPN, Depth Pro and a metric Depth Anything head
(``depth_estimation_type = "metric"``) predict metres (``"metric_depth"``). ``output_kind=``
overrides it (e.g. a DPT fine-tuned for metric depth).

A model pickles as its resolved local folder and options (labkit sends ensemble members to
worker processes), so a worker loads the same files without a network.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Any

import numpy as np

from labkit.depth.models import (
    ALLOW_DOWNLOAD_ENV,
    Preprocess,
    WeightsUnavailableError,
    _PreprocessAttrs,
    check_output_kind,
    check_rgb,
    download_allowed,
    offline_variable,
    resize_output,
)
from labkit.depth.threads import inference_threads
from labkit.errors import ConfigError, DataFormatError

__all__ = [
    "HfDepthModel",
    "hf_output_kind",
    "hf_cache_dir",
    "resolve_hf_source",
]

#: model types whose depth head predicts metres
METRIC_MODEL_TYPES = ("zoedepth", "glpn", "depth_pro")
#: model types whose depth head predicts relative inverse depth (MiDaS-style)
DISPARITY_MODEL_TYPES = ("dpt",)


def hf_output_kind(config: Any) -> str:
    """The labkit ``output_kind`` of a ``transformers`` depth model, from its config.

    Parameters
    ----------
    config : transformers.PretrainedConfig (or anything with ``model_type``)

    Returns
    -------
    ``"metric_depth"`` for ZoeDepth, GLPN, Depth Pro and Depth Anything with
    ``depth_estimation_type = "metric"``; ``"relative_disparity"`` for DPT and relative
    Depth Anything.

    Raises
    ------
    ConfigError
        A model type whose output labkit cannot tell (pass ``output_kind=``).
    """
    model_type = str(getattr(config, "model_type", "") or "")
    if model_type in METRIC_MODEL_TYPES:
        return "metric_depth"
    if model_type in DISPARITY_MODEL_TYPES:
        return "relative_disparity"
    if model_type == "depth_anything":
        kind = str(getattr(config, "depth_estimation_type", "relative") or "relative")
        return "metric_depth" if kind == "metric" else "relative_disparity"
    raise ConfigError(
        f"Hugging Face model type {model_type!r}: labkit cannot tell from its config whether it "
        "predicts metres or relative (inverse) depth; pass output_kind='metric_depth', "
        "'relative_disparity' or 'relative_depth'"
    )


def hf_cache_dir(cache_dir: str | os.PathLike | None = None) -> Path:
    """The Hugging Face hub cache searched: ``cache_dir``, else ``$HF_HUB_CACHE``, else
    ``$HF_HOME/hub`` (read now, so a changed environment counts), else huggingface_hub's."""
    if cache_dir is not None:
        return Path(cache_dir).expanduser()
    if os.environ.get("HF_HUB_CACHE"):
        return Path(os.environ["HF_HUB_CACHE"]).expanduser()
    if os.environ.get("HF_HOME"):
        return Path(os.environ["HF_HOME"]).expanduser() / "hub"
    from huggingface_hub import constants

    return Path(constants.HF_HUB_CACHE)


def _hub_offline() -> str | None:
    """The variable that switches downloads off (labkit's, or the Hugging Face hub's)."""
    return offline_variable(("LABKIT_OFFLINE", "HF_HUB_OFFLINE", "TRANSFORMERS_OFFLINE"))


def _how_to(source: str, cache: Path) -> str:
    return (
        f"Fix: (a) opt in to a download into {cache}: pass allow_download=True (a member "
        f"table: allow_download = true) or set {ALLOW_DOWNLOAD_ENV}=1, with network and "
        f"HF_HUB_OFFLINE unset; (b) on a machine with network run `m = "
        f"AutoModelForDepthEstimation.from_pretrained({source!r}); p = AutoImageProcessor."
        f"from_pretrained({source!r}); m.save_pretrained(DIR); p.save_pretrained(DIR)`, copy "
        "DIR here and load it as hf:DIR; (c) point cache_dir= (or HF_HOME / HF_HUB_CACHE) at a "
        "Hugging Face cache that holds it."
    )


def _cached_folder(source: str, cache: Path, revision: str | None) -> Path | None:
    """The snapshot folder of ``source`` in the cache when its config.json is there."""
    from huggingface_hub import try_to_load_from_cache

    try:
        hit = try_to_load_from_cache(source, "config.json", cache_dir=str(cache),
                                     revision=revision)
    except ValueError:  # not a valid repo id
        return None
    return Path(hit).parent if isinstance(hit, str) else None


def _download(source: str, cache: Path, revision: str | None) -> None:
    """Fetch the model and its image processor into ``cache`` (network)."""
    from transformers import AutoImageProcessor, AutoModelForDepthEstimation

    for cls in (AutoImageProcessor, AutoModelForDepthEstimation):
        cls.from_pretrained(source, cache_dir=str(cache), revision=revision)


def _fetch(source: str, cache: Path, revision: str | None) -> Path:
    """Download ``source`` on the user's opt-in and return its snapshot folder, or raise."""
    offline = _hub_offline()
    if offline:
        raise WeightsUnavailableError(
            f"Hugging Face model {source!r} is not in the cache {cache}, and downloads were "
            f"allowed but {offline}=1 switches them off: unset {offline} (with network), "
            "or " + _how_to(source, cache).removeprefix("Fix: ")
        )
    try:
        _download(source, cache, revision)
    except (OSError, ValueError) as exc:  # no network, unknown id, HTTP errors
        raise WeightsUnavailableError(
            f"downloading Hugging Face model {source!r} into {cache} failed "
            f"({type(exc).__name__}: {exc}). " + _how_to(source, cache)
        ) from exc
    folder = _cached_folder(source, cache, revision)
    if folder is None:
        raise WeightsUnavailableError(
            f"Hugging Face model {source!r} was downloaded but its config.json is not in "
            f"{cache}. " + _how_to(source, cache)
        )
    return folder


def resolve_hf_source(
    source: str | os.PathLike,
    cache_dir: str | os.PathLike | None = None,
    revision: str | None = None,
    allow_download: bool | None = None,
) -> Path:
    """The local folder holding ``config.json`` (and the weights) of ``source``.

    Parameters
    ----------
    source : a ``save_pretrained`` folder, or a Hugging Face model id
    cache_dir : the Hugging Face hub cache (default: :func:`hf_cache_dir`)
    revision : branch, tag or commit of a model id (default: ``main``)
    allow_download : download a model id missing from the cache (default:
        ``$LABKIT_ALLOW_DOWNLOAD``, off)

    Raises
    ------
    ConfigError
        A folder without ``config.json``.
    WeightsUnavailableError
        A model id that is not cached and may not (or could not) be downloaded.
    """
    p = Path(source).expanduser()
    if p.is_dir():
        if not (p / "config.json").is_file():
            raise ConfigError(
                f"{p} is a folder without config.json: point hf: at a folder written by "
                "save_pretrained (the model's and its image processor's)"
            )
        return p
    text = str(source)
    cache = hf_cache_dir(cache_dir)
    folder = _cached_folder(text, cache, revision)
    if folder is not None:
        return folder
    if download_allowed(allow_download):
        return _fetch(text, cache, revision)
    raise WeightsUnavailableError(
        f"Hugging Face model {text!r}: no such local folder, and not in the Hugging Face "
        f"cache {cache} (searched with local_files_only); labkit downloads only on request. "
        + _how_to(text, cache)
    )


@contextlib.contextmanager
def _quiet_loading():
    """transformers' loading bars off unless labkit's progress bars are on."""
    from transformers.utils import logging as hf_logging

    from labkit.progress import progress_enabled

    was_on = hf_logging.is_progress_bar_enabled()
    if was_on and not progress_enabled():
        hf_logging.disable_progress_bar()
    try:
        yield
    finally:
        if was_on:
            hf_logging.enable_progress_bar()


def _processor_preprocess(processor) -> Preprocess:
    """The :class:`Preprocess` an image processor applies (what labkit reports; the
    processor itself does the work). A processor without a fixed size (GLPN keeps the image
    size, rounded) is described at labkit's 640 x 480 frame."""
    size = getattr(processor, "size", None) or {}
    if "height" in size and "width" in size:
        wh = (int(size["width"]), int(size["height"]))
    elif "shortest_edge" in size:
        wh = (int(size["shortest_edge"]),) * 2
    else:
        wh = (640, 480)
    if getattr(processor, "do_normalize", True) and getattr(processor, "image_mean", None):
        mean, std = tuple(processor.image_mean), tuple(processor.image_std)
    else:
        mean, std = (0.0, 0.0, 0.0), (1.0, 1.0, 1.0)
    multiple = getattr(processor, "ensure_multiple_of", None) or getattr(
        processor, "size_divisor", None) or 1
    return Preprocess(wh, mean, std, keep_aspect=bool(getattr(processor, "keep_aspect_ratio",
                                                              False)),
                      multiple_of=int(multiple))


def _post_process(processor, outputs, h: int, w: int):
    """The processor's own post-processing to ``(h, w)`` (ZoeDepth also takes the source
    size, to strip its padding); a bilinear resize when it has none."""
    import inspect

    post = getattr(processor, "post_process_depth_estimation", None)
    if post is None:
        y = outputs.predicted_depth.detach().cpu().numpy().astype(np.float32)
        return resize_output(y.reshape(y.shape[-2:]), w, h)
    kwargs: dict[str, Any] = {"target_sizes": [(h, w)]}
    if "source_sizes" in inspect.signature(post).parameters:
        kwargs["source_sizes"] = [(h, w)]
    y = post(outputs, **kwargs)[0]["predicted_depth"]
    return np.asarray(y.detach().cpu().numpy(), dtype=np.float32).reshape(h, w)


class HfDepthModel(_PreprocessAttrs):
    """A ``transformers`` depth-estimation model as a labkit depth model (CPU, float32).

    Parameters
    ----------
    source : str or Path
        A ``save_pretrained`` folder or a Hugging Face model id (see :func:`resolve_hf_source`).
    output_kind : one of ``OUTPUT_KINDS`` or None
        None reads it from the config (:func:`hf_output_kind`).
    name : str, default the model id (or the folder's name)
    threads : int >= 1 or None
        torch intra-op threads set before each call (as :class:`TorchDepthModel`).
    allow_download : bool or None
        Download a model id missing from the cache; None: ``$LABKIT_ALLOW_DOWNLOAD``.
    cache_dir : the Hugging Face hub cache, default :func:`hf_cache_dir`
    revision : branch, tag or commit of a model id

    Attributes
    ----------
    folder : Path, the local files loaded; ``source``: what was asked for
    net, processor : the ``transformers`` model and image processor
    preprocess : Preprocess, what the processor does (it does the work itself)

    Raises
    ------
    WeightsUnavailableError, ConfigError, DataFormatError
    """

    def __init__(
        self,
        source: str | os.PathLike,
        output_kind: str | None = None,
        name: str | None = None,
        threads: int | None = None,
        allow_download: bool | None = None,
        cache_dir: str | os.PathLike | None = None,
        revision: str | None = None,
    ) -> None:
        from transformers import AutoImageProcessor, AutoModelForDepthEstimation

        self.source = str(source)
        self.folder = resolve_hf_source(source, cache_dir, revision, allow_download)
        try:
            with _quiet_loading():
                self.processor = AutoImageProcessor.from_pretrained(
                    str(self.folder), local_files_only=True)
                net = AutoModelForDepthEstimation.from_pretrained(
                    str(self.folder), local_files_only=True)
        except (OSError, ValueError, KeyError) as exc:
            raise DataFormatError(
                f"{self.folder} (Hugging Face model {self.source!r}): transformers cannot load "
                f"a depth-estimation model and image processor from it ({type(exc).__name__}: "
                f"{exc}). Fix: save both with save_pretrained into one folder"
            ) from exc
        self.net = net.float().eval()
        self.output_kind = check_output_kind(output_kind or hf_output_kind(net.config))
        self.preprocess = _processor_preprocess(self.processor)
        is_folder = Path(self.source).expanduser().is_dir()
        self.name = name or (Path(self.source).name if is_folder else self.source)
        self.threads = inference_threads(threads) if threads is not None else None

    def __reduce__(self):
        """Pickled as its local folder and options: a worker loads the same files offline."""
        return (_rebuild, (str(self.folder), self.source, self.output_kind, self.name,
                           self.threads))

    def forward(self, rgb: np.ndarray):
        """The ``transformers`` outputs for one image (processor, then the model)."""
        import torch

        if self.threads and torch.get_num_threads() != self.threads:
            torch.set_num_threads(self.threads)
        inputs = self.processor(images=rgb, return_tensors="pt")
        with torch.inference_mode():
            return self.net(**inputs)

    def predict(self, rgb: np.ndarray) -> np.ndarray:
        """``rgb (H, W, 3) uint8`` -> ``(H, W) float32`` in the model's ``output_kind``."""
        rgb = check_rgb(rgb)
        h, w = rgb.shape[:2]
        import torch

        outputs = self.forward(rgb)
        with torch.inference_mode():
            return _post_process(self.processor, outputs, h, w)

    def n_params(self) -> int:
        return int(sum(p.numel() for p in self.net.parameters()))

    def __repr__(self) -> str:
        return (
            f"HfDepthModel({self.name!r}, {self.net.config.model_type}, {self.output_kind}, "
            f"{self.n_params()} params, from {self.folder})"
        )


def _rebuild(folder: str, source: str, output_kind: str, name: str, threads: int | None):
    model = HfDepthModel(folder, output_kind=output_kind, name=name, threads=threads)
    model.source = source
    return model
