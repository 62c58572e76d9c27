"""Hugging Face backend on tiny randomly initialised models saved by the tests (offline):
the same output as transformers, the output kind from the config, the cache, the opt-in
download and its errors, the spec string, an ensemble member, the study's path, pickling."""

from __future__ import annotations

import pickle
import shutil

import numpy as np
import pytest

torch = pytest.importorskip("torch")
transformers = pytest.importorskip("transformers")

from labkit.depth import hf  # noqa: E402
from labkit.depth.hf import HfDepthModel, hf_output_kind  # noqa: E402
from labkit.depth.models import DepthModel, WeightsUnavailableError  # noqa: E402
from labkit.errors import ConfigError  # noqa: E402

SNAPSHOT = "0123456789abcdef0123456789abcdef01234567"


@pytest.fixture(autouse=True)
def _threads():
    torch.set_num_threads(1)


def _tiny_dpt_config():
    return transformers.DPTConfig(
        hidden_size=32, num_hidden_layers=4, num_attention_heads=2, intermediate_size=32,
        image_size=32, patch_size=8, backbone_out_indices=(0, 1, 2, 3),
        neck_hidden_sizes=(8, 16, 32, 32), fusion_hidden_size=16, use_auxiliary_head=False,
    )


def _tiny_depth_anything_config(kind: str = "relative"):
    backbone = transformers.Dinov2Config(
        hidden_size=32, num_hidden_layers=4, num_attention_heads=2, mlp_ratio=1, image_size=28,
        patch_size=14, out_features=["stage1", "stage2", "stage3", "stage4"],
        reshape_hidden_states=False,
    )
    return transformers.DepthAnythingConfig(
        backbone_config=backbone, reassemble_hidden_size=32, neck_hidden_sizes=(8, 16, 32, 32),
        fusion_hidden_size=16, head_hidden_size=8, patch_size=14, depth_estimation_type=kind,
        max_depth=20,
    )


@pytest.fixture(scope="module")
def tiny_dpt(tmp_path_factory):
    """A 110 k-parameter DPT (32 px input) and its image processor, save_pretrained."""
    folder = tmp_path_factory.mktemp("hf") / "tiny-dpt"
    torch.manual_seed(0)
    transformers.DPTForDepthEstimation(_tiny_dpt_config()).save_pretrained(folder)
    transformers.DPTImageProcessor(
        size={"height": 32, "width": 32}, keep_aspect_ratio=False
    ).save_pretrained(folder)
    return folder


@pytest.fixture
def rgb(rng):
    img = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    img[10:30, 20:50] = (200, 40, 40)
    return img


def _direct(folder, rgb):
    """What transformers itself gives: processor, model, post-processing to the image size."""
    proc = transformers.AutoImageProcessor.from_pretrained(folder, local_files_only=True)
    net = transformers.AutoModelForDepthEstimation.from_pretrained(folder, local_files_only=True)
    with torch.inference_mode():
        out = net.eval()(**proc(images=rgb, return_tensors="pt"))
        d = proc.post_process_depth_estimation(out, target_sizes=[rgb.shape[:2]])
    return d[0]["predicted_depth"].numpy()


def _as_cache(folder, cache, repo_id):
    """``folder`` laid out as the Hugging Face hub cache holds ``repo_id`` (main)."""
    root = cache / ("models--" + repo_id.replace("/", "--"))
    shutil.copytree(folder, root / "snapshots" / SNAPSHOT)
    (root / "refs").mkdir()
    (root / "refs" / "main").write_text(SNAPSHOT)
    return root


def test_a_saved_dpt_predicts_what_transformers_does(tiny_dpt, rgb):
    m = HfDepthModel(tiny_dpt, threads=1)
    assert isinstance(m, DepthModel)
    assert m.output_kind == "relative_disparity" and m.name == "tiny-dpt"
    assert m.input_size == (32, 32) and m.mean == (0.5, 0.5, 0.5)
    out = m.predict(rgb)
    assert out.shape == rgb.shape[:2] and out.dtype == np.float32 and np.isfinite(out).all()
    assert np.ptp(out) > 0
    np.testing.assert_array_equal(out, m.predict(rgb))
    np.testing.assert_allclose(out, _direct(tiny_dpt, rgb), rtol=0, atol=1e-6)


def test_the_output_kind_comes_from_the_config_or_the_caller(tiny_dpt, tmp_path, rgb):
    assert hf_output_kind(_tiny_dpt_config()) == "relative_disparity"
    assert hf_output_kind(_tiny_depth_anything_config()) == "relative_disparity"
    assert hf_output_kind(_tiny_depth_anything_config("metric")) == "metric_depth"
    assert hf_output_kind(transformers.ZoeDepthConfig()) == "metric_depth"
    with pytest.raises(ConfigError, match="output_kind="):
        hf_output_kind(transformers.ViTConfig())
    assert HfDepthModel(tiny_dpt, output_kind="relative_depth").output_kind == "relative_depth"
    with pytest.raises(ConfigError, match="output_kind"):
        HfDepthModel(tiny_dpt, output_kind="metres")
    folder = tmp_path / "tiny-da-metric"  # a metric Depth Anything head predicts metres
    torch.manual_seed(0)
    transformers.DepthAnythingForDepthEstimation(
        _tiny_depth_anything_config("metric")).save_pretrained(folder)
    transformers.DPTImageProcessor(size={"height": 28, "width": 28}, keep_aspect_ratio=True,
                                   ensure_multiple_of=14).save_pretrained(folder)
    m = HfDepthModel(folder, threads=1)
    assert m.output_kind == "metric_depth" and m.keep_aspect and m.preprocess.multiple_of == 14
    out = m.predict(rgb)
    assert out.shape == rgb.shape[:2] and (out >= 0).all() and (out <= 20).all()


def test_a_model_id_loads_from_the_cache_offline(tiny_dpt, tmp_path, rgb, monkeypatch):
    monkeypatch.setattr(hf, "_download", _never_download)
    _as_cache(tiny_dpt, tmp_path, "labkit-test/tiny-dpt")
    m = HfDepthModel("labkit-test/tiny-dpt", cache_dir=tmp_path, threads=1)
    assert m.name == "labkit-test/tiny-dpt" and m.folder.name == SNAPSHOT
    np.testing.assert_array_equal(m.predict(rgb), HfDepthModel(tiny_dpt).predict(rgb))


def _never_download(*args):
    raise AssertionError("the test tried to download")


def test_a_missing_model_says_where_it_looked_and_how_to_fix_it(tmp_path, monkeypatch):
    monkeypatch.setattr(hf, "_download", _never_download)
    monkeypatch.delenv("LABKIT_ALLOW_DOWNLOAD", raising=False)
    with pytest.raises(WeightsUnavailableError) as exc:
        HfDepthModel("labkit-test/absent", cache_dir=tmp_path / "cache")
    msg = str(exc.value)
    for part in ("'labkit-test/absent'", str(tmp_path / "cache"), "allow_download=True",
                 "LABKIT_ALLOW_DOWNLOAD=1", "save_pretrained", "local_files_only"):
        assert part in msg
    with pytest.raises(ConfigError, match="config.json"):
        HfDepthModel(tmp_path)  # a folder that is no save_pretrained folder


@pytest.mark.parametrize("var", ["HF_HUB_OFFLINE", "LABKIT_OFFLINE"])
def test_an_opted_in_download_while_offline_fails_clearly(tmp_path, monkeypatch, var):
    monkeypatch.setattr(hf, "_download", _never_download)
    for v in ("HF_HUB_OFFLINE", "LABKIT_OFFLINE", "TRANSFORMERS_OFFLINE"):
        monkeypatch.delenv(v, raising=False)
    monkeypatch.setenv(var, "1")
    monkeypatch.setenv("LABKIT_ALLOW_DOWNLOAD", "1")  # the opt-in by environment
    with pytest.raises(WeightsUnavailableError, match=f"{var}=1 switches them off") as exc:
        HfDepthModel("labkit-test/absent", cache_dir=tmp_path)
    assert "labkit-test/absent" in str(exc.value) and str(tmp_path) in str(exc.value)


def test_an_opted_in_download_fills_the_cache_or_says_why_not(tiny_dpt, tmp_path, monkeypatch):
    for v in ("HF_HUB_OFFLINE", "LABKIT_OFFLINE", "TRANSFORMERS_OFFLINE",
              "LABKIT_ALLOW_DOWNLOAD"):
        monkeypatch.delenv(v, raising=False)
    calls = []

    def fake_download(source, cache, revision):  # the hub, simulated: no network
        calls.append((source, cache, revision))
        _as_cache(tiny_dpt, cache, source)

    monkeypatch.setattr(hf, "_download", fake_download)
    with pytest.raises(WeightsUnavailableError):  # no opt-in: nothing is fetched
        HfDepthModel("labkit-test/fetched", cache_dir=tmp_path)
    assert calls == []
    m = HfDepthModel("labkit-test/fetched", cache_dir=tmp_path, allow_download=True)
    assert calls == [("labkit-test/fetched", tmp_path, None)] and m.folder.name == SNAPSHOT

    def no_network(source, cache, revision):
        raise OSError("We couldn't connect to 'https://huggingface.co'")

    monkeypatch.setattr(hf, "_download", no_network)
    with pytest.raises(WeightsUnavailableError, match="downloading .*labkit-test/other.* failed"):
        HfDepthModel("labkit-test/other", cache_dir=tmp_path, allow_download=True)


def test_a_model_pickles_as_its_folder_to_the_same_predictions(tiny_dpt, tmp_path, rgb):
    _as_cache(tiny_dpt, tmp_path, "labkit-test/tiny-dpt")
    for m in (HfDepthModel(tiny_dpt, threads=1),
              HfDepthModel("labkit-test/tiny-dpt", cache_dir=tmp_path, name="dpt")):
        clone = pickle.loads(pickle.dumps(m))
        assert (clone.name, clone.source, clone.output_kind, clone.folder) == (
            m.name, m.source, m.output_kind, m.folder)
        np.testing.assert_array_equal(clone.predict(rgb), m.predict(rgb))


def test_the_spec_string_an_ensemble_and_the_study_path(tiny_dpt, rgb):
    from labkit.depth.sources import load_ensemble, load_model
    from labkit.depth.study import _ensemble, heldout_sequences, load_config

    m = load_model(f"hf:{tiny_dpt}", threads=1)
    assert isinstance(m, HfDepthModel)
    np.testing.assert_array_equal(m.predict(rgb), _direct(tiny_dpt, rgb))
    table = load_model({"spec": f"hf:{tiny_dpt}", "output_kind": "relative_depth", "name": "d"})
    assert (table.name, table.output_kind) == ("d", "relative_depth")
    ens = load_ensemble([f"hf:{tiny_dpt}", "builtin:dilated_cnn_128x96"], [1.0, 1.0], threads=1)
    assert ens.names == ["tiny-dpt", "dilated_cnn_128x96"]
    merged = ens.predict(rgb)
    assert merged.shape == rgb.shape[:2] and np.isfinite(merged).all()
    # the depth study's ensemble and its held-out-scene protocol, with the HF member
    cfg = load_config(True, 0, width=96, height=72, grid_step_px=8, n_frames=5,
                      members=[f"hf:{tiny_dpt}", "dilated_cnn_128x96"], weights=[5.0, 1.0])
    study_ens = _ensemble(cfg)
    assert [type(x).__name__ for x in study_ens.members] == ["HfDepthModel", "TorchDepthModel"]
    df = heldout_sequences(study_ens, cfg, n_scenes=1, seed=7000)
    assert len(df) == 1 and np.isfinite(df["avg_abs_err_pct"]).all()
