"""One spelling for every depth-model source: ``load_model("hf:depth-anything/...")``.

A *model spec* names a model and where it comes from; configs (the depth study's
``members``) and :func:`load_ensemble` take them:

=================================  ==========================================================
spec                               model
=================================  ==========================================================
``NAME`` or ``builtin:NAME``       a shipped member (``data/models/NAME.pt``,
                                   :func:`~labkit.depth.models.load_builtin`)
``onnx:PATH``                      an ONNX export (:class:`~labkit.depth.onnx.OnnxDepthModel`)
``hub:OWNER/REPO[:REF]:ENTRY``     a torch.hub entry point from the hub cache (GitHub on an
                                   opt-in), :func:`~labkit.depth.hub.load_hub_model`
``hub:LOCALDIR:ENTRY``             the same from a local folder holding ``hubconf.py``
``hf:ID_OR_PATH``                  a Hugging Face ``transformers`` depth model (model id or
                                   ``save_pretrained`` folder), :class:`~labkit.depth.hf.
                                   HfDepthModel`
=================================  ==========================================================

A spec is a string, or a table (``dict``) with the string under ``spec`` and the backend's
options beside it, e.g. in TOML::

    members = ["unet_s_256x192",
               { spec = "hf:depth-anything/Depth-Anything-V2-Small-hf", allow_download = true },
               { spec = "hub:./my_hub:TinyNet", output_kind = "relative_disparity",
                 input_size = [256, 192] }]

Options: ``name`` (all); ``output_kind`` (onnx, hub, hf); ``preprocess`` (a
:class:`~labkit.depth.models.Preprocess` dict) or ``input_size`` / ``mean`` / ``std`` /
``keep_aspect`` / ``multiple_of`` (onnx, hub; a MiDaS entry point has its published ones);
``model_dir`` (builtin); ``providers`` (onnx); ``hub_dir``, ``trust_repo``, ``args`` (the
entry point's keyword arguments) (hub); ``cache_dir``, ``revision`` (hf); ``allow_download``
(hub, hf; default ``$LABKIT_ALLOW_DOWNLOAD``, off). A member table of :func:`load_ensemble`
may also carry its ``weight``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from labkit.depth.models import Preprocess, builtin_names, load_builtin
from labkit.errors import ConfigError

__all__ = ["SCHEMES", "parse_spec", "load_model", "load_ensemble"]

#: the source schemes of a model spec
SCHEMES = ("builtin", "onnx", "hub", "hf")

_PRE_KEYS = ("input_size", "mean", "std", "keep_aspect", "multiple_of")
#: the options each scheme takes (``name`` everywhere)
OPTIONS = {
    "builtin": ("model_dir",),
    "onnx": ("output_kind", "preprocess", *_PRE_KEYS, "providers"),
    "hub": ("output_kind", "preprocess", *_PRE_KEYS, "hub_dir", "trust_repo", "args",
            "allow_download"),
    "hf": ("output_kind", "cache_dir", "revision", "allow_download"),
}

_FORMS = ('"NAME" / "builtin:NAME", "onnx:PATH", "hub:OWNER/REPO[:REF]:ENTRY", '
          '"hub:LOCALDIR:ENTRY", "hf:ID_OR_PATH"')


def parse_spec(spec: str | Mapping[str, Any]) -> tuple[str, str, dict[str, Any]]:
    """``(scheme, target, options)`` of a model spec (a string or a table with ``spec``).

    Raises
    ------
    ConfigError
        Not a spec, an unknown scheme or built-in name, or an option the scheme does not take.
    """
    if isinstance(spec, Mapping):
        options = dict(spec)
        text = options.pop("spec", None)
        if not isinstance(text, str):
            raise ConfigError(
                f"model spec table {dict(spec)!r} has no spec = \"...\" string; forms: {_FORMS}"
            )
    elif isinstance(spec, str):
        text, options = spec, {}
    else:
        raise ConfigError(f"model spec {spec!r}: give a string or a table; forms: {_FORMS}")
    scheme, sep, target = text.partition(":")
    if not sep:
        scheme, target = "builtin", text
    if scheme not in SCHEMES or not target.strip():
        raise ConfigError(f"model spec {text!r}: forms are {_FORMS}")
    if scheme == "builtin" and target not in builtin_names():
        raise ConfigError(
            f"model spec {text!r}: no built-in member {target!r} (built-ins: "
            f"{', '.join(builtin_names())}); other sources: {_FORMS}"
        )
    unknown = sorted(set(options) - {"name", *OPTIONS[scheme]})
    if unknown:
        raise ConfigError(
            f"model spec {text!r}: option(s) {unknown} not taken by {scheme}: models; its "
            f"options: {['name', *OPTIONS[scheme]]}"
        )
    return scheme, target, options


def _preprocess(text: str, options: dict[str, Any], required: bool) -> Preprocess | None:
    """A :class:`Preprocess` from ``preprocess`` or the flat keys (None when neither)."""
    flat = {k: options.pop(k) for k in _PRE_KEYS if k in options}
    table = options.pop("preprocess", None)
    if table is not None and flat:
        raise ConfigError(
            f"model spec {text!r}: give preprocess = {{...}} or {', '.join(flat)}, not both"
        )
    table = table if table is not None else (flat or None)
    if table is None:
        if required:
            raise ConfigError(
                f"model spec {text!r}: its input size and normalisation are unknown; add "
                "input_size = [width, height] (and mean, std, keep_aspect, multiple_of as the "
                "net needs) and output_kind"
            )
        return None
    if "input_size" not in table:
        raise ConfigError(f"model spec {text!r}: preprocessing without input_size")
    return Preprocess.from_dict(table)


def _load_hub(text: str, target: str, options: dict, threads, allow_download):
    from labkit.depth.hub import MIDAS_PRESETS, load_hub_model

    repo, sep, entry = target.rpartition(":")
    if not sep or not repo or not entry:
        raise ConfigError(f"model spec {text!r}: a hub spec is hub:REPO_OR_DIR:ENTRY")
    preset = MIDAS_PRESETS.get(entry)
    pre = _preprocess(text, options, required=preset is None)
    kind = options.pop("output_kind", None)
    if preset is not None:
        pre, kind = pre or preset[0], kind or preset[1]
    if kind is None:
        raise ConfigError(f"model spec {text!r}: add output_kind (e.g. 'relative_disparity')")
    return load_hub_model(
        repo, entry, pre, kind, name=options.pop("name", None),
        hub_dir=options.pop("hub_dir", None), threads=threads,
        allow_download=options.pop("allow_download", allow_download),
        trust_repo=options.pop("trust_repo", True), **dict(options.pop("args", {})),
    )


def load_model(
    spec: str | Mapping[str, Any],
    *,
    threads: int | None = None,
    model_dir=None,
    allow_download: bool | None = None,
):
    """The depth model a spec names (see the module's table of forms and options).

    Parameters
    ----------
    spec : str or table (``{"spec": ..., **options}``)
    threads : torch / onnxruntime intra-op threads of the model (None: the backend's default)
    model_dir : folder of the built-in weights (default ``data/models``)
    allow_download : downloads for hub: and hf: (a table's ``allow_download`` wins; None:
        ``$LABKIT_ALLOW_DOWNLOAD``)

    Returns
    -------
    a :class:`~labkit.depth.models.DepthModel`

    Raises
    ------
    ConfigError, WeightsUnavailableError, DataFormatError
    """
    scheme, target, options = parse_spec(spec)
    text = spec if isinstance(spec, str) else spec["spec"]
    if scheme == "builtin":
        model = load_builtin(target, options.pop("model_dir", model_dir), threads=threads)
        if "name" in options:
            model.name = str(options.pop("name"))
        return model
    if scheme == "onnx":
        from labkit.depth.onnx import OnnxDepthModel

        kw = {"threads": threads} if threads is not None else {}
        return OnnxDepthModel(
            target, _preprocess(text, options, required=False), options.pop("output_kind", None),
            name=options.pop("name", None), providers=options.pop("providers", None), **kw,
        )
    if scheme == "hub":
        return _load_hub(text, target, options, threads, allow_download)
    from labkit.depth.hf import HfDepthModel

    return HfDepthModel(
        target, output_kind=options.pop("output_kind", None), name=options.pop("name", None),
        threads=threads, allow_download=options.pop("allow_download", allow_download),
        cache_dir=options.pop("cache_dir", None), revision=options.pop("revision", None),
    )


def load_ensemble(
    members: Sequence[str | Mapping[str, Any]],
    weights: Sequence[float] | None = None,
    *,
    normalisation: str = "merged_depth",
    common_max_m: float = 10.0,
    threads: int | None = None,
    model_dir=None,
    allow_download: bool | None = None,
):
    """An :class:`~labkit.depth.ensemble.Ensemble` of the models ``members`` name.

    Parameters
    ----------
    members : model specs (strings or tables; see :func:`load_model`)
    weights : one per member; None takes each table's ``weight`` (default 1)
    normalisation, common_max_m : as :class:`~labkit.depth.ensemble.Ensemble`
    threads, model_dir, allow_download : as :func:`load_model`, for every member

    Raises
    ------
    ConfigError
        No members, a weight count that differs from the members', or weights given both in
        ``weights`` and in member tables.
    """
    from labkit.depth.ensemble import Ensemble

    members = list(members)
    if not members:
        raise ConfigError(f"load_ensemble: no members; give model specs ({_FORMS})")
    tabled = [dict(m) if isinstance(m, Mapping) else m for m in members]
    inline = [m.pop("weight") for m in tabled if isinstance(m, dict) and "weight" in m]
    if weights is None:
        weights = [float(m.get("weight", 1.0)) if isinstance(m, Mapping) else 1.0
                   for m in members]
    elif inline:
        raise ConfigError(
            "load_ensemble: weights given both in weights= and in member tables; give them once"
        )
    if len(weights) != len(members):
        raise ConfigError(
            f"load_ensemble: {len(members)} members but {len(weights)} weights; one weight each"
        )
    models = [load_model(m, threads=threads, model_dir=model_dir, allow_download=allow_download)
              for m in tabled]
    return Ensemble(models, [float(w) for w in weights], normalisation, common_max_m)
