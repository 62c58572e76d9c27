"""torch.hub backend for the MiDaS family, offline first.

``torch.hub.load(repo, model)`` normally clones a GitHub repository and downloads weights.
labkit never downloads: :func:`load_hub_model` loads with ``source="local"`` from

1. a local hub directory (a folder holding ``hubconf.py``), when ``repo_or_dir`` is one; or
2. the torch.hub cache (``<hub_dir>/<owner>_<repo>_<ref>/``, ``hub_dir`` defaulting to
   ``torch.hub.get_dir()``, i.e. ``$TORCH_HOME/hub``) for ``"owner/repo[:ref]"``;

and otherwise raises :class:`~labkit.depth.models.WeightsUnavailableError` saying how to
supply one. Checkpoints the entry point loads must already be in ``<hub_dir>/checkpoints``.

The MiDaS nets predict relative inverse depth; :data:`MIDAS_PRESETS` holds their published
input sizes and normalisation.
"""

from __future__ import annotations

import os
from pathlib import Path

from labkit.depth.models import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    Preprocess,
    TorchDepthModel,
    WeightsUnavailableError,
)
from labkit.errors import ConfigError

__all__ = ["MIDAS_PRESETS", "resolve_hub_dir", "load_hub_model", "load_midas"]

#: MiDaS entry points: (preprocessing, output kind)
MIDAS_PRESETS: dict[str, tuple[Preprocess, str]] = {
    "MiDaS_small": (
        Preprocess((256, 256), IMAGENET_MEAN, IMAGENET_STD, keep_aspect=True, multiple_of=32),
        "relative_disparity",
    ),
    "MiDaS": (
        Preprocess((384, 384), IMAGENET_MEAN, IMAGENET_STD, keep_aspect=True, multiple_of=32),
        "relative_disparity",
    ),
    "DPT_Hybrid": (
        Preprocess((384, 384), (0.5, 0.5, 0.5), (0.5, 0.5, 0.5), keep_aspect=True, multiple_of=32),
        "relative_disparity",
    ),
    "DPT_Large": (
        Preprocess((384, 384), (0.5, 0.5, 0.5), (0.5, 0.5, 0.5), keep_aspect=True, multiple_of=32),
        "relative_disparity",
    ),
}


def _how_to(repo: str, hub_dir: Path) -> str:
    return (
        "labkit never downloads weights (no network). Supply them one of these ways: "
        f"(a) pass repo_or_dir= a local clone of {repo} holding hubconf.py, with its "
        f"checkpoints in {hub_dir / 'checkpoints'}; (b) copy a torch.hub cache from a machine "
        f"that has run torch.hub.load({repo!r}, ...) to {hub_dir} (or set TORCH_HOME / "
        "hub_dir=); (c) export the net to ONNX elsewhere and use labkit.depth.onnx.OnnxDepthModel."
    )


def resolve_hub_dir(
    repo_or_dir: str | os.PathLike, hub_dir: str | os.PathLike | None = None
) -> Path:
    """The local folder holding ``hubconf.py`` for ``repo_or_dir``, or raise.

    Parameters
    ----------
    repo_or_dir : a local directory, or ``"owner/repo"`` / ``"owner/repo:ref"``
    hub_dir : torch.hub cache directory, default ``torch.hub.get_dir()``

    Raises
    ------
    WeightsUnavailableError
    """
    import torch

    cache = Path(hub_dir) if hub_dir is not None else Path(torch.hub.get_dir())
    p = Path(repo_or_dir).expanduser()
    if p.is_dir():
        if not (p / "hubconf.py").is_file():
            raise ConfigError(
                f"repo_or_dir={str(p)!r} is a folder without hubconf.py; point it at the root "
                "of a torch.hub repository (the folder holding hubconf.py)"
            )
        return p
    text = str(repo_or_dir)
    if text.count("/") != 1 or text.startswith((".", "/")):
        raise WeightsUnavailableError(
            f"repo_or_dir={text!r}: no such local folder, and not an 'owner/repo[:ref]' name. "
            + _how_to(text, cache)
        )
    repo, _, ref = text.partition(":")
    owner, name = repo.split("/")
    refs = [ref] if ref else ["main", "master"]
    candidates = [cache / f"{owner}_{name}_{r}" for r in refs]
    if not ref:
        candidates += sorted(cache.glob(f"{owner}_{name}_*"))
    for c in candidates:
        if (c / "hubconf.py").is_file():
            return c
    raise WeightsUnavailableError(
        f"torch.hub repository {text!r} is not in the local cache {cache} (looked for "
        f"{', '.join(str(c.name) for c in candidates[: len(refs)])}) and cannot be "
        "downloaded. " + _how_to(repo, cache)
    )


def load_hub_model(
    repo_or_dir: str | os.PathLike,
    model: str,
    preprocess: Preprocess,
    output_kind: str,
    name: str | None = None,
    hub_dir: str | os.PathLike | None = None,
    threads: int | None = None,
    **kwargs,
) -> TorchDepthModel:
    """Load a torch.hub entry point offline and wrap it as a :class:`TorchDepthModel`.

    Parameters
    ----------
    repo_or_dir : local hub folder or ``"owner/repo[:ref]"`` found in the hub cache
    model : entry-point name in ``hubconf.py`` (e.g. ``"MiDaS_small"``)
    preprocess : Preprocess, the net's input size and normalisation
    output_kind : {"relative_depth", "relative_disparity"}
    name : str, default ``model``
    hub_dir : torch.hub cache, default ``torch.hub.get_dir()``
    kwargs : passed to the entry point

    Raises
    ------
    WeightsUnavailableError
        Nothing local, or the entry point tried to download (its checkpoint is not cached).
    """
    import torch

    folder = resolve_hub_dir(repo_or_dir, hub_dir)
    cache = Path(hub_dir) if hub_dir is not None else Path(torch.hub.get_dir())
    old = torch.hub.get_dir()
    torch.hub.set_dir(str(cache))
    try:
        net = torch.hub.load(str(folder), model, source="local", **kwargs)
    except OSError as exc:  # URLError, ConnectionError, FileNotFoundError, socket errors
        raise WeightsUnavailableError(
            f"torch.hub entry point {model!r} of {folder} needs files that are not local "
            f"({type(exc).__name__}: {exc}). " + _how_to(str(repo_or_dir), cache)
        ) from exc
    finally:
        torch.hub.set_dir(old)
    return TorchDepthModel(net, preprocess, output_kind, name=name or model, threads=threads)


def load_midas(
    model: str = "MiDaS_small",
    repo_or_dir: str | os.PathLike = "intel-isl/MiDaS",
    hub_dir: str | os.PathLike | None = None,
    threads: int | None = None,
) -> TorchDepthModel:
    """A MiDaS net from a local hub folder or the cache, with its published preprocessing."""
    if model not in MIDAS_PRESETS:
        raise ConfigError(f"model={model!r}; MiDaS entry points known: {sorted(MIDAS_PRESETS)}")
    pre, kind = MIDAS_PRESETS[model]
    return load_hub_model(repo_or_dir, model, pre, kind, hub_dir=hub_dir, threads=threads)
