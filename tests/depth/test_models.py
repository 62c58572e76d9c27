"""The shipped weights: load, declare their preprocessing, and beat a constant-depth baseline.

Margin: on held-out simulated rooms (``random_room(split="test")``, seeds never used for
training or for the model cards' held-out numbers), each member's abs_rel after per-image
least-squares alignment must be at most 0.8 x the abs_rel of the best constant depth.
"""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from labkit.depth.ensemble import default_ensemble  # noqa: E402
from labkit.depth.models import (  # noqa: E402
    BUILTIN_MEMBERS,
    DepthModel,
    load_builtin,
    model_card,
    weights_path,
)
from labkit.depth.train import evaluate, render_dataset  # noqa: E402

MARGIN = 0.8  # member abs_rel <= MARGIN * constant-baseline abs_rel


@pytest.fixture(scope="module")
def heldout():
    torch.set_num_threads(1)
    return render_dataset(3, 2, seed=7000, split="test", size=(160, 120), cache_dir=None)


@pytest.mark.parametrize("name", list(BUILTIN_MEMBERS))
def test_shipped_weights_load_and_have_a_card(name):
    path = weights_path(name)
    assert path.is_file(), f"{path} missing: python -m labkit train-depth --member {name}"
    assert path.stat().st_size <= 10 * 2**20, f"{path} is over 10 MB"
    m = load_builtin(name, threads=1)
    assert isinstance(m, DepthModel)
    assert m.output_kind == BUILTIN_MEMBERS[name]["output_kind"]
    assert m.input_size == tuple(BUILTIN_MEMBERS[name]["preprocess"]["input_size"])
    assert len(m.mean) == 3 and len(m.std) == 3 and m.keep_aspect is False
    card = model_card(name)
    for key in ("training_data", "steps", "loss_curve", "heldout", "train_time_s", "n_params"):
        assert key in card, f"model card of {name} lacks {key!r}"
    assert card["n_params"] == m.n_params()
    # train-depth rebuilds what is shipped: the same architecture as BUILTIN_MEMBERS
    assert card["arch_kwargs"] == BUILTIN_MEMBERS[name]["arch_kwargs"], (
        f"{name}: shipped {card['arch_kwargs']}, BUILTIN_MEMBERS {BUILTIN_MEMBERS[name]}"
    )
    assert card["quick"] is False, f"{name}: the shipped weights come from a QUICK run"
    rgb = np.zeros((50, 70, 3), np.uint8)
    out = m.predict(rgb)
    assert out.shape == (50, 70) and out.dtype == np.float32


@pytest.mark.parametrize("name", list(BUILTIN_MEMBERS))
def test_shipped_weights_beat_constant_depth(name, heldout):
    m = load_builtin(name, threads=1)
    res = evaluate(m, heldout)
    assert res["abs_rel"] <= MARGIN * res["baseline_abs_rel"], res
    assert res["delta1"] > res["baseline_delta1"], res


def test_default_ensemble_weights_by_role():
    ens = default_ensemble(threads=1)
    assert ens.weights == [5.0, 1.0, 1.0]
    assert [m.name for m in ens.members] == list(BUILTIN_MEMBERS)  # midas_like role first
    ens2 = default_ensemble(weights={"secondary_b": 0.0, "midas_like": 3.0}, threads=1)
    assert ens2.weights == [3.0, 1.0, 0.0]


@pytest.mark.parametrize("name", list(BUILTIN_MEMBERS))
def test_shipped_cards_record_the_weights_sha256(name):
    from labkit.depth.models import weights_sha256

    assert model_card(name)["weights_sha256"] == weights_sha256(weights_path(name))


def _copy_member(name, folder, card_edit=None):
    import json
    import shutil

    folder.mkdir(exist_ok=True)
    shutil.copy(weights_path(name), folder / f"{name}.pt")
    card = model_card(name)
    if card_edit is not None:
        card_edit(card)
    (folder / f"{name}.json").write_text(json.dumps(card))
    return folder / f"{name}.pt"


def test_flipped_weight_bytes_are_refused(tmp_path):
    from labkit.errors import DataFormatError

    name = "dilated_cnn_128x96"
    pt = _copy_member(name, tmp_path)
    data = bytearray(pt.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 4096] = bytes(b ^ 0xFF for b in data[mid : mid + 4096])
    pt.write_bytes(bytes(data))
    with pytest.raises(DataFormatError, match=r"dilated_cnn_128x96\.pt.*train-depth") as info:
        load_builtin(name, model_dir=tmp_path, threads=1)
    assert "restore the file" in str(info.value)


def test_card_without_sha256_loads_with_a_warning(tmp_path):
    from labkit.errors import LabkitWarning

    name = "dilated_cnn_128x96"
    _copy_member(name, tmp_path, lambda c: c.pop("weights_sha256"))
    with pytest.warns(LabkitWarning, match="no weights_sha256"):
        m = load_builtin(name, model_dir=tmp_path, threads=1)
    assert m.predict(np.zeros((24, 32, 3), np.uint8)).shape == (24, 32)


def test_garbled_card_is_a_data_format_error(tmp_path):
    from labkit.errors import DataFormatError

    name = "dilated_cnn_128x96"
    _copy_member(name, tmp_path)
    (tmp_path / f"{name}.json").write_bytes(b'{"name": "x", "weights_sha\xff')
    with pytest.raises(DataFormatError, match="not valid JSON"):
        model_card(name, tmp_path)
    (tmp_path / f"{name}.json").write_text('{"weights_sha256": 12}')
    with pytest.raises(DataFormatError, match="weights_sha256"):
        load_builtin(name, model_dir=tmp_path, threads=1)
