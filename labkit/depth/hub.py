"""torch.hub backend for the MiDaS family, offline first.

``torch.hub.load(repo, model)`` normally clones a GitHub repository and downloads weights.
By default labkit does not download: :func:`load_hub_model` loads with ``source="local"``
from

1. a local hub directory (a folder holding ``hubconf.py``), when ``repo_or_dir`` is one; or
2. the torch.hub cache (``<hub_dir>/<owner>_<repo>_<ref>/``, ``hub_dir`` defaulting to
   ``torch.hub.get_dir()``, i.e. ``$TORCH_HOME/hub``) for ``"owner/repo[:ref]"``;

with ``torch.hub``'s downloads blocked, so checkpoints the entry point loads must already be
in ``<hub_dir>/checkpoints``; otherwise it raises
:class:`~labkit.depth.models.WeightsUnavailableError` saying how to supply them.

Downloads happen only when the user opts in (``allow_download=True`` or
``LABKIT_ALLOW_DOWNLOAD=1``): a repository missing from the cache is then fetched from GitHub
(``torch.hub.load(..., source="github", trust_repo=trust_repo)``, by default trusting the
repository the user named) and the entry point may download its checkpoints into the cache.

A loaded model (:class:`HubDepthModel`) pickles as its local hub folder, entry point and
weights, so a worker process rebuilds it offline.

The MiDaS nets predict relative inverse depth; :data:`MIDAS_PRESETS` holds their published
input sizes and normalisation.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

from labkit.depth.models import (
    ALLOW_DOWNLOAD_ENV,
    IMAGENET_MEAN,
    IMAGENET_STD,
    Preprocess,
    TorchDepthModel,
    WeightsUnavailableError,
    download_allowed,
    offline_variable,
)
from labkit.errors import ConfigError

__all__ = [
    "MIDAS_PRESETS",
    "HubDepthModel",
    "resolve_hub_dir",
    "load_hub_model",
]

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
        "labkit downloads only when asked. Supply the files one of these ways: (a) opt in to "
        f"a download into {hub_dir}: allow_download=True or {ALLOW_DOWNLOAD_ENV}=1 (with "
        f"network); (b) pass repo_or_dir= a local clone of {repo} holding hubconf.py, with its "
        f"checkpoints in {hub_dir / 'checkpoints'}; (c) copy a torch.hub cache from a machine "
        f"that has run torch.hub.load({repo!r}, ...) to {hub_dir} (or set TORCH_HOME / "
        "hub_dir=); (d) export the net to ONNX elsewhere and use labkit.depth.onnx.OnnxDepthModel."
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
        "downloaded without an opt-in. " + _how_to(repo, cache)
    )


def _is_repo_name(text: str) -> bool:
    """``"owner/repo"`` or ``"owner/repo:ref"`` (not a path)."""
    repo = text.partition(":")[0]
    return repo.count("/") == 1 and not text.startswith((".", "/", "~")) and all(
        repo.split("/"))


@contextlib.contextmanager
def _hub_session(cache: Path, allowed: bool, what: str):
    """torch.hub reading ``cache``; its downloads blocked unless ``allowed``."""
    import torch

    def blocked(url, *args, **kwargs):
        raise ConnectionRefusedError(
            f"labkit blocked the download of {url} ({what}): downloads are off"
        )

    old_dir, old_download = torch.hub.get_dir(), torch.hub.download_url_to_file
    torch.hub.set_dir(str(cache))
    if not allowed:
        torch.hub.download_url_to_file = blocked
    try:
        yield
    finally:
        torch.hub.set_dir(old_dir)
        torch.hub.download_url_to_file = old_download


class HubDepthModel(TorchDepthModel):
    """A torch.hub entry point's net as a :class:`TorchDepthModel` that can travel to a worker
    process: it pickles as its local hub folder, entry point, arguments and weights.

    Attributes
    ----------
    hub : dict, ``folder`` (the local hub folder loaded), ``model`` (the entry point),
        ``kwargs`` (its arguments) and ``hub_dir`` (the torch.hub cache)
    """

    def __init__(self, net, preprocess: Preprocess, output_kind: str, name: str,
                 threads: int | None, hub: dict) -> None:
        super().__init__(net, preprocess, output_kind, name=name, threads=threads)
        self.hub = dict(hub)

    def __reduce__(self):
        state = {k: v.detach().cpu() for k, v in self.net.state_dict().items()}
        return (_rebuild_hub, (self.hub, self.preprocess, self.output_kind, self.name,
                               self.threads, state))


def _rebuild_hub(hub: dict, preprocess, output_kind, name, threads, state) -> HubDepthModel:
    import torch

    with _hub_session(Path(hub["hub_dir"]), False, f"entry point {hub['model']!r}"):
        net = torch.hub.load(hub["folder"], hub["model"], source="local", **hub["kwargs"])
    net.load_state_dict(state)
    return HubDepthModel(net, preprocess, output_kind, name, threads, hub)


def _load_net(repo_or_dir, model: str, cache: Path, allowed: bool, trust_repo, kwargs):
    """The entry point's net and the local hub folder it came from (fetched from GitHub
    when the repository is not local and downloads are ``allowed``)."""
    import torch

    text = str(repo_or_dir)
    try:
        folder = resolve_hub_dir(repo_or_dir, cache)
    except WeightsUnavailableError:
        if not (allowed and _is_repo_name(text) and not Path(text).expanduser().exists()):
            raise
        offline = offline_variable()
        if offline:
            raise WeightsUnavailableError(
                f"torch.hub repository {text!r} is not in the cache {cache}, and downloads "
                f"were allowed but {offline}=1 switches them off: unset {offline} (with "
                "network). " + _how_to(text, cache)
            ) from None
        folder = None
    online = allowed and offline_variable() is None
    # OSError: URLError, HTTPError, ConnectionError, FileNotFoundError, socket errors;
    # ValueError: torch.hub's "cannot find branch / repository" on GitHub
    errors = OSError if folder is not None else (OSError, ValueError)
    with _hub_session(cache, online, f"entry point {model!r} of {text}"):
        try:
            if folder is not None:
                return torch.hub.load(str(folder), model, source="local", **kwargs), folder
            net = torch.hub.load(text, model, source="github", trust_repo=trust_repo,
                                 **kwargs)
        except errors as exc:
            where = folder if folder is not None else f"GitHub repository {text!r}"
            verb = "could not be loaded" if online else "needs files that are not local"
            raise WeightsUnavailableError(
                f"torch.hub entry point {model!r} of {where} {verb} "
                f"({type(exc).__name__}: {exc}). " + _how_to(text, cache)
            ) from exc
    return net, resolve_hub_dir(text, cache)


def load_hub_model(
    repo_or_dir: str | os.PathLike,
    model: str,
    preprocess: Preprocess,
    output_kind: str,
    name: str | None = None,
    hub_dir: str | os.PathLike | None = None,
    threads: int | None = None,
    allow_download: bool | None = None,
    trust_repo: bool | str = True,
    **kwargs,
) -> HubDepthModel:
    """Load a torch.hub entry point (offline unless allowed) as a :class:`HubDepthModel`.

    Parameters
    ----------
    repo_or_dir : local hub folder or ``"owner/repo[:ref]"`` (the hub cache, or GitHub on an
        opt-in)
    model : entry-point name in ``hubconf.py`` (e.g. ``"MiDaS_small"``)
    preprocess : Preprocess, the net's input size and normalisation
    output_kind : one of OUTPUT_KINDS ("relative_depth", "relative_disparity", "metric_depth")
    name : str, default ``model``
    hub_dir : torch.hub cache, default ``torch.hub.get_dir()``
    allow_download : bool or None
        Fetch a missing repository from GitHub and let the entry point download its
        checkpoints; None: ``$LABKIT_ALLOW_DOWNLOAD`` (off by default).
    trust_repo : passed to ``torch.hub.load`` for a GitHub download (default True: the
        user named the repository and opted in)
    kwargs : passed to the entry point

    Raises
    ------
    WeightsUnavailableError
        Nothing local (and no opt-in), the entry point needed a download that is off, or the
        download failed.
    """
    import torch

    cache = Path(hub_dir) if hub_dir is not None else Path(torch.hub.get_dir())
    allowed = download_allowed(allow_download)
    net, folder = _load_net(repo_or_dir, model, cache, allowed, trust_repo, kwargs)
    hub = {"folder": str(folder), "model": model, "kwargs": dict(kwargs), "hub_dir": str(cache)}
    return HubDepthModel(net, preprocess, output_kind, name or model, threads, hub)
