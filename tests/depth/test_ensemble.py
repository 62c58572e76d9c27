"""merged-depth normalisation and weighting, on synthetic member outputs."""

from __future__ import annotations

import numpy as np
import pytest

from labkit.depth.ensemble import NORMALISATIONS, Ensemble, combine, normalise_member
from labkit.depth.models import DepthModel, Preprocess
from labkit.errors import ConfigError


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
