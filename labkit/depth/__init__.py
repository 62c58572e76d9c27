"""Monocular depth: models, ensemble, alignment to metres, error statistics, the study.

- :mod:`labkit.depth.models`   the :class:`DepthModel` protocol, preprocessing, built-in nets
- :mod:`labkit.depth.onnx`     onnxruntime backend (MiDaS-style exports)
- :mod:`labkit.depth.hub`      torch.hub backend, offline first (local hub folder or cache;
  GitHub on an opt-in)
- :mod:`labkit.depth.hf`       Hugging Face ``transformers`` backend (DPT, Depth Anything,
  ZoeDepth), offline first (``save_pretrained`` folder or HF cache; download on an opt-in)
- :mod:`labkit.depth.sources`  one model-spec syntax for all of them (``"hf:ID"``,
  ``"hub:REPO:ENTRY"``, ``"onnx:PATH"``, ``"builtin:NAME"``) and ensembles of specs
- :mod:`labkit.depth.ensemble` merged-depth normalisation and 5 : 1 : 1 weighting
- :mod:`labkit.depth.align`    the study's scale/shift correction and the alternatives
- :mod:`labkit.depth.metrics`  grid percent errors, abs_rel ... delta3, regions
- :mod:`labkit.depth.train`    training of the built-in members on simulated rooms
- :mod:`labkit.depth.study`    Experiment 4 (``python -m labkit run depth-study``)
- :mod:`labkit.depth.evaluation` real RGB-D frames beside constant and ramp priors
  (``python -m labkit run depth-eval``)
- :mod:`labkit.depth.plots`    the study's figures

Submodules are imported lazily (torch is only needed by models, training and the study).
"""

from __future__ import annotations

from labkit.depth.align import (
    ALIGN_METHODS,
    Alignment,
    align_lsq_depth,
    align_lsq_disparity,
    align_median,
    align_study,
    temporal_average,
)
from labkit.depth.ensemble import NORMALISATIONS, Ensemble, combine, default_ensemble
from labkit.depth.metrics import depth_metrics, error_stats, grid_errors
from labkit.depth.models import (
    BUILTIN_MEMBERS,
    DepthModel,
    Preprocess,
    TorchDepthModel,
    WeightsUnavailableError,
    load_builtin,
)
from labkit.depth.sources import load_ensemble, load_model

__all__ = [
    "ALIGN_METHODS",
    "Alignment",
    "align_lsq_depth",
    "align_lsq_disparity",
    "align_median",
    "align_study",
    "temporal_average",
    "NORMALISATIONS",
    "Ensemble",
    "combine",
    "default_ensemble",
    "depth_metrics",
    "error_stats",
    "grid_errors",
    "BUILTIN_MEMBERS",
    "DepthModel",
    "Preprocess",
    "TorchDepthModel",
    "WeightsUnavailableError",
    "load_builtin",
    "load_model",
    "load_ensemble",
]
