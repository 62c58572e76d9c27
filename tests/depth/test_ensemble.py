"""merged-depth normalisation and weighting, on synthetic member outputs; the inference
thread count (:func:`labkit.depth.ensemble.inference_threads`)."""

from __future__ import annotations

import os

import numpy as np
import pytest

from labkit.depth.ensemble import (
    NORMALISATIONS,
    Ensemble,
    apply_inference_threads,
    combine,
    default_ensemble,
    inference_threads,
    normalise_member,
)
from labkit.depth.models import DepthModel, Preprocess
from labkit.errors import ConfigError
from labkit.parallel import available_cores


@pytest.fixture
def depth():
    return np.linspace(1.0, 5.0, 48, dtype=np.float32).reshape(6, 8)


def test_merged_depth_minmax_flip_and_rescale(depth):
    d = normalise_member(depth, "relative_depth", "merged_depth", common_max_m=10.0)
    assert d.min() == pytest.approx(0.0) and d.max() == pytest.approx(10.0)
    disp = 1.0 / depth
    f = normalise_member(disp, "relative_disparity", "merged_depth", common_max_m=10.0)
    # flipped linearly, not inverted: nearest pixel -> 0, farthest -> 10
    assert f[0, 0] == pytest.approx(0.0) and f[-1, -1] == pytest.approx(10.0, abs=1e-5)
    lin = (disp.max() - disp) / (disp.max() - disp.min()) * 10
    np.testing.assert_allclose(f, lin, rtol=1e-5, atol=1e-5)


def test_weights_5_1_1(depth):
    a = depth
    b = 2 * depth + 3  # same after min-max
    c = depth[::-1].copy()  # disagreeing member
    out = combine([a, b, c], ["relative_depth"] * 3, [5, 1, 1], "merged_depth", 7.0)
    na = normalise_member(a, "relative_depth", common_max_m=7.0)
    nc = normalise_member(c, "relative_depth", common_max_m=7.0)
    np.testing.assert_allclose(out, (6 * na + nc) / 7, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("method", NORMALISATIONS)
def test_every_normalisation_orders_depth_consistently(depth, method):
    out = combine(
        [1.0 / depth, depth * 3.0, 1.0 / depth],
        ["relative_disparity", "relative_depth", "relative_disparity"],
        [5, 1, 1],
        method,
    )
    assert np.all(np.diff(out.ravel()) > 0), method
    # a linear flip of disparity is not linear in depth: monotone, but bent
    assert np.corrcoef(out.ravel(), depth.ravel())[0, 1] > 0.9


def test_lsq_to_anchor_fits_members_to_the_heaviest(depth):
    anchor = depth
    other = np.sqrt(depth)  # a bent member
    out = combine([anchor, other], ["relative_depth"] * 2, [5, 1], "lsq_to_anchor", 10.0)
    ref = normalise_member(anchor, "relative_depth", common_max_m=10.0)
    assert (
        np.abs(out - ref).max()
        < np.abs(
            combine([anchor, other], ["relative_depth"] * 2, [5, 1], "merged_depth", 10.0) - ref
        ).max()
    )


class _Fake:
    def __init__(self, name, kind, fn):
        self.name, self.output_kind, self.fn = name, kind, fn
        self.preprocess = Preprocess((32, 24))

    def predict(self, rgb):
        return self.fn(rgb[..., 0].astype(np.float32) + 1.0)


def test_ensemble_object_and_errors():
    rgb = np.tile(np.arange(8, dtype=np.uint8)[None, :, None], (6, 1, 3))
    m1 = _Fake("a", "relative_depth", lambda x: x)
    m2 = _Fake("b", "relative_disparity", lambda x: 1 / x)
    assert isinstance(m1, DepthModel)
    ens = Ensemble([m1, m2], [5, 1])
    out = ens.predict(rgb)
    assert out.shape == (6, 8) and out.dtype == np.float32
    assert set(ens.last_times_ms) == {"a", "b"}
    # other weights on the same member outputs: only member "a" -> its min-max map alone
    raw = ens.predict_members(rgb)
    np.testing.assert_allclose(ens.merge(raw), out)
    only_a = ens.merge(raw, weights=[1, 0])
    np.testing.assert_allclose(only_a, combine(raw[:1], ["relative_depth"], [1], "merged_depth"))
    assert not np.allclose(only_a, out)
    with pytest.raises(ConfigError, match="non-negative"):
        ens.merge(raw, weights=[0, 0])
    disp = ens.merge_disparity(ens.predict_members(rgb))
    assert disp[0, 0] == pytest.approx(1.0) and disp[0, -1] == pytest.approx(0.0)
    with pytest.raises(ConfigError, match="normalisation"):
        Ensemble([m1], [1], normalisation="nope")
    with pytest.raises(ConfigError, match="weights"):
        Ensemble([m1, m2], [1])
    with pytest.raises(ConfigError, match="uint8"):
        ens.predict(rgb.astype(np.float32))


# --------------------------------------------------------------------------------------------
# inference threads
# --------------------------------------------------------------------------------------------


@pytest.fixture
def torch_threads():
    """torch's intra-op thread count is process-wide: restore it after the test."""
    torch = pytest.importorskip("torch")
    saved = torch.get_num_threads()
    yield torch
    torch.set_num_threads(saved)


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def test_inference_threads_given_value_is_respected():
    for n in (1, 2, 3, 64, np.int64(2)):
        assert inference_threads(n) == int(n)
        assert isinstance(inference_threads(n), int)


@pytest.mark.parametrize("bad", [0, -1, 1.5, "2", True, [1]])
def test_inference_threads_refuses_invalid_values(bad):
    with pytest.raises(ConfigError, match=r"threads=.*integer >= 1"):
        inference_threads(bad)


def test_inference_threads_default_leaves_one_core_free(monkeypatch):
    n = inference_threads()
    assert 1 <= n <= _cores()
    assert n == max(1, _cores() - 1)
    for mask, want in [({0}, 1), ({0, 1}, 1), ({0, 1, 2}, 2), (set(range(16)), 15)]:
        monkeypatch.setattr(os, "sched_getaffinity", lambda pid, m=mask: m, raising=False)
        assert inference_threads() == want, mask
    # no affinity call (macOS, Windows): the CPU count
    monkeypatch.delattr(os, "sched_getaffinity", raising=False)
    monkeypatch.setattr(os, "cpu_count", lambda: 4)
    assert available_cores() == 4 and inference_threads() == 3
    monkeypatch.setattr(os, "cpu_count", lambda: None)
    assert inference_threads() == 1


def test_apply_inference_threads_sets_torch(torch_threads):
    assert apply_inference_threads(1) == 1 and torch_threads.get_num_threads() == 1
    n = apply_inference_threads()
    assert n == inference_threads() and torch_threads.get_num_threads() == n
    with pytest.raises(ConfigError, match="threads=0"):
        apply_inference_threads(0)


def test_models_and_default_ensemble_check_and_apply_threads(torch_threads):
    from labkit.depth.models import TorchDepthModel

    net = torch_threads.nn.Conv2d(3, 1, 1)
    with pytest.raises(ConfigError, match="threads=0"):
        TorchDepthModel(net, Preprocess((32, 24)), "relative_depth", threads=0)
    assert TorchDepthModel(net, Preprocess((32, 24)), "relative_depth").threads is None
    with pytest.raises(ConfigError, match="threads=-2"):
        default_ensemble(threads=-2)
    ens = default_ensemble()  # the default choice reaches every member
    assert {m.threads for m in ens.members} == {inference_threads()}
    torch_threads.set_num_threads(2)
    ens1 = default_ensemble(threads=1)
    ens1.predict(np.zeros((24, 32, 3), np.uint8))
    assert torch_threads.get_num_threads() == 1


def test_predictions_under_the_chosen_thread_count(torch_threads):
    """Same thread count: bit-identical; 1 vs 2 (or the default): float32 reductions split
    differently, measured within 3e-7 relative (2026-12-16), asserted within 1e-5."""
    rgb = np.random.default_rng(0).integers(0, 256, (96, 128, 3), dtype=np.uint8)
    outs = {}
    for n in dict.fromkeys([1, inference_threads(), 2]):
        ens = default_ensemble(threads=n)
        first = ens.predict_members(rgb)
        again = ens.predict_members(rgb)
        for a, b in zip(first, again, strict=True):
            np.testing.assert_array_equal(a, b)
        outs[n] = (first, ens.merge(first))
    ref_members, ref = outs[1]
    for n, (members, merged) in outs.items():
        for a, b in zip(members, ref_members, strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5 * float(np.abs(b).max()))
        np.testing.assert_allclose(merged, ref, rtol=1e-5, atol=1e-5)
        assert merged.dtype == np.float32, n
