"""ONNX and torch.hub backends: same predictions as torch; offline hub loading and its errors."""

from __future__ import annotations

import textwrap

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from labkit.depth.hub import load_hub_model, resolve_hub_dir  # noqa: E402
from labkit.depth.models import (  # noqa: E402
    DepthModel,
    Preprocess,
    WeightsUnavailableError,
    builtin_names,
    load_builtin,
)
from labkit.depth.onnx import OnnxDepthModel, export_onnx  # noqa: E402


@pytest.fixture(autouse=True)
def _threads():
    torch.set_num_threads(1)


@pytest.fixture
def rgb(rng):
    img = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)
    img[40:80, 50:110] = (200, 30, 30)  # some structure
    return img


@pytest.mark.parametrize("name", builtin_names())
def test_onnx_export_matches_torch(name, rgb, tmp_path):
    model = load_builtin(name, threads=1)
    path = export_onnx(model, tmp_path / f"{name}.onnx", image_size=(160, 120))
    onnx_model = OnnxDepthModel(path, threads=1)  # preprocessing and kind from metadata
    assert isinstance(onnx_model, DepthModel)
    assert onnx_model.output_kind == model.output_kind
    assert onnx_model.preprocess == model.preprocess
    a, b = model.predict(rgb), onnx_model.predict(rgb)
    assert a.shape == b.shape == rgb.shape[:2]
    np.testing.assert_allclose(b, a, atol=1e-4, rtol=0)


def test_onnx_without_metadata_needs_parameters(tmp_path):
    import onnx

    model = load_builtin(builtin_names()[-1], threads=1)
    path = export_onnx(model, tmp_path / "m.onnx", image_size=(160, 120))
    proto = onnx.load(str(path))
    del proto.metadata_props[:]
    onnx.save(proto, str(path))
    with pytest.raises(Exception, match="preprocess="):
        OnnxDepthModel(path)
    m = OnnxDepthModel(path, Preprocess((128, 96), multiple_of=4), "relative_disparity")
    assert m.input_size == (128, 96) and m.keep_aspect is False


HUBCONF = '''
dependencies = ["torch"]
import torch


class _Tiny(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.conv = torch.nn.Conv2d(3, 1, 3, padding=1)
        torch.nn.init.constant_(self.conv.weight, 0.1)
        torch.nn.init.zeros_(self.conv.bias)

    def forward(self, x):
        return self.conv(x)[:, 0]  # (1, h, w) like MiDaS


def TinyMiDaS(pretrained=True):
    """A tiny relative-disparity net."""
    return _Tiny()


def NeedsDownload(pretrained=True):
    torch.hub.load_state_dict_from_url("http://127.0.0.1:9/nothing.pt")
    return _Tiny()
'''


@pytest.fixture
def hub_repo(tmp_path):
    repo = tmp_path / "tiny_hub"
    repo.mkdir()
    (repo / "hubconf.py").write_text(textwrap.dedent(HUBCONF))
    return repo


def test_hub_loads_from_a_local_repo(hub_repo, rgb, tmp_path):
    pre = Preprocess((64, 48), keep_aspect=True, multiple_of=16)
    m = load_hub_model(hub_repo, "TinyMiDaS", pre, "relative_disparity", hub_dir=tmp_path / "c")
    assert isinstance(m, DepthModel) and m.output_kind == "relative_disparity"
    out = m.predict(rgb)
    assert out.shape == (120, 160) and out.dtype == np.float32 and np.isfinite(out).all()


def test_hub_finds_the_cache_by_repo_name(hub_repo, tmp_path):
    cache = tmp_path / "hubcache"
    cache.mkdir()
    hub_repo.rename(cache / "someone_TinyDepth_main")
    assert resolve_hub_dir("someone/TinyDepth", cache) == cache / "someone_TinyDepth_main"
    m = load_hub_model(
        "someone/TinyDepth", "TinyMiDaS", Preprocess((64, 48)), "relative_disparity", hub_dir=cache
    )
    assert m.name == "TinyMiDaS"


def test_hub_fails_clearly_when_nothing_is_local(tmp_path):
    with pytest.raises(WeightsUnavailableError) as exc:
        load_hub_model(
            "intel-isl/MiDaS",
            "MiDaS_small",
            Preprocess((256, 256)),
            "relative_disparity",
            hub_dir=tmp_path / "empty",
        )
    msg = str(exc.value)
    assert "cannot be downloaded" in msg and "hubconf.py" in msg and "TORCH_HOME" in msg


def test_hub_fails_clearly_when_the_entry_point_downloads(hub_repo, tmp_path):
    with pytest.raises(WeightsUnavailableError, match="not local"):
        load_hub_model(
            hub_repo,
            "NeedsDownload",
            Preprocess((64, 48)),
            "relative_disparity",
            hub_dir=tmp_path / "c",
        )


def test_missing_builtin_weights_say_how_to_train(tmp_path):
    with pytest.raises(WeightsUnavailableError, match="train-depth --member"):
        load_builtin("unet_s_256x192", model_dir=tmp_path)
