"""train-depth: the loss, the training frames, and a short training run end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from labkit.depth.models import load_builtin  # noqa: E402
from labkit.depth.train import render_dataset, ssi_loss, train_member  # noqa: E402
from labkit.errors import ConfigError  # noqa: E402


def _tiny_config(seed: int, steps: int, **extra) -> dict:
    """A train-depth config for a few fp32 steps on 64x48 vignettes of ``seed`` (plain SSI:
    object_weight 1; the keys it lacks come from experiments/train_depth.toml)."""
    return {
        "render_width": 64, "render_height": 48, "data_seed": seed, "n_rooms": 0,
        "views_per_room": 0, "heldout_seed": seed, "heldout_rooms": 0, "heldout_views": 0,
        "steps": steps, "batch_size": 2, "lr": 2e-3, "weight_decay": 1e-4, "grad_weight": 0.5,
        "grad_scales": 2, "threads": 1, "seed": 0, "quick": True, "precision": "fp32",
        "object_weight": 1.0, **extra,
    }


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
        "log_every": 10, "quick": True, "precision": "fp32", "object_weight": 1.0,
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


def test_training_precision_names_the_options():
    from labkit.depth.train import PRECISIONS, training_precision

    assert training_precision("fp32") == "fp32"
    native = bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    assert training_precision("bf16") == ("bf16" if native else "fp32")
    assert set(PRECISIONS) == {"fp32", "bf16"}
    with pytest.raises(ConfigError, match="precision='fp16'"):
        training_precision("fp16")


def test_a_diverging_training_stops_with_an_error(tmp_path, monkeypatch):
    """A non-finite loss (as oneDNN's bf16 channels-last dilated backward gives) must stop
    the run and name the fix, not write NaN weights."""
    import labkit.depth.train as tr

    data = render_dataset(0, 0, seed=9400, split="test", size=(64, 48), cache_dir=None,
                          n_vignettes=2, vignette_views=1)
    config = _tiny_config(9400, steps=5)
    monkeypatch.setattr(tr, "ssi_loss", lambda pred, *a: pred.mean() * float("nan"))
    with pytest.raises(ConfigError, match="diverged at step 1.*precision=fp32"):
        tr.train_member("dilated_cnn_128x96", config, tmp_path, data, data, verbose=False)
    assert not (tmp_path / "dilated_cnn_128x96.pt").exists()


@pytest.mark.parametrize("arch", ["unet_s", "resnet_lite", "dilated_cnn"])
def test_coordinate_channels_feed_the_first_layer(arch):
    """With ``coords=True`` the net sees two more input channels, the pixel column and row
    in [-1, 1]: a constant image then gives a row-dependent output even far from the
    borders (plain convolutions see rows only through padding)."""
    from labkit.depth.models import build_net

    torch.manual_seed(0)
    net = build_net(arch, coords=True).eval()
    first = next(m for m in net.modules() if isinstance(m, torch.nn.Conv2d))
    assert first.in_channels == 5
    x = torch.zeros(1, 3, 96, 128)
    with torch.no_grad():
        y = net(x)[0, 0]
    assert y.shape == (96, 128)
    col = y[24:72, 64]  # a central column, away from the padding
    assert float(col.max() - col.min()) > 1e-4
    torch.manual_seed(0)
    plain = build_net(arch).eval()
    with torch.no_grad():
        yp = plain(x)[0, 0]
    assert float(yp[40:56, 56:72].std()) < 1e-6  # no positional signal without coords


def test_level_vignette_views_are_study_like():
    """Level views: nearly level, nearly square to the far wall, never nearer than 0.6 m."""
    from labkit.depth.train import level_vignette_pose
    from labkit.sim import random_vignette

    for seed in range(8):
        scene = random_vignette(9500 + seed, "train")
        rng = np.random.default_rng(seed)
        T = level_vignette_pose(scene, rng)
        z = T[:3, 2]  # optical axis in the world
        assert abs(np.degrees(np.arcsin(z[2]))) <= np.degrees(0.06) + 1e-9  # pitch
        assert abs(np.degrees(np.arctan2(z[0], z[1]))) <= np.degrees(0.1) + 1e-9  # yaw
        start = scene.meta["T_world_cam_start"][:3, 3]
        moved = T[1, 3] - start[1]
        assert 0 <= moved <= max(0.0, scene.meta["far_wall_distance_m"] - 0.6) + 1e-9
        assert np.allclose(T[[0, 2], 3], start[[0, 2]])  # same height, straight ahead
    d = render_dataset(0, 0, seed=9600, split="test", size=(64, 48), cache_dir=None,
                       n_vignettes=2, vignette_views=1, vignette_pose_kind="level")
    assert d["room"].tolist() == [-9601, -9602] and d["rgb"].shape == (2, 48, 64, 3)
    with pytest.raises(ConfigError, match="vignette_pose_kind='tilted'"):
        render_dataset(0, 0, seed=1, size=(64, 48), cache_dir=None, n_vignettes=1,
                       vignette_pose_kind="tilted")


def test_pixel_weights_of_the_loss():
    """Uniform weights change nothing; an error confined to up-weighted pixels costs more."""
    g = torch.Generator().manual_seed(1)
    t = torch.rand(2, 24, 32, generator=g) + 0.5
    mask = torch.ones_like(t, dtype=torch.bool)
    obj = torch.zeros_like(mask)
    obj[:, 8:16, 10:20] = True
    p = t.clone()
    p[obj] = p[obj] * 0.5  # wrong on the "object" only
    plain = float(ssi_loss(p, t, mask, grad_weight=0.0))
    same = float(ssi_loss(p, t, mask, grad_weight=0.0, weight=torch.full_like(t, 3.0)))
    assert same == pytest.approx(plain, rel=1e-5)
    heavy = float(ssi_loss(p, t, mask, grad_weight=0.0, weight=1.0 + 3.0 * obj.float()))
    assert heavy > 1.5 * plain


def test_planar_pixel_weights_of_the_gradient_term():
    """Unit gradient weights change nothing; bumps on a up-weighted wall cost that much more
    in the gradient term, bumps elsewhere do not; a weight <= 0 fails naming the key."""
    g = torch.Generator().manual_seed(2)
    t = 1.0 + torch.linspace(0, 1, 32).expand(2, 24, 32).clone()  # a smooth target
    mask = torch.ones_like(t, dtype=torch.bool)
    wall = torch.zeros_like(t)
    wall[:, :12] = 1.0  # the top half is "wall"
    bumps = 0.05 * torch.randn(2, 24, 32, generator=g)
    for where, factor in ((wall, 3.0), (1.0 - wall, 1.0)):
        p = t + bumps * where
        only_grad = [
            float(ssi_loss(p, t, mask, 1.0, 1, None, gw) - ssi_loss(p, t, mask, 0.0, 1, None, gw))
            for gw in (None, torch.ones_like(t), 1.0 + 2.0 * wall)
        ]
        assert only_grad[1] == pytest.approx(only_grad[0], rel=1e-6)
        # a pixel pair on the wall's edge weighs 2: the ratio is a little off 3 (or 1)
        assert only_grad[2] / only_grad[0] == pytest.approx(factor, rel=0.1)
    data = render_dataset(0, 0, seed=9700, split="test", size=(64, 48), cache_dir=None,
                          n_vignettes=2, vignette_views=1)
    with pytest.raises(ConfigError, match="planar_grad_weight=0.0"):
        train_member("dilated_cnn_128x96", _tiny_config(9700, 2, planar_grad_weight=0.0),
                     None, data, data, verbose=False)


def test_training_frames_carry_object_regions():
    from labkit.depth.train import _object_mask
    from labkit.sim import REGIONS

    d = render_dataset(0, 0, seed=9600, split="test", size=(64, 48), cache_dir=None,
                       n_vignettes=3, vignette_views=1)
    assert d["region"].shape == (3, 48, 64) and d["region"].dtype == np.int8
    names = {REGIONS[i] for i in np.unique(d["region"]) if i >= 0}
    assert {"wall", "floor"} <= names
    obj = _object_mask(d["region"])
    assert 0.0 < obj.mean() < 0.9
    wall = d["region"] == REGIONS.index("wall")
    assert not (obj & wall).any() and not obj[d["region"] < 0].any()


def test_object_weight_and_device_options_fail_clearly(tmp_path):
    from labkit.depth.train import training_device

    assert training_device("cpu") == "cpu"
    assert training_device("auto") == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(ConfigError, match="device='tpu'"):
        training_device("tpu")
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="no CUDA GPU.*device=cpu"):
            training_device("cuda")
    data = render_dataset(0, 0, seed=9400, split="test", size=(64, 48), cache_dir=None,
                          n_vignettes=2, vignette_views=1)
    config = _tiny_config(9400, steps=3, object_weight=0.0)
    with pytest.raises(ConfigError, match="object_weight=0.0"):
        train_member("dilated_cnn_128x96", config, tmp_path, data, data, verbose=False)
    card = train_member("dilated_cnn_128x96", {**config, "object_weight": 4.0}, tmp_path, data,
                        data, verbose=False)
    assert card["object_weight"] == 4.0 and "4.0x" in card["loss"]
    assert card["device"] == "cpu"


def test_training_is_reproducible_per_seed(tmp_path):
    """The same config and seed give the same weights bit for bit; another seed does not."""
    data = render_dataset(0, 0, seed=9700, split="test", size=(64, 48), cache_dir=None,
                          n_vignettes=3, vignette_views=1)
    config = _tiny_config(9700, steps=4, object_weight=3.0)
    states = []
    for run, seed in (("a", 0), ("b", 0), ("c", 1)):
        train_member("dilated_cnn_128x96", {**config, "seed": seed}, tmp_path / run, data,
                     data, verbose=False)
        blob = torch.load(tmp_path / run / "dilated_cnn_128x96.pt", weights_only=True)
        states.append(blob["state_dict"])
    assert all(torch.equal(states[0][k], states[1][k]) for k in states[0])
    assert not all(torch.equal(states[0][k], states[2][k]) for k in states[0])


def test_illumination_augmentation_is_a_smooth_brightness_factor(tmp_path):
    """The field multiplies the [0, 1] image by a factor within 1 +- amplitude, the same in
    every channel and smooth across the image; 0 leaves training unchanged; out of range
    fails naming the key."""
    from labkit.depth.models import IMAGENET_MEAN, IMAGENET_STD
    from labkit.depth.train import _illumination_field

    mean = torch.tensor(IMAGENET_MEAN)[None, :, None, None]
    std = torch.tensor(IMAGENET_STD)[None, :, None, None]
    img = torch.rand(4, 3, 48, 64, generator=torch.Generator().manual_seed(0)) * 0.8 + 0.1
    x = (img - mean) / std
    y = _illumination_field(x, np.random.default_rng(0), 0.3, mean / std)
    factor = (y * std + mean) / img  # back in image space
    assert torch.allclose(factor[:, 0], factor[:, 1], atol=1e-4)
    assert torch.allclose(factor[:, 0], factor[:, 2], atol=1e-4)
    assert factor.min() >= 0.7 - 1e-4 and factor.max() <= 1.3 + 1e-4
    assert (factor.amax((1, 2, 3)) - factor.amin((1, 2, 3))).max() > 0.02  # not constant
    # smooth: neighbouring pixels differ by far less than the field's range
    assert (factor[..., 1:] - factor[..., :-1]).abs().max() < 0.05
    data = render_dataset(0, 0, seed=9700, split="test", size=(64, 48), cache_dir=None,
                          n_vignettes=3, vignette_views=1)
    config = _tiny_config(9700, steps=3)
    with pytest.raises(ConfigError, match="illumination_aug=1.5"):
        train_member("dilated_cnn_128x96", {**config, "illumination_aug": 1.5}, tmp_path / "x",
                     data, data, verbose=False)
    states = {}
    for run, amp in (("off", None), ("zero", 0.0), ("on", 0.3)):
        extra = {} if amp is None else {"illumination_aug": amp}
        card = train_member("dilated_cnn_128x96", {**config, **extra}, tmp_path / run, data,
                            data, verbose=False)
        assert card["illumination_aug"] == (amp or 0.0)
        blob = torch.load(tmp_path / run / "dilated_cnn_128x96.pt", weights_only=True)
        states[run] = blob["state_dict"]
    same = [torch.equal(states["off"][k], states["zero"][k]) for k in states["off"]]
    assert all(same)  # 0 draws no random numbers: older configs train bit-identically
    assert not all(torch.equal(states["off"][k], states["on"][k]) for k in states["off"])
    assert "illumination" in card["augmentation"]


def test_training_frames_can_use_the_study_camera():
    """camera="D415" renders the same poses through the study camera's narrower lens: the
    same depth on the optical axis, a different image; an unknown camera fails clearly."""
    kw = dict(split="test", size=(64, 48), cache_dir=None, n_vignettes=4, vignette_views=2)
    wide = render_dataset(0, 0, seed=9800, **kw)
    narrow = render_dataset(0, 0, seed=9800, camera="D415", **kw)
    assert narrow["rgb"].shape == wide["rgb"].shape
    assert not np.array_equal(narrow["rgb"], wide["rgb"])
    centre = np.s_[:, 23:25, 31:33]
    a, b = np.median(wide["depth"][centre], (1, 2)), np.median(narrow["depth"][centre], (1, 2))
    assert np.mean(np.abs(a - b) / a < 0.05) >= 0.75  # same poses, same axis
    with pytest.raises(ConfigError, match="camera='D455'"):
        render_dataset(0, 0, seed=9800, camera="D455", **kw)


def test_the_toml_is_the_one_source_of_defaults(tmp_path):
    """Keys a config lacks take experiments/train_depth.toml's values (threads 1 there),
    and train.py reads no default of its own."""
    import inspect

    import labkit.depth.train as tr
    from labkit.config import load_config

    defaults = tr.default_config()
    assert defaults == load_config("train-depth")
    assert defaults["threads"] == 1
    assert tr.with_defaults({"threads": 2})["threads"] == 2
    assert "config.get(" not in inspect.getsource(tr)
    data = render_dataset(0, 0, seed=9400, split="test", size=(64, 48), cache_dir=None,
                          n_vignettes=2, vignette_views=1)
    config = _tiny_config(9400, steps=1)
    del config["threads"]
    card = train_member("dilated_cnn_128x96", config, tmp_path, data, data, verbose=False)
    assert card["threads"] == defaults["threads"]
    assert card["training_data"]["vignette_views"] == defaults["vignette_views"]
    assert card["heldout"]["vignette_views"] == defaults["heldout_vignette_views"]


def test_degradations_change_the_images_seeded_and_only_where_drawn():
    from labkit.depth.train_data import default_config, degrade

    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (6, 24, 32, 3), dtype=np.uint8)
    off = default_config()
    assert degrade(rgb, off, 0) is rgb  # degrade_p = 0: the shipped training
    on = {**off, "degrade_p": 1.0}
    a, b = degrade(rgb, on, 0), degrade(rgb, on, 0)
    np.testing.assert_array_equal(a, b)
    assert all(np.abs(a[i].astype(int) - rgb[i]).mean() > 2 for i in range(6))
    half = degrade(rgb, {**off, "degrade_p": 0.5}, 1)
    same = [np.array_equal(half[i], rgb[i]) for i in range(6)]
    assert any(same) and not all(same)
