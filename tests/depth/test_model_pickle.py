"""A built-in depth member travels to a worker process as its config and weights (#18: the
depth study's held-out scenes run on the process pool)."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

pytest.importorskip("torch")

from labkit.depth.models import builtin_names, load_builtin  # noqa: E402


def test_a_builtin_member_pickles_to_the_same_predictions():
    name = builtin_names()[0]
    model = load_builtin(name, threads=1)
    clone = pickle.loads(pickle.dumps(model))
    assert clone.name == model.name and clone.output_kind == model.output_kind
    rgb = np.random.default_rng(0).integers(0, 256, (96, 128, 3), dtype=np.uint8)
    np.testing.assert_array_equal(clone.predict(rgb), model.predict(rgb))


def test_a_model_without_a_member_config_says_it_cannot_travel():
    import torch

    from labkit.depth.models import Preprocess, TorchDepthModel

    net = torch.nn.Conv2d(3, 1, 1)
    model = TorchDepthModel(net, Preprocess((64, 48)), "relative_depth", name="bare")
    with pytest.raises(TypeError, match="bare.*model_from_config"):
        pickle.dumps(model)
