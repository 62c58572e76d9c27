"""train-depth: the loss, the training frames, and a short training run end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from labkit.depth.models import load_builtin  # noqa: E402
from labkit.depth.train import render_dataset, ssi_loss, train_member  # noqa: E402
from labkit.errors import ConfigError  # noqa: E402


def test_ssi_loss_is_invariant_to_positive_scale_and_shift_only():
    g = torch.Generator().manual_seed(0)
    t = torch.rand(2, 24, 32, generator=g) + 0.5
    mask = torch.ones_like(t, dtype=torch.bool)
    assert float(ssi_loss(3.0 * t + 7.0, t, mask)) < 1e-6
    # a flipped prediction is maximally wrong: the data term is 2 (1 - corr) = 4
    assert float(ssi_loss(-t, t, mask, grad_weight=0.0)) == pytest.approx(4.0, rel=1e-4)
    # invalid target pixels do not count
    bad = t.clone()
    bad[:, :5] = 100.0
    m = mask.clone()
    m[:, :5] = False
    assert float(ssi_loss(t, bad, m)) < 1e-6
    assert float(ssi_loss(t, bad, mask)) > 0.1


def test_render_dataset_mixes_rooms_and_vignettes():
    d = render_dataset(1, 2, seed=9100, split="test", size=(64, 48), cache_dir=None,
                       n_vignettes=2, vignette_views=1)
    assert d["rgb"].shape == (4, 48, 64, 3) and d["rgb"].dtype == np.uint8
    assert d["depth"].shape == (4, 48, 64) and d["depth"].dtype == np.float32
    assert d["room"].tolist() == [9100, 9100, -9101, -9102]
    assert (d["depth"] > 0).mean() > 0.95 and d["depth"].max() < 12.0
    again = render_dataset(0, 0, seed=9100, split="test", size=(64, 48), cache_dir=None,
                           n_vignettes=2, vignette_views=1)
    assert np.array_equal(again["depth"], d["depth"][2:])  # deterministic per seed


def test_short_training_run_writes_loadable_weights_and_a_card(tmp_path):
    train = render_dataset(2, 2, seed=9200, split="train", size=(128, 96), cache_dir=None,
                           n_vignettes=4, vignette_views=1)
    held = render_dataset(0, 0, seed=9300, split="test", size=(128, 96), cache_dir=None,
                          n_vignettes=2, vignette_views=1)
    config = {
        "render_width": 128, "render_height": 96, "data_seed": 9200, "n_rooms": 2,
        "views_per_room": 2, "n_vignettes": 4, "vignette_views": 1, "heldout_seed": 9300,
        "heldout_rooms": 0, "heldout_views": 0, "heldout_vignettes": 2,
        "heldout_vignette_views": 1, "steps": 40, "batch_size": 4, "lr": 2e-3,
        "weight_decay": 1e-4, "grad_weight": 0.5, "grad_scales": 3, "threads": 1, "seed": 0,
        "log_every": 10, "quick": True,
    }
    card = train_member("dilated_cnn_128x96", config, tmp_path, train, held, verbose=False)
    curve = np.array(card["loss_curve"])
    assert curve[:, 0].tolist() == [10, 20, 30, 40]
    assert curve[-1, 1] < curve[0, 1]  # it learns
    on_disk = json.loads((tmp_path / "dilated_cnn_128x96.json").read_text())
    assert on_disk["steps"] == 40 and on_disk["training_data"]["n_frames"] == 8
    assert set(on_disk["heldout"]["by_kind"]) == {"vignettes"}
    m = load_builtin("dilated_cnn_128x96", tmp_path, threads=1)
    out = m.predict(held["rgb"][0])
    assert out.shape == (96, 128) and np.isfinite(out).all()
    with pytest.raises(ConfigError, match="--member"):
        train_member("no_such_member", config, tmp_path, train, held, verbose=False)
