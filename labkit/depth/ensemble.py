"""Weighted ensembles of relative depth models, normalised the way ``merged-depth`` does.

``merged-depth`` (Study B) cannot average raw outputs: each member predicts in its own units
and orientation. It min-max normalises every member to [0, 1], flips disparity outputs
linearly (``1 - x``; nothing is truly inverted), rescales all to a common maximum and averages
them with weights (the study keeps MiDaS : SGDepth : Monodepth2 = 5 : 1 : 1). The result is
pseudo-metric: an affine function of depth at best, which the study's scale/shift correction
(:mod:`labkit.depth.align`) then maps to metres.

:data:`NORMALISATIONS` names the options so they can be compared:

``"merged_depth"``
    The study's: min-max, ``1 - x`` for disparity, times ``common_max_m``.
``"median_mad"``
    Robust: ``(x - median) / MAD`` per member, sign flipped for disparity, then rescaled by
    the anchor member's min-max range so the units stay comparable; outliers (sky, holes of
    a member) do not set the range.
``"lsq_to_anchor"``
    Each member's ``"merged_depth"`` map least-squares fitted (scale and shift) to the
    heaviest member's before averaging, so members that disagree in range do not bend it.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence

import numpy as np

from labkit.depth.models import (
    BUILTIN_MEMBERS,
    DepthModel,
    check_output_kind,
    check_rgb,
    load_builtin,
)
from labkit.depth.threads import apply_inference_threads, inference_threads
from labkit.errors import ConfigError

__all__ = [
    "NORMALISATIONS",
    "DEFAULT_ROLE_WEIGHTS",
    "Ensemble",
    "normalise_member",
    "combine",
    "default_ensemble",
    "inference_threads",
    "apply_inference_threads",
]

NORMALISATIONS = ("merged_depth", "median_mad", "lsq_to_anchor")

#: the study's 5 : 1 : 1 weighting by role (the MiDaS-like member counts five times)
DEFAULT_ROLE_WEIGHTS = {"midas_like": 5.0, "secondary_a": 1.0, "secondary_b": 1.0}


def _minmax(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=np.float32)
    lo, hi = float(np.min(x)), float(np.max(x))
    if not np.isfinite(lo) or not np.isfinite(hi):
        raise ConfigError("a member prediction holds non-finite values; check the model output")
    return (x - lo) / max(hi - lo, 1e-12)


def normalise_member(
    pred: np.ndarray, output_kind: str, method: str = "merged_depth", common_max_m: float = 10.0
) -> np.ndarray:
    """One member's raw output as a depth-like map (larger = farther).

    Parameters
    ----------
    pred : (H, W) float32, the member's raw relative output
    output_kind : {"relative_depth", "relative_disparity", "metric_depth"} (metric is depth-like)
    method : "merged_depth" or "median_mad" (``lsq_to_anchor`` needs the anchor: see
        :func:`combine`)
    common_max_m : float, metres
        The common maximum every member is rescaled to (merged-depth uses AdaBins' maximum).

    Returns
    -------
    (H, W) float32, pseudo-metres
    """
    check_output_kind(output_kind)
    if method in ("merged_depth", "lsq_to_anchor"):
        x = _minmax(pred)
        if output_kind == "relative_disparity":
            x = 1.0 - x
        return (x * np.float32(common_max_m)).astype(np.float32)
    if method == "median_mad":
        x = np.asarray(pred, dtype=np.float32)
        med = float(np.median(x))
        mad = float(np.median(np.abs(x - med))) or 1e-12
        z = (x - med) / mad
        if output_kind == "relative_disparity":
            z = -z
        # place the robust z-score into a common range: median at common_max / 2, 1 MAD = 10 %
        return (np.float32(common_max_m) * (0.5 + 0.1 * z)).astype(np.float32)
    raise ConfigError(f"normalisation={method!r}; choose one of {NORMALISATIONS}")


def _lsq_fit(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Least-squares ``y ~ a x + b`` (falls back to a = 1, b = 0 for a constant x)."""
    x = x.ravel().astype(np.float64)
    y = y.ravel().astype(np.float64)
    vx = x.var()
    if vx < 1e-18:
        return 1.0, float(y.mean() - x.mean())
    a = float(((x - x.mean()) * (y - y.mean())).mean() / vx)
    return a, float(y.mean() - a * x.mean())


def combine(
    preds: Sequence[np.ndarray],
    kinds: Sequence[str],
    weights: Sequence[float],
    method: str = "merged_depth",
    common_max_m: float = 10.0,
    anchor: int | None = None,
) -> np.ndarray:
    """Weighted average of normalised member outputs.

    Parameters
    ----------
    preds : list of (H, W) float32 raw member outputs
    kinds : their output kinds
    weights : their weights (normalised to sum 1 here)
    method : one of :data:`NORMALISATIONS`
    anchor : index of the member the others are fitted to for ``"lsq_to_anchor"``
        (default: the heaviest)

    Returns
    -------
    (H, W) float32 merged pseudo-depth (larger = farther)
    """
    if not (len(preds) == len(kinds) == len(weights)) or not preds:
        raise ConfigError(
            f"combine: {len(preds)} predictions, {len(kinds)} kinds, {len(weights)} weights; "
            "need one of each per member"
        )
    w = np.asarray(weights, dtype=np.float64)
    if np.any(w < 0) or w.sum() <= 0:
        raise ConfigError(f"weights={list(weights)}: need non-negative weights, not all zero")
    w = w / w.sum()
    normed = [
        normalise_member(p, k, method, common_max_m) for p, k in zip(preds, kinds, strict=True)
    ]
    if method == "lsq_to_anchor":
        a_idx = int(np.argmax(w)) if anchor is None else int(anchor)
        ref = normed[a_idx]
        fitted = []
        for i, n in enumerate(normed):
            if i == a_idx:
                fitted.append(n)
                continue
            a, b = _lsq_fit(n, ref)
            fitted.append((a * n + b).astype(np.float32))
        normed = fitted
    out = np.zeros_like(normed[0], dtype=np.float64)
    for wi, n in zip(w, normed, strict=True):
        out += wi * n
    return out.astype(np.float32)


@dataclasses.dataclass
class Ensemble:
    """Members with weights and a normalisation; ``predict`` gives merged pseudo-depth.

    Parameters
    ----------
    members : list of DepthModel
    weights : list of float, one per member (e.g. 5, 1, 1)
    normalisation : one of :data:`NORMALISATIONS`, default "merged_depth"
    common_max_m : float, metres, default 10.0
    """

    members: list
    weights: list[float]
    normalisation: str = "merged_depth"
    common_max_m: float = 10.0

    def __post_init__(self) -> None:
        if len(self.members) != len(self.weights) or not self.members:
            raise ConfigError(
                f"Ensemble: {len(self.members)} members but {len(self.weights)} weights"
            )
        if self.normalisation not in NORMALISATIONS:
            raise ConfigError(
                f"normalisation={self.normalisation!r}; choose one of {NORMALISATIONS}"
            )
        for m in self.members:
            if not isinstance(m, DepthModel):
                raise ConfigError(f"ensemble member {m!r} does not implement DepthModel")
        self.last_times_ms: dict[str, float] = {}

    @property
    def names(self) -> list[str]:
        return [m.name for m in self.members]

    def predict_members(self, rgb: np.ndarray) -> list[np.ndarray]:
        """Raw outputs of every member, ``(H, W) float32`` each; times in ``last_times_ms``."""
        rgb = check_rgb(rgb)
        out = []
        for m in self.members:
            t0 = time.perf_counter()
            out.append(m.predict(rgb))
            self.last_times_ms[m.name] = 1e3 * (time.perf_counter() - t0)
        return out

    def merge(
        self,
        member_preds: Sequence[np.ndarray],
        normalisation: str | None = None,
        weights: Sequence[float] | None = None,
    ):
        """Combine raw member outputs (so one inference serves several normalisations and
        weightings; ``weights`` default: the ensemble's own)."""
        return combine(
            member_preds,
            [m.output_kind for m in self.members],
            self.weights if weights is None else weights,
            normalisation or self.normalisation,
            self.common_max_m,
        )

    def merge_disparity(self, member_preds: Sequence[np.ndarray]) -> np.ndarray:
        """Weighted average in *disparity* orientation (min-max, depth outputs flipped).

        ``(H, W) float32`` in [0, 1], larger = nearer: the input of the disparity-space
        least-squares alignment (MiDaS's protocol).
        """
        w = np.asarray(self.weights, dtype=np.float64)
        w = w / w.sum()
        out = np.zeros(member_preds[0].shape, np.float64)
        for wi, p, m in zip(w, member_preds, self.members, strict=True):
            x = _minmax(p)
            out += wi * (x if m.output_kind == "relative_disparity" else 1.0 - x)
        return out.astype(np.float32)

    def predict(self, rgb: np.ndarray) -> np.ndarray:
        """Merged pseudo-depth ``(H, W) float32`` (larger = farther)."""
        return self.merge(self.predict_members(rgb))


def default_ensemble(
    normalisation: str = "merged_depth",
    weights: dict[str, float] | None = None,
    model_dir=None,
    threads: int | None = None,
    common_max_m: float = 10.0,
) -> Ensemble:
    """The three shipped members weighted by role (5 : 1 : 1 by default).

    ``weights`` maps a member name *or* role to its weight and overrides the defaults.
    ``threads``: torch intra-op threads each member sets before its inference; None =
    :func:`inference_threads`'s default (the usable cores minus one, at least 1).
    """
    threads = inference_threads(threads)
    members, ws = [], []
    for name, spec in BUILTIN_MEMBERS.items():
        members.append(load_builtin(name, model_dir, threads=threads))
        w = DEFAULT_ROLE_WEIGHTS[spec["role"]]
        if weights:
            w = weights.get(name, weights.get(spec["role"], w))
        ws.append(float(w))
    return Ensemble(members, ws, normalisation, common_max_m)
