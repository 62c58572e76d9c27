"""Fine-tuning a member on a recording: a split in time, a model folder that loads back."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("torch")

from labkit.depth.finetune import finetune, time_split  # noqa: E402
from labkit.errors import ConfigError  # noqa: E402


def test_the_held_out_frames_are_the_last_ones_after_a_gap():
    train, held = time_split(200)
    assert (train[0], train[-1]) == (0, 149) and (held[0], held[-1]) == (175, 199)
    assert held[0] - train[-1] - 1 == 25  # no held-out frame neighbours a training frame
    with pytest.raises(ConfigError, match="training needs 8 frames"):
        time_split(10)  # 2 held out, 2 left out, 6 to train


def test_a_fine_tune_writes_weights_that_load_back_with_its_card(tmp_path):
    from labkit.depth.models import load_builtin
    from labkit.depth.train import evaluate
    from labkit.sequences import open_sequence
    from tests.conftest import require_dataset

    src = require_dataset("shelf_bin")
    member = "dilated_cnn_128x96"  # the smallest member: a short, real run
    card = finetune(src, tmp_path / "model", member=member, steps=8, verbose=False)
    saved = json.loads((tmp_path / "model" / f"{member}.json").read_text())
    assert saved == json.loads(json.dumps(card))
    assert saved["training_sources"] == [str(src.resolve())]
    assert saved["split"] == {"frames": 50, "train": [0, 35], "heldout": [43, 49],
                              "gap_frames": 7}
    before, after = saved["heldout_before"]["abs_rel"], saved["heldout_after"]["abs_rel"]
    assert before != after  # the weights moved
    # the folder is a model folder: load_builtin(model_dir=...) verifies the card's SHA-256
    # and the loaded model gives the card's held-out numbers
    model = load_builtin(member, model_dir=tmp_path / "model")
    frames = list(open_sequence(src))[43:]
    held = {"rgb": np.stack([f.rgb for f in frames]), "depth": np.stack([f.depth for f in frames])}
    assert evaluate(model, held)["abs_rel"] == pytest.approx(after, rel=1e-6)
    # what the notebook shows: the card as metrics, a table, targets and a held-out frame
    from labkit.depth.finetune import card_metrics, card_table, card_targets, heldout_figure

    m = card_metrics(saved)
    assert m["finetune_abs_rel_drop_pct"] == pytest.approx(100 * (1 - after / before))
    assert m["finetune_frames_train"] == 36 and m["finetune_frames_heldout"] == 7
    table = card_table(saved)
    assert table["abs_rel"].iloc[:2].tolist() == [before, after]
    assert table["abs_rel_vs_before_pct"].iloc[0] == 0.0
    assert set(card_targets(saved).index) == {"finetune_abs_rel_drop_pct >= 30",
                                              "finetune_abs_rel_gain_vs_ramp > 0"}
    png = heldout_figure(saved, tmp_path / "model", tmp_path / "heldout.png")
    assert png.stat().st_size > 10_000
    # every other frame: the split is of the frames kept, and the figure opens them alike
    strided = finetune(src, tmp_path / "half", member=member, steps=1, stride=2, verbose=False)
    assert strided["stride"] == 2 and strided["split"]["frames"] == 25
    assert heldout_figure(strided, tmp_path / "half", tmp_path / "half.png").is_file()
    with pytest.raises(ConfigError, match="stride=0"):
        finetune(src, tmp_path / "none", member=member, steps=1, stride=0, verbose=False)
