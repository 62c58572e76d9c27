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
from labkit.errors import ConfigError  # noqa: E402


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


def MiDaS_small(pretrained=True):
    """Stands in for MiDaS's entry point of that name (its published preprocessing)."""
    return _Tiny()


def Random(pretrained=True, width=4):
    """Randomly initialised: only its pickled weights make a copy predict the same."""
    return torch.nn.Sequential(torch.nn.Conv2d(3, width, 3, padding=1), torch.nn.ReLU(),
                               torch.nn.Conv2d(width, 1, 1))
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


def test_hub_blocks_an_entry_points_download_unless_allowed(hub_repo, tmp_path, monkeypatch):
    monkeypatch.delenv("LABKIT_ALLOW_DOWNLOAD", raising=False)
    with pytest.raises(WeightsUnavailableError, match="blocked the download"):
        load_hub_model(hub_repo, "NeedsDownload", Preprocess((64, 48)), "relative_disparity",
                       hub_dir=tmp_path / "c")
    assert torch.hub.download_url_to_file.__name__ == "download_url_to_file"  # restored


def _fake_github(calls, cache):
    """torch.hub.load with GitHub simulated: records the call and 'clones' into the cache."""
    real = torch.hub.load

    def load(repo, model, source="github", **kwargs):
        if source == "local":
            return real(repo, model, source="local", **kwargs)
        calls.append((repo, model, source, kwargs.get("trust_repo"), torch.hub.get_dir()))
        owner, name = repo.split("/")
        (cache / f"{owner}_{name}_main").mkdir(parents=True)
        (cache / f"{owner}_{name}_main" / "hubconf.py").write_text(textwrap.dedent(HUBCONF))
        return real(str(cache / f"{owner}_{name}_main"), model, source="local")

    return load


def test_hub_downloads_from_github_only_on_opt_in(tmp_path, monkeypatch):
    for v in ("LABKIT_ALLOW_DOWNLOAD", "LABKIT_OFFLINE"):
        monkeypatch.delenv(v, raising=False)
    cache, calls = tmp_path / "hub", []
    monkeypatch.setattr(torch.hub, "load", _fake_github(calls, cache))
    pre = Preprocess((64, 48))
    with pytest.raises(WeightsUnavailableError, match="allow_download=True"):
        load_hub_model("someone/TinyDepth", "TinyMiDaS", pre, "relative_disparity", hub_dir=cache)
    assert calls == []
    monkeypatch.setenv("LABKIT_ALLOW_DOWNLOAD", "1")
    m = load_hub_model("someone/TinyDepth", "TinyMiDaS", pre, "relative_disparity", hub_dir=cache)
    assert calls == [("someone/TinyDepth", "TinyMiDaS", "github", True, str(cache))]
    assert m.hub["folder"] == str(cache / "someone_TinyDepth_main")
    again = load_hub_model("someone/TinyDepth", "TinyMiDaS", pre, "relative_disparity",
                           hub_dir=cache)  # now in the cache: no second download
    assert len(calls) == 1 and again.name == "TinyMiDaS"


def test_hub_download_failures_and_offline_say_so(tmp_path, monkeypatch):
    from urllib.error import URLError

    def offline(*args, **kwargs):
        raise URLError("[Errno -3] Temporary failure in name resolution")

    monkeypatch.setattr(torch.hub, "load", offline)
    monkeypatch.delenv("LABKIT_OFFLINE", raising=False)
    args = ("someone/TinyDepth", "TinyMiDaS", Preprocess((64, 48)), "relative_disparity")
    with pytest.raises(WeightsUnavailableError, match="GitHub repository 'someone/TinyDepth' "
                       "could not be loaded .*name resolution"):
        load_hub_model(*args, hub_dir=tmp_path, allow_download=True)
    monkeypatch.setenv("LABKIT_OFFLINE", "1")
    with pytest.raises(WeightsUnavailableError, match="LABKIT_OFFLINE=1 switches them off"):
        load_hub_model(*args, hub_dir=tmp_path, allow_download=True)


def test_a_hub_model_pickles_as_its_folder_and_weights(hub_repo, rgb, tmp_path):
    import pickle

    torch.manual_seed(3)
    m = load_hub_model(hub_repo, "Random", Preprocess((64, 48)), "relative_depth",
                       hub_dir=tmp_path / "c", width=3)
    clone = pickle.loads(pickle.dumps(m))
    assert (clone.name, clone.output_kind, clone.hub) == (m.name, m.output_kind, m.hub)
    np.testing.assert_array_equal(clone.predict(rgb), m.predict(rgb))


def test_specs_name_every_source(hub_repo, rgb, tmp_path):
    from labkit.depth.ensemble import Ensemble
    from labkit.depth.hub import MIDAS_PRESETS
    from labkit.depth.sources import load_ensemble, load_model, parse_spec

    assert parse_spec("unet_s_256x192") == ("builtin", "unet_s_256x192", {})
    assert parse_spec("hub:intel-isl/MiDaS:v3:DPT_Large")[:2] == (
        "hub", "intel-isl/MiDaS:v3:DPT_Large")
    name = builtin_names()[-1]
    builtin = load_model(f"builtin:{name}", threads=1)
    np.testing.assert_array_equal(builtin.predict(rgb), load_model(name, threads=1).predict(rgb))
    onnx_path = export_onnx(builtin, tmp_path / "m.onnx", image_size=(160, 120))
    np.testing.assert_allclose(load_model(f"onnx:{onnx_path}", threads=1).predict(rgb),
                               builtin.predict(rgb), atol=1e-4, rtol=0)
    midas = load_model({"spec": f"hub:{hub_repo}:MiDaS_small", "hub_dir": str(tmp_path / "c")})
    assert (midas.preprocess, midas.output_kind) == MIDAS_PRESETS["MiDaS_small"]
    spec = {"spec": f"hub:{hub_repo}:Random", "output_kind": "relative_depth",
            "input_size": [64, 48], "args": {"width": 2}, "hub_dir": str(tmp_path / "c"),
            "weight": 2.0}
    ens = load_ensemble([spec, name], threads=1)
    assert isinstance(ens, Ensemble) and ens.weights == [2.0, 1.0]
    assert ens.names == ["Random", name] and ens.members[0].net[0].out_channels == 2
    assert ens.predict(rgb).shape == rgb.shape[:2]
    for bad, match in (
        ("nonsense", "no built-in member 'nonsense'"),
        ("hub:only_a_repo", "hub:REPO_OR_DIR:ENTRY"),
        ("tf:model", "forms are"),
        ({"spec": f"hub:{hub_repo}:Random", "output_kind": "relative_depth"}, "input_size"),
        ({"spec": name, "output_kind": "relative_depth"}, "not taken by builtin"),
        ({"output_kind": "relative_depth"}, "no spec"),
    ):
        with pytest.raises(ConfigError, match=match):
            load_model(bad)
    with pytest.raises(ConfigError, match="give them once"):
        load_ensemble([spec, name], [1.0, 1.0])
    with pytest.raises(ConfigError, match="2 members but 1 weights"):
        load_ensemble([name, name], [1.0])


def test_a_hub_member_in_the_study_ensemble(hub_repo, tmp_path):
    from labkit.depth.study import _ensemble, load_config

    member = {"spec": f"hub:{hub_repo}:TinyMiDaS", "output_kind": "relative_disparity",
              "input_size": [64, 48], "hub_dir": str(tmp_path / "c")}
    cfg = load_config(True, 0, members=[member, "resnet_lite_160x120"], weights=[5.0, 1.0])
    ens = _ensemble(cfg)
    assert ens.names == ["TinyMiDaS", "resnet_lite_160x120"] and ens.weights == [5.0, 1.0]
    assert [m.output_kind for m in ens.members] == ["relative_disparity", "relative_depth"]
